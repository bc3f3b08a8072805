"""numba kernels of :mod:`v2imap.maps.dynamic` (the plain-numpy twins live there).

Voxel keys go into an open-addressing hash table (linear probing, load <= 0.5) that maps a
packed key to the voxel's row in the store's arrays."""

from __future__ import annotations

import math

import numpy as np
from numba import njit

_EMPTY = -1
_GOLDEN = np.uint64(0x9E3779B97F4A7C15)


@njit(cache=True, inline="always")
def _slot(key, bits):
    h = np.uint64(key) * _GOLDEN
    return np.int64(h >> np.uint64(64 - bits))


@njit(cache=True)
def _find_or_insert(key, table_keys, table_vals, bits, n_used, keys_out):
    mask = (1 << bits) - 1
    s = _slot(key, bits)
    while True:
        k = table_keys[s]
        if k == key:
            return table_vals[s], n_used
        if k == _EMPTY:
            table_keys[s] = key
            table_vals[s] = n_used
            keys_out[n_used] = key
            return n_used, n_used + 1
        s = (s + 1) & mask


@njit(cache=True)
def rehash(keys, bits):
    size = 1 << bits
    table_keys = np.full(size, _EMPTY, dtype=np.int64)
    table_vals = np.full(size, -1, dtype=np.int64)
    mask = size - 1
    for i in range(len(keys)):
        s = _slot(keys[i], bits)
        while table_keys[s] != _EMPTY:
            s = (s + 1) & mask
        table_keys[s] = keys[i]
        table_vals[s] = i
    return table_keys, table_vals


@njit(cache=True, inline="always")
def _point_key(pts, p, voxel, offset, nbits):
    """Point ``p``'s voxel index packed into one int64, or -1 outside the key range."""
    i = np.int64(math.floor(pts[p, 0] / voxel)) + offset
    j = np.int64(math.floor(pts[p, 1] / voxel)) + offset
    k = np.int64(math.floor(pts[p, 2] / voxel)) + offset
    if i < 0 or j < 0 or k < 0 or i >= 2 * offset or j >= 2 * offset or k >= 2 * offset:
        return np.int64(-1)
    return (i << (2 * nbits)) | (j << nbits) | k


@njit(cache=True)
def pack_keys(pts, voxel, offset, nbits):
    """``pack_voxel_keys`` in one pass: each point's voxel index packed into one int64, and
    whether every index was within the key range (if not, the keys are not meaningful)."""
    keys = np.empty(len(pts), dtype=np.int64)
    for p in range(len(pts)):
        key = _point_key(pts, p, voxel, offset, nbits)
        if key < 0:
            return keys, False
        keys[p] = key
    return keys, True


@njit(cache=True)
def integrate(keys, pts, inten, frame, table_keys, table_vals, bits, n_used, store_keys, count,
              sum_xyz, sum_intensity, hits, first_hit, last_hit, misses_since_hit):
    idx = np.empty(len(keys), dtype=np.int64)
    for p in range(len(keys)):
        i, n_used = _find_or_insert(keys[p], table_keys, table_vals, bits, n_used, store_keys)
        idx[p] = i
        count[i] += 1
        sum_xyz[i, 0] += pts[p, 0]
        sum_xyz[i, 1] += pts[p, 1]
        sum_xyz[i, 2] += pts[p, 2]
        sum_intensity[i] += inten[p]
        if last_hit[i] != frame:
            hits[i] += 1
            if first_hit[i] < 0:
                first_hit[i] = frame
            last_hit[i] = frame
            misses_since_hit[i] = 0
    return idx, n_used


@njit(cache=True)
def sine_extent(pts):
    """The smallest and largest sine of elevation (z / r, clipped to [-1, 1]) of the points
    with r > 1e-6, how many there are, and whether every point was finite (if not, nothing
    is decided)."""
    lo, hi = np.inf, -np.inf
    n = 0
    for p in range(len(pts)):
        x, y, z = pts[p, 0], pts[p, 1], pts[p, 2]
        r = math.sqrt(x * x + y * y + z * z)
        if not math.isfinite(r):
            return 0.0, 0.0, 0, False
        if r > 1e-6:
            s = min(max(z / r, -1.0), 1.0)
            lo = min(lo, s)
            hi = max(hi, s)
            n += 1
    return lo, hi, n, True


