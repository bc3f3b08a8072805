"""Benchmark of ``build-map`` on the simulator and the real recordings.

1. Moving sensor: the vehicle VLP-16 driving through the intersection (300 frames by default):
   evo APE translation / rotation RMSE.
2. Static roadside HDL-32E (300 frames): map-vs-true-surface RMS, ghost fraction, mount-jitter
   trajectory error, frames/s at 0.2 m voxels with 1 and 2 threads, as a ratio against a
   baseline measured in the same run (small_gicp GICP frame-to-frame alignment of the same
   scans, single thread — a plain registration loop with no map, no moving-object removal).
3. The real recordings in ../shared/data (hdl32_pair, small_gicp_pair): build without error,
   the second pose against the published references, and the thickness of a facade (RMS
   distance to its best plane) in the input scans and in the map.

Run: ``.venv/bin/python bench/bench_build_map.py [--frames 300] [--skip-sim]``. Prints one table;
``--json FILE`` also writes the figures. ``--seeds 0,1,2,3,4,5`` runs section 1 on each seed
(held-out check) and prints one row per seed (ATE, rotation, kept/skipped, fps, worst pose
error and the skipped frames' reasons); ``--vehicle-only`` leaves out sections 2 and 3;
``--cache DIR`` keeps the simulated scans as ``.npz`` (no pickle) so that reruns skip the
simulator. ``--profile`` instead splits the CPU time of a short build (``--frames``, e.g. 60)
of the vehicle and of the roadside sensor by stage (cProfile on process time, one thread), the
builder's frames/s in CPU time beside a bare NDT alignment of the same scans (the baseline),
and records that table.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from v2imap.maps.mapping import MapBuilder, MapNdtConfig, MappingConfig  # noqa: E402
from v2imap.sim.scoring import map_quality, simulate_rig_scans  # noqa: E402


def _run(scans, gt, config: MappingConfig):
    b = MapBuilder(config, T_map_first=gt.T_world_sensor[0])
    t = time.perf_counter()
    for s in scans:
        b.add_scan(s)
    b.finish()
    dt = time.perf_counter() - t
    return b, b.result(), len(scans) / dt


def _gicp_baseline_fps(scans, voxel: float) -> float:
    try:
        import small_gicp
    except ImportError:
        return float("nan")
    t = time.perf_counter()
    prev = None
    for s in scans:
        pts = s.points_xyz
        if prev is not None:
            small_gicp.align(prev, pts, downsampling_resolution=voxel, num_threads=1)
        prev = pts
    return len(scans) / (time.perf_counter() - t)


def _set_threads(n: int) -> None:
    import numba

    numba.set_num_threads(min(n, numba.config.NUMBA_NUM_THREADS))


def _cached_vehicle_scans(seed: int, frames: int, cache: Path | None):
    """(scans, ground truth) of the vehicle rig, from ``cache`` when it holds them."""
    from v2imap.core.scan import Scan
    from v2imap.core.trajectory import Trajectory

    f = None if cache is None else cache / f"vehicle_{seed}_{frames}.npz"
    if f is not None and f.is_file():
        with np.load(f, allow_pickle=False) as z:
            scans = [Scan(z[f"s{k}_p"], int(z["stamps"][k]), "vehicle_lidar",
                          {n: z[f"s{k}_{n}"] for n in ("intensity", "ring", "time_offset_ns")
                           if f"s{k}_{n}" in z})
                     for k in range(int(z["n"]))]
            return scans, Trajectory(z["gt_stamps"], z["gt_T"])
    _, scans, gt = simulate_rig_scans(seed, frames, "vehicle")
    if f is not None:
        f.parent.mkdir(parents=True, exist_ok=True)
        d = {"n": np.array(len(scans)), "stamps": np.array([s.stamp_ns for s in scans], dtype=np.int64),
             "gt_stamps": gt.stamps_ns, "gt_T": gt.T_world_sensor}
        for k, s in enumerate(scans):
            d[f"s{k}_p"] = s.points_xyz
            d.update({f"s{k}_{n}": v for n, v in s.fields.items()})
        np.savez(f, **d)
    return scans, gt


def bench_vehicle_trajectory(frames: int, seed: int, cache: Path | None = None) -> dict:
    """Trajectory figures only (no map scoring): one row of the held-out seed table."""
    from v2imap.maps.mapping import BuildMapAborted
    from v2imap.maps.trajectory_eval import evaluate_trajectory

    scans, gt = _cached_vehicle_scans(seed, frames, cache)
    b = MapBuilder(MappingConfig(), T_map_first=gt.T_world_sensor[0])
    aborted = ""
    t = time.perf_counter()
    try:
        for s in scans:
            b.add_scan(s)
        b.finish()
    except BuildMapAborted as exc:
        aborted = str(exc)
    fps = len(b.rows) / (time.perf_counter() - t)
    res = b.result()
    e = evaluate_trajectory(res.trajectory, gt)
    worst = float(np.max(e.ape_translation_m)) if len(e.ape_translation_m) else float("nan")
    return {"seed": seed, "frames": frames, "ate_rmse_m": float(e.ape_translation["rmse"]),
            "are_rmse_deg": float(e.ape_rotation_deg["rmse"]), "worst_m": worst,
            "kept": res.stats["kept"], "skipped": res.stats["skipped"], "fps": fps,
            "skipped_reasons": "; ".join(f"{r['frame']}: {r['reason']}" for r in res.skipped),
            "aborted": aborted}


# stage -> the functions whose inclusive CPU time it is (module path suffix, function name);
# stages nest (a keyframe's voxel filtering is inside "NDT target update", the voxel Gaussians
# inside the target update or the alignment that first uses them), so the shares do not add up
# to 100 %
PROFILE_STAGES = {
    "range crop": (("maps/range_crop.py", "range_crop"),),
    "deskew": (("core/pointcloud.py", "deskew"),),
    "voxel filtering (voxel_centroids)": (("core/pointcloud.py", "voxel_centroids"),
                                          ("maps/voxel_filter.py", "voxel_centroids")),
    "ground split + levelling": (("mapping/ground.py", "ground_mask"),
                                 ("mapping/ground.py", "level_on_ground")),
    "NDT alignment (all levels)": (("maps/ndt.py", "ndt_align"),),
    "  NDT scoring kernels": (("maps/_score_kernels.py", "score_derivatives"),
                              ("maps/_score_kernels.py", "score_metrics")),
    "  NDT neighbour lists (target arrays)": (("maps/_target_lists.py", "arrays"),),
    "NDT target update (keyframes, rebuilds)": (("mapping/registration.py", "add_keyframe"),
                                                ("mapping/registration.py", "reset_target")),
    # derived on first use after a change: inside the target update or the alignment
    "voxel Gaussians (eigen-decompositions)": (("maps/voxel_gaussians.py", "_update_gaussians"),),
    "occupancy update": (("maps/dynamic.py", "integrate"),),
    "dynamic-point carving": (("maps/dynamic.py", "carve"),),
    "start-up refinement (once)": (("mapping/bootstrap.py", "refine_start_up"),),
    "map extraction (result)": (("mapping/stitcher.py", "result"),),
}


def _bare_ndt_fps(scans, poses, builder) -> float:
    """Frames/s (CPU time) of one bare NDT alignment per scan against the builder's final
    target, from the builder's own pose: the baseline of the profile."""
    from v2imap.maps.ndt import ndt_align

    al = builder.aligner
    moving = builder.segments[0].mode != "static"
    c = time.process_time()
    for s, T in zip(scans, poses, strict=False):
        ndt_align(al.source(s.points_xyz, moving=moving), al.target, init_T_target_source=T,
                  options=al.ndt_static)
    return len(scans) / (time.process_time() - c)


