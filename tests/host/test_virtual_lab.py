"""The virtual laboratory: plant, exact ZOH integration, converters, experiment."""

import numpy as np
import pytest
import scipy.linalg

from muembed.design import plants
from muembed.host import rig
from muembed.host.virtual_lab import (
    NoiseConfig,
    VirtualLab,
    cross_correlation,
    run_experiment,
    true_plant,
)


def test_gray_plant_poles_match_facts():
    # docs/background.md: with the k4 coupling negative the poles are -4.826±1.666j, -0.582±1.654j
    Ac, _, _ = plants.gray_box_continuous(plants.PAPER_GRAY)
    poles = np.sort_complex(np.linalg.eigvals(Ac))
    expected = np.sort_complex(np.array([-4.826 + 1.666j, -4.826 - 1.666j,
                                         -0.582 + 1.654j, -0.582 - 1.654j]))
    assert np.allclose(poles, expected, atol=5e-4)  # "to 3 digits"


def test_gray_plant_dc_gain_matches_facts():
    # docs/background.md: DC gain of the corrected gray-box model [[0.900, 1.480], [-1.188, 1.182]]
    Ac, Bc, C = plants.gray_box_continuous(plants.PAPER_GRAY)
    dc = -C @ np.linalg.solve(Ac, Bc)
    assert np.allclose(dc, [[0.900, 1.480], [-1.188, 1.182]], atol=5e-4)


def test_black_plant_poles_are_the_gray_plant_poles():
    # docs/background.md: log(eig(A_bb))/T0 = -4.842±1.690j, -0.575±1.665j
    s = np.log(np.linalg.eigvals(plants.PAPER_BLACK["A"]).astype(complex)) / plants.T0
    expected = [-4.842 + 1.690j, -4.842 - 1.690j, -0.575 + 1.665j, -0.575 - 1.665j]
    assert np.allclose(np.sort_complex(s), np.sort_complex(expected), atol=2e-3)


def test_zoh_step_response_equals_analytic_solution():
    # x(t) = e^{At} x0 + A^{-1} (e^{At} - I) B u for a constant input (A invertible)
    Ac, Bc, C = plants.gray_box_continuous(plants.PAPER_GRAY)
    lab = VirtualLab(plant="gray", noise=None, converters=False)
    x0 = np.array([0.3, -0.2, 0.1, 0.05])
    u = np.array([1.2, 2.1])
    lab.x = x0.copy()
    lab.apply(u)
    for k in range(1, 101):
        lab.advance()
        t = k * plants.T0
        E = scipy.linalg.expm(Ac * t)
        x_exact = E @ x0 + np.linalg.solve(Ac, (E - np.eye(4)) @ Bc @ u)
        assert np.allclose(lab.x, x_exact, rtol=1e-11, atol=1e-12), k
    assert np.allclose(lab.measure(), C @ lab.x, atol=1e-14)


def test_true_plant_is_the_zoh_model():
    G = true_plant("gray")
    Ac, Bc, _ = plants.gray_box_continuous(plants.PAPER_GRAY)
    Ad, Bd = plants.zoh(Ac, Bc, plants.T0)
    assert G.dt == plants.T0
    assert np.allclose(G.A, Ad) and np.allclose(G.B, Bd)


def test_dac_quantization_and_range():
    # 12-bit DAC through the input amplifier: u = 3.3 V * code / 4095
    assert rig.U_MIN == 0.0 and abs(rig.U_MAX - 3.3) < 1e-12
    u = np.linspace(-1, 4, 50001)
    q = rig.dac_volts(rig.dac_code(u))
    inside = (u >= 0) & (u <= 3.3)
    assert np.max(np.abs(q[inside] - u[inside])) <= rig.U_LSB / 2 + 1e-12
    assert np.all(q[u < 0] == 0.0) and np.allclose(q[u > 3.3], 3.3)
    assert len(np.unique(rig.dac_code(u))) == 4096


def test_adc_quantization_and_saturation():
    # 10-bit ADC behind the level shifter: step 3.3/1023/0.35 V, window -2.43 .. 7.0 V
    y = np.linspace(-3, 7, 20001)
    c = rig.adc_count(y)
    assert c.min() == 0 and c.max() == 1023 and len(np.unique(c)) == 1024
    back = rig.adc_volts(c)
    inside = (y >= rig.Y_MIN) & (y <= rig.Y_MAX)
    assert np.max(np.abs(back[inside] - y[inside])) <= rig.Y_LSB / 2 + 1e-12
    assert np.allclose(back[y < rig.Y_MIN], rig.Y_MIN) and np.allclose(back[y > rig.Y_MAX],
                                                                       rig.Y_MAX)


