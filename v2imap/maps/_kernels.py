"""numba kernels of the NDT engine's voxel store: hash-table voxel lookup, voxel sums, line-support
blocks and neighbour lists (the score kernels are in :mod:`v2imap.maps._score_kernels`).

Private: :mod:`v2imap.maps.ndt` is the public API, :mod:`v2imap.maps._reference` the plain
numpy twin that the tests compare these kernels against.

Conventions shared with the twin
--------------------------------
* A voxel of edge ``r`` has integer index ``floor((p - origin) / r)``; its key packs the three indices
  (offset by ``_BIAS``) into 21 bits each. Keys outside that range never match a voxel.
* Voxels live in an open-addressing hash table (``table_keys`` int64, ``-1`` = empty,
  ``table_vals`` int32 voxel id), linear probing, capacity a power of two.
* Per voxel: ``means`` (V,3), ``icov`` (V,6) = upper triangle xx xy xz yy yz zz of the
  inverse covariance, ``valid`` (V,) uint8 (1 = has a Gaussian).
"""

from __future__ import annotations

import os

# numba's OpenMP threads spin while waiting by default; on a shared or busy machine spinning
# threads steal the cores the working ones need (an alignment can get an order of magnitude
# slower). Passive waiting costs nothing measurable when the machine is idle. setdefault:
# a user's own OMP_WAIT_POLICY wins; it must be set before the OpenMP runtime loads.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import numpy as np  # noqa: E402
from numba import njit  # noqa: E402

from v2imap.maps._dynamic_kernels import _find_or_insert  # noqa: E402

_BIAS = 1 << 20
_LIMIT = 1 << 21
CHUNK = 256
# exp(-50) ~ 2e-22: a neighbour this far out contributes nothing a float64 sum can see.
_MAX_EXPONENT = 50.0
# a point "fits" its best voxel when exp(-d2/2 q^T C q) exceeds this (the fit ratio)
FIT_LIKELIHOOD = 0.1

# Neighbour offsets per search mode (first row is always the point's own voxel).
_OFF1 = np.zeros((1, 3), dtype=np.int64)
_OFF7 = np.array([[0, 0, 0], [-1, 0, 0], [1, 0, 0], [0, -1, 0], [0, 1, 0], [0, 0, -1], [0, 0, 1]],
                 dtype=np.int64)
_OFF27 = np.array([[0, 0, 0]] + [[i, j, k] for i in (-1, 0, 1) for j in (-1, 0, 1)
                                  for k in (-1, 0, 1) if (i, j, k) != (0, 0, 0)], dtype=np.int64)
OFFSETS = {"DIRECT1": _OFF1, "DIRECT7": _OFF7, "DIRECT26": _OFF27, "RADIUS": _OFF27}


@njit(cache=True, inline="always")
def _hash(ix: int, iy: int, iz: int, mask: int) -> int:
    return ((ix * 73856093) ^ (iy * 19349669) ^ (iz * 83492791)) & mask


@njit(cache=True, inline="always")
def _pack(ix: int, iy: int, iz: int) -> int:
    return ((ix + _BIAS) << 42) | ((iy + _BIAS) << 21) | (iz + _BIAS)


@njit(cache=True, inline="always")
def _lookup(table_keys, table_vals, ix, iy, iz) -> int:
    if ix < -_BIAS or ix >= _BIAS or iy < -_BIAS or iy >= _BIAS or iz < -_BIAS or iz >= _BIAS:
        return -1
    key = _pack(ix, iy, iz)
    mask = table_keys.shape[0] - 1
    h = _hash(ix, iy, iz, mask)
    while True:
        k = table_keys[h]
        if k == key:
            return table_vals[h]
        if k == -1:
            return -1
        h = (h + 1) & mask


@njit(cache=True)
def insert_voxels(table_keys, table_vals, ijk, next_id):
    """Look up (or insert, with ids from ``next_id`` on in order) each row of ``ijk`` (M,3).

    Returns (ids (M,) int64, new next_id). The table must have room (load ≤ 0.5)."""
    m = ijk.shape[0]
    ids = np.empty(m, dtype=np.int64)
    mask = table_keys.shape[0] - 1
    for i in range(m):
        ix, iy, iz = ijk[i, 0], ijk[i, 1], ijk[i, 2]
        key = _pack(ix, iy, iz)
        h = _hash(ix, iy, iz, mask)
        while True:
            k = table_keys[h]
            if k == key:
                ids[i] = table_vals[h]
                break
            if k == -1:
                table_keys[h] = key
                table_vals[h] = next_id
                ids[i] = next_id
                next_id += 1
                break
            h = (h + 1) & mask
    return ids, next_id


