"""Held-out protocol: the README's chain on every scene family, on seeds never used for tuning.

Per world family and seed: ``simulate`` → ``build-map`` from the roadside recording →
``localize`` the vehicle in that map with no initial pose → ``detect`` on the roadside (map
background) and on the vehicle (map ground only) → ``fuse`` → ``evaluate`` (DAIR-V2X
cooperative and KITTI), all through the jobs layer (``v2imap.jobs.*``) with default settings.

Tuning and held-out sets: the detector, the fusion and the localizer were tuned on the
``fourway`` world (``v2imap.sim.TUNING``: seeds 0–75). The static-object evidence of the
background detector (a static box is a vehicle only if the scan did not see through it) was
designed on where the false boxes of ``tjunction`` seeds 2000–2003 came from (``DIAGNOSIS``)
and checked on ``fourway`` seeds 5, 10, 20. The localizer's confirmation of a global start
(the vehicle's own odometry against the map track, and the place searched again metres later)
was designed on the wrong starts of ``plaza`` seeds 2003, 2005, 2007 among ``tjunction`` and
``plaza`` seeds 2000–2009 (``LOCALIZE_DIAGNOSIS``). The localizer's motion model (constant
acceleration, the sweep deskewed again, the covariance widened by the fixes' scatter) and the
detector's open space over a static box's roof were designed on ``tjunction`` seed 1000
(``SEED_1000_DIAGNOSIS``: its turn and its building's set-back ground floor), which is
therefore no longer held out for them; seeds 1002 and 1003 were never looked at. The
vehicle-evidence classifier of the background detector (``--classifier builtin``, the
default) was trained on simulated ``fourway`` seeds 0–9, ``tjunction`` and ``plaza`` seeds
2000–2009 (its sidecar YAML lists them; ``training/train_vehicle_evidence.py``), and its
decision threshold chosen on the last two of each; ``--classifier none`` runs the geometric
rules alone, to report the two side by side.
``skewed`` and ``boulevard`` were never used for tuning (``plaza`` only for the start
confirmation), and otherwise the seeds used here (1000, 1001) were never looked at while
designing, for ``fourway`` and ``tjunction`` too. A change is
kept only if it does not make an untuned family worse (false boxes, moving-car IoU, hidden
recall, AP) nor ``fourway``.

Figures per family (means over the seeds' frames):

* false fused boxes: the share of fused Car/Van/Truck boxes scored >= 0.5 within 50 m of the
  vehicle that overlap no vehicle (BEV IoU < 0.1 with every true vehicle); the same for the
  roadside's own boxes within 50 m of the roadside LiDAR (level world frame);
* moving-car IoU >= 0.5: the share of moving cars with >= 50 roadside points that a roadside
  box covers at BEV IoU >= 0.5 (boxes compared in the level world frame);
* hidden recall: vehicles within 50 m that the vehicle does not see (< 5 of its points) and the
  roadside does (>= 5), found in the fused boxes (BEV IoU >= 0.5) — moving and standing
  (parked, queued, waiting) apart, fused and vehicle alone;
* AP: KITTI Car 3D R40 @ 0.5 (moderate, within 50 m, cars neither agent sees ignored; no
  image, so no 2D height rule) of the fused and of the roadside's own boxes, DAIR-V2X Car 3D @
  0.5 of the fused boxes; bytes the roadside sends per frame;
* localize: APE RMSE (position, rotation) per distance band of the vehicle from the RSU
  (0–20, 20–40, 40–60 m), the share of frames with a pose, and how often the reported 3σ box
  of x, y, z holds the true position.

Run: .venv/bin/python bench/bench_families.py [--worlds ...] [--seeds 1000 1001] [--frames 70]
     .venv/bin/python bench/bench_families.py --quick      (one seed, 20 frames per family)
"""

from __future__ import annotations

import argparse
import csv
import tempfile
import time
from pathlib import Path

import numpy as np

