"""The NDT score and its optimisation at one level: evaluators over the numba kernels, Newton
steps with a trust region and an Armijo line search, degenerate-direction handling.

Used by :func:`v2imap.maps.ndt.ndt_align`; the pose perturbation is the one its docstring
defines, ``δ = (τ, ω)`` with ``T = [Exp(ω) R, t + τ]``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numba
import numpy as np

from v2imap.maps.voxel_gaussians import VoxelLevel

if TYPE_CHECKING:
    from v2imap.maps.ndt import NdtConfig

__all__ = ["gauss_constants"]

# a kernel call runs on at most one thread per this many chunks of source points (a parallel
# region costs about as much CPU time to start per thread as a few chunks take)
CHUNKS_PER_THREAD = 8


def gauss_constants(resolution: float, outlier_ratio: float = 0.55) -> tuple[float, float]:
    """PCL's outlier-mixture constants (d1 < 0, d2 > 0) for one resolution (thesis eq. 6.8)."""
    c1 = 10.0 * (1.0 - outlier_ratio)
    c2 = outlier_ratio / resolution ** 3
    d3 = -math.log(c2) if c2 > 0 else 0.0
    if c2 > 0:
        d1 = -math.log(c1 + c2) - d3
        d2 = -2.0 * math.log((-math.log(c1 * math.exp(-0.5) + c2) - d3) / d1)
    else:  # no outliers: the plain Gaussian, d1 = -1, d2 = 1
        d1, d2 = -1.0, 1.0
    return d1, d2


def _exp_so3(w: np.ndarray) -> np.ndarray:
    a = math.sqrt(float(w @ w))
    K = np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])
    if a < 1e-12:
        return np.eye(3) + K
    return np.eye(3) + (math.sin(a) / a) * K + ((1.0 - math.cos(a)) / (a * a)) * (K @ K)


