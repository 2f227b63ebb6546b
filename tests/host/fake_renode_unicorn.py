"""A ``renode`` stand-in that really runs the firmware: the Unicorn SAM3X8E model behind
Renode's command-line, monitor and UART-socket interface.

Understands exactly what host/emu/renode.py sends: ``-e '$bin=@ELF'``, ``-e '$port=N'``,
``-e 'include @...due.resc'``, ``--pid-file``; on stdin ``numbersMode Decimal``,
``sysbus.cpu AddHook 0xADDR "python"`` (the script is executed like Renode's block hook,
with ``cpu.ExecutedInstructions`` = instructions retired before the hooked instruction),
``sysbus.cpu RemoveHooksAt 0xADDR``, ``emulation SetGlobalQuantum "..."``, ``emulation
SetGlobalAdvanceImmediately true`` (accepted: the Unicorn model has no time slices),
``start``, ``sysbus.cpu ExecutedInstructions``, ``quit``. Anything else is printed as a
monitor error. Hooks added or removed while the firmware runs take effect on its next
instruction there (the model's translation cache is flushed for the address, as Renode
does). The repository root must be on PYTHONPATH.
"""

import os
import re
import socket
import sys
import threading
import time


def main(argv):
    from unicorn import UC_HOOK_CODE

    from muembed.host.emu.sam3x import thumb_instruction_count
    from muembed.host.emu.transport import UnicornTransport

    cmds = [argv[i + 1] for i, a in enumerate(argv) if a == "-e"]
    if "--pid-file" in argv:
        with open(argv[argv.index("--pid-file") + 1], "w") as fh:
            fh.write(str(os.getpid()))
    elf = next(c.split("=@", 1)[1] for c in cmds if c.startswith("$bin=@"))
    port = next(int(c.split("=", 1)[1]) for c in cmds if c.startswith("$port="))
    tr = UnicornTransport(elf.replace("\\ ", " "))
    emu = tr.emu
    lock = threading.Lock()

    class Cpu:
        @property
        def ExecutedInstructions(self):  # noqa: N802 - Renode's name
            pc = self.pc
            blk = emu._ctr.blk_addr
            if blk <= pc < blk + 4096:
                code = bytes(emu.uc.mem_read(blk, pc - blk))
                return emu._ctr.blk_before + thumb_instruction_count(code)
            return emu.icount

    cpu = Cpu()
    srv = socket.socket()
    srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    srv.bind(("127.0.0.1", port))
    srv.listen(1)
    print("Renode, version 1.15.1 (Unicorn-backed fake for muembed tests)", flush=True)
    conn = []
    threading.Thread(target=lambda: conn.append(srv.accept()[0]), daemon=True).start()
    stop = threading.Event()

    def bridge():
        while not conn:
            time.sleep(0.001)
        c = conn[0]
        c.setblocking(False)
        while not stop.is_set():
            try:
                data = c.recv(4096)
                if not data:
                    return
                with lock:
                    tr.write(data)
            except BlockingIOError:
                pass
            with lock:
                out = tr.read(4096, 0.001)
            if out:
                c.sendall(out)

    handles: dict[int, list] = {}
    for line in sys.stdin:
        line = line.strip()
        m = re.fullmatch(r'sysbus\.cpu AddHook (0x[0-9A-Fa-f]+) "(.*)"', line)
        rm = re.fullmatch(r"sysbus\.cpu RemoveHooksAt (0x[0-9A-Fa-f]+)", line)
        if m:
            code = compile(m.group(2), "hook", "exec")

            def hook(uc, address, size, _ud, code=code):
                cpu.pc = address
                exec(code, {"cpu": cpu, "self": cpu, "pc": address})

            a = int(m.group(1), 16)
            with lock:
                handles.setdefault(a, []).append(
                    emu.uc.hook_add(UC_HOOK_CODE, hook, None, a, a))
                emu.uc.ctl_remove_cache(a, a + 2)
        elif rm:
            a = int(rm.group(1), 16)
            with lock:
                for h in handles.pop(a, []):
                    emu.uc.hook_del(h)
                emu.uc.ctl_remove_cache(a, a + 2)
        elif line.startswith("emulation SetGlobal"):
            pass
        elif line == "start":
            threading.Thread(target=bridge, daemon=True).start()
        elif line == "sysbus.cpu ExecutedInstructions":
            with lock:
                print(f"(due) {emu.icount}", flush=True)
        elif line == "quit":
            stop.set()
            return 0
        elif line and line != "numbersMode Decimal":
            print(f"There was an error executing command '{line}'", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