def profile_build(scans, T_first: np.ndarray, config: MappingConfig) -> dict:
    """CPU time of one build of ``scans`` by stage (``PROFILE_STAGES``), after a warm-up build."""
    import cProfile
    import pstats

    def build():
        b = MapBuilder(config, T_map_first=T_first)
        for s in scans:
            b.add_scan(s)
        b.finish()
        b.result()
        return b

    build()  # kernels loaded, caches warm
    pr = cProfile.Profile(time.process_time)
    c = time.process_time()
    pr.enable()
    b = build()
    pr.disable()
    total = time.process_time() - c
    stats = pstats.Stats(pr).stats
    # cProfile adds its own cost: the build again unprofiled gives the frames/s
    c = time.process_time()
    build()
    fps_cpu = len(scans) / (time.process_time() - c)
    base = _bare_ndt_fps(scans, b.poses, b)
    stages = {}
    for name, funcs in PROFILE_STAGES.items():
        ms = sum(v[3] for (f, _, fn), v in stats.items()
                 for suffix, want in funcs if fn == want and f.endswith(suffix))
        stages[name] = 1e3 * ms / len(scans)
    return {"frames": len(scans), "fps_cpu": fps_cpu, "bare_ndt_fps_cpu": base,
            "ratio_vs_bare_ndt": fps_cpu / base, "profiled_ms_per_frame": 1e3 * total / len(scans),
            "stages_ms_per_frame": stages}


