"""numba kernels of v2imap.detect.iou (rotated-rectangle intersection areas).

Each rectangle is given by its 4 corners in counter-clockwise order; the intersection of two
convex quadrilaterals is found by Sutherland-Hodgman clipping (inclusive inside test, so
with a 1e-9 m tolerance, so coincident edges and identical boxes give the exact area) and measured by the shoelace
formula, all in float64.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange


@njit(cache=True, inline="always")
def _clip_area(ca: np.ndarray, cb: np.ndarray, buf_a: np.ndarray, buf_b: np.ndarray) -> float:
    # subject polygon = rectangle a, clipped by the 4 edges of rectangle b
    n = 4
    for k in range(4):
        buf_a[k, 0] = ca[k, 0]
        buf_a[k, 1] = ca[k, 1]
    for e in range(4):
        px = cb[e, 0]
        py = cb[e, 1]
        qx = cb[(e + 1) % 4, 0]
        qy = cb[(e + 1) % 4, 1]
        ex = qx - px
        ey = qy - py
        # points within 1e-9 m of the edge line count as on it: without this tolerance a box
        # clipped by its own copy loses vertices to rounding (the reference's P1 failure)
        tol = 1e-9 * np.sqrt(ex * ex + ey * ey)
        m = 0
        for k in range(n):
            sx = buf_a[k, 0]
            sy = buf_a[k, 1]
            tx = buf_a[(k + 1) % n, 0]
            ty = buf_a[(k + 1) % n, 1]
            ds = ex * (sy - py) - ey * (sx - px)
            dt = ex * (ty - py) - ey * (tx - px)
            if ds >= -tol:
                buf_b[m, 0] = sx
                buf_b[m, 1] = sy
                m += 1
            if (ds > tol and dt < -tol) or (ds < -tol and dt > tol):
                f = ds / (ds - dt)
                buf_b[m, 0] = sx + f * (tx - sx)
                buf_b[m, 1] = sy + f * (ty - sy)
                m += 1
        n = m
        if n < 3:
            return 0.0
        for k in range(n):
            buf_a[k, 0] = buf_b[k, 0]
            buf_a[k, 1] = buf_b[k, 1]
    area = 0.0
    for k in range(n):
        j = (k + 1) % n
        area += buf_a[k, 0] * buf_a[j, 1] - buf_a[j, 0] * buf_a[k, 1]
    return 0.5 * area if area > 0.0 else 0.0


@njit(cache=True)
def _row(i, corners_a, corners_b, ctr_a, ctr_b, rad_a, rad_b, valid_a, valid_b, out, buf_a, buf_b):
    for j in range(corners_b.shape[0]):
        if not (valid_a[i] and valid_b[j]):
            out[i, j] = 0.0
            continue
        dx = ctr_a[i, 0] - ctr_b[j, 0]
        dy = ctr_a[i, 1] - ctr_b[j, 1]
        r = rad_a[i] + rad_b[j]
        if dx * dx + dy * dy >= r * r:
            out[i, j] = 0.0
            continue
        out[i, j] = _clip_area(corners_a[i], corners_b[j], buf_a, buf_b)


@njit(cache=True)
def inter_area_serial(corners_a, corners_b, ctr_a, ctr_b, rad_a, rad_b, valid_a, valid_b):
    out = np.zeros((corners_a.shape[0], corners_b.shape[0]))
    buf_a = np.empty((16, 2))
    buf_b = np.empty((16, 2))
    for i in range(corners_a.shape[0]):
        _row(i, corners_a, corners_b, ctr_a, ctr_b, rad_a, rad_b, valid_a, valid_b, out, buf_a, buf_b)
    return out


@njit(cache=True, parallel=True)
def inter_area_parallel(corners_a, corners_b, ctr_a, ctr_b, rad_a, rad_b, valid_a, valid_b):
    out = np.zeros((corners_a.shape[0], corners_b.shape[0]))
    for i in prange(corners_a.shape[0]):
        buf_a = np.empty((16, 2))
        buf_b = np.empty((16, 2))
        _row(i, corners_a, corners_b, ctr_a, ctr_b, rad_a, rad_b, valid_a, valid_b, out, buf_a, buf_b)
    return out


@njit(cache=True)
def inter_area_grouped(corners_a, corners_b, ctr_a, ctr_b, rad_a, rad_b, valid_a, valid_b,
                       off_a, off_b, out_off):
    """Per-group blocks: group g pairs rows off_a[g]:off_a[g+1] with off_b[g]:off_b[g+1];
    block g is written row-major at out[out_off[g]:out_off[g+1]]."""
    out = np.zeros(out_off[-1])
    buf_a = np.empty((16, 2))
    buf_b = np.empty((16, 2))
    for g in range(off_a.shape[0] - 1):
        nb = off_b[g + 1] - off_b[g]
        base = out_off[g]
        for ii in range(off_a[g + 1] - off_a[g]):
            i = off_a[g] + ii
            for jj in range(nb):
                j = off_b[g] + jj
                if not (valid_a[i] and valid_b[j]):
                    continue
                dx = ctr_a[i, 0] - ctr_b[j, 0]
                dy = ctr_a[i, 1] - ctr_b[j, 1]
                r = rad_a[i] + rad_b[j]
                if dx * dx + dy * dy >= r * r:
                    continue
                out[base + ii * nb + jj] = _clip_area(corners_a[i], corners_b[j], buf_a, buf_b)
    return out
