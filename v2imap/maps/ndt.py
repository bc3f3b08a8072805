"""NDT registration (point-to-distribution, Magnusson 2009): the engine under ``v2imap register``,
map building and localization.

API
---
``NdtMap.build(points_xyz, resolutions, ...)`` (:mod:`v2imap.maps.ndt_map`)
    Voxel Gaussians of a target cloud at one or more resolutions (metres), built once and
    extended with ``add_points``; coarser integer multiples of a built resolution are derived
    from its sums, so ``NdtMap.build(pts, 1.0)`` serves the default 8 → 4 → 2 → 1 m schedule.
    ``NdtMap.build_ndt_omp_compatible`` with ``NdtConfig.ndt_omp_compatible()`` is
    koide3/ndt_omp's objective.
``ndt_align(source_xyz, target_map, *, init_T_target_source=np.eye(4), options=NdtConfig())``
    → :class:`RegistrationResult`. Newton's method with the analytic Hessian, a trust-region
    cap and a backtracking (Armijo) line search, coarse-to-fine over ``options.coarse_to_fine``
    then ``options.resolution``.
``score_pose(source_xyz, target_map, T_target_source, ...)``
    → ``(transform_probability, nvtl)`` without optimising (multi-hypothesis scoring).
``register_clouds`` (:mod:`v2imap.maps.registration`)
    Voxel-filter both clouds, build the map, align: what ``v2imap register`` runs.

Model and score
---------------
PCL's model: per-voxel unbiased covariance from at least ``min_points_per_voxel`` points,
eigenvalues clamped to ``eigenvalue_ratio`` of the largest. Two rules on top, for a target that
is one scan:

* *Line voxels* (middle eigenvalue below ``line_ratio`` of the largest: one or two scan lines
  grazing the voxel) would become tubes along the target's scan lines and pull another scan's
  points, which lie elsewhere on the same surface, onto those lines — a bias of the optimum.
  Such a voxel gets a surface Gaussian when the block of voxels ``line_support`` around it is
  planar (that plane's normal, almost no information across it in the plane), else none.
* *Edge-on planes* (``edge_on_deg``, with ``NdtMap.build(..., viewpoint=)``): a planar voxel
  whose plane contains the line of sight is one beam's scan cone rather than a surface (a real
  surface seen that edge-on returns almost nothing) and gets no Gaussian.

``line_ratio=0``, ``edge_on_deg=0`` (and :data:`MAPPING_ENGINE_VALUES`, which maps built from
many scans use) is PCL's model. A source point ``x`` moved to ``x'`` scores
``Σ_k -d1 exp(-d2/2 q_kᵀ Σ_k⁻¹ q_k)``, ``q_k = x' - μ_k``, with PCL's outlier-mixture constants
d1, d2 (:func:`gauss_constants`), summed over the neighbour voxels of ``neighbor_search``:
DIRECT1 (own voxel), DIRECT7 (own + 6 faces), DIRECT26 (own + all 26 around) or RADIUS (every
voxel whose mean lies within one resolution).

Overlapping grids (``overlapping_grids``, after Biber & Strasser's four offset grids): a DIRECT7
score jumps where a point crosses a voxel face; the final level optimises the mean score over K
grids offset by half a voxel, whose faces lie elsewhere, so the optimum depends less on where
one grid's faces fall (one kernel pass scores them all: each point is moved once and its
Hessian terms assembled once). Coarse levels and the reported TP / NVTL / fitness use the
first grid.

Pose parameterisation (derivatives, Hessian, covariance): ``δ = (τ, ω)`` perturbs
``T = [R, t]`` to ``[Exp(ω) R, t + τ]``: τ is the source origin's displacement in target axes
(metres), ω a rotation vector about the source origin in target axes (radians).

Convergence and health
----------------------
* ``step_converged``: the Newton step at the final resolution is below
  ``transformation_epsilon`` (m) and ``rotation_epsilon`` (rad); hitting ``max_iterations``
  is never convergence (``hit_max_iterations``).
* ``converged`` = ``step_converged`` and the final pose is plausible: at least ``min_overlap``
  of the source points have a map voxel near them, NVTL/(-d1) ≥ ``min_nvtl_ratio``,
  ``fit_ratio`` ≥ ``min_fit_ratio``, and the result lies within ``max_correction`` (m) /
  ``max_correction_deg`` of the initial guess. Otherwise ``reason`` says why in one line.
  Right poses and wrong local optima overlap in either figure alone; both together separate
  them.
* Metrics at the final pose, final resolution, all source points: ``transform_probability``
  = score / N (PCL); ``nvtl`` = mean over points with a neighbour of the best single-voxel
  score (Autoware), bounded by -d1; ``fitness`` = mean squared distance of those points to
  the nearest neighbour-voxel *mean* (m²); ``inlier_ratio`` = fraction of points with a
  neighbour; ``fit_ratio`` = fraction of those whose best voxel likelihood exceeds 0.1.
* ``hessian``: Hessian of the score at the last Newton iterate (negative definite at a clean
  optimum, PCL's sign); ``covariance`` = (-hessian)⁻¹, the Laplace approximation
  (eigenvalues floored at 1e-9 of the largest so it always exists).
* ``degenerate``: the translation information left after the rotation is optimised out
  (Schur complement of -hessian) has a smallest / largest eigenvalue ratio (``degeneracy``)
  below ``degeneracy_ratio``; ``degenerate_direction`` is that eigenvector with the rotation
  that best compensates it, a unit (τ, ω) 6-vector; ``rotation_degeneracy`` is the same ratio
  for rotations (informational). At the final resolution the Newton steps leave degenerate
  translation directions out (solution remapping, Zhang, Kaess & Singh 2016), so the pose
  keeps its coarse-level value there instead of wandering along a flat score.

Timings (``timings_ms``): ``align_ms`` the optimisation and final figures; ``levels_ms`` the
coarse levels derived in this call (0 after ``NdtMap.prepare``). Reductions are in fixed
chunks summed in order, so results do not depend on ``num_threads``.

Scan-to-scan registration matches scan patterns as well as geometry: moving objects and
surfaces two sensors see from different sides can bias a pair; aligning to a map of several
sweeps does not show this.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field

import numpy as np

from v2imap.core.errors import RegistrationError, UsageError
from v2imap.maps._ndt_solver import (
    _Evaluator,
    _optimise_level,
    _subsample,
    _Threads,
    gauss_constants,
)
from v2imap.maps.ndt_map import (
    DEFAULT_GRID_ORIGIN,
    GRID_OFFSETS,
    NdtMap,
    _check_grids,
    _check_points,
)

__all__ = ["NdtConfig", "NdtMap", "DEFAULT_GRID_ORIGIN", "GRID_OFFSETS", "RegistrationResult",
           "ndt_align", "score_pose", "gauss_constants", "NEIGHBOR_SEARCHES", "MIN_SOURCE_POINTS",
           "MAPPING_ENGINE_VALUES"]

NEIGHBOR_SEARCHES = ("DIRECT1", "DIRECT7", "DIRECT26", "RADIUS")
MIN_SOURCE_POINTS = 10
# Engine values of the map builder and the localizer: PCL's model (maps of many scans have
# no one viewpoint, and their voxels are sampled by many scan lines). The localizer's gates and
# health thresholds are relative to scores under these values, so they are applied over
# NdtConfig's defaults explicitly: a change of a default for pairwise registration does not
# retune them. The localizer refines each accepted pose with line support on
# (the localizer's refine_line_support).
MAPPING_ENGINE_VALUES: dict = {"min_points_per_voxel": 6, "line_ratio": 0.0, "edge_on_deg": 0.0,
                               "line_support": 0, "overlapping_grids": 1}


@dataclass(frozen=True)
class NdtConfig:
    """Every setting of :func:`ndt_align`: the levels, the Gaussian model applied over the
    map's, the optimiser and the health tests (module docstring). Checked on construction."""

    resolution: float = 1.0
    # coarser resolutions run first (only those larger than ``resolution``); () = single level
    coarse_to_fine: tuple[float, ...] = (8.0, 4.0, 2.0)
    neighbor_search: str = "DIRECT7"
    max_iterations: int = 30                 # Newton iterations per resolution
    transformation_epsilon: float = 1e-3     # m: final Newton step translation for convergence
    rotation_epsilon: float = 2e-4           # rad: final Newton step rotation for convergence
    coarse_epsilon_factor: float = 10.0      # coarse levels stop at this many times the epsilons
    max_step: float | None = None            # m per Newton step (trust region); None = resolution
    max_rotation_step: float = 0.25          # rad per Newton step
    line_search: bool = True                 # backtracking Armijo line search on each step
    max_line_search_trials: int = 10
    full_step_below: float = 0.02            # steps under this x resolution (m) and under
    full_rotation_step_below: float = 0.002  # this (rad) are taken without a line search
    outlier_ratio: float = 0.55
    min_points_per_voxel: int | None = None  # None = the map's (6 unless built otherwise)
    eigenvalue_ratio: float | None = None    # None = the map's (0.01 unless built otherwise)
    # voxels whose middle covariance eigenvalue is below this x the largest (points along a
    # line: scan lines grazing the voxel) get no Gaussian (voxel_gaussians docstring);
    # None = the map's (0, off, unless built otherwise)
    line_ratio: float | None = 0.1
    # for a map of one scan (NdtMap.build(..., viewpoint=)): planar voxels whose plane contains
    # the line of sight within this angle (a beam's scan cone, voxel_gaussians docstring) get
    # no Gaussian; no effect on a map without a viewpoint; None = the map's (0, off)
    edge_on_deg: float | None = 1.0
    # with the line rule: a line voxel whose block of (2·line_support+1)³ voxels is planar
    # gets a surface Gaussian (that plane's normal) instead of none (voxel_gaussians
    # docstring); 0 = line voxels get none; None = the map's (0)
    line_support: int | None = 1
    # grids scored at the final level (GRID_OFFSETS: 1, 2, 4 or 8), at most the map's
    # (NdtMap.build(..., overlapping_grids=))
    overlapping_grids: int = 2
    coarse_max_points: int = 4000            # source points used at coarse levels (stride subsample)
    coarse_points_scale: float = 2.0         # level r uses coarse_max_points * min(1, scale / r)
    min_overlap: float = 0.1                 # fraction of source points near a map voxel
    min_nvtl_ratio: float = 0.25             # NVTL / (-d1) below this: not a plausible pose
    min_fit_ratio: float = 0.6               # fraction of matched points that fit their voxel
    # a result farther than this from the initial guess left NDT's basin (about 4 m / 40° on
    # a 32-beam street pair): reported as not converged; None = no limit
    max_correction: float | None = 6.0       # m, sensor origin moved
    max_correction_deg: float | None = 60.0  # deg, rotation changed
    degeneracy_ratio: float = 0.05           # translation information ratio below this: degenerate
    num_threads: int | None = None           # numba threads; None = numba's default

    @classmethod
    def ndt_omp_compatible(cls, **overrides) -> NdtConfig:
        """koide3/ndt_omp's objective: one level at 1 m, DIRECT7,
        outlier ratio 0.55, no coarse levels; use with a map from
        :meth:`NdtMap.build_ndt_omp_compatible`. The optimiser stays ours (it converges to the
        optimum of that objective rather than stopping at ndt_omp's 1 cm step test)."""
        kw = dict(resolution=1.0, coarse_to_fine=(), neighbor_search="DIRECT7", outlier_ratio=0.55,
                  min_points_per_voxel=6, eigenvalue_ratio=0.01, line_ratio=0.0,
                  edge_on_deg=0.0, line_support=0, overlapping_grids=1)
        kw.update(overrides)
        return cls(**kw)

    def __post_init__(self) -> None:
        self.validate()

    def levels(self) -> list[float]:
        """The resolutions :func:`ndt_align` runs, coarse to fine (m)."""
        r = float(self.resolution)
        coarse = sorted({float(c) for c in self.coarse_to_fine if float(c) > r * (1 + 1e-9)},
                        reverse=True)
        return coarse + [r]

    def validate(self) -> None:
        """Raise a :class:`UsageError` naming the field of the first value out of range."""
        if not (self.resolution > 0 and math.isfinite(self.resolution)):
            raise UsageError(f"NDT resolution must be a positive number of metres, got {self.resolution}",
                             field="resolution")
        if self.neighbor_search not in NEIGHBOR_SEARCHES:
            raise UsageError(f"neighbor_search must be one of {', '.join(NEIGHBOR_SEARCHES)}, "
                             f"got {self.neighbor_search!r}", field="neighbor_search")
        if self.max_iterations < 1:
            raise UsageError(f"max_iterations must be at least 1, got {self.max_iterations}",
                             field="max_iterations")
        if not 0.0 <= self.outlier_ratio < 1.0:
            raise UsageError(f"outlier_ratio must be in [0, 1), got {self.outlier_ratio}",
                             field="outlier_ratio")
        if self.transformation_epsilon <= 0 or self.rotation_epsilon <= 0:
            raise UsageError("transformation_epsilon and rotation_epsilon must be positive",
                             field="transformation_epsilon" if self.transformation_epsilon <= 0
                             else "rotation_epsilon")
        if any(not (c > 0) for c in self.coarse_to_fine):
            raise UsageError(f"coarse_to_fine resolutions must be positive, got {self.coarse_to_fine}",
                             field="coarse_to_fine")
        if self.num_threads is not None and self.num_threads < 1:
            raise UsageError(f"num_threads must be at least 1, got {self.num_threads}",
                             field="num_threads")
        _check_grids(self.overlapping_grids)
        if self.line_ratio is not None and not 0.0 <= self.line_ratio < 1.0:
            raise UsageError(f"line_ratio must be in [0, 1), got {self.line_ratio}", field="line_ratio")
        if self.edge_on_deg is not None and not 0.0 <= self.edge_on_deg < 90.0:
            raise UsageError(f"edge_on_deg must be in [0, 90), got {self.edge_on_deg}",
                             field="edge_on_deg")
        if self.line_support is not None and not (isinstance(self.line_support, int)
                                                  and 0 <= self.line_support <= 3):
            raise UsageError(f"line_support must be a whole number of voxels from 0 to 3, "
                             f"got {self.line_support}", field="line_support")


