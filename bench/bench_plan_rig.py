"""``v2imap plan-rig``: speed of scoring one candidate, and whether its score predicts what a
detector measures from that mount.

Speed: one candidate (the simulated gantry's HDL-32E) over a 100 m x 100 m area at a 1 m grid
(10,000 cells), reference car only, then the full default scoring (every class placed, the
truck-queue scenarios). Baseline in the same run: one full sweep of the same sensor cast by
the simulator (Embree) — a brute-force planner casts one per cell and class.

Validation: per world, candidate mounts on the world's poles at several heights and sensor
models; each is scored by plan-rig, then recordings are simulated from it — ``--draws``
independent traffic draws over the same static world (:func:`v2imap.sim.build_world`'s
``traffic_seed``; draw 0 is the seed's own traffic), ``--frames`` frames each, every
``--step``-th evaluated — the roadside ``background`` detector runs on them against a map of
the empty scene seen from the same mount, and the DAIR-V2X evaluation
(:func:`v2imap.detect.coop_eval.evaluate_coop`, world frame, objects in the plan's areas, all
draws' frames together) gives recall (BEV IoU 0.5 for vehicles, 0.25 for pedestrians and
cyclists) and the 3D AP of cars at IoU 0.5. Reported: Spearman rank correlation of the score
with each, per world and pooled, separately for the tuning worlds (``--tuning``: the score's
mechanisms were chosen looking at their measurements) and the held-out worlds
(``--held-out``: never looked at while designing it); and how reproducible the measured ranking
itself is (the correlation between the rankings measured on two halves of the draws, and the
score's correlation against a single draw).

    .venv/bin/python bench/bench_plan_rig.py [--tuning fourway:0 tjunction:1 fourway:5 ...]
        [--held-out tjunction:3 skewed:2 boulevard:4 plaza:4] [--draws 8] [--frames 30] [--step 5]
        [--cache DIR | --no-cache]

The simulated recording of each candidate and draw (keyed by world, seed, traffic draw, mount
pose, sensor, frames and the simulator's sources) and its detections (keyed also by a hash of
``v2imap/detect``) are cached, by default under ``~/.cache/v2imap/bench_plan_rig``: a second
run re-scores and re-evaluates only.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _report import record, table  # noqa: E402

from v2imap.core.boxes import Box3D  # noqa: E402
from v2imap.rig import (  # noqa: E402
    Area,
    Mount,
    ScoringConfig,
    plan_scoring,
    score_mount,
    sensor_model,
    sim_world,
)
from v2imap.rig.areas import points_in_polygon  # noqa: E402


def _gantry_mount(world_name: str, seed: int, sensor) -> Mount:
    from v2imap.sim import build_world

    scn = build_world(world_name, seed, frames=1)
    T = scn.T_world_mount @ scn.roadside.T_platform_lidar
    yaw = float(np.arctan2(T[1, 0], T[0, 0]))
    return Mount("gantry", float(T[0, 3]), float(T[1, 3]), float(T[2, 3]), float(T[2, 3]), yaw, 0.0, sensor)


def bench_speed() -> tuple[str, dict]:
    from v2imap.rig.world import PlanWorld
    from v2imap.sim import simulate_sweep

    base = sim_world("fourway", 0, extent=40.0)
    square = np.array([[-50.0, -50.0], [50.0, -50.0], [50.0, 50.0], [-50.0, 50.0]])
    hdl = sensor_model("HDL-32E")
    mount = _gantry_mount("fourway", 0, hdl)
    rows, figs = [], {}
    every = ("Car", "Van", "Pedestrian", "Cyclist")
    for label, classes, occlusion in (("car only", ("Car",), False),
                                      ("car only + 12 truck scenarios", ("Car",), True),
                                      ("car, van, pedestrian, cyclist + 12 scenarios", every, True)):
        areas = [Area("square", "lane", square, 0.0, classes)]
        if occlusion:
            areas += [a for a in base.areas if a.kind in ("stop_line", "junction")]
        world = PlanWorld(base.name, base.caster, base.ground_z, areas, base.structures, base.bounds,
                          base.traffic)
        plan = plan_scoring(world, ScoringConfig(grid=1.0, occlusion=occlusion))
        score_mount(world, plan, mount)                    # numba compile / cache load
        t = time.perf_counter()
        s = score_mount(world, plan, mount)
        dt = time.perf_counter() - t
        rows.append([label, len(plan.cells.xy), len(plan.sample_cell), len(plan.scenarios),
                     f"{plan.traffic:.2f}", f"{dt:.2f}", f"{s.figures['coverage']:.3f}"])
        figs[label] = dt
    from v2imap.sim import build_world

    scn = build_world("fourway", 0, frames=1)
    caster = scn.scene.caster()
    model = hdl.lidar_model()
    simulate_sweep(caster, mount.T_world_sensor, model, np.random.default_rng(0))
    t = time.perf_counter()
    for _ in range(5):
        simulate_sweep(caster, mount.T_world_sensor, model, np.random.default_rng(0))
    sweep = (time.perf_counter() - t) / 5
    brute = sweep * 10_000
    md = table(["scoring", "cells", "samples", "scenarios", "traffic", "seconds", "coverage"], rows)
    md += (f"\n\nBaseline: one simulated HDL-32E sweep (57,600 beams, Embree) takes {sweep * 1e3:.0f} ms; a "
           f"planner that casts a sweep per cell would need {brute:.0f} s for the car alone, "
           f"{brute / figs['car only']:.0f}x the kernel's time. Goal: < 10 s per candidate on 2 cores.")
    return md, figs


# --------------------------------------------------------------------------- validation


def _candidates(world, world_name: str, seed: int) -> list[Mount]:
    """The world's own mount, and poles near, mid-way and far from the centre at two heights
    and two sensor models (level sensors: the detector's boxes are then yaw-only)."""
    from v2imap.rig import candidate_mounts

    hdl, vlp = sensor_model("HDL-32E"), sensor_model("VLP-16")
    out = [_gantry_mount(world_name, seed, hdl)]
    poles = sorted(world.structures.poles, key=lambda p: np.hypot(p.x, p.y))
    near = poles[0]
    mid = min(poles, key=lambda p: abs(np.hypot(p.x, p.y) - 22.0))
    far = min(poles, key=lambda p: abs(np.hypot(p.x, p.y) - 38.0))
    picks = [(near, 2.5, hdl), (near, 5.5, vlp), (mid, 5.5, hdl), (mid, 3.0, vlp), (far, 5.5, hdl),
             (far, 6.0, vlp)]
    saved = world.structures.poles
    for pole, h, s in picks:
        world.structures.poles = [pole]
        m = candidate_mounts(world, (), True, (min(h, pole.height),), (0.0,), [s])
        out.extend(m)
    world.structures.poles = saved
    return out


def _in_areas(world, xy: np.ndarray) -> np.ndarray:
    inside = np.zeros(len(xy), dtype=bool)
    for a in world.areas:
        inside |= points_in_polygon(xy, a.polygon)
    return inside


def _world_boxes(boxes, T_world_sensor: np.ndarray) -> list[Box3D]:
    yaw0 = float(np.arctan2(T_world_sensor[1, 0], T_world_sensor[0, 0]))
    out = []
    for b in boxes:
        c = T_world_sensor[:3, :3] @ b.center_xyz + T_world_sensor[:3, 3]
        out.append(Box3D(c, b.size_lwh, b.yaw + yaw0, label=b.label, score=b.score, frame_id="world"))
    return out


# worlds whose per-candidate measurements were looked at while designing the score
TUNING = ("fourway:0", "tjunction:1", "fourway:5", "tjunction:6", "fourway:7", "tjunction:8")
DEFAULT_CACHE = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "v2imap" / "bench_plan_rig"
DETECT_SOURCES = ("detect",)          # a change here re-runs the detector, not the simulation


def _source_hash(*packages: str) -> str:
    """Hash of the Python sources of v2imap sub-packages (part of the cache keys)."""
    import hashlib

    import v2imap

    h = hashlib.sha1()
    root = Path(v2imap.__file__).parent
    for pkg in packages:
        for f in sorted((root / pkg).rglob("*.py")):
            h.update(f.relative_to(root).as_posix().encode())
            h.update(f.read_bytes())
    return h.hexdigest()[:12]


def _candidate_key(world_name: str, seed: int, mount: Mount, frames: int, step: int, draw: int = 0) -> str:
    """Cache key of one candidate's recording: world, seed, traffic draw, the mount's pose and
    sensor, frames and the simulator's sources (a changed simulator simulates afresh)."""
    import hashlib
    import json

    spec = {"world": world_name, "seed": seed, "frames": frames, "step": step, "traffic_seed": draw,
            "pose": [round(float(v), 6) for v in (mount.x, mount.y, mount.z, mount.yaw, mount.pitch)],
            "sensor": mount.sensor.to_dict(), "sim": _source_hash("sim"), "version": 2}
    digest = hashlib.sha1(json.dumps(spec, sort_keys=True).encode()).hexdigest()[:12]
    return f"{world_name}_{seed}_t{draw}_{mount.name}_{digest}"


def simulate_candidate(scn, world_name: str, seed: int, mount: Mount, frames: int, step: int,
                       cache: Path | None = None, draw: int = 0) -> dict:
    """The recording from ``mount`` of scenario ``scn`` (traffic draw ``draw`` of the world):
    three sweeps of the empty scene (the background map) and every ``step``-th of ``frames``
    frames with the traffic (points float32 in the sensor frame, the track id each point hit).
    With ``cache``, read from / written to ``cache/<key>.npz`` (:func:`_candidate_key`)."""
    from v2imap.sim import simulate_sweep
    from v2imap.sim.recording import frame_rng

    key = _candidate_key(world_name, seed, mount, frames, step, draw)
    path = None if cache is None else cache / f"{key}.npz"
    if path is not None and path.exists():
        COUNTS["cached"] += 1
        z = np.load(path)
        n = len(z["stamps"])
        return {"bg": z["bg"], "stamps": z["stamps"], "points": [z[f"p{i}"] for i in range(n)],
                "track_id": [z[f"t{i}"] for i in range(n)]}
    COUNTS["simulated"] += 1
    T = mount.T_world_sensor
    model = mount.sensor.lidar_model()
    rng = np.random.default_rng(seed)           # the same background map for every draw
    static = scn.scene.caster()
    bg = np.vstack([simulate_sweep(static, T, model, rng).scan.points_xyz for _ in range(3)])
    out = {"bg": bg.astype(np.float32), "stamps": [], "points": [], "track_id": []}
    for i in range(0, frames, step):
        st = int(scn.stamps_ns[i])
        noise = frame_rng(seed, i, 0) if draw == 0 else np.random.default_rng([seed, i, draw, 78])
        sweep = simulate_sweep(scn.scene_at(st), T, model, noise)
        out["stamps"].append(st)
        out["points"].append(sweep.scan.points_xyz.astype(np.float32))
        out["track_id"].append(sweep.track_id.astype(np.int32))
    out["stamps"] = np.asarray(out["stamps"], dtype=np.int64)
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        arrays = {"bg": out["bg"], "stamps": out["stamps"]}
        for i, (p, t) in enumerate(zip(out["points"], out["track_id"], strict=True)):
            arrays[f"p{i}"], arrays[f"t{i}"] = p, t
        tmp = path.with_name(f"{path.stem}.{os.getpid()}.tmp.npz")
        np.savez(tmp, **arrays)
        os.replace(tmp, path)
    return out


def detect_candidate(rec: dict, mount: Mount, cache: Path | None = None, key: str = "") -> list[list[Box3D]]:
    """The background detector's boxes (world frame) on each frame of a recording
    (:func:`simulate_candidate`), against a map of its empty-scene sweeps. Cached by ``key`` and
    the hash of the detector's sources."""
    import json

    from v2imap.detect import BackgroundConfig, BackgroundModel, detect_background

    path = None if cache is None else cache / f"{key}_det_{_source_hash(*DETECT_SOURCES)}.json"
    if path is not None and path.exists():
        doc = json.loads(path.read_text())
        return [[Box3D(np.array(b["c"]), np.array(b["s"]), b["yaw"], label=b["label"], score=b["score"],
                       frame_id="world") for b in frame] for frame in doc]
    T = mount.T_world_sensor
    options = BackgroundConfig()
    bgm = BackgroundModel.from_map(rec["bg"].astype(np.float64), options)
    out = []
    for st, pts in zip(rec["stamps"], rec["points"], strict=True):
        det = detect_background(pts.astype(np.float64), np.eye(4), bgm, options, stamp_ns=int(st))
        out.append(_world_boxes(det.boxes, T))
    if path is not None:
        doc = [[{"c": b.center_xyz.tolist(), "s": b.size_lwh.tolist(), "yaw": b.yaw, "label": b.label,
                 "score": b.score} for b in frame] for frame in out]
        tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")
        tmp.write_text(json.dumps(doc))
        os.replace(tmp, path)
    return out


def _recall_ap(gt_frames: list, pred_frames: list) -> tuple[float, float, int]:
    """Recall over the classes (each at its IoU, weighted by its ground truth), the 3D AP of
    cars at IoU 0.5 and the ground-truth count, from the DAIR-V2X evaluation of the frames."""
    from v2imap.detect.coop_eval import CoopEvalConfig, evaluate_coop

    res = evaluate_coop(gt_frames, pred_frames, CoopEvalConfig(classes=("Car", "Pedestrian", "Cyclist"),
                                                               range_xyz=None))
    found, total = 0.0, 0
    for cls in ("Car", "Pedestrian", "Cyclist"):
        n = int(res.num_gt.get(cls, 0))
        if n == 0:
            continue
        thr = "0.5" if cls == "Car" else "0.25"
        rec_ = res.curves[cls]["bev"][thr]["recall"]
        found += (float(np.max(rec_)) if len(rec_) else 0.0) * n
        total += n
    return found / max(total, 1), float(res.ap["Car"]["3d"]["0.5"]), total


def measure(world, world_name: str, seed: int, mount: Mount, frames: int, step: int,
            cache: Path | None = None, draws: int = 1) -> dict:
    """Recall and AP of the background detector on ``draws`` recordings simulated from
    ``mount``, one per traffic draw of the world (recordings and detections cached under
    ``cache`` when given): over all draws' frames together (``recall``, ``ap_car``, ``gt``) and
    per draw (``recall_draws``, ``ap_draws``)."""
    from v2imap.sim import build_world

    all_gt, all_pred, per_r, per_a = [], [], [], []
    for draw in range(draws):
        scn = build_world(world_name, seed, frames=frames, traffic_seed=draw)
        rec = simulate_candidate(scn, world_name, seed, mount, frames, step, cache, draw)
        dets = detect_candidate(rec, mount, cache, _candidate_key(world_name, seed, mount, frames, step, draw))
        gt_frames, pred_frames = [], []
        for st, preds in zip(rec["stamps"], dets, strict=True):
            gts = [b for b in scn.world_boxes(int(st)) if b.label in ("Car", "Van", "Pedestrian", "Cyclist")]
            keep = _in_areas(world, np.array([b.center_xyz[:2] for b in gts]).reshape(-1, 2))
            gt_frames.append([b for b, k in zip(gts, keep, strict=True) if k])
            pk = _in_areas(world, np.array([b.center_xyz[:2] for b in preds]).reshape(-1, 2))
            pred_frames.append([b for b, k in zip(preds, pk, strict=True) if k])
        r, a, _ = _recall_ap(gt_frames, pred_frames)
        per_r.append(r)
        per_a.append(a)
        all_gt += gt_frames
        all_pred += pred_frames
    recall, ap, total = _recall_ap(all_gt, all_pred)
    return {"recall": recall, "ap_car": ap, "gt": total, "recall_draws": per_r, "ap_draws": per_a}


def spearman(a, b) -> float:
    from scipy.stats import spearmanr

    return float(spearmanr(a, b).statistic)


def _half(values: list[list[float]], parity: int) -> list[float]:
    """Per candidate, the mean of its per-draw figures over the even (0) or odd (1) draws."""
    return [float(np.mean(v[parity::2])) for v in values]


def _correlations(label: str, runs: dict[str, dict]) -> list[list]:
    """Rows of Spearman correlations per world of ``runs``, their mean (the within-world figure:
    a planner ranks the mounts of one intersection) and pooled over the worlds. Beside the
    score's correlation with the figures measured over all draws: its mean correlation with the
    figures of a single draw, and the correlation between the rankings measured on the even and
    on the odd draws (how reproducible the measured ranking is)."""
    rows, S, R, A = [], [], [], []
    cols: dict[str, list[float]] = {k: [] for k in ("r", "a", "r1", "a1", "rh", "ah")}
    for w, run in runs.items():
        ws, wr, wa, rd, ad = run["score"], run["recall"], run["ap"], run["recall_draws"], run["ap_draws"]
        n = len(rd[0])
        fig = {"r": spearman(ws, wr), "a": spearman(ws, wa),
               "r1": float(np.mean([spearman(ws, [v[k] for v in rd]) for k in range(n)])),
               "a1": float(np.mean([spearman(ws, [v[k] for v in ad]) for k in range(n)])),
               "rh": spearman(_half(rd, 0), _half(rd, 1)) if n > 1 else float("nan"),
               "ah": spearman(_half(ad, 0), _half(ad, 1)) if n > 1 else float("nan")}
        for k, v in fig.items():
            cols[k].append(v)
        rows.append([label, w, len(ws), *(f"{fig[k]:.3f}" for k in cols)])
        S, R, A = S + ws, R + wr, A + wa
    rows.append([label, "mean within a world", len(S), *(f"{np.mean(v):.3f}" for v in cols.values())])
    rows.append([label, "pooled", len(S), f"{spearman(S, R):.3f}", f"{spearman(S, A):.3f}", "", "", "", ""])
    return rows


def _without_turning(plan):
    """The plan without its junction (turning-truck) scenarios."""
    keep = [i for i, n in enumerate(plan.scenarios) if not n.endswith("_turning")]
    plan.scenarios = [plan.scenarios[i] for i in keep]
    plan.truck_poses = [plan.truck_poses[i] for i in keep]
    plan.excluded = [plan.excluded[i] for i in keep]
    if plan.presence is not None:
        plan.presence = plan.presence[keep]
    return plan


# the score without each mechanism, against the same measurements: (traffic, turning trucks,
# scenarios weighted by the surveyed trucks)
ABLATIONS = {"stop-line truck queues only, λ-weighted": (0.0, False, False),
             "+ turning trucks": (0.0, True, False),
             "+ queued cars": (None, True, False),
             "+ scenarios weighted by surveyed trucks (the score)": (None, True, True)}


def _ablation_scores(world, mounts: list[Mount]) -> dict[str, list[float]]:
    out = {}
    for label, (traffic, turning, presence) in ABLATIONS.items():
        plan = plan_scoring(world, ScoringConfig(traffic=traffic, truck_presence=presence))
        plan = plan if turning else _without_turning(plan)
        out[label] = [score_mount(world, plan, m).figures["score"] for m in mounts]
    return out


def _ablation_table(runs: dict, ablations: dict) -> str:
    rows = []
    for split in ("tuning", "held-out"):
        for label in ABLATIONS:
            S, R, A, wr, wa = [], [], [], [], []
            for w, run in runs[split].items():
                sc, r, a = ablations[w][label], run["recall"], run["ap"]
                S, R, A = S + sc, R + r, A + a
                wr.append(spearman(sc, r))
                wa.append(spearman(sc, a))
            rows.append([split, label, len(S), f"{np.mean(wr):.3f}", f"{np.mean(wa):.3f}",
                         f"{spearman(S, R):.3f}", f"{spearman(S, A):.3f}"])
    return table(["split", "score with", "candidates", "within-world vs recall", "within-world vs AP",
                  "pooled vs recall", "pooled vs AP"], rows)


#: recordings simulated and detected in this run, and those read from the cache
COUNTS = {"simulated": 0, "cached": 0}


def bench_validation(tuning: list[tuple[str, int]], held_out: list[tuple[str, int]], frames: int,
                     step: int, cache: Path | None = None, draws: int = 8) -> tuple[str, dict]:
    rows, runs, ablations, raw = [], {"tuning": {}, "held-out": {}}, {}, []
    t0 = time.perf_counter()
    for split, worlds in (("tuning", tuning), ("held-out", held_out)):
        for name, seed in worlds:
            world = sim_world(name, seed, extent=40.0)
            plan = plan_scoring(world, ScoringConfig())
            run = {"score": [], "recall": [], "ap": [], "recall_draws": [], "ap_draws": []}
            mounts = _candidates(world, name, seed)
            ablations[f"{name}:{seed}"] = _ablation_scores(world, mounts)
            for m in mounts:
                t = time.perf_counter()
                s = score_mount(world, plan, m)
                t_score = time.perf_counter() - t
                meas = measure(world, name, seed, m, frames, step, cache, draws)
                f = s.figures
                rd = meas["recall_draws"]
                rows.append([split, f"{name}:{seed}", f"{world.traffic:.2f}", m.name, m.sensor.name,
                             f"{m.height:.1f}", f"{np.hypot(m.x, m.y):.1f}", f"{f['score']:.3f}",
                             f"{f['coverage']:.3f}", f"{f['traffic_coverage']:.3f}",
                             f"{f['occlusion_coverage']:.3f}", f"{meas['recall']:.3f}",
                             f"{min(rd):.2f}–{max(rd):.2f}", f"{meas['ap_car']:.1f}", meas["gt"],
                             f"{t_score:.1f}"])
                print(" | ".join(map(str, rows[-1])), flush=True)
                raw.append({"split": split, "world": f"{name}:{seed}", "candidate": m.name,
                            "sensor": m.sensor.name, "height": m.height, "x": m.x, "y": m.y,
                            "traffic": world.traffic, **{k: float(v) for k, v in f.items()
                                                         if isinstance(v, (int, float))}, **meas})
                run["score"].append(f["score"])
                run["recall"].append(meas["recall"])
                run["ap"].append(meas["ap_car"])
                run["recall_draws"].append(meas["recall_draws"])
                run["ap_draws"].append(meas["ap_draws"])
            runs[split][f"{name}:{seed}"] = run
    elapsed = time.perf_counter() - t0
    md = (f"Each candidate measured on {draws} traffic draws of its world (draw 0: the seed's own "
          f"traffic), {frames} frames each, every {step}th evaluated ({draws * len(range(0, frames, step))} "
          f"frames per candidate).\n\n")
    md += table(["split", "world:seed", "traffic", "candidate", "sensor", "height m", "from centre m", "score",
                 "coverage", "traffic cov.", "occlusion cov.", "recall", "recall per draw", "AP3D Car @0.5",
                 "GT objects", "score s"], rows)
    corr = _correlations("tuning", runs["tuning"]) + _correlations("held-out", runs["held-out"])
    md += ("\n\nSpearman rank correlation of the plan-rig score with the figures measured over all "
           "draws (recall, AP), its mean correlation with the figures of one draw, and the correlation "
           "of the rankings measured on the even and on the odd draws with each other (the measurement's "
           "own reproducibility):\n\n")
    md += table(["split", "world:seed", "candidates", "score vs recall", "score vs AP",
                 "score vs one draw's recall", "score vs one draw's AP", "recall: even vs odd draws",
                 "AP: even vs odd draws"], corr)
    md += ("\n\nThe same for the score without its traffic mechanisms (mean of the per-world "
           "correlations, and pooled), against the same measurements; the last row is the score:\n\n")
    md += _ablation_table(runs, ablations)
    n = COUNTS["simulated"] + COUNTS["cached"]
    md += (f"\n\nValidation time: {elapsed / 60:.1f} min for {n} recordings ({COUNTS['simulated']} simulated "
           f"and detected in this run, {COUNTS['cached']} read from the cache).")
    return md, {"rows": corr, "raw": raw}


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--tuning", nargs="*", default=list(TUNING))
    ap.add_argument("--held-out", nargs="*", default=["tjunction:3", "skewed:2", "boulevard:4", "plaza:4"])
    ap.add_argument("--draws", type=int, default=8,
                    help="independent traffic draws per candidate (draw 0: the seed's own traffic)")
    ap.add_argument("--frames", type=int, default=30, help="frames per draw")
    ap.add_argument("--step", type=int, default=5, help="evaluate every N-th frame")
    ap.add_argument("--skip-speed", action="store_true")
    ap.add_argument("--cache", type=Path, default=DEFAULT_CACHE,
                    help="folder of the simulated recordings and detections per world, seed and candidate "
                         "(detections are re-run when v2imap/detect changes); default %(default)s")
    ap.add_argument("--no-cache", action="store_true", help="simulate and detect everything afresh")
    ap.add_argument("--json", type=Path, help="also write every candidate's figures to this JSON file")
    args = ap.parse_args(argv)

    def parse(ws):
        return [(w.split(":")[0], int(w.split(":")[1])) for w in ws]

    parts = []
    if not args.skip_speed:
        md, _ = bench_speed()
        print(md, flush=True)
        parts.append("### Speed\n\n" + md)
    md, out = bench_validation(parse(args.tuning), parse(args.held_out), args.frames, args.step,
                               None if args.no_cache else args.cache, args.draws)
    print(md, flush=True)
    if args.json is not None:
        import json

        args.json.write_text(json.dumps(out["raw"], indent=1))
    parts.append("### Validation against the simulator\n\n" + md)
    load = os.getloadavg()[0]
    notes = (f"Load average at the end of the run: {load:.1f} on {os.cpu_count()} cores (shared machine). "
             f"Tuning worlds (the score's mechanisms were chosen looking at their measurements): "
             f"{', '.join(args.tuning)}. Held out (their per-candidate figures not looked at while "
             f"designing; their correlations are reported, see docs/design/plan-rig.md): "
             f"{', '.join(args.held_out)}. Traffic draws per candidate: {args.draws} (traffic seeds "
             f"0..{args.draws - 1}; the score's truck survey uses seeds from 100 on). Detector: v2imap/detect "
             f"as of this run (source hash {_source_hash(*DETECT_SOURCES)}); simulator sources hash "
             f"{_source_hash('sim')}.")
    record("plan-rig", "plan-rig: scoring speed and validation against the simulator", "\n\n".join(parts),
           notes=notes)


if __name__ == "__main__":
    main()
