"""Hot loops of the localizer: the mean likelihood-field score of a 2-D (bird's-eye) point
set under many (x, y, yaw) hypotheses (global / local pose search), and the crop and deskew
of each scan in one pass. numba kernels behind plain functions, each with a pure-numpy twin
that the tests compare against."""

from __future__ import annotations

import numpy as np
from numba import njit, prange

__all__ = ["grid_scores", "grid_scores_numpy", "pose_scores", "pose_scores_numpy",
           "subgrid_offsets", "subgrid_scores", "subgrid_scores_numpy", "crop_deskew",
           "crop_deskew_numpy"]


@njit(cache=True, parallel=True)
def _grid_scores_kernel(field, ox, oy, inv_cell, pts_by_yaw, cand):  # pragma: no cover - numba
    n_yaw, n_pts, _ = pts_by_yaw.shape
    n_cand = cand.shape[0]
    h, w = field.shape
    out = np.zeros((n_yaw, n_cand), dtype=np.float32)
    for yi in prange(n_yaw):
        for c in range(n_cand):
            cx = cand[c, 0] - ox
            cy = cand[c, 1] - oy
            s = 0.0
            for p in range(n_pts):
                ix = int(np.floor((pts_by_yaw[yi, p, 0] + cx) * inv_cell))
                iy = int(np.floor((pts_by_yaw[yi, p, 1] + cy) * inv_cell))
                if ix >= 0 and ix < w and iy >= 0 and iy < h:
                    s += field[iy, ix]
            out[yi, c] = s / n_pts
    return out


@njit(cache=True, parallel=True)
def _pose_scores_kernel(field, ox, oy, inv_cell, pts, poses):  # pragma: no cover - numba
    n_pose = poses.shape[0]
    n_pts = pts.shape[0]
    h, w = field.shape
    out = np.zeros(n_pose, dtype=np.float32)
    for k in prange(n_pose):
        c = np.cos(poses[k, 2])
        s_ = np.sin(poses[k, 2])
        tx = poses[k, 0] - ox
        ty = poses[k, 1] - oy
        s = 0.0
        for p in range(n_pts):
            x = c * pts[p, 0] - s_ * pts[p, 1] + tx
            y = s_ * pts[p, 0] + c * pts[p, 1] + ty
            ix = int(np.floor(x * inv_cell))
            iy = int(np.floor(y * inv_cell))
            if ix >= 0 and ix < w and iy >= 0 and iy < h:
                s += field[iy, ix]
        out[k] = s / n_pts
    return out


@njit(cache=True, parallel=True)
def _subgrid_scores_kernel(field, ox, oy, inv_cell, pts, seeds, dxy, dyaw):  # pragma: no cover - numba
    n_seed = seeds.shape[0]
    n_pts = pts.shape[0]
    nxy = dxy.shape[0]
    nyaw = dyaw.shape[0]
    h, w = field.shape
    out = np.zeros((n_seed, nxy * nxy * nyaw), dtype=np.float32)
    for k in prange(n_seed):
        rx = np.empty(n_pts)
        ry = np.empty(n_pts)
        for yi in range(nyaw):
            yaw = seeds[k, 2] + dyaw[yi]
            c = np.cos(yaw)
            s_ = np.sin(yaw)
            # the rotated points are shared by every offset of this heading; the sums below
            # are pose_scores's, term by term
            for p in range(n_pts):
                rx[p] = c * pts[p, 0] - s_ * pts[p, 1]
                ry[p] = s_ * pts[p, 0] + c * pts[p, 1]
            for xi in range(nxy):
                tx = (seeds[k, 0] + dxy[xi]) - ox
                for yj in range(nxy):
                    ty = (seeds[k, 1] + dxy[yj]) - oy
                    s = 0.0
                    for p in range(n_pts):
                        ix = int(np.floor((rx[p] + tx) * inv_cell))
                        iy = int(np.floor((ry[p] + ty) * inv_cell))
                        if ix >= 0 and ix < w and iy >= 0 and iy < h:
                            s += field[iy, ix]
                    out[k, (xi * nxy + yj) * nyaw + yi] = s / n_pts
    return out


@njit(cache=True)
def _crop_deskew_kernel(pts, keep, tau_ns, v, k, speed):  # pragma: no cover - numba
    n = 0
    for i in range(pts.shape[0]):
        if keep[i]:
            n += 1
    out = np.empty((n, 3))
    j = 0
    last = np.nan
    c = 1.0
    s = 0.0
    for i in range(pts.shape[0]):
        if not keep[i]:
            continue
        p0, p1, p2 = pts[i, 0], pts[i, 1], pts[i, 2]
        tau = tau_ns[i] * 1e-9
        if speed < 1e-12:
            out[j, 0] = p0 + tau * v[0]
            out[j, 1] = p1 + tau * v[1]
            out[j, 2] = p2 + tau * v[2]
        else:
            # Rodrigues, in the twin's order of operations (np.cross, then p @ k); the points
            # of one firing share their time, so the sine and cosine are those of the last
            # point as long as the time stays the same
            if tau_ns[i] != last:
                last = tau_ns[i]
                th = speed * tau
                c = np.cos(th)
                s = np.sin(th)
            x0 = k[1] * p2 - k[2] * p1
            x1 = k[2] * p0 - k[0] * p2
            x2 = k[0] * p1 - k[1] * p0
            kdp = p0 * k[0] + p1 * k[1] + p2 * k[2]
            out[j, 0] = p0 * c + x0 * s + k[0] * kdp * (1.0 - c) + tau * v[0]
            out[j, 1] = p1 * c + x1 * s + k[1] * kdp * (1.0 - c) + tau * v[1]
            out[j, 2] = p2 * c + x2 * s + k[2] * kdp * (1.0 - c) + tau * v[2]
        j += 1
    return out