@dataclass
class RegistrationResult:
    """Outcome of :func:`ndt_align`; see the module docstring for every field's definition."""

    T_target_source: np.ndarray
    converged: bool
    iterations: int
    fitness: float
    transform_probability: float
    nvtl: float
    covariance: np.ndarray
    hessian: np.ndarray
    degenerate: bool
    degenerate_direction: np.ndarray
    reason: str = ""
    timings_ms: dict[str, float] = field(default_factory=dict)
    step_converged: bool = False
    hit_max_iterations: bool = False
    inlier_ratio: float = 0.0
    nvtl_ratio: float = 0.0
    fit_ratio: float = 0.0
    degeneracy: float = 0.0          # translation information ratio (see module docstring)
    rotation_degeneracy: float = 0.0  # the same for rotations (lever-arm dependent, not flagged)
    iterations_per_level: dict[str, int] = field(default_factory=dict)
    resolution: float = 0.0
    overlapping_grids: int = 1        # grids scored at the final level (NdtConfig)
    neighbor_search: str = ""
    num_source_points: int = 0

    def to_dict(self) -> dict:
        """JSON-ready dict (arrays as nested lists)."""
        out = asdict(self)
        for k, v in out.items():
            if isinstance(v, np.ndarray):
                out[k] = v.tolist()
        return out


