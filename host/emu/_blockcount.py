"""Native Unicorn callbacks: what the Unicorn SAM3X8E model does per translation block,
per hot register access and per PIL wake-up, in C (written here because neither unicorn
nor any other library offers it: Unicorn has no instruction counter, no way to run an
M-profile exception entry without Python in between, and its own TLB setting makes every
store to SRAM slow).

The module compiles its C source once with the host C compiler (cached by source hash)
and loads it with ctypes; the Python side shares plain structures with it:

- the **block hook** (a Python ``UC_HOOK_BLOCK`` callback costs about 1.5 us a block, which
  for the ~2,000 blocks of one PIL step limits PIL to ~250 steps/s): stop at a deadline,
  otherwise add the block's instruction count (the Thumb-2 length rule on the block's
  bytes, kept in a 32 KiB table by address for flash blocks) to the counter (:class:`Counter`);
- the **UART** status, receive and transmit holding registers (``UART_SR``, ``UART_RHR``,
  ``UART_THR``: about 100 accesses per PIL step, each a ~2 us ctypes callback into Python
  otherwise) from :class:`UartState`, by the same rules as
  :class:`muembed.host.emu.sam3x.uart.Uart`; every access it does not serve goes to the
  page's Python callbacks;
- the **DWT_CYCCNT read** while the counter runs (:class:`DwtState`, kept current by
  :class:`muembed.host.emu.sam3x.dwt.Dwt`), exact to the instruction as
  ``Chip.access_icount``; the **exception-return hook** (``UC_HOOK_INTR``; any other CPU
  exception goes to Python);
- the **virtual-TLB fill** (SRAM without execute permission until code runs there: see
  the comment at ``muembed_tlb_fill``);
- the **PIL wake-up** (``muembed_fast_wake``, :class:`FastWake`): ``cpsie i``, the UART
  exception's entry, its handler, the return and the thread's run to its next stop in one
  call, as the model's run loop would take them turn by turn; it declines (and Python takes
  the turns) whenever anything else is pending, due or different.

If no C compiler is available (or ``MUEMBED_EMU_PYHOOK=1``), :func:`load` returns ``None``
and the emulator falls back to the Python hook and Python registers: same counts, same
UART traffic, slower. ``MUEMBED_EMU_PYMMIO=1`` keeps the native block hook but serves the
UART and DWT registers in Python, ``MUEMBED_EMU_NOFAST=1`` leaves the wake-up to the
Python turns (for tests comparing them).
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

# libunicorn's enum values the C side needs (from the binding, so they cannot drift)
from unicorn import UC_CTL_IO_WRITE as _UC_CTL_IO_WRITE  # noqa: E402
from unicorn import UC_CTL_TLB_FLUSH as _UC_CTL_TLB_FLUSH  # noqa: E402
from unicorn import UC_MEM_FETCH as _UC_MEM_FETCH  # noqa: E402
from unicorn import UC_PROT_ALL as _UC_PROT_ALL  # noqa: E402
from unicorn import UC_PROT_READ as _UC_PROT_READ  # noqa: E402
from unicorn import UC_PROT_WRITE as _UC_PROT_WRITE  # noqa: E402

from muembed.host.emu.sam3x import regs as _R  # noqa: E402

_UC_PROT_RW = _UC_PROT_READ | _UC_PROT_WRITE

#: entries of the native hook's block-count cache (a power of two)
BCACHE_SIZE = 4096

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
#define REASON_EXC_RETURN {REASON_EXC_RETURN}
#define SRAM_LO 0x{_R.SRAM_BASE:08X}u
#define SRAM_HI 0x{_R.SRAM_BASE + _R.SRAM_SIZE:08X}u
#define SRAM0_LO 0x{_R.SRAM0_ALIAS_BASE:08X}u
#define SRAM0_HI 0x{_R.SRAM0_ALIAS_BASE + _R.SRAM0_ALIAS_SIZE:08X}u
#define UC_MEM_FETCH_ {_UC_MEM_FETCH}
#define UC_PROT_ALL_ {_UC_PROT_ALL}u
#define UC_PROT_RW_ {_UC_PROT_RW}u
#define UC_CTL_TLB_FLUSH_WRITE {(_UC_CTL_IO_WRITE << 30) | _UC_CTL_TLB_FLUSH}
#define BCACHE_SIZE {BCACHE_SIZE}u
#define INTNO_EXC_RETURN 8u
#define DWT_CYCCNT_OFF 0x{_R.DWT_CYCCNT & 0xFFF:03X}u
#define CPSIE_I_OPCODE 0xB662u
#define XPSR_T 0x01000000u
#define XPSR_STKALIGN 0x00000200u
#define XPSR_IT_MASK 0x0600FC00u
#define CONTROL_SPSEL 0x2u
#define EXC_RETURN_THREAD_MSP 0xFFFFFFF9u
"""

