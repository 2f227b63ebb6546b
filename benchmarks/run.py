"""Run every benchmark of muembed, one after the other, and collect their results.

Each ``benchmarks/<topic>.py`` prints its figures and writes
``benchmarks/results/<topic>.json``. This runner starts each as its own process (so a
crash in one does not hide the others), shows its output live, and writes
``benchmarks/results/summary.json`` with every topic's exit code, wall time and results;
running some topics only updates theirs and keeps the others' last entries (each entry
says when it ran).

Usage: ``make bench`` (installs the ``bench`` extra first) or
``.venv/bin/python benchmarks/run.py [TOPIC ...]``.

Topics are the modules found here, among them ``identification_real`` (public DaISy
records: set ``MUEMBED_DAISY_DIR`` to the directory holding ``CD_player_arm.dat`` and
``winding.dat``, see ``benchmarks/data/README.md``; without it the topic says "skipped",
exits 0 and leaves the stored table as it is) and ``identification_realism`` (3-sigma
coverage under a wrong model structure on the realistic virtual laboratory).
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results"


def topics() -> list[str]:
    return sorted(p.stem for p in HERE.glob("*.py") if p.stem not in ("run", "__init__")
                  and not p.stem.startswith("_"))


def main(argv: list[str]) -> int:
    wanted = argv or topics()
    unknown = [t for t in wanted if t not in topics()]
    if unknown:
        print(f"benchmarks: error: unknown topic(s) {', '.join(unknown)}; "
              f"choose from {', '.join(topics())}", file=sys.stderr)
        return 2
    RESULTS.mkdir(exist_ok=True)
    summary: dict = {}
    try:
        old = json.loads((RESULTS / "summary.json").read_text())
        if isinstance(old, dict):
            summary = {t: v for t, v in old.items() if t in topics()}
    except (OSError, ValueError):
        pass
    for topic in wanted:
        print(f"=== benchmark {topic}", flush=True)
        t0 = time.perf_counter()
        rc = subprocess.call([sys.executable, str(HERE / f"{topic}.py")], cwd=HERE.parent)
        res_file = RESULTS / f"{topic}.json"
        res = json.loads(res_file.read_text()) if res_file.exists() else None
        summary[topic] = {"exit_code": rc, "wall_s": time.perf_counter() - t0,
                          "ran_at": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
                          "results": res}
        print(f"=== {topic}: exit {rc}, {summary[topic]['wall_s']:.1f} s", flush=True)
    tmp = RESULTS / ".summary.json.tmp"
    tmp.write_text(json.dumps(summary, indent=2) + "\n")
    tmp.replace(RESULTS / "summary.json")
    failed = [t for t in wanted if summary[t]["exit_code"] != 0]
    if failed:
        print(f"benchmarks: {len(failed)} failed: {', '.join(failed)}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