def run_profile(frames: int, seed: int, cache: Path | None) -> None:
    """``--profile``: the per-stage table of a vehicle and a roadside build."""
    from _report import machine, record, table, variant

    _set_threads(1)
    scans, gt = _cached_vehicle_scans(seed, frames, cache)
    runs = {"vehicle VLP-16": profile_build(scans, gt.T_world_sensor[0], MappingConfig())}
    _, rscans, rgt = simulate_rig_scans(seed, frames, "roadside")
    runs["roadside HDL-32E"] = profile_build(
        rscans, rgt.T_world_sensor[0], MappingConfig(voxel=0.2, ndt=MapNdtConfig(num_threads=1)))
    names = list(runs)
    rows = [[stage] + [f"{runs[n]['stages_ms_per_frame'][stage]:.1f} "
                       f"({100 * runs[n]['stages_ms_per_frame'][stage] / runs[n]['profiled_ms_per_frame']:.0f} %)"
                       for n in names] for stage in PROFILE_STAGES]
    rows.append(["whole build, profiled"] + [f"{runs[n]['profiled_ms_per_frame']:.1f}" for n in names])
    rows.append(["frames/s (CPU time, unprofiled)"] + [f"{runs[n]['fps_cpu']:.1f}" for n in names])
    rows.append(["bare NDT alignment frames/s (CPU time, baseline)"]
                + [f"{runs[n]['bare_ndt_fps_cpu']:.1f}" for n in names])
    rows.append(["ratio to the baseline"] + [f"{runs[n]['ratio_vs_bare_ndt']:.2f}" for n in names])
    md = table(["stage: CPU ms per frame (share)"] + names, rows)
    print(md)
    print(f"seed {seed}, {frames} frames, one thread; {machine()}")
    record(variant("build-map-profile"), "Map building, CPU time by stage (`bench_build_map.py --profile`)",
           md + f"\n\nSimulator seed {seed} (a tuning seed), {frames} frames, one thread; the "
           "baseline aligns each scan's NDT source (the builder's own voxel filter) to the "
           "builder's final target from the builder's pose; stages "
           "nest (indented rows are part of the row above; the voxel Gaussians, derived when "
           "first used after a change, are part of the NDT target update or of the alignment), "
           "so shares do not add up to 100 %.")


def bench_vehicle(frames: int, seed: int) -> dict:
    scn, scans, gt = simulate_rig_scans(seed, frames, "vehicle")
    b, res, fps = _run(scans, gt, MappingConfig())
    q = map_quality(res.points_local + res.origin, scn, res.trajectory, gt,
                    exclude_track_ids=(scn.ego.track_id,))
    q.update(frames=frames, kept=res.stats["kept"], fps=fps, seed=seed)
    return q