def _check_init(T: np.ndarray) -> np.ndarray:
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise UsageError("init_T_target_source must be a finite 4x4 matrix")
    R = T[:3, :3]
    if np.abs(R.T @ R - np.eye(3)).max() > 1e-3 or np.linalg.det(R) <= 0:
        raise UsageError("init_T_target_source's rotation block is not a rotation matrix "
                         "(orthonormal, determinant +1)")
    U, _, Vt = np.linalg.svd(R)
    out = np.eye(4)
    out[:3, :3] = U @ Vt
    out[:3, 3] = T[:3, 3]
    return out


def ndt_align(source_xyz: np.ndarray, target_map: NdtMap, *,
              init_T_target_source: np.ndarray | None = None,
              options: NdtConfig | None = None) -> RegistrationResult:
    """Align a source cloud to an NDT map, coarse to fine (see the module docstring).

    Parameters
    ----------
    source_xyz
        (N, 3) float points in the source frame, N ≥ ``MIN_SOURCE_POINTS``, all finite.
    target_map
        The target's :class:`NdtMap` (target frame).
    init_T_target_source
        (4, 4) initial guess mapping source points into the target frame; identity if None.
    options
        The engine's settings; ``NdtConfig()`` if None.

    Returns
    -------
    RegistrationResult
        ``T_target_source`` (4, 4), convergence, health figures, covariance (6, 6) in the
        (τ, ω) parameterisation, timings.

    Raises
    ------
    RegistrationError
        Too few source points, an empty map, or no Gaussian at the final resolution.
    """
    opts = options or NdtConfig()
    opts.validate()
    T0 = _check_init(np.eye(4) if init_T_target_source is None else init_T_target_source)
    src = _check_points(source_xyz, "source cloud")
    if len(src) < MIN_SOURCE_POINTS:
        raise RegistrationError(f"the source cloud has {len(src)} points; NDT needs at least "
                                f"{MIN_SOURCE_POINTS} (check the voxel size and crop)")
    if target_map.num_points == 0:
        raise RegistrationError("the target NDT map is empty; build it from a non-empty cloud")
    levels = opts.levels()
    t_start = time.perf_counter()
    lvls = [target_map.level_for(r, opts) for r in levels]
    # the final level's other overlapping grids (GRID_OFFSETS), as many as the map has
    shifted = [lvl for lvl in (m.level_for(levels[-1], opts)
                               for m in target_map.shifted[: opts.overlapping_grids - 1])
               if lvl.num_gaussians]
    t_levels = time.perf_counter()
    if lvls[-1].num_gaussians == 0:
        raise RegistrationError(
            f"the target map has no voxel with {lvls[-1].min_points_per_voxel}+ points (not all "
            f"along a line) at {levels[-1]:g} m; use a larger resolution or a denser target")
    with _Threads(opts.num_threads):
        run = _run_levels(src, T0, levels, lvls, shifted, opts)
        # final figures at the final level, all source points (run.ev is the final level's)
        score, nvtl_sum, nb2, sq_sum, _, n_fit = run.ev.metrics(run.T)
    t_end = time.perf_counter()

    T, H = run.T, run.H
    n = len(src)
    tp = score / n
    nvtl = nvtl_sum / nb2 if nb2 else 0.0
    fitness = sq_sum / nb2 if nb2 else float("inf")
    inlier = nb2 / n
    nvtl_ratio = nvtl / -run.ev.d1
    fit_ratio = n_fit / nb2 if nb2 else 0.0
    cov, degeneracy, rot_degeneracy, direction = _information(H, nb2)
    reason = _health_reason(opts, levels[-1], T0, T, nb2=nb2, failure=run.failure,
                            hit_cap=run.hit_cap, inlier=inlier, nvtl=nvtl,
                            nvtl_ratio=nvtl_ratio, fit_ratio=fit_ratio)
    return RegistrationResult(
        T_target_source=T, converged=run.step_converged and reason == "",
        iterations=run.iterations, fitness=float(fitness),
        transform_probability=float(tp), nvtl=float(nvtl), covariance=cov, hessian=H,
        degenerate=bool(degeneracy < opts.degeneracy_ratio), degenerate_direction=direction,
        reason=reason,
        timings_ms={"align_ms": (t_end - t_levels) * 1e3, "levels_ms": (t_levels - t_start) * 1e3},
        step_converged=bool(run.step_converged), hit_max_iterations=bool(run.hit_cap),
        inlier_ratio=float(inlier), nvtl_ratio=float(nvtl_ratio), fit_ratio=float(fit_ratio),
        degeneracy=degeneracy,
        rotation_degeneracy=rot_degeneracy,
        iterations_per_level=run.per_level, resolution=float(levels[-1]),
        overlapping_grids=1 + len(shifted),
        neighbor_search=opts.neighbor_search, num_source_points=n)


