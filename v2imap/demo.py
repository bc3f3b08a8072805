"""The one-command demo: simulate a small intersection, run every stage on it in order, and
report each stage's error against the simulator's exact ground truth.

Each stage is a function ``run(ctx: DemoContext) -> StageResult`` in the package that owns the
concept (listed in ``STAGES``). Stages hand results to later stages through
``ctx.artifacts`` (documented keys below), never through globals.

Artifact keys (producer → consumers):
  ``sim_dir``            simulate → all: the simulated recording folder (bag + ground_truth/)
  ``bag``                simulate → extract, build-map, localize, calibrate, detect
  ``gt_dir``             simulate → all: ``sim_dir/ground_truth``
  ``calib_sim_dir``      simulate → calibrate: the calibration-scenario recording
  ``extract_dir``        extract → filter, build-map
  ``filtered_dir``       filter → build-map
  ``map_dir``            build-map → localize, detect
  ``vehicle_trajectory`` localize → fuse: path of the vehicle's trajectory.tum in the map
  ``roadside_detections`` / ``vehicle_detections``  detect → fuse, evaluate
  ``fused_detections``   fuse → evaluate
"""

from __future__ import annotations

import importlib
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

__all__ = ["DemoContext", "StageResult", "STAGES", "run_demo"]

log = logging.getLogger("v2imap")

# (stage name, "module:function") in the order they run.
STAGES: list[tuple[str, str]] = [
    ("simulate", "v2imap.sim.demo_stage:run"),
    ("extract", "v2imap.io.demo_stage:run_extract"),
    ("filter", "v2imap.io.demo_stage:run_filter"),
    ("build-map", "v2imap.maps.demo_map:run"),
    ("localize", "v2imap.maps.demo_localize:run"),
    ("calibrate", "v2imap.calib.demo_stage:run"),
    ("detect", "v2imap.detect.demo_detect:run_detect"),
    ("fuse", "v2imap.detect.demo_detect:run_fuse"),
    ("evaluate", "v2imap.detect.demo_evaluate:run"),
]


@dataclass
class StageResult:
    """One row of the demo table."""

    name: str
    metrics: dict[str, float | int | str] = field(default_factory=dict)  # errors vs ground truth
    seconds: float = 0.0
    pictures: list[Path] = field(default_factory=list)
    ok: bool = True
    note: str = ""


@dataclass
class DemoContext:
    out: Path
    seed: int = 0
    frames: int = 30
    artifacts: dict[str, Any] = field(default_factory=dict)


def _load(target: str) -> Callable[[DemoContext], StageResult]:
    module_name, func_name = target.split(":")
    return getattr(importlib.import_module(module_name), func_name)


def run_demo(ctx: DemoContext, *, on_stage: Callable[[str], None] | None = None) -> list[StageResult]:
    """Run every stage in order; a failing stage is reported and the later ones that need
    its artifacts fail with a clear note instead of a traceback."""
    results: list[StageResult] = []
    for name, target in STAGES:
        if on_stage is not None:
            on_stage(name)
        start = time.perf_counter()
        try:
            stage = _load(target)
        except (ImportError, AttributeError) as exc:  # a stage not delivered yet: one line
            log.warning("demo stage %s is not available: %s", name, exc)
            results.append(StageResult(name=name, ok=False, note=f"not available yet ({exc})",
                                       seconds=time.perf_counter() - start))
            continue
        try:
            result = stage(ctx)
        except Exception as exc:  # a demo reports every stage, even after a failure
            log.exception("demo stage %s failed", name)
            result = StageResult(name=name, ok=False, note=f"{type(exc).__name__}: {exc}")
        result.seconds = result.seconds or (time.perf_counter() - start)
        results.append(result)
    return results
