"""Plain-numpy twin of :mod:`v2imap.maps._kernels` and :mod:`v2imap.maps._score_kernels` (same
math, vectorised, no numba).

Slow but obviously written; the tests check the kernels against it. Voxel lookup here uses a
sorted key array and ``searchsorted`` instead of the kernels' hash table.
"""

from __future__ import annotations

import numpy as np

from v2imap.maps._kernels import _BIAS, _MAX_EXPONENT, FIT_LIKELIHOOD

__all__ = ["block_ids_ref", "grid_arrays", "score_derivatives_ref", "score_metrics_ref", "information_ref"]


def block_ids_ref(qijk, ijk, support):
    """:func:`~v2imap.maps._kernels.block_ids` from the voxel indices ``ijk`` (N,3) directly."""
    index = {tuple(v): i for i, v in enumerate(np.asarray(ijk).tolist())}
    offsets = [(dx, dy, dz) for dx in range(-support, support + 1)
               for dy in range(-support, support + 1) for dz in range(-support, support + 1)]
    return np.array([[index.get((x + dx, y + dy, z + dz), -1) for dx, dy, dz in offsets]
                     for x, y, z in np.asarray(qijk).tolist()], dtype=np.int64).reshape(-1, len(offsets))


def _neighbours(src, R, t, level, offsets, radius):
    """Per (point, neighbour) arrays: z (N,3), q (N,K,3), C (N,K,3,3), ok (N,K)."""
    z = src @ R.T
    y = z + t
    base = np.floor((y - level.origin) / level.resolution).astype(np.int64)
    nv = level.n_voxels
    vijk = level.ijk[:nv]
    vkeys = ((vijk[:, 0] + _BIAS) << 42) | ((vijk[:, 1] + _BIAS) << 21) | (vijk[:, 2] + _BIAS)
    order = np.argsort(vkeys)
    skeys = vkeys[order]
    cells = base[:, None, :] + offsets[None, :, :]
    inside = np.all((cells >= -_BIAS) & (cells < _BIAS), axis=2)
    cells = np.where(inside[..., None], cells, 0)
    keys = ((cells[..., 0] + _BIAS) << 42) | ((cells[..., 1] + _BIAS) << 21) | (cells[..., 2] + _BIAS)
    pos = np.clip(np.searchsorted(skeys, keys), 0, max(len(skeys) - 1, 0))
    found = inside & (skeys[pos] == keys) if len(skeys) else np.zeros(keys.shape, bool)
    vid = np.where(found, order[pos] if len(skeys) else 0, 0)
    ok = found & (level.valid[vid] == 1)
    q = y[:, None, :] - level.means[vid]
    if radius > 0:
        ok &= np.einsum("nki,nki->nk", q, q) <= radius * radius
    ic = level.icov[vid]
    C = np.empty(ic.shape[:2] + (3, 3))
    for c, (a, b) in enumerate(((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))):
        C[..., a, b] = C[..., b, a] = ic[..., c]
    return z, q, C, ok


def _skew(v):
    S = np.zeros(v.shape[:-1] + (3, 3))
    S[..., 0, 1], S[..., 0, 2] = -v[..., 2], v[..., 1]
    S[..., 1, 0], S[..., 1, 2] = v[..., 2], -v[..., 0]
    S[..., 2, 0], S[..., 2, 1] = -v[..., 1], v[..., 0]
    return S


def grid_arrays(levels_args: list[tuple]) -> tuple:
    """The arrays ``_score_kernels.score_derivatives`` takes for K grids of one resolution, built
    whole (the reference of ``_target_lists.GridLists``, which keeps them up to date), from each
    grid's ``VoxelLevel.kernel_args`` (origin, cell_keys, cell_vals, start, nbr, means, icov):
    (origins (K,3), table_start (K+1,) int64, cell_keys, cell_vals, start, gauss), the
    grids' tables and lists one after another (grid g's hash table is
    ``cell_keys[table_start[g]:table_start[g + 1]]``, cell numbers offset to the
    concatenation) and ``gauss`` (L, 9): per list entry its voxel's mean and inverse
    covariance (``means[nbr]``, ``icov[nbr]``), so a cell's Gaussians lie one after another."""
    origins = np.ascontiguousarray(np.stack([np.asarray(a[0], dtype=np.float64) for a in levels_args]))
    table_start = np.zeros(len(levels_args) + 1, dtype=np.int64)
    table_start[1:] = np.cumsum([len(a[1]) for a in levels_args])
    vals, starts, gauss = [], [], []
    ncell = nlist = 0
    for _o, _keys, cv, st, nb, mu, ic in levels_args:
        vals.append(np.where(cv >= 0, cv + ncell, -1).astype(np.int32))
        starts.append(st[:-1] + nlist)
        gauss.append(np.hstack([mu[nb], ic[nb]]))
        ncell, nlist = ncell + len(st) - 1, nlist + len(nb)
    starts.append(np.array([nlist], dtype=np.int64))
    return (origins, table_start, np.concatenate([a[1] for a in levels_args]), np.concatenate(vals),
            np.concatenate(starts).astype(np.int64),
            np.ascontiguousarray(np.concatenate(gauss), dtype=np.float64))