@dataclass
class _LevelsRun:
    """What the coarse-to-fine loop leaves: the pose, the final level's evaluator and Hessian,
    iterations and the final level's convergence."""

    T: np.ndarray
    ev: _Evaluator | None = None
    H: np.ndarray = field(default_factory=lambda: np.zeros((6, 6)))
    per_level: dict[str, int] = field(default_factory=dict)
    iterations: int = 0
    step_converged: bool = False
    hit_cap: bool = False
    failure: str = ""


def _run_levels(src: np.ndarray, T0: np.ndarray, levels: list[float], lvls: list,
                shifted: list, opts: NdtConfig) -> _LevelsRun:
    """Newton's method at each level in turn, each starting from the previous one's pose."""
    run = _LevelsRun(T=T0)
    for li, (r, lvl) in enumerate(zip(levels, lvls, strict=True)):
        final = li == len(levels) - 1
        if lvl.num_gaussians == 0:
            run.per_level[f"{r:g}"] = 0
            continue
        # coarse levels: fewer points the coarser (each point sees bigger, denser voxels)
        s = src if final else _subsample(
            src, int(opts.coarse_max_points * min(1.0, opts.coarse_points_scale / r)))
        ev = _Evaluator(s, [lvl, *shifted] if final else lvl, opts.neighbor_search,
                        opts.outlier_ratio)
        run.ev = ev
        f = 1.0 if final else opts.coarse_epsilon_factor * r / opts.resolution
        max_step = opts.max_step if opts.max_step is not None else r
        run.T, its, conv, why, H_last = _optimise_level(
            ev, run.T, opts, opts.transformation_epsilon * f, opts.rotation_epsilon * f, max_step,
            remap=final and opts.degeneracy_ratio > 0)
        run.per_level[f"{r:g}"] = its
        run.iterations += its
        if final:
            run.step_converged = conv
            run.hit_cap = not conv and not why and its >= opts.max_iterations
            run.failure = why
            run.H = H_last
    return run


