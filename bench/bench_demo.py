"""The demo, timed: `v2imap demo` as a user runs it, and every stage's figures from its
``summary.json``.

The demo simulates seed 0 (30 frames; the ``fourway`` world, whose seeds 0–75 the detector,
the fusion and the localizer were tuned on) and runs every stage on it against the
simulator's exact ground truth. The whole command is timed as a process (wall and CPU of the
child), with the numba kernels already cached by ``make install``.

Run: .venv/bin/python bench/bench_demo.py [--runs 2]
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
V2IMAP = Path(sys.executable).with_name("v2imap")


def run_demo(out: Path) -> tuple[float, float, dict]:
    """One ``v2imap demo -o out``: wall seconds, CPU seconds of the child, its summary."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    subprocess.run([str(V2IMAP), "-q", "demo", "-o", str(out), "--force"], check=True,
                   capture_output=True)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu, json.loads((out / "summary.json").read_text())


def main(argv: list[str] | None = None) -> str:
    from _report import table

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=2)
    args = ap.parse_args(argv)
    runs = []
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(args.runs):
            runs.append(run_demo(Path(tmp) / f"demo{k}"))
            print(f"run {k + 1}/{args.runs}: {runs[-1][0]:.1f} s wall", file=sys.stderr)
    walls = sorted(r[0] for r in runs)
    cpus = sorted(r[1] for r in runs)
    summary = runs[-1][2]
    rows = [["whole demo", "wall s / CPU s", f"{walls[0]:.1f}–{walls[-1]:.1f} / {cpus[0]:.0f}–{cpus[-1]:.0f} "
             f"({args.runs} runs); goal < 180 s wall"]]
    for st in summary["stages"]:
        rows.append([st["name"], "seconds", f"{st['seconds']:.2f}" + ("" if st["ok"] else " (failed)")])
        rows += [[st["name"], k, v] for k, v in st["metrics"].items()]
    md = (f"Seed {summary['seed']}, {summary['frames']} frames of the `fourway` world (a tuning "
          "world): every stage on the simulator, against its exact ground truth, as "
          "`v2imap demo` prints it (figures of the last run). The 30 frames of one seed move by "
          "a car or two with any detector or pose change.\n\n" + table(["stage", "figure", "value"], rows))
    print(md)
    return md


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from _report import record, variant

    record(variant("demo"), "The demo (`bench_demo.py`)", main())
