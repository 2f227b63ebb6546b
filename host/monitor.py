"""Serial monitor for the hw-mode firmware: telemetry table, CSV recording, commands, plot.

Connects to any pyserial URL (``/dev/ttyACM0``, ``socket://127.0.0.1:3456`` for Renode's
server socket terminal, ``loop://`` in tests) or to any object with ``read(n, timeout)``,
``write(data)`` and ``close()`` (the PIL :class:`muembed.host.emu.transport.Transport`, e.g.
the in-process Unicorn emulator). Frames are decoded by
:class:`muembed.host.link.FrameParser` (the one parser of the link protocol,
``docs/link-protocol.md``); this module adds what a monitor needs around it:

- **telemetry** (TELEMETRY, 0x20, one per control tick): ``t = (tick - tick_0) * Ts`` (the
  tick counter wraps at 2^32), references, outputs, inputs, cycles, overruns, receive
  errors; gaps in ``tick`` are counted as ``lost`` samples;
- **commands**: SET_REF (r1, r2) and RUN (1 start, 0 stop), each resent until the firmware's
  ACK arrives (bounded tries; a NACK is reported and resent);
- **robustness**: garbage and corrupted frames are resynchronised by the parser and counted
  (``garbage_bytes``, ``bad_crc``, ``bad_length``); a read/write error or silence longer
  than ``stall_timeout`` closes the link and reopens it, at most ``retries`` times in a row,
  then :class:`muembed.design.errors.LinkError`;
- **CSV** in the experiment format (``t,u1,u2,y1,y2`` first, the format
  ``design/formats/experiment.py`` reads, then the extra columns ``r1,r2,tick,cycles,
  overruns,rx_errors,faults,io_errors,adc1,adc2,dac1,dac2``), written to a hidden temp file in the
  target directory, flushed and fsynced periodically, renamed to its name at exit;
- **live plot** with matplotlib when a display is there (skipped with a note otherwise).

The protocol has no mode switch (pil/hw are build modes); a recording is of the loop the
firmware closes (the open-loop excitation experiment is ``muembed experiment --port``,
``host/experiment.py``). A STOPPED frame (the firmware's overrun rule put it in the safe
state) is reported on the log and kept in ``Monitor.stops``.
"""

from __future__ import annotations

import contextlib
import os
import re
import sys
import time
from collections import deque
from collections.abc import Callable, Iterator
from dataclasses import dataclass, fields
from pathlib import Path

import serial

from muembed.design.errors import InputError, LinkError
from muembed.design.plants import T0
from muembed.host import link

DEFAULT_BAUD = 115200
DEFAULT_TS = T0
NACK_CODES = {1: "bad CRC", 2: "bad length/content", 3: "unknown type"}
BANNER_RE = re.compile(rb"muembed-fw (\S+) (\S+) nx=(\d+) ready")

CSV_COLUMNS = ["t", "u1", "u2", "y1", "y2", "r1", "r2", "tick", "cycles", "overruns",
               "rx_errors", "faults", "io_errors", "adc1", "adc2", "dac1", "dac2"]


@dataclass(frozen=True)
class Sample(link.Telemetry):
    """One decoded TELEMETRY frame: the fields of :class:`muembed.host.link.Telemetry` and ``t``.

    ``t`` is in seconds since the first sample (``(tick - tick_0) * Ts``, continued across
    firmware restarts).
    """

    t: float = 0.0

    def csv_row(self) -> list:
        return [self.t, self.u[0], self.u[1], self.y[0], self.y[1], self.r[0], self.r[1],
                self.tick, self.cycles, self.overruns, self.rx_errors, self.faults,
                self.io_errors, self.adc[0], self.adc[1], self.dac[0], self.dac[1]]


class SerialLink:
    """A pyserial port seen as ``read(n, timeout)`` / ``write`` / ``close``."""

    def __init__(self, ser):
        self.ser = ser

    def read(self, n: int, timeout: float) -> bytes:
        self.ser.timeout = timeout
        data = self.ser.read(1)
        if data:
            waiting = self.ser.in_waiting
            if waiting:
                data += self.ser.read(min(waiting, max(n - 1, 0)))
        return data

    def write(self, data: bytes) -> None:
        self.ser.write(data)
        self.ser.flush()

    def close(self) -> None:
        self.ser.close()