def _information(H: np.ndarray, nb: int) -> tuple[np.ndarray, float, float, np.ndarray]:
    """Covariance (6, 6), translation and rotation information ratios and the least-constrained
    direction from the score Hessian (NaN covariance when there is no information at all):
    ``_step_kernels.information`` (its twin: ``_reference.information_ref``)."""
    from v2imap.maps._step_kernels import information

    if nb == 0:  # no information at all (no overlap)
        return np.full((6, 6), np.nan), 0.0, 0.0, np.zeros(6)
    cov, degeneracy, rot_degeneracy, direction, ok = information(np.ascontiguousarray(H))
    if not ok:
        return np.full((6, 6), np.nan), 0.0, 0.0, np.zeros(6)
    return cov, float(degeneracy), float(rot_degeneracy), direction


def _health_reason(opts: NdtConfig, resolution: float, T0: np.ndarray, T: np.ndarray, *,
                   nb2: int, failure: str, hit_cap: bool, inlier: float, nvtl: float,
                   nvtl_ratio: float, fit_ratio: float) -> str:
    """Why the final pose is not trusted, in one line ("" when every health test passes)."""
    moved_m = float(np.linalg.norm(T[:3, 3] - T0[:3, 3]))
    cos_a = (np.trace(T0[:3, :3].T @ T[:3, :3]) - 1.0) / 2.0
    moved_deg = math.degrees(math.acos(min(1.0, max(-1.0, cos_a))))
    if nb2 == 0:
        return ("no overlap: no source point lies near a map voxel; check the initial guess "
                "and that both clouds show the same place")
    if failure:
        return failure
    if hit_cap:
        return (f"hit max_iterations ({opts.max_iterations}) at {resolution:g} m before the "
                f"Newton step fell below {opts.transformation_epsilon:g} m / "
                f"{opts.rotation_epsilon:g} rad")
    if inlier < opts.min_overlap:
        return (f"little overlap: only {100 * inlier:.1f}% of source points lie near a map "
                f"voxel (min_overlap {100 * opts.min_overlap:.0f}%); the initial guess is "
                f"probably far off")
    if nvtl_ratio < opts.min_nvtl_ratio:
        return (f"implausible fit: NVTL {nvtl:.3f} is {nvtl_ratio:.2f} of its maximum "
                f"(min_nvtl_ratio {opts.min_nvtl_ratio}); probably a wrong local optimum")
    if ((opts.max_correction is not None and moved_m > opts.max_correction)
            or (opts.max_correction_deg is not None and moved_deg > opts.max_correction_deg)):
        return (f"moved {moved_m:.2f} m / {moved_deg:.1f} deg from the initial guess, beyond "
                f"the NDT basin (max_correction {opts.max_correction} m / "
                f"{opts.max_correction_deg} deg); the initial guess was probably too far off")
    if fit_ratio < opts.min_fit_ratio:
        return (f"implausible fit: only {100 * fit_ratio:.0f}% of the matched points fit their "
                f"voxel (min_fit_ratio {100 * opts.min_fit_ratio:.0f}%); probably a wrong "
                f"local optimum")
    return ""


