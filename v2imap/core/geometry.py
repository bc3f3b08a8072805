"""SE(3) helpers. Poses are 4x4 float64 arrays named by frame: ``T_map_lidar`` maps points
from the lidar frame into the map frame. Angles are radians unless a name says ``_deg``."""

from __future__ import annotations

import math

import numpy as np

# scipy.spatial.transform is imported inside the functions that convert rotations: importing
# it costs more than most commands spend before their first rotation, and every module of
# v2imap imports this one

__all__ = [
    "make_T",
    "T_from_xyzrpy",
    "xyzrpy_from_T",
    "T_from_xyz_quat",
    "xyz_quat_from_T",
    "invert_T",
    "transform_points",
    "rotation_angle_deg",
    "translation_error",
    "exp_se3",
    "log_se3",
    "interpolate_T",
]


def make_T(R: np.ndarray | None = None, t: np.ndarray | None = None) -> np.ndarray:
    """Build a 4x4 transform from a 3x3 rotation and a translation."""
    T = np.eye(4)
    if R is not None:
        T[:3, :3] = R
    if t is not None:
        T[:3, 3] = np.asarray(t, dtype=float).reshape(3)
    return T


def T_from_xyzrpy(x: float, y: float, z: float, roll: float, pitch: float, yaw: float) -> np.ndarray:
    """Transform from translation and roll/pitch/yaw (radians, applied as Rz(yaw) Ry(pitch) Rx(roll))."""
    from scipy.spatial.transform import Rotation

    R = Rotation.from_euler("ZYX", [yaw, pitch, roll]).as_matrix()
    return make_T(R, [x, y, z])


def xyzrpy_from_T(T: np.ndarray) -> np.ndarray:
    """Inverse of :func:`T_from_xyzrpy`: returns ``[x, y, z, roll, pitch, yaw]``."""
    from scipy.spatial.transform import Rotation

    yaw, pitch, roll = Rotation.from_matrix(T[:3, :3]).as_euler("ZYX")
    return np.array([T[0, 3], T[1, 3], T[2, 3], roll, pitch, yaw])


def T_from_xyz_quat(xyz: np.ndarray, quat_xyzw: np.ndarray) -> np.ndarray:
    """Transform from translation and a unit quaternion in (x, y, z, w) order (TUM, ROS)."""
    from scipy.spatial.transform import Rotation

    return make_T(Rotation.from_quat(quat_xyzw).as_matrix(), xyz)


def xyz_quat_from_T(T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Translation and (x, y, z, w) quaternion of a transform."""
    from scipy.spatial.transform import Rotation

    return T[:3, 3].copy(), Rotation.from_matrix(T[:3, :3]).as_quat()


def invert_T(T: np.ndarray) -> np.ndarray:
    """Inverse of a rigid transform (exact, without a general matrix inverse)."""
    R = T[..., :3, :3]
    t = T[..., :3, 3]
    out = np.zeros_like(T)
    Rt = np.swapaxes(R, -1, -2)
    out[..., :3, :3] = Rt
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", Rt, t)
    out[..., 3, 3] = 1.0
    return out


def transform_points(T_to_from: np.ndarray, points_xyz: np.ndarray) -> np.ndarray:
    """Map (N,3) points from frame ``from`` into frame ``to``."""
    return points_xyz @ T_to_from[:3, :3].T + T_to_from[:3, 3]


def rotation_angle_deg(T_or_R: np.ndarray) -> float:
    """Angle of the rotation part, in degrees (0 for identity)."""
    R = T_or_R[:3, :3]
    cos = np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)
    return float(np.degrees(np.arccos(cos)))


def translation_error(T_a: np.ndarray, T_b: np.ndarray) -> float:
    """Euclidean distance between the translations of two transforms."""
    return float(np.linalg.norm(T_a[:3, 3] - T_b[:3, 3]))


def exp_se3(xi: np.ndarray) -> np.ndarray:
    """Transform from a 6-vector ``[tx, ty, tz, rx, ry, rz]`` (translation, rotation vector).

    Translation is applied directly (not through the SE(3) left Jacobian), which matches how
    the NDT parameterisation and most pose perturbations in this package are defined. The
    rotation is scipy's ``Rotation.from_rotvec(...).as_matrix()``, the same operations on
    Python floats (a localizer calls it several times per frame; scipy's array dispatch costs
    more than the arithmetic)."""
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


def log_se3(T: np.ndarray) -> np.ndarray:
    """Inverse of :func:`exp_se3`: translation and rotation vector (scipy's
    ``Rotation.from_matrix(...).as_rotvec()`` on Python floats)."""
    m = np.asarray(T, dtype=np.float64)[:4, :4].tolist()
    return np.array([m[0][3], m[1][3], m[2][3], *_rotvec(m)])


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


def interpolate_T(T_a: np.ndarray, T_b: np.ndarray, fraction: float) -> np.ndarray:
    """Pose a ``fraction`` of the way from ``T_a`` to ``T_b`` (slerp on rotation, lerp on translation)."""
    from scipy.spatial.transform import Rotation, Slerp

    rots = Rotation.from_matrix(np.stack([T_a[:3, :3], T_b[:3, :3]]))
    R = Slerp([0.0, 1.0], rots)([fraction]).as_matrix()[0]
    t = (1.0 - fraction) * T_a[:3, 3] + fraction * T_b[:3, 3]
    return make_T(R, t)