@njit(cache=True)
def range_image(pts, el_min, el_res, az_res, n_el, n_az):
    img = np.full((n_el, n_az), np.inf)
    for p in range(len(pts)):
        x, y, z = pts[p, 0], pts[p, 1], pts[p, 2]
        r = math.sqrt(x * x + y * y + z * z)
        if r <= 1e-6:
            continue
        el = math.asin(max(-1.0, min(1.0, z / r)))
        row = int(math.floor((el - el_min) / el_res))
        if row < 0 or row >= n_el:
            continue
        col = int(math.floor((math.atan2(y, x) + math.pi) / az_res)) % n_az
        if r < img[row, col]:
            img[row, col] = r
    return img


@njit(cache=True)
def _image_extent(img):
    """The farthest finite range of a range image (-inf when it has none), and per row the
    number of rows before it that hold a return (``rows_before[a]``, ``n_el + 1`` entries): a
    sparse multi-beam sensor fills only the rows of its beams."""
    n_el, n_az = img.shape
    r_far = -np.inf
    rows_before = np.zeros(n_el + 1, dtype=np.int64)
    for a in range(n_el):
        filled = 0
        for b in range(n_az):
            v = img[a, b]
            if v < np.inf:
                filled = 1
                if v > r_far:
                    r_far = v
        rows_before[a + 1] = rows_before[a] + filled
    return r_far, rows_before


@njit(cache=True, inline="always")
def _seen_through(x, y, z, img, r_far, rows_before, el_min, el_res, az_res, voxel, margin,
                  margin_per_m, min_range, max_window):
    """Whether every return in the angular footprint of the voxel centred at (x, y, z) (sensor
    frame) lies beyond it by the margin, with at least one return there. Rows without a
    return cannot change the answer and are not visited (a footprint with none is decided
    before its azimuth is computed); the window is left at the first return in front of the
    margin: the answer is no, whatever the rest holds."""
    n_el, n_az = img.shape
    r = math.sqrt(x * x + y * y + z * z)
    thr = r + margin + margin_per_m * r
    # a voxel is carved only if a return lies beyond its margin; none lies beyond the
    # farthest return, so voxels at or past it are decided without the angles
    if r < min_range or thr >= r_far:
        return False
    el = math.asin(max(-1.0, min(1.0, z / r)))
    row = int(math.floor((el - el_min) / el_res))
    if row < -max_window or row >= n_el + max_window:
        return False
    half = math.asin(min(1.0, 0.8660254 * voxel / r))
    k_el = min(max_window, int(math.ceil(half / el_res)))
    lo, hi = max(row - k_el, 0), min(row + k_el, n_el - 1)
    if lo > hi or rows_before[hi + 1] == rows_before[lo]:
        return False
    col = int(math.floor((math.atan2(y, x) + math.pi) / az_res)) % n_az
    cos_el = max(math.cos(el), 1e-3)
    k_az = min(max_window, int(math.ceil(half / (az_res * cos_el))))
    c0 = (col - k_az) % n_az
    found = False
    for rr in range(lo, hi + 1):
        if rows_before[rr + 1] == rows_before[rr]:
            continue
        c = c0
        for _ in range(2 * k_az + 1):
            v = img[rr, c]
            if v <= thr:
                return False
            if v < np.inf:
                found = True
            c += 1
            if c == n_az:
                c = 0
    return found


@njit(cache=True)
def carve(cen, skip, R, t, img, el_min, el_res, az_res, voxel, margin, margin_per_m, min_range,
          max_window):
    out = np.zeros(len(cen), dtype=np.bool_)
    r_far, rows_before = _image_extent(img)
    for i in range(len(cen)):
        if skip[i]:
            continue
        x = R[0, 0] * cen[i, 0] + R[0, 1] * cen[i, 1] + R[0, 2] * cen[i, 2] + t[0]
        y = R[1, 0] * cen[i, 0] + R[1, 1] * cen[i, 1] + R[1, 2] * cen[i, 2] + t[1]
        z = R[2, 0] * cen[i, 0] + R[2, 1] * cen[i, 1] + R[2, 2] * cen[i, 2] + t[2]
        out[i] = _seen_through(x, y, z, img, r_far, rows_before, el_min, el_res, az_res, voxel,
                               margin, margin_per_m, min_range, max_window)
    return out


