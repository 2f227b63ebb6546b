"""The muembed link protocol, host side (spec: ``docs/link-protocol.md``).

Frames ``A5 5A type len payload crc16`` with CRC-16/CCITT-FALSE over ``type, len, payload``
(low byte first). The parser follows the spec's rules byte for byte, so it makes the same
decisions and counts as the firmware's C parser (``firmware/src/app/link.c``); both are checked
against ``tests/firmware/link_vectors.json``. Written by hand: it is a 70-byte state machine
that must match the C code exactly, which no serial-framing library does.
"""

from __future__ import annotations

import binascii
import struct
from dataclasses import dataclass

SYNC = b"\xa5\x5a"
MAX_PAYLOAD = 64
OVERHEAD = 6

PIL_STEP = 0x10
PIL_RESULT = 0x11
TELEMETRY = 0x20
SET_REF = 0x30
RUN = 0x31
ACK = 0x3F
NACK = 0x7F
# open-loop excitation experiment (hw mode)
EXP_SAMPLE = 0x21
STOPPED = 0x22
EXP_CONFIG = 0x40
EXP_SEQ = 0x41
EXP_START = 0x42
ALIVE = 0x43

NACK_BAD_CRC = 1
NACK_BAD_LENGTH = 2
NACK_UNKNOWN_TYPE = 3
NACK_REFUSED = 4

#: STOPPED reasons (the firmware went to the safe state)
STOP_DONE, STOP_HOST, STOP_SILENCE, STOP_OVERRUN = 0, 1, 2, 3
STOP_REASONS = {STOP_DONE: "complete", STOP_HOST: "stopped by the host (RUN 0)",
                STOP_SILENCE: "link lost (host silence timeout)",
                STOP_OVERRUN: "timer overrun"}
#: sequence bytes carried by one EXP_SEQ frame
EXP_SEQ_CHUNK = 32
#: the firmware's sequence buffer (firmware/src/app/experiment.h EXP_SEQ_BYTES): 4 blocks a byte
EXP_SEQ_BYTES = 16384
EXP_MAX_BLOCKS = 4 * EXP_SEQ_BYTES

#: struct layout of each known frame type's payload
LAYOUT = {
    PIL_STEP: struct.Struct("<HHHff"),
    PIL_RESULT: struct.Struct("<HHHffIIH"),
    TELEMETRY: struct.Struct("<IffffffIHHHHHHHH"),
    SET_REF: struct.Struct("<ff"),
    RUN: struct.Struct("<B"),
    ACK: struct.Struct("<B"),
    NACK: struct.Struct("<BH"),
    EXP_SAMPLE: struct.Struct("<IIHHHHHHHB"),
    STOPPED: struct.Struct("<BII"),
    EXP_CONFIG: struct.Struct("<HHHHHIHH"),
    EXP_SEQ: struct.Struct("<H32s"),
    EXP_START: struct.Struct("<H"),
    ALIVE: struct.Struct("<"),
}
#: payload length of each known type (the parser rejects other lengths as bad_length)
LENGTH = {t: s.size for t, s in LAYOUT.items()}
NAMES = {PIL_STEP: "PIL_STEP", PIL_RESULT: "PIL_RESULT", TELEMETRY: "TELEMETRY",
         SET_REF: "SET_REF", RUN: "RUN", ACK: "ACK", NACK: "NACK", EXP_SAMPLE: "EXP_SAMPLE",
         STOPPED: "STOPPED", EXP_CONFIG: "EXP_CONFIG", EXP_SEQ: "EXP_SEQ",
         EXP_START: "EXP_START", ALIVE: "ALIVE"}


def crc16(data: bytes) -> int:
    """CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, no reflection, no final XOR).

    Examples
    --------
    The catalogue check value of CRC-16/CCITT-FALSE:

    >>> hex(crc16(b"123456789"))
    '0x29b1'
    """
    # binascii.crc_hqx is this CRC (poly 0x1021, MSB first) with the initial value given
    return binascii.crc_hqx(data, 0xFFFF)


def encode(type: int, payload: bytes = b"") -> bytes:  # noqa: A002 - contract name
    """One frame: sync, type, len, payload, CRC (low byte first).

    Examples
    --------
    >>> encode(0x31, b"\\x01").hex(" ")      # RUN 1
    'a5 5a 31 01 01 19 1d'
    """
    payload = bytes(payload)
    if not 0 <= type <= 255:
        raise ValueError(f"frame type {type} is not a byte")
    if len(payload) > MAX_PAYLOAD:
        raise ValueError(f"payload of {len(payload)} bytes exceeds {MAX_PAYLOAD}")
    body = bytes((type, len(payload))) + payload
    return SYNC + body + struct.pack("<H", crc16(body))


@dataclass(frozen=True)
class Frame:
    """A received frame with a good CRC."""

    type: int
    payload: bytes