def test_analog_saturation_at_board_range():
    lab = VirtualLab(plant="gray", noise=None, converters=False)
    lab.x = np.array([30.0, -30.0, 0.0, 0.0])
    lab.apply([3.3, 3.3])
    lab.advance()
    assert np.all(np.abs(lab.x) <= rig.ANALOG_LIMIT)
    assert np.all(np.abs(lab.analog_output()) <= rig.ANALOG_LIMIT)


def test_noise_statistics_and_seeds():
    noise = NoiseConfig(meas_std=0.01, dist_std=0.0, dist_tau=5.0)
    lab = VirtualLab(plant="gray", seed=3, noise=noise, converters=False)
    lab.settle([1.0, 2.0])
    y0 = lab.analog_output()
    ys = []
    for _ in range(4000):
        ys.append(lab.measure() - y0)
        lab.apply([1.0, 2.0])
        lab.advance()
    ys = np.array(ys)
    # sample std of 4000 N(0, 0.01^2) values: within 5 % (about 4.5 sigma of the estimator)
    assert np.allclose(ys.std(axis=0), 0.01, rtol=0.05)


def test_experiment_default_properties():
    e = run_experiment(plant="gray", n=4000, seed=1)
    assert e["u"].shape == (4000, 2) and e["y"].shape == (4000, 2)
    # binary inputs at the paper's levels, to within one DAC step
    for j, levels in enumerate([(0.5, 1.5), (1.5, 2.5)]):
        vals = np.unique(e["u"][:, j])
        assert len(vals) == 2
        assert np.allclose(vals, levels, atol=rig.U_LSB)
    # mutually uncorrelated: |rho12(tau)| <= 0.1 at every lag
    assert np.max(np.abs(cross_correlation(e["u"][:, 0], e["u"][:, 1]))) <= 0.1
    # the outputs stay inside the ADC window (no clipping in the experiment)
    assert np.all(e["y"] > rig.Y_MIN + rig.Y_LSB) and np.all(e["y"] < rig.Y_MAX - rig.Y_LSB)


def test_experiment_seeds_reproducible_and_distinct():
    a = run_experiment(n=500, seed=7)
    b = run_experiment(n=500, seed=7)
    c = run_experiment(n=500, seed=8)
    assert np.array_equal(a["y"], b["y"]) and np.array_equal(a["u"], b["u"])
    assert not np.array_equal(a["y"], c["y"])


@pytest.mark.parametrize("plant", ["gray", "black"])
def test_both_plants_settle_to_their_dc_gain(plant):
    lab = VirtualLab(plant=plant, noise=None, converters=False)
    lab.settle([1.0, 2.0])
    G = true_plant(plant)
    dc = G.C @ np.linalg.solve(np.eye(4) - G.A, G.B)
    assert np.allclose(lab.measure(), dc @ [1.0, 2.0], atol=1e-12)


def test_lab_plant_continuous_poles_to_3_digits():
    # the virtual plant's continuous poles are -4.826±1.666j, -0.582±1.654j;
    # read back from the lab's own ZOH matrix, s = log(eig(Ad)) / T0
    lab = VirtualLab(plant="gray", noise=None)
    s = np.log(np.linalg.eigvals(lab.Ad).astype(complex)) / lab.T0
    expected = [-4.826 + 1.666j, -4.826 - 1.666j, -0.582 + 1.654j, -0.582 - 1.654j]
    assert np.allclose(np.sort_complex(s), np.sort_complex(expected), atol=5e-4)