@njit(cache=True, inline="always")
def _voxel_seen(i, sum_xyz, count, R, t, img, r_far, rows_before, el_min, el_res, az_res, voxel,
                margin, margin_per_m, min_range, max_window):
    """:func:`_seen_through` for voxel ``i`` of the store, its centroid from its sums (as
    ``VoxelOccupancy.centroids``) moved by (R, t) into the sensor frame."""
    c = max(np.float64(count[i]), 1.0)
    cx, cy, cz = sum_xyz[i, 0] / c, sum_xyz[i, 1] / c, sum_xyz[i, 2] / c
    x = R[0, 0] * cx + R[0, 1] * cy + R[0, 2] * cz + t[0]
    y = R[1, 0] * cx + R[1, 1] * cy + R[1, 2] * cz + t[1]
    z = R[2, 0] * cx + R[2, 1] * cy + R[2, 2] * cz + t[2]
    return _seen_through(x, y, z, img, r_far, rows_before, el_min, el_res, az_res, voxel, margin,
                         margin_per_m, min_range, max_window)


@njit(cache=True, inline="always")
def _count_miss(i, frame, last_hit, misses, misses_since_hit, sum_xyz, count, R, t, img, r_far,
                rows_before, el_min, el_res, az_res, voxel, margin, margin_per_m, min_range,
                max_window):
    """1 after counting a miss for voxel ``i`` (in place) when this frame did not hit it and
    saw through it (:func:`_voxel_seen`), else 0."""
    if last_hit[i] != frame and _voxel_seen(i, sum_xyz, count, R, t, img, r_far, rows_before,
                                            el_min, el_res, az_res, voxel, margin, margin_per_m,
                                            min_range, max_window):
        misses[i] += 1
        misses_since_hit[i] += 1
        return 1
    return 0


@njit(cache=True)
def carve_store(sum_xyz, count, last_hit, n, frame, misses, misses_since_hit, R, t, img, el_min,
                el_res, az_res, voxel, margin, margin_per_m, min_range, max_window):
    """:func:`carve` on the store's own arrays: each voxel's centroid taken from its sums (as
    ``VoxelOccupancy.centroids``), the voxels this frame hit skipped, and a miss counted for
    every voxel seen through (in place); returns how many."""
    r_far, rows_before = _image_extent(img)
    carved = 0
    for i in range(n):
        carved += _count_miss(i, frame, last_hit, misses, misses_since_hit, sum_xyz, count, R, t,
                              img, r_far, rows_before, el_min, el_res, az_res, voxel, margin,
                              margin_per_m, min_range, max_window)
    return carved


@njit(cache=True)
def lookup(keys, table_keys, table_vals, bits):
    mask = (1 << bits) - 1
    out = np.full(len(keys), -1, dtype=np.int64)
    for p in range(len(keys)):
        key = keys[p]
        s = _slot(key, bits)
        while True:
            k = table_keys[s]
            if k == key:
                out[p] = table_vals[s]
                break
            if k == _EMPTY:
                break
            s = (s + 1) & mask
    return out


@njit(cache=True, inline="always")
def _find(key, table_keys, table_vals, mask, bits):
    s = _slot(key, bits)
    while True:
        k = table_keys[s]
        if k == key:
            return table_vals[s]
        if k == _EMPTY:
            return -1
        s = (s + 1) & mask


@njit(cache=True)
def probe_groups(base, probe, voxel, offset, nbits, table_keys, table_vals, bits):
    """Per group g, the distinct voxels holding ``base[g] + probe[p]`` for any p, ascending;
    returns (group, voxel) pairs and whether every probe point was within the key range."""
    mask = (1 << bits) - 1
    lim = 1 << (2 * nbits)
    ng, npr = base.shape[0], probe.shape[0]
    pos = np.empty(ng * npr, dtype=np.int64)
    vid = np.empty(ng * npr, dtype=np.int64)
    buf = np.empty(npr, dtype=np.int64)
    m = 0
    for g in range(ng):
        nb = 0
        for p in range(npr):
            i = np.int64(math.floor((base[g, 0] + probe[p, 0]) / voxel)) + offset
            j = np.int64(math.floor((base[g, 1] + probe[p, 1]) / voxel)) + offset
            k = np.int64(math.floor((base[g, 2] + probe[p, 2]) / voxel)) + offset
            if i < 0 or j < 0 or k < 0 or i >= 2 * offset or j >= 2 * offset or k >= 2 * offset:
                return pos[:0], vid[:0], False
            idx = _find(i * lim + (j << nbits) + k, table_keys, table_vals, mask, bits)
            if idx >= 0:
                buf[nb] = idx
                nb += 1
        hits = np.sort(buf[:nb])
        for a in range(nb):
            if a == 0 or hits[a] != hits[a - 1]:
                pos[m] = g
                vid[m] = hits[a]
                m += 1
    return pos[:m], vid[:m], True