class FrameParser:
    """Byte-wise parser with resync (rules in docs/link-protocol.md, same as the C parser).

    Attributes
    ----------
    bad_crc, bad_length, garbage_bytes, frames : int
        Counters since construction; they only increase.

    Examples
    --------
    Garbage before a frame is skipped and counted; a frame with a wrong CRC is dropped:

    >>> p = FrameParser()
    >>> good = encode(0x31, b"\\x01")
    >>> bad = good[:-1] + bytes([good[-1] ^ 0xFF])
    >>> [(f.type, f.payload) for f in p.feed(b"xy" + bad + good)]
    [(49, b'\\x01')]
    >>> p.garbage_bytes >= 2, p.bad_crc
    (True, 1)
    """

    def __init__(self):
        self._buf = bytearray()
        self.bad_crc = 0
        self.bad_length = 0
        self.garbage_bytes = 0
        self.frames = 0
        self.last_bad_type = 0

    def feed(self, data: bytes) -> list[Frame]:
        """Feed received bytes; return the good frames they complete, in order."""
        # one drain after appending all bytes decides exactly as a drain after every
        # byte: each decision depends only on the bytes of the candidate at the front
        out: list[Frame] = []
        self._buf += bytes(data)
        self._drain(out)
        return out

    def _drain(self, out: list[Frame]) -> None:
        buf = self._buf
        while buf:
            if buf[0] != 0xA5:
                del buf[0]
                self.garbage_bytes += 1
                continue
            if len(buf) < 2:
                return
            if buf[1] != 0x5A:
                del buf[0]
                self.garbage_bytes += 1
                continue
            if len(buf) < 4:
                return
            typ, n = buf[2], buf[3]
            expected = LENGTH.get(typ)
            if n > MAX_PAYLOAD or (expected is not None and n != expected):
                self.bad_length += 1
                self.last_bad_type = typ
                del buf[0]
                continue
            need = n + OVERHEAD
            if len(buf) < need:
                return
            got = buf[4 + n] | (buf[5 + n] << 8)
            if crc16(bytes(buf[2:4 + n])) != got:
                self.bad_crc += 1
                self.last_bad_type = typ
                del buf[0]
                continue
            out.append(Frame(typ, bytes(buf[4:4 + n])))
            del buf[:need]
            self.frames += 1

    @property
    def pending(self) -> int:
        """Bytes held while waiting for the rest of a candidate frame."""
        return len(self._buf)

    def counters(self) -> dict:
        return {"bad_crc": self.bad_crc, "bad_length": self.bad_length,
                "garbage_bytes": self.garbage_bytes, "frames": self.frames}


# ---- payload helpers -------------------------------------------------------------------

@dataclass(frozen=True)
class PilResult:
    seq: int
    dac: tuple[int, int]
    u: tuple[float, float]
    cycles: int
    faults: int
    rx_errors: int


@dataclass(frozen=True)
class Telemetry:
    tick: int
    r: tuple[float, float]
    y: tuple[float, float]
    u: tuple[float, float]
    cycles: int
    overruns: int
    rx_errors: int
    adc: tuple[int, int]
    dac: tuple[int, int]
    faults: int
    io_errors: int


@dataclass(frozen=True)
class Nack:
    code: int
    info: int


def _check(frame: Frame, typ: int) -> None:
    if frame.type != typ:
        raise ValueError(f"expected a {NAMES[typ]} frame, got type 0x{frame.type:02X}")
    if len(frame.payload) != LENGTH[typ]:
        raise ValueError(f"{NAMES[typ]} payload has {len(frame.payload)} bytes, "
                         f"expected {LENGTH[typ]}")


def pack_pil_step(seq: int, adc, r) -> bytes:
    """Frame PIL_STEP: ``seq`` (mod 65536), ADC counts (2, clamped 0..1023), r volts (2)."""
    if hasattr(adc, "tolist"):
        adc = adc.tolist()                     # numpy scalars convert slowly one by one
    a = [min(max(int(v), 0), 1023) for v in adc]
    return encode(PIL_STEP, LAYOUT[PIL_STEP].pack(seq & 0xFFFF, a[0], a[1],
                                                   float(r[0]), float(r[1])))


def unpack_pil_step(frame: Frame) -> tuple[int, tuple[int, int], tuple[float, float]]:
    _check(frame, PIL_STEP)
    seq, a1, a2, r1, r2 = LAYOUT[PIL_STEP].unpack(frame.payload)
    return seq, (a1, a2), (r1, r2)


def pack_pil_result(seq, dac, u, cycles, faults, rx_errors) -> bytes:
    """Frame PIL_RESULT (the firmware's answer; used by tests and vectors)."""
    return encode(PIL_RESULT, LAYOUT[PIL_RESULT].pack(
        seq & 0xFFFF, dac[0], dac[1], float(u[0]), float(u[1]), cycles, faults,
        min(rx_errors, 0xFFFF)))


def unpack_pil_result(frame: Frame) -> PilResult:
    _check(frame, PIL_RESULT)
    seq, d1, d2, u1, u2, cyc, faults, rxe = LAYOUT[PIL_RESULT].unpack(frame.payload)
    return PilResult(seq, (d1, d2), (u1, u2), cyc, faults, rxe)