@njit(cache=True)
def rehash(ijk, n, capacity):
    """A fresh table of ``capacity`` slots holding voxels 0..n-1 (indices ``ijk``)."""
    table_keys = np.full(capacity, -1, dtype=np.int64)
    table_vals = np.full(capacity, -1, dtype=np.int32)
    mask = capacity - 1
    for v in range(n):
        ix, iy, iz = ijk[v, 0], ijk[v, 1], ijk[v, 2]
        key = _pack(ix, iy, iz)
        h = _hash(ix, iy, iz, mask)
        while table_keys[h] != -1:
            h = (h + 1) & mask
        table_keys[h] = key
        table_vals[h] = v
    return table_keys, table_vals


@njit(cache=True)
def block_ids(qijk, table_keys, table_vals, support):
    """Ids of the voxels in the (2·support+1)³ block around each row of ``qijk`` (M,3), -1 where
    a block cell holds no voxel: (M, (2·support+1)³) int64, cells in x-major order of the
    offsets -support..support. The neighbourhood a line voxel's surface is measured in
    (``voxel_gaussians``, line support)."""
    m = qijk.shape[0]
    w = 2 * support + 1
    out = np.full((m, w * w * w), -1, dtype=np.int64)
    for i in range(m):
        c = 0
        for dx in range(-support, support + 1):
            for dy in range(-support, support + 1):
                for dz in range(-support, support + 1):
                    out[i, c] = _lookup(table_keys, table_vals, qijk[i, 0] + dx, qijk[i, 1] + dy,
                                        qijk[i, 2] + dz)
                    c += 1
    return out


# the (a, b) of each column of a voxel's Σ(x - o)(x - o)^T (voxel_gaussians._SXX_PAIRS)
_PAIR_A = np.array([0, 0, 0, 1, 1, 2], dtype=np.int64)
_PAIR_B = np.array([0, 1, 2, 1, 2, 2], dtype=np.int64)


@njit(cache=True)
def point_voxels(pts, origin, r):
    """The voxels of (N,3) points at resolution ``r``: per point its index
    ``floor((p - origin) / r)`` (N,3) and its voxel's number in order of first appearance,
    and per voxel its packed key (``_pack``, whose order is the lexicographic order of the
    index); ``ok`` False (nothing else meaningful) when an index is outside ±``_BIAS``. One
    hash-table probe per point."""
    n = pts.shape[0]
    ijk = np.empty((n, 3), dtype=np.int64)
    gid = np.empty(n, dtype=np.int64)
    keys = np.empty(n, dtype=np.int64)
    bits = 4
    while (1 << bits) < 2 * n:
        bits += 1
    table_keys = np.full(1 << bits, -1, dtype=np.int64)
    table_vals = np.empty(1 << bits, dtype=np.int64)
    m = 0
    for a in range(n):
        for d in range(3):
            q = np.floor((pts[a, d] - origin[d]) / r)
            if not (q >= -_BIAS and q < _BIAS):
                return ijk, gid, keys[:0], False
            ijk[a, d] = np.int64(q)
        key = _pack(ijk[a, 0], ijk[a, 1], ijk[a, 2])
        gid[a], m = _find_or_insert(key, table_keys, table_vals, bits, m, keys)
    return ijk, gid, keys[:m], True


@njit(cache=True)
def voxel_point_sums(pts, origin, r, ijk, gid, rank, m):
    """Per voxel ``rank[gid]`` (0..m-1) its point count and the sums of the points relative
    to its corner, Σ(x - o) (m,3) and Σ(x - o)(x - o)^T (m,6), added in point order (as
    ``np.bincount``)."""
    cnt = np.zeros(m, dtype=np.int64)
    s = np.zeros((m, 3))
    q = np.zeros((m, 6))
    rel = np.empty(3)
    for a in range(pts.shape[0]):
        g = rank[gid[a]]
        cnt[g] += 1
        for d in range(3):
            rel[d] = pts[a, d] - (origin[d] + np.float64(ijk[a, d]) * r)
            s[g, d] += rel[d]
        for c in range(6):
            q[g, c] += rel[_PAIR_A[c]] * rel[_PAIR_B[c]]
    return cnt, s, q