@njit(cache=True)
def _axis_cells(b, steps, voxel, offset):
    """The distinct voxel indices (+ offset) of ``b + steps[a]`` for ascending ``steps``, in
    ascending order (the sums ascend, and so do their floors)."""
    out = np.empty(len(steps), dtype=np.int64)
    m = 0
    for a in range(len(steps)):
        i = np.int64(math.floor((b + steps[a]) / voxel)) + offset
        if m == 0 or i != out[m - 1]:
            out[m] = i
            m += 1
    return out[:m]


@njit(cache=True, inline="always")
def _grid_group_voxels(b, gx, gy, gz, voxel, offset, nbits, table_keys, table_vals, bits, buf,
                       work):
    """The stored voxels (ascending) of the probe grid ``meshgrid(gx, gy, gz)`` around the
    anchor ``b`` (3,), each axis floored once and every voxel looked up once; ``ok`` False
    when a cell is outside the key range. ``work`` ((3, cells) int64) holds each cell's key,
    home slot and the key stored there: the table is read for all cells in one pass (loads
    that do not wait on each other), and only collisions probe further."""
    mask = (1 << bits) - 1
    lim = 1 << (2 * nbits)
    ii = _axis_cells(b[0], gx, voxel, offset)
    jj = _axis_cells(b[1], gy, voxel, offset)
    kk = _axis_cells(b[2], gz, voxel, offset)
    if (ii[0] < 0 or jj[0] < 0 or kk[0] < 0 or ii[-1] >= 2 * offset or jj[-1] >= 2 * offset
            or kk[-1] >= 2 * offset):
        return buf[:0], False
    m = 0
    for i in ii:
        for j in jj:
            for k in kk:
                key = i * lim + (j << nbits) + k
                work[0, m] = key
                work[1, m] = _slot(key, bits)
                m += 1
    for a in range(m):
        work[2, a] = table_keys[work[1, a]]
    nb = 0
    for a in range(m):
        key, s, k = work[0, a], work[1, a], work[2, a]
        while k != _EMPTY:
            if k == key:
                buf[nb] = table_vals[s]
                nb += 1
                break
            s = (s + 1) & mask
            k = table_keys[s]
    out = buf[:nb]
    out.sort()
    return out, True  # distinct cells, distinct voxels


@njit(cache=True)
def probe_grid_groups(base, gx, gy, gz, voxel, offset, nbits, table_keys, table_vals, bits):
    """:func:`probe_groups` for the probe grid ``meshgrid(gx, gy, gz)`` (each ascending): the
    grid's voxels per group are the products of each axis' distinct voxel indices, so each axis
    is floored once per group and every voxel looked up once."""
    ng = base.shape[0]
    cap = len(gx) * len(gy) * len(gz)
    pos = np.empty(ng * cap, dtype=np.int64)
    vid = np.empty(ng * cap, dtype=np.int64)
    buf = np.empty(cap, dtype=np.int64)
    work = np.empty((3, cap), dtype=np.int64)
    m = 0
    for g in range(ng):
        hits, ok = _grid_group_voxels(base[g], gx, gy, gz, voxel, offset, nbits, table_keys,
                                      table_vals, bits, buf, work)
        if not ok:
            return pos[:0], vid[:0], False
        for a in range(len(hits)):
            pos[m] = g
            vid[m] = hits[a]
            m += 1
    return pos[:m], vid[:m], True


@njit(cache=True)
def established(pts, voxel, offset, nbits, table_keys, table_vals, bits, hits, first_hit,
                misses_since_hit, frame, min_hits, min_fraction):
    """Per point whether its voxel is established background (``VoxelOccupancy.established``)
    and whether every point was within the key range (if not, nothing is decided)."""
    mask = (1 << bits) - 1
    out = np.zeros(len(pts), dtype=np.bool_)
    for p in range(len(pts)):
        key = _point_key(pts, p, voxel, offset, nbits)
        if key < 0:
            return out, False
        v = _find(key, table_keys, table_vals, mask, bits)
        if v < 0:
            continue
        span = max(frame - np.int64(first_hit[v]), 1)
        h = hits[v]
        out[p] = h >= min_hits and h >= min_fraction * span and misses_since_hit[v] == 0
    return out, True


