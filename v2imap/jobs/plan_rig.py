"""``v2imap plan-rig``: score candidate roadside mounts over the areas that matter, rank them,
choose a rig, and write ``OUT/`` (ranking.csv, summary.json, config.yaml, heatmaps/*.png,
rig_birdseye.png) atomically.
"""

from __future__ import annotations

import csv
import io
import logging
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from v2imap.core.config import to_dict
from v2imap.core.errors import ConfigError
from v2imap.rig.scoring import ScoringConfig
from v2imap.rig.search import SearchConfig

__all__ = ["WorldConfig", "MountsConfig", "PlanRigConfig", "PlanRigOutcome", "run_plan_rig", "load_world"]

log = logging.getLogger(__name__)

RANKING_COLUMNS = ["rank", "candidate", "support", "sensor", "x", "y", "z", "height", "yaw_deg",
                   "pitch_deg", "score", "quality", "coverage", "traffic_coverage", "occlusion_coverage", "blind_m2",
                   "occluded_m2", "mean_points_car", "coverage_car", "coverage_van",
                   "coverage_pedestrian", "coverage_cyclist"]


@dataclass(frozen=True)
class WorldConfig:
    """The intersection: a simulator world (``world``, ``seed``) or a real map folder
    (``map_dir``) with the areas as GeoJSON (``areas``)."""

    world: str = "fourway"               # simulator world (v2imap.sim.list_worlds; not with map_dir)
    seed: int = 0
    extent: float = 40.0                 # simulator world: areas this far from the centre (m)
    map_dir: str | None = None           # a build-map folder
    areas: str | None = None             # GeoJSON of the areas, map frame (with map_dir)

    def __post_init__(self) -> None:
        if self.map_dir is not None and self.areas is None:
            raise ConfigError("world.areas is needed with world.map_dir: a GeoJSON of the lanes, stop "
                              "lines and crosswalks in the map frame", field="world.areas")
        if self.areas is not None and self.map_dir is None:
            raise ConfigError("world.areas needs world.map_dir (the map the polygons are in)",
                              field="world.map_dir")


@dataclass(frozen=True)
class MountsConfig:
    """The candidates: every support (positions, then the poles of the map) at every height,
    pitch and sensor model."""

    positions: tuple[tuple[float, float], ...] = ()   # x, y in the world / map frame
    poles: bool = True                   # candidates on the pole layer
    pole_arm: float = 0.5                # m from the pole's axis towards the areas
    heights: tuple[float, ...] = (4.5, 6.0)           # m above the ground
    pitches_deg: tuple[float, ...] = (0.0,)           # down-tilt
    sensors: tuple[str, ...] = ("HDL-32E",)           # built-in names or YAML files

    def __post_init__(self) -> None:
        if not self.heights or any(not 0.5 <= h <= 30.0 for h in self.heights):
            raise ConfigError(f"mounts.heights must be within 0.5..30 m, got {list(self.heights)}",
                              field="mounts.heights")
        if not self.pitches_deg or any(not -45.0 <= p <= 45.0 for p in self.pitches_deg):
            raise ConfigError(f"mounts.pitches_deg must be within -45..45, got {list(self.pitches_deg)}",
                              field="mounts.pitches_deg")
        if not self.sensors:
            raise ConfigError("mounts.sensors is empty: name a built-in model or a YAML", field="mounts.sensors")
        if not 0.0 <= self.pole_arm <= 5.0:
            raise ConfigError(f"mounts.pole_arm must be within 0..5 m, got {self.pole_arm}", field="mounts.pole_arm")


@dataclass(frozen=True)
class PlanRigConfig:
    """Everything ``v2imap plan-rig`` does (``OUT/config.yaml``)."""

    output: str = ""
    force: bool = False
    pictures: bool = True
    world: WorldConfig = field(default_factory=WorldConfig)
    mounts: MountsConfig = field(default_factory=MountsConfig)
    scoring: ScoringConfig = field(default_factory=ScoringConfig)
    search: SearchConfig = field(default_factory=SearchConfig)


@dataclass
class PlanRigOutcome:
    output: Path
    summary: dict
    ranking: list[dict]


def load_world(config: WorldConfig):
    """The :class:`v2imap.rig.world.PlanWorld` of the configuration."""
    from v2imap.rig.world import map_world, sim_world

    if config.map_dir is not None:
        return map_world(config.map_dir, config.areas)
    return sim_world(config.world, config.seed, extent=config.extent)


def _ranking_rows(ranked) -> list[dict]:
    rows = []
    for i, s in enumerate(ranked):
        f = s.figures
        row = {"rank": i + 1, **s.mount.row()}
        for k in ("score", "quality", "coverage", "traffic_coverage", "occlusion_coverage", "blind_m2",
                  "occluded_m2", "mean_points_car"):
            v = f[k]
            row[k] = "" if v is None else round(float(v), 4)
        for c in ("Car", "Van", "Pedestrian", "Cyclist"):
            row[f"coverage_{c.lower()}"] = f["class_coverage"].get(c, "")
        rows.append(row)
    return rows


