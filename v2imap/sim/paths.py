"""Paths on the ground and how a road user drives them.

A :class:`Path2D` is a polyline with poses by arc length. A road user given a cruise speed
keeps it where the path allows and slows for bends: the speed never exceeds
``sqrt(LATERAL_ACCEL / curvature)``, and it changes at most by ``ACCEL`` / ``BRAKE``. A path
whose bends all allow the cruise speed is driven at that speed exactly (``s0 + v t``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["Path2D", "LATERAL_ACCEL", "ACCEL", "BRAKE"]

# what drivers take a junction turn at: comfortable lateral acceleration 0.2–0.3 g
LATERAL_ACCEL = 3.0   # m/s²
ACCEL = 2.0           # m/s², pulling away out of a bend
BRAKE = 3.0           # m/s², slowing before one
_STEP = 0.1           # m, arc-length step of a speed profile
_MIN_SPEED = 1.0      # m/s, the slowest a profile goes through the sharpest bend


@dataclass
class Path2D:
    """A polyline on the ground; poses by arc length, clamped at both ends (an actor that runs
    out of path stops there)."""

    points: np.ndarray
    _profiles: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        self.points = np.asarray(self.points, dtype=np.float64).reshape(-1, 2)
        seg = np.linalg.norm(np.diff(self.points, axis=0), axis=1)
        self.s = np.concatenate([[0.0], np.cumsum(seg)])
        d = np.diff(self.points, axis=0)
        self.heading = np.arctan2(d[:, 1], d[:, 0])
        self.bend_speed = _bend_speeds(self.heading, seg)

    @property
    def length(self) -> float:
        return float(self.s[-1])

    def pose(self, s: float) -> tuple[float, float, float]:
        """(x, y, heading) at arc length ``s``. The heading turns continuously: it is each
        segment's direction at the segment's middle and changes linearly in between (a
        car's heading has no jumps at the polyline's vertices)."""
        s = float(np.clip(s, 0.0, self.length))
        i = int(np.clip(np.searchsorted(self.s, s, side="right") - 1, 0, len(self.s) - 2))
        a, b = self.points[i], self.points[i + 1]
        f = (s - self.s[i]) / max(self.s[i + 1] - self.s[i], 1e-12)
        p = a + f * (b - a)
        h = self.heading[i]
        j = i - 1 if f < 0.5 else i + 1
        if 0 <= j < len(self.heading) and self.heading[j] != h:
            mid_i = 0.5 * (self.s[i] + self.s[i + 1])
            mid_j = 0.5 * (self.s[j] + self.s[j + 1])
            w = (s - mid_i) / (mid_j - mid_i)
            h = h + w * ((self.heading[j] - h + np.pi) % (2 * np.pi) - np.pi)
        return float(p[0]), float(p[1]), float(h)

    def arc(self, s0: float, speed: float, t_s: float) -> float:
        """Arc length at time ``t_s`` of a road user at ``s0`` at time 0 cruising at ``speed``
        (m/s), slowing for the bends its speed does not allow."""
        prof = self._profile(s0, speed)
        if prof is None:
            return s0 + speed * t_s
        t, s, _ = prof
        if t_s >= t[-1]:
            return float(s[-1] + speed * (t_s - t[-1]))
        if t_s <= 0.0:
            return float(s0 + speed * t_s)
        return float(np.interp(t_s, t, s))

    def speed_at(self, s0: float, speed: float, t_s: float) -> float:
        """Speed (m/s) at time ``t_s`` of the road user of :meth:`arc`."""
        prof = self._profile(s0, speed)
        if prof is None or t_s <= 0.0 or t_s >= prof[0][-1]:
            return float(speed)
        t, _, v = prof
        return float(np.interp(t_s, t, v))

    def _profile(self, s0: float, speed: float):
        """(t, s, v) samples from ``s0`` to the path's end, or None where no bend binds."""
        if speed <= 0.0 or not np.any(self.bend_speed < speed) or s0 >= self.length:
            return None
        key = (float(s0), float(speed))
        if key not in self._profiles:
            self._profiles[key] = _speed_profile(self.s, self.bend_speed, float(s0), float(speed))
        return self._profiles[key]


def _bend_speeds(heading: np.ndarray, seg: np.ndarray) -> np.ndarray:
    """Per vertex, the highest speed its bend allows (inf at the ends and on straight runs):
    curvature = heading change / the mean length of the two segments meeting there."""
    out = np.full(len(heading) + 1, np.inf)
    if len(heading) < 2:
        return out
    turn = np.abs((np.diff(heading) + np.pi) % (2 * np.pi) - np.pi)
    kappa = turn / np.maximum(0.5 * (seg[:-1] + seg[1:]), 1e-9)
    with np.errstate(divide="ignore"):
        out[1:-1] = np.where(kappa > 1e-9, np.sqrt(LATERAL_ACCEL / np.maximum(kappa, 1e-12)), np.inf)
    return np.maximum(out, _MIN_SPEED)


def _speed_profile(s_vertex: np.ndarray, bend: np.ndarray, s0: float, speed: float):
    """Speeds on an arc-length grid from ``s0``: capped by each bend over the two half
    segments around its vertex, then limited forward by ``ACCEL`` and backward by ``BRAKE``;
    times by integrating ds / v."""
    s = np.arange(s0, s_vertex[-1] + _STEP, _STEP)
    s[-1] = max(s[-1], s0)
    cap = np.full(len(s), speed)
    for i in np.flatnonzero(bend < speed):
        lo = 0.5 * (s_vertex[i - 1] + s_vertex[i])
        hi = 0.5 * (s_vertex[i] + s_vertex[i + 1])
        m = (s >= lo) & (s <= hi)
        cap[m] = np.minimum(cap[m], bend[i])
    v = cap.copy()
    ds = np.diff(s)
    for k in range(1, len(s)):
        v[k] = min(v[k], np.sqrt(v[k - 1] ** 2 + 2 * ACCEL * ds[k - 1]))
    for k in range(len(s) - 2, -1, -1):
        v[k] = min(v[k], np.sqrt(v[k + 1] ** 2 + 2 * BRAKE * ds[k]))
    t = np.concatenate([[0.0], np.cumsum(2 * ds / (v[:-1] + v[1:]))])
    return t, s, v
