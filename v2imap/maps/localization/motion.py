"""The localizer's motion belief: the last pose and fix, the body-frame velocity (and
acceleration) over a window of tracked poses (or a prior trajectory's increments), the
prediction for the next stamp and the pose covariance that grows while frames are bridged."""

from __future__ import annotations

import copy
import math

import numpy as np

from v2imap.core.geometry import exp_se3, invert_T, log_se3, make_T
from v2imap.core.trajectory import Trajectory
from v2imap.maps.localization.config import TrackingConfig

__all__ = ["MotionModel"]


class MotionModel:
    """Constant-acceleration (or prior-driven) prediction of ``T_map_lidar``.

    Parameters
    ----------
    config
        Velocity window, bridging noise, planar rates.
    prior
        Optional trajectory (odometry / GNSS, any frame) whose increments predict the motion.
    prior_T_body_lidar
        The lidar in the prior's body frame (4,4); identity when None.
    """

    def __init__(self, config: TrackingConfig, prior: Trajectory | None = None,
                 prior_T_body_lidar: np.ndarray | None = None) -> None:
        self.config = config
        self.prior = prior
        self.prior_T_body_lidar = np.eye(4) if prior_T_body_lidar is None else prior_T_body_lidar
        self.reset()

    def reset(self) -> None:
        """Forget every pose and the velocity."""
        self.T_last: np.ndarray | None = None          # last pose (fix or bridged)
        self.stamp_last: int | None = None
        self.T_fix: np.ndarray | None = None           # last accepted measurement
        self.stamp_fix: int | None = None
        self.velocity: np.ndarray | None = None        # body-frame twist (6,) per second
        self.acceleration = np.zeros(6)                # its rate of change per second
        self.cov = np.full((6, 6), np.nan)
        self.history: list[tuple[int, np.ndarray]] = []   # consecutive tracked (stamp, pose)
        self.innovations: list[tuple[int, np.ndarray]] = []   # (stamp, fix - prediction)

    def predict(self, stamp_ns: int) -> np.ndarray | None:
        """``T_map_lidar`` predicted at ``stamp_ns``; None before the first pose."""
        if self.T_last is None:
            return None
        dt = (stamp_ns - self.stamp_last) * 1e-9
        if self.prior is not None and len(self.prior) >= 2:
            A = self.prior.pose_at(self.stamp_last) @ self.prior_T_body_lidar
            B = self.prior.pose_at(stamp_ns) @ self.prior_T_body_lidar
            return self.T_last @ invert_T(A) @ B
        if self.velocity is None:
            return self.T_last.copy()
        return self.T_last @ exp_se3(self.velocity * dt + 0.5 * self.acceleration * dt * dt)

    def trial(self) -> MotionModel:
        """A copy to try a fix on without changing this belief."""
        t = copy.copy(self)
        t.history, t.innovations = list(self.history), list(self.innovations)
        t.velocity = None if self.velocity is None else self.velocity.copy()
        t.acceleration, t.cov = self.acceleration.copy(), self.cov.copy()
        return t

    def consistency_cov(self) -> np.ndarray:
        """(6,6) diagonal covariance of the fixes against their predictions over the window,
        in the (τ, ω) parameterisation of NDT's covariance (map axes): the mean squared
        innovation per axis. Where the motion is smooth and the fixes agree it is near zero;
        where the fixes scatter (a poor view, a turn the deskew follows late) it is the
        evidence that NDT's own covariance, which sees one sweep only, is too small."""
        if len(self.innovations) < 2:
            return np.zeros((6, 6))
        d = np.stack([v for _, v in self.innovations])
        return np.diag(np.mean(d * d, axis=0))

    def velocity_at(self, stamp_ns: int) -> np.ndarray | None:
        """The body-frame twist (6,) expected at ``stamp_ns`` (None before it is known)."""
        if self.velocity is None:
            return None
        dt = (stamp_ns - self.stamp_last) * 1e-9 if self.stamp_last is not None else 0.0
        return self.velocity + self.acceleration * dt

    def since_fix(self, stamp_ns: int) -> float:
        """Seconds from the last fix to ``stamp_ns`` (inf without one)."""
        return (stamp_ns - self.stamp_fix) * 1e-9 if self.stamp_fix is not None else np.inf

    def accept(self, T: np.ndarray, stamp_ns: int, covariance: np.ndarray | None, *,
               update_velocity: bool) -> None:
        """A fix: ``T`` becomes the last pose; the velocity is re-estimated over the window
        (``update_velocity``) or the window restarts at ``T``."""
        # Velocity over a window of consecutive tracked poses, not the last pair: a pair
        # turns a pose error e into a velocity error e/dt, and that error, fed back through
        # the deskew of the next sweep, makes the estimate oscillate and grow.
        if not update_velocity:
            self.history = []
            self.innovations = []
        elif self.velocity is not None and self.T_last is not None:
            P = self.predict(stamp_ns)
            w = log_se3(make_T(T[:3, :3] @ P[:3, :3].T))[3:]
            self.innovations.append((stamp_ns, np.concatenate([T[:3, 3] - P[:3, 3], w])))
        self.history.append((stamp_ns, T))
        self.innovations = [(s, d) for s, d in self.innovations
                            if (stamp_ns - s) * 1e-9 <= self.config.velocity_window_s + 1e-6]
        self.history = [(s, P) for s, P in self.history
                        if (stamp_ns - s) * 1e-9 <= self.config.velocity_window_s + 1e-6]
        self.acceleration = np.zeros(6)
        if len(self.history) >= 2:
            s0, T0 = self.history[0]
            dt = (stamp_ns - s0) * 1e-9
            if dt > 1e-6:
                self.velocity = log_se3(invert_T(T0) @ T) / dt
                if self.config.acceleration and len(self.history) >= 5:
                    v, a, keep = _rates_at_end(self.history, T, stamp_ns)
                    if self.config.planar_rates:
                        # a car on a road accelerates along it and turns about z; a vertical,
                        # roll or pitch "acceleration" over the window is NDT noise
                        keep[2:5] = False
                    self.velocity[keep], self.acceleration[keep] = v[keep], a[keep]
                if self.config.planar_rates:
                    # A car's roll and pitch rates are ~0 over the window; the window's
                    # roll/pitch "rates" are NDT noise, which the prediction (and the deskew)
                    # would otherwise carry into the next frame.
                    self.velocity[3:5] = 0.0
                    self.acceleration[3:5] = 0.0
        self.T_last, self.stamp_last = T, stamp_ns
        self.T_fix, self.stamp_fix = T, stamp_ns
        if covariance is not None:
            self.cov = np.asarray(covariance, float)

    def coast(self, T: np.ndarray, stamp_ns: int) -> None:
        """No fix at ``stamp_ns``: carry the prediction ``T`` and grow the covariance."""
        self.grow_cov(max(0.0, (stamp_ns - self.stamp_last) * 1e-9))
        self.T_last, self.stamp_last = T, stamp_ns

    def grow_cov(self, dt: float) -> None:
        """Add ``dt`` seconds of process noise to the covariance."""
        if not np.isfinite(self.cov).all():
            self.cov = np.diag([0.01] * 3 + [math.radians(0.5) ** 2] * 3)
        q = np.diag([(self.config.process_noise_m_per_s * dt) ** 2] * 3
                    + [math.radians(self.config.process_noise_deg_per_s * dt) ** 2] * 3)
        self.cov = self.cov + q

    def perturb(self, T_delta: np.ndarray) -> None:
        """Move the belief by ``T_delta`` (right-multiplied, lidar frame) as a new fix."""
        if self.T_last is not None:
            self.T_last = self.T_last @ T_delta
            self.T_fix = self.T_last.copy()
            self.stamp_fix = self.stamp_last