def _csv_text(rows: list[dict]) -> str:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=RANKING_COLUMNS, lineterminator="\n")
    w.writeheader()
    w.writerows(rows)
    return buf.getvalue()


def _rounded(fig: dict) -> dict:
    return {k: (round(v, 4) if isinstance(v, float) else v) for k, v in fig.items()}


def _pictures(out: Path, world, plan, ranked, choice) -> list[str]:
    from v2imap.rig.pictures import heat_map, rig_birdseye

    (out / "heatmaps").mkdir()
    names = []
    for s in ranked:
        p = heat_map(out / "heatmaps" / f"{s.mount.name}.png", world, plan, s.car_points, s.status,
                     [s.mount], f"{s.mount.name}: score {s.figures['score']:.3f}, "
                                f"coverage {s.figures['coverage']:.1%}")
        names.append(str(p.relative_to(out)))
    mounts = [m.mount for m in choice.members]
    for i, step in enumerate(choice.steps):
        p = heat_map(out / "heatmaps" / f"rig_{i + 1}.png", world, plan, step.car_points, step.status,
                     mounts[: i + 1], f"rig of {i + 1}: score {step.figures['score']:.3f}, "
                                      f"coverage {step.figures['coverage']:.1%}")
        names.append(str(p.relative_to(out)))
    p = rig_birdseye(out / "rig_birdseye.png", world, plan, [m.status for m in choice.members], mounts,
                     f"chosen rig ({choice.method}): " + ", ".join(m.name for m in mounts))
    names.append(str(p.relative_to(out)))
    return names


def run_plan_rig(config: PlanRigConfig, *, progress: Callable | None = None) -> PlanRigOutcome:
    """Score every candidate mount, rank them, choose the rig and write ``config.output``.

    Parameters
    ----------
    config
        The run.
    progress
        ``progress(iterable, total=, description=)`` wrapping the candidates (a progress bar).

    Returns
    -------
    PlanRigOutcome
        The output folder, the summary (also ``summary.json``) and the ranking rows.
    """
    from v2imap import __version__
    from v2imap.io.atomic import staged_output_dir, write_json, write_text, write_yaml
    from v2imap.rig.candidates import candidate_mounts
    from v2imap.rig.scoring import plan_scoring, score_mount
    from v2imap.rig.search import choose_rig, rank_candidates
    from v2imap.rig.sensors import sensor_model

    if not config.output:
        raise ConfigError("output is empty: name the output folder", field="output")
    inputs = [x for x in (config.world.map_dir, config.world.areas) if x]
    sensors = [sensor_model(s) for s in config.mounts.sensors]
    with staged_output_dir(config.output, force=config.force, inputs=inputs) as out:
        world = load_world(config.world)
        m = config.mounts
        mounts = candidate_mounts(world, m.positions, m.poles, m.heights, m.pitches_deg, sensors,
                                  pole_arm=m.pole_arm)
        plan = plan_scoring(world, config.scoring)
        it = progress(mounts, total=len(mounts), description="scoring mounts") if progress else mounts
        scores = [score_mount(world, plan, mt) for mt in it]
        ranked = rank_candidates(scores)
        choice = choose_rig(plan, scores, config.search, world.areas)
        rows = _ranking_rows(ranked)
        write_text(out / "ranking.csv", _csv_text(rows))
        write_yaml(out / "config.yaml", to_dict(config))
        summary = {
            "version": __version__, "world": world.name, "candidates": len(mounts),
            "cells": int(len(plan.cells.xy)), "samples": int(len(plan.sample_cell)),
            "grid_m": config.scoring.grid, "occlusion_scenarios": plan.scenarios,
            "traffic": {"level": round(plan.traffic, 4),
                        "source": "config" if config.scoring.traffic is not None else "world",
                        "headway_m": config.scoring.headway, "patterns": int(len(plan.patterns) - 1),
                        "truck_presence": (None if plan.presence is None else
                                           {n: round(float(p), 4) for n, p in
                                            zip(plan.scenarios, plan.presence, strict=True)})},
            "sensors": {s.name: s.to_dict() for s in sensors},
            "poles": [{"name": p.name, "x": round(p.x, 3), "y": round(p.y, 3), "height": round(p.height, 2)}
                      for p in world.structures.poles],
            "best": rows[0]["candidate"],
            "rig": {"method": choice.method, "rigs_scored": choice.rigs_scored,
                    "members": [{"candidate": mm.mount.name, "gain": round(g, 4)}
                                for mm, g in zip(choice.members, choice.gains, strict=True)],
                    **_rounded(choice.rig.figures)},
            "ranking": [{"candidate": s.mount.name, **_rounded(s.figures)} for s in ranked],
        }
        summary["pictures"] = _pictures(out, world, plan, ranked, choice) if config.pictures else []
        write_json(out / "summary.json", summary)
    return PlanRigOutcome(Path(config.output), summary, rows)
