"""numba kernels of the NDT optimiser's small steps: the Newton step (with the degenerate
directions remapped), the pose update and the Laplace covariance with the degeneracy figures
(:func:`newton_direction`, :func:`apply_delta`, :func:`information`), all three through one
compiled kernel, :func:`step_kernel`.

Private: :mod:`v2imap.maps._ndt_solver` calls them; their twins are its numpy functions
(``_newton_direction``, ``_remap_degenerate``, ``_apply``) and
``_reference.information_ref``, which the tests compare them against.

The matrices are 6x6 and 3x3, so the linear algebra is written out in loops: a cyclic Jacobi
eigen-decomposition (``_eigh``, eigenvalues ascending as ``np.linalg.eigh``'s) and Gaussian
elimination with partial pivoting (``_solve``, singular only at an exactly zero pivot, as
LAPACK's). Compiled code that calls no LAPACK or BLAS routine and raises nothing is a small
fraction of the size, and a process loads each kernel from numba's cache in proportion to
its size, plus a fixed cost per kernel (the first call of a ``v2imap register`` process pays
for those loads): one kernel holding the three steps loads their shared code once.
"""

from __future__ import annotations

import numpy as np
from numba import njit

# ``error_model="numpy"``: a division by zero gives inf / nan instead of a raise (every
# divisor here is guarded), so the kernels carry no exception paths
_OPTS = {"cache": True, "error_model": "numpy"}


@njit(**_OPTS)
def _eigh(a, w, v):
    """Eigenvalues ``w`` (n,) ascending and eigenvectors, the columns of ``v`` (n, n), of the
    symmetric ``a`` (n, n; overwritten), by cyclic Jacobi rotations."""
    n = a.shape[0]
    b = np.empty(n)
    z = np.zeros(n)
    for i in range(n):
        for j in range(n):
            v[i, j] = 0.0
        v[i, i] = 1.0
        w[i] = a[i, i]
        b[i] = a[i, i]
    for sweep in range(50):
        off = 0.0
        for p in range(n - 1):
            for q in range(p + 1, n):
                off += abs(a[p, q])
        if off == 0.0 or not off == off:  # diagonal (or nan: nothing to converge to)
            break
        thresh = 0.2 * off / (n * n) if sweep < 3 else 0.0
        for p in range(n - 1):
            for q in range(p + 1, n):
                apq = a[p, q]
                g = 100.0 * abs(apq)
                if sweep > 3 and abs(w[p]) + g == abs(w[p]) and abs(w[q]) + g == abs(w[q]):
                    a[p, q] = 0.0
                elif abs(apq) > thresh:
                    h = w[q] - w[p]
                    if abs(h) + g == abs(h):
                        t = apq / h
                    else:
                        theta = 0.5 * h / apq
                        t = 1.0 / (abs(theta) + np.sqrt(1.0 + theta * theta))
                        if theta < 0.0:
                            t = -t
                    c = 1.0 / np.sqrt(1.0 + t * t)
                    s = t * c
                    tau = s / (1.0 + c)
                    h = t * apq
                    z[p] -= h
                    z[q] += h
                    w[p] -= h
                    w[q] += h
                    a[p, q] = 0.0
                    # the rotation on the upper triangle (rows/columns p and q) and on v
                    for j in range(n):
                        if j == p or j == q:
                            continue
                        x = a[min(j, p), max(j, p)]
                        y = a[min(j, q), max(j, q)]
                        a[min(j, p), max(j, p)] = x - s * (y + x * tau)
                        a[min(j, q), max(j, q)] = y + s * (x - y * tau)
                    for j in range(n):
                        x = v[j, p]
                        y = v[j, q]
                        v[j, p] = x - s * (y + x * tau)
                        v[j, q] = y + s * (x - y * tau)
        for p in range(n):
            b[p] += z[p]
            w[p] = b[p]
            z[p] = 0.0
    for i in range(n - 1):  # ascending, eigenvectors with their eigenvalues
        k = i
        for j in range(i + 1, n):
            if w[j] < w[k]:
                k = j
        if k != i:
            w[i], w[k] = w[k], w[i]
            for j in range(n):
                v[j, i], v[j, k] = v[j, k], v[j, i]


@njit(**_OPTS)
def _solve(a, b, x):
    """``x = a⁻¹ b`` for ``a`` (n, n) and ``b``, ``x`` (n, m) by Gaussian elimination with
    partial pivoting (``a``, ``b`` are kept); False (``x`` meaningless) for a singular ``a``."""
    n = a.shape[0]
    m = b.shape[1]
    lu = a.copy()
    for i in range(n):
        for c in range(m):
            x[i, c] = b[i, c]
    for k in range(n):
        piv = k
        for i in range(k + 1, n):
            if abs(lu[i, k]) > abs(lu[piv, k]):
                piv = i
        if lu[piv, k] == 0.0:
            return False
        if piv != k:
            for j in range(n):
                lu[k, j], lu[piv, j] = lu[piv, j], lu[k, j]
            for c in range(m):
                x[k, c], x[piv, c] = x[piv, c], x[k, c]
        for i in range(k + 1, n):
            f = lu[i, k] / lu[k, k]
            for j in range(k + 1, n):
                lu[i, j] -= f * lu[k, j]
            for c in range(m):
                x[i, c] -= f * x[k, c]
    for k in range(n - 1, -1, -1):
        for c in range(m):
            acc = x[k, c]
            for j in range(k + 1, n):
                acc -= lu[k, j] * x[j, c]
            x[k, c] = acc / lu[k, k]
    return True


