"""What the localizer reports: a pose hypothesis of the search, each frame's outcome (pose,
state, every metric, the message sent to the roadside unit) and a run's result."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from v2imap.core.geometry import invert_T, rotation_angle_deg, xyz_quat_from_T
from v2imap.core.trajectory import Trajectory

__all__ = ["STATES", "SCORE_COLUMNS", "Hypothesis", "FrameResult", "LocalizationResult"]

# Per-frame states written to scores.csv.
STATES = ("uninitialized", "init", "tracking", "recovered", "bridged", "lost")


@dataclass
class Hypothesis:
    """A candidate pose of the search: ``T_map_lidar`` and its scores at each stage."""

    T_map_lidar: np.ndarray
    bev_score: float
    ndt_score: float = float("nan")       # NVTL at the coarse resolution, before alignment
    result: object | None = None          # RegistrationResult after alignment
    rank_score: float = float("nan")      # NVTL at the coarse resolution after alignment

    @property
    def nvtl(self) -> float:
        return float(getattr(self.result, "nvtl", float("nan"))) if self.result is not None else float("nan")


@dataclass
class FrameResult:
    """One frame's outcome: the pose (``T_map_lidar``, NaN when unknown), state, all metrics."""

    index: int
    stamp_ns: int
    T_map_lidar: np.ndarray
    state: str
    source: str = ""                      # ndt | local | global | prediction | init | none
    reason: str = ""                      # why gates failed / why bridged
    nvtl: float = float("nan")
    transform_probability: float = float("nan")
    fitness: float = float("nan")
    iterations: int = 0
    converged: bool = False
    degenerate: bool = False
    jump_m: float = float("nan")
    jump_deg: float = float("nan")
    std_xyz_m: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    std_rpy_deg: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    covariance: np.ndarray = field(default_factory=lambda: np.full((6, 6), np.nan))
    hypotheses: int = 0
    n_points: int = 0
    time_ms: float = 0.0

    @classmethod
    def from_registration(cls, index: int, stamp_ns: int, T: np.ndarray, state: str, source: str,
                          reason: str, res, T_pred: np.ndarray | None,
                          belief_cov: np.ndarray, extra_cov: np.ndarray | None = None) -> FrameResult:
        """A frame's result with the metrics of the NDT result ``res`` (or none), the jump
        against the prediction ``T_pred`` (when given) and the covariance: the belief's
        ``belief_cov`` for bridged / lost frames and frames without a result, else NDT's plus
        ``extra_cov`` (the fixes' scatter against the motion, ``MotionModel.consistency_cov``)."""
        fr = cls(index, stamp_ns, np.array(T, float), state, source, reason)
        if res is not None:
            fr.nvtl = float(res.nvtl)
            fr.transform_probability = float(res.transform_probability)
            fr.fitness = float(res.fitness)
            fr.iterations = int(res.iterations)
            fr.converged = bool(res.converged)
            fr.degenerate = bool(res.degenerate)
        if T_pred is not None:
            fr.jump_m = float(np.linalg.norm(T[:3, 3] - T_pred[:3, 3]))
            fr.jump_deg = rotation_angle_deg(invert_T(T_pred) @ T)
        cov = belief_cov if state in ("bridged", "lost") or res is None else np.asarray(res.covariance, float)
        fr.covariance = np.array(cov, float)
        if extra_cov is not None and res is not None and state not in ("bridged", "lost"):
            fr.covariance = fr.covariance + extra_cov
        if np.isfinite(fr.covariance).all():
            d = np.sqrt(np.clip(np.diag(fr.covariance), 0, None))
            fr.std_xyz_m = d[:3]
            fr.std_rpy_deg = np.degrees(d[3:])
        return fr

    @property
    def has_pose(self) -> bool:
        return bool(np.all(np.isfinite(self.T_map_lidar)))

    def score_row(self) -> dict:
        x, y, z = (self.T_map_lidar[:3, 3] if self.has_pose else (np.nan,) * 3)
        return {
            "index": self.index, "stamp_ns": self.stamp_ns, "state": self.state,
            "source": self.source, "x": x, "y": y, "z": z,
            "nvtl": self.nvtl, "transform_probability": self.transform_probability,
            "fitness": self.fitness, "iterations": self.iterations,
            "converged": int(self.converged), "degenerate": int(self.degenerate),
            "jump_m": self.jump_m, "jump_deg": self.jump_deg,
            "std_x_m": self.std_xyz_m[0], "std_y_m": self.std_xyz_m[1], "std_z_m": self.std_xyz_m[2],
            "std_roll_deg": self.std_rpy_deg[0], "std_pitch_deg": self.std_rpy_deg[1],
            "std_yaw_deg": self.std_rpy_deg[2], "hypotheses": self.hypotheses,
            "n_points": self.n_points, "time_ms": self.time_ms, "reason": self.reason,
        }

    def pose_message(self, frame_id: str = "map", child_frame_id: str = "lidar") -> dict:
        """What the vehicle sends to the roadside unit (a PoseWithCovarianceStamped in JSON):
        covariance 6×6 row-major over (x, y, z, rot-x, rot-y, rot-z), m² and rad²."""
        if self.has_pose:
            t, q = xyz_quat_from_T(self.T_map_lidar)
            pos, quat = t.tolist(), q.tolist()
        else:
            pos, quat = None, None
        cov = self.covariance
        return {
            "stamp_ns": int(self.stamp_ns), "frame_id": frame_id, "child_frame_id": child_frame_id,
            "position": pos, "orientation_xyzw": quat,
            "covariance": [None if not np.isfinite(v) else float(v) for v in cov.reshape(-1)],
            "state": self.state, "valid": self.state in ("init", "tracking", "recovered"),
            "nvtl": None if not np.isfinite(self.nvtl) else float(self.nvtl),
        }


SCORE_COLUMNS = list(FrameResult(0, 0, np.full((4, 4), np.nan), "lost").score_row().keys())


@dataclass
class LocalizationResult:
    """Every frame's result, the start (first ``init`` frame, seconds to it), the tracking
    rate and the build / run timings."""

    frames: list[FrameResult]
    init_time_s: float
    init_frame: int
    track_fps: float
    timings_ms: dict[str, float]

    def trajectory(self, *, include_unknown: bool = False) -> Trajectory:
        """``T_map_lidar`` of every frame with a pose (bridged / lost frames carry the
        prediction; their state says so)."""
        sel = [f for f in self.frames if f.has_pose or include_unknown]
        if not sel:
            return Trajectory(np.zeros(0, np.int64), np.zeros((0, 4, 4)))
        return Trajectory(np.array([f.stamp_ns for f in sel], np.int64),
                          np.stack([f.T_map_lidar for f in sel]))

    def state_counts(self) -> dict[str, int]:
        counts = {s: 0 for s in STATES}
        for f in self.frames:
            counts[f.state] = counts.get(f.state, 0) + 1
        return counts

    def summary(self) -> dict:
        ms = [f.time_ms for f in self.frames if f.state in ("tracking",)]
        return {
            "frames": len(self.frames),
            "states": self.state_counts(),
            "init_frame": self.init_frame,
            "init_time_s": self.init_time_s,
            "tracking_fps": self.track_fps,
            "tracking_ms_median": float(np.median(ms)) if ms else None,
            "nvtl_median": _nanmedian([f.nvtl for f in self.frames
                                       if f.state in ("tracking", "init", "recovered")]),
            "timings_ms": self.timings_ms,
        }


def _nanmedian(values: list[float]) -> float | None:
    v = np.asarray(values, float)
    v = v[np.isfinite(v)]
    return float(np.median(v)) if len(v) else None
