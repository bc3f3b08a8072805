"""How simulated road users drive their paths: cruise speed on straight runs, physical limits in bends."""

import numpy as np
import pytest

from v2imap.sim import build_world
from v2imap.sim.paths import ACCEL, BRAKE, LATERAL_ACCEL, Path2D


def _bend(radius: float = 6.0) -> Path2D:
    """40 m straight, a quarter circle of ``radius``, 40 m straight."""
    a = np.linspace(0.0, np.pi / 2, 31)
    arc = np.column_stack([radius * np.sin(a), radius * (1 - np.cos(a))])
    return Path2D(np.vstack([[-40.0, 0.0], arc, [radius, radius + 40.0]]))


def test_straight_path_is_driven_at_its_speed_exactly():
    p = Path2D(np.array([[0.0, 0.0], [50.0, 0.0]]))
    for t in (0.0, 0.37, 2.0, 9.0):
        assert p.arc(-3.0, 7.5, t) == -3.0 + 7.5 * t
        assert p.speed_at(-3.0, 7.5, t) == 7.5


def test_bend_is_taken_within_the_lateral_acceleration_limit():
    p = _bend(6.0)
    t = np.arange(0.0, 12.0, 0.02)
    s = np.array([p.arc(0.0, 12.0, x) for x in t])
    xy = np.array([p.pose(x)[:2] for x in s])
    v = np.array([p.speed_at(0.0, 12.0, x) for x in t])
    assert np.all(np.diff(s) >= 0)
    assert v.max() == pytest.approx(12.0)
    assert v.min() == pytest.approx(np.sqrt(LATERAL_ACCEL * 6.0), rel=0.05)
    in_bend = (xy[:, 0] > 0.1) & (xy[:, 1] < 5.9)
    assert np.all(v[in_bend] ** 2 / 6.0 <= LATERAL_ACCEL * 1.05)
    dv = np.diff(v) / np.diff(t)
    assert dv.max() <= ACCEL * 1.05 and dv.min() >= -BRAKE * 1.05
    # the distance covered matches the integral of the speed
    assert s[-1] - s[0] == pytest.approx(np.trapezoid(v, t), rel=1e-3)


def test_turning_ego_of_a_t_junction_stays_within_physical_yaw_rates():
    scn = build_world("tjunction", 1000, frames=70)
    T = np.stack([scn.vehicle_T_world_base(int(s)) for s in scn.stamps_ns])
    yaw = np.unwrap(np.arctan2(T[:, 1, 0], T[:, 0, 0]))
    rate = np.degrees(np.abs(np.diff(yaw))) * 10.0
    assert rate.max() > 20.0          # this seed's ego turns into the junction's arm
    assert rate.max() < 90.0          # a car at 0.3 g in the tightest bend of the layout
