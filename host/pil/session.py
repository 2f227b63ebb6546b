"""The PIL link session: the firmware in an emulator, lock-step with the virtual lab.

Each control period ``k`` the host reads the plant's ADC counts (``VirtualLab``: exact ZOH
plant, DAC/ADC quantization, optional noise), sends them with the reference ``r_k`` in a
``PIL_STEP`` frame (``docs/link-protocol.md``), waits for the firmware's ``PIL_RESULT``
(DAC codes, controller output volts, DWT cycles of the control computation), applies the
DAC codes to the plant and integrates it over ``T0`` (:func:`run_pil`). The same
controller and plant are also simulated in float64 with ideal converters and no noise
(:func:`muembed.host.pil.reference.simulate`); ``pil.json`` holds the worst differences
(:mod:`muembed.host.pil.report`). :func:`replay_pil` sends recorded inputs through the
firmware; :func:`pil_stage` is ``muembed pil`` (pil mode) as one function.

Back ends are :class:`muembed.host.emu.transport.Transport` objects made by a factory
(:func:`transport_factory`), so the in-process Unicorn model and Renode (TCP) plug in
alike: ``run_pil(factory, ...)``.

Robustness (:class:`PilLink`): every wait is bounded; a lost or corrupted step is re-sent
(same ``seq``: the firmware answers a repeated ``seq`` from its cache and never steps
twice) at most ``retries`` times, then :class:`~muembed.design.errors.LinkError`. Results
with another ``seq`` are ignored (counted), NACKs trigger an immediate re-send (counted).
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from muembed.design.errors import InputError, LinkError
from muembed.design.formats.controller import Controller
from muembed.host import link
from muembed.host.pil.reference import ReferenceProfile, as_controller, simulate
from muembed.host.pil.report import pil_report, write_pil

#: re-sends of a step before LinkError. With 1 % of the bytes corrupted in both
#: directions about 40 % of the exchanges (20 + 30 bytes) fail, so 15 re-sends make a
#: spurious failure of a 1,200-step run about 1e-3 likely; on a clean link none are used
RETRIES = 15


class PilLink:
    """Lock-step PIL exchanges over a :class:`~muembed.host.emu.transport.Transport`."""

    def __init__(self, transport, retries: int = RETRIES, timeout: float = 0.5):
        self.t = transport
        self.retries = int(retries)
        self.timeout = float(timeout)
        self.parser = link.FrameParser()
        self.counts = {"retries": 0, "timeouts": 0, "nacks": 0, "stale_results": 0,
                       "other_frames": 0, "resyncs": 0, "banner_ok": False}
        self._early: list = []          # frames completed by a resync, handled next

    def wait_banner(self, timeout: float = 5.0) -> str:
        """Read the boot banner line (``... ready\\r\\n``); returns it (may be corrupted)."""
        buf = bytearray()
        t_end = time.monotonic() + timeout
        while b"ready\r\n" not in buf and time.monotonic() < t_end:
            got = self.t.read(64, max(0.01, t_end - time.monotonic()))
            if not got:
                break
            buf += got
        if not buf:
            raise LinkError(f"no boot banner from the firmware within {timeout:g} s "
                            f"({self.t.name} back end)")
        i = buf.find(b"ready\r\n")
        self.counts["banner_ok"] = i >= 0
        rest = bytes(buf[i + 7:]) if i >= 0 else b""
        if rest:
            self.parser.feed(rest)
        line = bytes(buf[:i + 7] if i >= 0 else buf)
        return line.decode("ascii", "replace").strip()

    def step(self, seq: int, adc, r) -> link.PilResult:
        """One PIL step with bounded retries; raises LinkError when they run out."""
        frame = link.pack_pil_step(seq, adc, r)
        seq &= 0xFFFF
        for attempt in range(self.retries + 1):
            if attempt:
                self.counts["retries"] += 1
            self.t.write(frame)
            t_end = time.monotonic() + self.timeout
            resend = False
            while not resend:
                if self._early:
                    frames, self._early = self._early, []
                else:
                    left = t_end - time.monotonic()
                    if left <= 0:
                        self.counts["timeouts"] += 1
                        break
                    got = self.t.read(64, left)
                    if not got:
                        self.counts["timeouts"] += 1
                        self._resync()
                        if self._early:
                            continue
                        break
                    frames = self.parser.feed(got)
                for f in frames:
                    if f.type == link.PIL_RESULT:
                        res = link.unpack_pil_result(f)
                        if res.seq == seq:
                            return res
                        self.counts["stale_results"] += 1
                    elif f.type == link.NACK:
                        self.counts["nacks"] += 1
                        resend = True
                    else:
                        self.counts["other_frames"] += 1
        raise LinkError(f"PIL step {seq}: no valid PIL_RESULT after {self.retries} retries "
                        f"(timeout {self.timeout:g} s each; {self.counts['timeouts']} "
                        f"timeouts, {self.counts['nacks']} NACKs, parser "
                        f"{self.parser.counters()})")

    def _resync(self) -> None:
        """The line is quiet but the parser holds a partial candidate: drop its first byte.

        A corrupted length byte makes the parser wait for up to 70 bytes that will never
        come while the MCU waits for us; the spec's rule for a failed candidate (drop one
        byte, rescan) is applied at once, until a frame turns up or nothing is held,
        instead of after the next frame's bytes arrive.
        """
        buf = getattr(self.parser, "_buf", None)
        while buf and not self._early:
            rest = bytes(buf[1:])
            buf.clear()
            self.parser.garbage_bytes += 1
            self.counts["resyncs"] += 1
            self._early.extend(self.parser.feed(rest))

    def fault_counters(self) -> dict:
        return {**self.counts, **{f"host_{k}": v for k, v in self.parser.counters().items()}}


def run_pil(transport_factory: Callable[[], object], controller, duration: float = 60.0,
            profile=None, noise: bool = False, out_dir=None, emulator_name: str = "unicorn",
            plant: str = "gray", seed: int = 0, retries: int = RETRIES, timeout: float = 0.5,
            progress: bool = False, extra: dict | None = None) -> dict:
    """Run the firmware processor-in-the-loop and compare with the float64 simulation.

    Parameters
    ----------
    transport_factory : callable() -> Transport
        Makes the back end (e.g. ``lambda: UnicornTransport(elf)``); the firmware must be
        built from the same ``controller``.
    controller : Controller or path
        The controller (for the float64 simulation and the operating point).
    duration : float
        Seconds of plant time (``duration / T0`` steps).
    profile : dict, path or None
        Reference profile (:class:`ReferenceProfile`; default :data:`DEFAULT_PROFILE`).
    noise : bool
        Virtual-lab noise (:class:`muembed.host.virtual_lab.NoiseConfig` defaults) on or off.
    out_dir : path, optional
        Writes ``pil.csv``, ``pil.json``, ``pil.png`` there (staged: all or nothing).

    Returns
    -------
    dict
        The ``pil.json`` content plus ``"series"`` (arrays of the run).
    """
    from muembed.host.virtual_lab import NoiseConfig, VirtualLab

    k, ksrc = as_controller(controller)
    if k.nin != 4 or k.nout != 2:
        raise InputError(f"controller has {k.nin} inputs / {k.nout} outputs; PIL needs "
                         "inputs [r1, r2, y1, y2] and outputs [u1, u2]")
    if not duration > 0:
        raise InputError(f"duration {duration} must be > 0")
    prof = ReferenceProfile.from_spec(profile, k)
    T0 = k.Ts
    n = int(round(duration / T0))
    if n < 1:
        raise InputError(f"duration {duration:g} s is shorter than one control period "
                         f"(Ts = {T0:g} s)")
    lab = VirtualLab(plant=plant, seed=seed, noise=NoiseConfig() if noise else None,
                     converters=True, T0=T0)
    lab.settle(k.output_offset)
    sim = simulate(k, prof, n, plant=plant)
    names = ("t", "r1", "r2", "y1", "y2", "u1", "u2", "dac1", "dac2", "adc1", "adc2",
             "cycles", "instructions")
    table = np.zeros((n, len(names)))          # one row per step (one assignment each)
    t_wall0 = time.perf_counter()
    tr = transport_factory()
    try:
        sess = PilLink(tr, retries=retries, timeout=timeout)
        banner = sess.wait_banner()
        if banner.startswith("muembed-fw hw "):
            raise InputError(f"the firmware is a hw-mode build ({banner!r}); PIL needs the pil "
                             "mode (muembed build --mode pil)")
        t_loop0 = time.perf_counter()
        c_loop0 = time.process_time()
        icount = tr.instructions()
        fw_faults = rx_err = 0
        before_step = getattr(tr, "before_step", None)   # Renode: the sampled hook window
        for i in range(n):
            r = prof.at(i * T0)
            y = lab.analog_output()
            adc = lab.measure_counts(y)
            if before_step is not None:
                before_step(i)
            res = sess.step(i, adc, r.astype(np.float32))
            lab.apply_codes(res.dac)
            lab.advance()
            ic = tr.instructions()
            row = (i * T0, r[0], r[1], y[0], y[1], res.u[0], res.u[1], res.dac[0], res.dac[1],
                   adc[0], adc[1], res.cycles,
                   (ic - icount) if ic is not None and icount is not None else -1)
            icount = ic
            table[i] = row
            fw_faults, rx_err = res.faults, res.rx_errors
            if progress and (i % 200 == 0 or i == n - 1):
                print(f"pil: step {i + 1}/{n} t={i * T0:.2f}s y=({y[0]:.3f}, {y[1]:.3f}) "
                      f"u=({res.u[0]:.3f}, {res.u[1]:.3f}) cycles={res.cycles}",
                      file=sys.stderr, flush=True)
        t_loop = time.perf_counter() - t_loop0
        c_loop = time.process_time() - c_loop0
        info = tr.info()
        faults = {**sess.fault_counters(), "fw_controller_faults": int(fw_faults),
                  "fw_rx_errors": int(rx_err)}
    finally:
        tr.close()
    cols = {name: table[:, j].copy() for j, name in enumerate(names)}
    timing = {"wall_time_s": time.perf_counter() - t_wall0, "loop_time_s": t_loop,
              "loop_cpu_time_s": c_loop}
    report = pil_report(cols, sim, controller=k, source=ksrc, profile=prof,
                        emulator=emulator_name, banner=banner, plant=plant, noise=noise,
                        seed=seed, info=info, faults=faults, timing=timing)
    if extra:
        report.update(extra)
    cols["y1_sim"], cols["y2_sim"] = sim["y"][:, 0], sim["y"][:, 1]
    cols["u1_sim"], cols["u2_sim"] = sim["u"][:, 0], sim["u"][:, 1]
    if out_dir is not None:
        write_pil(out_dir, cols, report)
    report["series"] = cols
    return report


def replay_pil(transport, adc, r, retries: int = RETRIES, timeout: float = 0.5) -> dict:
    """Send recorded ADC counts and references through a pil-mode firmware, step by step."""
    sess = PilLink(transport, retries=retries, timeout=timeout)
    sess.wait_banner()
    res = [sess.step(i, adc[i], r[i]) for i in range(len(adc))]
    return {"dac": np.array([x.dac for x in res], dtype=np.int64),
            "u": np.array([x.u for x in res], dtype=np.float32),
            "cycles": np.array([x.cycles for x in res], dtype=np.int64),
            "faults": sess.fault_counters()}


def transport_factory(emulator: str, elf, fault_rate: float = 0.0, fault_seed: int = 0):
    """``(name, factory)`` for a back end: ``unicorn``, ``renode`` or ``auto``.

    Renode plugs in through ``muembed.host.emu.renode`` providing ``available() -> bool`` and
    ``transport_factory(elf) -> callable() -> Transport``; ``auto`` picks Renode when it
    is available, else Unicorn. ``fault_rate > 0`` wraps the transport in a
    :class:`~muembed.host.emu.transport.FaultInjector`.
    """
    from muembed.host.emu.transport import FaultInjector, UnicornTransport

    if emulator not in ("auto", "unicorn", "renode"):
        raise InputError(f"unknown emulator {emulator!r} (auto, unicorn, renode)")
    name = emulator
    base = None
    if emulator in ("auto", "renode"):
        try:
            from muembed.host.emu import renode
        except ImportError:
            renode = None
        avail = getattr(renode, "available", None)
        if avail is not None and hasattr(renode, "transport_factory") and avail():
            name, base = "renode", renode.transport_factory(elf)
        elif emulator == "renode":
            from muembed.design.errors import ToolError

            if hasattr(renode, "find_renode"):  # names RENODE / PATH
                renode.find_renode()
            raise ToolError("Renode 1.15.1 is not installed (or host.emu.renode is missing); "
                            "use --emulator unicorn")
        else:
            name = "unicorn"
    if base is None:
        def base():
            return UnicornTransport(elf)
    if fault_rate > 0:
        return name, lambda: FaultInjector(base(), rate=fault_rate, seed=fault_seed)
    return name, base



def stage_inputs(controller, duration: float, profile=None, elf=None,
                 plant: str = "gray") -> Controller:
    """Check a PIL/hw stage's inputs before any work; returns the controller.

    ``profile`` and ``elf`` (paths or None) must be files; ``controller`` is a
    :class:`Controller`, a file or directory (:func:`~muembed.host.pil.reference.as_controller`),
    or None for the stand-in :func:`muembed.codegen.samples.lqg_controller` of ``plant``;
    ``duration`` must cover at least one control period and the profile must be valid.
    Raises :class:`~muembed.design.errors.InputError`.
    """
    from muembed.codegen.samples import lqg_controller

    if profile is not None and not isinstance(profile, dict) and not Path(profile).is_file():
        raise InputError(f"{profile}: no such reference profile file")
    if elf is not None and not Path(elf).is_file():
        raise InputError(f"{elf}: no such ELF file")
    if controller is None:
        k = lqg_controller(plant=plant)
        print("pil: no --controller given: using the stand-in LQG controller "
              f"({k.nx} states)", file=sys.stderr)
    else:
        if not isinstance(controller, Controller) and not Path(controller).exists():
            raise InputError(f"{controller}: no such file or directory")
        k, _ = as_controller(controller)
    if round(duration / k.Ts) < 1:
        raise InputError(f"duration {duration:g} s is shorter than one control period "
                         f"(Ts = {k.Ts:g} s)")
    ReferenceProfile.from_spec(profile, k)          # validate before any work
    return k


def pil_stage(controller, out_dir, elf=None, emulator: str = "auto", duration: float = 60.0,
              profile=None, noise: bool = False, plant: str = "gray", seed: int = 0,
              fault_rate: float = 0.0, retries: int = RETRIES, timeout: float = 0.5) -> dict:
    """The pil-mode stage of ``muembed pil``: build the pil firmware of ``controller``
    (unless ``elf`` is given) in a temporary directory, run it on ``emulator`` (``auto``,
    ``unicorn``, ``renode``; ``fault_rate`` > 0 corrupts UART bytes) against the virtual lab
    and write ``pil.csv``/``pil.json``/``pil.png`` into ``out_dir``. Returns
    :func:`run_pil`'s report; inputs are checked first (:func:`stage_inputs`)."""
    import tempfile

    from muembed.host.pil.firmware import prepare_firmware

    k = stage_inputs(controller, duration, profile=profile, elf=elf, plant=plant)
    with tempfile.TemporaryDirectory(prefix="muembed-pil-") as work:
        build = None
        if elf is not None:
            elf = Path(elf)
        else:
            print("pil: generating the controller C and building the pil firmware",
                  file=sys.stderr, flush=True)
            build = prepare_firmware(k, work, mode="pil")
            elf = Path(build["elf"])
        name, factory = transport_factory(emulator, elf, fault_rate=fault_rate,
                                          fault_seed=seed)
        # the back end chosen, printed before the run
        print(f"pil: emulator {emulator} -> {name}"
              + (" (Renode not found)" if emulator == "auto" and name != "renode" else ""),
              file=sys.stderr, flush=True)
        extra = {"firmware": None if build is None else {
            key: build.get(key) for key in ("flash_bytes", "ram_bytes", "max_stack_bytes")}}
        return run_pil(factory, k, duration=duration, profile=profile, noise=noise,
                       out_dir=out_dir, emulator_name=name, plant=plant, seed=seed,
                       retries=retries, timeout=timeout, progress=True, extra=extra)
