"""Box fitting: an oriented, classified 3D box per cluster of points (level map frame).

:func:`fit_lshape` finds the heading (search over headings, closeness criterion);
:func:`classify_size` names the class from the visible extent; :func:`box_from_cluster` puts
the bottom on the ground, the top at the highest point and completes a partly seen car or van
to the class's prior size away from the sensor (the visible faces are the near ones), choosing
among the completions by the free space the scan saw.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from v2imap.core.boxes import Box3D
from v2imap.detect.background_config import BackgroundConfig
from v2imap.detect.free_space import FreeSpace

__all__ = ["ClassPrior", "CLASS_PRIORS", "VEHICLES", "MAX_VISIBLE", "fit_lshape", "classify_size",
           "box_from_cluster", "static_vehicle", "cabin_profile", "profile_of_tops", "slice_tops", "inside_box", "points_over_top"]


@dataclass(frozen=True)
class ClassPrior:
    """Typical size (l, w, h) of a class, used to complete partly seen objects."""

    length: float
    width: float
    height: float


CLASS_PRIORS: dict[str, ClassPrior] = {
    "Car": ClassPrior(4.4, 1.85, 1.5),
    "Van": ClassPrior(5.2, 2.0, 2.2),
    "Truck": ClassPrior(8.7, 2.5, 3.3),
    "Pedestrian": ClassPrior(0.6, 0.6, 1.75),
    "Cyclist": ClassPrior(1.8, 0.6, 1.7),
}

VEHICLES = ("Car", "Van", "Truck")

# largest visible (length, width) of one vehicle of each class
MAX_VISIBLE = {"Car": (5.3, 2.15), "Van": (6.0, 2.4), "Truck": (14.0, 2.8)}


def fit_lshape(points_xy: np.ndarray, step_deg: float = 1.0, d0: float = 0.01,
               max_points: int = 400, area_ratio: float = 1.1,
               headings: np.ndarray | None = None) -> tuple[float, np.ndarray, np.ndarray]:
    """Search-based rectangle fitting with the closeness criterion (Zhang et al., 2017).

    Returns the heading ``theta`` in [0, π/2) and the rectangle's extents along the heading
    axes ``e1 = (cos θ, sin θ)``, ``e2 = (-sin θ, cos θ)``: ``(min1, max1)``, ``(min2, max2)``."""
    pts = np.asarray(points_xy, dtype=np.float64)
    if len(pts) > max_points:  # a fixed subsample keeps big clusters cheap and deterministic
        pts = pts[np.linspace(0, len(pts) - 1, max_points).astype(int)]
    thetas = (np.radians(np.arange(0.0, 90.0, step_deg)) if headings is None
              else np.mod(np.asarray(headings, dtype=np.float64).reshape(-1), np.pi / 2))
    c, s = np.cos(thetas), np.sin(thetas)
    c1 = pts[:, 0:1] * c + pts[:, 1:2] * s          # (N, A)
    c2 = -pts[:, 0:1] * s + pts[:, 1:2] * c
    d1 = np.minimum(c1.max(axis=0) - c1, c1 - c1.min(axis=0))
    d2 = np.minimum(c2.max(axis=0) - c2, c2 - c2.min(axis=0))
    score = (1.0 / np.maximum(np.minimum(d1, d2), d0)).sum(axis=0)
    best = int(np.argmax(score))
    # Points that fill the footprint (a roof seen from a mast) are no L: there the closeness
    # criterion can lock onto a few edge points at a wrong heading, and the smallest
    # enclosing rectangle is the better estimate. Take it when it is clearly smaller.
    area = np.ptp(c1, axis=0) * np.ptp(c2, axis=0)
    best_area = int(np.argmin(area))
    if area[best] > area_ratio * area[best_area]:
        best = best_area
    theta = float(thetas[best])
    e1 = np.array([np.cos(theta), np.sin(theta)])
    e2 = np.array([-np.sin(theta), np.cos(theta)])
    full = np.asarray(points_xy, dtype=np.float64)
    p1, p2 = full @ e1, full @ e2
    return theta, np.array([p1.min(), p1.max()]), np.array([p2.min(), p2.max()])


def classify_size(length: float, width: float, height: float) -> str | None:
    """Class of a visible extent (``length >= width``); ``None`` when it fits no class.

    The rules accept partly seen objects (a car's side alone is long and thin) and reject
    walls, poles and tree crowns by their proportions."""
    if height < 0.5 or height > 4.6:
        return None
    if length < 1.1 and width < 1.1:
        if 1.0 <= height <= 2.1:
            return "Pedestrian"
        return "Car" if (length > 0.6 and 0.8 <= height <= 1.8) else None
    if length <= 2.4 and width < 1.0 and 1.6 < height <= 2.1:
        return "Cyclist"
    if width > 3.2 or length > 16.0:
        return None
    if length > 6.5 or height > 2.7:
        if length >= 4.0 and length / max(width, 0.1) >= 1.6 and height >= 2.0:
            return "Truck"
        return None
    if height > 1.9 or length > 5.4:
        return "Van" if width <= 2.6 else None
    if width <= 2.4 and (height >= 0.8 or (height >= 0.6 and length >= 3.0 and width >= 1.2)):
        # (a far car's lower body seen as a full L, its roof ring apart: a car's footprint
        # on both axes makes up for a low visible top)
        return "Car"
    return None


def box_from_cluster(pts: np.ndarray, ground_z: float, sensor_xy: np.ndarray,
                     options: BackgroundConfig, free: FreeSpace | None = None,
                     headings: np.ndarray | None = None, axis: float | None = None,
                     parked: bool = False) -> Box3D | None:
    """The classified, completed box of one cluster, or ``None`` when it is no object.

    Parameters
    ----------
    pts
        ``(N, 3)`` float, the cluster's points in the level map frame (z up).
    ground_z
        Ground height under the cluster (m).
    sensor_xy
        ``(2,)`` the sensor's position in the same frame.
    options
        The detector's config.
    free
        Free space of the scan, to choose among completions; ``None``: heuristics alone.
    headings
        Headings (rad) to search instead of the full 0..90 deg sweep.
    axis
        A heading (mod 180 deg) the box's length must lie along (a neighbour's axis).
    parked
        The cluster is of map points (a parked vehicle).

    Returns
    -------
    Box3D or None
        Frame ``"map"`` is not set here: the box is in the frame of ``pts``; ``extra`` holds
        ``num_points``, ``visible_lw`` and ``centroid_xy``.
    """
    fp = _classified_footprint(pts, ground_z, options, headings)
    if fp is None:
        return None
    visible = (float(fp.ext1), float(fp.ext2))
    rel = pts[:, 2] - ground_z
    fp.label = _people_or_car(fp.label, pts, rel, fp.e1, fp.e2, fp.ext1, fp.ext2, fp.height)
    if options.box_fit.complete_partial:
        _complete_to_prior(fp, pts, rel, sensor_xy, ground_z, options, free, axis, parked)
    centre_xy = fp.e1 * (fp.min1 + fp.max1) / 2 + fp.e2 * (fp.min2 + fp.max2) / 2
    centre = np.array([centre_xy[0], centre_xy[1], ground_z + fp.height / 2])
    yaw = float(np.arctan2(np.sin(fp.theta), np.cos(fp.theta)))
    n = len(pts)
    extra = {"num_points": n, "visible_lw": visible, "centroid_xy": pts[:, :2].mean(axis=0).tolist()}
    if parked:
        # a cluster of map points is a vehicle only on the evidence of its body (static_vehicle)
        extra["cabin_profile"] = cabin_profile(pts, ground_z, yaw)
    # num_points in the score so that well-seen objects rank first in the AP curve
    return Box3D(centre, np.array([fp.ext1, fp.ext2, fp.height]), yaw, fp.label,
                 float(n / (n + options.box_fit.score_points)), extra=extra)


@dataclass
class _Footprint:
    """A cluster's oriented footprint: heading ``theta`` with axes ``e1`` (along the length)
    and ``e2``, extents ``[min1, max1]`` along ``e1`` and ``[min2, max2]`` along ``e2``
    (``ext1``, ``ext2`` their lengths), the box height above the ground and the size class."""

    label: str
    theta: float
    min1: float
    max1: float
    min2: float
    max2: float
    ext1: float
    ext2: float
    height: float
    e1: np.ndarray
    e2: np.ndarray


def _classified_footprint(pts: np.ndarray, ground_z: float, options: BackgroundConfig,
                          headings: np.ndarray | None) -> _Footprint | None:
    """The L-shape fit of a cluster with its heading along the longer visible extent, and its
    class by size; ``None`` when it is taller than any vehicle or has no class."""
    theta, (min1, max1), (min2, max2) = fit_lshape(pts[:, :2], options.box_fit.heading_step_deg,
                                                   headings=headings)
    top = float(pts[:, 2].max())
    height = top - ground_z
    if height > options.ground.max_height - 0.25:
        return None  # cut by the height window: taller than any vehicle (a tree, a facade)
    ext1, ext2 = max1 - min1, max2 - min2
    # Heading along the longer visible extent.
    if ext2 > ext1:
        theta += np.pi / 2
        min1, max1, min2, max2 = min2, max2, -max1, -min1
        ext1, ext2 = ext2, ext1
    label = classify_size(ext1, ext2, height)
    if (label in ("Pedestrian", "Cyclist") and ext1 > 1.2 and height <= 1.9
            and float(pts[:, 2].min()) > top - 0.3):
        # every point within a hand's breadth of the top, over more than a person's length:
        # a scan line across a car's roof (a rider's head and shoulders are not a metre long)
        label = "Car"
    if label is None:
        return None
    e1 = np.array([np.cos(theta), np.sin(theta)])
    e2 = np.array([-np.sin(theta), np.cos(theta)])
    return _Footprint(label, theta, min1, max1, min2, max2, ext1, ext2, height, e1, e2)


def _complete_to_prior(fp: _Footprint, pts: np.ndarray, rel: np.ndarray,
                       sensor_xy: np.ndarray, ground_z: float, options: BackgroundConfig,
                       free: FreeSpace | None, axis: float | None, parked: bool) -> None:
    """Grow a partly seen object in place towards its class prior, away
    from the sensor: a car or van by the best of its completions (free space), a person or
    cyclist on both axes, a truck across its length; a car whose roof was not seen takes the
    prior height."""
    label = fp.label
    if label == "Car" and fp.height < 1.3:
        # the roof was not seen (far, or hidden behind another vehicle): the prior height
        # is a better guess than the highest visible point
        fp.height = CLASS_PRIORS["Car"].height
    if label in ("Car", "Van"):
        extents = (fp.min1, fp.max1, fp.min2, fp.max2)
        cands = _vehicle_completions(pts, rel, fp.height, sensor_xy, fp.theta, extents,
                                     CLASS_PRIORS[label], options, axis, parked)
        if cands:
            _, fp.theta, (fp.min1, fp.max1), (fp.min2, fp.max2), fp.e1, fp.e2 = \
                _best_completion(cands, free, ground_z, fp.height)
        fp.ext1, fp.ext2 = fp.max1 - fp.min1, fp.max2 - fp.min2
    elif label in ("Pedestrian", "Cyclist"):
        prior = CLASS_PRIORS[label]
        s1, s2 = float(sensor_xy @ fp.e1), float(sensor_xy @ fp.e2)
        fp.min1, fp.max1 = _grow(fp.min1, fp.max1, prior.length * 0.8, s1)
        fp.min2, fp.max2 = _grow(fp.min2, fp.max2, prior.width * 0.8, s2)
        fp.ext1, fp.ext2 = fp.max1 - fp.min1, fp.max2 - fp.min2
    elif label == "Truck":
        s2 = float(sensor_xy @ fp.e2)
        fp.min2, fp.max2 = _grow(fp.min2, fp.max2, CLASS_PRIORS["Truck"].width, s2,
                                 pts[:, :2] @ fp.e2, rel, fp.height)
        fp.ext2 = fp.max2 - fp.min2


def _people_or_car(label: str, pts: np.ndarray, rel: np.ndarray, e1: np.ndarray, e2: np.ndarray,
                   ext1: float, ext2: float, height: float) -> str:
    """A small "Car" whose upper part is narrow is a cyclist or a pedestrian."""
    p1 = pts[:, :2] @ e1
    upper = rel > 0.55 * height
    upper_ratio = float(np.ptp(p1[upper]) / max(ext1, 1e-6)) if upper.sum() >= 2 else 0.0
    if label == "Car" and ext1 <= 2.4 and ext2 < 1.0 and height >= 1.3 and upper_ratio < 0.5:
        # A short, thin, tall object whose upper part is narrow: a rider over a bicycle, not
        # the solid front of a car (whose windscreen spans nearly its full width).
        label = "Cyclist"
    if label == "Car" and ext1 <= 2.6 and height >= 1.3 and upper.sum() >= 2:
        p2 = pts[:, :2] @ e2
        if max(np.ptp(p1[upper]), np.ptp(p2[upper])) < 0.8:
            # people: the upper body is narrow in every direction; a car's cabin is not
            label = "Cyclist" if ext1 > 1.2 else "Pedestrian"
    return label


def _vehicle_completions(pts: np.ndarray, rel: np.ndarray, height: float, sensor_xy: np.ndarray,
                         theta: float, extents: tuple[float, float, float, float],
                         prior: ClassPrior, options: BackgroundConfig, axis: float | None,
                         parked: bool) -> list[tuple]:
    """Candidate completions of a car or van: ``(penalty, heading, (lo1, hi1), (lo2, hi2), f1, f2)``.

    Both headings where the visible extents fit the class, and both growth directions per
    axis. The preferred one follows the heuristics (a short thin face is a front; keep real /
    near edges) and has no penalty; free space decides otherwise (:func:`_best_completion`)."""
    min1, max1, min2, max2 = extents
    ext1, ext2 = max1 - min1, max2 - min2
    front_view = ext1 < prior.width + 0.35 and ext2 < 1.0
    cands = []
    for turn in (False, True):
        if turn:
            t = theta + np.pi / 2
            a1, b1, a2, b2 = min2, max2, -max1, -min1
        else:
            t, a1, b1, a2, b2 = theta, min1, max1, min2, max2
        if (b2 - a2) > prior.width + 0.4 or (turn and (b1 - a1) > prior.length + 0.4):
            continue  # this heading does not fit the class (longer than the prior is kept)
        if axis is not None and abs(np.angle(np.exp(2j * (t - axis)))) > 0.1:
            continue  # the length lies along the given axis (a neighbour's, mod 180 deg)
        f1 = np.array([np.cos(t), np.sin(t)])
        f2 = np.array([-np.sin(t), np.cos(t)])
        q1, q2 = pts[:, :2] @ f1, pts[:, :2] @ f2
        s1, s2 = float(sensor_xy @ f1), float(sensor_xy @ f2)
        pref1 = _grow(a1, b1, prior.length, s1, q1, rel, height)
        pref2 = _grow(a2, b2, prior.width, s2, q2, rel, height)
        opts1 = {pref1, _flip(a1, b1, prior.length, pref1)}
        if (options.box_fit.centre_roof and parked and float(rel.min()) > float(rel.max()) - 0.3
                and _roof_only(a1, b1, prior.length, q1, rel, height)):
            # no end of the visible points is a vertical face: they are the cabin's top
            # (one ring over the windscreen and roof of a far car seen from a mast), and
            # bonnet and boot lie beyond them on both sides, lower: one end between two
            # rings, the other in the car's own shadow. Neither end was seen, so free
            # space cannot place it; the body is centred on its top. (Map points only: a
            # parked car has this scan alone; a moving one's track carries its extent.)
            mid = (a1 + b1) / 2
            pref1 = (mid - prior.length / 2, mid + prior.length / 2)
            opts1 = {pref1, (a1, a1 + prior.length), (b1 - prior.length, b1)}
        opts2 = {pref2, _flip(a2, b2, prior.width, pref2)}
        for g1 in opts1:
            for g2 in opts2:
                penalty = 0.0 if (turn == front_view) else 0.015
                penalty += (0.0 if g1 == pref1 else 0.01) + (0.0 if g2 == pref2 else 0.01)
                cands.append((penalty, t, g1, g2, f1, f2))
    return cands


def _best_completion(cands: list[tuple], free: FreeSpace | None, ground_z: float,
                     height: float) -> tuple:
    """The completion with the least seen free space plus penalty (the least penalty without
    free space): a box whose footprint covers ground the sensor saw is wrong (the ground
    under a car is in its own shadow)."""
    if free is None or len(cands) <= 1:
        return min(cands, key=lambda c: c[0])
    scored = []
    for c in cands:
        penalty, t, g1, g2, f1, f2 = c
        centre = f1 * (g1[0] + g1[1]) / 2 + f2 * (g2[0] + g2[1]) / 2
        scored.append((free.fraction(centre, t, g1[1] - g1[0], g2[1] - g2[0],
                                     ground_z=ground_z, height=height) + penalty, c))
    return min(scored, key=lambda sc: sc[0])[1]


def static_vehicle(box: Box3D, min_visible: float = 1.5, min_step: float = 0.0,
                   max_roof_share: float = 1.0, profile_length: float = 0.0) -> bool:
    """A cluster of map points reported as a parked vehicle: car, van or truck, with visible
    extents no larger than the class allows and, with ``min_step`` > 0, the body of a vehicle
    along its length (:func:`cabin_profile`: the top spans at most ``max_roof_share`` of the
    seen length and an end lies ``min_step`` or more below it), judged only on clusters seen
    over at least ``profile_length`` (a vehicle seen end-on or half hidden shows no profile
    and is kept). Skips, kiosks, containers, bus shelters and bushes have a vehicle's extents
    but a flat or round top."""
    if box.label not in ("Car", "Van", "Truck"):
        return False
    if box.label == "Truck" and box.size_lwh[2] > 4.0:
        return False
    length, width = box.extra["visible_lw"]
    lmax, wmax = MAX_VISIBLE[box.label]
    if not (min_visible <= length <= lmax and width <= wmax):
        return False
    if min_step > 0 and "cabin_profile" in box.extra and length >= profile_length:
        step, roof_share = box.extra["cabin_profile"]
        return step >= min_step and roof_share <= max_roof_share
    return True


def cabin_profile(pts: np.ndarray, ground_z: float, yaw: float, band: float = 0.15,
                  slice_len: float = 0.4) -> tuple[float, float]:
    """The height profile of a cluster along its length: ``(step, roof_share)``.

    The points ``(N, 3)`` (level frame, z up) are cut into ``slice_len`` slices along the
    heading ``yaw``; ``roof_share`` is the share of the slices whose highest point lies within
    ``band`` of the cluster's top, ``step`` how far the highest point of the lower end slice
    lies below the top (m). A vehicle's cabin is shorter than its body — bonnet and boot
    (a van's bonnet, a truck's cab before its box) are lower than the roof —, so a vehicle
    seen along its length has a step and a roof over part of it; a cluster seen over less
    than two slices has no profile (step 0, share 1)."""
    return profile_of_tops(slice_tops(pts, ground_z, yaw, slice_len), band)


def profile_of_tops(tops: np.ndarray, band: float = 0.15) -> tuple[float, float]:
    """:func:`cabin_profile` from the slices' tops (:func:`slice_tops`)."""
    if len(tops) < 2:
        return 0.0, 1.0
    top = float(tops.max())
    return top - float(min(tops[0], tops[-1])), float(np.mean(tops >= top - band))