def pack_telemetry(t: Telemetry) -> bytes:
    return encode(TELEMETRY, LAYOUT[TELEMETRY].pack(
        t.tick, *t.r, *t.y, *t.u, t.cycles, t.overruns, t.rx_errors, *t.adc, *t.dac,
        t.faults, t.io_errors))


def unpack_telemetry(frame: Frame) -> Telemetry:
    _check(frame, TELEMETRY)
    v = LAYOUT[TELEMETRY].unpack(frame.payload)
    return Telemetry(v[0], (v[1], v[2]), (v[3], v[4]), (v[5], v[6]), v[7], v[8], v[9],
                     (v[10], v[11]), (v[12], v[13]), v[14], v[15])


def pack_set_ref(r) -> bytes:
    """Frame SET_REF with references r1, r2 (plant volts)."""
    return encode(SET_REF, LAYOUT[SET_REF].pack(float(r[0]), float(r[1])))


def pack_run(run: bool | int) -> bytes:
    """Frame RUN: 1 start (resets the controller state), 0 stop (DACs to code 0)."""
    return encode(RUN, LAYOUT[RUN].pack(1 if run else 0))


def unpack_ack(frame: Frame) -> int:
    _check(frame, ACK)
    return LAYOUT[ACK].unpack(frame.payload)[0]


def unpack_nack(frame: Frame) -> Nack:
    _check(frame, NACK)
    code, info = LAYOUT[NACK].unpack(frame.payload)
    return Nack(code, info)


# ---- open-loop experiment frames (hw mode) ----------------------------------------------

@dataclass(frozen=True)
class ExpSample:
    """One EXP_SAMPLE: sample ``k`` (phase 0: settling, 1: recorded), its ADC counts (y_k,
    read before u_k is applied) and the DAC codes of u_k."""

    k: int
    tick: int
    adc: tuple[int, int]
    dac: tuple[int, int]
    overruns: int
    rx_errors: int
    io_errors: int
    phase: int


@dataclass(frozen=True)
class Stopped:
    """STOPPED: the firmware wrote the safe DAC codes (``reason``: one of STOP_REASONS)."""

    reason: int
    samples: int
    overruns: int


def pack_exp_sample(s: ExpSample) -> bytes:
    return encode(EXP_SAMPLE, LAYOUT[EXP_SAMPLE].pack(
        s.k, s.tick, *s.adc, *s.dac, s.overruns, s.rx_errors, s.io_errors, s.phase))


def unpack_exp_sample(frame: Frame) -> ExpSample:
    _check(frame, EXP_SAMPLE)
    v = LAYOUT[EXP_SAMPLE].unpack(frame.payload)
    return ExpSample(v[0], v[1], (v[2], v[3]), (v[4], v[5]), v[6], v[7], v[8], v[9])


def pack_stopped(reason: int, samples: int, overruns: int) -> bytes:
    return encode(STOPPED, LAYOUT[STOPPED].pack(reason, samples, overruns))


def unpack_stopped(frame: Frame) -> Stopped:
    _check(frame, STOPPED)
    return Stopped(*LAYOUT[STOPPED].unpack(frame.payload))


def pack_exp_config(codes, hold: int, samples: int, settle: int, timeout: int) -> bytes:
    """Frame EXP_CONFIG. ``codes[ch][bit]``: the DAC code of input ``ch`` (0: u1, 1: u2) for
    sequence bit 0 and bit 1; ``hold`` samples per block, ``samples`` recorded samples,
    ``settle`` periods of sample 0's codes before sample 0, ``timeout`` periods of host
    silence that end the experiment."""
    c = [[int(v) for v in row] for row in codes]
    return encode(EXP_CONFIG, LAYOUT[EXP_CONFIG].pack(c[0][0], c[0][1], c[1][0], c[1][1],
                                                       hold, samples, settle, timeout))


def pack_sequence(bits) -> bytes:
    """The sequence bytes of ``bits`` (blocks x 2 array of 0/1: u1, u2 of each block):
    block ``j`` is byte ``j // 4``, bits ``2 (j % 4)`` (u1) and ``2 (j % 4) + 1`` (u2)."""
    out = bytearray((len(bits) + 3) // 4)
    for j, (b1, b2) in enumerate(bits):
        out[j >> 2] |= ((int(b1) & 1) | ((int(b2) & 1) << 1)) << (2 * (j & 3))
    return bytes(out)


def pack_exp_seq(offset: int, chunk: bytes) -> bytes:
    """Frame EXP_SEQ: up to 32 sequence bytes at byte ``offset`` (zero-padded to 32)."""
    if len(chunk) > EXP_SEQ_CHUNK:
        raise ValueError(f"EXP_SEQ carries at most {EXP_SEQ_CHUNK} bytes")
    return encode(EXP_SEQ, LAYOUT[EXP_SEQ].pack(offset, bytes(chunk)))


def pack_exp_start(seq_bytes: bytes) -> bytes:
    """Frame EXP_START with the CRC-16 of the whole uploaded sequence."""
    return encode(EXP_START, LAYOUT[EXP_START].pack(crc16(seq_bytes)))


def pack_alive() -> bytes:
    """Frame ALIVE (no payload): any good frame resets the firmware's silence timer."""
    return encode(ALIVE, b"")