BANDS = ((0.0, 20.0), (20.0, 40.0), (40.0, 60.0))
#: seeds used to diagnose and design besides v2imap.sim.TUNING (never the held-out 1000, 1001)
DIAGNOSIS = {"tjunction": (2000, 2003)}
#: ... and the seeds the localizer's start confirmation was designed on (never 1000, 1001)
LOCALIZE_DIAGNOSIS = {"tjunction": (2000, 2009), "plaza": (2000, 2009)}
#: ... and the seed the motion model and the roof test were designed on
SEED_1000_DIAGNOSIS = {"tjunction": (1000, 1000)}
VEHICLES = ("Car", "Van", "Truck")
RS_TOPIC, V_TOPIC = "/roadside/lidar/points", "/vehicle/lidar/points"


def run_chain(world: str, seed: int, frames: int, root: Path, classifier: str = "builtin") -> dict[str, Path]:
    """The README chain into ``root`` (``classifier``: ``background.static.classifier``);
    returns the folders it wrote."""
    from v2imap.detect import BackgroundConfig, SubtractionConfig
    from v2imap.detect.background_config import StaticVehicleConfig
    from v2imap.io.inputs import InputSpec
    from v2imap.jobs.build_map import BuildMapConfig, run_build_map
    from v2imap.jobs.detect import DetectConfig, run_detect
    from v2imap.jobs.fuse import FuseConfig, run_fuse
    from v2imap.jobs.localize import LocalizeConfig, run_localize
    from v2imap.jobs.simulate import simulate
    from v2imap.sim.config import RecordingConfig, ScenarioConfig, SensorsConfig, SimulateConfig
    from v2imap.sim.recording import bag_path

    d = {k: root / k for k in ("sim", "map", "loc", "det_rs", "det_veh", "fused")}
    cfg = SimulateConfig(ScenarioConfig(seed=seed, frames=frames), SensorsConfig(camera_every=0),
                         RecordingConfig(previews=False), world=world)
    simulate(cfg, d["sim"])
    bag = str(bag_path(d["sim"], cfg.recording.format))
    run_build_map(BuildMapConfig(inputs=(InputSpec(bag, RS_TOPIC),), output=str(d["map"]), preview=False))
    run_localize(LocalizeConfig(mapdir=str(d["map"]), input=bag, topic=V_TOPIC), d["loc"])
    traj = str(d["loc"] / "trajectory.tum")
    static = StaticVehicleConfig(classifier=classifier)
    run_detect(DetectConfig(input=bag, output=str(d["det_rs"]), map_dir=str(d["map"]), topic=RS_TOPIC,
                            background=BackgroundConfig(static=static)))
    run_detect(DetectConfig(input=bag, output=str(d["det_veh"]), map_dir=str(d["map"]), poses=traj, topic=V_TOPIC,
                            background=BackgroundConfig(subtraction=SubtractionConfig(enabled=False),
                                                        static=static)))
    run_fuse(FuseConfig(vehicle=str(d["det_veh"]), roadside=str(d["det_rs"]), vehicle_poses=traj,
                        roadside_pose=str(d["map"]), output=str(d["fused"])))
    return d


# --------------------------------------------------------------------------- reading


def _truth(path: Path) -> dict[int, list[dict]]:
    """boxes.csv rows per stamp: track, label, role, box (7,), points."""
    out: dict[int, list[dict]] = {}
    with open(path, newline="") as fh:
        for r in csv.DictReader(fh):
            box = np.array([float(r[k]) for k in ("x", "y", "z", "l", "w", "h", "yaw")])
            out.setdefault(int(r["stamp_ns"]), []).append(
                {"track": int(r["track_id"]), "label": r["label"], "role": r["role"], "box": box,
                 "points": int(r["num_points"])})
    return out


def _detections(folder: Path) -> dict[int, list]:
    from v2imap.io.detection_folders import read_detection_folder

    return {int(f.stamp_ns): f.boxes for f in read_detection_folder(folder).frames}


def _arr(boxes) -> np.ndarray:
    return np.array([[*b.center_xyz, *b.size_lwh, b.yaw] for b in boxes], float).reshape(-1, 7)