def slice_tops(pts: np.ndarray, ground_z: float, yaw: float, slice_len: float = 0.4) -> np.ndarray:
    """The highest point's height above ``ground_z`` of each ``slice_len`` slice along the
    heading ``yaw`` that holds a point of ``pts`` ``(N, 3)``, in order along it."""
    p = np.asarray(pts, dtype=np.float64).reshape(-1, 3)
    if len(p) == 0:
        return np.zeros(0)
    u = p[:, :2] @ np.array([np.cos(yaw), np.sin(yaw)])
    n = max(int(np.ceil(np.ptp(u) / slice_len)), 1)
    k = np.minimum(((u - u.min()) / slice_len).astype(np.int64), n - 1)
    top_per = np.full(n, -np.inf)
    np.maximum.at(top_per, k, p[:, 2] - ground_z)
    return top_per[np.isfinite(top_per)]


def inside_box(box: Box3D, pts_xy: np.ndarray, margin: float) -> np.ndarray:
    """True where a BEV point ``(N, 2)`` lies inside the box's footprint grown by ``margin``."""
    c, s = np.cos(box.yaw), np.sin(box.yaw)
    d = pts_xy - box.center_xyz[:2]
    u = d[:, 0] * c + d[:, 1] * s
    v = -d[:, 0] * s + d[:, 1] * c
    return (np.abs(u) <= box.size_lwh[0] / 2 + margin) & (np.abs(v) <= box.size_lwh[1] / 2 + margin)