def bench_roadside(frames: int, seed: int) -> dict:
    scn, scans, gt = simulate_rig_scans(seed, frames, "roadside")
    base = _gicp_baseline_fps(scans, 0.2)
    out = {"baseline_gicp_fps": base, "frames": frames, "seed": seed}
    for threads in (1, 2):
        _set_threads(threads)
        b, res, fps = _run(scans, gt, MappingConfig(voxel=0.2, ndt=MapNdtConfig(num_threads=threads)))
        out[f"fps_{threads}thr"] = fps
        out[f"ratio_vs_gicp_{threads}thr"] = fps / base if base == base else float("nan")
    q = map_quality(res.points_local + res.origin, scn, res.trajectory, gt)
    out.update(q, kept=res.stats["kept"], occupancy_mb=res.stats["occupancy_bytes"] / 1e6,
               points_per_scan=int(np.mean([len(s) for s in scans])))
    return out


def facade_thickness(points: np.ndarray, plane: tuple[np.ndarray, float], patch) -> float:
    """RMS distance (m) to their own best plane of the points within 0.3 m of ``plane`` inside
    the patch (a box in plane coordinates)."""
    n, d = plane
    dist = points @ n + d
    u, v, lo, hi = patch
    pu, pv = points @ u, points @ v
    sel = (np.abs(dist) < 0.3) & (pu >= lo[0]) & (pu <= hi[0]) & (pv >= lo[1]) & (pv <= hi[1])
    p = points[sel]
    if len(p) < 20:
        return float("nan")
    c = p.mean(axis=0)
    _, _, vt = np.linalg.svd(p - c, full_matrices=False)
    return float(np.sqrt(np.mean(((p - c) @ vt[2]) ** 2)))


def _find_facade(points: np.ndarray):
    from v2imap.core._open3d import import_open3d

    o3d = import_open3d()
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    rest = pc
    for _ in range(8):
        o3d.utility.random.seed(1)
        model, inl = rest.segment_plane(0.05, 3, 500)
        a, b, c, d = model
        n = np.array([a, b, c])
        if abs(c) < 0.15 and len(inl) > 1500:
            p = np.asarray(rest.points)[inl]
            u = np.cross(n, [0, 0, 1.0])
            u /= np.linalg.norm(u)
            v = np.cross(n, u)
            pu, pv = p @ u, p @ v
            lo = np.percentile(np.column_stack([pu, pv]), 10, axis=0)
            hi = np.percentile(np.column_stack([pu, pv]), 90, axis=0)
            return (n, d), (u, v, lo, hi)
        rest = rest.select_by_index(inl, invert=True)
    return None