def url_opener(url: str, baud: int = DEFAULT_BAUD) -> Callable[[], SerialLink]:
    """A function that opens ``url`` with ``serial.serial_for_url`` (LinkError if it fails)."""
    def open_() -> SerialLink:
        try:
            ser = serial.serial_for_url(url, baudrate=baud, timeout=0.1)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise LinkError(f"cannot open {url}: {exc}") from None
        sock = getattr(ser, "_socket", None)      # socket:// (Renode): no Nagle delays
        if sock is not None:
            import socket
            with contextlib.suppress(OSError):
                sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        return SerialLink(ser)
    return open_


class Monitor:
    """Telemetry reader with commands, counters and bounded reconnects.

    Parameters
    ----------
    opener : callable
        Returns a connected link object (``read(n, timeout)``, ``write``, ``close``); called
        again to reconnect.
    name : str
        What to call the link in messages (the URL).
    ts : float
        Control period T0 (s) for the time column.
    retries : int
        Reconnect attempts in a row before giving up.
    retry_wait : float
        Seconds between reconnect attempts.
    stall_timeout : float
        Seconds without a TELEMETRY frame that count as a lost link.
    ack_timeout : float
        Seconds to wait for an ACK before resending a command.
    """

    def __init__(self, opener: Callable, name: str = "link", ts: float = DEFAULT_TS,
                 retries: int = 3, retry_wait: float = 1.0, stall_timeout: float = 3.0,
                 ack_timeout: float = 0.5, log: Callable[[str], None] | None = None):
        self.opener, self.name, self.ts = opener, name, ts
        self.retries, self.retry_wait = retries, retry_wait
        self.stall_timeout, self.ack_timeout = stall_timeout, ack_timeout
        self.log = log or (lambda m: print(m, file=sys.stderr, flush=True))
        self.parser = link.FrameParser()
        self.port = None
        self.tick0: int | None = None
        self.last_tick: int | None = None
        self.samples = 0
        self.lost = 0
        self.reconnects = 0
        self.nacks = 0
        self.other_frames = 0
        self.stops: list[int] = []      # STOPPED reasons received (link.STOP_*)
        self.banner: str | None = None
        self._banner_buf = b""
        self._queue: deque[Sample] = deque()
        self._acks: list[int] = []
        self._nacked: list[tuple[int, int]] = []
        self._last_rx = time.monotonic()
        self._episodes = 0          # reconnects since the last telemetry frame
        self.ack_mark = 0           # queue length when the last ACK arrived
        self.ack_marks: dict[int, int] = {}   # ... when the last ACK of each type arrived
        self.ack_counts: dict[int, int] = {}  # ACKs received, by acknowledged type
        self.dropped = 0            # samples from before the last command, not shown
        self.restarts = 0           # firmware restarts seen (tick counter went back)
        self._t_base = 0.0
        self._last_wall = 0.0

    # -- link ------------------------------------------------------------------------------
    def connect(self) -> None:
        self.port = self.opener()
        self._last_rx = time.monotonic()

    def close(self) -> None:
        if self.port is not None:
            with contextlib.suppress(Exception):
                self.port.close()
            self.port = None

    def _reconnect(self, reason: str) -> None:
        self.close()
        self._episodes += 1
        if self._episodes > self.retries:
            raise LinkError(f"lost the link to {self.name} ({reason}); gave up after "
                            f"{self.retries} reconnects without telemetry in between")
        self.log(f"monitor: link lost ({reason}); reconnecting")
        last = reason
        for attempt in range(1, self.retries + 1):
            time.sleep(self.retry_wait)
            try:
                self.connect()
            except (LinkError, serial.SerialException, OSError) as exc:
                last = str(exc)
                self.log(f"monitor: reconnect {attempt}/{self.retries} failed: {last}")
                continue
            self.reconnects += 1
            self.log(f"monitor: reconnected to {self.name} (attempt {attempt})")
            return
        raise LinkError(f"lost the link to {self.name} ({reason}) and {self.retries} "
                        f"reconnect attempts failed (last: {last})")

    def _pump(self, timeout: float) -> None:
        """Read what is there (up to ``timeout``), decode frames into the queues."""
        if self.port is None:
            self._reconnect("not connected")
        try:
            data = self.port.read(4096, timeout)
        except (serial.SerialException, OSError, LinkError) as exc:
            self._reconnect(str(exc) or type(exc).__name__)
            return
        if data:
            self._scan_banner(data)
            for fr in self.parser.feed(data):
                self._handle(fr)
        if time.monotonic() - self._last_rx > self.stall_timeout:
            self._reconnect(f"no telemetry for {self.stall_timeout:g} s")

    def _scan_banner(self, data: bytes) -> None:
        buf = self._banner_buf + data
        m = BANNER_RE.search(buf)
        self._banner_buf = buf[m.end():][-80:] if m else buf[-80:]
        if m:
            self.banner = m.group(0).decode("ascii")
            self.log(f"monitor: firmware says '{self.banner}'")
            if m.group(1) != b"hw":
                self.log(f"monitor: warning: {m.group(1).decode()}-mode firmware sends no "
                         "telemetry (flash the hw build)")

    def _handle(self, fr) -> None:
        # the parser already checked CRC and the length of every known type
        if fr.type == link.TELEMETRY:
            self._last_rx = time.monotonic()
            self._episodes = 0
            self._queue.append(self._sample(link.unpack_telemetry(fr)))
        elif fr.type == link.ACK:
            a = link.unpack_ack(fr)
            self._acks.append(a)
            self.ack_mark = len(self._queue)      # samples queued before this ACK
            self.ack_marks[a] = self.ack_mark
            self.ack_counts[a] = self.ack_counts.get(a, 0) + 1
        elif fr.type == link.NACK:
            self.nacks += 1
            nk = link.unpack_nack(fr)
            self._nacked.append((nk.code, nk.info))
        elif fr.type == link.STOPPED:
            # the firmware went to the safe state on its own (overrun rule, or an
            # experiment's end): say why, the telemetry goes on with the DACs at code 0
            st = link.unpack_stopped(fr)
            self.stops.append(st.reason)
            self.log(f"monitor: warning: the firmware stopped ("
                     f"{link.STOP_REASONS.get(st.reason, f'reason {st.reason}')}; "
                     f"{st.overruns} overruns): DACs at the safe code, RUN 1 restarts")
        else:
            self.other_frames += 1

    def _sample(self, tm) -> Sample:
        tick = int(tm.tick)
        if self.tick0 is None:
            self.tick0 = tick
        elif self.last_tick is not None:
            gap = (tick - self.last_tick) % (1 << 32)
            if 1 < gap < (1 << 31):
                self.lost += gap - 1
            elif gap == 0 or gap >= (1 << 31):
                # the tick counter went back: the firmware restarted (opening the Due's
                # programming port resets it); it boots STOPPED. t goes on by the wall-clock
                # gap in whole periods (at least one); the missing periods count as lost.
                self.restarts += 1
                n_gap = max(1, round((time.monotonic() - self._last_wall) / self.ts))
                self.lost += n_gap - 1
                self._t_base += ((self.last_tick - self.tick0) % (1 << 32) + n_gap) * self.ts
                self.tick0 = tick
                self.log(f"monitor: warning: the firmware restarted (tick {self.last_tick} "
                         f"-> {tick}); it is stopped until it gets RUN 1 again")
        self.last_tick = tick
        self._last_wall = time.monotonic()
        self.samples += 1
        t = self._t_base + ((tick - self.tick0) % (1 << 32)) * self.ts
        return Sample(t=t, **{f.name: getattr(tm, f.name) for f in fields(link.Telemetry)})

    def wait_alive(self, timeout: float = 3.0) -> None:
        """Wait (bounded) until the firmware is heard: its boot line or a TELEMETRY frame.

        Commands are sent only after this (the protocol: a host waits for the boot line
        before its first frame; a firmware already running proves itself by telemetry).
        """
        t_end = time.monotonic() + timeout
        while self.banner is None and not self._queue:
            if time.monotonic() >= t_end:
                raise LinkError(f"nothing from the firmware on {self.name} within {timeout:g} s "
                                "(no boot line, no telemetry): is the hw-mode firmware "
                                "running, at this baud rate?")
            self._pump(0.05)

    # -- commands --------------------------------------------------------------------------
    def command(self, frame: bytes, tries: int = 3) -> None:
        """Send an encoded command frame, wait for its ACK (resend on NACK/timeout)."""
        ftype = frame[2]
        name = link.NAMES.get(ftype, f"0x{ftype:02x}")
        for _ in range(tries):
            self._acks.clear()
            self._nacked.clear()
            try:
                if self.port is None:
                    self._reconnect("not connected")
                self.port.write(frame)
            except (serial.SerialException, OSError, LinkError) as exc:
                self._reconnect(str(exc))
                continue
            deadline = time.monotonic() + self.ack_timeout
            while time.monotonic() < deadline:
                self._pump(0.02)
                if ftype in self._acks:
                    return
                if any(info == ftype for _, info in self._nacked):
                    code = next(c for c, info in self._nacked if info == ftype)
                    self.log(f"monitor: firmware NACKed {name} "
                             f"({NACK_CODES.get(code, code)}); resending")
                    break
        raise LinkError(f"the firmware on {self.name} did not acknowledge {name} "
                        f"after {tries} tries")

    def set_ref(self, r1: float, r2: float) -> None:
        self.command(link.pack_set_ref((r1, r2)))

    def run_control(self, start: bool) -> None:
        self.command(link.pack_run(1 if start else 0))

    # -- telemetry -------------------------------------------------------------------------
    def stream(self, duration: float | None = None, count: int | None = None) -> Iterator[Sample]:
        """Yield samples until ``duration`` seconds (wall clock) or ``count`` samples."""
        t_end = None if duration is None else time.monotonic() + duration
        n = 0
        while True:
            while self._queue:
                if count is not None and n >= count:
                    return
                n += 1
                yield self._queue.popleft()
            if count is not None and n >= count:
                return
            if t_end is not None and time.monotonic() >= t_end:
                return
            self._pump(0.05)

    def await_ack(self, ftype: int, timeout: float) -> None:
        """Wait (bounded) for the ACK of a ``ftype`` command that reached the firmware
        another way, then forget the samples queued before that ACK.

        For a firmware whose commands are not written on this link (the Renode hw loop
        injects them through its plant exchange, host/emu/renode_lab.py): this link only
        hears the ACK. Raises :class:`LinkError` when none comes within ``timeout``.
        """
        t_end = time.monotonic() + timeout
        while ftype not in self.ack_marks:
            if time.monotonic() >= t_end:
                name = link.NAMES.get(ftype, f"0x{ftype:02x}")
                raise LinkError(f"no ACK of {name} from the firmware on {self.name} within "
                                f"{timeout:g} s")
            self._pump(0.05)
        for _ in range(min(self.ack_marks[ftype], len(self._queue))):
            self._queue.popleft()
            self.dropped += 1

    def drop_before_last_ack(self) -> None:
        """Forget the samples that arrived before the last command's ACK (the old state)."""
        for _ in range(min(self.ack_mark, len(self._queue))):
            self._queue.popleft()
            self.dropped += 1
        self.ack_mark = 0

    def counters(self) -> dict:
        """Host-side and firmware-side counters (for the table and the summary)."""
        p = self.parser
        return {"samples": self.samples, "lost": self.lost, "bad_crc": p.bad_crc,
                "bad_length": p.bad_length, "garbage_bytes": p.garbage_bytes,
                "frame_errors": p.bad_crc + p.bad_length, "nacks": self.nacks,
                "reconnects": self.reconnects, "other_frames": self.other_frames,
                "dropped_before_commands": self.dropped, "restarts": self.restarts,
                "banner": self.banner}