def _rotated(pts_xy: np.ndarray, yaws: np.ndarray) -> np.ndarray:
    c, s = np.cos(yaws)[:, None], np.sin(yaws)[:, None]
    x, y = pts_xy[None, :, 0], pts_xy[None, :, 1]
    return np.stack([c * x - s * y, s * x + c * y], axis=-1)


def grid_scores(field: np.ndarray, origin_xy: np.ndarray, cell: float, pts_xy: np.ndarray,
                yaws: np.ndarray, cand_xy: np.ndarray) -> np.ndarray:
    """Scores (n_yaw, n_cand): mean field value of ``pts_xy`` rotated by each yaw and moved to
    each candidate position. Points outside the field count 0."""
    if len(pts_xy) == 0 or len(cand_xy) == 0 or len(yaws) == 0:
        return np.zeros((len(yaws), len(cand_xy)), dtype=np.float32)
    rot = np.ascontiguousarray(_rotated(np.asarray(pts_xy, float), np.asarray(yaws, float)))
    return _grid_scores_kernel(np.ascontiguousarray(field, dtype=np.float32),
                               float(origin_xy[0]), float(origin_xy[1]), 1.0 / cell, rot,
                               np.ascontiguousarray(cand_xy, dtype=np.float64))


def grid_scores_numpy(field: np.ndarray, origin_xy: np.ndarray, cell: float, pts_xy: np.ndarray,
                      yaws: np.ndarray, cand_xy: np.ndarray) -> np.ndarray:
    """Plain-numpy twin of :func:`grid_scores`."""
    rot = _rotated(np.asarray(pts_xy, float), np.asarray(yaws, float))  # (Y,P,2)
    shift = np.asarray(cand_xy, float) - np.asarray(origin_xy, float)  # same order as the kernel
    xy = rot[:, None, :, :] + shift[None, :, None, :]
    return _lookup_mean(field, xy, cell)


def pose_scores(field: np.ndarray, origin_xy: np.ndarray, cell: float, pts_xy: np.ndarray,
                poses_xyyaw: np.ndarray) -> np.ndarray:
    """Scores (n_pose,) of ``pts_xy`` under each (x, y, yaw) pose."""
    poses_xyyaw = np.ascontiguousarray(poses_xyyaw, dtype=np.float64).reshape(-1, 3)
    if len(pts_xy) == 0 or len(poses_xyyaw) == 0:
        return np.zeros(len(poses_xyyaw), dtype=np.float32)
    return _pose_scores_kernel(np.ascontiguousarray(field, dtype=np.float32),
                               float(origin_xy[0]), float(origin_xy[1]), 1.0 / cell,
                               np.ascontiguousarray(pts_xy, dtype=np.float64), poses_xyyaw)


def subgrid_offsets(dxy: np.ndarray, dyaw: np.ndarray) -> np.ndarray:
    """The (x, y, yaw) offsets (len(dxy)² · len(dyaw), 3) of a sub-grid around a seed, in
    the order of :func:`subgrid_scores`'s columns (x slowest, yaw fastest)."""
    return np.stack(np.meshgrid(dxy, dxy, dyaw, indexing="ij"), axis=-1).reshape(-1, 3)


def subgrid_scores(field: np.ndarray, origin_xy: np.ndarray, cell: float, pts_xy: np.ndarray,
                   seeds_xyyaw: np.ndarray, dxy: np.ndarray, dyaw: np.ndarray) -> np.ndarray:
    """Scores (n_seed, len(dxy)² · len(dyaw)) of ``pts_xy`` under every pose of a sub-grid
    around each (x, y, yaw) seed: seed + :func:`subgrid_offsets` ``(dxy, dyaw)``. The same
    values, bit for bit, as :func:`pose_scores` of those poses, with the points rotated once
    per heading instead of once per pose."""
    seeds = np.ascontiguousarray(seeds_xyyaw, dtype=np.float64).reshape(-1, 3)
    dxy = np.ascontiguousarray(dxy, dtype=np.float64).reshape(-1)
    dyaw = np.ascontiguousarray(dyaw, dtype=np.float64).reshape(-1)
    if len(pts_xy) == 0 or len(seeds) == 0:
        return np.zeros((len(seeds), len(dxy) ** 2 * len(dyaw)), dtype=np.float32)
    return _subgrid_scores_kernel(np.ascontiguousarray(field, dtype=np.float32),
                                  float(origin_xy[0]), float(origin_xy[1]), 1.0 / cell,
                                  np.ascontiguousarray(pts_xy, dtype=np.float64), seeds, dxy, dyaw)


