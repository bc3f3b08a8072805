"""exp_se3 / log_se3 are scipy's rotation-vector conversions computed on Python floats."""

import math

import numpy as np
from scipy.spatial.transform import Rotation

from v2imap.core.geometry import exp_se3, log_se3, make_T


def _scipy_exp(xi: np.ndarray) -> np.ndarray:
    return make_T(Rotation.from_rotvec(xi[3:6]).as_matrix(), xi[:3])


def _scipy_log(T: np.ndarray) -> np.ndarray:
    return np.concatenate([T[:3, 3], Rotation.from_matrix(T[:3, :3]).as_rotvec()])


def test_exp_and_log_equal_scipys():
    rng = np.random.default_rng(5)
    for scale in (0.0, 1e-6, 1e-3, 0.05, 1.0, 3.0):
        for _ in range(40):
            xi = np.concatenate([rng.normal(size=3), rng.normal(size=3) * scale])
            T = _scipy_exp(xi) @ _scipy_exp(np.concatenate([rng.normal(size=3), rng.normal(size=3) * scale]))
            np.testing.assert_allclose(log_se3(T), _scipy_log(T), rtol=0, atol=1e-13)
            np.testing.assert_allclose(exp_se3(xi), _scipy_exp(xi), rtol=0, atol=1e-13)
            np.testing.assert_allclose(exp_se3(log_se3(T)), T, rtol=0, atol=1e-12)
    # the half-turn branch of the quaternion (w = 0)
    T = _scipy_exp(np.array([1.0, 2.0, 3.0, 0.0, 0.0, math.pi]))
    assert abs(abs(log_se3(T)[5]) - math.pi) < 1e-12