class CsvRecorder:
    """Experiment-format CSV, written to a hidden temp file and renamed at :meth:`close`."""

    def __init__(self, path: str | os.PathLike, flush_every: float = 1.0):
        self.path = Path(path)
        if self.path.is_dir():
            raise InputError(f"{self.path}: is a directory, expected a CSV file name")
        parent = self.path.resolve().parent
        if not parent.is_dir() or not os.access(parent, os.W_OK | os.X_OK):
            raise InputError(f"{self.path}: directory {parent} does not exist or is not "
                             "writable")
        self.tmp = parent / f".{self.path.name}.{os.getpid()}.partial"
        self.fh = open(self.tmp, "w", encoding="utf-8", newline="")
        self.fh.write(",".join(CSV_COLUMNS) + "\n")
        self.rows = 0
        self.flush_every = flush_every
        self._last_flush = time.monotonic()

    def add(self, s: Sample) -> None:
        # %.9g keeps every float32 exactly, as design.formats.experiment writes
        self.fh.write(",".join(f"{v:.9g}" if isinstance(v, float) else str(v)
                               for v in s.csv_row()) + "\n")
        self.rows += 1
        if time.monotonic() - self._last_flush >= self.flush_every:
            self.flush()

    def flush(self) -> None:
        self.fh.flush()
        os.fsync(self.fh.fileno())
        self._last_flush = time.monotonic()

    def discard(self) -> None:
        self.fh.close()
        with contextlib.suppress(OSError):
            os.unlink(self.tmp)

    def close(self) -> Path:
        self.flush()
        self.fh.close()
        os.replace(self.tmp, self.path)
        return self.path


