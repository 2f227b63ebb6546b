"""Native Unicorn callbacks: the instruction-counting block hook (about 50x cheaper than
Python) and the UART's hot registers.

A Python ``UC_HOOK_BLOCK`` callback costs about 1.5 us per translation block, which for
the ~2,400 blocks of one PIL step of a 16-state controller limits PIL to ~250 steps/s.
Unicorn has no built-in instruction counter, so this module compiles (once, with the host C
compiler, cached by source hash) a 30-line C callback doing exactly what the Python hook
does: stop at a deadline, otherwise add the block's instruction count (the Thumb-2 length
rule on the block's bytes, read straight from the host memory behind flash/SRAM). The
Python side reads and writes the shared counter struct through ctypes.

The second part serves the SAM3X8E UART's status, receive and transmit holding registers
(``UART_SR``, ``UART_RHR``, ``UART_THR``: about 100 accesses per PIL step, each a ~2 us
ctypes callback into Python otherwise) from a shared structure (:class:`UartState`):
the same rules as :class:`muembed.host.emu.sam3x.uart.Uart`, which keeps the receive
queue filled and the transmit buffer drained between ``emu_start`` calls. Every access it
does not serve (other registers of the page, byte accesses, clock off, transmitter
disabled, buffer full) goes to the page's Python callbacks.

If no C compiler is available (or ``MUEMBED_EMU_PYHOOK=1``), :func:`load` returns ``None``
and the emulator falls back to the Python hook and Python registers: same counts, same
UART traffic, slower. ``MUEMBED_EMU_PYMMIO=1`` keeps the native block hook but serves the
UART registers in Python (for tests comparing the two).
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

#: why the last emu_start stopped (``Counter.reason``); defined before the import below,
#: which may run the model package's ``__init__`` (that reads them)
REASON_EXC_RETURN = 1
REASON_HOST_WAIT = 2

from muembed.host.emu.sam3x import regs as _R  # noqa: E402

#: empty-receiver polls in a row after which the MCU is taken as waiting for the host
RX_POLLS_BEFORE_WAIT = 8

_C_CONSTANTS = f"""
#define UART_SR_OFF 0x{_R.UART_SR & 0xFFF:03X}u
#define UART_RHR_OFF 0x{_R.UART_RHR & 0xFFF:03X}u
#define UART_THR_OFF 0x{_R.UART_THR & 0xFFF:03X}u
#define UART_SR_RXRDY 0x{_R.UART_SR_RXRDY:08X}u
#define UART_SR_TXRDY 0x{_R.UART_SR_TXRDY:08X}u
#define UART_SR_TXEMPTY 0x{_R.UART_SR_TXEMPTY:08X}u
#define RX_POLLS_BEFORE_WAIT {RX_POLLS_BEFORE_WAIT}u
#define REASON_HOST_WAIT {REASON_HOST_WAIT}
"""

C_SOURCE = _C_CONSTANTS + r"""
#include <stdint.h>
typedef int (*stop_fn)(void *uc);
typedef struct {
    uint64_t icount, deadline, blk_addr, blk_before;
    int64_t stopping;
    uint64_t nregions;
    uint64_t base[4], size[4];
    const uint8_t *mem[4];
    stop_fn emu_stop;
    uint64_t unknown_blocks;
    int64_t reason;
    uint64_t insn_pc, insn_before;
    uint32_t *bcache[4];
} counter_t;

/* code hook on the few functions that access a cycle-exact register (DWT_CYCCNT): the
   accessing instruction, marked with the block it ran in */
void muembed_code_hook(void *uc, uint64_t address, uint32_t size, void *ud)
{
    counter_t *c = (counter_t *)ud;
    c->insn_pc = address;
    c->insn_before = c->blk_before;
}