def bench_real(data: Path, tmp: Path) -> list[dict]:
    from v2imap.core.geometry import invert_T, rotation_angle_deg
    from v2imap.io.clouds import read_cloud
    from v2imap.io.inputs import InputSpec
    from v2imap.io.map_files import read_map
    from v2imap.jobs.build_map import BuildMapConfig, run_build_map

    rows = []
    for name, files, ref_name in (("hdl32_pair", ("target.pcd", "source.pcd"), "T_ndt_optimum.txt"),
                                  ("small_gicp_pair", ("target.ply", "source.ply"), "T_target_source.txt")):
        d = data / name
        if not d.is_dir():
            continue
        out = tmp / name
        t = time.perf_counter()
        s = run_build_map(BuildMapConfig(inputs=(InputSpec(str(d / files[0]), more_files=(str(d / files[1]),)),),
                                         output=str(out), force=True, package=True))
        secs = time.perf_counter() - t
        m = read_map(out)
        ref = np.loadtxt(d / ref_name).reshape(4, 4)
        T = m.trajectory.T_world_sensor[1]
        tgt = read_cloud(d / files[0]).points_xyz
        src = read_cloud(d / files[1]).points_xyz
        tgt = tgt[np.isfinite(tgt).all(axis=1)]
        src = src[np.isfinite(src).all(axis=1)]
        row = {"data": name, "frames": s.frames, "kept": s.kept, "seconds": secs,
               "dt_vs_ref_m": float(np.linalg.norm(T[:3, 3] - ref[:3, 3])),
               "drot_vs_ref_deg": rotation_angle_deg(invert_T(ref) @ T),
               "map_points": len(m), "map_bytes": (out / "map.pcd").stat().st_size,
               "package_bytes": s.package_bytes}
        fac = _find_facade(tgt)
        if fac is not None:
            plane, patch = fac
            src_in_map = src @ T[:3, :3].T + T[:3, 3]
            row["facade_target_mm"] = 1000 * facade_thickness(tgt, plane, patch)
            row["facade_source_mm"] = 1000 * facade_thickness(src_in_map, plane, patch)
            row["facade_both_raw_mm"] = 1000 * facade_thickness(np.vstack([tgt, src_in_map]), plane, patch)
            row["facade_map_mm"] = 1000 * facade_thickness(m.points_local + m.origin, plane, patch)
        rows.append(row)
    return rows


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--skip-sim", action="store_true")
    ap.add_argument("--json", default=None)
    ap.add_argument("--seeds", default=None, help="comma-separated seeds for the held-out table")
    ap.add_argument("--vehicle-only", action="store_true")
    ap.add_argument("--cache", default=None, help="folder for .npz copies of the simulated scans")
    ap.add_argument("--profile", action="store_true", help="CPU time by stage of a short build")
    args = ap.parse_args()
    import tempfile

    if args.profile:
        run_profile(args.frames, args.seed, Path(args.cache) if args.cache else None)
        return

    results: dict = {}
    if args.seeds:
        from rich.console import Console
        from rich.table import Table

        cache = Path(args.cache) if args.cache else None
        rows = [bench_vehicle_trajectory(args.frames, int(s), cache) for s in args.seeds.split(",")]
        results["vehicle_seeds"] = rows
        t = Table(title=f"moving VLP-16, {args.frames} frames (goal: ATE <= 5 cm, rot <= 0.1 deg)")
        for c in ("seed", "ATE cm", "rot deg", "worst cm", "kept/skipped", "fps", "skipped / aborted"):
            t.add_column(c)
        for r in rows:
            t.add_row(str(r["seed"]), f"{100 * r['ate_rmse_m']:.2f}", f"{r['are_rmse_deg']:.4f}",
                      f"{100 * r['worst_m']:.1f}", f"{r['kept']}/{r['skipped']}", f"{r['fps']:.1f}",
                      (r["skipped_reasons"] + " " + r["aborted"]).strip()[:80])
        Console().print(t)
        from _report import from_rich, record, variant

        record(variant("build-map-vehicle"),
               "Map building, moving sensor over seeds (`bench_build_map.py`)", from_rich(t))
        if args.vehicle_only:
            if args.json:
                Path(args.json).write_text(json.dumps(results, indent=2, default=float))
            return
    if not args.skip_sim and not args.vehicle_only:
        results["vehicle"] = bench_vehicle(args.frames, args.seed)
        print("vehicle", json.dumps(results["vehicle"], default=float))
        results["roadside"] = bench_roadside(args.frames, args.seed)
        print("roadside", json.dumps(results["roadside"], default=float))
    data = Path(os.environ.get("V2IMAP_SHARED", REPO.parent / "shared")) / "data"
    with tempfile.TemporaryDirectory() as tmp:
        results["real"] = bench_real(data, Path(tmp))
    from rich.console import Console
    from rich.table import Table

    t = Table(title="build-map benchmark")
    t.add_column("run")
    t.add_column("figure")
    t.add_column("value")
    t.add_column("goal")
    goals = {"ate_rmse_m": "<= 0.05", "are_rmse_deg": "<= 0.1", "surface_rms_m": "<= 0.03",
             "ghost_fraction": "<= 0.005", "fps_2thr": ">= 20"}
    for run, vals in results.items():
        if isinstance(vals, dict):
            for k, v in vals.items():
                t.add_row(run, k, f"{v:.4g}" if isinstance(v, float) else str(v), goals.get(k, ""))
        else:
            for row in vals:
                for k, v in row.items():
                    if k != "data":
                        t.add_row(row["data"], k, f"{v:.4g}" if isinstance(v, float) else str(v), "")
    Console().print(t)
    from _report import from_rich, record, variant

    record(variant("build-map"), "Map building (`bench_build_map.py`)", from_rich(t))
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2, default=float))


if __name__ == "__main__":
    main()