class Table:
    """The live terminal table: one row per ``every`` samples."""

    HEAD = (f"{'t[s]':>9} {'r1':>7} {'r2':>7} {'y1':>7} {'y2':>7} {'u1':>7} {'u2':>7} "
            f"{'cycles':>7} {'ovr':>5} {'fw_rx':>5} {'f_err':>5} {'lost':>5} {'garb':>6}")

    def __init__(self, every: int = 20, out=None):
        self.every = max(1, every)
        self.out = out or sys.stdout
        self.n = 0

    def header(self) -> None:
        print(self.HEAD, file=self.out, flush=True)

    def row(self, s: Sample, c: dict, force: bool = False) -> None:
        self.n += 1
        if not force and (self.n - 1) % self.every:
            return
        print(f"{s.t:9.2f} {s.r[0]:7.3f} {s.r[1]:7.3f} {s.y[0]:7.3f} {s.y[1]:7.3f} "
              f"{s.u[0]:7.3f} {s.u[1]:7.3f} {s.cycles:7d} {s.overruns:5d} {s.rx_errors:5d} "
              f"{c['frame_errors']:5d} {c['lost']:5d} {c['garbage_bytes']:6d}",
              file=self.out, flush=True)


class LivePlot:
    """Rolling matplotlib view of r, y and u; :meth:`create` returns None without a display."""

    def __init__(self, plt, fig, axes, window_s: float, ts: float, interactive: bool = True):
        self.plt, self.fig, self.axes = plt, fig, axes
        self.interactive = interactive
        n = max(2, int(window_s / ts))
        self.buf: deque[Sample] = deque(maxlen=n)
        self.lines = {}
        labels = (("y1", "y2", "r1", "r2"), ("u1", "u2"))
        for ax, names in zip(axes, labels, strict=True):
            for nm in names:
                (self.lines[nm],) = ax.plot([], [], "--" if nm[0] == "r" else "-", label=nm)
            ax.legend(loc="upper left", fontsize="small")
            ax.grid(True)
        axes[0].set_ylabel("plant output [V]")
        axes[1].set_ylabel("plant input [V]")
        axes[1].set_xlabel("t [s]")
        self._last = 0.0

    @classmethod
    def create(cls, window_s: float = 10.0, ts: float = DEFAULT_TS, log=None):
        log = log or (lambda m: print(m, file=sys.stderr, flush=True))
        if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY")
                                                     or os.environ.get("WAYLAND_DISPLAY")):
            log("monitor: --plot skipped: no display (DISPLAY/WAYLAND_DISPLAY unset)")
            return None
        try:
            import matplotlib.pyplot as plt
            if plt.get_backend().lower() in ("agg", "pdf", "ps", "svg", "cairo", "template"):
                log(f"monitor: --plot skipped: matplotlib backend {plt.get_backend()} "
                    "is not interactive")
                return None
            plt.ion()
            fig, axes = plt.subplots(2, 1, sharex=True, figsize=(8, 5))
        except Exception as exc:  # noqa: BLE001 - any GUI failure just disables the plot
            log(f"monitor: --plot skipped: {exc}")
            return None
        fig.canvas.manager.set_window_title("muembed monitor")
        return cls(plt, fig, axes, window_s, ts)

    def add(self, s: Sample) -> None:
        self.buf.append(s)

    def draw(self, force: bool = False) -> None:
        now = time.monotonic()
        if not self.buf or (not force and now - self._last < 0.2):
            return
        self._last = now
        t = [s.t for s in self.buf]
        for nm, idx, attr in (("y1", 0, "y"), ("y2", 1, "y"), ("r1", 0, "r"), ("r2", 1, "r"),
                              ("u1", 0, "u"), ("u2", 1, "u")):
            self.lines[nm].set_data(t, [getattr(s, attr)[idx] for s in self.buf])
        for ax in self.axes:
            ax.relim()
            ax.autoscale_view()
        if self.interactive:
            self.fig.canvas.draw_idle()
            self.plt.pause(0.001)
        else:
            self.fig.canvas.draw()


