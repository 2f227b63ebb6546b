"""UART (the Due's programming-port serial line): an instant, flow-controlled line.

A byte written by the host is in ``UART_RHR`` as soon as the previous one was read;
``UART_THR`` bytes leave at once; no overrun can happen. Polling an empty receiver
(``UART_SR`` with RXRDY clear, 8 reads in a row with no RHR read or THR write between)
means the MCU waits for the host: the core's run loop returns ``"rx-wait"``.

The line state (enables, RHR, the poll counter, the receive queue and the transmit
buffer) lives in a ctypes structure (:class:`muembed.host.emu._blockcount.UartState`) so
that the three registers a PIL step touches about 100 times (SR, RHR, THR) can be served
by a small native MMIO callback without a Python call (:mod:`muembed.host.emu._blockcount`);
this class implements the very same rules in Python for every other access, for the
fallback without a host C compiler, and whenever the native path declines (clock off,
transmitter disabled, transmit buffer full, not an aligned word access). The host side
fills the receive queue and drains the transmit buffer between ``emu_start`` calls.
"""

from __future__ import annotations

import ctypes

from muembed.host.emu import _blockcount
from muembed.host.emu.sam3x import regs as R
from muembed.host.emu.sam3x.peripheral import Peripheral

#: the UART_IER/IDR bits the model keeps in UART_IMR (bits 0..12 but 2; this keeps the
#: reserved bits 8 and 10 too, a superset of the datasheet's interrupt sources that the
#: firmware never sets)
IMR_BITS = 0x1FFB

TX_CAPACITY = 4096
RX_CAPACITY = 4096
RX_POLLS_BEFORE_WAIT = 8


