"""Benchmark of ``v2imap localize`` against the issue's goals, on held-out simulator seeds.

* Global initialization: random poses on the roads within 50 m of the intersection centre,
  any heading; correct = within 0.2 m and 1 deg; time per trial (single sweeps, static
  scene: no probation). Then automatic starts at every 5th frame of the drive (traffic in
  view, 6 frames each, with the probation of the first frames): starts that report a wrong
  pose as init/tracking.
* Tracking: APE (translation RMSE, rotation RMSE) over a drive, frames/s of the tracking
  frames, and its ratio to a bare ``ndt_align`` per frame from the true pose measured in the
  same run (the baseline: no deskew, no gates, no prediction).
* Recovery: a 10-frame dropout and a 3 m / 20 deg kidnap: frames until the pose is within
  10 cm again.
* Real data: the HDL-32E pair (second scan localized in a map of the first, no initial pose).

``--profile`` instead splits the CPU time (process time) of a drive's tracking frames by stage
(:data:`PROFILE_STAGES`): all of them (as ``tracking_fps`` counts them: the start's checks and
the re-verified frames included) and the steady ones (tracked by NDT alone), with their
frames/s (CPU and wall time, one and two threads) next to a bare ``ndt_align`` per frame from
the true pose.

Usage: python bench/bench_localize.py [--seeds 3 4] [--trials 30] [--frames 60] [--threads 2]
       python bench/bench_localize.py --profile [--seeds 3 4 5] [--frames 60]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

# stage -> the functions whose inclusive CPU time it is (module path suffix, function name,
# and optionally the caller's suffix and name: only the calls from there); indented stages are
# part of the stage above them
PROFILE_STAGES = {
    "prepare_scan (crop, deskew, voxel filter)": (("localization/prepared_scan.py", "prepare_scan"),),
    "  range crop": (("maps/range_crop.py", "range_crop"),),
    "  deskew": (("core/pointcloud.py", "deskew"), ("localization/_kernels.py", "crop_deskew")),
    "  voxel filter": (("core/pointcloud.py", "voxel_centroids"),
                       ("maps/voxel_filter.py", "voxel_centroids")),
    "prediction": (("localization/motion.py", "predict"), ("localization/motion.py", "velocity_at")),
    "NDT alignment (tracking)": (("localization/matcher.py", "align", "localization/localizer.py",
                                  "_track"),),
    "refinement (line-support NDT)": (("localization/matcher.py", "refine"),),
    "gates": (("localization/gates.py", "check"),),
    "attitude smoothing": (("localization/localizer.py", "_smooth_attitude"),),
    "motion update": (("localization/motion.py", "accept"),),
    "result building": (("localization/localizer.py", "_result"),),
    "re-verification (local search)": (("localization/localizer.py", "_recover"),),
    "start-up checks (motion, place)": (("localization/startup.py", "deskew_first_frames"),
                                        ("localization/startup.py", "confirm_motion")),
    "  pose search (both)": (("localization/search.py", "search"),),
    "NDT scoring kernels (all NDT above)": (("maps/_score_kernels.py", "score_derivatives"),
                                            ("maps/_score_kernels.py", "score_metrics")),
}


def _steady(loc) -> bool:
    """Whether the localizer is past its start (tracking, no probation or start checks)."""
    return (loc.initialized and loc.failures == 0 and loc.startup.probation == 0
            and loc.startup.motion_left == 0 and loc.motion.velocity is not None)


def _tracking_times(w, lmap, threads: int, profile: bool = False) -> dict:
    """CPU seconds (process time) and wall seconds of a drive's frames in state
    ``tracking`` (``all``: what ``tracking_fps`` counts, start-up and re-verified frames
    included) and of its steady ones (``steady``: after the start, tracked by NDT alone), their
    numbers, and with ``profile`` each set's merged ``pstats.Stats`` (one profile per frame)."""
    import cProfile
    import pstats

    import numba

    from v2imap.maps.localization import Localizer

    numba.set_num_threads(threads)
    loc = Localizer(lmap)
    out = {k: {"cpu": 0.0, "wall": 0.0, "n": 0, "profiles": []} for k in ("all", "steady")}
    for s in w.scans:
        steady = _steady(loc)
        pr = cProfile.Profile(time.process_time) if profile else None
        if pr is not None:
            pr.enable()
        c, t = time.process_time(), time.perf_counter()
        fr = loc.process(s)
        dc, dt = time.process_time() - c, time.perf_counter() - t
        if pr is not None:
            pr.disable()
        for key, on in (("all", fr.state == "tracking"),
                        ("steady", steady and fr.state == "tracking" and fr.source == "ndt")):
            if on:
                o = out[key]
                o["cpu"], o["wall"], o["n"] = o["cpu"] + dc, o["wall"] + dt, o["n"] + 1
                if pr is not None:
                    o["profiles"].append(pr)
    for o in out.values():
        profiles = o.pop("profiles")
        if profiles:
            o["stats"] = pstats.Stats(*profiles).stats
    return out