C_SOURCE = _C_CONSTANTS + r"""
#include <stddef.h>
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
    uint64_t ro[4];               /* region r never changes (its blocks' counts cached) */
    uint64_t py_calls;            /* Python callbacks from libunicorn (they may change state) */
    uint64_t precise_code;        /* insn_pc/insn_before are kept by the code hook */
    /* instruction counts of blocks in read-only regions: direct-mapped by address, 32 KiB
       (a table over the whole flash missed the CPU caches) */
    struct { uint32_t addr, size_n; } bcache[BCACHE_SIZE];
} counter_t;

/* the Thumb-2 length rule over code bytes: instructions in [p, p + size) */
static uint32_t thumb_count(const uint8_t *p, uint64_t size)
{
    uint32_t n = 0, i = 0;
    while (i + 1u < size) {
        i += (p[i + 1u] >> 3) >= 0x1Du ? 4u : 2u;
        n++;
    }
    return n;
}

/* host address of guest [addr, addr + size) in one of the counter's regions, or 0 */
static const uint8_t *host_ptr(const counter_t *c, uint64_t addr, uint64_t size)
{
    uint64_t r;
    for (r = 0; r < c->nregions; r++) {
        if (addr >= c->base[r] && addr + size <= c->base[r] + c->size[r]) {
            return c->mem[r] + (addr - c->base[r]);
        }
    }
    return 0;
}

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
    uint32_t n = 0;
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
    } else if (c->ro[r] && size < 0x10000u) {
        uint32_t i = ((uint32_t)address >> 1) & (BCACHE_SIZE - 1u);
        uint32_t key = (size << 16);
        if (c->bcache[i].addr == (uint32_t)address && (c->bcache[i].size_n & 0xFFFF0000u) == key
                && c->bcache[i].size_n) {
            n = c->bcache[i].size_n & 0xFFFFu;
        } else {
            n = thumb_count(p, size);
            c->bcache[i].addr = (uint32_t)address;
            c->bcache[i].size_n = key | n;
        }
    } else {
        n = thumb_count(p, size);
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

/* Unicorn's virtual-TLB fill (UC_TLB_VIRTUAL): identity mapping with all permissions,
   except that SRAM is filled without execute permission until the CPU first fetches an
   instruction from it. libunicorn keeps every store to a page whose TLB entry allows
   execution on its slow path (its self-modifying-code check: about 60 ns a store against
   5 ns), and the M-profile default memory map makes SRAM executable, so without this
   every stack push and byte store of the firmware is slow. At the first fetch from SRAM
   (code copied there, the fault tests' injected loops) the fill switches to all
   permissions for SRAM too and flushes the TLB, so from then on every SRAM store is checked
   against translated code again: the exact semantics, at the old speed. The memory map's
   own permissions and the unmapped-access hooks apply behind it. */
typedef struct { uint64_t paddr; uint32_t perms; } tlb_entry_t;
typedef int (*ctl_fn)(void *uc, int control, ...);
typedef struct { ctl_fn ctl; uint64_t sram_exec; uint64_t fills; } tlb_t;
int muembed_tlb_fill(void *uc, uint64_t addr, int type, tlb_entry_t *e, void *ud)
{
    tlb_t *t = (tlb_t *)ud;
    int sram = (addr >= SRAM_LO && addr < SRAM_HI) || (addr >= SRAM0_LO && addr < SRAM0_HI);
    t->fills++;
    e->paddr = addr;
    e->perms = UC_PROT_ALL_;
    if (sram && !t->sram_exec) {
        if (type == UC_MEM_FETCH_) {
            t->sram_exec = 1;               /* code in SRAM: back to exact store checks */
            t->ctl(uc, UC_CTL_TLB_FLUSH_WRITE);
        } else {
            e->perms = UC_PROT_RW_;
        }
    }
    return 1;
}

/* UC_HOOK_INTR: the exception return (a branch to EXC_RETURN) stops with its reason;
   any other CPU exception goes to the model's Python handler */
typedef void (*intr_fn)(void *uc, uint32_t intno, void *ud);
typedef struct { counter_t *ctr; intr_fn py_intr; } intr_t;
void muembed_intr_hook(void *uc, uint32_t intno, void *ud)
{
    intr_t *h = (intr_t *)ud;
    if (intno == INTNO_EXC_RETURN) {
        h->ctr->stopping = 1;
        h->ctr->reason = REASON_EXC_RETURN;
        h->ctr->emu_stop(uc);
        return;
    }
    h->ctr->py_calls++;
    h->py_intr(uc, intno, 0);
}

/* DWT page: DWT_CYCCNT read while the counter runs and the code hook has marked the
   accessing instruction in the current block (as chip.access_icount()); everything else
   to Python */
typedef struct {
    counter_t *ctr;
    uint64_t running, cyc_base;
    mmio_read_fn py_read;
    mmio_write_fn py_write;
    uint64_t native_reads;
} dwt_t;

uint64_t muembed_dwt_read(void *uc, uint64_t off, unsigned size, void *ud)
{
    dwt_t *d = (dwt_t *)ud;
    counter_t *c = d->ctr;
    if (off == DWT_CYCCNT_OFF && size == 4u && d->running && c->precise_code
            && c->insn_before == c->blk_before
            && c->insn_pc >= c->blk_addr && c->insn_pc < c->blk_addr + 4096u) {
        const uint8_t *p = host_ptr(c, c->blk_addr, c->insn_pc - c->blk_addr);
        if (p) {
            uint64_t before = c->blk_before + thumb_count(p, c->insn_pc - c->blk_addr);
            d->native_reads++;
            return (before - d->cyc_base) & 0xFFFFFFFFu;
        }
    }
    c->py_calls++;
    return d->py_read(uc, off, size, 0);
}

void muembed_dwt_write(void *uc, uint64_t off, unsigned size, uint64_t value, void *ud)
{
    dwt_t *d = (dwt_t *)ud;
    d->ctr->py_calls++;
    d->py_write(uc, off, size, value, 0);
}

/* One PIL wake-up in one call: the MCU sleeps in `cpsid i; wfi; cpsie i` with the UART
   interrupt pending (held by PRIMASK) and nothing else going on. Does what the model's run
   loop would do, turn by turn: execute the `cpsie i`, take the UART exception (stacking as
   Chip._enter_exception), run the handler to its exception return, unstack (as
   Chip._return_from_exception), run the thread to its next stop. It returns to Python as
   soon as anything differs from that path; the return value says how far it got:
     0 nothing done (a precondition failed), 2 the handler ran but did not end in an
     exception return (or a Python callback ran), 3 returned from the handler, the thread
     not run (an event or the cycle limit is due, bytes were sent, the line is still
     pending), 4 the thread ran too. `err` holds the last emu_start's uc_err. */
typedef int (*reg_fn)(void *uc, int regid, void *value);
typedef int (*start_fn)(void *uc, uint64_t begin, uint64_t until, uint64_t timeout,
                        size_t count);
enum { R_PC, R_PRIMASK, R_BASEPRI, R_XPSR, R_SP, R_R0, R_R1, R_R2, R_R3, R_R12, R_LR,
       R_CONTROL, R_MSP, R_COUNT };
typedef struct {
    counter_t *ctr;
    uart_t *uart;
    reg_fn reg_read, reg_write;
    start_fn emu_start;
    int32_t reg[R_COUNT];
    uint64_t sram_base[2], sram_size[2];
    uint8_t *sram;
    uint64_t vtor, exc, uart_imr;
    uint64_t event_at;        /* icount at which the next event or the cycle limit is due */
    uint64_t slice;
    int64_t err;
} fast_t;

/* little-endian words in guest memory (whatever the host's byte order) */
static uint32_t get32(const uint8_t *p)
{
    return (uint32_t)p[0] | ((uint32_t)p[1] << 8) | ((uint32_t)p[2] << 16)
        | ((uint32_t)p[3] << 24);
}

static void put32(uint8_t *p, uint32_t v)
{
    p[0] = (uint8_t)v;
    p[1] = (uint8_t)(v >> 8);
    p[2] = (uint8_t)(v >> 16);
    p[3] = (uint8_t)(v >> 24);
}

static uint32_t rd(fast_t *f, void *uc, int i)
{
    uint32_t v = 0;
    f->reg_read(uc, f->reg[i], &v);
    return v;
}

static void wr(fast_t *f, void *uc, int i, uint32_t v)
{
    f->reg_write(uc, f->reg[i], &v);
}

static uint8_t *sram_ptr(fast_t *f, uint64_t addr, uint64_t size)
{
    int r;
    for (r = 0; r < 2; r++) {
        if (addr >= f->sram_base[r] && addr + size <= f->sram_base[r] + f->sram_size[r]) {
            return f->sram + (addr - f->sram_base[r]);
        }
    }
    return 0;
}

static void run_to(fast_t *f, void *uc, uint32_t pc)
{
    counter_t *c = f->ctr;
    uint64_t ic = c->icount, target = ic + f->slice, ev = f->event_at;
    if (ev != UINT64_MAX) {
        uint64_t t = ev > ic + 1u ? ev : ic + 1u;
        if (t < target) target = t;
    }
    c->deadline = target;
    c->reason = 0;
    c->stopping = 0;
    f->err = f->emu_start(uc, (uint64_t)(pc | 1u), 0, 0, 0);
}

static int uart_pending(const uart_t *u, uint64_t imr)
{
    uint32_t sr = 0;
    if (u->rxen && u->rx_pos < u->rx_end) sr |= UART_SR_RXRDY;
    if (u->txen) sr |= UART_SR_TXRDY | UART_SR_TXEMPTY;
    return (sr & imr) != 0;
}

int muembed_fast_wake(void *uc, fast_t *f)
{
    counter_t *c = f->ctr;
    uart_t *u = f->uart;
    uint32_t pc = rd(f, uc, R_PC), xpsr = rd(f, uc, R_XPSR), sp, vec, frame[8];
    uint64_t py0, tx0;
    const uint8_t *code = host_ptr(c, pc, 2);
    const uint8_t *vp;
    uint8_t *stk;
    /* preconditions: at `cpsie i` with PRIMASK set, BASEPRI clear, not in an IT block,
       thread mode on the main stack, one instruction before anything is due */
    if (!code || (uint32_t)(code[0] | (code[1] << 8)) != CPSIE_I_OPCODE) return 0;
    if (!(rd(f, uc, R_PRIMASK) & 1u) || rd(f, uc, R_BASEPRI) || (xpsr & XPSR_IT_MASK)) return 0;
    if (rd(f, uc, R_CONTROL) & CONTROL_SPSEL) return 0;
    if (f->event_at != UINT64_MAX && c->icount + 1u >= f->event_at) return 0;
    sp = rd(f, uc, R_SP);
    xpsr |= XPSR_T;
    {
        uint32_t s2 = sp, x2 = xpsr;
        if (s2 & 4u) { s2 -= 4u; x2 |= XPSR_STKALIGN; }
        s2 -= 32u;
        stk = sram_ptr(f, s2, 32);
        vp = host_ptr(c, f->vtor + 4u * f->exc, 4);
        if (!stk || !vp) return 0;
        vec = get32(vp);
        if (!(vec & 1u)) return 0;
        sp = s2;
        xpsr = x2;
    }
    /* cpsie i: one instruction, the block marks as the hook would set them */
    wr(f, uc, R_PRIMASK, 0u);
    pc += 2u;
    c->blk_addr = pc - 2u;
    c->blk_before = c->icount;
    c->icount += 1u;
    /* exception entry (the stacked pc is the next instruction) */
    frame[0] = rd(f, uc, R_R0); frame[1] = rd(f, uc, R_R1); frame[2] = rd(f, uc, R_R2);
    frame[3] = rd(f, uc, R_R3); frame[4] = rd(f, uc, R_R12); frame[5] = rd(f, uc, R_LR);
    frame[6] = pc & ~1u; frame[7] = xpsr;
    {
        int i;
        for (i = 0; i < 8; i++) put32(&stk[4 * i], frame[i]);
    }
    wr(f, uc, R_MSP, sp);
    wr(f, uc, R_LR, EXC_RETURN_THREAD_MSP);
    wr(f, uc, R_XPSR, XPSR_T | (uint32_t)f->exc);
    wr(f, uc, R_PC, vec & ~1u);
    /* the handler */
    py0 = c->py_calls;
    tx0 = u->tx_len;
    run_to(f, uc, vec & ~1u);
    if (f->err || c->reason != REASON_EXC_RETURN || c->py_calls != py0
            || (rd(f, uc, R_PC) | 1u) != EXC_RETURN_THREAD_MSP) return 2;
    /* exception return */
    sp = rd(f, uc, R_MSP);
    stk = sram_ptr(f, sp, 32);
    if (!stk) return 2;
    {
        int i;
        for (i = 0; i < 8; i++) frame[i] = get32(&stk[4 * i]);
    }
    sp += 32u + ((frame[7] & XPSR_STKALIGN) ? 4u : 0u);
    wr(f, uc, R_R0, frame[0]); wr(f, uc, R_R1, frame[1]); wr(f, uc, R_R2, frame[2]);
    wr(f, uc, R_R3, frame[3]); wr(f, uc, R_R12, frame[4]); wr(f, uc, R_LR, frame[5]);
    wr(f, uc, R_MSP, sp);
    wr(f, uc, R_XPSR, frame[7] & ~XPSR_STKALIGN);
    wr(f, uc, R_PC, frame[6] & ~1u);
    if (u->tx_len != tx0 || uart_pending(u, f->uart_imr)
            || (f->event_at != UINT64_MAX && c->icount >= f->event_at)) return 3;
    /* the thread, to its next stop */
    run_to(f, uc, frame[6] & ~1u);
    return 4;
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
                ("ro", ctypes.c_uint64 * 4), ("py_calls", ctypes.c_uint64),
                ("precise_code", ctypes.c_uint64),
                ("bcache", ctypes.c_uint32 * (2 * BCACHE_SIZE))]


class IntrState(ctypes.Structure):
    """The native interrupt hook's data: the counter and the Python handler for the rest."""

    _fields_ = [("ctr", ctypes.c_void_p), ("py_intr", ctypes.c_void_p)]