def _to_world(b7: np.ndarray, T: np.ndarray) -> np.ndarray:
    """z-up boxes from a (possibly pitched) sensor frame into the world frame."""
    out = b7.copy()
    out[:, :3] = b7[:, :3] @ T[:3, :3].T + T[:3, 3]
    h = np.column_stack([np.cos(b7[:, 6]), np.sin(b7[:, 6]), np.zeros(len(b7))]) @ T[:3, :3].T
    out[:, 6] = np.arctan2(h[:, 1], h[:, 0])
    return out


def _best_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    from v2imap.detect.iou import bev_iou

    if len(a) == 0:
        return np.zeros(0)
    if len(b) == 0:
        return np.zeros(len(a))
    return bev_iou(a, b).max(axis=1)


# --------------------------------------------------------------------------- figures


def detection_figures(d: dict[str, Path]) -> dict[str, float | int | None]:
    from v2imap.io.poses import read_tum

    gt_v = _truth(d["sim"] / "ground_truth/vehicle_lidar/boxes.csv")
    gt_r = _truth(d["sim"] / "ground_truth/roadside_lidar/boxes.csv")
    fused, veh, rs = _detections(d["fused"]), _detections(d["det_veh"]), _detections(d["det_rs"])
    rs_pose = read_tum(d["sim"] / "ground_truth/roadside_lidar_poses.tum")
    false = scored = cars = good = rs_false = rs_scored = 0
    hidden = {"moving": [0, 0, 0], "standing": [0, 0, 0]}   # gt, fused found, vehicle found
    for st, rows in gt_v.items():
        truth_v = [r for r in rows if r["label"] in VEHICLES]
        gbox = np.array([r["box"] for r in truth_v]).reshape(-1, 7)
        pred = [b for b in fused.get(st, []) if b.label in VEHICLES and b.score >= 0.5]
        p7 = _arr(pred)
        near = np.linalg.norm(p7[:, :2], axis=1) <= 50.0
        scored += int(near.sum())
        false += int(np.count_nonzero(near & (_best_iou(p7, gbox) < 0.1)))
        road = {r["track"]: r["points"] for r in gt_r.get(st, [])}
        f7, v7 = _arr([b for b in fused.get(st, []) if b.label in VEHICLES]), _arr(
            [b for b in veh.get(st, []) if b.label in VEHICLES])
        for r in truth_v:
            if r["points"] >= 5 or road.get(r["track"], 0) < 5 or np.linalg.norm(r["box"][:2]) > 50.0:
                continue
            h = hidden["moving" if r["role"] == "moving" else "standing"]
            h[0] += 1
            h[1] += int(_best_iou(r["box"][None], f7)[0] >= 0.5)
            h[2] += int(_best_iou(r["box"][None], v7)[0] >= 0.5)
    for st, rows in gt_r.items():
        T = rs_pose.pose_at(st)
        own = _to_world(_arr([b for b in rs.get(st, []) if b.label in VEHICLES and b.score >= 0.5]), T)
        near = np.linalg.norm(own[:, :2] - T[:2, 3], axis=1) <= 50.0
        truth = _to_world(np.array([r["box"] for r in rows if r["label"] in VEHICLES]).reshape(-1, 7), T)
        rs_scored += int(near.sum())
        rs_false += int(np.count_nonzero(near & (_best_iou(own, truth) < 0.1)))
        moving = [r for r in rows if r["label"] == "Car" and r["role"] == "moving" and r["points"] >= 50]
        if not moving:
            continue
        g = _to_world(np.array([r["box"] for r in moving]), T)
        p = _to_world(_arr([b for b in rs.get(st, []) if b.label in VEHICLES]), T)
        iou = _best_iou(g, p)
        cars += len(iou)
        good += int(np.count_nonzero(iou >= 0.5))

    def share(a: int, b: int) -> float | None:
        return round(a / b, 3) if b else None

    return {"false_fused_share": share(false, scored), "fused_boxes_scored": scored,
            "false_roadside_share": share(rs_false, rs_scored), "roadside_boxes_scored": rs_scored,
            "moving_car_iou50_share": share(good, cars), "moving_cars": cars,
            "hidden_moving_fused": share(hidden["moving"][1], hidden["moving"][0]),
            "hidden_moving_vehicle": share(hidden["moving"][2], hidden["moving"][0]),
            "hidden_moving_n": hidden["moving"][0],
            "hidden_standing_fused": share(hidden["standing"][1], hidden["standing"][0]),
            "hidden_standing_vehicle": share(hidden["standing"][2], hidden["standing"][0]),
            "hidden_standing_n": hidden["standing"][0]}


