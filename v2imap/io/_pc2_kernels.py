"""numba kernel for PointCloud2 decoding: x y z float32 → float64 (N,3) and the finite mask in
one pass over the point buffer. ``pointcloud2._xyz_float64`` is its plain-numpy twin (a test
compares them)."""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["xyz_f32_to_f64", "count_nonfinite_f32"]


@njit(cache=True, nogil=True)
def _xyz_kernel(words: np.ndarray, n: int, step: int, ox: int, oy: int, oz: int,
                out: np.ndarray, finite: np.ndarray) -> int:
    bad = 0
    for i in range(n):
        base = i * step
        x = np.float64(words[base + ox])
        y = np.float64(words[base + oy])
        z = np.float64(words[base + oz])
        out[i, 0] = x
        out[i, 1] = y
        out[i, 2] = z
        ok = np.isfinite(x) and np.isfinite(y) and np.isfinite(z)
        finite[i] = ok
        if not ok:
            bad += 1
    return bad


def xyz_f32_to_f64(buf: np.ndarray, n: int, point_step: int, offsets: tuple[int, int, int]
                   ) -> tuple[np.ndarray, np.ndarray, int] | None:
    """(xyz float64 (n,3), finite mask, count of non-finite points), or None when the layout is
    not 4-byte aligned little-endian float32 (the caller then uses numpy)."""
    if point_step % 4 or any(o % 4 for o in offsets) or buf.dtype != np.uint8:
        return None
    usable = (len(buf) // 4) * 4
    words = buf[:usable].view("<f4")
    step = point_step // 4
    ox, oy, oz = (o // 4 for o in offsets)
    if n and (n - 1) * step + max(ox, oy, oz) >= len(words):
        return None
    out = np.empty((n, 3), dtype=np.float64)
    finite = np.empty(n, dtype=np.bool_)
    bad = _xyz_kernel(words, n, step, ox, oy, oz, out, finite)
    return out, finite, int(bad)


@njit(cache=True, nogil=True)  # extract's writer threads run it beside the reader
def _nonfinite_kernel(bits: np.ndarray, n: int, step: int, ox: int, oy: int, oz: int) -> int:
    # a float32 is NaN or +-Inf exactly when its 8 exponent bits are all ones: integer masks,
    # no branches, so the loop runs at memory speed
    m = np.uint32(0x7F800000)
    bad = 0
    for i in range(n):
        base = i * step
        e = max(bits[base + ox] & m, bits[base + oy] & m, bits[base + oz] & m)
        bad += e == m
    return bad


def count_nonfinite_f32(buf: np.ndarray, n: int, point_step: int,
                        offsets: tuple[int, int, int]) -> int | None:
    """How many points have a NaN/Inf float32 coordinate (None: layout not aligned)."""
    if point_step % 4 or any(o % 4 for o in offsets) or buf.dtype != np.uint8:
        return None
    words = buf[: (len(buf) // 4) * 4].view("<u4")
    step = point_step // 4
    ox, oy, oz = (o // 4 for o in offsets)
    if n and (n - 1) * step + max(ox, oy, oz) >= len(words):
        return None
    return int(_nonfinite_kernel(words, n, step, ox, oy, oz))
