"""numba kernels of the NDT score: score / gradient / Hessian over a resolution's overlapping
grids and the health metrics (the optimiser's small steps are :mod:`v2imap.maps._step_kernels`).

Private: :mod:`v2imap.maps.ndt` is the public API, :mod:`v2imap.maps._reference` the plain
numpy twin that the tests compare these kernels against. The voxel store they read (hash
tables, voxel ids, neighbour lists) and its conventions are :mod:`v2imap.maps._kernels`.

* Pose perturbation: ``T(δ) = [Exp(ω) R, t + τ]`` with ``δ = (τ, ω)``; for a source point
  ``x`` with ``z = R x`` the moved point is ``Exp(ω) z + t + τ``. So the point Jacobian is
  ``[I | -[z]x]`` and the only second derivatives are the rotation ones,
  ``∂²/∂ωi∂ωj = ½(e_i z_j + e_j z_i) - δ_ij z``.
* Reductions: points are split into fixed chunks of ``CHUNK`` points; each chunk is summed
  in index order into its own row and the rows are summed in order afterwards, so results do
  not depend on the number of threads.
* The score kernels take a resolution's K overlapping grids at once (``_reference.grid_arrays``: the
  grids' cell tables one after another, and per neighbour-list entry its voxel's mean and
  inverse covariance, ``gauss``); a point is moved once and its Hessian terms assembled once
  from the sum over every grid's neighbours. Their exponentials are ``_exp_neg`` (a
  polynomial, within 4e-16 relative of the exact value) so that the loop over a block's terms
  vectorises.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange, types
from numba.extending import intrinsic

from v2imap.maps._kernels import _BIAS, _MAX_EXPONENT, CHUNK, FIT_LIKELIHOOD, _hash, _pack

# exp(-x) of the score terms, in a form whose loop over a block of terms vectorises (numba
# has no vector exp): x = (k + f) ln2 with k = round(x / ln2), exp(-x) = 2^-k exp(-f ln2).
# The rounding adds 1.5·2^52, which leaves k in the low bits of the sum's mantissa (whence
# the bits of 2^-k); ln2 is split in two (Cody-Waite) so that k ln2 is exact to 2^-60, and
# exp of |f ln2| ≤ ½ ln2 is its Taylor series to degree 13 (truncation below 1e-17
# relative): within 4e-16 of the exact value (libm's exp: 2e-16).
_LOG2E = 1.4426950408889634
_LN2_HI = 6.93147180369123816490e-01
_LN2_LO = 1.90821492927058770002e-10
_ROUND = 6755399441055744.0  # 1.5 * 2**52
_ROUND_BITS = 0x4338000000000000  # its bits
_EXP_C = tuple(1.0 / math.factorial(k) for k in range(14))
# points per block of a chunk whose neighbour terms are gathered, then computed in one pass
SUB = 32


@intrinsic
def _bits(typingctx, x):
    """The int64 with the bits of float64 ``x``."""
    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], context.get_value_type(types.int64))
    return types.int64(types.float64), codegen


@intrinsic
def _from_bits(typingctx, b):
    """The float64 with the bits of int64 ``b``."""
    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], context.get_value_type(types.float64))
    return types.float64(types.int64), codegen


@njit(cache=True, inline="always")
def _exp_neg(x):
    """exp(-x) for -700 ≤ x ≤ 700 in a form whose loops vectorise (no call, no branch)."""
    k = x * _LOG2E + _ROUND
    f = k - _ROUND
    r = (f * _LN2_HI - x) + f * _LN2_LO
    # Estrin's scheme: the same polynomial in a third of Horner's dependency chain
    r2 = r * r
    r4 = r2 * r2
    b0 = (1.0 + r) + (_EXP_C[2] + _EXP_C[3] * r) * r2
    b1 = (_EXP_C[4] + _EXP_C[5] * r) + (_EXP_C[6] + _EXP_C[7] * r) * r2
    b2 = (_EXP_C[8] + _EXP_C[9] * r) + (_EXP_C[10] + _EXP_C[11] * r) * r2
    p = (b0 + b1 * r4) + (b2 + (_EXP_C[12] + _EXP_C[13] * r) * r4) * (r4 * r4)
    return p * _from_bits((np.int64(1023) - (_bits(k) - np.int64(_ROUND_BITS))) << 52)


@njit(cache=True, fastmath={"contract"})
def _exp_neg_array(x):
    """exp(-x) of an array (|x| ≤ 700) as the score kernels compute it (``_exp_neg``; the
    tests compare it with numpy's)."""
    out = np.empty(x.shape[0])
    for e in range(x.shape[0]):
        out[e] = _exp_neg(min(max(x[e], -700.0), 700.0))
    return out


@njit(cache=True, inline="always")
def _longest_list(start) -> int:
    """The most entries of one cell's list (``start``: the lists' bounds)."""
    longest = 0
    for c in range(start.shape[0] - 1):
        longest = max(longest, start[c + 1] - start[c])
    return longest


@njit(cache=True, inline="always")
def _lookup_in(table_keys, table_vals, base, size, ix, iy, iz) -> int:
    """``_lookup`` in the table of ``size`` slots stored from ``base`` on in the arrays."""
    if ix < -_BIAS or ix >= _BIAS or iy < -_BIAS or iy >= _BIAS or iz < -_BIAS or iz >= _BIAS:
        return -1
    key = _pack(ix, iy, iz)
    mask = size - 1
    h = _hash(ix, iy, iz, mask)
    while True:
        k = table_keys[base + h]
        if k == key:
            return table_vals[base + h]
        if k == -1:
            return -1
        h = (h + 1) & mask


# kept flat: a numba kernel's parallel inner loop; splitting it would cost calls and allocations per point
@njit(cache=True, parallel=True, fastmath={"contract"})
def score_derivatives(src, R, t, res, radius, origins, table_start, cell_keys, cell_vals, start,
                      gauss, d1, d2):
    """Score, gradient (6) and Hessian (6,6) of the NDT score at pose (R, t), summed over K
    grids of one resolution (``_reference.grid_arrays``'s layout; K = 1: one level).

    Returns (score, gradient, hessian, points with a neighbour in the first grid). Per point
    the neighbour terms of every grid are gathered first, s = Σ w C q and
    P = Σ w (C - d2 (Cq)(Cq)^T) with w = d1 d2 exp(-d2/2 q^T C q); then gradient [s, z × s]
    and Hessian J^T P J + the second-derivative term are added once per point (J is the same
    for every neighbour). The terms are computed per block of ``SUB`` points: their
    neighbours' q and C are copied into columns first, so the loop computing C q and the
    exponentials (``_exp_neg``) has no branch and vectorises; the point sums then add each
    point's terms in neighbour order (the grids' in grid order)."""
    n = src.shape[0]
    ng = origins.shape[0]
    nchunks = (n + CHUNK - 1) // CHUNK
    part = np.zeros((nchunks, 29))
    inv_res = 1.0 / res
    radius2 = radius * radius
    longest = _longest_list(start)
    cap = max(SUB * ng * longest, 1)
    for c in prange(nchunks):
        buf = np.empty((13, cap))
        q0a, q1a, q2a = buf[0], buf[1], buf[2]
        cxa, cya, cza, cyya, cyza, czza = buf[3], buf[4], buf[5], buf[6], buf[7], buf[8]
        # per term: exp(-d2/2 q^T C q) (0 past the cap) and b = C q
        sca, s0a, s1a, s2a = buf[9], buf[10], buf[11], buf[12]
        zb = np.empty((SUB, 3))
        first = np.empty(SUB + 1, dtype=np.int64)
        seen0 = np.empty(SUB, dtype=np.int64)
        a0 = a1 = a2 = a3 = a4 = a5 = a6 = 0.0
        h00 = h01 = h02 = h03 = h04 = h05 = 0.0
        h11 = h12 = h13 = h14 = h15 = 0.0
        h22 = h23 = h24 = h25 = 0.0
        h33 = h34 = h35 = h44 = h45 = h55 = 0.0
        npts = 0.0
        i_end = min(n, (c + 1) * CHUNK)
        for i0 in range(c * CHUNK, i_end, SUB):
            m = min(SUB, i_end - i0)
            # gather: each point's neighbour terms of every grid, q = y - μ and C, in order
            ne = 0
            for li in range(m):
                i = i0 + li
                x0 = src[i, 0]
                x1 = src[i, 1]
                x2 = src[i, 2]
                z0 = R[0, 0] * x0 + R[0, 1] * x1 + R[0, 2] * x2
                z1 = R[1, 0] * x0 + R[1, 1] * x1 + R[1, 2] * x2
                z2 = R[2, 0] * x0 + R[2, 1] * x1 + R[2, 2] * x2
                zb[li, 0] = z0
                zb[li, 1] = z1
                zb[li, 2] = z2
                y0 = z0 + t[0]
                y1 = z1 + t[1]
                y2 = z2 + t[2]
                first[li] = ne
                seen0[li] = 0
                for g in range(ng):
                    bx = int(np.floor((y0 - origins[g, 0]) * inv_res))
                    by = int(np.floor((y1 - origins[g, 1]) * inv_res))
                    bz = int(np.floor((y2 - origins[g, 2]) * inv_res))
                    cell = _lookup_in(cell_keys, cell_vals, table_start[g],
                                      table_start[g + 1] - table_start[g], bx, by, bz)
                    if cell < 0:
                        continue
                    for j in range(start[cell], start[cell + 1]):
                        q0 = y0 - gauss[j, 0]
                        q1 = y1 - gauss[j, 1]
                        q2 = y2 - gauss[j, 2]
                        q0a[ne] = q0
                        q1a[ne] = q1
                        q2a[ne] = q2
                        cxa[ne] = gauss[j, 3]
                        cya[ne] = gauss[j, 4]
                        cza[ne] = gauss[j, 5]
                        cyya[ne] = gauss[j, 6]
                        cyza[ne] = gauss[j, 7]
                        czza[ne] = gauss[j, 8]
                        # RADIUS: a voxel whose mean is farther than the radius is not kept
                        ne += 1 if radius2 == 0.0 or q0 * q0 + q1 * q1 + q2 * q2 <= radius2 else 0
                    if g == 0:
                        seen0[li] = ne - first[li]
            first[m] = ne
            # the exponentials, one branch-free pass over the block's terms
            for e in range(ne):
                q0 = q0a[e]
                q1 = q1a[e]
                q2 = q2a[e]
                b0 = cxa[e] * q0 + cya[e] * q1 + cza[e] * q2
                b1 = cya[e] * q0 + cyya[e] * q1 + cyza[e] * q2
                b2 = cza[e] * q0 + cyza[e] * q1 + czza[e] * q2
                ex = 0.5 * d2 * (q0 * b0 + q1 * b1 + q2 * b2)
                ee = _exp_neg(min(max(ex, -700.0), _MAX_EXPONENT))
                # a neighbour this far out contributes nothing (the exponent cap)
                sca[e] = ee if ex <= _MAX_EXPONENT else 0.0
                s0a[e] = b0
                s1a[e] = b1
                s2a[e] = b2
            for li in range(m):
                if first[li + 1] == first[li]:
                    continue
                if seen0[li] > 0:
                    npts += 1.0
                sc = 0.0
                s0 = s1 = s2 = 0.0
                pxx = pxy = pxz = pyy = pyz = pzz = 0.0
                for e in range(first[li], first[li + 1]):
                    ee = sca[e]
                    b0 = s0a[e]
                    b1 = s1a[e]
                    b2 = s2a[e]
                    w = d1 * d2 * ee
                    wd = w * d2
                    sc += -d1 * ee
                    s0 += w * b0
                    s1 += w * b1
                    s2 += w * b2
                    pxx += w * cxa[e] - wd * b0 * b0
                    pxy += w * cya[e] - wd * b0 * b1
                    pxz += w * cza[e] - wd * b0 * b2
                    pyy += w * cyya[e] - wd * b1 * b1
                    pyz += w * cyza[e] - wd * b1 * b2
                    pzz += w * czza[e] - wd * b2 * b2
                if sc == 0.0:
                    continue
                z0 = zb[li, 0]
                z1 = zb[li, 1]
                z2 = zb[li, 2]
                a0 += sc
                # gradient: [s, z x s]
                a1 += s0
                a2 += s1
                a3 += s2
                a4 += z1 * s2 - z2 * s1
                a5 += z2 * s0 - z0 * s2
                a6 += z0 * s1 - z1 * s0
                # A = -[z]x ; PA = P @ A, columns of A: (0,-z2,z1), (z2,0,-z0), (-z1,z0,0)
                pa00 = -pxy * z2 + pxz * z1
                pa01 = pxx * z2 - pxz * z0
                pa02 = -pxx * z1 + pxy * z0
                pa10 = -pyy * z2 + pyz * z1
                pa11 = pxy * z2 - pyz * z0
                pa12 = -pxy * z1 + pyy * z0
                pa20 = -pyz * z2 + pzz * z1
                pa21 = pxz * z2 - pzz * z0
                pa22 = -pxz * z1 + pyz * z0
                # second-derivative term s^T Hx_ij = ½(s_i z_j + s_j z_i) - δ_ij (s·z)
                sz = s0 * z0 + s1 * z1 + s2 * z2
                h00 += pxx
                h01 += pxy
                h02 += pxz
                h03 += pa00
                h04 += pa01
                h05 += pa02
                h11 += pyy
                h12 += pyz
                h13 += pa10
                h14 += pa11
                h15 += pa12
                h22 += pzz
                h23 += pa20
                h24 += pa21
                h25 += pa22
                # A^T P A, (A^T)[i,:] = A[:,i]
                h33 += -z2 * pa10 + z1 * pa20 + s0 * z0 - sz
                h34 += -z2 * pa11 + z1 * pa21 + 0.5 * (s0 * z1 + s1 * z0)
                h35 += -z2 * pa12 + z1 * pa22 + 0.5 * (s0 * z2 + s2 * z0)
                h44 += z2 * pa01 - z0 * pa21 + s1 * z1 - sz
                h45 += z2 * pa02 - z0 * pa22 + 0.5 * (s1 * z2 + s2 * z1)
                h55 += -z1 * pa02 + z0 * pa12 + s2 * z2 - sz
        row = part[c]
        row[0] = a0
        row[1] = a1
        row[2] = a2
        row[3] = a3
        row[4] = a4
        row[5] = a5
        row[6] = a6
        row[7] = h00
        row[8] = h01
        row[9] = h02
        row[10] = h03
        row[11] = h04
        row[12] = h05
        row[13] = h11
        row[14] = h12
        row[15] = h13
        row[16] = h14
        row[17] = h15
        row[18] = h22
        row[19] = h23
        row[20] = h24
        row[21] = h25
        row[22] = h33
        row[23] = h34
        row[24] = h35
        row[25] = h44
        row[26] = h45
        row[27] = h55
        row[28] = npts
    tot = np.zeros(29)
    for c in range(nchunks):
        for j in range(29):
            tot[j] += part[c, j]
    grad = tot[1:7].copy()
    hess = np.empty((6, 6))
    k = 7
    for i in range(6):
        for j in range(i, 6):
            hess[i, j] = tot[k]
            hess[j, i] = tot[k]
            k += 1
    return tot[0], grad, hess, int(tot[28])


@njit(cache=True, parallel=True, fastmath={"contract"})
def score_metrics(src, R, t, res, radius, origins, table_start, cell_keys, cell_vals, start, gauss,
                  d1, d2):
    """Score and health figures at pose (R, t), no derivatives.

    Returns (score, nvtl_sum, points_with_neighbours, sq_dist_sum, lever2_sum, n_fit):
    nvtl_sum = Σ over points with a neighbour of the best single-voxel score; sq_dist_sum =
    Σ over those points of the squared distance to the nearest neighbour-voxel mean;
    lever2_sum = Σ over those points of |R x|²; n_fit = how many of those points have a
    best single-voxel likelihood exp(-d2/2 q^T C q) above ``FIT_LIKELIHOOD``. The arrays are
    :func:`score_derivatives`' (``_reference.grid_arrays``); only the first grid is scored. Per block of
    ``SUB`` points the exponents are gathered first, then their exponentials taken in one
    branch-free (vectorised) pass."""
    n = src.shape[0]
    nchunks = (n + CHUNK - 1) // CHUNK
    part = np.zeros((nchunks, 6))
    fit_score = -d1 * FIT_LIKELIHOOD
    inv_res = 1.0 / res
    radius2 = radius * radius
    o0, o1, o2 = origins[0, 0], origins[0, 1], origins[0, 2]
    size0 = table_start[1] - table_start[0]
    longest = _longest_list(start)
    cap = max(SUB * longest, 1)
    for c in prange(nchunks):
        buf = np.empty((3, cap))
        qqa, exa, sca = buf[0], buf[1], buf[2]
        lever = np.empty(SUB)
        first = np.empty(SUB + 1, dtype=np.int64)
        acc0 = acc1 = acc2 = acc3 = acc4 = acc5 = 0.0
        i_end = min(n, (c + 1) * CHUNK)
        for i0 in range(c * CHUNK, i_end, SUB):
            m = min(SUB, i_end - i0)
            ne = 0
            for li in range(m):
                i = i0 + li
                x0, x1, x2 = src[i, 0], src[i, 1], src[i, 2]
                z0 = R[0, 0] * x0 + R[0, 1] * x1 + R[0, 2] * x2
                z1 = R[1, 0] * x0 + R[1, 1] * x1 + R[1, 2] * x2
                z2 = R[2, 0] * x0 + R[2, 1] * x1 + R[2, 2] * x2
                lever[li] = z0 * z0 + z1 * z1 + z2 * z2
                y0 = z0 + t[0]
                y1 = z1 + t[1]
                y2 = z2 + t[2]
                first[li] = ne
                bx = int(np.floor((y0 - o0) * inv_res))
                by = int(np.floor((y1 - o1) * inv_res))
                bz = int(np.floor((y2 - o2) * inv_res))
                cell = _lookup_in(cell_keys, cell_vals, table_start[0], size0, bx, by, bz)
                if cell < 0:
                    continue
                for j in range(start[cell], start[cell + 1]):
                    q0 = y0 - gauss[j, 0]
                    q1 = y1 - gauss[j, 1]
                    q2 = y2 - gauss[j, 2]
                    qq = q0 * q0 + q1 * q1 + q2 * q2
                    b0 = gauss[j, 3] * q0 + gauss[j, 4] * q1 + gauss[j, 5] * q2
                    b1 = gauss[j, 4] * q0 + gauss[j, 6] * q1 + gauss[j, 7] * q2
                    b2 = gauss[j, 5] * q0 + gauss[j, 7] * q1 + gauss[j, 8] * q2
                    qqa[ne] = qq
                    exa[ne] = 0.5 * d2 * (q0 * b0 + q1 * b1 + q2 * b2)
                    # RADIUS: a voxel whose mean is farther than the radius is not kept
                    ne += 1 if radius2 == 0.0 or qq <= radius2 else 0
            first[m] = ne
            for e in range(ne):
                ex = exa[e]
                sc = -d1 * _exp_neg(min(max(ex, -700.0), _MAX_EXPONENT))
                sca[e] = sc if ex <= _MAX_EXPONENT else 0.0
            for li in range(m):
                if first[li + 1] == first[li]:
                    continue
                best = 0.0
                dmin = np.inf
                for e in range(first[li], first[li + 1]):
                    if qqa[e] < dmin:
                        dmin = qqa[e]
                    sc = sca[e]
                    acc0 += sc
                    if sc > best:
                        best = sc
                acc1 += best
                acc2 += 1.0
                acc3 += dmin
                acc4 += lever[li]
                if best > fit_score:
                    acc5 += 1.0
        row = part[c]
        row[0] = acc0
        row[1] = acc1
        row[2] = acc2
        row[3] = acc3
        row[4] = acc4
        row[5] = acc5
    tot = np.zeros(6)
    for c in range(nchunks):
        for j in range(6):
            tot[j] += part[c, j]
    return tot[0], tot[1], int(tot[2]), tot[3], tot[4], int(tot[5])