def score_pose(source_xyz: np.ndarray, target_map: NdtMap, T_target_source: np.ndarray,
               resolution: float | None = None, neighbor_search: str = "DIRECT7",
               outlier_ratio: float = 0.55, line_ratio: float | None = None,
               edge_on_deg: float | None = None,
               line_support: int | None = None) -> tuple[float, float]:
    """``(transform_probability, nvtl)`` of one pose, no optimisation (one kernel pass).

    ``resolution`` defaults to the map's finest; see the module docstring for definitions.
    ``line_ratio`` None scores the map's own Gaussians (line rule off unless the map was built
    with one, the scale the localizer's gates are set in); pass
    ``NdtConfig().line_ratio`` (and ``edge_on_deg``, ``line_support``) for the figures
    :func:`ndt_align` reports with its defaults."""
    if neighbor_search not in NEIGHBOR_SEARCHES:
        raise UsageError(f"neighbor_search must be one of {', '.join(NEIGHBOR_SEARCHES)}")
    src = _check_points(source_xyz, "source cloud")
    if len(src) == 0:
        raise RegistrationError("the source cloud is empty")
    T = _check_init(T_target_source)
    r = target_map.resolutions[0] if resolution is None else float(resolution)
    ev = _Evaluator(src, target_map.level(r, line_ratio=line_ratio, edge_on_deg=edge_on_deg,
                                          line_support=line_support),
                    neighbor_search, outlier_ratio)
    score, nvtl_sum, nb, _, _, _ = ev.metrics(T)
    return float(score / len(src)), float(nvtl_sum / nb) if nb else 0.0