def test_slow_disturbance_is_first_order_with_its_std_and_time_constant():
    # d(k+1) = a d(k) + sqrt(1 - a^2) std w(k), a = exp(-T0/tau): the least-squares estimate
    # of a from N samples has std sqrt((1 - a^2)/N) = 1.0e-3 here (assert 5 of them), the
    # innovation std is estimated to 1/sqrt(2N) = 0.5 % (assert 3 %)
    noise = NoiseConfig(meas_std=0.0, dist_std=0.05, dist_tau=5.0)
    lab = VirtualLab(plant="gray", seed=11, noise=noise, converters=False)
    n = 20000
    d = np.empty((n, 2))
    for k in range(n):
        d[k] = lab.d
        lab.advance()
    a = np.exp(-plants.T0 / 5.0)
    x, x1 = d[:-1], d[1:]
    a_hat = np.sum(x * x1, axis=0) / np.sum(x * x, axis=0)
    assert np.all(np.abs(a_hat - a) < 5 * np.sqrt((1 - a ** 2) / n))
    innov = (x1 - a * x).std(axis=0)
    assert np.allclose(innov, np.sqrt(1 - a ** 2) * 0.05, rtol=0.03)
    # and the two outputs' disturbances are independent: the sample correlation of two
    # independent AR(1) series has std sqrt((1 + a^2) / (N (1 - a^2))) = 0.07 here
    assert abs(np.corrcoef(d[:, 0], d[:, 1])[0, 1]) < 0.3


# --- the realistic laboratory (docs/realism.md) -------------

from muembed.host.virtual_lab import Realism, realistic_matrices  # noqa: E402

ONLY_LINEAR = dict(saturation_V=0.0, colour_std=0.0, drift_V_per_s=(0.0, 0.0), inl_lsb=0.0)


def test_realistic_plant_is_eighth_order_with_the_same_dc_gain():
    """Unit-DC-gain lags in cascade: order 4 + 2 + 2, the plant's DC gain unchanged, poles
    = the plant's plus exp(-T0/tau) of each lag."""
    r = Realism()
    G = true_plant("gray", realism=r)
    G0 = true_plant("gray")
    assert G.nstates == 8
    np.testing.assert_allclose(G.dcgain(), G0.dcgain(), rtol=1e-10)
    expected = np.concatenate([np.linalg.eigvals(G0.A),
                               [np.exp(-plants.T0 / r.actuator_tau)] * 2,
                               [np.exp(-plants.T0 / r.sensor_tau)] * 2])
    np.testing.assert_allclose(np.sort_complex(np.linalg.eigvals(G.A)),
                               np.sort_complex(expected), atol=1e-9)


def test_realistic_lab_linear_part_is_the_cascade():
    """With saturation, noise, drift and INL off, the lab's output is the cascade's."""
    r = Realism(**ONLY_LINEAR)
    lab = VirtualLab(plant="gray", noise=None, converters=False, realism=r)
    G = true_plant("gray", realism=r)
    rng = np.random.default_rng(4)
    u = rng.uniform(0.5, 2.5, size=(200, 2))
    x = np.zeros(8)
    for k in range(200):
        assert np.allclose(lab.measure(), G.C @ x, atol=1e-12), k
        lab.apply(u[k])
        lab.advance()
        x = G.A @ x + G.B @ u[k]


def test_realistic_saturation_drift_and_coloured_noise():
    L = 10.0
    r = Realism(saturation_V=L, colour_std=0.0, drift_V_per_s=(0.001, -0.002), inl_lsb=0.0)
    lab = VirtualLab(plant="gray", noise=None, converters=False, realism=r)
    lab.settle([2.0, 2.5])
    y_lin = lab.C @ lab.x
    for _ in range(100):
        lab.apply([2.0, 2.5])
        lab.advance()
    # soft saturation L tanh(y/L) plus the linear drift after 100 samples (5 s)
    np.testing.assert_allclose(lab.measure(), L * np.tanh(y_lin / L) + np.array(
        [0.001, -0.002]) * 5.0, atol=1e-9)
    # coloured noise: stationary std and lag-1 correlation of the AR(1) process
    rc = Realism(saturation_V=0.0, colour_std=0.01, colour_pole=0.95, drift_V_per_s=(0, 0),
                 inl_lsb=0.0)
    lab = VirtualLab(plant="gray", noise=None, converters=False, realism=rc, seed=5)
    lab.settle([1.0, 2.0])
    y0 = lab.measure()
    ys = []
    for _ in range(20000):
        lab.apply([1.0, 2.0])
        lab.advance()
        ys.append(lab.measure() - y0)
    ys = np.array(ys)
    # AR(1) with pole 0.95 over 20000 samples: the std estimate has a relative error of
    # about sqrt((1 + a^2) / (1 - a^2) / 2N) = 3 %, the lag-1 estimate about 0.002
    np.testing.assert_allclose(ys.std(axis=0), 0.01, rtol=0.12)
    rho1 = [np.corrcoef(ys[1:, i], ys[:-1, i])[0, 1] for i in range(2)]
    np.testing.assert_allclose(rho1, 0.95, atol=0.02)


