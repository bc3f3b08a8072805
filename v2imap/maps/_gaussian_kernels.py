"""numba kernels of :mod:`v2imap.maps.voxel_gaussians` (the plain-numpy twin lives there:
``VoxelLevel(..., backend="numpy")``).

The Gaussians of a batch of voxels from their running sums in one pass: covariance, its
eigen-decomposition (cyclic Jacobi rotations on the 3×3 matrix, to round-off of the largest
entries, where LAPACK's ``syevd`` costs microseconds per matrix through ``np.linalg.eigh``),
the regularisation and the inverse; and the surface Gaussians of line voxels from their
support blocks' sums. The same model, step for step, as the twin; the eigenvectors agree with
LAPACK's to round-off, so the Gaussians do too, not to the last bit. :func:`derive_level` runs
the steps of one update in one call (one kernel for a process to load from numba's cache).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from v2imap.maps._kernels import block_sums, flagged_block_ids

# the (a, b) of each column of a voxel's Σ(x - o)(x - o)^T (voxel_gaussians._SXX_PAIRS)
_PAIR_A = np.array([0, 0, 0, 1, 1, 2], dtype=np.int64)
_PAIR_B = np.array([0, 1, 2, 1, 2, 2], dtype=np.int64)
_MAX_SWEEPS = 32


@njit(cache=True, inline="always")
def _negligible(apq, app, aqq):
    """Whether the off-diagonal ``apq`` is round-off next to both diagonal entries (so small
    eigenvalues keep their relative accuracy)."""
    e = 100.0 * abs(apq)
    return abs(app) + e == abs(app) and abs(aqq) + e == abs(aqq)


@njit(cache=True)
def eigh3(S, lam, vec, A):
    """Eigenvalues (ascending, into ``lam`` (3,)) and unit eigenvectors (the columns of
    ``vec`` (3, 3), in the same order) of the symmetric 3×3 ``S`` (read only), by cyclic
    Jacobi rotations until every off-diagonal entry is round-off; ``A`` (3, 3): work space."""
    for k in range(3):
        for j in range(3):
            A[k, j] = S[k, j]
            vec[k, j] = 1.0 if k == j else 0.0
    for _ in range(_MAX_SWEEPS):
        if A[0, 1] == 0.0 and A[0, 2] == 0.0 and A[1, 2] == 0.0:
            break
        for pq in range(3):
            p = 0 if pq < 2 else 1
            q = 1 if pq == 0 else 2
            r = 3 - p - q
            apq, app, aqq = A[p, q], A[p, p], A[q, q]
            if apq == 0.0:
                continue
            if _negligible(apq, app, aqq):
                A[p, q] = A[q, p] = 0.0
                continue
            theta = (aqq - app) / (2.0 * apq)
            t = 1.0 / (abs(theta) + math.sqrt(theta * theta + 1.0))
            if theta < 0.0:
                t = -t
            c = 1.0 / math.sqrt(t * t + 1.0)
            s = t * c
            A[p, p] = app - t * apq
            A[q, q] = aqq + t * apq
            A[p, q] = A[q, p] = 0.0
            arp, arq = A[r, p], A[r, q]
            A[r, p] = A[p, r] = c * arp - s * arq
            A[r, q] = A[q, r] = s * arp + c * arq
            for k in range(3):
                vp, vq = vec[k, p], vec[k, q]
                vec[k, p] = c * vp - s * vq
                vec[k, q] = s * vp + c * vq
    # ascending order: sort the diagonal, carrying the columns
    for j in range(3):
        lam[j] = A[j, j]
    for j in range(1, 3):
        k = j
        while k > 0 and lam[k] < lam[k - 1]:
            lam[k], lam[k - 1] = lam[k - 1], lam[k]
            for i in range(3):
                vec[i, k], vec[i, k - 1] = vec[i, k - 1], vec[i, k]
            k -= 1


@njit(cache=True, inline="always")
def _covariance(n, s, q, norm, mu, S):
    """Mean (relative to the sums' corner) and covariance ``(Σxx^T - n μμ^T) / norm`` of one
    voxel's sums (``voxel_gaussians._covariances``)."""
    for a in range(3):
        mu[a] = s[a] / n
    for c in range(6):
        a, b = _PAIR_A[c], _PAIR_B[c]
        S[a, b] = S[b, a] = (q[c] - n * mu[a] * mu[b]) / norm


@njit(cache=True)
def derive_gaussians(ids, count, sums, sxx, ijk, origin, resolution, min_points, omp,
                     eigenvalue_ratio, line_ratio, viewpoint, sin_edge_on, planar_ratio,
                     means, icov, valid, line, line_mu, line_lam, line_vec, line_cov):
    """The Gaussians of the voxels ``ids`` (distinct) from their sums, into ``means`` (V, 3),
    ``icov`` (V, 6), ``valid`` and ``line`` (V,) in place: the steps of
    ``VoxelLevel._update_gaussians`` (``omp``: ndt_omp's covariance model; ``viewpoint``
    (3,) with ``sin_edge_on`` > 0: the edge-on rule). Returns how many line voxels it found;
    their ids come first in ``ids``' order in the returned array, with their mean (relative
    to the corner), eigenvalues, eigenvectors and covariance in ``line_*`` (capacity len(ids))
    for :func:`line_surfaces`."""
    m = len(ids)
    line_ids = np.empty(m, dtype=np.int64)
    nl = 0
    mu = np.empty(3)
    S = np.empty((3, 3))
    lam = np.empty(3)
    vec = np.empty((3, 3))
    work = np.empty((3, 3))
    lmin = max(min_points, 3)
    for a in range(m):
        i = ids[a]
        valid[i] = 0
        line[i] = 0
        if count[i] < lmin:
            continue
        n = np.float64(count[i])
        _covariance(n, sums[i], sxx[i], n * n / (n - 1.0) if omp else n - 1.0, mu, S)
        eigh3(S, lam, vec, work)
        lmax = lam[2]
        if not (math.isfinite(lmax) and lmax > 0):
            continue
        if omp and (lam[0] < 0 or lam[1] < 0):  # ndt_omp drops (not clamps) such voxels
            continue
        if line_ratio > 0 and lam[1] < line_ratio * lmax:  # a scan-pattern tube
            line[i] = 1
            line_ids[nl] = i
            for k in range(3):
                line_mu[nl, k] = mu[k]
                line_lam[nl, k] = lam[k]
                for j in range(3):
                    line_vec[nl, k, j] = vec[k, j]
                    line_cov[nl, k, j] = S[k, j]
            nl += 1
            continue
        cx = mu[0] + origin[0] + ijk[i, 0] * resolution
        cy = mu[1] + origin[1] + ijk[i, 1] * resolution
        cz = mu[2] + origin[2] + ijk[i, 2] * resolution
        if sin_edge_on > 0 and lam[0] < planar_ratio * lam[1]:  # a beam's scan cone
            sx, sy, sz = cx - viewpoint[0], cy - viewpoint[1], cz - viewpoint[2]
            sn = max(math.sqrt(sx * sx + sy * sy + sz * sz), 1e-12)
            if abs(vec[0, 0] * sx + vec[1, 0] * sy + vec[2, 0] * sz) / sn < sin_edge_on:
                continue
        floor = eigenvalue_ratio * lmax
        w0, w1, w2 = 1.0 / max(lam[0], floor), 1.0 / max(lam[1], floor), 1.0 / lmax
        for c in range(6):
            p, q = _PAIR_A[c], _PAIR_B[c]
            icov[i, c] = (vec[p, 0] * w0 * vec[q, 0] + vec[p, 1] * w1 * vec[q, 1]
                          + vec[p, 2] * w2 * vec[q, 2])
        means[i, 0], means[i, 1], means[i, 2] = cx, cy, cz
        valid[i] = 1
    return line_ids[:nl]


@njit(cache=True)
def line_surfaces(ids, N, Sw, Q, line_mu, line_lam, line_vec, line_cov, ijk, origin, resolution,
                  eigenvalue_ratio, line_ratio, planar_ratio, sin_in_plane, viewpoint,
                  sin_edge_on, means, icov, valid):
    """Surface Gaussians of the line voxels ``ids`` whose support block (sums ``N``, ``Sw``,
    ``Q`` relative to each voxel's corner) is a plane (``VoxelLevel._line_surfaces``), from
    :func:`derive_gaussians`' ``line_*`` of each; into ``means``, ``icov``, ``valid`` in place."""
    mu = np.empty(3)
    B = np.empty((3, 3))
    lamN = np.empty(3)
    vecN = np.empty((3, 3))
    work = np.empty((3, 3))
    for a in range(len(ids)):
        i = ids[a]
        _covariance(N[a], Sw[a], Q[a], N[a] - 1.0, mu, B)
        eigh3(B, lamN, vecN, work)
        nx, ny, nz = vecN[0, 0], vecN[1, 0], vecN[2, 0]
        ax, ay, az = line_vec[a, 0, 2], line_vec[a, 1, 2], line_vec[a, 2, 2]
        dot = ax * nx + ay * ny + az * nz
        if not (lamN[0] < planar_ratio * lamN[1] and lamN[1] >= line_ratio * lamN[2]
                and abs(dot) < sin_in_plane):
            continue
        cx = line_mu[a, 0] + origin[0] + ijk[i, 0] * resolution
        cy = line_mu[a, 1] + origin[1] + ijk[i, 1] * resolution
        cz = line_mu[a, 2] + origin[2] + ijk[i, 2] * resolution
        if sin_edge_on > 0:  # the block's plane seen edge-on
            sx, sy, sz = cx - viewpoint[0], cy - viewpoint[1], cz - viewpoint[2]
            sn = max(math.sqrt(sx * sx + sy * sy + sz * sz), 1e-12)
            if abs(nx * sx + ny * sy + nz * sz) / sn < sin_edge_on:
                continue
        spread = line_lam[a, 2]
        ax, ay, az = ax - dot * nx, ay - dot * ny, az - dot * nz
        an = math.sqrt(ax * ax + ay * ay + az * az)
        ax, ay, az = ax / an, ay / an, az / an
        bx, by, bz = ny * az - nz * ay, nz * ax - nx * az, nx * ay - ny * ax  # across
        C = line_cov[a]
        thick = 0.0
        for p in range(3):
            for q in range(3):
                thick += vecN[p, 0] * C[p, q] * vecN[q, 0]
        thick = max(thick, eigenvalue_ratio * spread)
        w_along, w_across, w_normal = 1.0 / spread, eigenvalue_ratio / spread, 1.0 / thick
        al, ac, no = (ax, ay, az), (bx, by, bz), (nx, ny, nz)
        for c in range(6):
            p, q = _PAIR_A[c], _PAIR_B[c]
            icov[i, c] = (al[p] * al[q] * w_along + ac[p] * ac[q] * w_across
                          + no[p] * no[q] * w_normal)
        means[i, 0], means[i, 1], means[i, 2] = cx, cy, cz
        valid[i] = 1


@njit(cache=True)
def derive_level(ids, count, sums, sxx, ijk, origin, resolution, min_points, omp,
                 eigenvalue_ratio, line_ratio, line_support, viewpoint, sin_edge_on,
                 planar_ratio, sin_in_plane, table_keys, table_vals, means, icov, valid, line):
    """``VoxelLevel._update_gaussians`` by the kernels, in one call: with the line rule and
    line support, ``ids`` (distinct) joined by the line voxels of the blocks around them
    (``_kernels.flagged_block_ids``; the union in ascending order, as ``np.unique``'s), then
    :func:`derive_gaussians` and, for the line voxels it found, their blocks' sums
    (``_kernels.block_sums``) and :func:`line_surfaces`."""
    if line_ratio > 0 and line_support > 0:
        qijk = np.empty((len(ids), 3), dtype=np.int64)
        for a in range(len(ids)):
            for k in range(3):
                qijk[a, k] = ijk[ids[a], k]
        around = flagged_block_ids(qijk, table_keys, table_vals, line_support, line)
        mark = np.zeros(ijk.shape[0], dtype=np.uint8)
        for a in range(len(ids)):
            mark[ids[a]] = 1
        for a in range(len(around)):
            mark[around[a]] = 1
        ids = np.empty(int(mark.sum()), dtype=np.int64)
        c = 0
        for v in range(len(mark)):
            if mark[v] != 0:
                ids[c] = v
                c += 1
    m = len(ids)
    line_mu, line_lam = np.empty((m, 3)), np.empty((m, 3))
    line_vec, line_cov = np.empty((m, 3, 3)), np.empty((m, 3, 3))
    line_ids = derive_gaussians(ids, count, sums, sxx, ijk, origin, resolution, min_points, omp,
                                eigenvalue_ratio, line_ratio, viewpoint, sin_edge_on,
                                planar_ratio, means, icov, valid, line, line_mu, line_lam,
                                line_vec, line_cov)
    nl = len(line_ids)
    if line_support <= 0 or nl == 0:
        return
    qijk = np.empty((nl, 3), dtype=np.int64)
    for a in range(nl):
        for k in range(3):
            qijk[a, k] = ijk[line_ids[a], k]
    N, Sw, Q = block_sums(qijk, table_keys, table_vals, line_support, ijk, count, sums, sxx,
                          resolution)
    line_surfaces(line_ids, N, Sw, Q, line_mu[:nl], line_lam[:nl], line_vec[:nl], line_cov[:nl],
                  ijk, origin, resolution, eigenvalue_ratio, line_ratio, planar_ratio,
                  sin_in_plane, viewpoint, sin_edge_on, means, icov, valid)
