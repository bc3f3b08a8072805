"""The localizer's motion belief: velocity and acceleration over the window, and the scatter of
the fixes against it that widens the reported covariance."""

from __future__ import annotations

import numpy as np
import pytest

from v2imap.core.geometry import T_from_xyzrpy
from v2imap.maps.localization.config import TrackingConfig
from v2imap.maps.localization.motion import MotionModel

DT_NS = 100_000_000


def _drive(model: MotionModel, xs: np.ndarray, noise: float = 0.0, seed: int = 0) -> None:
    rng = np.random.default_rng(seed)
    for k, x in enumerate(xs):
        e = rng.normal(0.0, noise, 2) if noise else np.zeros(2)
        model.accept(T_from_xyzrpy(x + e[0], e[1], 0.0, 0.0, 0.0, 0.0), k * DT_NS, None,
                     update_velocity=k > 0)


def test_braking_car_velocity_is_the_current_one_not_the_windows_mean():
    t = np.arange(12) * 0.1
    xs = 10.0 * t - 0.5 * 3.0 * t * t             # 10 m/s, braking at 3 m/s²
    m = MotionModel(TrackingConfig())
    _drive(m, xs, noise=0.002)
    v_true = 10.0 - 3.0 * t[-1]
    assert m.velocity[0] == pytest.approx(v_true, abs=0.1)
    assert m.acceleration[0] == pytest.approx(-3.0, abs=0.6)
    assert m.velocity_at(12 * DT_NS)[0] == pytest.approx(v_true - 0.3, abs=0.1)
    plain = MotionModel(TrackingConfig(acceleration=False))
    _drive(plain, xs, noise=0.002)
    assert plain.velocity[0] == pytest.approx(v_true + 3.0 * 0.25, abs=0.05)  # lags by a·window/2
    assert np.allclose(plain.acceleration, 0.0)


def test_steady_car_keeps_a_constant_velocity_estimate():
    xs = 8.0 * np.arange(20) * 0.1
    m = MotionModel(TrackingConfig())
    _drive(m, xs, noise=0.003, seed=1)
    assert m.velocity[0] == pytest.approx(8.0, abs=0.05)
    assert abs(m.acceleration[0]) < 0.5


def test_scattered_fixes_widen_the_consistency_covariance():
    xs = 8.0 * np.arange(12) * 0.1
    smooth, rough = MotionModel(TrackingConfig()), MotionModel(TrackingConfig())
    _drive(smooth, xs, noise=0.001, seed=2)
    _drive(rough, xs, noise=0.05, seed=2)
    s, r = np.sqrt(np.diag(smooth.consistency_cov())[:2]), np.sqrt(np.diag(rough.consistency_cov())[:2])
    assert np.all(s < 0.005)
    assert np.all(r > 0.02)
    smooth.accept(T_from_xyzrpy(0, 0, 0, 0, 0, 0), 100 * DT_NS, None, update_velocity=False)
    assert np.all(smooth.consistency_cov() == 0.0)                  # a restart forgets it


def test_a_trial_fix_leaves_the_belief_unchanged():
    m = MotionModel(TrackingConfig())
    _drive(m, 8.0 * np.arange(8) * 0.1, noise=0.002, seed=3)
    before = (m.velocity.copy(), m.acceleration.copy(), len(m.history), len(m.innovations), m.T_last.copy())
    t = m.trial()
    t.accept(T_from_xyzrpy(9.0, 0.5, 0, 0, 0, 0.1), 8 * DT_NS, None, update_velocity=True)
    assert not np.allclose(t.velocity, before[0])
    assert np.array_equal(m.velocity, before[0]) and np.array_equal(m.acceleration, before[1])
    assert (len(m.history), len(m.innovations)) == before[2:4] and np.array_equal(m.T_last, before[4])