class Uart(Peripheral):
    """UART registers on the shared line state ``self.s``."""

    name = "UART"
    irq = R.ID_UART

    def __init__(self, chip):
        s = self.s = _blockcount.UartState()
        self._rxbuf = ctypes.create_string_buffer(RX_CAPACITY)
        self._txbuf = ctypes.create_string_buffer(TX_CAPACITY)
        s.rx = ctypes.cast(self._rxbuf, ctypes.c_void_p)
        s.rx_cap = RX_CAPACITY
        s.tx = ctypes.cast(self._txbuf, ctypes.c_void_p)
        s.tx_cap = TX_CAPACITY
        self.tx_out = bytearray()            # bytes sent on UTXD, not yet taken by the host
        self._s_addr = ctypes.addressof(s)
        self._native_line = None             # decided at the first native_line() call
        super().__init__(chip)

    def reset(self) -> None:
        s = self.s
        self.drain_tx()                      # what was sent before the reset stays sent
        s.clk = s.rxen = s.txen = s.rhr = s.starve = 0
        s.rx_pos = s.rx_end = 0              # bytes in flight to the UART are lost
        self.imr = 0
        self.mr = 0
        self.brgr = 0

    def on_clocks(self, pcsr: int) -> None:
        self.s.clk = (pcsr >> R.ID_UART) & 1

    def define_registers(self) -> None:
        self.reg(R.UART_CR, "UART_CR", None, self._cr_w)
        self.reg(R.UART_MR, "UART_MR", lambda: self.mr, self._mr_w)
        self.mask_regs(R.UART_IER, ("UART_IER", "UART_IDR", "UART_IMR"), IMR_BITS)
        self.reg(R.UART_SR, "UART_SR", self._sr_r, None)
        self.reg(R.UART_RHR, "UART_RHR", self._rhr_r, None)
        self.reg(R.UART_THR, "UART_THR", None, self._thr_w)

        def brgr_w(v):
            self.brgr = v & R.UART_BRGR_CD_MASK

        self.reg(R.UART_BRGR, "UART_BRGR", lambda: self.brgr, brgr_w)

    # --- registers
    def _cr_w(self, v: int) -> None:
        self.chip.clocked(R.ID_UART, "UART_CR")
        s = self.s
        if v & R.UART_CR_RXEN:
            s.rxen = 1
        if v & R.UART_CR_RXDIS:
            s.rxen = 0
        if v & R.UART_CR_TXEN:
            s.txen = 1
        if v & R.UART_CR_TXDIS:
            s.txen = 0
        if v & R.UART_CR_RSTRX:              # receiver reset, holding register empty
            s.rxen = 0
        if v & R.UART_CR_RSTTX:
            s.txen = 0

    def _mr_w(self, v: int) -> None:
        self.chip.clocked(R.ID_UART, "UART_MR")
        if v & R.UART_MR_CHMODE_MASK:
            self.chip.fail("UART_MR.CHMODE other than normal is not modelled")
        self.mr = v

    def status(self) -> int:
        """UART_SR without the side effects of a firmware read."""
        s = self.s
        sr = 0
        if s.rxen and s.rx_pos < s.rx_end:
            sr |= R.UART_SR_RXRDY
        if s.txen:
            sr |= R.UART_SR_TXRDY | R.UART_SR_TXEMPTY
        return sr

    def _sr_r(self) -> int:
        s = self.s
        if not s.clk:
            self.chip.clocked(R.ID_UART, "UART_SR")
        sr = self.status()
        if not sr & R.UART_SR_RXRDY:
            # polling an empty receiver: after a few polls the MCU is waiting for the host
            s.starve += 1
            if s.starve >= RX_POLLS_BEFORE_WAIT:
                self.chip.host_wait()
        return sr

    def _rhr_r(self) -> int:
        s = self.s
        if not s.clk:
            self.chip.clocked(R.ID_UART, "UART_RHR")
        s.starve = 0
        if s.rx_pos < s.rx_end and s.rxen:
            s.rhr = self._rxbuf[s.rx_pos][0]
            s.rx_pos += 1
        return s.rhr

    def _thr_w(self, v: int) -> None:
        s = self.s
        if not s.clk:
            self.chip.clocked(R.ID_UART, "UART_THR")
        s.starve = 0
        if not s.txen:
            self.chip.fail("UART_THR written while the transmitter is disabled")
            return
        self.drain_tx()
        self.tx_out.append(v & 0xFF)

    def pending_lines(self) -> int:
        return (1 << R.ID_UART) if self.status() & self.imr else 0

    def on_host_wait(self) -> bool:
        self.s.starve = 0
        return self.s.rx_pos < self.s.rx_end

    def native_mmio(self, counter):
        return self.native_offer(self.s, R.UART_BASE & ~0xFFF, "muembed_uart_read",
                                 "muembed_uart_write", counter)

    def native_line(self):
        if self._native_line is None:
            self._native_line = (_blockcount.load() is not None
                                 and not _blockcount.native_mmio_disabled())
        return (self._s_addr, self.imr) if self._native_line else None

    # --- the host's side of the line
    def drain_tx(self) -> bytearray:
        """Move the transmit buffer's bytes to :attr:`tx_out`; return it."""
        s = self.s
        if s.tx_len:
            self.tx_out += ctypes.string_at(self._txbuf, s.tx_len)
            s.tx_len = 0
        return self.tx_out

    def host_write(self, data: bytes) -> bool:
        """Queue bytes on URXD; ``False`` (dropped) while the receiver is disabled."""
        s = self.s
        if not s.rxen:
            return False
        n = len(data)
        if s.rx_end + n > len(self._rxbuf):
            left = self._rxbuf.raw[s.rx_pos:s.rx_end]
            if len(left) + n > len(self._rxbuf):
                self._rxbuf = ctypes.create_string_buffer(2 * (len(left) + n))
                s.rx = ctypes.cast(self._rxbuf, ctypes.c_void_p)
                s.rx_cap = len(self._rxbuf)
            ctypes.memmove(self._rxbuf, left, len(left))
            s.rx_pos, s.rx_end = 0, len(left)
        ctypes.memmove(ctypes.addressof(self._rxbuf) + s.rx_end, bytes(data), n)
        s.rx_end += n
        return True

    def rx_waiting(self) -> int:
        """Bytes the host sent that the MCU has not read yet."""
        return self.s.rx_end - self.s.rx_pos

    def rx_bytes(self) -> bytes:
        """Those bytes."""
        return self._rxbuf.raw[self.s.rx_pos:self.s.rx_end]