def _kitti_r40(gt: dict[int, list[dict]], det: dict[int, list], seen) -> float | None:
    """Car 3D AP (KITTI R40, IoU 0.5, moderate) within 50 m; true cars that ``seen(stamp,
    row)`` rejects are ignored (occlusion 3); no image, so every 2D box counts as tall."""
    from v2imap.core.boxes import Box3D
    from v2imap.detect.kitti_eval import KittiEvalConfig, evaluate_kitti
    from v2imap.io.kitti_labels import boxes_to_labels

    G, D = [], []
    for st, rows in gt.items():
        g = []
        for r in rows:
            if np.linalg.norm(r["box"][:2]) <= 50.0:
                x, y, z, l, w, h, yaw = r["box"]  # noqa: E741
                g.append(Box3D(np.array([x, y, z]), np.array([l, w, h]), yaw, label=r["label"],
                               occlusion=0 if seen(st, r) else 3))
        d = [b for b in det.get(st, []) if np.linalg.norm(b.center_xyz[:2]) <= 50.0]
        gl, dl = boxes_to_labels(g), boxes_to_labels(d)
        for lab in (gl, dl):
            lab.bbox[:] = (0.0, 0.0, 100.0, 100.0)
            lab.truncated[:] = 0.0
        G.append(gl)
        D.append(dl)
    if not G:
        return None
    res = evaluate_kitti(G, D, KittiEvalConfig(classes=("Car",), overlap_sets=("loose",)))
    return round(float(res.results["Car"]["loose"]["R40"]["3d"]["moderate"]), 2)


def ap_figures(d: dict[str, Path]) -> dict[str, float | None]:
    from v2imap.jobs.evaluate import DairEvalInputs, EvaluateConfig, run_evaluate

    gt = str(d["sim"] / "ground_truth/vehicle_lidar")
    dair = run_evaluate(EvaluateConfig(gt=gt, pred=str(d["fused"]), metric="dair", missing_pred="empty",
                                       dair=DairEvalInputs(roadside=str(d["det_rs"]), range_filter="all",
                                                           roadside_gt=str(d["sim"] / "ground_truth/roadside_lidar"))))
    gt_v = _truth(d["sim"] / "ground_truth/vehicle_lidar/boxes.csv")
    gt_r = _truth(d["sim"] / "ground_truth/roadside_lidar/boxes.csv")
    road = {(st, r["track"]): r["points"] for st, rows in gt_r.items() for r in rows}
    return {"ap_dair_car_3d_50": _find(dair.report, ("ap", "Car", "3d", "0.5")),
            "ap_kitti_r40_fused": _kitti_r40(gt_v, _detections(d["fused"]),
                                             lambda st, r: max(r["points"], road.get((st, r["track"]), 0)) >= 5),
            "ap_kitti_r40_roadside": _kitti_r40(gt_r, _detections(d["det_rs"]), lambda st, r: r["points"] >= 5),
            "bytes_per_frame": dair.report.get("transmission_bytes_per_frame")}


def _find(report: dict, keys: tuple[str, ...]):
    for k in keys:
        if not isinstance(report, dict) or k not in report:
            return None
        report = report[k]
    return None if report is None else round(float(report), 2)