class DwtState(ctypes.Structure):
    """DWT_CYCCNT state mirrored for the native read (:class:`...sam3x.dwt.Dwt` keeps it)."""

    _fields_ = [("ctr", ctypes.c_void_p), ("running", ctypes.c_uint64),
                ("cyc_base", ctypes.c_uint64), ("py_read", ctypes.c_void_p),
                ("py_write", ctypes.c_void_p), ("native_reads", ctypes.c_uint64)]


#: register order of FastWake.reg (the C enum)
FAST_REGS = ("PC", "PRIMASK", "BASEPRI", "XPSR", "SP", "R0", "R1", "R2", "R3", "R12", "LR",
             "CONTROL", "MSP")


class FastWake(ctypes.Structure):
    """Inputs and outputs of ``muembed_fast_wake`` (see the C source)."""

    _fields_ = [("ctr", ctypes.c_void_p), ("uart", ctypes.c_void_p),
                ("reg_read", ctypes.c_void_p), ("reg_write", ctypes.c_void_p),
                ("emu_start", ctypes.c_void_p), ("reg", ctypes.c_int32 * len(FAST_REGS)),
                ("sram_base", ctypes.c_uint64 * 2), ("sram_size", ctypes.c_uint64 * 2),
                ("sram", ctypes.c_void_p), ("vtor", ctypes.c_uint64), ("exc", ctypes.c_uint64),
                ("uart_imr", ctypes.c_uint64), ("event_at", ctypes.c_uint64),
                ("slice", ctypes.c_uint64), ("err", ctypes.c_int64)]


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


