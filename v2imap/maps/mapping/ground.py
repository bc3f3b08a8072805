"""Ground levelling: put a moving sensor's frame onto the map's ground.

Sparse multi-beam LiDARs give NDT a small systematic pitch error (beam lines on facades) that
would accumulate into height drift. :func:`level_on_ground` removes it: the frame's ground
points and the map's voxel centroids near them are gathered in ``ground.cell_m`` columns; in
each column seen by both and flat in both (height spread under ``ground.max_spread_m``: no
curb, no car bottom), the map's mean ground height minus the frame's is one offset. The
offsets, fitted robustly as a plane ``dz = a x + b y + c``, are the small tilt and lift that
put the frame onto the map's ground.

Why columns and not point-to-voxel pairs: a sparse LiDAR samples the ground in rings around
itself, and a sweep taken half a metre further on has its rings elsewhere; a frame point then
rarely finds the map's ground in its own voxel, and the pairs it finds one voxel up or down (a
curb face, a wheel) are biased by centimetres, front and back in opposite directions — a
systematic pitch. Means over a column compare the same patch of surface whatever the sampling.
"""

from __future__ import annotations

import math

import numpy as np

from v2imap.core.geometry import exp_se3
from v2imap.core.pointcloud import fit_height_plane
from v2imap.maps.dynamic import VoxelOccupancy
from v2imap.maps.mapping.config import GroundConfig
from v2imap.maps.mapping.motion import pose_delta, to_local

__all__ = ["ground_mask", "level_on_ground"]

# the levelling step is repeated once after a first correction of at least this
_REPEAT_M = 5e-3
_REPEAT_DEG = 0.02


def ground_mask(points_xyz: np.ndarray, *, cell: float = 2.0, tolerance: float = 0.25,
                backend: str = "numba") -> np.ndarray:
    """Rough ground points of a scan: within ``tolerance`` (m) of the lowest point of their
    ``cell`` x ``cell`` m column.

    Parameters
    ----------
    points_xyz
        (N, 3) float, sensor frame, z up.
    backend
        ``"numba"`` (a kernel over a dense column grid) or ``"numpy"`` (the twin the tests
        compare it against); float32 points always take the twin.

    Returns
    -------
    np.ndarray
        (N,) bool.
    """
    p = np.asarray(points_xyz)
    if len(p) == 0:
        return np.zeros(0, dtype=bool)
    if backend == "numba" and p.dtype == np.float64 and p.ndim == 2 and p.shape[1] >= 3:
        from v2imap.maps.mapping import _ground_kernels

        out = _ground_kernels.ground_mask(np.ascontiguousarray(p[:, :3]), float(cell),
                                          float(tolerance))
        if len(out) == len(p):
            return out
    ij = np.floor(p[:, :2] / cell).astype(np.int64)
    ij -= ij.min(axis=0)
    key = ij[:, 0] * (int(ij[:, 1].max()) + 1) + ij[:, 1]
    uniq, inv = np.unique(key, return_inverse=True)
    zmin = np.full(len(uniq), np.inf)
    np.minimum.at(zmin, inv, p[:, 2])
    return p[:, 2] < zmin[inv] + tolerance


def level_on_ground(pts_sensor: np.ndarray, T_local_sensor: np.ndarray, occupancy: VoxelOccupancy,
                    config: GroundConfig) -> np.ndarray:
    """The frame's pose levelled on the map's ground (see the module docstring).

    The step is repeated once after a correction of 5 mm or 0.02 deg or more: which columns
    count as the same ground depends on the pose, so a start a few centimetres or 0.1 deg off
    needs a second look.

    Parameters
    ----------
    pts_sensor
        (N, 3) float64 de-skewed points, sensor frame.
    T_local_sensor
        (4, 4) the registered pose (map frame less the local origin).
    occupancy
        The map's voxels (local frame).
    config
        The ``ground`` section.

    Returns
    -------
    np.ndarray
        (4, 4) the corrected pose (the same object when the map has too little ground there).
    """
    T = T_local_sensor
    # the frame's ground points (sensor frame) do not depend on the pose: found once
    r_xy = np.hypot(pts_sensor[:, 0], pts_sensor[:, 1])
    ground = pts_sensor[ground_mask(pts_sensor) & (r_xy < config.radius_m)]
    T1 = _ground_step(ground, T, occupancy, config)
    if T1 is T:
        return T
    d_m, d_deg = pose_delta(T, T1)
    # after a step of millimetres the columns are the same ground: a second step moves the
    # pose by micrometres (measured on the simulated drives: under 0.1 mm, 0.001 deg)
    if d_m < _REPEAT_M and d_deg < _REPEAT_DEG:
        return T1
    return _ground_step(ground, T1, occupancy, config)