def localize_figures(d: dict[str, Path]) -> dict[str, float | None]:
    from v2imap.core.geometry import invert_T
    from v2imap.io.poses import read_tum

    gt = read_tum(d["sim"] / "ground_truth/vehicle_lidar_poses.tum")
    rs = read_tum(d["sim"] / "ground_truth/roadside_lidar_poses.tum")
    T_map_world = invert_T(rs.T_world_sensor[0])
    rsu_xy = rs.T_world_sensor[0][:2, 3]
    est_path = d["loc"] / "trajectory.tum"
    est = read_tum(est_path) if est_path.is_file() and est_path.stat().st_size else None
    std = {}
    with open(d["loc"] / "scores.csv", newline="") as fh:
        for r in csv.DictReader(fh):
            with_std = all(r.get(k) not in (None, "") for k in ("std_x_m", "std_y_m", "std_z_m"))
            std[int(r["stamp_ns"])] = np.array([float(r[k]) for k in ("std_x_m", "std_y_m", "std_z_m")]) \
                if with_std else None
    est_by = {} if est is None else {int(s): T for s, T in zip(est.stamps_ns, est.T_world_sensor, strict=True)}
    out: dict[str, float | None] = {}
    covered = accepted = 0
    for lo, hi in BANDS:
        errs, rots, n = [], [], 0
        for s, T_gt in zip(gt.stamps_ns, gt.T_world_sensor, strict=True):
            dist = float(np.linalg.norm(T_gt[:2, 3] - rsu_xy))
            if not lo <= dist < hi:
                continue
            n += 1
            if int(s) not in est_by:
                continue
            truth = T_map_world @ T_gt
            E = invert_T(truth) @ est_by[int(s)]
            errs.append(float(np.linalg.norm(E[:3, 3])))
            rots.append(float(np.degrees(np.arccos(np.clip((np.trace(E[:3, :3]) - 1) / 2, -1, 1)))))
            sigma = std.get(int(s))
            if sigma is not None:
                accepted += 1
                covered += int(np.all(np.abs(est_by[int(s)][:3, 3] - truth[:3, 3]) <= 3 * sigma))
        key = f"{int(lo)}-{int(hi)}m"
        out[f"ape_cm_{key}"] = round(100 * float(np.sqrt(np.mean(np.square(errs)))), 2) if errs else None
        out[f"ape_deg_{key}"] = round(float(np.sqrt(np.mean(np.square(rots)))), 3) if rots else None
        out[f"pose_share_{key}"] = round(len(errs) / n, 3) if n else None
    out["cov3sigma_share"] = round(covered / accepted, 3) if accepted else None
    return out


# --------------------------------------------------------------------------- main


def classifier_training(name: str) -> str:
    """The worlds and seeds the vehicle-evidence classifier ``name`` was trained and validated
    on (its sidecar YAML), as ``fourway seeds 0-9; ...``; empty for ``none``."""
    import yaml

    from v2imap.detect.vehicle_evidence import BUILTIN_MODEL

    if name in ("", "none"):
        return ""
    side = (BUILTIN_MODEL if name == "builtin" else Path(name)).with_suffix(".yaml")
    info = yaml.safe_load(side.read_text())["training"]
    seeds: dict[str, list[int]] = {}
    for ws in info["train"] + info["validation"]:
        w, s = ws.split(":")
        seeds.setdefault(w, []).append(int(s))
    return "; ".join(f"{w} seeds {min(v)}-{max(v)}" for w, v in seeds.items())


def _pool(rows: list[dict]) -> dict:
    """Per family: the mean of each figure over its seeds (None where no seed has one)."""
    keys = list(dict.fromkeys(k for r in rows for k in r))
    out = {}
    for k in keys:
        vals = [r[k] for r in rows if isinstance(r.get(k), (int, float))]
        out[k] = round(float(np.mean(vals)), 3) if vals else None
    return out