def _hook_add(uc, kind: int, lib, symbol: str, data, begin: int = 1, end: int = 0):
    """Register the library's C function ``symbol`` as a libunicorn hook of ``kind`` with
    ``data`` (a ctypes structure, or ``None``) as its user data on ``begin..end``;
    ``(function, handle)`` to keep alive, or ``None`` when libunicorn refuses."""
    from unicorn.unicorn_py3.unicorn import uclib

    fn = ctypes.cast(getattr(lib, symbol), ctypes.c_void_p)
    hh = ctypes.c_size_t()
    ud = None if data is None else ctypes.cast(ctypes.pointer(data), ctypes.c_void_p)
    err = uclib.uc_hook_add(uc._uch, ctypes.byref(hh), kind, fn, ud,
                            ctypes.c_uint64(begin), ctypes.c_uint64(end))
    return None if err != 0 else (fn, hh)


def install(uc, regions, read_only=()) -> tuple[Counter, object] | None:
    """Add the native block hook to ``uc``; ``regions`` = [(base, size, host_address)].

    ``read_only``: indexes of regions whose bytes never change once emulation starts
    (flash): their blocks' instruction counts are decoded once and kept in a small
    direct-mapped table keyed by the block's address and size (a block of the same start
    and size in unchanging memory has the same instructions), about 10 ns per executed
    block less than decoding every time.

    Returns ``(counter, keepalive)`` or ``None`` when the library is unavailable.
    """
    from unicorn import UC_HOOK_BLOCK
    from unicorn.unicorn_py3.unicorn import uclib

    lib = load()
    if lib is None:
        return None
    c = Counter()
    c.nregions = len(regions)
    for i, (base, size, ptr) in enumerate(regions):
        c.base[i], c.size[i], c.mem[i] = base, size, ptr
        c.ro[i] = int(i in read_only)
    c.emu_stop = ctypes.cast(uclib.uc_emu_stop, ctypes.c_void_p).value
    keep = _hook_add(uc, UC_HOOK_BLOCK, lib, "muembed_block_hook", c)
    return None if keep is None else (c, (*keep, lib))