@njit(**_OPTS)
def _schur(hf, first, x):
    """The Schur complement of -H's block ``first`` (0: translation, 3: rotation) with
    ``x`` = (that block's complement)⁻¹ (cross block)ᵀ, symmetrised: with ``first`` 0,
    ``A - B C⁻¹ Bᵀ`` and ``x = C⁻¹ Bᵀ``; False when the other block is singular."""
    other = 3 - first
    blk = np.empty((3, 3))
    cross_t = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            blk[i, j] = hf[other + i, other + j]
            cross_t[i, j] = hf[other + i, first + j]
    if not _solve(blk, cross_t, x):
        return blk, False
    s = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            acc = 0.0
            for k in range(3):
                acc += hf[first + i, other + k] * x[k, j]
            s[i, j] = hf[first + i, first + j] - acc
    for i in range(3):
        for j in range(3):
            blk[i, j] = 0.5 * (s[i, j] + s[j, i])
    return blk, True


@njit(**_OPTS)
def _remap(step, hf, ratio):
    """``_ndt_solver._remap_degenerate`` of a step, given -H symmetrised (``hf``)."""
    x = np.empty((3, 3))
    st, ok = _schur(hf, 0, x)
    if not ok:
        return step
    lt = np.empty(3)
    vt = np.empty((3, 3))
    _eigh(st, lt, vt)
    if lt[2] <= 0 or lt[0] <= 0:
        return step
    out = step.copy()
    d = np.empty(6)
    hd = np.empty(6)
    for i in range(3):
        if lt[i] / lt[2] >= ratio:
            break
        for a in range(3):
            d[a] = vt[a, i]
            acc = 0.0
            for k in range(3):
                acc += x[a, k] * vt[k, i]
            d[3 + a] = -acc
        dhd = 0.0
        for a in range(6):
            acc = 0.0
            for k in range(6):
                acc += hf[a, k] * d[k]
            hd[a] = acc
            dhd += d[a] * acc
        if dhd > 0:
            proj = 0.0
            for a in range(6):
                proj += hd[a] * out[a]
            f = proj / dhd
            for a in range(6):
                out[a] = out[a] - d[a] * f
    return out


@njit(**_OPTS)
def _neg_sym(H):
    """-(H + Hᵀ)/2 of a (6, 6) Hessian."""
    hf = np.empty((6, 6))
    for i in range(6):
        for j in range(6):
            hf[i, j] = -0.5 * (H[i, j] + H[j, i])
    return hf


@njit(**_OPTS)
def _newton_direction(g, H, remap_ratio):
    """The step of :func:`newton_direction`."""
    hf = _neg_sym(H)
    lam = np.empty(6)
    V = np.empty((6, 6))
    _eigh(hf.copy(), lam, V)
    top = 1e-300
    for i in range(6):
        top = max(top, abs(lam[i]))
    # indefinite or singular directions: |λ| with a floor (a descent direction always)
    proj = np.empty(6)
    for i in range(6):
        acc = 0.0
        for k in range(6):
            acc += V[k, i] * g[k]
        proj[i] = acc / max(abs(lam[i]), 1e-9 * top)
    step = np.empty(6)
    for j in range(6):
        acc = 0.0
        for i in range(6):
            acc += V[j, i] * proj[i]
        step[j] = acc
    lam_rel = lam[0] / top
    if remap_ratio > 0 and lam_rel > 0:
        step = _remap(step, hf, remap_ratio)
    nt = np.sqrt(step[0] * step[0] + step[1] * step[1] + step[2] * step[2])
    nr = np.sqrt(step[3] * step[3] + step[4] * step[4] + step[5] * step[5])
    return step, lam_rel, nt, nr


@njit(**_OPTS)
def _apply_delta(T, delta):
    """The pose of :func:`apply_delta`."""
    w0, w1, w2 = delta[3], delta[4], delta[5]
    a = np.sqrt(w0 * w0 + w1 * w1 + w2 * w2)
    K = np.empty((3, 3))
    K[0, 0], K[0, 1], K[0, 2] = 0.0, -w2, w1
    K[1, 0], K[1, 1], K[1, 2] = w2, 0.0, -w0
    K[2, 0], K[2, 1], K[2, 2] = -w1, w0, 0.0
    c1, c2 = 1.0, 0.0
    if a >= 1e-12:
        c1 = np.sin(a) / a
        c2 = (1.0 - np.cos(a)) / (a * a)
    E = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            kk = 0.0
            for k in range(3):
                kk += K[i, k] * K[k, j]
            E[i, j] = (1.0 if i == j else 0.0) + c1 * K[i, j] + c2 * kk
    out = np.zeros((4, 4))
    for i in range(3):
        for j in range(3):
            acc = 0.0
            for k in range(3):
                acc += E[i, k] * T[k, j]
            out[i, j] = acc
        out[i, 3] = T[i, 3] + delta[i]
    out[3, 3] = 1.0
    return out


