"""Compile and cache every numba kernel ahead of time: ``python -m v2imap._compile``.

numba compiles a kernel on its first call in a process; with ``cache=True`` it stores the
machine code beside the kernel's module (``__pycache__``, or under ``NUMBA_CACHE_DIR``), keyed
by the source file and the argument types, and a later process loads it in milliseconds
instead of compiling it for seconds. ``make install`` runs this module so that the first run
after installation is as fast as the second.

A kernel's cache entry is only found for the argument types it was compiled for, so the
warm-up does not call kernels with made-up arguments: it runs the product's own code paths on
a small simulated intersection (the demo's stages, pairwise registration with each neighbour
search, the scoring helpers), and every kernel is compiled with the types real runs give it.
It then lists each kernel module's kernels that are still uncompiled (a path the warm-up does
not take), and ``--check`` repeats the paths in a fresh process started in another directory,
reporting every kernel that compiled there instead of loading from the cache.

Exit status: 0 when every step ran (uncompiled kernels are reported, not fatal: they compile
on first use as before), 1 when a step failed or ``--check`` found a kernel that was not
loaded from the cache.
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from pathlib import Path

__all__ = ["KERNEL_MODULES", "warm_up", "kernels", "uncompiled", "cache_misses", "main"]

# Every module holding numba kernels (``@njit(cache=True)``).
KERNEL_MODULES: tuple[str, ...] = (
    "v2imap.io._pc2_kernels",
    "v2imap.maps._kernels",
    "v2imap.maps._score_kernels",
    "v2imap.maps._step_kernels",
    "v2imap.maps._dynamic_kernels",
    "v2imap.maps._gaussian_kernels",
    "v2imap.maps._voxel_filter_kernels",
    "v2imap.maps.mapping._ground_kernels",
    "v2imap.maps.localization._kernels",
    "v2imap.detect._kernels",
    "v2imap.detect._iou_numba",
    "v2imap.detect._kitti_numba",
    "v2imap.sim._render_numba",
    "v2imap.rig._kernels",
)


def kernels() -> Iterator[tuple[str, object]]:
    """``(qualified name, dispatcher)`` of every kernel in :data:`KERNEL_MODULES` that is
    called as a function (``inline="always"`` helpers are compiled into their callers)."""
    from numba.core.registry import CPUDispatcher

    for mod_name in KERNEL_MODULES:
        mod = importlib.import_module(mod_name)
        for name, obj in sorted(vars(mod).items()):
            if (isinstance(obj, CPUDispatcher) and obj.__module__ == mod_name
                    and obj.targetoptions.get("inline", "never") != "always"):
                yield f"{mod_name}.{name}", obj


def uncompiled() -> list[str]:
    """Kernels called from Python with no compiled signature in this process (helpers named
    ``_...`` that only other kernels call are compiled into those and not listed)."""
    return [name for name, d in kernels()
            if not d.signatures and not name.rsplit(".", 1)[1].startswith("_")]


def cache_misses() -> list[str]:
    """Kernels this process compiled instead of loading them from the cache."""
    return [name for name, d in kernels() if sum(d.stats.cache_misses.values())]


def _demo(tmp: Path) -> None:
    """Every demo stage on a short recording (simulator, bag IO, filters, map building,
    localization, calibration, detection, fusion, evaluation). A stage's quality verdict on so
    short a recording does not matter here, only that its code ran."""
    from v2imap.demo.runner import STAGES
    from v2imap.demo.stage import DemoContext

    ctx = DemoContext(out=tmp / "demo", seed=0, frames=8)
    Path(ctx.out).mkdir(parents=True, exist_ok=True)
    failed = []
    for name, stage in STAGES:
        try:
            stage(ctx)
        except Exception as exc:  # the later stages still compile their own kernels
            failed.append(f"{name}: {type(exc).__name__}: {exc}")
    if failed:
        raise RuntimeError("demo stages failed: " + "; ".join(failed))


def _registration(tmp: Path) -> None:
    """``v2imap register``'s path and the NDT variants (each neighbour search, the
    ndt_omp-compatible map, pose scoring) on two simulated sweeps."""
    import numpy as np

    from v2imap.core.geometry import invert_T
    from v2imap.filters import voxel_grid
    from v2imap.maps.ndt import NdtConfig, NdtMap, ndt_align, score_pose
    from v2imap.maps.registration import register_clouds
    from v2imap.sim import HDL32E, build_scenario, simulate_scan

    scn = build_scenario(seed=0, frames=6)
    rng = np.random.default_rng(0)
    scans = []
    for f in (0, 5):
        st = int(scn.stamps_ns[f])
        T = scn.roadside_T_world_lidar(st)
        scans.append((simulate_scan(scn.scene_at(st), T, HDL32E, rng, stamp_ns=st), T))
    (a, Ta), (b, Tb) = scans
    register_clouds(b.points_xyz, a.points_xyz, voxel=0.1, target_viewpoint=(0.0, 0.0, 0.0))
    src, tgt = voxel_grid(b, 0.1).points_xyz, voxel_grid(a, 0.1).points_xyz
    T0 = invert_T(Ta) @ Tb
    m = NdtMap.build(tgt, 1.0)
    for search in ("DIRECT1", "DIRECT7", "DIRECT26", "RADIUS"):
        ndt_align(src, m, init_T_target_source=T0, options=NdtConfig(neighbor_search=search))
    score_pose(src, m, T0)
    omp = NdtConfig.ndt_omp_compatible()
    ndt_align(src, NdtMap.build_ndt_omp_compatible(tgt, 1.0), init_T_target_source=T0,
              options=omp)


def _detection(tmp: Path) -> None:
    """The detection kernels the demo's small scenes do not reach: a box-overlap matrix large
    enough for the parallel kernel, the PointPillars pillarizer of the ONNX detector."""
    import numpy as np

    from v2imap.detect.iou import rect_intersection
    from v2imap.detect.onnx_detector import parse_model_config, pillarize

    rng = np.random.default_rng(0)
    rects = np.column_stack([rng.uniform(0, 50, (210, 2)), rng.uniform(1, 5, (210, 2)),
                             rng.uniform(-np.pi, np.pi, 210)])
    rect_intersection(rects, rects)
    cfg = parse_model_config({
        "point_cloud_range": [0.0, -8.0, -3.0, 16.0, 8.0, 1.0], "voxel_size": [0.5, 0.5, 4.0],
        "max_points_per_pillar": 8, "max_pillars": 200, "classes": ["Car"],
        "anchors": [{"class": "Car", "size": [4.0, 1.8, 1.6], "z": -1.6, "rotations": [0.0]}]})
    pts = np.column_stack([rng.uniform(-2, 18, 500), rng.uniform(-9, 9, 500),
                           rng.uniform(-4, 2, 500), rng.uniform(0, 1, 500)])
    pillarize(pts, cfg)


def _plan_rig(tmp: Path) -> None:
    """``v2imap plan-rig`` on a coarse grid of the built-in intersection, with few and with
    enough mount poses for the parallel point-count kernel."""
    from v2imap.cli import main

    for grid in ("6", "1"):
        main(["-q", "plan-rig", "--extent", "18", "--grid", grid, "--mount", "9,-9", "--no-poles",
              "--height", "5.5", "--sensor", "VLP-16", "--no-pictures", "-o", str(tmp / f"rig{grid}")])


STEPS: tuple[tuple[str, Callable[[Path], None]], ...] = (
    ("registration", _registration),
    ("detection", _detection),
    ("plan-rig", _plan_rig),
    ("demo stages", _demo),
)


def warm_up(*, quiet: bool = False) -> dict:
    """Run every warm-up step (each in a temporary folder) and return a report: per step its
    seconds or its error, the kernels left uncompiled, and where the cache lives."""
    report: dict = {"steps": {}, "errors": {}}
    with tempfile.TemporaryDirectory(prefix="v2imap-compile-") as tmp:
        for name, step in STEPS:
            t0 = time.perf_counter()
            try:
                step(Path(tmp))
            except Exception as exc:  # a failed step must not stop the others' compiles
                report["errors"][name] = f"{type(exc).__name__}: {exc}"
            report["steps"][name] = round(time.perf_counter() - t0, 2)
            if not quiet:
                state = report["errors"].get(name, "done")
                print(f"v2imap kernels: {name} {state} ({report['steps'][name]:.1f} s)",
                      file=sys.stderr, flush=True)
    report["uncompiled"] = uncompiled()
    report["cache_misses"] = cache_misses()
    report["cache_dir"] = os.environ.get("NUMBA_CACHE_DIR") or "__pycache__ beside each module"
    return report


def _check() -> dict:
    """Run the warm-up in a fresh process started in an empty temporary directory and return
    its report: its ``cache_misses`` are the kernels that process had to compile."""
    with tempfile.TemporaryDirectory(prefix="v2imap-compile-check-") as cwd:
        out = subprocess.run([sys.executable, "-m", "v2imap._compile", "--json", "--quiet"],
                             cwd=cwd, capture_output=True, text=True, check=False)
    if out.returncode not in (0, 1) or not out.stdout.strip():
        return {"errors": {"check": (out.stderr.strip().splitlines() or ["no output"])[-1]},
                "cache_misses": []}
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m v2imap._compile",
                                 description=__doc__.split("\n\n")[0])
    ap.add_argument("--check", action="store_true",
                    help="then repeat the warm-up in a fresh process from another directory and "
                         "fail if any kernel compiled there instead of loading from the cache")
    ap.add_argument("--json", action="store_true", help="print the report as one JSON line")
    ap.add_argument("--quiet", action="store_true", help="no progress lines")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    report = warm_up(quiet=args.quiet)
    rc = 1 if report["errors"] else 0
    if args.check:
        fresh = _check()
        report["check"] = {"cache_misses": fresh.get("cache_misses", []),
                           "errors": fresh.get("errors", {})}
        rc = 1 if rc or fresh.get("cache_misses") or fresh.get("errors") else 0
    report["seconds"] = round(time.perf_counter() - t0, 2)
    if args.json:
        print(json.dumps(report))
        return rc
    print(f"v2imap kernels compiled and cached in {report['seconds']:.1f} s "
          f"({report['cache_dir']})", file=sys.stderr)
    for name, err in report["errors"].items():
        print(f"  step {name} failed: {err}", file=sys.stderr)
    if report["uncompiled"]:
        print("  not exercised (compiled on first use): " + ", ".join(report["uncompiled"]),
              file=sys.stderr)
    if args.check:
        chk = report["check"]
        print("  fresh process: " + ("every kernel loaded from the cache" if not chk["cache_misses"]
                                     else "compiled again: " + ", ".join(chk["cache_misses"])),
              file=sys.stderr)
        for name, err in chk["errors"].items():
            print(f"  fresh process step {name} failed: {err}", file=sys.stderr)
    return rc


if __name__ == "__main__":
    sys.exit(main())