def install_intr_hook(uc, counter: Counter, py_intr):
    """Native ``UC_HOOK_INTR``: the exception return stops natively (with
    ``REASON_EXC_RETURN``), every other CPU exception calls ``py_intr(uc, intno, None)``.
    Returns a keepalive, or ``None`` when the library is unavailable."""
    from unicorn import UC_HOOK_INTR

    lib = load()
    if lib is None:
        return None

    def cb(_h, intno, _ud):
        try:
            py_intr(uc, intno, None)
        except Exception:  # noqa: BLE001 - the handler records its own errors
            counter.stopping = 1

    cfn = ctypes.CFUNCTYPE(None, ctypes.c_void_p, ctypes.c_uint32, ctypes.c_void_p)(cb)
    st = IntrState()
    st.ctr = ctypes.cast(ctypes.pointer(counter), ctypes.c_void_p)
    st.py_intr = ctypes.cast(cfn, ctypes.c_void_p)
    keep = _hook_add(uc, UC_HOOK_INTR, lib, "muembed_intr_hook", st)
    return None if keep is None else (*keep, cfn, st)


class TlbState(ctypes.Structure):
    """The TLB fill's state: ``sram_exec`` (an instruction was fetched from SRAM), ``fills``."""

    _fields_ = [("ctl", ctypes.c_void_p), ("sram_exec", ctypes.c_uint64),
                ("fills", ctypes.c_uint64)]


