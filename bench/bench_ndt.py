#!/usr/bin/env python3
"""NDT engine benchmark on the real HDL-32 pair, beside the registration anchors.

    .venv/bin/python bench/bench_ndt.py [--rounds 3] [--repeats 10] [--quick]
        [--sim-seeds 0,1,2,3,4] [--sim-frames 10] [--sim-only | --no-sim | --profile-only]

Same data and settings as ``../shared/anchors/registration`` (REFERENCE.md): voxel 0.1 m on
both clouds, NDT resolution 1.0 m, identity start, then the perturbed starts p1 (+1 m, +0.5 m,
+5° yaw) and p2 (+3 m, +15° yaw) applied to the anchors' consensus pose, then a basin sweep
x 0.5–4 m × yaw 10–30°.

Baselines are measured in the same run, in interleaved rounds, each library in its own
process through the anchors' harness ``py_anchors.py`` (two OpenMP runtimes in one process
distort each other's timings, see the anchors' README): small_gicp GICP / VGICP (1 and 2
threads) and Open3D ICP point-to-plane. PCL (pcl::NormalDistributionsTransform and ndt_omp)
is not installed on this machine, so its rows are copied from REFERENCE.md and marked so;
where it is, ``--extra`` (see ``extra_engine``) plugs this engine into the anchors' own
``run_anchors.sh`` so it is timed in the same rounds as PCL and ndt_omp.

Timings: ``median ms`` is the alignment call with the target structure prebuilt (our NdtMap
with its coarse levels; small_gicp's KD-tree/covariances/voxel map), median over repeats,
then median over rounds; ``x GICP`` is the median over rounds of the same-round ratio to
small_gicp GICP single-threaded. The machine is shared and noisy: trust ratios, not ms.

In one process (``in_process_profile``): NDT, small_gicp VGICP and GICP called in turn, call
by call, with 1 and 2 threads, wall and CPU time, the median same-round ratio; then one NDT
alignment split by level and kernel (CPU time), the rest being the optimiser's Python.

Simulated pairs (``sim_pairs_table``; the issue's goal 5 mm / 0.02°): per seed of the
synthetic intersection (``v2imap.sim``) and frame f of 10 Hz sweeps, voxel 0.1 m, start
(+0.5 m, +0.3 m, +0.05 rad yaw) off the exact truth; default options on a target map built
with its viewpoint (the scan's sensor origin, as ``v2imap register`` does), without it (line
rule and line support only), with line voxels dropped instead of given their block's plane
(``line_support=0``), and PCL's model (``line_ratio=0``): VR = the vehicle's VLP-16 sweep (static, ego excluded) to the roadside
HDL-32E sweep of the same stamp; RR = roadside sweep f to sweep f+5 (0.5 s later: pole sway,
moving traffic); VV = vehicle sweep f to sweep f+3 (2.8 m further on). Frames wrap modulo the
frame count. Every pair also runs with small_gicp GICP (the baseline) and again in the static
world (the same intersection, poses and noise draws, every road user taken out).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
SHARED = Path(os.environ.get("V2IMAP_SHARED", REPO.parent / "shared"))
DATA = SHARED / "data" / "hdl32_pair"
ANCHORS = SHARED / "anchors" / "registration"

from v2imap.core.geometry import T_from_xyzrpy, invert_T, rotation_angle_deg  # noqa: E402
from v2imap.io.clouds import read_cloud  # noqa: E402
from v2imap.maps.ndt import NdtConfig, NdtMap, ndt_align  # noqa: E402

REFERENCE_ROWS = [  # REFERENCE.md, not measured here (PCL is not installed)
    ("PCL 1.13 NDT", 1, 312, "0.210 m / 0.60°", "converges", "fails"),
    ("PCL GICP", 1, 151, "0.009 m / 0.12°", "converges", "converges"),
    ("ndt_omp KDTREE", 1, 207, "0.009 m / 0.07°", "converges", "fails at 35 it."),
    ("ndt_omp DIRECT7", 1, 135, "0.004 m / 0.07°", "converges", "fails at 35 it. (0.21 m short)"),
    ("ndt_omp DIRECT1", 1, 54, "0.011 m / 0.14°", "converges", "fails"),
]
PERTURB = {"p1": (1.0, 0.5, 0.0, 5.0), "p2": (3.0, 0.0, 0.0, 15.0)}


def pcl_voxel(points: np.ndarray, leaf: float) -> np.ndarray:
    """The anchors' PCL-compatible voxel centroid filter (float32 cell index like PCL)."""
    ijk = np.floor(points.astype(np.float32) * np.float32(1.0 / leaf)).astype(np.int64)
    _, inv, counts = np.unique(ijk, axis=0, return_inverse=True, return_counts=True)
    sums = np.zeros((len(counts), 3))
    np.add.at(sums, inv.reshape(-1), points)
    return sums / counts[:, None]


def delta(Ta: np.ndarray, Tb: np.ndarray) -> tuple[float, float]:
    return float(np.linalg.norm(Ta[:3, 3] - Tb[:3, 3])), rotation_angle_deg(invert_T(Ta) @ Tb)