def run_monitor(mon: Monitor, *, ref: tuple[float, float] | None = None,
                start: bool = False, stop: bool = False, stop_at_exit: bool = False,
                duration: float | None = None, count: int | None = None,
                csv: str | os.PathLike | None = None, plot: bool = False, every: int = 20,
                out=None) -> dict:
    """Connect, send the commands, show/record telemetry, finish the CSV; return counters.

    With commands, the monitor first waits until it hears the firmware, sends them (each
    ACKed), and shows/records only the telemetry that follows the last ACK.

    The CSV (when asked) is renamed into place whatever way the loop ends (count/duration
    reached, Ctrl-C, or a :class:`LinkError` after the reconnects), so what was received is
    kept; the error is re-raised after that.
    """
    rec = CsvRecorder(csv) if csv else None          # validates the path before connecting
    table = Table(every, out)
    err: BaseException | None = None
    plotter = None
    shown = 0
    try:
        mon.connect()
        if stop or ref is not None or start:
            mon.wait_alive(min(mon.stall_timeout, 5.0))
        if stop:
            mon.run_control(False)
        if ref is not None:
            mon.set_ref(*ref)
        if start:
            mon.run_control(True)
        if stop or ref is not None or start:
            mon.drop_before_last_ack()   # show/record only what follows the commands
        plotter = LivePlot.create(ts=mon.ts, log=mon.log) if plot else None
        table.header()
        last = None
        for s in mon.stream(duration, count):
            last = s
            shown += 1
            table.row(s, mon.counters())
            if rec:
                rec.add(s)
            if plotter:
                plotter.add(s)
                plotter.draw()
        if last is not None and (table.n - 1) % table.every:
            table.row(last, mon.counters(), force=True)
        if stop_at_exit:
            mon.run_control(False)
    except KeyboardInterrupt as exc:
        err = exc
    except LinkError as exc:
        err = exc
    finally:
        mon.close()
        if rec and rec.rows == 0 and err is not None:
            rec.discard()                            # nothing received: leave nothing
        elif rec:
            path = rec.close()
            mon.log(f"monitor: wrote {rec.rows} samples to {path}")
    summary = mon.counters()
    summary["received"] = summary["samples"]
    summary["samples"] = shown
    summary["csv"] = str(csv) if csv else None
    if isinstance(err, LinkError):
        raise err
    summary["interrupted"] = err is not None
    return summary
