"""Small pose and point helpers the localizer's modules share (the shared point-cloud
helpers are :mod:`v2imap.core.pointcloud`)."""

from __future__ import annotations

import math

import numpy as np

from v2imap.core.geometry import invert_T, rotation_angle_deg
from v2imap.core.pointcloud import fit_plane

__all__ = ["rz", "level_rotation", "close", "std_xyz", "nms", "nms_reference", "ransac_plane"]


def rz(yaw: float) -> np.ndarray:
    """Rotation (3,3) about z by ``yaw`` (rad)."""
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def level_rotation(normal: np.ndarray) -> np.ndarray:
    """Rotation whose columns are the level frame's axes in the original frame: z = normal,
    x = the original x projected on the plane."""
    z = normal / np.linalg.norm(normal)
    x = np.array([1.0, 0.0, 0.0]) - z[0] * z
    if np.linalg.norm(x) < 1e-6:
        x = np.array([0.0, 1.0, 0.0]) - z[1] * z
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return np.stack([x, y, z], axis=1)


def close(A: np.ndarray, B: np.ndarray, dist_m: float, ang_deg: float) -> bool:
    """Whether poses ``A`` and ``B`` (4,4) are within ``dist_m`` and ``ang_deg`` of each other."""
    return (float(np.linalg.norm(A[:3, 3] - B[:3, 3])) < dist_m
            and rotation_angle_deg(invert_T(A) @ B) < ang_deg)


def std_xyz(cov) -> np.ndarray:
    """Standard deviations (3,) along the principal axes of a 6x6 covariance's translation
    block, m; NaN when the covariance is unknown."""
    c = np.asarray(cov, float)
    if c.shape != (6, 6) or not np.isfinite(c).all():
        return np.full(3, np.nan)
    return np.sqrt(np.clip(np.linalg.eigvalsh(c[:3, :3]), 0, None))


def nms(seeds: np.ndarray, dist_m: float, dyaw: float, keep: int) -> np.ndarray:
    """Greedy non-maximum suppression of (x, y, yaw) seeds (K,3) already sorted best first:
    a seed is dropped when it lies within ``dist_m`` and ``dyaw`` of one kept before it; at
    most ``keep`` are kept. Each kept seed tests all later ones at once (one vectorised pass
    per kept seed, not per seed)."""
    seeds = np.asarray(seeds, dtype=np.float64).reshape(-1, 3)
    n = len(seeds)
    suppressed = np.zeros(n, dtype=bool)
    chosen: list[int] = []
    i = 0
    while i < n and len(chosen) < keep:
        chosen.append(i)
        rest = seeds[i + 1:]
        dd = np.hypot(seeds[i, 0] - rest[:, 0], seeds[i, 1] - rest[:, 1])
        da = np.abs((seeds[i, 2] - rest[:, 2] + math.pi) % (2 * math.pi) - math.pi)
        suppressed[i + 1:] |= (dd < dist_m) & (da < dyaw)
        free = np.flatnonzero(~suppressed[i + 1:])
        i = i + 1 + int(free[0]) if len(free) else n
    return seeds[chosen]


def nms_reference(seeds: np.ndarray, dist_m: float, dyaw: float, keep: int) -> np.ndarray:
    """:func:`nms` seed by seed (its reference in the tests)."""
    chosen: list[int] = []
    for i in range(len(seeds)):
        if chosen:
            c = seeds[chosen]
            dd = np.hypot(c[:, 0] - seeds[i, 0], c[:, 1] - seeds[i, 1])
            da = np.abs((c[:, 2] - seeds[i, 2] + math.pi) % (2 * math.pi) - math.pi)
            if np.any((dd < dist_m) & (da < dyaw)):
                continue
        chosen.append(i)
        if len(chosen) >= keep:
            break
    return seeds[chosen]


def ransac_plane(points: np.ndarray, *, up: np.ndarray, max_tilt_deg: float, threshold: float,
               iterations: int, rng: np.random.Generator) -> tuple[np.ndarray, float] | None:
    """RANSAC plane ``n·p + d = 0`` whose normal is within ``max_tilt_deg`` of ``up``, with
    ``n`` oriented along ``up``; total-least-squares refit on the inliers (kept only if it
    stays within the tilt). None when fewer than 10 points or inliers."""
    if len(points) < 10:
        return None
    idx = rng.integers(0, len(points), size=(iterations, 3))
    a, b, c = points[idx[:, 0]], points[idx[:, 1]], points[idx[:, 2]]
    n = np.cross(b - a, c - a)
    norm = np.linalg.norm(n, axis=1)
    ok = norm > 1e-9
    n = n[ok] / norm[ok, None]
    a = a[ok]
    n *= np.sign(n @ up)[:, None] + (n @ up == 0)[:, None]
    cos_tilt = n @ up
    good = cos_tilt >= math.cos(math.radians(max_tilt_deg))
    if not np.any(good):
        return None
    n, a = n[good], a[good]
    d = -np.einsum("ij,ij->i", n, a)
    # Inlier count of every hypothesis on a subsample (keeps this fast on big maps).
    sub = points if len(points) <= 4000 else points[rng.choice(len(points), 4000, replace=False)]
    counts = (np.abs(sub @ n.T + d[None, :]) < threshold).sum(axis=0)
    best = int(np.argmax(counts))
    nb, db = n[best], d[best]
    inl = points[np.abs(points @ nb + db) < threshold]
    if len(inl) < 10:
        return None
    nn, d_fit = fit_plane(inl, up=up)
    if nn @ up < math.cos(math.radians(max_tilt_deg)):
        return nb, float(-nb @ inl.mean(axis=0))
    return nn, d_fit