void muembed_block_hook(void *uc, uint64_t address, uint32_t size, void *ud)
{
    counter_t *c = (counter_t *)ud;
    const uint8_t *p = 0;
    uint32_t n = 0, i = 0;
    uint64_t r;
    if (c->stopping) return;
    if (c->icount >= c->deadline) {
        c->stopping = 1;
        c->emu_stop(uc);
        return;
    }
    for (r = 0; r < c->nregions; r++) {
        if (address >= c->base[r] && address + size <= c->base[r] + c->size[r]) {
            p = c->mem[r] + (address - c->base[r]);
            break;
        }
    }
    if (!p) {
        c->unknown_blocks++;
        n = size / 2u;
    } else {
        uint32_t *slot = c->bcache[r] ? &c->bcache[r][(address - c->base[r]) >> 1] : 0;
        if (slot && (*slot >> 16) == size) {
            n = *slot & 0xFFFFu;
        } else {
            while (i + 1u < size) {
                i += (p[i + 1u] >> 3) >= 0x1Du ? 4u : 2u;
                n++;
            }
            if (slot && size < 0x10000u) *slot = (size << 16) | n;
        }
    }
    c->blk_addr = address;
    c->blk_before = c->icount;
    c->icount += n;
}

typedef uint64_t (*mmio_read_fn)(void *uc, uint64_t offset, unsigned size, void *ud);
typedef void (*mmio_write_fn)(void *uc, uint64_t offset, unsigned size, uint64_t value,
                              void *ud);
typedef struct {
    counter_t *ctr;
    uint32_t clk, rxen, txen, rhr, starve, pad;
    uint8_t *rx;
    uint64_t rx_pos, rx_end, rx_cap;
    uint8_t *tx;
    uint64_t tx_len, tx_cap;
    mmio_read_fn py_read;
    mmio_write_fn py_write;
    uint64_t native_reads, native_writes;
} uart_t;

uint64_t muembed_uart_read(void *uc, uint64_t off, unsigned size, void *ud)
{
    uart_t *u = (uart_t *)ud;
    if (size == 4u && u->clk) {
        if (off == UART_SR_OFF) {
            uint32_t sr = 0;
            if (u->rxen && u->rx_pos < u->rx_end) sr |= UART_SR_RXRDY;
            if (u->txen) sr |= UART_SR_TXRDY | UART_SR_TXEMPTY;
            if (!(sr & UART_SR_RXRDY)) {
                if (++u->starve >= RX_POLLS_BEFORE_WAIT) {
                    u->ctr->reason = REASON_HOST_WAIT;
                    if (u->ctr->icount < u->ctr->deadline) u->ctr->deadline = u->ctr->icount;
                }
            }
            u->native_reads++;
            return sr;
        }
        if (off == UART_RHR_OFF) {
            u->starve = 0;
            if (u->rx_pos < u->rx_end && u->rxen) u->rhr = u->rx[u->rx_pos++];
            u->native_reads++;
            return u->rhr;
        }
    }
    return u->py_read(uc, off, size, 0);
}

