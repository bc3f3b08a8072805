"""The built-in ``background`` detector: no weights, only the intersection map.

Pipeline per scan (all geometry in the level map frame, whose z axis is up):

1. points into the map frame with the sensor's pose ``T_map_sensor``; range crop;
2. ground removal: height above the ground grid (:mod:`v2imap.detect.ground`);
3. background subtraction: a point whose map voxel, or a voxel within
   ``subtraction.margin_voxels``, is occupied belongs to the static scene
   (:mod:`v2imap.detect.background_model`);
4. clustering of the remaining (foreground) points, ring pieces linked, a box per cluster,
   fragments merged (:mod:`v2imap.detect.cluster_boxes`);
5. oriented boxes by L-shape fitting, classified by size and completed to the class prior
   away from the sensor, the completion chosen by free space (:mod:`v2imap.detect.boxfit`,
   :mod:`v2imap.detect.free_space`); sparse vehicles refitted at a neighbour's axis
   (:mod:`v2imap.detect.sparse`);
6. optionally the same on clusters of *static* non-ground points (parked cars are part of the
   map, so subtraction alone cannot find them): only those whose shape is clearly a vehicle
   are kept, with a lower score, and none that overlaps a moving vehicle's box; the
   vehicle-evidence classifier (:mod:`v2imap.detect.vehicle_evidence`) judges each on its
   body's shape (with subtraction off, every box of static structure), and its probability
   multiplies the score.

Without a map (:func:`detect_without_map`) every non-ground point is foreground and only the
class shape rules decide; that is the vehicle-only baseline.

Boxes are returned in the sensor frame (``Box3D.transformed``) or, on request, in the map or
level frame; the map frame is the one to evaluate a tilted roadside sensor in.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from v2imap.core.boxes import Box3D, Detections
from v2imap.core.errors import UsageError
from v2imap.core.geometry import invert_T, transform_points
from v2imap.detect.background_config import DEFAULT_CONFIG, BackgroundConfig
from v2imap.detect.background_model import BackgroundModel
from v2imap.detect.boxfit import VEHICLES, points_over_top, static_vehicle
from v2imap.detect.cluster_boxes import cluster_boxes
from v2imap.detect.free_space import FreeSpace, opaque_body
from v2imap.detect.sparse import align_sparse_boxes, drop_static_duplicates, refit_sparse
from v2imap.detect.vehicle_evidence import body_features, load_classifier, low_points

__all__ = ["detect_background", "detect_without_map"]


def detect_without_map(points_xyz: np.ndarray, options: BackgroundConfig = DEFAULT_CONFIG,
                       *, stamp_ns: int = 0, frame_id: str = "lidar") -> Detections:
    """The no-map baseline: ground from the scan itself, every non-ground cluster that has a
    class shape is an object (a level sensor is assumed: its z axis is up).

    Parameters
    ----------
    points_xyz
        ``(N, 3)`` points in the sensor frame.
    options
        The detector's config (``output_frame`` is taken as ``"sensor"``).
    stamp_ns, frame_id
        Stamp (integer ns) and frame of the returned detections.

    Returns
    -------
    Detections
        Boxes in the sensor frame.
    """
    pts = np.asarray(points_xyz, dtype=np.float64).reshape(-1, 3)
    pts = pts[np.isfinite(pts).all(axis=1)]
    if len(pts) == 0:
        return Detections(int(stamp_ns), frame_id, [])
    model = BackgroundModel.from_scan_ground(pts, options)
    return detect_background(pts, np.eye(4), model, replace(options, output_frame="sensor"),
                             stamp_ns=stamp_ns, frame_id=frame_id)


def detect_background(points_xyz: np.ndarray, T_map_sensor: np.ndarray, model: BackgroundModel,
                      options: BackgroundConfig = DEFAULT_CONFIG, *, stamp_ns: int = 0,
                      frame_id: str = "lidar", candidates: list | None = None) -> Detections:
    """Detect objects in one scan against the static scene ``model``.

    Parameters
    ----------
    points_xyz
        ``(N, 3)`` points in the sensor frame.
    T_map_sensor
        ``(4, 4)`` the sensor's pose in the map frame.
    model
        The static scene (:class:`~v2imap.detect.background_model.BackgroundModel`).
    options
        The detector's config; ``output_frame`` picks the frame of the boxes.
    stamp_ns, frame_id
        Stamp (integer ns) and sensor frame of the scan.
    candidates
        If given, gets ``(box, features, probability)`` for every box of static structure
        the vehicle-evidence classifier judged (level frame; probability ``nan`` without a
        classifier): what training and diagnosis of that classifier read.

    Returns
    -------
    Detections
        Boxes in the sensor frame (``frame_id``), the map frame (``"map"``) or the level map
        frame (``"level"``).
    """
    pts = np.asarray(points_xyz, dtype=np.float64).reshape(-1, 3)
    pts = pts[np.isfinite(pts).all(axis=1)]
    rng = np.linalg.norm(pts[:, :2], axis=1)
    pts = pts[(rng >= options.min_range) & (rng <= options.max_range)]
    T_map_sensor = np.asarray(T_map_sensor, dtype=np.float64)
    if options.output_frame not in ("sensor", "map", "level"):
        raise UsageError(f"output_frame must be sensor, map or level, not {options.output_frame!r}",
                         field="background.output_frame")
    out_frame = {"sensor": frame_id, "map": "map", "level": "level"}[options.output_frame]
    dets = Detections(int(stamp_ns), out_frame, [])
    if len(pts) == 0:
        return dets
    T_level_sensor = model.T_level_map @ T_map_sensor
    pm = transform_points(T_level_sensor, pts)
    ground = model.ground.height_at(pm[:, :2])
    rel = pm[:, 2] - ground
    keep = _object_points(pm, rel, options)
    free = None
    if options.free_space.enabled:
        ground_xy = pm[rel <= options.ground.clearance, :2]
        free = (FreeSpace(ground_xy, points_xyz=pm, sensor_xyz=T_level_sensor[:3, 3],
                          reach=options.free_space.reach, use_kernels=options.use_kernels)
                if options.free_space.rays else FreeSpace(ground_xy, use_kernels=options.use_kernels))
    scan = pm
    low = low_points(pm, rel)
    pm, ground = pm[keep], ground[keep]
    found = _found_boxes(pm, ground, model, T_level_sensor[:2, 3], options, free)
    evidence = _Evidence(options, T_level_sensor[:3, 3], free, scan, low, candidates)
    if not options.subtraction.enabled and model.has_map:
        found = _drop_seen_through_structure(found, model, free, options, evidence)
    boxes = _scored_boxes(found, options, free, scan, evidence)
    boxes = drop_static_duplicates(boxes)
    if options.sparse.align:
        boxes = align_sparse_boxes(boxes)
    dets.boxes = _in_output_frame(boxes, options.output_frame, T_level_sensor, model.T_level_map,
                                  frame_id)
    return dets


def _object_points(pm: np.ndarray, rel: np.ndarray, options: BackgroundConfig) -> np.ndarray:
    """Points above the ground clearance and below the height window, outside tall cells."""
    keep = (rel > options.ground.clearance) & (rel < options.ground.max_height)
    if options.ground.tall_height > 0:
        # Cells crossed by something taller than any vehicle (a pole, a trunk under its crown,
        # a mast) are structure: dropping them keeps a car beside a pole its own cluster.
        tall = rel > options.ground.tall_height
        if tall.any():
            cell = options.clustering.cell
            key = lambda q: np.floor(q[:, 0] / cell).astype(np.int64) * (1 << 32) + np.floor(q[:, 1] / cell).astype(np.int64)  # noqa: E731
            tall_keys = np.unique(key(pm[tall]))
            k = key(pm)
            pos = np.minimum(np.searchsorted(tall_keys, k), len(tall_keys) - 1)
            keep &= tall_keys[pos] != k
    return keep


def _found_boxes(pm: np.ndarray, ground: np.ndarray, model: BackgroundModel, sensor_xy: np.ndarray,
                 options: BackgroundConfig, free: FreeSpace | None) -> list[tuple[Box3D, bool]]:
    """``(box, static)`` for the foreground clusters and, with ``static.enabled``, the
    clusters of map points; sparse vehicles refitted."""
    bg = model.is_background(pm, options)
    if options.subtraction.enabled or not model.has_map:
        groups = [(~bg, False)]
        if options.static.enabled and model.has_map:
            groups.append((bg, True))
        found = [(box, static) for mask, static in groups
                 for box in cluster_boxes(pm[mask], ground[mask], sensor_xy, options, free,
                                          static=static)]
    else:
        # one clustering of everything, the class shape rules alone decide (any use of the
        # map's occupancy here loses the parked cars whose faces the map lacks); the fraction
        # of map points is kept in ``extra["background_fraction"]``
        found = [(box, False) for box in cluster_boxes(pm, ground, sensor_xy, options, free, bg)]
    if options.sparse.align and (options.sparse.refit_max_deg > 0 or options.sparse.refit_radius > 0):
        found = refit_sparse(found, sensor_xy, options, free, weak_points=options.sparse.refit_points)
    return found


def _roofed(box: Box3D, points: np.ndarray, gap: float, min_points: int = 3) -> bool:
    """Whether at least ``min_points`` of ``points`` (level frame) lie over ``box``'s footprint
    (shrunk by 0.1 m) from 0.15 m (clear of its own top's fit error) to ``gap`` above its top."""
    return points_over_top(box, points, 0.15, gap) >= min_points


class _Evidence:
    """The vehicle-evidence classifier (:mod:`v2imap.detect.vehicle_evidence`) over one
    scan's boxes of static structure; ``candidates`` collects what it judged."""

    def __init__(self, options: BackgroundConfig, sensor_xyz: np.ndarray, free: FreeSpace | None,
                 scan: np.ndarray, low: np.ndarray, candidates: list | None) -> None:
        self.classifier = load_classifier(options.static.classifier)
        self.min_probability = options.static.min_probability
        self.moving_sensor = not options.subtraction.enabled
        self.sensor_xyz, self.free, self.scan, self.candidates = sensor_xyz, free, scan, candidates
        self.low = low

    def probabilities(self, boxes: list[Box3D], map_shares: list[float]) -> np.ndarray:
        """The probability that each box is a vehicle (1 where nothing judges it)."""
        judged = [i for i, b in enumerate(boxes) if "_cluster" in b.extra]
        p = np.ones(len(boxes))
        if not judged or (self.classifier is None and self.candidates is None):
            return p
        feats = np.stack([body_features(boxes[i], *boxes[i].extra["_cluster"], self.sensor_xyz,
                                        self.free, self.scan, self.low, map_shares[i],
                                        self.moving_sensor)
                          for i in judged])
        q = (self.classifier.probability(feats) if self.classifier is not None
             else np.full(len(judged), np.nan))
        if self.candidates is not None:
            self.candidates.extend((replace(boxes[i], extra={}), f, float(v))
                                   for i, f, v in zip(judged, feats, q, strict=True))
        p[judged] = np.where(np.isnan(q), 1.0, q)
        return p

    def keep(self, p: float) -> bool:
        return self.classifier is None or p >= self.min_probability


def _scored_boxes(found: list[tuple[Box3D, bool]], options: BackgroundConfig,
                  free: FreeSpace | None = None, scan: np.ndarray | None = None,
                  evidence: _Evidence | None = None) -> list[Box3D]:
    """Static boxes that are clearly vehicles, at a lower score, and every moving one;
    ``scan``: the whole scan in the level frame, for the open space over a static box;
    ``evidence``: the classifier that judges the static boxes the rules kept."""
    ruled: list[tuple[Box3D, bool]] = []
    for box, static in found:
        if static and not static_vehicle(box, options.static.min_visible, options.static.min_step,
                                         options.static.max_roof_share, options.static.profile_length):
            continue  # static poles, bushes, kiosks, skips: only a vehicle's body is trusted
        if static and not opaque_body(box, free, options.static.max_free):
            continue  # the scan saw through it: a shelter, a rack, a bush smaller than its box
        if static and options.static.roof_gap > 0 and scan is not None and _roofed(box, scan, options.static.roof_gap):
            continue  # something continues right above it: the foot of a taller structure
        ruled.append((box, static))
    p = np.ones(len(ruled))
    if evidence is not None:
        statics = [i for i, (_, static) in enumerate(ruled) if static]
        p[statics] = evidence.probabilities([ruled[i][0] for i in statics], [1.0] * len(statics))
    boxes: list[Box3D] = []
    for (box, static), prob in zip(ruled, p, strict=True):
        box.extra.pop("_cluster", None)
        if static and evidence is not None and not evidence.keep(prob):
            continue  # no vehicle's body: skips, containers, kiosks, bushes
        scale = options.static.score_scale * prob if static else 1.0
        boxes.append(replace(box, score=box.score * scale, frame_id="map",
                             extra={**box.extra, "static": static}))
    return boxes


def _drop_seen_through_structure(found: list[tuple[Box3D, bool]], model: BackgroundModel,
                                 free: FreeSpace | None, options: BackgroundConfig,
                                 evidence: _Evidence | None = None
                                 ) -> list[tuple[Box3D, bool]]:
    """With subtraction off (a sensor that sees faces the map never saw), the vehicle boxes of
    static structure whose body the scan saw through, or that the vehicle-evidence classifier
    (``evidence``) finds no vehicle's body in. Structure: at least ``static.map_share`` of the
    points are map points, or the box lies beyond the map's view
    (:meth:`BackgroundModel.in_view`), where nothing tells a parked from a moving object; a
    moving vehicle's points are not in the map. Such a box is a vehicle only if it hides what
    a body hides (:func:`~v2imap.detect.free_space.opaque_body` at ``static.seen_max_free``);
    a kept box's score is multiplied by the classifier's probability."""
    limit = options.static.seen_max_free
    out, judged, shares = [], [], []
    for box, static in found:
        if box.label in VEHICLES:
            share = float(box.extra.get("background_fraction", 0.0))
            structure = (share >= options.static.map_share
                         or not bool(model.in_view(box.center_xyz[None, :2])[0]))
            if structure and limit > 0 and free is not None and not opaque_body(box, free, limit):
                continue
            if structure:
                judged.append(len(out))
                shares.append(share)
        out.append((box, static))
    if evidence is None or not judged:
        return out
    p = evidence.probabilities([out[i][0] for i in judged], shares)
    drop = set()
    for i, prob in zip(judged, p, strict=True):
        if not evidence.keep(prob):
            drop.add(i)
        elif prob < 1.0:
            box, static = out[i]
            out[i] = (replace(box, score=box.score * prob), static)
    return [bs for i, bs in enumerate(out) if i not in drop]


def _in_output_frame(boxes: list[Box3D], output_frame: str, T_level_sensor: np.ndarray,
                     T_level_map: np.ndarray, frame_id: str) -> list[Box3D]:
    if output_frame == "sensor":
        T_sensor_level = invert_T(T_level_sensor)
        return [b.transformed(T_sensor_level, frame_id) for b in boxes]
    if output_frame == "map":
        T_map_level = invert_T(T_level_map)
        return [b.transformed(T_map_level, "map") for b in boxes]
    return [replace(b, frame_id="level") for b in boxes]