def _stage_s(stats: dict, funcs: tuple) -> float:
    """Inclusive seconds of a stage's functions in ``pstats.Stats(...).stats``."""
    total = 0.0
    for (f, _, fn), (_, _, _, ct, callers) in stats.items():
        for spec in funcs:
            if fn != spec[1] or not f.endswith(spec[0]):
                continue
            if len(spec) == 2:
                total += ct
            else:
                total += sum(v[3] for (cf, _, cfn), v in callers.items()
                             if cfn == spec[3] and cf.endswith(spec[2]))
    return total


def run_profile(seeds: list[int], frames: int, threads: int) -> None:
    """``--profile``: CPU ms per tracking frame by stage, and frames/s (1 and ``threads``)."""
    import numba
    from _report import machine, record, table, variant

    from v2imap.maps import ndt
    from v2imap.maps.localization import LocalizationMap, Localizer, prepare_scan
    from v2imap.sim.worlds import simulated_world

    cols: dict[str, dict] = {}
    ts = sorted({1, threads})
    for seed in seeds:
        w = simulated_world(seed, frames)
        lmap = LocalizationMap.build(w.map_points)
        _tracking_times(w, lmap, 1)                     # kernels loaded, caches warm
        prof = _tracking_times(w, lmap, 1, profile=True)
        col: dict = {}
        for key, o in prof.items():
            n = max(o["n"], 1)
            col[key] = {"n": o["n"], "profiled_ms": 1e3 * o["cpu"] / n,
                        "stages": {name: 1e3 * _stage_s(o.get("stats", {}), funcs) / n
                                   for name, funcs in PROFILE_STAGES.items()}}
        # cProfile adds its own cost: the frames/s come from unprofiled runs (best of 3)
        for t in ts:
            runs = [_tracking_times(w, lmap, t) for _ in range(3)]
            for key in ("all", "steady"):
                n = runs[0][key]["n"]
                col[key][f"cpu_fps_{t}"] = n / min(r[key]["cpu"] for r in runs)
                col[key][f"wall_fps_{t}"] = n / min(r[key]["wall"] for r in runs)
        loc = Localizer(lmap)
        opts = ndt.NdtConfig(coarse_to_fine=())
        preps = [prepare_scan(s.points_xyz, loc.config).points_xyz for s in w.scans]
        numba.set_num_threads(1)
        c = time.process_time()
        for pts, G in zip(preps, w.gt_T_map_lidar, strict=True):
            ndt.ndt_align(pts, lmap.ndt_map, init_T_target_source=G, options=opts)
        col["base"] = len(preps) / (time.process_time() - c)
        cols[f"seed {seed}"] = col
        print(json.dumps({seed: col}), flush=True)
    names = list(cols)
    heads = [f"{c}: {k}" for c in names for k in ("all", "steady")]

    def cells(fmt):
        return [fmt(cols[c][k], cols[c]) for c in names for k in ("all", "steady")]

    rows = [[stage] + cells(lambda o, _c, st=stage: f"{o['stages'][st]:.2f} "
                                                     f"({100 * o['stages'][st] / o['profiled_ms']:.0f} %)")
            for stage in PROFILE_STAGES]
    rows.append(["whole tracking frame, profiled"] + cells(lambda o, _c: f"{o['profiled_ms']:.2f}"))
    for kind in ("cpu", "wall"):
        for t in ts:
            rows.append([f"frames/s ({'CPU' if kind == 'cpu' else 'wall'} time, unprofiled, "
                         f"{t} thread{'s' * (t > 1)})"]
                        + cells(lambda o, _c, k=f"{kind}_fps_{t}": f"{o[k]:.1f}"))
    rows.append(["bare NDT alignment frames/s (CPU time, 1 thread, baseline)"]
                + cells(lambda _o, c: f"{c['base']:.1f}"))
    rows.append(["ratio to the baseline (CPU time, 1 thread)"]
                + cells(lambda o, c: f"{o['cpu_fps_1'] / c['base']:.2f}"))
    rows.append(["frames"] + cells(lambda o, _c: str(o["n"])))
    md = table(["stage: CPU ms per tracking frame (share)"] + heads, rows)
    print(md)
    print(machine())
    record(variant("localize-profile"),
           "Localization, CPU time by stage of a tracking frame (`bench_localize.py --profile`)",
           md + f"\n\nSimulated VLP-16 vehicle in the roadside map, {frames} frames. *all*: every "
           "frame in state `tracking`, as `tracking_fps` counts them (the start's motion and "
           "place checks and the frames re-verified by a local search included); *steady*: "
           "the frames after the start tracked by NDT alone. Frames are timed in CPU time "
           "(process time: with two threads it adds both threads' time; OpenBLAS on one thread, "
           "whose idle workers would otherwise spin and count) and in wall time (best of three "
           "runs; the wall figures depend on the machine's load). Stages nest "
           "(indented rows are part of the row above; the NDT scoring kernels are part of "
           "every NDT row), so shares do not add up to 100 %. The baseline aligns each "
           "prepared scan with a bare one-level `ndt_align` from the true pose.")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, nargs="+", default=[3, 4])
    ap.add_argument("--trials", type=int, default=30)
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--json", default=None, help="also write the results here")
    ap.add_argument("--profile", action="store_true",
                    help="CPU time by stage of the tracking frames (default seeds 3 4 5)")
    args = ap.parse_args()
    os.environ.setdefault("NUMBA_NUM_THREADS", str(args.threads))
    if args.profile:
        # OpenBLAS's idle workers spin after each small call and count as CPU time without
        # shortening the frame: the profile's CPU time is the localizer's own on one BLAS thread
        os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    if args.profile:
        seeds = args.seeds if "--seeds" in sys.argv else [3, 4, 5]
        run_profile(seeds, args.frames, args.threads)
        return

    import numpy as np

    from v2imap.core.geometry import T_from_xyzrpy, invert_T, rotation_angle_deg
    from v2imap.maps import ndt
    from v2imap.maps.localization import LocalizationMap, Localizer, localize_scans, prepare_scan
    from v2imap.sim import VLP16, simulate_scan
    from v2imap.sim.worlds import simulated_world

    def err(T, G):
        return float(np.linalg.norm(T[:3, 3] - G[:3, 3])), rotation_angle_deg(invert_T(G) @ T)

    out: dict = {"threads": args.threads, "seeds": {}}
    for seed in args.seeds:
        w = simulated_world(seed, args.frames)
        t = time.perf_counter()
        lmap = LocalizationMap.build(w.map_points)
        build_s = time.perf_counter() - t
        r: dict = {"map_points": len(w.map_points), "map_build_s": round(build_s, 3)}
        # --- global initialization
        loc = Localizer(lmap)
        rng = np.random.default_rng(100 + seed)
        hw = w.scenario.layout.half_width
        caster = w.scenario.scene.caster()
        ok, wrong, times = 0, 0, []
        for _ in range(args.trials):
            while True:
                along, across = rng.uniform(-50, 50), rng.uniform(-hw + 1, hw - 1)
                x, y = (along, across) if rng.random() < 0.5 else (across, along)
                if math.hypot(x, y) <= 50:
                    break
            Tw = T_from_xyzrpy(x, y, 1.65, 0, 0, rng.uniform(-math.pi, math.pi))
            G = invert_T(w.T_world_map) @ Tw
            scan = simulate_scan(caster, Tw, VLP16, rng)
            t = time.perf_counter()
            best, _, _ = loc.find_pose(scan.points_xyz)
            times.append(time.perf_counter() - t)
            if best is not None:
                e, a = err(best.T_map_lidar, G)
                ok += e < 0.2 and a < 1.0
                wrong += not (e < 0.2 and a < 1.0)
        r["init_correct"] = f"{ok}/{args.trials}"
        r["init_wrong_accepted"] = wrong      # the rest: refused (ambiguous) -> retried next frame
        r["init_s_median"] = round(float(np.median(times)), 3)
        r["init_s_max"] = round(float(np.max(times)), 3)
        # --- automatic starts within a drive (traffic in view), with the probation of the
        # first frames: a start is wrong if any frame it reports as init/tracking is off
        starts, wrong_starts, delays = 0, 0, []
        for k in range(0, max(1, len(w.scans) - 6), 5):
            fr = localize_scans(w.scans[k:k + 6], lmap).frames
            posed = [i for i, f in enumerate(fr) if f.state in ("init", "tracking", "recovered")]
            if not posed:
                continue
            starts += 1
            delays.append(posed[0])
            wrong_starts += any(not (lambda e: e[0] < 0.2 and e[1] < 1.0)(
                err(fr[i].T_map_lidar, w.gt_T_map_lidar[k + i])) for i in posed)
        r["drive_starts"] = starts
        r["drive_starts_wrong"] = wrong_starts
        r["drive_start_frames_to_init_max"] = max(delays) if delays else None
        # --- tracking from the automatic start
        res = localize_scans(w.scans, lmap)
        et, er = zip(*[err(f.T_map_lidar, G) for f, G in zip(res.frames, w.gt_T_map_lidar, strict=True)], strict=True)
        r["ape_t_rmse_m"] = round(math.sqrt(float(np.mean(np.square(et)))), 4)
        r["ape_r_rmse_deg"] = round(math.sqrt(float(np.mean(np.square(er)))), 4)
        # the same within 35 m of the roadside LiDAR (inside the map's dense coverage)
        near = np.linalg.norm(w.gt_T_map_lidar[:, :2, 3], axis=1) <= 35.0
        r["ape_t_rmse_m_within_35m"] = round(math.sqrt(float(np.mean(np.square(np.array(et)[near])))), 4)
        r["ape_r_rmse_deg_within_35m"] = round(math.sqrt(float(np.mean(np.square(np.array(er)[near])))), 4)
        r["frames_within_35m"] = int(near.sum())
        r["states"] = res.state_counts()
        r["tracking_fps"] = round(res.track_fps, 1)
        # baseline: bare NDT per frame from the true pose, default engine options
        opts = ndt.NdtConfig(coarse_to_fine=())
        t = time.perf_counter()
        for s, G in zip(w.scans, w.gt_T_map_lidar, strict=True):
            pts = prepare_scan(s.points_xyz, loc.config).points_xyz
            ndt.ndt_align(pts, lmap.ndt_map, init_T_target_source=G, options=opts)
        base_fps = len(w.scans) / (time.perf_counter() - t)
        r["bare_ndt_fps"] = round(base_fps, 1)
        r["fps_ratio_vs_bare_ndt"] = round(res.track_fps / base_fps, 2)
        # --- dropout and kidnap
        n = len(w.scans)
        k = n // 3
        scans = list(w.scans)
        for i in range(k, k + 10):
            scans[i] = None
        res_d = localize_scans(scans, lmap, stamps_ns=list(w.stamps_ns))
        back = next((i - (k + 10) for i in range(k + 10, n)
                     if err(res_d.frames[i].T_map_lidar, w.gt_T_map_lidar[i])[0] < 0.1), None)
        r["dropout10_frames_to_recover"] = back
        loc = Localizer(lmap)
        frames = []
        for i, s in enumerate(w.scans):
            if i == k:
                loc.perturb(T_from_xyzrpy(3 * math.cos(1.0), 3 * math.sin(1.0), 0, 0, 0, math.radians(20)))
            frames.append(loc.process(s))
        back = next((i - k for i in range(k, n) if err(frames[i].T_map_lidar, w.gt_T_map_lidar[i])[0] < 0.1), None)
        r["kidnap_3m20deg_frames_to_recover"] = back
        out["seeds"][seed] = r
        print(json.dumps({seed: r}), flush=True)
    # --- real HDL-32E pair
    shared = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "hdl32_pair"
    if shared.is_dir():
        from v2imap.io.clouds import read_pcd

        lmap = LocalizationMap.build(read_pcd(shared / "target.pcd").points_xyz)
        t = time.perf_counter()
        f = localize_scans([read_pcd(shared / "source.pcd")], lmap).frames[0]
        ref = np.array([[0.999940395, 0.0107783535, -0.00173688447, 0.480848938],
                        [-0.0107895471, 0.999920189, -0.0065701222, 0.11264015],
                        [0.00166593073, 0.00658847066, 0.999976933, -0.0212911814], [0, 0, 0, 1]])
        e, a = err(f.T_map_lidar, ref) if f.has_pose else (float("nan"), float("nan"))
        out["hdl32_pair"] = {"state": f.state, "dt_m_vs_ndt_optimum": round(e, 4),
                             "dr_deg_vs_ndt_optimum": round(a, 3), "s": round(time.perf_counter() - t, 3)}
        print(json.dumps({"hdl32_pair": out["hdl32_pair"]}))
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=2))
    from _report import columns_table, record, variant

    columns = {f"seed {s}": r for s, r in out["seeds"].items()}
    columns["real hdl32_pair"] = out.get("hdl32_pair", {})
    record(variant("localize"), "Localization (`bench_localize.py`)", columns_table(columns))


if __name__ == "__main__":
    main()