@njit(cache=True)
def flagged_block_ids(qijk, table_keys, table_vals, support, flag):
    """The ids of the voxels with ``flag`` set in the (2·support+1)³ blocks around the rows of
    ``qijk`` (M,3), in block order, a voxel once per block that holds it."""
    m = qijk.shape[0]
    w = 2 * support + 1
    out = np.empty(m * w * w * w, dtype=np.int64)
    c = 0
    for i in range(m):
        for dx in range(-support, support + 1):
            for dy in range(-support, support + 1):
                for dz in range(-support, support + 1):
                    v = _lookup(table_keys, table_vals, qijk[i, 0] + dx, qijk[i, 1] + dy,
                                qijk[i, 2] + dz)
                    if v >= 0 and flag[v] != 0:
                        out[c] = v
                        c += 1
    return out[:c]


@njit(cache=True)
def block_sums(qijk, table_keys, table_vals, support, ijk, count, sums, sxx, r):
    """The running sums of the (2·support+1)³ block around each row of ``qijk`` (M,3), taken
    relative to that row's voxel corner: count (M,), Σ(x - o) (M,3), Σ(x - o)(x - o)^T (M,6).
    Each block voxel's sums are moved to the corner and added in block-cell order, the
    operations and their order of ``voxel_gaussians._moved_sums`` and ``_summed``."""
    m = qijk.shape[0]
    N = np.zeros(m)
    S = np.zeros((m, 3))
    Q = np.zeros((m, 6))
    d = np.empty(3)
    for i in range(m):
        for dx in range(-support, support + 1):
            for dy in range(-support, support + 1):
                for dz in range(-support, support + 1):
                    v = _lookup(table_keys, table_vals, qijk[i, 0] + dx, qijk[i, 1] + dy,
                                qijk[i, 2] + dz)
                    if v < 0:
                        continue
                    n = np.float64(count[v])
                    for a in range(3):
                        d[a] = np.float64(ijk[v, a] - qijk[i, a]) * r
                    N[i] += n
                    for a in range(3):
                        S[i, a] += sums[v, a] + n * d[a]
                    for c in range(6):
                        a, b = _PAIR_A[c], _PAIR_B[c]
                        Q[i, c] += sxx[v, c] + sums[v, a] * d[b] + d[a] * sums[v, b] + n * d[a] * d[b]
    return N, S, Q


@njit(cache=True)
def build_neighbor_lists(ijk, valid, n, table_keys, table_vals, offsets):
    """Per grid cell, the valid voxels a point in that cell scores against (in offset order).

    Cells are those with at least one valid voxel among ``cell + offsets``. Returns
    (cell_keys, cell_vals, start, nbr): a hash table like the voxel one mapping a cell to its
    index c, whose neighbours are ``nbr[start[c]:start[c + 1]]``. One probe per point then
    replaces one probe per offset, and invalid or empty voxels are never visited."""
    nk = offsets.shape[0]
    nvalid = 0
    for v in range(n):
        if valid[v] != 0:
            nvalid += 1
    m = max(nvalid * nk, 1)
    cap = 64
    while cap < 2 * m:
        cap *= 2
    cell_keys = np.full(cap, -1, dtype=np.int64)
    cell_vals = np.full(cap, -1, dtype=np.int32)
    cell_ijk = np.empty((m, 3), dtype=np.int64)
    mask = cap - 1
    ncell = 0
    for v in range(n):
        if valid[v] == 0:
            continue
        for k in range(nk):
            ix = ijk[v, 0] - offsets[k, 0]
            iy = ijk[v, 1] - offsets[k, 1]
            iz = ijk[v, 2] - offsets[k, 2]
            if ix < -_BIAS or ix >= _BIAS or iy < -_BIAS or iy >= _BIAS or iz < -_BIAS or iz >= _BIAS:
                continue
            key = _pack(ix, iy, iz)
            h = _hash(ix, iy, iz, mask)
            while True:
                kk = cell_keys[h]
                if kk == key:
                    break
                if kk == -1:
                    cell_keys[h] = key
                    cell_vals[h] = ncell
                    cell_ijk[ncell, 0] = ix
                    cell_ijk[ncell, 1] = iy
                    cell_ijk[ncell, 2] = iz
                    ncell += 1
                    break
                h = (h + 1) & mask
    # each cell's neighbours looked up once, into a row of at most nk, then packed
    start = np.zeros(ncell + 1, dtype=np.int64)
    rows = np.empty((max(ncell, 1), nk), dtype=np.int32)
    for c in range(ncell):
        cnt = 0
        for k in range(nk):
            v = _lookup(table_keys, table_vals, cell_ijk[c, 0] + offsets[k, 0],
                        cell_ijk[c, 1] + offsets[k, 1], cell_ijk[c, 2] + offsets[k, 2])
            if v >= 0 and valid[v] != 0:
                rows[c, cnt] = v
                cnt += 1
        start[c + 1] = start[c] + cnt
    nbr = np.empty(start[ncell], dtype=np.int32)
    for c in range(ncell):
        j = start[c]
        for k in range(start[c + 1] - j):
            nbr[j + k] = rows[c, k]
    return cell_keys, cell_vals, start, nbr