def install_tlb_fill(uc):
    """Switch ``uc`` to Unicorn's virtual TLB with the native fill above (SRAM without
    execute permission until code runs there, so stores to it take the fast path). Returns
    ``(state, keepalive)``, or ``None`` (nothing changed) when the library is unavailable."""
    from unicorn import UC_HOOK_TLB_FILL, UC_TLB_VIRTUAL
    from unicorn.unicorn_py3.unicorn import uclib

    lib = load()
    if lib is None:
        return None
    st = TlbState()
    st.ctl = ctypes.cast(uclib.uc_ctl, ctypes.c_void_p)
    uc.ctl_set_tlb_mode(UC_TLB_VIRTUAL)
    keep = _hook_add(uc, UC_HOOK_TLB_FILL, lib, "muembed_tlb_fill", st)
    if keep is None:
        raise RuntimeError("uc_hook_add(UC_HOOK_TLB_FILL) failed")
    return st, keep


def install_code_hook(uc, counter: Counter, begin: int, end: int):
    """Native ``UC_HOOK_CODE`` on ``begin..end``: records each instruction's address in
    ``counter.insn_pc`` (and the block mark ``insn_before``). Returns a keepalive, or
    ``None`` when the library is unavailable."""
    from unicorn import UC_HOOK_CODE

    lib = load()
    if lib is None:
        return None
    return _hook_add(uc, UC_HOOK_CODE, lib, "muembed_code_hook", counter, begin, end)
