"""Pairwise registration of two clouds: voxel-filter both, build the target's NDT map, align.

This is what ``v2imap register`` runs (:mod:`v2imap.jobs.register` reads the files and writes
the result); :func:`register_clouds` returns a :class:`CloudRegistration` holding the NDT
result and the input figures.

NDT is a local method: started far from the answer (tens of degrees), it stalls. With no
guess, :func:`global_alignment` finds a start from the clouds alone: FPFH features on a
coarse voxel grid, matched and verified by RANSAC (Open3D's registration pipeline), which NDT
then refines.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from v2imap.core.errors import RegistrationError, UsageError
from v2imap.core.scan import Scan
from v2imap.filters import voxel_grid

# the kernel modules every registration calls (NdtMap.build, ndt_align) import with this
# module rather than on a registration's first call; a kernel itself still loads from numba's
# cache on its first call only
from v2imap.maps import _gaussian_kernels, _score_kernels, _step_kernels  # noqa: F401
from v2imap.maps.ndt import MIN_SOURCE_POINTS, NdtConfig, NdtMap, RegistrationResult, ndt_align
from v2imap.maps.ndt_map import _check_points

__all__ = ["CloudRegistration", "GlobalAlignment", "global_alignment", "register_clouds",
           "rigid_transform", "ORTHONORMALITY_TOLERANCE"]

#: largest ``max|RᵀR − I|`` of a rotation block taken as a rotation (as :func:`ndt_align`)
ORTHONORMALITY_TOLERANCE = 1e-3

#: RANSAC's random draws are seeded so that a run repeats exactly
GLOBAL_SEED = 0


@dataclass
class GlobalAlignment:
    """The outcome of :func:`global_alignment`.

    ``T_target_source``: (4, 4) the start found; ``fitness``: fraction of the coarse source
    points with a target point within ``max_distance``; ``inlier_rmse`` (m) over those;
    ``correspondences``: feature matches that agree with it; ``voxel`` (m): the coarse grid.
    """

    T_target_source: np.ndarray
    fitness: float
    inlier_rmse: float
    correspondences: int
    voxel: float
    max_distance: float
    time_ms: float

    def to_dict(self) -> dict:
        """JSON-ready dict."""
        return {"method": "fpfh_ransac", "T_target_source": self.T_target_source.tolist(),
                "fitness": self.fitness, "inlier_rmse": self.inlier_rmse,
                "correspondences": self.correspondences, "voxel": self.voxel,
                "max_distance": self.max_distance, "time_ms": self.time_ms}


def rigid_transform(T: np.ndarray, *, orthonormalize: bool = False,
                    field: str = "init_T_target_source") -> tuple[np.ndarray, float]:
    """A (4, 4) rigid transform from a 3x4 or 4x4 matrix, and its orthonormality error.

    Parameters
    ----------
    T
        (3, 4) or (4, 4) ``[R | t]``; a 4x4's last row must be ``0 0 0 1``.
    orthonormalize
        Replace a rotation block that is not a rotation (a scaled or sheared one, as
        calibration tools export) by the nearest rotation (SVD); otherwise refuse it.
    field
        The config field the matrix came from, named in errors.

    Returns
    -------
    T_rigid, error
        The transform (rotation block orthonormalized when asked) and ``max|RᵀR − I|`` of the
        matrix given.

    Raises
    ------
    UsageError
        Not finite, not 3x4 / 4x4, a bad last row, a reflection, or (without
        ``orthonormalize``) an error above :data:`ORTHONORMALITY_TOLERANCE`.
    """
    M = np.asarray(T, dtype=np.float64)
    if M.shape == (3, 4):
        M = np.vstack([M, [0.0, 0.0, 0.0, 1.0]])
    if M.shape != (4, 4) or not np.isfinite(M).all():
        raise UsageError(f"{field} must be a finite 3x4 or 4x4 matrix (12 or 16 numbers)",
                         field=field)
    if np.abs(M[3] - [0.0, 0.0, 0.0, 1.0]).max() > 1e-9:
        raise UsageError(f"{field}'s last row is {M[3].tolist()}, not 0 0 0 1: not a rigid "
                         f"transform", field=field)
    R = M[:3, :3]
    error = float(np.abs(R.T @ R - np.eye(3)).max())
    det = float(np.linalg.det(R))
    if det <= 0:
        raise UsageError(f"{field}'s rotation block has determinant {det:.4g}: a reflection, "
                         f"not a rotation", field=field)
    if error > ORTHONORMALITY_TOLERANCE and not orthonormalize:
        raise UsageError(f"{field}'s rotation block is not a rotation: orthonormality error "
                         f"max|RtR - I| = {error:.4g} (tolerance {ORTHONORMALITY_TOLERANCE:g}), "
                         f"determinant {det:.4g}; set orthonormalize to use the nearest "
                         f"rotation", field=field)
    U, _, Vt = np.linalg.svd(R)
    out = np.eye(4)
    out[:3, :3] = U @ Vt if error > ORTHONORMALITY_TOLERANCE else R
    out[:3, 3] = M[:3, 3]
    return out, error


def _fpfh(o3d, xyz: np.ndarray, voxel: float):
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(xyz, np.float64)))
    down = cloud.voxel_down_sample(voxel)
    down.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=2 * voxel, max_nn=30))
    features = o3d.pipelines.registration.compute_fpfh_feature(
        down, o3d.geometry.KDTreeSearchParamHybrid(radius=5 * voxel, max_nn=100))
    return down, features


def global_alignment(source_xyz: np.ndarray, target_xyz: np.ndarray, *, voxel: float = 0.5,
                     max_iterations: int = 100_000, confidence: float = 0.999
                     ) -> GlobalAlignment:
    """A start for registration from the clouds alone (no guess): FPFH + RANSAC.

    Parameters
    ----------
    source_xyz, target_xyz
        (N, 3) and (M, 3) finite points in the source and target frames.
    voxel
        Coarse grid (m) the features are computed on; normals use 2x and FPFH 5x this
        radius, and a match counts within 1.5x.
    max_iterations, confidence
        RANSAC's stopping rule.

    Returns
    -------
    GlobalAlignment
        ``T_target_source`` maps source points into the target frame (rough: a start for NDT).

    Raises
    ------
    RegistrationError
        Too few points on the coarse grid, or no consistent match at all.
    """
    from v2imap.core._open3d import import_open3d

    if not voxel > 0:
        raise UsageError(f"global_voxel must be > 0 m, got {voxel}", field="global_voxel")
    o3d = import_open3d()
    reg = o3d.pipelines.registration
    t0 = time.perf_counter()
    src, src_f = _fpfh(o3d, source_xyz, voxel)
    tgt, tgt_f = _fpfh(o3d, target_xyz, voxel)
    if min(len(src.points), len(tgt.points)) < MIN_SOURCE_POINTS:
        raise RegistrationError(
            f"the clouds have {len(src.points)} and {len(tgt.points)} points on the "
            f"{voxel} m grid of the global alignment; lower global_voxel", field="global_voxel")
    distance = 1.5 * voxel
    o3d.utility.random.seed(GLOBAL_SEED)
    found = reg.registration_ransac_based_on_feature_matching(
        src, tgt, src_f, tgt_f, True, distance, reg.TransformationEstimationPointToPoint(False),
        3, [reg.CorrespondenceCheckerBasedOnEdgeLength(0.9),
            reg.CorrespondenceCheckerBasedOnDistance(distance)],
        reg.RANSACConvergenceCriteria(max_iterations, confidence))
    if len(found.correspondence_set) < 3:
        raise RegistrationError("the global alignment found no consistent feature matches; "
                                "the clouds may not overlap (or give a rough initial guess)")
    return GlobalAlignment(np.array(found.transformation, dtype=np.float64),
                           float(found.fitness), float(found.inlier_rmse),
                           len(found.correspondence_set), float(voxel), distance,
                           (time.perf_counter() - t0) * 1e3)


@dataclass
class CloudRegistration:
    """The outcome of :func:`register_clouds`.

    ``result.timings_ms`` holds ``voxel_ms``, ``map_build_ms`` and :func:`ndt_align`'s
    ``align_ms`` and ``levels_ms``.
    """

    result: RegistrationResult
    source_points: int           # finite points given
    target_points: int
    source_points_filtered: int  # after the voxel filter
    target_points_filtered: int
    map_voxels: int              # target voxels with a Gaussian at the final resolution
    initial_alignment: str = "identity"  # where NDT started: "identity", "given" or "global"
    global_alignment: GlobalAlignment | None = None

    @property
    def T_target_source(self) -> np.ndarray:
        """(4, 4) transform mapping source points into the target frame."""
        return self.result.T_target_source

    def inputs(self) -> dict[str, int]:
        """The input figures as a JSON-ready dict."""
        return {"source_points": self.source_points, "target_points": self.target_points,
                "source_points_filtered": self.source_points_filtered,
                "target_points_filtered": self.target_points_filtered,
                "map_voxels": self.map_voxels}


def register_clouds(source_xyz: np.ndarray, target_xyz: np.ndarray, *,
                    voxel: float | None = 0.1,
                    init_T_target_source: np.ndarray | None = None,
                    target_viewpoint: Sequence[float] | None = (0.0, 0.0, 0.0),
                    ndt: NdtConfig | None = None, global_init: bool = False,
                    global_voxel: float = 0.5) -> CloudRegistration:
    """Voxel-filter both clouds, build the NDT map of the target, align the source to it.

    Parameters
    ----------
    source_xyz, target_xyz
        (N, 3) and (M, 3) float points in the source and target frames, all finite.
    voxel
        Centroid voxel filter edge (m) applied to both clouds; None or 0 = off.
    init_T_target_source
        (4, 4) initial guess; identity if None.
    target_viewpoint
        Where the target was scanned from (target frame), for ``NdtConfig.edge_on_deg``;
        ``(0, 0, 0)`` for a scan in its own sensor frame, None for a map of many scans.
    ndt
        The NDT engine's settings; ``NdtConfig()`` if None.
    global_init, global_voxel
        Start NDT from :func:`global_alignment` (on a ``global_voxel`` m grid) instead of
        ``init_T_target_source``, which must then be None.

    Returns
    -------
    CloudRegistration
        The NDT result, the input figures and which initial alignment NDT started from.

    Raises
    ------
    RegistrationError
        Either cloud has fewer than ``MIN_SOURCE_POINTS`` points.
    """
    opts = ndt or NdtConfig()
    src = _check_points(source_xyz, "source cloud")
    tgt = _check_points(target_xyz, "target cloud")
    if len(tgt) < MIN_SOURCE_POINTS:
        raise RegistrationError(f"the target cloud has {len(tgt)} points; NDT needs at least "
                                f"{MIN_SOURCE_POINTS} (check the file and the crop)")
    if len(src) < MIN_SOURCE_POINTS:  # before filtering: the same message as ndt_align's
        raise RegistrationError(f"the source cloud has {len(src)} points; NDT needs at least "
                                f"{MIN_SOURCE_POINTS} (check the voxel size and crop)")
    t0 = time.perf_counter()
    if voxel:
        src_f = voxel_grid(Scan(src), voxel).points_xyz
        tgt_f = voxel_grid(Scan(tgt), voxel).points_xyz
    else:
        src_f, tgt_f = src, tgt
    t1 = time.perf_counter()
    target_map = NdtMap.build(tgt_f, opts.resolution,
                              min_points_per_voxel=opts.min_points_per_voxel or 6,
                              eigenvalue_ratio=opts.eigenvalue_ratio or 0.01,
                              viewpoint=target_viewpoint,
                              overlapping_grids=opts.overlapping_grids)
    target_map.prepare(opts)
    t2 = time.perf_counter()
    found = None
    if global_init:
        if init_T_target_source is not None:
            raise UsageError("give an initial guess (init_T_target_source) or ask for the "
                             "global alignment (global_alignment), not both",
                             field="global_alignment")
        found = global_alignment(src, tgt, voxel=global_voxel)
        init = found.T_target_source
    else:
        init = np.eye(4) if init_T_target_source is None else np.asarray(init_T_target_source,
                                                                          float)
    result = ndt_align(src_f, target_map, init_T_target_source=init, options=opts)
    result.timings_ms = {"voxel_ms": (t1 - t0) * 1e3, "map_build_ms": (t2 - t1) * 1e3,
                         **({"global_ms": found.time_ms} if found else {}), **result.timings_ms}
    return CloudRegistration(result, len(src), len(tgt), len(src_f), len(tgt_f),
                             target_map.num_voxels,
                             "global" if found else "identity" if init_T_target_source is None
                             else "given", found)