def _rates_at_end(history: list[tuple[int, np.ndarray]], T: np.ndarray,
                  stamp_ns: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Body-frame velocity and acceleration at ``stamp_ns`` (pose ``T``): the least-squares
    fit of xi(tau) = c + v tau + a tau^2 / 2 to the window's poses relative to ``T``
    (xi_k = log(T^-1 T_k), tau_k = stamp_k - stamp_ns <= 0), and per axis whether the
    acceleration is evidence (more than 3 standard errors from zero, the errors from the fit's
    own residuals) rather than the scatter of the fixes. The offset c keeps the newest pose's
    own error from entering the rates at full weight (without it the deskew of the next sweep
    and the fit feed each other and oscillate)."""
    T_inv = invert_T(T)
    tau = np.array([(s - stamp_ns) * 1e-9 for s, _ in history])
    xi = np.stack([log_se3(T_inv @ P) for _, P in history])
    A = np.column_stack([np.ones_like(tau), tau, 0.5 * tau * tau])
    coef, *_ = np.linalg.lstsq(A, xi, rcond=None)
    resid = xi - A @ coef
    dof = max(len(tau) - 3, 1)
    se_a = np.sqrt(np.sum(resid * resid, axis=0) / dof * np.linalg.inv(A.T @ A)[2, 2])
    return coef[1], coef[2], np.abs(coef[2]) > 3.0 * se_a
