"""Motion of each input: its state, the prediction of the next pose and the de-skewing twist.

A moving sensor is predicted with constant velocity from its last two kept poses; its sweep is
de-skewed with the mean motion over the last ``deskew.window`` poses. A static roadside sensor
is predicted at its reference pose (the mount sways about where it stands, so no frame's error
carries over into the next).

Poses here are ``T_local_sensor``: the map frame less the map's local origin.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from v2imap.core.geometry import exp_se3, invert_T, log_se3, rotation_angle_deg

__all__ = ["Segment", "predict", "sweep_twist", "deskew_twist", "deskew_shift", "combine_planar",
           "pose_delta", "to_local", "stride"]


@dataclass
class Segment:
    """Motion state of one input (a station, a bag)."""

    index: int
    init_T: np.ndarray | None
    mode: str                      # "static" | "moving" | "unknown"
    ref_T: np.ndarray | None = None
    last: list[tuple[int, np.ndarray]] = field(default_factory=list)  # (stamp_ns, T_local_sensor)
    kf_T: np.ndarray | None = None
    static_kf: int = 0
    kept: int = 0
    frames: int = 0


def predict(seg: Segment, stamp_ns: int, fallback_T: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
    """Predicted ``T_local_sensor`` at ``stamp_ns`` and the body twist per second (None when unknown).

    ``fallback_T`` is the pose of an input's first frame without an ``init`` (the last pose so
    far, or the map's first pose).
    """
    if not seg.last:
        if seg.init_T is not None:
            return seg.init_T.copy(), None
        return fallback_T.copy(), None
    t_b, T_b = seg.last[-1]
    if seg.mode == "static":
        return (seg.ref_T if seg.ref_T is not None else T_b).copy(), np.zeros(6)
    if len(seg.last) < 2:
        return T_b.copy(), None
    t_a, T_a = seg.last[-2]
    dt = (t_b - t_a) * 1e-9
    if dt <= 0:
        return T_b.copy(), None
    twist = log_se3(invert_T(T_a) @ T_b) / dt
    ahead = (stamp_ns - t_b) * 1e-9
    return T_b @ exp_se3(twist * ahead), twist


def sweep_twist(seg: Segment, window: int, stamp_ns: int | None = None,
                T_now: np.ndarray | None = None) -> np.ndarray | None:
    """Body twist per second for de-skewing: the mean motion over the last ``window`` poses
    (ending at ``T_now`` at ``stamp_ns`` when given); None when unknown."""
    w = max(2, window)
    hist = list(seg.last)
    if T_now is not None:
        hist = hist + [(int(stamp_ns), T_now)]
    hist = hist[-w:]
    if len(hist) < 2:
        return None
    (t_a, T_a), (t_b, T_b) = hist[0], hist[-1]
    dt = (t_b - t_a) * 1e-9
    if dt <= 0:
        return None
    return log_se3(invert_T(T_a) @ T_b) / dt


def deskew_twist(twist: np.ndarray, planar: bool) -> np.ndarray:
    """The twist used for de-skewing.

    ``planar`` drops the roll and pitch rates (ground vehicles: they are ~0 there, and
    frame-to-frame pose noise in them would bend every sweep). Below walking pace a sweep is
    not smeared measurably; de-skewing with pose noise as the "motion" would only bend it (a
    static roadside sensor), so the twist is zero there.
    """
    out = np.array(twist, dtype=np.float64)
    if planar:
        out[3:5] = 0.0
    if np.linalg.norm(out[:3]) < 0.2 and np.linalg.norm(out[3:]) < math.radians(1.0):
        out[:] = 0.0
    return out


def deskew_shift(points_xyz: np.ndarray, time_offset_ns: np.ndarray, twist_a: np.ndarray,
                 twist_b: np.ndarray, planar: bool) -> float:
    """A bound (m) on how far de-skewing a sweep with ``twist_b`` instead of ``twist_a`` (as
    :func:`deskew_twist` uses them) moves any of its points: ``(|dv| + |dw| r) tau`` over its
    largest time offset ``tau`` and farthest point ``r`` (a rotation moves a point by at most
    the change of its rotation vector times the point's range)."""
    d = deskew_twist(twist_b, planar) - deskew_twist(twist_a, planar)
    tau = float(np.abs(time_offset_ns).max()) * 1e-9 if len(time_offset_ns) else 0.0
    r = float(np.sqrt(np.max(np.einsum("ij,ij->i", points_xyz, points_xyz)))) if len(points_xyz) else 0.0
    return (float(np.linalg.norm(d[:3])) + float(np.linalg.norm(d[3:])) * r) * tau


def combine_planar(T_xy: np.ndarray, T_z: np.ndarray) -> np.ndarray:
    """x, y and heading of ``T_xy`` with height, roll and pitch of ``T_z`` ((4, 4) each): the
    ZYX Euler angles (yaw of the one, pitch and roll of the other), on Python floats."""
    a, b = T_xy[:3, :3].tolist(), T_z[:3, :3].tolist()
    yaw = math.atan2(a[1][0], a[0][0])
    pitch = math.atan2(-b[2][0], math.hypot(b[2][1], b[2][2]))
    roll = math.atan2(b[2][1], b[2][2])
    cy, sy = math.cos(yaw), math.sin(yaw)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cr, sr = math.cos(roll), math.sin(roll)
    return np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr, T_xy[0, 3]],
                     [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr, T_xy[1, 3]],
                     [-sp, cp * sr, cp * cr, T_z[2, 3]],
                     [0.0, 0.0, 0.0, 1.0]])


def pose_delta(T_a: np.ndarray, T_b: np.ndarray) -> tuple[float, float]:
    """Translation (m) and rotation angle (deg) of ``T_a^-1 T_b``."""
    D = invert_T(T_a) @ T_b
    return float(np.linalg.norm(D[:3, 3])), rotation_angle_deg(D)


def to_local(pts: np.ndarray, T: np.ndarray) -> np.ndarray:
    """(N, 3) points of the sensor frame moved by ``T`` (into the map's local frame)."""
    return pts @ T[:3, :3].T + T[:3, 3]


def stride(points: np.ndarray, max_points: int) -> np.ndarray:
    """At most ``max_points`` rows by an even stride (0 = all)."""
    if max_points <= 0 or len(points) <= max_points:
        return points
    step = int(math.ceil(len(points) / max_points))
    return points[::step]