@njit(**_OPTS)
def _information(H):
    """The figures of :func:`information`."""
    hf = _neg_sym(H)
    lam = np.empty(6)
    V = np.empty((6, 6))
    _eigh(hf.copy(), lam, V)
    if not lam[5] > 0:
        return np.full((6, 6), np.nan), 0.0, 0.0, np.zeros(6), False
    top = 1e-300
    for i in range(6):
        top = max(top, abs(lam[i]))
    inv = np.empty(6)
    for k in range(6):
        inv[k] = 1.0 / max(lam[k], 1e-9 * top)
    cov = np.empty((6, 6))
    for i in range(6):
        for j in range(6):
            acc = 0.0
            for k in range(6):
                acc += V[i, k] * inv[k] * V[j, k]
            cov[i, j] = acc
    x_t = np.empty((3, 3))
    x_r = np.empty((3, 3))
    st, ok_t = _schur(hf, 0, x_t)
    sr, ok_r = _schur(hf, 3, x_r)
    if not (ok_t and ok_r):
        return cov, 0.0, 0.0, np.zeros(6), True
    lt = np.empty(3)
    vt = np.empty((3, 3))
    lr = np.empty(3)
    _eigh(st, lt, vt)
    _eigh(sr, lr, np.empty((3, 3)))
    ratio_t = max(lt[0], 0.0) / lt[2] if lt[2] > 0 else 0.0
    ratio_r = max(lr[0], 0.0) / lr[2] if lr[2] > 0 else 0.0
    direction = np.empty(6)
    for a in range(3):
        direction[a] = vt[a, 0]
        acc = 0.0
        for k in range(3):
            acc += x_t[a, k] * vt[k, 0]
        direction[3 + a] = -acc
    norm = 0.0
    big = 0
    for a in range(6):
        norm += direction[a] * direction[a]
        if abs(direction[a]) > abs(direction[big]):
            big = a
    norm = max(np.sqrt(norm), 1e-300)
    sign = -1.0 if direction[big] < 0 else 1.0
    for a in range(6):
        direction[a] = sign * direction[a] / norm
    return cov, ratio_t, ratio_r, direction, True


@njit(**_OPTS)
def step_kernel(op, T, v, H, ratio):
    """The step ``op`` in one compiled kernel: 0 = the Newton step of gradient ``v`` and
    Hessian ``H`` (remap ratio ``ratio``), 1 = ``T`` moved by ``v``, 2 = ``H``'s information.
    Returns (matrix, vector, a, b, c, ok): (empty, step, lam_rel, |τ|, |ω|, True),
    (pose, empty, 0, 0, 0, True) or (covariance, direction, ratio_t, ratio_r, 0, ok)."""
    if op == 0:
        step, lam_rel, nt, nr = _newton_direction(v, H, ratio)
        return np.empty((0, 0)), step, lam_rel, nt, nr, True
    if op == 1:
        return _apply_delta(T, v), np.empty(0), 0.0, 0.0, 0.0, True
    cov, ratio_t, ratio_r, direction, ok = _information(H)
    return cov, direction, ratio_t, ratio_r, 0.0, ok


_NO_POSE = np.zeros((4, 4))
_NO_VECTOR = np.zeros(6)
_NO_MATRIX = np.zeros((6, 6))


def newton_direction(g: np.ndarray, H: np.ndarray, remap_ratio: float):
    """The Newton step of the optimiser, ``_ndt_solver._newton_direction`` then (for
    ``remap_ratio`` > 0 and a positive definite -H) ``_ndt_solver._remap_degenerate``, in
    one call: (step (6,), smallest eigenvalue of -H relative to its largest, |step τ| (m),
    |step ω| (rad))."""
    _, step, lam_rel, nt, nr, _ = step_kernel(0, _NO_POSE, g, H, float(remap_ratio))
    return step, lam_rel, nt, nr


def apply_delta(T: np.ndarray, delta: np.ndarray) -> np.ndarray:
    """``[Exp(ω) R, t + τ]`` of pose ``T`` (4, 4) and ``delta = (τ, ω)``
    (``_ndt_solver._apply``)."""
    return step_kernel(1, T, delta, _NO_MATRIX, 0.0)[0]


def information(H: np.ndarray):
    """The Laplace covariance and the degeneracy figures of a score Hessian ``H`` (6, 6):
    ``ndt._information`` with ``_ndt_solver._degeneracy`` in one call.

    Returns (covariance (6, 6), translation information ratio, rotation information ratio,
    least-constrained direction (6,), whether -H has a positive eigenvalue at all; without
    one the rest is meaningless)."""
    cov, direction, ratio_t, ratio_r, _, ok = step_kernel(2, _NO_POSE, _NO_VECTOR, H, 0.0)
    return cov, ratio_t, ratio_r, direction, ok
