"""Small pose and point helpers the localizer's modules share (the shared point-cloud
helpers are :mod:`v2imap.core.pointcloud`)."""

from __future__ import annotations

import math

import numpy as np

from v2imap.core.geometry import invert_T, rotation_angle_deg
from v2imap.core.pointcloud import fit_plane

__all__ = ["rz", "level_rotation", "close", "std_xyz", "nms", "nms_reference", "ransac_plane",
           "log_pose", "exp_pose"]


def rz(yaw: float) -> np.ndarray:
    """Rotation (3,3) about z by ``yaw`` (rad)."""
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _rotvec(m: list[list[float]]) -> tuple[float, float, float]:
    """Rotation vector of an orthonormal 3x3 (nested lists): scipy's ``Rotation.from_matrix``
    (Shepperd's quaternion) and ``as_rotvec``, the same operations on Python floats."""
    tr = m[0][0] + m[1][1] + m[2][2]
    decision = (m[0][0], m[1][1], m[2][2], tr)
    choice = max(range(4), key=decision.__getitem__)
    if choice == 0:
        q = [1 - tr + 2 * m[0][0], m[1][0] + m[0][1], m[2][0] + m[0][2], m[2][1] - m[1][2]]
    elif choice == 1:
        q = [m[1][0] + m[0][1], 1 - tr + 2 * m[1][1], m[2][1] + m[1][2], m[0][2] - m[2][0]]
    elif choice == 2:
        q = [m[2][0] + m[0][2], m[2][1] + m[1][2], 1 - tr + 2 * m[2][2], m[1][0] - m[0][1]]
    else:
        q = [m[2][1] - m[1][2], m[0][2] - m[2][0], m[1][0] - m[0][1], 1 + tr]
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    x, y, z, w = q[0] / n, q[1] / n, q[2] / n, q[3] / n
    if w < 0 or (w == 0 and (x < 0 or (x == 0 and (y < 0 or (y == 0 and z < 0))))):
        x, y, z, w = -x, -y, -z, -w
    angle = 2 * math.atan2(math.sqrt(x * x + y * y + z * z), w)
    if angle <= 1e-3:
        a2 = angle * angle
        scale = 2 + a2 / 12 + 7 * a2 * a2 / 2880
    else:
        scale = angle / math.sin(angle / 2.0)
    return scale * x, scale * y, scale * z


def log_pose(T: np.ndarray) -> np.ndarray:
    """:func:`v2imap.core.geometry.log_se3` of one rigid transform (4,4) whose rotation is
    orthonormal to rounding, without the cost of scipy's array dispatch (the localizer calls
    it several times per frame); it agrees with it to rounding."""
    m = np.asarray(T, dtype=np.float64)[:4, :4].tolist()
    return np.array([m[0][3], m[1][3], m[2][3], *_rotvec(m)])


def exp_pose(xi: np.ndarray) -> np.ndarray:
    """:func:`v2imap.core.geometry.exp_se3` of one 6-vector ``[tx, ty, tz, rx, ry, rz]``
    (scipy's ``from_rotvec`` and ``as_matrix`` on Python floats; agrees with it to rounding)."""
    tx, ty, tz, rx, ry, rz_ = (float(v) for v in np.asarray(xi, dtype=np.float64).reshape(6))
    angle = math.sqrt(rx * rx + ry * ry + rz_ * rz_)
    if angle <= 1e-3:
        a2 = angle * angle
        scale = 0.5 - a2 / 48 + a2 * a2 / 3840
    else:
        scale = math.sin(angle / 2) / angle
    x, y, z, w = rx * scale, ry * scale, rz_ * scale, math.cos(angle / 2)
    x2, y2, z2, w2 = x * x, y * y, z * z, w * w
    xy, zw, xz, yw, yz, xw = x * y, z * w, x * z, y * w, y * z, x * w
    return np.array([[x2 - y2 - z2 + w2, 2 * (xy - zw), 2 * (xz + yw), tx],
                     [2 * (xy + zw), -x2 + y2 - z2 + w2, 2 * (yz - xw), ty],
                     [2 * (xz - yw), 2 * (yz + xw), -x2 - y2 + z2 + w2, tz],
                     [0.0, 0.0, 0.0, 1.0]])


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