def main(argv: list[str] | None = None) -> tuple[dict, str]:
    from v2imap.sim import TUNING, WORLDS, build_world, world_summary

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--worlds", nargs="+", default=list(WORLDS), choices=list(WORLDS))
    ap.add_argument("--seeds", nargs="+", type=int, default=[1000, 1001])
    ap.add_argument("--frames", type=int, default=70)
    ap.add_argument("--quick", action="store_true", help="one seed, 20 frames per family")
    ap.add_argument("--keep", help="keep every run's folders under this folder")
    ap.add_argument("--classifier", default="builtin",
                    help="background.static.classifier of both detectors (none: the geometric rules alone)")
    args = ap.parse_args(argv)
    if args.quick:
        args.seeds, args.frames = args.seeds[:1], 20
    lo, hi = TUNING["seeds"]
    tuned = [s for s in args.seeds if lo <= s <= hi]
    diag = "; ".join(f"{w} seeds {a}-{b}" for w, (a, b) in DIAGNOSIS.items())
    loc_diag = "; ".join(f"{w} seeds {a}-{b}" for w, (a, b) in LOCALIZE_DIAGNOSIS.items())
    trained = classifier_training(args.classifier)
    print(f"tuned on: world {TUNING['world']}, seeds {lo}-{hi} (false-box diagnosis: {diag}; localize "
          f"start diagnosis: {loc_diag}; motion model and roof test: tjunction seed 1000"
          + (f"; vehicle-evidence classifier trained on {trained}" if trained else
             "; no vehicle-evidence classifier") + "); measured "
          f"here (held out): worlds {', '.join(args.worlds)}, seeds {', '.join(map(str, args.seeds))}, "
          f"{args.frames} frames each" + (f" (seeds {tuned} of {TUNING['world']} are tuning seeds)" if tuned else ""))
    per_world: dict[str, dict] = {}
    draws = []
    for world in args.worlds:
        rows = []
        for seed in args.seeds:
            t0 = time.perf_counter()
            s = world_summary(build_world(world, seed, args.frames))
            draws.append([world, seed, s["mount"], s["rsu_height_m"], s["rsu_pitch_deg"], s["roadside_lidar"],
                          s["vehicle_lidar"], s["ego_start_m"]])
            with tempfile.TemporaryDirectory(dir=args.keep) as tmp:
                root = Path(args.keep) / f"{world}_{seed}" if args.keep else Path(tmp)
                try:
                    d = run_chain(world, seed, args.frames, root, args.classifier)
                    row = {**detection_figures(d), **ap_figures(d), **localize_figures(d)}
                except Exception as exc:   # a failed stage is a figure too: say which and go on
                    row = {"failed": f"{type(exc).__name__}: {exc}"[:120]}
            row["seconds"] = round(time.perf_counter() - t0, 1)
            print(f"{world} seed {seed}: {row}", flush=True)
            rows.append(row)
        per_world[world] = _pool(rows)
        fails = [r["failed"] for r in rows if "failed" in r]
        if fails:
            per_world[world]["failed"] = "; ".join(fails)
    from _report import columns_table, table

    diag_md = ", ".join(f"`{w}` seeds {a}–{b}" for w, (a, b) in DIAGNOSIS.items())
    loc_md = ", ".join(f"`{w}` seeds {a}–{b}" for w, (a, b) in LOCALIZE_DIAGNOSIS.items())
    mot_md = ", ".join(f"`{w}` seed {a}" for w, (a, _) in SEED_1000_DIAGNOSIS.items())
    md = (f"Tuned on world `{TUNING['world']}` seeds {lo}–{hi}; the static-object evidence was designed on "
          f"the false boxes of {diag_md}; the localizer's confirmation of a global start on the wrong "
          f"starts among {loc_md}; the localizer's motion model and the detector's roof test on "
          f"{mot_md}"
          + (f"; the vehicle-evidence classifier (`--classifier {args.classifier}`) trained on "
             + trained.replace("-", "–") if trained else "; no vehicle-evidence classifier (`--classifier none`)")
          + ". Every figure below is on held-out seeds "
          f"{', '.join(map(str, args.seeds))} ({args.frames} frames each)"
          + (f", except {mot_md} for those two" if any(SEED_1000_DIAGNOSIS.get(w, (-1, -1))[0] in args.seeds
                                                       for w in args.worlds) else "")
          + "; `skewed` and `boulevard` were never used for tuning or training, `plaza` only for the "
          "start confirmation and the classifier's training.\n\n"
          + table(["world", "seed", "mount", "RSU height m", "pitch °", "roadside LiDAR", "vehicle LiDAR",
                   "ego start m"], draws)
          + "\n\n" + columns_table(per_world))
    print(md)
    return per_world, md


if __name__ == "__main__":
    from _report import record, variant

    _, markdown = main()
    record(variant("families"),
           "Scene families, held out (`bench_families.py`)", markdown)