def test_realistic_adc_integral_nonlinearity():
    """The count is the ideal one plus the bow inl sin(pi c / 1023), rounded: at mid-range
    +1 LSB for inl = 1, none at the ends."""
    r = Realism(saturation_V=0.0, colour_std=0.0, drift_V_per_s=(0, 0), inl_lsb=1.0)
    lab = VirtualLab(plant="gray", noise=None, converters=True, realism=r)
    lab_ideal = VirtualLab(plant="gray", noise=None, converters=True)
    diffs = []
    for v in np.linspace(-2.0, 6.5, 60):
        lab.x = np.linalg.lstsq(lab.C, [v, v], rcond=None)[0]
        lab_ideal.x = np.linalg.lstsq(lab_ideal.C, [v, v], rcond=None)[0]
        c = lab.measure_counts()
        c0 = lab_ideal.measure_counts()
        bow = np.sin(np.pi * c0 / rig.ADC_MAX_COUNT)
        assert np.all(np.abs(c - c0 - bow) <= 1.0)          # rounding of bow + ideal
        diffs.append(c - c0)
    assert np.max(diffs) == 1 and np.min(diffs) >= 0


def test_default_lab_unchanged_by_realism_option():
    """realism=None is the ideal laboratory, sample for sample."""
    a = run_experiment(seed=3, n=400)
    b = run_experiment(seed=3, n=400, realism=None)
    assert np.array_equal(a["y"], b["y"]) and a["meta"]["realism"] is None
    c = run_experiment(seed=3, n=400, realism=Realism())
    assert np.array_equal(a["u"], c["u"]) and not np.array_equal(a["y"], c["y"])
    assert c["meta"]["realism"]["actuator_tau"] == Realism().actuator_tau


def test_experiment_cli_realism(tmp_path):
    import json

    from muembed.host.cli import main

    out = tmp_path / "e"
    assert main(["experiment", "--out", str(out), "--samples", "600", "--realism"]) == 0
    meta = json.loads((out / "experiment.json").read_text())
    assert meta["realism"]["saturation_V"] == Realism().saturation_V
    assert (out / "experiment.csv").stat().st_size > 0 and (out / "experiment.png").exists()


def test_realistic_matrices_black_plant():
    Ad, Bd, C = plants.PAPER_BLACK["A"], plants.PAPER_BLACK["B"], plants.PAPER_BLACK["C"]
    A, B, C2 = realistic_matrices(Ad, Bd, C, plants.T0, Realism())
    dc = C2 @ np.linalg.solve(np.eye(8) - A, B)
    np.testing.assert_allclose(dc, C @ np.linalg.solve(np.eye(4) - Ad, Bd), rtol=1e-10)


def test_rig_scalar_path_is_bit_identical_to_the_array_path():
    # the PIL step converts 2 values at a time by Python float arithmetic (host/rig.py,
    # _SCALAR_MAX); the same IEEE double operations in the same order as the numpy path, so
    # the counts and volts must be equal bit for bit: 200,000 random outputs, every ADC
    # rounding boundary of the window and beyond it, every DAC code and some out of range
    from muembed.host import rig

    rng = np.random.default_rng(16)
    edges = ((np.arange(-40, rig.ADC_MAX_COUNT + 40) + 0.5) * rig.ADC_VREF / rig.ADC_MAX_COUNT
             - rig.OUT_SHIFT_OFFSET) / rig.OUT_SHIFT_GAIN
    y = np.concatenate([rng.uniform(-12.0, 12.0, 200_000), edges, np.nextafter(edges, 0)])
    y = y[: y.size // 2 * 2]
    whole = rig.adc_count(y)                              # > _SCALAR_MAX: the numpy path
    pairs = np.concatenate([rig.adc_count(y[i:i + 2]) for i in range(0, y.size, 2)])
    assert pairs.dtype == whole.dtype == np.int64 and np.array_equal(pairs, whole)
    codes = np.concatenate([np.arange(-50, rig.DAC_MAX_CODE + 50), [0, rig.DAC_MAX_CODE, 7]])
    v = rig.dac_volts(codes)
    v2 = np.concatenate([rig.dac_volts((int(a), int(b))) for a, b in codes.reshape(-1, 2)])
    assert np.array_equal(v.view(np.uint64), v2.view(np.uint64))
    # non-finite values and other types take the numpy path unchanged
    assert rig.adc_count(np.array([np.inf, -np.inf])).tolist() == [rig.ADC_MAX_COUNT, 0]