def score_derivatives_ref(src, R, t, level, offsets, radius, d1, d2):
    """Score, gradient (6), Hessian (6,6), points with neighbours: the textbook formulas of
    NDT_NOTES §2 with the Jacobian J = [I | -[z]x] of the pose perturbation. ``level`` may be
    a list of levels (overlapping grids): the sums over them, with the first one's count, as
    :func:`~v2imap.maps._score_kernels.score_derivatives` on ``grid_arrays`` of them."""
    if isinstance(level, list | tuple):
        out = [score_derivatives_ref(src, R, t, lvl, offsets, radius, d1, d2) for lvl in level]
        return (sum(o[0] for o in out), sum(o[1] for o in out), sum(o[2] for o in out),
                out[0][3])
    z, q, C, ok = _neighbours(src, R, t, level, offsets, radius)
    b = np.einsum("nkij,nkj->nki", C, q)
    ex = 0.5 * d2 * np.einsum("nki,nki->nk", q, b)
    use = ok & (ex <= _MAX_EXPONENT)
    e = np.where(use, np.exp(-np.where(use, ex, 0.0)), 0.0)
    score = float(np.sum(-d1 * e))
    J = np.zeros((len(z), 3, 6))
    J[:, :, :3] = np.eye(3)
    J[:, :, 3:] = -_skew(z)
    g_pt = np.einsum("nki,nij->nkj", b, J)  # q^T C J  (N,K,6)
    w = d1 * d2 * e  # (N,K)
    grad = np.einsum("nk,nkj->j", w, g_pt)
    JCJ = np.einsum("nia,nkij,njb->nkab", J, C, J)
    # second derivatives of the moved point: only the rotation block, ½(e_i z_j + e_j z_i) - δ_ij z
    eye = np.eye(3)
    Hx = 0.5 * (eye[None, :, None, :] * z[:, None, :, None] + eye[None, None, :, :] * z[:, :, None, None])
    Hx = Hx - eye[None, :, :, None] * z[:, None, None, :]  # (N,3,3,3): [n, i, j, component]
    bHx = np.einsum("nkc,nijc->nkij", b, Hx)
    H = np.einsum("nk,nkab->ab", w, -d2 * np.einsum("nka,nkb->nkab", g_pt, g_pt) + JCJ)
    H[3:, 3:] += np.einsum("nk,nkij->ij", w, bHx)
    return score, grad, H, int(np.count_nonzero(ok.any(axis=1)))


def score_metrics_ref(src, R, t, level, offsets, radius, d1, d2):
    """(score, nvtl_sum, points_with_neighbours, sq_dist_sum, lever2_sum, n_fit) as the kernel."""
    z, q, C, ok = _neighbours(src, R, t, level, offsets, radius)
    b = np.einsum("nkij,nkj->nki", C, q)
    ex = 0.5 * d2 * np.einsum("nki,nki->nk", q, b)
    use = ok & (ex <= _MAX_EXPONENT)
    sc = np.where(use, -d1 * np.exp(-np.where(use, ex, 0.0)), 0.0)
    has = ok.any(axis=1)
    qq = np.where(ok, np.einsum("nki,nki->nk", q, q), np.inf)
    return (float(sc.sum()), float(sc.max(axis=1)[has].sum()), int(has.sum()),
            float(qq.min(axis=1)[has].sum()), float(np.einsum("ni,ni->n", z, z)[has].sum()),
            int(np.count_nonzero(sc.max(axis=1)[has] > -d1 * FIT_LIKELIHOOD)))


def information_ref(H):
    """:func:`~v2imap.maps._step_kernels.information` in numpy: (covariance, translation and
    rotation information ratios, least-constrained direction, whether -H has a positive
    eigenvalue)."""
    from v2imap.maps._ndt_solver import _degeneracy

    Hf = -0.5 * (H + H.T)
    lam, V = np.linalg.eigh(Hf)
    top = max(float(np.max(np.abs(lam))), 1e-300)
    if not lam[-1] > 0:
        return np.full((6, 6), np.nan), 0.0, 0.0, np.zeros(6), False
    cov = V @ np.diag(1.0 / np.maximum(lam, 1e-9 * top)) @ V.T
    degeneracy, rot_degeneracy, direction = _degeneracy(Hf)
    return cov, degeneracy, rot_degeneracy, direction, True