def subgrid_scores_numpy(field: np.ndarray, origin_xy: np.ndarray, cell: float,
                         pts_xy: np.ndarray, seeds_xyyaw: np.ndarray, dxy: np.ndarray,
                         dyaw: np.ndarray) -> np.ndarray:
    """Plain-numpy twin of :func:`subgrid_scores` (the poses, scored by
    :func:`pose_scores_numpy`)."""
    seeds = np.asarray(seeds_xyyaw, float).reshape(-1, 3)
    off = subgrid_offsets(np.asarray(dxy, float), np.asarray(dyaw, float))
    poses = (seeds[:, None, :] + off[None, :, :]).reshape(-1, 3)
    return pose_scores_numpy(field, origin_xy, cell, np.asarray(pts_xy, float),
                             poses).reshape(len(seeds), len(off))


def pose_scores_numpy(field: np.ndarray, origin_xy: np.ndarray, cell: float, pts_xy: np.ndarray,
                      poses_xyyaw: np.ndarray) -> np.ndarray:
    """Plain-numpy twin of :func:`pose_scores`."""
    poses = np.asarray(poses_xyyaw, float).reshape(-1, 3)
    c, s = np.cos(poses[:, 2])[:, None], np.sin(poses[:, 2])[:, None]
    tx = poses[:, 0:1] - float(origin_xy[0])
    ty = poses[:, 1:2] - float(origin_xy[1])
    x = c * pts_xy[None, :, 0] - s * pts_xy[None, :, 1] + tx
    y = s * pts_xy[None, :, 0] + c * pts_xy[None, :, 1] + ty
    xy = np.stack([x, y], axis=-1)
    return _lookup_mean(field, xy, cell)


def _lookup_mean(field: np.ndarray, xy: np.ndarray, cell: float) -> np.ndarray:
    h, w = field.shape
    inv = 1.0 / cell  # the kernels multiply by the inverse; so does the twin (same rounding)
    ix = np.floor(xy[..., 0] * inv).astype(np.int64)
    iy = np.floor(xy[..., 1] * inv).astype(np.int64)
    inside = (ix >= 0) & (ix < w) & (iy >= 0) & (iy < h)
    vals = np.where(inside, field[np.clip(iy, 0, h - 1), np.clip(ix, 0, w - 1)].astype(np.float64),
                    0.0)
    return vals.mean(axis=-1).astype(np.float32)


def crop_deskew(points_xyz: np.ndarray, keep: np.ndarray, time_offset_ns: np.ndarray,
                twist_per_s: np.ndarray) -> np.ndarray:
    """The kept points of a sweep, deskewed for a constant body twist: the same as
    ``deskew(points_xyz[keep], time_offset_ns[keep], twist_per_s)``
    (:func:`v2imap.core.pointcloud.deskew`) in one pass, without the intermediate arrays.

    Parameters
    ----------
    points_xyz
        (N, 3) float points, sensor frame at each point's own instant.
    keep
        (N,) bool: the points to keep (the range crop).
    time_offset_ns
        (N,) nanoseconds after the sweep stamp (any numeric dtype).
    twist_per_s
        (6,) ``(vx, vy, vz, wx, wy, wz)``: m/s and rad/s, body frame.

    Returns
    -------
    np.ndarray
        (M, 3) float64, M = ``keep.sum()``, sensor frame at the stamp; it agrees with the twin
        to rounding (a few units in the last place: the twin's ``p @ k`` goes through BLAS).

    Raises
    ------
    ValueError
        ``keep`` or ``time_offset_ns`` is not one entry per point.
    """
    pts = np.ascontiguousarray(points_xyz, dtype=np.float64).reshape(-1, 3)
    if len(keep) != len(pts) or len(time_offset_ns) != len(pts):
        raise ValueError(f"crop_deskew: {len(pts)} points, {len(keep)} keep flags and "
                         f"{len(time_offset_ns)} time offsets (one of each per point)")
    tw = np.asarray(twist_per_s, dtype=np.float64).reshape(6)
    w = tw[3:6]
    speed = float(np.linalg.norm(w))
    k = w / speed if speed >= 1e-12 else np.zeros(3)
    return _crop_deskew_kernel(pts, np.ascontiguousarray(keep, dtype=np.bool_),
                               np.ascontiguousarray(time_offset_ns, dtype=np.float64),
                               np.ascontiguousarray(tw[:3]), np.ascontiguousarray(k), speed)


def crop_deskew_numpy(points_xyz: np.ndarray, keep: np.ndarray, time_offset_ns: np.ndarray,
                      twist_per_s: np.ndarray) -> np.ndarray:
    """Plain-numpy twin of :func:`crop_deskew`."""
    from v2imap.core.pointcloud import deskew

    pts = np.asarray(points_xyz, dtype=np.float64).reshape(-1, 3)
    return deskew(pts[keep], np.asarray(time_offset_ns)[keep], twist_per_s)