@njit(cache=True)
def update_cell_lists(ids, ijk, valid, means, icov, table_keys, table_vals, offsets, cell_keys,
                      cell_vals, base, size, start, gauss, stamp, tick, nc, nl, used, live):
    """Bring the neighbour lists of the cells around voxels ``ids`` up to date in place: the
    lists of :func:`build_neighbor_lists`, with each entry's Gaussian gathered (``gauss`` rows:
    mean, inverse covariance), in the score kernels' layout (``_reference.grid_arrays``).

    One grid's cell table is ``cell_keys[base:base + size]`` / ``cell_vals`` (its cell
    numbers are global: cell c's entries are ``gauss[start[c]:start[c + 1]]``, and
    ``start[nc] == nl``). A cell whose list keeps its length is rewritten in place; one whose
    length changes, or a new cell, takes the next cell number and its entries are appended
    (the old ones stay, unreferenced, until the caller compacts). A cell left without a valid
    voxel keeps an empty list. Cells seen in this call are stamped with ``tick`` and not
    visited again, so a call interrupted for room can be repeated with the same ``tick``.

    Returns (nc, nl, used, live, status): cells and entries in use, occupied table slots,
    entries referenced by the table; status 0 done, 1 ``start``/``stamp`` or ``gauss`` is
    full (grow them and call again), 2 the table would pass half full (rebuild it larger)."""
    nk = offsets.shape[0]
    mask = size - 1
    row = np.empty(nk, dtype=np.int64)
    for a in range(ids.shape[0]):
        v = ids[a]
        for k in range(nk):
            ix = ijk[v, 0] - offsets[k, 0]
            iy = ijk[v, 1] - offsets[k, 1]
            iz = ijk[v, 2] - offsets[k, 2]
            if ix < -_BIAS or ix >= _BIAS or iy < -_BIAS or iy >= _BIAS or iz < -_BIAS or iz >= _BIAS:
                continue
            key = _pack(ix, iy, iz)
            h = _hash(ix, iy, iz, mask)
            c = -1
            while True:
                kk = cell_keys[base + h]
                if kk == key:
                    c = cell_vals[base + h]
                    break
                if kk == -1:
                    break
                h = (h + 1) & mask
            if c >= 0 and stamp[c] == tick:
                continue
            cnt = 0
            for j in range(nk):
                u = _lookup(table_keys, table_vals, ix + offsets[j, 0], iy + offsets[j, 1],
                            iz + offsets[j, 2])
                if u >= 0 and valid[u] != 0:
                    row[cnt] = u
                    cnt += 1
            old = 0
            if c < 0:
                if cnt == 0:
                    continue
                if 2 * (used + 1) > size:
                    return nc, nl, used, live, 2
            else:
                old = start[c + 1] - start[c]
            if c >= 0 and cnt == old:
                j0 = start[c]
            else:
                if nc + 2 > start.shape[0] or nc + 1 > stamp.shape[0] or nl + cnt > gauss.shape[0]:
                    return nc, nl, used, live, 1
                if c < 0:
                    cell_keys[base + h] = key
                    used += 1
                j0 = nl
                c = nc
                cell_vals[base + h] = c
                nl += cnt
                nc += 1
                start[nc] = nl
                live += cnt - old
            stamp[c] = tick
            for j in range(cnt):
                u = row[j]
                for d in range(3):
                    gauss[j0 + j, d] = means[u, d]
                for d in range(6):
                    gauss[j0 + j, 3 + d] = icov[u, d]
    return nc, nl, used, live, 0