@njit(cache=True)
def grid_group_heights(base, gx, gy, gz, voxel, offset, nbits, table_keys, table_vals, bits,
                       sum_xyz, count, off):
    """Per group of :func:`probe_grid_groups`, over its voxels (ascending) whose mean height
    lies within ``off`` of the group's anchor height ``base[g, 2]``: how many, and the sum of
    those heights and of their squares, added in that order; ``ok`` as there."""
    ng = base.shape[0]
    cnt, hsum, hsq = np.zeros(ng), np.zeros(ng), np.zeros(ng)
    buf = np.empty(len(gx) * len(gy) * len(gz), dtype=np.int64)
    work = np.empty((3, len(buf)), dtype=np.int64)
    for g in range(ng):
        hits, ok = _grid_group_voxels(base[g], gx, gy, gz, voxel, offset, nbits, table_keys,
                                      table_vals, bits, buf, work)
        if not ok:
            return cnt, hsum, hsq, False
        for a in range(len(hits)):
            v = hits[a]
            mz = sum_xyz[v, 2] / max(count[v], 1)
            if abs(mz - base[g, 2]) < off:
                cnt[g] += 1.0
                hsum[g] += mz
                hsq[g] += mz * mz
    return cnt, hsum, hsq, True


# ----------------------------------------------------------------------------------------------
# carving by blocks: whole blocks of voxels decided at once (the same misses as carve_store)

TILE = 8  # range-image columns per tile of the tiles' maximum range


@njit(cache=True)
def block_index(keys, n, nbits, shift):
    """The store's first ``n`` voxels grouped by block (``2**shift`` voxels a side): per block
    its index (voxel index >> shift, offset as the keys) and its voxels, ``vox[start[b]:
    start[b + 1]]`` in store order."""
    mask = (1 << nbits) - 1
    bits = 4
    while (1 << bits) < 2 * max(n, 1):
        bits += 1
    table_keys = np.full(1 << bits, _EMPTY, dtype=np.int64)
    table_vals = np.full(1 << bits, -1, dtype=np.int64)
    bkeys = np.empty(max(n, 1), dtype=np.int64)
    gid = np.empty(n, dtype=np.int64)
    m = 0
    for v in range(n):
        k = keys[v]
        bk = ((((k >> (2 * nbits)) & mask) >> shift) << (2 * nbits)
              | (((k >> nbits) & mask) >> shift) << nbits | ((k & mask) >> shift))
        gid[v], m = _find_or_insert(bk, table_keys, table_vals, bits, m, bkeys)
    start = np.zeros(m + 1, dtype=np.int64)
    for v in range(n):
        start[gid[v] + 1] += 1
    for b in range(m):
        start[b + 1] += start[b]
    fill = start[:m].copy()
    vox = np.empty(max(n, 1), dtype=np.int64)
    for v in range(n):
        vox[fill[gid[v]]] = v
        fill[gid[v]] += 1
    bijk = np.empty((m, 3), dtype=np.int64)
    for b in range(m):
        bk = bkeys[b]
        bijk[b, 0] = (bk >> (2 * nbits)) & mask
        bijk[b, 1] = (bk >> nbits) & mask
        bijk[b, 2] = bk & mask
    return start, vox[:n], bijk