def _frame_columns(src: np.ndarray, cell: float, backend: str = "numba"):
    """Per ``cell`` column of the frame's ground points (local frame): its index (first
    point's ij), point count, mean height, height spread and mean x, y; in the order of the
    columns' (i, j). ``backend`` "numba" (a dense column grid) or "numpy" (the twin)."""
    if backend == "numba" and src.dtype == np.float64:
        from v2imap.maps.mapping import _ground_kernels

        col, fcnt, sx, sy, sz, szz, ok = _ground_kernels.frame_columns(np.ascontiguousarray(src),
                                                                       float(cell))
        if ok:
            fz = sz / fcnt
            fsd = np.sqrt(np.maximum(szz / fcnt - fz ** 2, 0.0))
            return col, fcnt, fz, fsd, sx / fcnt, sy / fcnt
    ij = np.floor(src[:, :2] / cell).astype(np.int64)
    fkey = ((ij[:, 0] + (1 << 30)) << 31) | (ij[:, 1] + (1 << 30))  # one key per column
    fu, first, finv, fcnt = np.unique(fkey, return_index=True, return_inverse=True,
                                      return_counts=True)
    nf = len(fu)
    fz = np.bincount(finv, src[:, 2], nf) / fcnt
    fzz = np.bincount(finv, src[:, 2] ** 2, nf) / fcnt
    fsd = np.sqrt(np.maximum(fzz - fz ** 2, 0.0))
    fx = np.bincount(finv, src[:, 0], nf) / fcnt
    fy = np.bincount(finv, src[:, 1], nf) / fcnt
    return ij[first], fcnt, fz, fsd, fx, fy


def _map_columns(occ: VoxelOccupancy, col_ij: np.ndarray, fz: np.ndarray, cell: float, off: float):
    """Count, mean height and height spread of the map's voxels in the same columns within
    ``off`` of the frame's ground height there, found by probing the voxel grid (cost by the
    frame, not by the map's size)."""
    v = occ.voxel
    nxy = max(1, int(math.ceil(cell / v - 1e-9)))
    nzl = max(2, int(math.ceil(2 * off / v - 1e-9)) + 1)
    g1 = (np.arange(nxy) + 0.5) * (cell / nxy)
    base = np.column_stack([col_ij[:, 0] * cell, col_ij[:, 1] * cell, fz])
    mcnt, msum, msq = occ.grid_group_heights(base, g1, g1, np.linspace(-off, off, nzl), off)
    with np.errstate(invalid="ignore", divide="ignore"):
        mzm = msum / mcnt
        msd = np.sqrt(np.maximum(msq / mcnt - mzm ** 2, 0.0))
    return mcnt, mzm, msd


def _tilt_and_lift(coef: np.ndarray, c0: np.ndarray, config: GroundConfig) -> np.ndarray | None:
    """The correction ``C`` (applied as ``C @ T``) of the offset plane ``dz = a x + b y + c``
    about the sensor position ``c0``; None when it is too large to be the same surface."""
    a, b, c = (float(t) for t in coef)
    # a point p moves by theta x (p - c0): dz = theta_x (y - y0) - theta_y (x - x0)
    theta = np.array([b, -a, 0.0])
    ang = float(np.linalg.norm(theta))
    lift = a * c0[0] + b * c0[1] + c
    if ang > math.radians(config.max_correction_deg) or abs(lift) > config.max_shift_m:
        return None
    Rc = exp_se3(np.concatenate([np.zeros(3), theta]))[:3, :3]  # scipy's from_rotvec
    C = np.eye(4)
    C[:3, :3] = Rc
    C[:3, 3] = c0 - Rc @ c0 + np.array([0.0, 0.0, lift])
    return C


def _ground_step(ground_sensor: np.ndarray, T: np.ndarray, occ: VoxelOccupancy,
                 config: GroundConfig) -> np.ndarray:
    """One levelling step (module docstring) with the frame's ground points ``ground_sensor``
    ((N, 3), sensor frame); ``T`` itself where there is too little ground."""
    if len(ground_sensor) < 200 or len(occ) == 0:
        return T
    src = to_local(ground_sensor, T)
    col_ij, fcnt, fz, fsd, fx, fy = _frame_columns(src, config.cell_m)
    # only the columns flat in the frame can count: the map is probed in those alone
    flat = (fcnt >= 3) & (fsd < config.max_spread_m)
    if flat.sum() < 20:
        return T
    col_ij, fcnt, fz, fx, fy = col_ij[flat], fcnt[flat], fz[flat], fx[flat], fy[flat]
    mcnt, mzm, msd = _map_columns(occ, col_ij, fz, config.cell_m, config.max_offset_m)
    ok = (mcnt >= 3) & (msd < config.max_spread_m)
    if ok.sum() < 20:
        return T
    offsets = np.column_stack([fx[ok], fy[ok], (mzm - fz)[ok]])
    w = np.sqrt(np.minimum(fcnt[ok], mcnt[ok]))
    fit = fit_height_plane(offsets, weights=w, rounds=4, mad_factor=3.0, min_band=0.01,
                           min_inliers=10)
    if fit is None:
        return T
    C = _tilt_and_lift(fit[0], T[:3, 3], config)
    if C is None:
        return T  # not the same surface: leave NDT's answer alone
    return C @ T