def consensus(Ts: list[np.ndarray], gate_t=0.05, gate_r=0.5) -> np.ndarray:
    """The anchors' consensus (compare.py): gate around the median, then average."""
    from scipy.spatial.transform import Rotation

    t_med = np.median([T[:3, 3] for T in Ts], axis=0)
    R_med = Rotation.from_rotvec(np.median([Rotation.from_matrix(T[:3, :3]).as_rotvec()
                                            for T in Ts], axis=0)).as_matrix()
    M = np.eye(4)
    M[:3, :3], M[:3, 3] = R_med, t_med
    keep = [T for T in Ts if delta(M, T)[0] <= gate_t and delta(M, T)[1] <= gate_r]
    if not keep:
        return M
    U, _, Vt = np.linalg.svd(np.mean([T[:3, :3] for T in keep], axis=0))
    C = np.eye(4)
    C[:3, :3] = U @ np.diag([1, 1, np.linalg.det(U @ Vt)]) @ Vt
    C[:3, 3] = np.mean([T[:3, 3] for T in keep], axis=0)
    return C


def run_anchor(methods: str, tag: str, repeats: int, init: np.ndarray | None = None,
               threads: str = "1,2") -> list[dict]:
    cmd = [sys.executable, str(ANCHORS / "py_anchors.py"), str(DATA / "target.pcd"),
           str(DATA / "source.pcd"), "--leaf", "0.1", "--repeats", str(repeats),
           "--max-iter", "35", "--max-corr", "1.0", "--methods", methods, "--threads", threads,
           "--tag", tag]
    if init is not None:
        cmd += ["--init", " ".join(f"{v:.12g}" for v in init.reshape(-1))]
    env = dict(os.environ, OMP_NUM_THREADS="1")
    out = subprocess.run(cmd, capture_output=True, text=True, env=env, check=False)
    if out.returncode != 0:
        print(f"anchor {methods} failed: {out.stderr.strip().splitlines()[-1:]}", file=sys.stderr)
        return []
    rows = [json.loads(line) for line in out.stdout.splitlines() if line.startswith("{")]
    for r in rows:
        r["T"] = np.array(r["transform"])
    return rows


def time_ours(src, m, opts, repeats, init=None):
    ms, res = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        res = ndt_align(src, m, init_T_target_source=init, options=opts)
        ms.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(ms), res


def reference_stationarity(src, m, T) -> tuple[float, tuple[float, float]]:
    """|gradient| of the DIRECT7 score at ``T`` and the size of the Newton step from it."""
    from v2imap.maps._ndt_solver import _Evaluator, _newton_direction

    _, g, H, _ = _Evaluator(src, m.level(1.0), "DIRECT7", 0.55).derivatives(T)
    step, _ = _newton_direction(g, H)
    return float(np.linalg.norm(g)), (float(np.linalg.norm(step[:3])),
                                      math.degrees(float(np.linalg.norm(step[3:]))))


def reference_profile(src, m, T_ref, T_opt, steps: int = 10) -> tuple[list[float], float, float]:
    """The DIRECT7 score of ``m`` (the ndt_omp-compatible map) at poses evenly spaced from
    ``T_ref`` to ``T_opt`` (translation lerp, rotation slerp), and the two poses' distances from
    identity in ndt_omp's 6-D step norm (metres and radians added), along which ndt_omp walks
    from identity in steps of at most ``step_size`` (0.1)."""
    from scipy.spatial.transform import Rotation, Slerp

    from v2imap.maps._ndt_solver import _Evaluator

    ev = _Evaluator(src, m.level(1.0), "DIRECT7", 0.55)
    slerp = Slerp([0.0, 1.0], Rotation.from_matrix(np.stack([T_ref[:3, :3], T_opt[:3, :3]])))
    scores = []
    for a in np.linspace(0.0, 1.0, steps + 1):
        T = np.eye(4)
        T[:3, :3] = slerp([a]).as_matrix()[0]
        T[:3, 3] = (1 - a) * T_ref[:3, 3] + a * T_opt[:3, 3]
        scores.append(float(ev.derivatives(T)[0]))

    def norm6(T):
        return float(np.linalg.norm(np.r_[T[:3, 3], Rotation.from_matrix(T[:3, :3]).as_euler("XYZ")]))

    return scores, norm6(T_ref), norm6(T_opt)


def _euler_R(a: np.ndarray) -> np.ndarray:
    """PCL/ndt_omp's rotation of pose vector angles: AngleAxis X · Y · Z."""
    from scipy.spatial.transform import Rotation

    return Rotation.from_euler("XYZ", a).as_matrix()