@njit(cache=True)
def _tile_max(img, rows_before):
    """Per image row and ``TILE`` columns the farthest finite range (-inf: none)."""
    n_el, n_az = img.shape
    nt = (n_az + TILE - 1) // TILE
    out = np.full((n_el, nt), -np.inf)
    for a in range(n_el):
        if rows_before[a + 1] == rows_before[a]:
            continue
        for b in range(n_az):
            v = img[a, b]
            if v < np.inf and v > out[a, b // TILE]:
                out[a, b // TILE] = v
    return out


@njit(cache=True, inline="always")
def _block_hidden(px, py, pz, h, img, r_far, rows_before, tmax, el_min, el_res, az_res, voxel,
                  margin, margin_per_m, max_window):
    """Whether no voxel whose centroid lies within ``h`` of (px, py, pz) (sensor frame) can be
    seen through: it lies beyond the farthest return, or every return within the union of the
    voxels' angular footprints (bounded with a row and two columns to spare) is in front of the
    nearest one's margin. False when undecided (the sensor close to the block)."""
    n_el, n_az = img.shape
    d = math.sqrt(px * px + py * py + pz * pz)
    dh = math.sqrt(px * px + py * py)
    if d <= 2.0 * h or dh <= 2.0 * h:
        return False
    r_min = d - h - 1e-6
    thr = r_min + margin + margin_per_m * r_min
    if thr >= r_far:
        return True
    alpha = math.asin(h / d)
    el_c = math.asin(max(-1.0, min(1.0, pz / d)))
    hb = math.asin(min(1.0, 0.8660254 * voxel / r_min))
    k_el = min(max_window, int(math.ceil(hb / el_res)) + 1)
    lo = max(int(math.floor((el_c - alpha - el_min) / el_res)) - 1 - k_el, 0)
    hi = min(int(math.floor((el_c + alpha - el_min) / el_res)) + 1 + k_el, n_el - 1)
    if lo > hi or rows_before[hi + 1] == rows_before[lo]:
        return True
    el_far = min(abs(el_c) + alpha, 0.5 * math.pi)
    cos_min = max(math.cos(el_far), 1e-3)
    k_az = min(max_window, int(math.ceil(hb / (az_res * cos_min))) + 1)
    beta = math.asin(h / dh)
    az_c = math.atan2(py, px) + math.pi
    c_lo = int(math.floor((az_c - beta) / az_res)) - 2 - k_az
    c_hi = int(math.floor((az_c + beta) / az_res)) + 2 + k_az
    nt = tmax.shape[1]
    far = -np.inf
    if c_hi - c_lo + 1 >= n_az:
        t_lo, t_hi, wrap = 0, nt - 1, False
    else:
        a, b = c_lo % n_az, c_hi % n_az
        t_lo, t_hi, wrap = a // TILE, b // TILE, a > b
    for rr in range(lo, hi + 1):
        if rows_before[rr + 1] == rows_before[rr]:
            continue
        if wrap:
            for tt in range(t_lo, nt):
                far = max(far, tmax[rr, tt])
            for tt in range(0, t_hi + 1):
                far = max(far, tmax[rr, tt])
        else:
            for tt in range(t_lo, t_hi + 1):
                far = max(far, tmax[rr, tt])
        if far > thr:
            return False
    return True


@njit(cache=True)
def carve_blocks(sum_xyz, count, last_hit, n, frame, misses, misses_since_hit, R, t, img,
                 el_min, el_res, az_res, voxel, margin, margin_per_m, min_range, max_window,
                 start, vox, bijk, n_indexed, shift, offset):
    """:func:`carve_store` with the voxels of :func:`block_index` (the first ``n_indexed``)
    taken block by block: a block that :func:`_block_hidden` decides is skipped whole, the
    others' voxels are tested one by one, and so are the voxels added since the index; the
    same misses, counted in place; returns how many, and how many voxels were skipped."""
    r_far, rows_before = _image_extent(img)
    tmax = _tile_max(img, rows_before)
    side = voxel * (1 << shift)
    h = 0.8660254037844387 * side * (1.0 + 1e-9) + 1e-6
    carved = 0
    skipped = 0
    for b in range(bijk.shape[0]):
        cx = (np.float64((bijk[b, 0] << shift) - offset) + 0.5 * (1 << shift)) * voxel
        cy = (np.float64((bijk[b, 1] << shift) - offset) + 0.5 * (1 << shift)) * voxel
        cz = (np.float64((bijk[b, 2] << shift) - offset) + 0.5 * (1 << shift)) * voxel
        px = R[0, 0] * cx + R[0, 1] * cy + R[0, 2] * cz + t[0]
        py = R[1, 0] * cx + R[1, 1] * cy + R[1, 2] * cz + t[1]
        pz = R[2, 0] * cx + R[2, 1] * cy + R[2, 2] * cz + t[2]
        if _block_hidden(px, py, pz, h, img, r_far, rows_before, tmax, el_min, el_res, az_res,
                         voxel, margin, margin_per_m, max_window):
            skipped += start[b + 1] - start[b]
            continue
        for j in range(start[b], start[b + 1]):
            carved += _count_miss(vox[j], frame, last_hit, misses, misses_since_hit, sum_xyz,
                                  count, R, t, img, r_far, rows_before, el_min, el_res, az_res,
                                  voxel, margin, margin_per_m, min_range, max_window)
    for i in range(n_indexed, n):
        carved += _count_miss(i, frame, last_hit, misses, misses_since_hit, sum_xyz, count, R, t,
                              img, r_far, rows_before, el_min, el_res, az_res, voxel, margin,
                              margin_per_m, min_range, max_window)
    return carved, skipped