def _apply(T: np.ndarray, delta: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = _exp_so3(delta[3:]) @ T[:3, :3]
    out[:3, 3] = T[:3, 3] + delta[:3]
    return out


class _Evaluator:
    """Score evaluations of one source cloud against one level, or against the overlapping
    grids of one level (their mean score; counts and metrics are the first grid's, the map's
    own), through the numba kernels."""

    def __init__(self, src: np.ndarray, level: VoxelLevel | Sequence[VoxelLevel], search: str,
                 outlier_ratio: float):
        from v2imap.maps import _score_kernels as K

        levels = [level] if isinstance(level, VoxelLevel) else list(level)
        self.K = K
        self.src = src
        self.grids = len(levels)
        self.grid_args = _grid_arrays(levels, search)
        self.res = levels[0].resolution
        self.radius = self.res if search == "RADIUS" else 0.0
        self.d1, self.d2 = gauss_constants(self.res, outlier_ratio)
        chunks = -(-len(src) // K.CHUNK)
        self.max_threads = max(1, chunks // CHUNKS_PER_THREAD)

    def _run(self, kernel, T: np.ndarray):
        R = np.ascontiguousarray(T[:3, :3])
        t = np.ascontiguousarray(T[:3, 3])
        args = (self.src, R, t, self.res, self.radius, *self.grid_args, self.d1, self.d2)
        if self.max_threads >= numba.config.NUMBA_NUM_THREADS:
            return kernel(*args)
        # a thread costs more to wake than a few chunks take: small clouds run on fewer
        # threads (the sums are the same for any number, see _score_kernels)
        n = numba.get_num_threads()
        if n <= self.max_threads:
            return kernel(*args)
        numba.set_num_threads(self.max_threads)
        try:
            return kernel(*args)
        finally:
            numba.set_num_threads(n)

    def derivatives(self, T: np.ndarray):
        """(score, gradient (6), Hessian (6, 6), points with a neighbour) at pose ``T``."""
        score, g, H, nb = self._run(self.K.score_derivatives, T)
        if self.grids > 1:
            k = float(self.grids)
            return score / k, g / k, H / k, nb
        return score, g, H, nb

    def metrics(self, T: np.ndarray):
        """The first grid's ``score_metrics`` at pose ``T``."""
        return self._run(self.K.score_metrics, T)

    def score(self, T: np.ndarray) -> float:
        """The (mean) score at pose ``T``."""
        if self.grids > 1:
            return float(self.derivatives(T)[0])
        return float(self.metrics(T)[0])


def _grid_arrays(levels: list[VoxelLevel], search: str) -> tuple:
    """The score kernels' grid arguments of these levels (``_reference.grid_arrays``'
    layout), kept and updated as the levels change (``_target_lists``)."""
    from v2imap.maps._target_lists import grid_lists_arrays

    return grid_lists_arrays(levels, search)


def _newton_direction(g: np.ndarray, H: np.ndarray):
    """Step for minimising f = -score: solve (-H) Δ = g with eigenvalues made positive.

    Returns (Δ, smallest eigenvalue of -H relative to its largest)."""
    Hf = -H
    Hf = 0.5 * (Hf + Hf.T)
    lam, V = np.linalg.eigh(Hf)
    top = max(float(np.max(np.abs(lam))), 1e-300)
    # indefinite or singular directions: use |λ| with a floor (a descent direction always)
    lam_mod = np.maximum(np.abs(lam), 1e-9 * top)
    step = V @ ((V.T @ g) / lam_mod)
    return step, float(lam[0] / top)


def _remap_degenerate(step: np.ndarray, g: np.ndarray, H: np.ndarray, ratio: float) -> np.ndarray:
    """Remove from a Newton step its part along translation directions whose information ratio
    (Schur complement, see ``_degeneracy``) is below ``ratio`` (solution remapping, Zhang,
    Kaess & Singh 2016): along them the score is flat up to voxel-boundary noise, so Newton
    would wander instead of converging."""
    Hf = -0.5 * (H + H.T)
    A, B, C = Hf[:3, :3], Hf[:3, 3:], Hf[3:, 3:]
    try:
        Cinv_Bt = np.linalg.solve(C, B.T)
    except np.linalg.LinAlgError:
        return step
    lt, Vt = np.linalg.eigh(0.5 * ((A - B @ Cinv_Bt) + (A - B @ Cinv_Bt).T))
    if lt[2] <= 0 or lt[0] <= 0:
        return step
    for i in range(3):
        if lt[i] / lt[2] >= ratio:
            break
        d = np.concatenate([Vt[:, i], -Cinv_Bt @ Vt[:, i]])
        dHd = float(d @ Hf @ d)
        if dHd > 0:
            step = step - d * (float(d @ Hf @ step) / dHd)
    return step


def _optimise_level(ev: _Evaluator, T: np.ndarray, opts: NdtConfig, eps_t: float, eps_r: float,
                    max_step: float, remap: bool = False):
    """Newton iterations at one level.

    Returns (T, iterations, step_converged, failure, H) with H the score Hessian at the last
    iterate (for a converged run: before the final sub-tolerance step, i.e. within the
    epsilons of T; re-evaluating it there would change nothing but the time)."""
    from v2imap.maps._step_kernels import apply_delta, newton_direction

    score, g, H, nb = ev.derivatives(T)
    if nb == 0:
        return T, 0, False, "no source point lies near a map voxel", H
    its = 0
    stalls = 0
    failure = ""
    ratio = opts.degeneracy_ratio if remap else 0.0
    while its < opts.max_iterations:
        # _newton_direction, then _remap_degenerate where -H is positive definite
        step, lam_rel, nt, nr = newton_direction(g, H, ratio)
        if nt < eps_t and nr < eps_r and lam_rel > -1e-3:
            # the remaining Newton step is below the tolerances: take it and stop
            T = apply_delta(T, step)
            its += 1
            return T, its, True, "", H
        scale = min(1.0, max_step / max(nt, 1e-300), opts.max_rotation_step / max(nr, 1e-300))
        step = step * scale
        f0 = -score
        slope = float(-g @ step)  # directional derivative of f; < 0 for a descent direction
        its += 1
        T_try = apply_delta(T, step)
        s_try, g_try, H_try, nb_try = ev.derivatives(T_try)
        # Small steps are taken as Newton proposes them: near the optimum Newton converges
        # quadratically, while the score's small jumps (points changing voxels) would make a
        # line search cut the step to nothing and stall short of the optimum.
        small = (nt * scale <= opts.full_step_below * ev.res
                 and nr * scale <= opts.full_rotation_step_below)
        if not opts.line_search or small or -s_try <= f0 + 1e-4 * slope:
            T, score, g, H = T_try, s_try, g_try, H_try
            stalls = 0
            continue
        alpha = 1.0
        f_try = -s_try
        accepted = False
        for _ in range(opts.max_line_search_trials):
            denom = 2.0 * (f_try - f0 - slope * alpha)
            a_new = -slope * alpha * alpha / denom if denom > 0 else 0.5 * alpha
            alpha = min(max(a_new, 0.1 * alpha), 0.5 * alpha)
            T_try = apply_delta(T, alpha * step)
            f_try = -ev.score(T_try)
            if f_try <= f0 + 1e-4 * alpha * slope:
                accepted = True
                break
        if not accepted:
            failure = (f"the line search found no better pose along the Newton step "
                       f"({nt:.3g} m, {math.degrees(nr):.3g} deg)")
            return T, its, False, failure, H
        # a move below the tolerances while Newton asks for more: the score is not smooth here
        # (points changing voxels); a few of these in a row and more iterations cannot help
        stalls = stalls + 1 if alpha * nt < eps_t and alpha * nr < eps_r else 0
        T = T_try
        score, g, H, nb = ev.derivatives(T)
        if stalls >= 3:
            failure = (f"stalled: the line search keeps cutting the Newton step "
                       f"({nt:.3g} m, {math.degrees(nr):.3g} deg) to nothing; the score is not "
                       f"smooth here (a degenerate scene or points on voxel boundaries)")
            return T, its, False, failure, H
    return T, its, False, failure, H


def _degeneracy(Hf: np.ndarray) -> tuple[float, float, np.ndarray]:
    """Translation and rotation information ratios (Schur complements of -hessian) and the
    least-constrained direction: a translation eigenvector with the rotation that best
    compensates it, as a unit (τ, ω) 6-vector with its largest component positive."""
    A, B, C = Hf[:3, :3], Hf[:3, 3:], Hf[3:, 3:]
    try:
        St = A - B @ np.linalg.solve(C, B.T)
        Sr = C - B.T @ np.linalg.solve(A, B)
    except np.linalg.LinAlgError:
        return 0.0, 0.0, np.zeros(6)
    lt, Vt = np.linalg.eigh(0.5 * (St + St.T))
    lr = np.linalg.eigvalsh(0.5 * (Sr + Sr.T))
    ratio_t = float(max(lt[0], 0.0) / lt[2]) if lt[2] > 0 else 0.0
    ratio_r = float(max(lr[0], 0.0) / lr[2]) if lr[2] > 0 else 0.0
    v = Vt[:, 0]
    direction = np.concatenate([v, -np.linalg.solve(C, B.T @ v)])
    direction /= max(float(np.linalg.norm(direction)), 1e-300)
    if direction[int(np.argmax(np.abs(direction)))] < 0:
        direction = -direction
    return ratio_t, ratio_r, direction


def _subsample(src: np.ndarray, max_points: int) -> np.ndarray:
    if max_points <= 0 or len(src) <= max_points:
        return src
    stride = int(math.ceil(len(src) / max_points))
    return np.ascontiguousarray(src[::stride])


class _Threads:
    def __init__(self, n: int | None):
        self.n = n
        self.old = None

    def __enter__(self):
        if self.n is not None:
            import numba

            self.old = numba.get_num_threads()
            numba.set_num_threads(max(1, min(int(self.n), numba.config.NUMBA_NUM_THREADS)))
        return self

    def __exit__(self, *exc):
        if self.old is not None:
            import numba

            numba.set_num_threads(self.old)

