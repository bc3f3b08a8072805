"""The range crop of a scan before registration, and the tally of what it removed.

Returns nearer than a minimum range are the body the sensor is mounted on (a vehicle's roof,
a mast's bracket), which moves with the sensor and would pull every registration towards
"no motion"; returns beyond a maximum range are too sparse and noisy to register. A fixed
minimum range suits a sensor whose returns lie tens of metres away, but a short-range sensor
(a dome LiDAR in a yard or a hall) has most of its returns within a metre, and for it the
near returns *are* the scene. So the cut scales with the scan: it is the smaller of the
configured minimum range and ``min_range_ratio`` times the scan's own median range. A scan
whose median return is more than ``min_range / min_range_ratio`` away (4 m with the defaults)
is cut at the configured range; a scan of a small space is cut at a quarter of its typical
range, which keeps its structure and still drops returns off the sensor's own housing.

:class:`CropTally` adds the removed points up per filter over a run and warns, once per
filter, when a filter removes most of a scan.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = ["RangeCrop", "range_crop", "CropTally", "FILTERS"]

log = logging.getLogger(__name__)

#: the filters of :func:`range_crop`, in the order they apply
FILTERS = ("non_finite", "near", "far")


@dataclass(frozen=True)
class RangeCrop:
    """Which points of a scan :func:`range_crop` keeps and how many each filter removed.

    ``keep``: (N,) bool (None when only the counts are known); ``min_range_m``: the minimum
    range applied to this scan (m); ``removed``: points removed per filter (:data:`FILTERS`),
    each point counted once, by the first filter that removes it; ``points_in``: N."""

    keep: np.ndarray | None
    min_range_m: float
    removed: dict[str, int]
    points_in: int


def range_crop(points_xyz: np.ndarray, min_range_m: float, max_range_m: float,
               min_range_ratio: float | None) -> RangeCrop:
    """The points of a scan within range (see the module docstring).

    Parameters
    ----------
    points_xyz
        (N, 3) float points, sensor frame (m).
    min_range_m
        The minimum range (m) for a scan that sees far enough.
    max_range_m
        The maximum range (m).
    min_range_ratio
        The minimum range is at most this times the scan's median range (of its finite
        points); None: always ``min_range_m``.

    Returns
    -------
    RangeCrop
        The kept points' mask, the minimum range applied and the points removed per filter.
    """
    pts = np.asarray(points_xyz, dtype=np.float64).reshape(-1, 3)
    x, y, z = pts[:, 0], pts[:, 1], pts[:, 2]
    # np.linalg.norm(pts, axis=1)'s operations in its order (the same bits), without its
    # reduction over a 3-wide axis, which costs several times more
    r = np.sqrt(x * x + y * y + z * z)
    finite = np.isfinite(r)
    lo = float(min_range_m)
    n_fin = int(np.count_nonzero(finite))
    if min_range_ratio is not None and n_fin:
        lo = min(lo, _median_cut(r, finite, n_fin, lo, float(min_range_ratio)))
    near = finite & (r < lo)
    far = finite & (r > max_range_m)
    keep = finite & ~near & ~far
    removed = {"non_finite": int((~finite).sum()), "near": int(near.sum()), "far": int(far.sum())}
    return RangeCrop(keep, lo, removed, len(pts))


def _median_cut(r: np.ndarray, finite: np.ndarray, n_fin: int, lo: float, ratio: float) -> float:
    """``ratio`` times the median of the finite ranges, or ``lo`` itself when that product is
    surely at least ``lo`` (the smaller is all :func:`range_crop` takes): the middle values
    are then at or beyond ``lo / ratio`` (a margin above round-off), which a count of the
    ranges below it tells without sorting."""
    if ratio > 0 and math.isfinite(lo) and lo > 0:
        bound = lo / ratio * (1.0 + 1e-12)
        if np.count_nonzero(r < bound) <= (n_fin - 1) // 2:  # both middle values >= bound
            return lo
    return ratio * float(np.median(r[finite]))


@dataclass
class CropTally:
    """Points removed per filter over a run; warns once per filter when one removes most of a
    scan (``fields``: the config field behind each filter, named in the warning)."""

    fields: dict[str, str]
    points_in: int = 0
    removed: dict[str, int] = field(default_factory=lambda: dict.fromkeys(FILTERS, 0))
    #: frames in which a filter removed more than half of the points
    mostly_removed: dict[str, int] = field(default_factory=lambda: dict.fromkeys(FILTERS, 0))
    min_range_m: list[float] = field(default_factory=list)
    _warned: set[str] = field(default_factory=set)

    def add(self, crop: RangeCrop, where: str = "", *, warn: bool = True) -> None:
        """Count one scan's crop (``where``: the scan, for the warning; ``warn`` False: only
        count, as when a resumed run recounts the frames before it)."""
        n = crop.points_in
        self.points_in += n
        self.min_range_m.append(crop.min_range_m)
        for name, k in crop.removed.items():
            self.removed[name] += k
            if not (n and k > 0.5 * n):
                continue
            self.mostly_removed[name] += 1
            if warn and name not in self._warned:
                self._warned.add(name)
                log.warning("%s%d of %d points (%.0f %%) removed by %s; the summary counts the "
                            "points each filter removed", f"{where}: " if where else "", k, n,
                            100.0 * k / n, self._what(name, crop.min_range_m))

    def _what(self, name: str, min_range_m: float) -> str:
        if name == "near":
            return f"the minimum range {min_range_m:.3g} m ({self.fields['near']})"
        if name == "far":
            return f"the maximum range ({self.fields['far']})"
        return "being NaN or infinite"

    def summary(self) -> dict[str, Any]:
        """``summary.json``'s ``filters`` entry."""
        mr = np.asarray(self.min_range_m, dtype=float)
        return {"points_in": self.points_in, "removed": dict(self.removed),
                "frames_mostly_removed": dict(self.mostly_removed),
                "min_range_m": ({"min": float(mr.min()), "median": float(np.median(mr)),
                                 "max": float(mr.max())} if len(mr) else None)}