def _euler_T(p: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = _euler_R(p[3:]), p[:3]
    return T


def _euler_derivs(ev, p: np.ndarray):
    """Score, gradient and Hessian in ndt_omp's (x, y, z, roll, pitch, yaw) parameters, from our
    kernel's (left rotation-vector perturbation) ones by the chain rule."""
    from scipy.spatial.transform import Rotation

    def omega(dp):
        return Rotation.from_matrix(_euler_R(p[3:] + dp) @ _euler_R(p[3:]).T).as_rotvec()

    s, g, H, _ = ev.derivatives(_euler_T(p))
    eye = np.eye(3)
    J = np.stack([(omega(1e-5 * eye[i]) - omega(-1e-5 * eye[i])) / 2e-5 for i in range(3)], 1)
    h = 1e-4
    W = np.array([[g[3:] @ (omega(h * (eye[i] + eye[j])) - omega(h * (eye[i] - eye[j]))
                            - omega(h * (eye[j] - eye[i])) + omega(-h * (eye[i] + eye[j])))
                   / (4 * h * h) for j in range(3)] for i in range(3)])
    Jf = np.eye(6)
    Jf[3:, 3:] = J
    He = Jf.T @ H @ Jf
    He[3:, 3:] += W
    return s, Jf.T @ g, He


def _mt_trial(iv, a_t, f_t, g_t):
    """More-Thuente trial value selection (the paper's cases 1-4, as PCL's code)."""
    a_l, f_l, g_l, a_u, f_u, g_u = iv

    def cubic(a0, f0, g0):
        z = 3 * (f_t - f0) / (a_t - a0) - g_t - g0
        w = math.sqrt(max(z * z - g_t * g0, 0.0))
        return a0 + (a_t - a0) * (w - g0 - z) / (g_t - g0 + 2 * w)

    if f_t > f_l:
        a_c = cubic(a_l, f_l, g_l)
        a_q = a_l - 0.5 * (a_l - a_t) * g_l / (g_l - (f_l - f_t) / (a_l - a_t))
        return a_c if abs(a_c - a_l) < abs(a_q - a_l) else 0.5 * (a_q + a_c)
    if g_t * g_l < 0 or abs(g_t) <= abs(g_l):
        a_c = cubic(a_l, f_l, g_l)
        a_s = a_l - (a_l - a_t) / (g_l - g_t) * g_l
        if g_t * g_l < 0:
            return a_c if abs(a_c - a_t) >= abs(a_s - a_t) else a_s
        nxt = a_c if abs(a_c - a_t) < abs(a_s - a_t) else a_s
        far = a_t + 0.66 * (a_u - a_t)
        return min(far, nxt) if a_t > a_l else max(far, nxt)
    return cubic(a_u, f_u, g_u)


def _mt_update(iv, a_t, f_t, g_t):
    a_l, f_l, g_l, a_u, f_u, g_u = iv
    if f_t > f_l:
        return (a_l, f_l, g_l, a_t, f_t, g_t), False
    if g_t * (a_l - a_t) > 0:
        return (a_t, f_t, g_t, a_u, f_u, g_u), False
    if g_t * (a_l - a_t) < 0:
        return (a_t, f_t, g_t, a_l, f_l, g_l), False
    return iv, True


def emulate_ndt_omp(src, m, *, step_size=0.1, eps=0.01, max_iterations=35):
    """ndt_omp's optimiser (Newton on the Euler pose vector, More-Thuente line search in
    [eps/2, step_size], stop when the accepted step < eps or past max_iterations) on our
    ndt_omp-compatible objective, from identity: where ndt_omp would stop on that objective."""
    from v2imap.maps._ndt_solver import _Evaluator

    ev = _Evaluator(src, m.level(1.0), "DIRECT7", 0.55)
    mu, nu = 1e-4, 0.9
    p = np.zeros(6)
    s, g, H = _euler_derivs(ev, p)
    it = 0
    while True:
        d = np.linalg.lstsq(H, -g, rcond=None)[0]
        n = float(np.linalg.norm(d))
        if n == 0 or not math.isfinite(n):
            break
        d /= n
        phi0, dphi0 = -s, -(g @ d)
        if dphi0 > 0:
            d, dphi0 = -d, -dphi0
        iv = (0.0, 0.0, (1 - mu) * dphi0) * 2
        a = min(max(n, eps / 2), step_size)
        done, open_interval, trials = False, True, 0
        while True:
            s, g, H = _euler_derivs(ev, p + a * d)
            phi, dphi = -s, -(g @ d)
            psi, dpsi = phi - phi0 - mu * dphi0 * a, dphi - mu * dphi0
            if trials:
                if open_interval and psi <= 0 and dpsi >= 0:
                    open_interval = False
                    a_l, f_l, g_l, a_u, f_u, g_u = iv
                    iv = (a_l, f_l + phi0 - mu * dphi0 * a_l, g_l + mu * dphi0,
                          a_u, f_u + phi0 - mu * dphi0 * a_u, g_u + mu * dphi0)
                iv, done = _mt_update(iv, a, psi, dpsi) if open_interval else _mt_update(iv, a, phi, dphi)
            if done or trials >= 10 or (psi <= 0 and dphi <= -nu * dphi0):
                break
            a = _mt_trial(iv, a, psi, dpsi) if open_interval else _mt_trial(iv, a, phi, dphi)
            a = min(max(a, eps / 2), step_size)
            trials += 1
        p = p + a * d
        if it > max_iterations or (it and abs(a) < eps):
            break
        it += 1
    return _euler_T(p), it + 1


def extra_engine(argv: list[str]) -> int:
    """The anchors' ``run_anchors.sh`` EXTRA hook: ``bench_ndt.py --extra TAG [--repeats N]
    [--max-iter N] [--init "16 numbers"]`` prints one harness JSON line per variant, so where
    PCL is installed this engine is timed in the same rounds as PCL and ndt_omp:

        EXTRA="$PWD/.venv/bin/python $PWD/bench/bench_ndt.py --extra" \\
            ../shared/anchors/registration/run_anchors.sh TARGET SOURCE OUT
    """
    from scipy.spatial import cKDTree

    ap = argparse.ArgumentParser()
    ap.add_argument("tag")
    ap.add_argument("--repeats", type=int, default=10)
    ap.add_argument("--max-iter", type=int, default=35)
    ap.add_argument("--init", default=None)
    ap.add_argument("--target", default=str(DATA / "target.pcd"))
    ap.add_argument("--source", default=str(DATA / "source.pcd"))
    a = ap.parse_args(argv)

    def load(path):
        p = read_cloud(path).points_xyz
        return pcl_voxel(p[np.isfinite(p).all(1)], 0.1)

    tgt, src = load(a.target), load(a.source)
    init = np.eye(4) if not a.init else np.array([float(v) for v in a.init.split()]).reshape(4, 4)
    tree = cKDTree(tgt)
    for th in (1, 2):
        opts = NdtConfig(max_iterations=a.max_iter, num_threads=th)
        setup, align, r = [], [], None
        for _ in range(max(1, a.repeats)):
            t0 = time.perf_counter()
            m = NdtMap.build(tgt, 1.0)
            m.prepare(opts)
            t1 = time.perf_counter()
            r = ndt_align(src, m, init_T_target_source=init, options=opts)
            t2 = time.perf_counter()
            setup.append((t1 - t0) * 1e3)
            align.append((t2 - t1) * 1e3)
        moved = src @ r.T_target_source[:3, :3].T + r.T_target_source[:3, 3]
        d, _ = tree.query(moved, k=1)
        print(json.dumps({
            "method": "v2imap_ndt_DIRECT7", "impl": "v2imap", "threads": th, "tag": a.tag,
            "n_target": len(tgt), "n_source": len(src), "converged": bool(r.converged),
            "fitness": float(np.mean(d * d)), "iterations": r.iterations,
            "transform_probability": r.transform_probability, "nvtl": r.nvtl,
            "median_ms": statistics.median(align), "min_ms": min(align),
            "median_setup_ms": statistics.median(setup),
            "median_total_ms": statistics.median([x + y for x, y in zip(setup, align, strict=True)]),
            "repeats": a.repeats, "transform": r.T_target_source.tolist()}), flush=True)
    return 0


def in_process_profile(tgt: np.ndarray, src: np.ndarray, rounds: int, repeats: int) -> None:
    """NDT against small_gicp VGICP and GICP in one process, interleaved call by call, 1 and 2
    threads, warm (targets prebuilt, every kernel loaded): median wall and CPU ms per
    alignment and the median same-round ratio, then where one NDT alignment's time goes (per
    level: kernel calls and their time; the rest is the optimiser's Python)."""
    import collections

    import small_gicp as sg

    from v2imap.maps import _score_kernels as K

    def vgicp_state(th):
        t, s = sg.PointCloud(tgt), sg.PointCloud(src)
        for c in (t, s):
            sg.estimate_covariances(c, sg.KdTree(c, num_threads=th), num_neighbors=20, num_threads=th)
        vm = sg.GaussianVoxelMap(1.0)
        vm.insert(t)
        return t, s, sg.KdTree(t, num_threads=th), vm

    def timed(fn):
        w, c = time.perf_counter(), time.process_time()
        fn()
        return (time.perf_counter() - w) * 1e3, (time.process_time() - c) * 1e3

    m = NdtMap.build(tgt, 1.0)
    m.prepare(NdtConfig())
    print()
    print(f"In one process, interleaved ({rounds} rounds x {repeats} calls each): NDT defaults "
          f"(8-4-2-1 m, DIRECT7, 2 grids at 1 m) vs small_gicp (1 m correspondence gate, 35 "
          f"iterations max, VGICP voxel 1 m); CPU ms is the process's CPU time per call")
    print("| method | threads | median wall ms | median CPU ms | NDT / this (wall) | NDT / this (CPU) |")
    print("|---|---|---|---|---|---|")
    for th in (1, 2):
        t, s, tt, vm = vgicp_state(th)
        opts = NdtConfig(num_threads=th)
        fns = {"v2imap NDT": lambda o=opts: ndt_align(src, m, options=o),
               "small_gicp VGICP": lambda vm=vm, s=s, th=th: sg.align(
                   vm, s, max_correspondence_distance=1.0, num_threads=th, max_iterations=35),
               "small_gicp GICP": lambda t=t, s=s, tt=tt, th=th: sg.align(
                   t, s, tt, registration_type="GICP", max_correspondence_distance=1.0,
                   num_threads=th, max_iterations=35)}
        for f in fns.values():
            f()
        per: dict[str, list] = {k: [] for k in fns}
        for _ in range(rounds):
            for _ in range(repeats):
                for k, f in fns.items():
                    per[k].append(timed(f))
        ours = per["v2imap NDT"]
        for k, v in per.items():
            rw = statistics.median(a[0] / b[0] for a, b in zip(ours, v, strict=True))
            rc = statistics.median(a[1] / b[1] for a, b in zip(ours, v, strict=True) if b[1] > 0)
            print(f"| {k} | {th} | {statistics.median(x[0] for x in v):.1f} | "
                  f"{statistics.median(x[1] for x in v):.1f} | {rw:.2f} | {rc:.2f} |")

    # where the time goes: the kernels wrapped with timers for this part only
    stats: dict = collections.defaultdict(lambda: [0, 0.0])
    originals = {n: getattr(K, n) for n in ("score_derivatives", "score_metrics")}

    def wrap(name, f):
        def timed_kernel(*a):
            c = time.process_time()
            out = f(*a)
            st = stats[(f"{a[3]:g} m", name, len(a[0]))]
            st[0] += 1
            st[1] += (time.process_time() - c) * 1e3
            return out
        return timed_kernel

    opts = NdtConfig(num_threads=1)
    n = rounds * repeats
    try:
        for name, f in originals.items():
            setattr(K, name, wrap(name, f))
        c0 = time.process_time()
        for _ in range(n):
            r = ndt_align(src, m, options=opts)
        total = (time.process_time() - c0) * 1e3 / n
    finally:
        for name, f in originals.items():
            setattr(K, name, f)
    print()
    print(f"One NDT alignment (1 thread, CPU ms per alignment, mean of {n}; iterations per "
          f"level {r.iterations_per_level}; the final level scores {r.overlapping_grids} grids)")
    print("| level | kernel | source points | calls | CPU ms | share |")
    print("|---|---|---|---|---|---|")
    spent = 0.0
    for (lvl, name, pts), (calls, ms) in sorted(stats.items(), key=lambda kv: -float(kv[0][0][:-2])):
        spent += ms / n
        print(f"| {lvl} | {name} | {pts} | {calls / n:g} | {ms / n:.2f} | {ms / n / total:.0%} |")
    print(f"| all | optimiser (Python: Newton steps, line search, health figures) | | | "
          f"{total - spent:.2f} | {(total - spent) / total:.0%} |")
    print(f"| all | total | {len(src)} | | {total:.2f} | 100% |")


def _sim_pairs(seed: int, frames: int, static: bool = False):
    """(kind, frame, source, target, T_target_source) of one seed's VR, RR and VV pairs;
    ``static``: the same intersection and sensor paths with every road user taken out."""
    from v2imap.filters import voxel_grid
    from v2imap.sim import HDL32E, VLP16, build_scenario, simulate_scan

    scn = build_scenario(seed=seed, frames=frames)
    rng = np.random.default_rng(seed)
    everyone = tuple(a.track_id for a in scn.actors)
    rs, vs = [], []
    for f in range(frames):
        st = int(scn.stamps_ns[f])
        T_rs, T_v = scn.roadside_T_world_lidar(st), scn.vehicle_T_world_lidar(st)
        a = simulate_scan(scn.scene_at(st, exclude_track_ids=everyone if static else ()), T_rs,
                          HDL32E, rng, stamp_ns=st)
        b = simulate_scan(scn.scene_at(st, exclude_track_ids=everyone if static else (0,)), T_v,
                          VLP16, rng, stamp_ns=st)
        rs.append((voxel_grid(a, 0.1).points_xyz, T_rs))
        vs.append((voxel_grid(b, 0.1).points_xyz, T_v))
    out = []
    for f in range(frames):
        for kind, (src, Ts), (tgt, Tt) in (("VR", vs[f], rs[f]), ("RR", rs[f], rs[(f + 5) % frames]),
                                           ("VV", vs[f], vs[(f + 3) % frames])):
            out.append((kind, f, src, tgt, invert_T(Tt) @ Ts))
    return out


def _small_gicp(src: np.ndarray, tgt: np.ndarray, init: np.ndarray) -> np.ndarray:
    """small_gicp GICP with the anchors' settings (1 m correspondence gate), T_target_source."""
    import small_gicp

    return small_gicp.align(tgt, src, init_T_target_source=init, registration_type="GICP",
                            max_correspondence_distance=1.0, num_threads=1).T_target_source


def sim_pairs_table(seeds: list[int], frames: int) -> None:
    """Print the simulated-pairs accuracy table (module docstring): per world, pair kind and
    model, max / median translation and rotation error over the pairs and how many meet the
    goal (per seed for the default model)."""
    default = "default, map with viewpoint"
    # (name, options, build the target map with its viewpoint, the scan's sensor origin);
    # options None = the small_gicp GICP baseline
    models = ((default, NdtConfig(num_threads=1), True),
              ("default, no viewpoint (line rule + support only)", NdtConfig(num_threads=1), False),
              ("one grid (overlapping_grids=1), viewpoint",
               NdtConfig(overlapping_grids=1, num_threads=1), True),
              ("line voxels dropped (line_support=0), viewpoint",
               NdtConfig(line_support=0, num_threads=1), True),
              ("PCL model (line_ratio=0)", NdtConfig(line_ratio=0.0, num_threads=1), False),
              ("small_gicp GICP (baseline, 1 m gate)", None, False))
    worlds = (("with traffic", False, models), ("static (road users removed)", True,
                                                 (models[0], models[-1])))
    P = T_from_xyzrpy(0.5, 0.3, 0.0, 0.0, 0.0, 0.05)
    rows: dict[tuple[str, str, str, int], list] = {}
    for world, static, mods in worlds:
        for seed in seeds:
            for kind, _f, src, tgt, T_true in _sim_pairs(seed, frames, static):
                maps = {False: NdtMap.build(tgt, 1.0), True: NdtMap.build(tgt, 1.0, viewpoint=(0, 0, 0))}
                for name, opts, vp in mods:
                    if opts is None:
                        T, conv = _small_gicp(src, tgt, P @ T_true), True
                    else:
                        r = ndt_align(src, maps[vp], init_T_target_source=P @ T_true, options=opts)
                        T, conv = r.T_target_source, r.converged
                    rows.setdefault((world, kind, name, seed), []).append((*delta(T_true, T), conv))
            print(f"simulated pairs ({world}): seed {seed} done", file=sys.stderr)
    print()
    print(f"Simulated pairs (seeds {','.join(map(str, seeds))} x {frames} frames; goal 5 mm / "
          f"0.02°): error of the result vs the exact truth")
    print("| world | pair | model | seed | max mm | median mm | max ° | median ° | within goal | "
          "flagged converged |")
    print("|---|---|---|---|---|---|---|---|---|---|")

    def line(world, kind, name, seed, e):
        a = np.array([x[:2] for x in e])
        ok = int(np.sum((a[:, 0] <= 0.005) & (a[:, 1] <= 0.02)))
        print(f"| {world} | {kind} | {name} | {seed} | {a[:, 0].max() * 1e3:.1f} | "
              f"{np.median(a[:, 0]) * 1e3:.1f} | {a[:, 1].max():.3f} | {np.median(a[:, 1]):.3f} | "
              f"{ok}/{len(e)} | {sum(x[2] for x in e)}/{len(e)} |")

    for world, _, mods in worlds:
        for kind in ("VR", "RR", "VV"):
            for name, _, _ in mods:
                if name == default:
                    for seed in seeds:
                        line(world, kind, name, seed, rows[(world, kind, name, seed)])
                line(world, kind, name, "all", [x for seed in seeds for x in rows[(world, kind, name, seed)]])


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] == "--extra":
        return extra_engine(argv[1:])
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--repeats", type=int, default=10)
    ap.add_argument("--quick", action="store_true", help="1 round, 5 repeats, no anchor sweep")
    ap.add_argument("--no-anchor-sweep", action="store_true")
    ap.add_argument("--sim-seeds", default="0,1,2,3,4", help="seeds of the simulated-pairs table")
    ap.add_argument("--sim-frames", type=int, default=10, help="frames per seed (>= 6)")
    ap.add_argument("--sim-only", action="store_true", help="only the simulated-pairs table")
    ap.add_argument("--no-sim", action="store_true", help="skip the simulated-pairs table")
    ap.add_argument("--profile-only", action="store_true",
                    help="only the in-process comparison with small_gicp and the time profile")
    args = ap.parse_args(argv)
    seeds = [int(v) for v in args.sim_seeds.split(",") if v.strip()]
    if args.sim_only:
        sim_pairs_table(seeds, args.sim_frames)
        return 0
    if args.quick:
        args.rounds, args.repeats, args.no_anchor_sweep = 1, 5, True
    if not DATA.is_dir():
        print(f"{DATA} is absent; nothing to benchmark", file=sys.stderr)
        return 2

    def load(name):
        p = read_cloud(DATA / name).points_xyz
        return pcl_voxel(p[np.isfinite(p).all(1)], 0.1)

    tgt, src = load("target.pcd"), load("source.pcd")
    if args.profile_only:
        ndt_align(src, NdtMap.build(tgt, 1.0))  # load the kernels before timing
        in_process_profile(tgt, src, args.rounds, args.repeats)
        return 0
    T_opt = np.loadtxt(DATA / "T_ndt_optimum.txt")
    print(f"hdl32_pair: {len(tgt)} target / {len(src)} source points after the 0.1 m voxel grid")

    variants = [("DIRECT7", 1), ("DIRECT7", 2), ("DIRECT1", 1), ("DIRECT26", 1), ("RADIUS", 1)]
    build_ms = []
    m = None
    for _ in range(5):
        t0 = time.perf_counter()
        m = NdtMap.build(tgt, 1.0)
        m.prepare(NdtConfig())
        build_ms.append((time.perf_counter() - t0) * 1e3)
    ndt_align(src, m)  # load the kernels (numba cache) before timing
    # koide3/ndt_omp's objective (the REFERENCE optimum's): PCL grid at 0, ndt_omp covariance
    m_omp = NdtMap.build_ndt_omp_compatible(tgt, 1.0)
    omp_opts = NdtConfig.ndt_omp_compatible(num_threads=1)
    m_omp.prepare(omp_opts)

    ours: dict[tuple[str, int], list] = {v: [] for v in variants}
    omp_runs: list = []
    anchors: dict[tuple[str, int], list] = {}
    for rnd in range(args.rounds):
        for row in run_anchor("small_gicp_gicp,small_gicp_vgicp", f"identity#{rnd}", args.repeats):
            anchors.setdefault((row["method"], row["threads"]), []).append(row)
        # all three Open3D methods vote in the consensus, as in REFERENCE.md's Python part
        for row in run_anchor("o3d_icp_p2p,o3d_icp_p2l,o3d_gicp", f"identity#{rnd}",
                              args.repeats if rnd == 0 else 3, threads="1"):
            anchors.setdefault((row["method"], row["threads"]), []).append(row)
        for search, th in variants:
            ms, r = time_ours(src, m, NdtConfig(neighbor_search=search, num_threads=th), args.repeats)
            ours[(search, th)].append((ms, r))
        ms, r = time_ours(src, m_omp, omp_opts, args.repeats)
        omp_runs.append((ms, r))
        print(f"round {rnd + 1}/{args.rounds} done", file=sys.stderr)

    C = consensus([rows[0]["T"] for (meth, th), rows in anchors.items() if th == 1])
    gicp_ms = [r["median_ms"] for r in anchors.get(("small_gicp_gicp", 1), [])]

    # perturbed starts around the consensus (as run_anchors.sh)
    inits = {k: T_from_xyzrpy(x, y, z, 0, 0, math.radians(w)) @ C for k, (x, y, z, w) in PERTURB.items()}
    pert_anchor: dict[tuple[str, int, str], dict] = {}
    for tag, init in inits.items():
        for row in run_anchor("small_gicp_gicp,small_gicp_vgicp", tag, 1, init, threads="1"):
            pert_anchor[(row["method"], 1, tag)] = row
        for row in run_anchor("o3d_icp_p2l", tag, 1, init, threads="1"):
            pert_anchor[(row["method"], 1, tag)] = row

    T_ours = ours[("DIRECT7", 1)][0][1].T_target_source

    def fmt(d):
        return f"{d[0]:.3f} m / {d[1]:.2f}°"

    def ok_cons(T):
        d = delta(C, T)
        return d[0] <= 0.1 and d[1] <= 0.5

    print()
    print("REFERENCE.md consensus (9 methods incl. PCL/ndt_omp): t = [0.4830, 0.1147, -0.0240] m, "
          "|r| = 0.759°")
    print(f"consensus of this run's anchors: t = {np.round(C[:3, 3], 4).tolist()} m, "
          f"|r| = {rotation_angle_deg(C):.3f}°; REFERENCE.md NDT optimum (ndt_omp DIRECT7) "
          f"is {fmt(delta(C, T_opt))} from it")
    print(f"NdtMap build (target, 1 m + derived 2, 4, 8 m levels): median "
          f"{statistics.median(build_ms):.1f} ms over {len(build_ms)}")
    print()
    head = ["method", "threads", "median ms", "x small_gicp GICP(1)", "iters",
            "Δt / Δr vs consensus", "Δt / Δr vs NDT optimum (REFERENCE)",
            "p1 (+1 m, +0.5 m, +5°): Δ vs consensus, it, ok", "p2 (+3 m, +15°): Δ, it, ok"]
    print("| " + " | ".join(head) + " |")
    print("|" + "---|" * len(head))
    for (search, th), runs in ours.items():
        mss = [x[0] for x in runs]
        r = runs[0][1]
        ratio = (f"{statistics.median([a / b for a, b in zip(mss, gicp_ms, strict=True)]):.2f}"
                 if len(gicp_ms) == len(mss) else "n/a")
        cells = [f"v2imap NDT {search}", str(th), f"{statistics.median(mss):.1f}", ratio,
                 str(r.iterations), fmt(delta(C, r.T_target_source)),
                 fmt(delta(T_opt, r.T_target_source))]
        for tag, init in inits.items():
            if th != 1:
                cells.append("same as 1 thread" if tag == "p1" else "")
                continue
            rp = ndt_align(src, m, init_T_target_source=init,
                           options=NdtConfig(neighbor_search=search, num_threads=1))
            d = delta(C, rp.T_target_source)
            cells.append(f"{fmt(d)}, {rp.iterations}, "
                         f"{'yes' if ok_cons(rp.T_target_source) else 'NO'}"
                         f"{'' if rp.converged == ok_cons(rp.T_target_source) else ' (flag disagrees!)'}")
        print("| " + " | ".join(cells) + " |")
    mss = [x[0] for x in omp_runs]
    r = omp_runs[0][1]
    ratio = (f"{statistics.median([a / b for a, b in zip(mss, gicp_ms, strict=True)]):.2f}"
             if len(gicp_ms) == len(mss) else "n/a")
    cells = ["v2imap NDT ndt_omp-compatible (grid at 0, ndt_omp covariance, DIRECT7, 1 m only)",
             "1", f"{statistics.median(mss):.1f}", ratio, str(r.iterations),
             fmt(delta(C, r.T_target_source)), fmt(delta(T_opt, r.T_target_source))]
    for init in inits.values():
        rp = ndt_align(src, m_omp, init_T_target_source=init, options=omp_opts)
        d = delta(C, rp.T_target_source)
        cells.append(f"{fmt(d)}, {rp.iterations}, {'yes' if ok_cons(rp.T_target_source) else 'NO'}")
    print("| " + " | ".join(cells) + " |")
    for (meth, th), rows in anchors.items():
        mss = [x["median_ms"] for x in rows]
        ratio = (f"{statistics.median([a / b for a, b in zip(mss, gicp_ms, strict=True)]):.2f}"
                 if len(gicp_ms) == len(mss) else "n/a")
        r = rows[0]
        cells = [f"{meth} ({r['impl']})", str(th), f"{statistics.median(mss):.1f}", ratio,
                 str(r.get("iterations") or "-"), fmt(delta(C, r["T"])), fmt(delta(T_opt, r["T"]))]
        for tag in inits:
            p = pert_anchor.get((meth, th, tag))
            if p is None:
                cells.append("" if th != 1 else "n/a")
                continue
            cells.append(f"{fmt(delta(C, p['T']))}, {p.get('iterations') or '-'}, "
                         f"{'yes' if ok_cons(p['T']) else 'NO'}")
        print("| " + " | ".join(cells) + " |")
    for name, th, ms, dc, p1, p2 in REFERENCE_ROWS:
        print(f"| {name} (REFERENCE.md, not this run: PCL not installed) | {th} | {ms} | "
              f"{ms / 26.5:.2f} (vs REFERENCE's 26.5) | - | {dc} | - | {p1} | {p2} |")

    print()
    print("Accuracy goal (within 1 cm / 0.05° of REFERENCE's NDT optimum):")
    m_vp = NdtMap.build(tgt, 1.0, viewpoint=(0, 0, 0))  # target.pcd is one scan, sensor frame
    r_vp = ndt_align(src, m_vp, options=NdtConfig(num_threads=1))
    for name, res in (("defaults (grid offset, PCL covariance + line rule and support, 8-4-2-1 m)", ours[("DIRECT7", 1)][0][1]),
                      ("defaults, map with viewpoint (0, 0, 0) (+ edge-on rule; v2imap register)", r_vp),
                      ("ndt_omp-compatible preset", omp_runs[0][1])):
        dt, dr = delta(T_opt, res.T_target_source)
        print(f"  {name}: {dt * 100:.2f} cm / {dr:.3f}° -> "
              f"{'met' if dt <= 0.01 and dr <= 0.05 else 'MISSED'}")
    # NDT's own optimum depends on where the voxel grid starts (a DIRECT7 score is
    # discontinuous across voxel faces): the spread over grid origins is the scale at which
    # "within 1 cm of another NDT's optimum" can be judged
    spread = []
    for origin in ((0.0, 0.0, 0.0), (0.1, 0.7, 0.6), (0.9, 0.4, 0.3), (0.5, 0.5, 0.5)):
        r_g = ndt_align(src, NdtMap.build(tgt, 1.0, grid_origin=origin, viewpoint=(0, 0, 0)),
                        options=NdtConfig(num_threads=1))
        spread.append((origin, *delta(T_opt, r_g.T_target_source)))
    print("  the same defaults with other voxel-grid origins: " + "; ".join(
        f"{o}: {dt * 100:.2f} cm / {dr:.3f}°" for o, dt, dr in spread))
    g, step = reference_stationarity(src, m_omp, T_opt)
    print(f"  under the ndt_omp-compatible objective, the REFERENCE pose is not a stationary "
          f"point: |gradient| {g:.0f} (score units), Newton step there "
          f"{step[0] * 100:.2f} cm / {step[1]:.3f}°")
    prof, n_ref, n_opt = reference_profile(src, m_omp, T_opt, omp_runs[0][1].T_target_source)
    rising = all(b >= a for a, b in zip(prof[:-1], prof[1:], strict=True))
    print(f"  that objective's score from the REFERENCE pose to its optimum (ours, "
          f"{fmt(delta(T_opt, omp_runs[0][1].T_target_source))} away), in 10 steps: "
          f"{' '.join(f'{v:.0f}' for v in prof)} ({'rising all the way' if rising else 'NOT monotonic'}"
          f"; +{prof[-1] - prof[0]:.0f}); from identity, in ndt_omp's 6-D step norm, the REFERENCE "
          f"pose is {n_ref:.3f} away and the optimum {n_opt:.3f}; ndt_omp stopped after 6 "
          f"iterations (the anchors' table), consistent with 5 steps capped at step_size 0.1 "
          f"and a sixth under its 1 cm stop test, short of the optimum")
    T_emu, it_emu = emulate_ndt_omp(src, m_omp)
    print(f"  ndt_omp's optimiser emulated on that objective (Newton on Euler angles, More-Thuente, "
          f"stop at step < 1 cm) stops after {it_emu} iterations at {fmt(delta(T_opt, T_emu))} from "
          f"REFERENCE and {fmt(delta(omp_runs[0][1].T_target_source, T_emu))} from our optimum "
          f"of it: REFERENCE's pose is not reproduced by the model as documented")

    # basin sweep around each method's own identity result (ours) / the consensus (anchors)
    print()
    print("Basin sweep: start = Δ(x, 0, 0, 0, 0, yaw) · optimum; NDT ok = within 2 cm / 0.1° of "
          "its identity result and flagged converged; anchors ok = within 0.1 m / 0.5° of the "
          "consensus (the anchors' own criterion).")
    yaws = (10.0, 20.0, 30.0)
    xs = (0.5, 1.0, 2.0, 3.0, 4.0)
    print("| method | x m | " + " | ".join(f"yaw {y:g}°" for y in yaws) + " |")
    print("|---|---|" + "---|" * len(yaws))
    for x in xs:
        cells = []
        for y in yaws:
            init = T_from_xyzrpy(x, 0, 0, 0, 0, math.radians(y)) @ T_ours
            t0 = time.perf_counter()
            r = ndt_align(src, m, init_T_target_source=init, options=NdtConfig(num_threads=1))
            ms = (time.perf_counter() - t0) * 1e3
            d = delta(T_ours, r.T_target_source)
            good = d[0] <= 0.02 and d[1] <= 0.1
            cells.append(f"{'yes' if good and r.converged else 'NO'} ({r.iterations} it, {ms:.0f} ms)"
                         + ("" if good == r.converged else f" flag={r.converged}"))
        print(f"| v2imap NDT DIRECT7 | {x:g} | " + " | ".join(cells) + " |")
    if not args.no_anchor_sweep:
        for meth in ("small_gicp_gicp", "o3d_icp_p2l"):
            for x in xs:
                cells = []
                for y in yaws:
                    init = T_from_xyzrpy(x, 0, 0, 0, 0, math.radians(y)) @ C
                    rows = run_anchor(meth, "sweep", 1, init, threads="1")
                    cells.append("n/a" if not rows else
                                 ("yes" if ok_cons(rows[0]["T"]) else
                                  "NO ({:.2f} m / {:.1f}°)".format(*delta(C, rows[0]["T"]))))
                print(f"| {meth} | {x:g} | " + " | ".join(cells) + " |")
    print("| ndt_omp DIRECT7 (REFERENCE.md) | 0.5-3 | converges to 3 m / 30° only with 40+ iterations | | |")
    in_process_profile(tgt, src, args.rounds, args.repeats)
    if not args.no_sim:
        sim_pairs_table(seeds, args.sim_frames)
    return 0


if __name__ == "__main__":
    from _report import record, tee, text_to_markdown, variant

    with tee() as printed:
        rc = main()
    if rc == 0 and sys.argv[1:2] != ["--extra"]:
        record(variant("ndt"), "NDT registration (`bench_ndt.py`)",
               text_to_markdown(printed.getvalue()))
    sys.exit(rc)
