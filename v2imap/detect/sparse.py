"""Sparse vehicles: headings and extents from the well-seen vehicles of the same scan.

Vehicles at an intersection drive and park along a few road directions, in queues and rows. A
box fitted to a few dozen points fixes neither heading nor extent; :func:`refit_sparse` fits it
again at the axis of a well-seen neighbour in its lane or row, :func:`align_sparse_boxes` snaps
the heading of a finished sparse box to the nearest road direction, and
:func:`drop_static_duplicates` removes map-point boxes that are a passing vehicle's lowest points.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from v2imap.core.boxes import Box3D
from v2imap.detect.background_config import BackgroundConfig
from v2imap.detect.boxfit import VEHICLES, box_from_cluster
from v2imap.detect.free_space import FreeSpace

__all__ = ["align_sparse_boxes", "refit_sparse", "drop_static_duplicates"]


def align_sparse_boxes(boxes: list[Box3D], *, strong_points: int = 80, weak_points: int = 40,
                       max_deg: float = 15.0) -> list[Box3D]:
    """Headings of sparsely seen vehicles snapped to those of well-seen ones in the same scan.

    Vehicles at an intersection drive and park along a few road directions; a box fitted to a
    dozen points is a few degrees off. Each vehicle box with fewer than ``weak_points`` points
    takes the nearest heading (mod 90 deg, so cross streets count) of the vehicles with at
    least ``strong_points`` points when it is within ``max_deg``; it turns about the centroid
    of its points, which stay where they were measured."""
    strong = [b.yaw for b in boxes if b.label in VEHICLES and b.extra.get("num_points", 0) >= strong_points]
    if not strong:
        return boxes
    ref = np.asarray(strong)
    out = []
    for b in boxes:
        if b.label not in VEHICLES or b.extra.get("num_points", 0) >= weak_points:
            out.append(b)
            continue
        d = np.angle(np.exp(4j * (ref - b.yaw))) / 4          # signed difference mod 90 deg
        k = int(np.argmin(np.abs(d)))
        delta = float(d[k])
        if abs(delta) > np.radians(max_deg) or abs(delta) < 1e-9:
            out.append(b)
            continue
        c, s_ = np.cos(delta), np.sin(delta)
        pivot = np.asarray(b.extra.get("centroid_xy", b.center_xyz[:2]), dtype=float)
        r = b.center_xyz[:2] - pivot
        centre = b.center_xyz.copy()
        centre[:2] = pivot + np.array([c * r[0] - s_ * r[1], s_ * r[0] + c * r[1]])
        out.append(replace(b, center_xyz=centre, yaw=float(b.yaw + delta),
                           extra={**b.extra, "aligned_deg": round(float(np.degrees(delta)), 2)}))
    return out


def refit_sparse(found: list[tuple[Box3D, bool]], sensor_xy: np.ndarray, options: BackgroundConfig,
                 free: FreeSpace | None, strong_points: int = 80,
                 weak_points: int = 40) -> list[tuple[Box3D, bool]]:
    """Sparse vehicle boxes refitted with the heading fixed to the nearest road direction.

    The well-seen vehicles of the scan (>= ``strong_points``) give the road directions
    (mod 90 deg: cross streets count); a cluster of a few dozen points (one ring across a
    car, the end of a van behind another) fixes neither heading nor extent, and a heading
    found on it is often tens of degrees off. Each vehicle box with fewer than
    ``weak_points`` points and a heading within ``sparse.refit_max_deg`` of a road direction
    is fitted again on its points with that heading alone: extent, completion and free-space
    choice then follow from the right axes (rotating the finished box would not)."""
    well = [(b, st) for b, st in found if b.label in VEHICLES and b.extra.get("num_points", 0) >= strong_points]
    strong = np.array([b.yaw for b, _ in well])
    if len(strong) == 0:
        return found
    strong_xy = np.array([b.center_xyz[:2] for b, _ in well])
    strong_static = np.array([st for _, st in well])
    out = []
    for b, static in found:
        cl = b.extra.get("_cluster")
        if cl is None or b.label not in VEHICLES or b.extra.get("num_points", 0) >= weak_points:
            out.append((b, static))
            continue
        if not static and min(b.extra.get("visible_lw", (0.0, 0.0))) >= options.sparse.refit_max_width:
            # a moving (not mapped) vehicle whose footprint is this wide on both axes has two
            # real sides of its own: a car crossing in front of a queue lies on the queue's axis
            # line but across it. Parked (map) vehicles stand in rows: they always take the row's.
            out.append((b, static))
            continue
        axis = None
        off = b.center_xyz[:2] - strong_xy
        near = (np.linalg.norm(off, axis=1)
                if options.sparse.refit_radius > 0 else np.full(len(strong), np.inf))
        if options.sparse.refit_same_kind:
            near = np.where(strong_static == static, near, np.inf)
        if options.sparse.refit_lateral > 0:
            # the same lane or parking row: beside the neighbour's axis line, not across it
            lateral = np.abs(off[:, 1] * np.cos(strong) - off[:, 0] * np.sin(strong))
            near = np.where(lateral <= options.sparse.refit_lateral, near, np.inf)
        j = int(np.argmin(near))
        if near[j] <= options.sparse.refit_radius:
            # queued and parked neighbours share one axis: mod 180 deg, so the neighbour also
            # tells a sparse line across the car from one along it (mod 90 cannot)
            delta = float(np.angle(np.exp(2j * (strong[j] - b.yaw))) / 2)
            axis = float(strong[j])
            if abs(delta) < 1e-6:
                out.append((b, static))
                continue
        else:
            d = np.angle(np.exp(4j * (strong - b.yaw))) / 4
            k = int(np.argmin(np.abs(d)))
            delta = float(d[k])
            if abs(delta) < 1e-6 or abs(delta) > np.radians(options.sparse.refit_max_deg):
                out.append((b, static))
                continue
        nb = box_from_cluster(cl[0], cl[1], sensor_xy, options, free, headings=np.array([b.yaw + delta]),
                               axis=axis, parked=static)
        if nb is None or nb.label not in VEHICLES:
            out.append((b, static))
            continue
        nb.extra["refit_deg"] = round(float(np.degrees(delta)), 2)
        nb.extra["_cluster"] = cl
        if "background_fraction" in b.extra:
            nb.extra["background_fraction"] = b.extra["background_fraction"]
        out.append((nb, static))
    return out


def drop_static_duplicates(boxes: list[Box3D], max_iou: float = 0.1) -> list[Box3D]:
    """Static (map-point) boxes that overlap a moving (foreground) vehicle box are dropped:
    the lowest points of a passing vehicle fall within a voxel of the mapped road or kerb and
    cluster on their own; they are the same vehicle, not a parked one beside it."""
    moving = [b for b in boxes if not b.extra.get("static") and b.label in VEHICLES]
    if not moving or not any(b.extra.get("static") for b in boxes):
        return boxes
    from v2imap.core.boxes import boxes_to_array
    from v2imap.detect.iou import bev_iou

    ref = boxes_to_array(moving)
    out = []
    for b in boxes:
        if b.extra.get("static") and float(bev_iou(boxes_to_array([b]), ref).max()) > max_iou:
            continue
        out.append(b)
    return out