def points_over_top(box: Box3D, points: np.ndarray, low: float, high: float) -> int:
    """How many ``points`` ``(N, 3)`` (z up) lie over ``box``'s footprint shrunk by 0.1 m, from
    ``low`` to ``high`` (m) above its top: what stands right over a box."""
    top = box.center_xyz[2] + box.size_lwh[2] / 2
    near = (points[:, 2] > top + low) & (points[:, 2] <= top + high)
    if not near.any():
        return 0
    return int(np.count_nonzero(inside_box(box, points[near, :2], -0.1)))



def _flip(lo: float, hi: float, target: float, chosen: tuple[float, float]) -> tuple[float, float]:
    """The other growth direction of :func:`_grow`."""
    if hi - lo >= target:
        return chosen
    return (hi - target, hi) if chosen == (lo, lo + target) else (lo, lo + target)



def _grow(lo: float, hi: float, target: float, sensor: float, proj: np.ndarray | None = None,
          rel: np.ndarray | None = None, height: float = 0.0) -> tuple[float, float]:
    """Grow an interval to ``target``, keeping one edge fixed: the edge that is a real side
    of the object (its points reach down towards the ground: a vertical face, not the end
    of a roof or of an occluded view), or, when that does not decide, the edge nearer the
    sensor (the visible faces are the near ones)."""
    if hi - lo >= target:
        return lo, hi
    keep_lo = abs(sensor - lo) <= abs(sensor - hi)
    if proj is not None and rel is not None and height > 0:
        real_lo, real_hi = _real_sides(lo, hi, proj, rel, height)
        if real_lo != real_hi:
            keep_lo = real_lo
    return (lo, lo + target) if keep_lo else (hi - target, hi)


def _real_sides(lo: float, hi: float, proj: np.ndarray, rel: np.ndarray,
                height: float) -> tuple[bool, bool]:
    """Whether each end of the interval is a real side: its points (within 0.3 m of it along
    ``proj``) reach below 0.45 x ``height`` above the ground (``rel``), a vertical face."""
    near_lo = proj <= lo + 0.3
    near_hi = proj >= hi - 0.3
    return (bool(near_lo.any() and rel[near_lo].min() < 0.45 * height),
            bool(near_hi.any() and rel[near_hi].min() < 0.45 * height))


def _roof_only(lo: float, hi: float, target: float, proj: np.ndarray, rel: np.ndarray,
               height: float) -> bool:
    """True when an interval shorter than ``target`` has no real side at either end
    (:func:`_real_sides`): a view of the object's top only."""
    if hi - lo >= target or height <= 0:
        return False
    return not any(_real_sides(lo, hi, proj, rel, height))