void muembed_uart_write(void *uc, uint64_t off, unsigned size, uint64_t value, void *ud)
{
    uart_t *u = (uart_t *)ud;
    if (size == 4u && off == UART_THR_OFF && u->clk && u->txen && u->tx_len < u->tx_cap) {
        u->starve = 0;
        u->tx[u->tx_len++] = (uint8_t)value;
        u->native_writes++;
        return;
    }
    u->py_write(uc, off, size, value, 0);
}
"""


class Counter(ctypes.Structure):
    _fields_ = [("icount", ctypes.c_uint64), ("deadline", ctypes.c_uint64),
                ("blk_addr", ctypes.c_uint64), ("blk_before", ctypes.c_uint64),
                ("stopping", ctypes.c_int64), ("nregions", ctypes.c_uint64),
                ("base", ctypes.c_uint64 * 4), ("size", ctypes.c_uint64 * 4),
                ("mem", ctypes.c_void_p * 4), ("emu_stop", ctypes.c_void_p),
                ("unknown_blocks", ctypes.c_uint64), ("reason", ctypes.c_int64),
                ("insn_pc", ctypes.c_uint64), ("insn_before", ctypes.c_uint64),
                ("bcache", ctypes.c_void_p * 4)]


class UartState(ctypes.Structure):
    """The UART line state shared by the native and the Python register code."""

    _fields_ = [("ctr", ctypes.c_void_p),
                ("clk", ctypes.c_uint32), ("rxen", ctypes.c_uint32),
                ("txen", ctypes.c_uint32), ("rhr", ctypes.c_uint32),
                ("starve", ctypes.c_uint32), ("pad", ctypes.c_uint32),
                ("rx", ctypes.c_void_p), ("rx_pos", ctypes.c_uint64),
                ("rx_end", ctypes.c_uint64), ("rx_cap", ctypes.c_uint64),
                ("tx", ctypes.c_void_p), ("tx_len", ctypes.c_uint64),
                ("tx_cap", ctypes.c_uint64),
                ("py_read", ctypes.c_void_p), ("py_write", ctypes.c_void_p),
                ("native_reads", ctypes.c_uint64), ("native_writes", ctypes.c_uint64)]


def native_mmio_disabled() -> bool:
    """``MUEMBED_EMU_PYMMIO=1``: serve every register in Python (block hook still native)."""
    return os.environ.get("MUEMBED_EMU_PYMMIO") == "1"


_LIB = None


def _cache_dir() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "muembed"


def load():
    """The compiled hook library (ctypes CDLL), or ``None`` when it cannot be built."""
    global _LIB
    if os.environ.get("MUEMBED_EMU_PYHOOK") == "1":
        return None
    if _LIB is not None:
        return _LIB
    cc = os.environ.get("CC") or shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        return None
    tag = hashlib.sha256(C_SOURCE.encode()).hexdigest()[:16]
    for d in (_cache_dir(), Path(tempfile.gettempdir()) / f"muembed-{os.getuid()}"):
        so = d / f"blockcount-{tag}.so"
        if not so.exists():
            try:
                d.mkdir(parents=True, exist_ok=True)
                with tempfile.TemporaryDirectory(dir=d) as tmp:
                    src = Path(tmp) / "blockcount.c"
                    src.write_text(C_SOURCE)
                    out = Path(tmp) / "blockcount.so"
                    subprocess.run([cc, "-O2", "-shared", "-fPIC", "-o", str(out), str(src)],
                                   check=True, capture_output=True, timeout=60)
                    os.replace(out, so)
            except (OSError, subprocess.SubprocessError):
                continue
        try:
            _LIB = ctypes.CDLL(str(so))
            return _LIB
        except OSError:
            continue
    return None


def install(uc, regions, read_only=()) -> tuple[Counter, object] | None:
    """Add the native block hook to ``uc``; ``regions`` = [(base, size, host_address)].

    ``read_only``: indexes of regions whose bytes never change once emulation starts
    (flash): their blocks' instruction counts are decoded once and kept in a table indexed
    by the block's address (a block of the same start and size in unchanging memory has
    the same instructions), about 10 ns per executed block less than decoding every time.
    Regions with the same host memory and size share one table.

    Returns ``(counter, keepalive)`` or ``None`` when the library is unavailable.
    """
    from unicorn import UC_HOOK_BLOCK
    from unicorn.unicorn_py3.unicorn import uclib

    lib = load()
    if lib is None:
        return None
    c = Counter()
    c.nregions = len(regions)
    tables: dict = {}
    for i, (base, size, ptr) in enumerate(regions):
        c.base[i], c.size[i], c.mem[i] = base, size, ptr
        if i in read_only:
            t = tables.setdefault((ptr, size), (ctypes.c_uint32 * (size // 2))())
            c.bcache[i] = ctypes.addressof(t)
    c.emu_stop = ctypes.cast(uclib.uc_emu_stop, ctypes.c_void_p).value
    fn = ctypes.cast(lib.muembed_block_hook, ctypes.c_void_p)
    hh = ctypes.c_size_t()
    err = uclib.uc_hook_add(uc._uch, ctypes.byref(hh), UC_HOOK_BLOCK, fn,
                            ctypes.cast(ctypes.pointer(c), ctypes.c_void_p), 1, 0)
    if err != 0:
        return None
    return c, (fn, hh, lib, tables)


def install_code_hook(uc, counter: Counter, begin: int, end: int):
    """Native ``UC_HOOK_CODE`` on ``begin..end``: records each instruction's address in
    ``counter.insn_pc`` (and the block mark ``insn_before``). Returns a keepalive, or
    ``None`` when the library is unavailable."""
    from unicorn import UC_HOOK_CODE
    from unicorn.unicorn_py3.unicorn import uclib

    lib = load()
    if lib is None:
        return None
    fn = ctypes.cast(lib.muembed_code_hook, ctypes.c_void_p)
    hh = ctypes.c_size_t()
    err = uclib.uc_hook_add(uc._uch, ctypes.byref(hh), UC_HOOK_CODE, fn,
                            ctypes.cast(ctypes.pointer(counter), ctypes.c_void_p),
                            ctypes.c_uint64(begin), ctypes.c_uint64(end))
    if err != 0:
        return None
    return fn, hh
