"""A static (map) cluster is a parked vehicle only if the scan did not see through its box.

A small ray caster (a roadside mast over flat ground, axis-aligned solid boxes) gives exact
scans: a parked car hides the ground under it; a planter shorter than a car, which the class
prior completes to a car's length, and a bus shelter open towards the mast do not. The "car"
here is a solid box standing on the ground, which the vehicle-evidence classifier rightly
takes for a skip, so these tests judge the geometric rules with the classifier off
(``tests/detect/test_vehicle_evidence.py`` judges it on the simulator's car mesh)."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from v2imap.core.boxes import Box3D
from v2imap.detect import BackgroundConfig
from v2imap.detect.background import detect_background
from v2imap.detect.background_config import StaticVehicleConfig, SubtractionConfig
from v2imap.detect.background_model import BackgroundModel
from v2imap.detect.free_space import FreeSpace, opaque_body

SENSOR = np.array([0.0, 0.0, 6.0])


def _cast(boxes: list[tuple[np.ndarray, np.ndarray]], az_deg=(-35.0, 45.0), el_deg=(-45.0, -4.0),
          step_deg: float = 0.15, sensor: np.ndarray = SENSOR) -> np.ndarray:
    """World hits of a fan of rays from ``sensor`` on the ground z = 0 and on axis-aligned
    boxes ``(lo, hi)``: the nearest hit per ray."""
    az = np.radians(np.arange(*az_deg, step_deg))
    el = np.radians(np.arange(*el_deg, step_deg))
    A, E = np.meshgrid(az, el)
    d = np.c_[(np.cos(E) * np.cos(A)).ravel(), (np.cos(E) * np.sin(A)).ravel(), np.sin(E).ravel()]
    t = -sensor[2] / d[:, 2]                       # the ground
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / d
        for lo, hi in boxes:                       # slab test
            t1, t2 = (lo - sensor) * inv, (hi - sensor) * inv
            tn = np.nanmax(np.minimum(t1, t2), axis=1)
            tf = np.nanmin(np.maximum(t1, t2), axis=1)
            hit = (tn <= tf) & (tn > 0)
            t = np.where(hit & (tn < t), tn, t)
    return sensor + d * t[:, None]


def _box(cx: float, cy: float, l: float, w: float, h: float, z0: float = 0.0):  # noqa: E741
    return np.array([cx - l / 2, cy - w / 2, z0]), np.array([cx + l / 2, cy + w / 2, z0 + h])


CAR = _box(20.0, -5.0, 4.4, 1.8, 1.5)                       # a parked car, seen whole
PLANTER = [_box(20.0, 6.0, 0.9, 1.6, 1.1)]                  # long axis across the view
SHELTER = [_box(25.0, 0.0, 0.06, 4.0, 2.5),                 # back wall
           _box(24.25, -2.0, 1.5, 0.06, 2.5), _box(24.25, 2.0, 1.5, 0.06, 2.5),   # sides
           _box(24.25, 0.0, 1.56, 4.06, 0.1, 2.45)]         # roof; open towards the mast


def _static_vehicles(scene: list, options: BackgroundConfig) -> list[Box3D]:
    """Vehicles the detector reports among the map's own points (the scan is the map)."""
    options = replace(options, static=replace(options.static, classifier="none"))
    hits = _cast(scene)
    T_map_sensor = np.eye(4)
    T_map_sensor[:3, 3] = SENSOR
    model = BackgroundModel.from_map(hits, options)
    dets = detect_background(hits - SENSOR, T_map_sensor, model, options)
    return [b for b in dets.boxes if b.label in ("Car", "Van", "Truck") and b.extra.get("static")]


def _near(boxes: list[Box3D], xy) -> bool:
    return any(np.linalg.norm(b.center_xyz[:2] + SENSOR[:2] - np.asarray(xy)) < 3.0 for b in boxes)


def test_a_parked_car_is_kept_and_seen_through_furniture_is_background():
    scene = [CAR, *PLANTER, *SHELTER]
    found = _static_vehicles(scene, BackgroundConfig())
    assert _near(found, (20.0, -5.0))
    assert not _near(found, (20.0, 6.0))
    assert not _near(found, (24.5, 0.0))


def test_without_the_free_space_evidence_the_furniture_passes_as_vehicles():
    # the same scene with the test off: extents alone make the planter a car and the
    # shelter a van, so the mechanism above is what removes them
    off = BackgroundConfig(static=StaticVehicleConfig(max_free=0.0))
    found = _static_vehicles([CAR, *PLANTER, *SHELTER], off)
    assert _near(found, (20.0, -5.0))
    assert _near(found, (20.0, 6.0))
    assert _near(found, (24.5, 0.0))


def _car_box(x: float, y: float) -> Box3D:
    return Box3D(np.array([x, y, 0.75]), np.array([4.4, 1.85, 1.5]), 0.0, "Car", 0.9)


def test_opaque_body_counts_seen_ground_and_rays_inside_the_box():
    box = _car_box(20.0, 0.0)
    g = np.mgrid[10:30:0.1, -6:6:0.1].reshape(2, -1).T
    inside = (np.abs(g[:, 0] - 20.0) < 2.2) & (np.abs(g[:, 1]) < 0.925)
    shadowed = FreeSpace(g[~inside])
    assert opaque_body(box, shadowed, 0.2)
    assert not opaque_body(box, FreeSpace(g), 0.2)                 # ground seen under it
    # rays that end on a wall behind the box passed through its body
    ys, zs = np.meshgrid(np.linspace(-0.8, 0.8, 40), np.linspace(0.1, 1.4, 40))
    wall = np.c_[np.full(ys.size, 26.0), ys.ravel(), zs.ravel()]
    through = FreeSpace(np.zeros((0, 2)), points_xyz=wall, sensor_xyz=np.array([0.0, 0.0, 1.0]),
                        reach=0.3)
    assert not opaque_body(box, through, 0.2)
    near_face = wall.copy()
    near_face[:, 0] = 17.8                                          # rays stop at its near face
    stopped = FreeSpace(np.zeros((0, 2)), points_xyz=near_face, sensor_xyz=np.array([0.0, 0.0, 1.0]),
                        reach=0.3)
    assert opaque_body(box, stopped, 0.2)


@pytest.mark.parametrize("free", [None, "all"])
def test_opaque_body_without_evidence_or_switched_off_keeps_the_box(free):
    box = _car_box(20.0, 0.0)
    fs = None if free is None else FreeSpace(np.mgrid[10:30:0.1, -6:6:0.1].reshape(2, -1).T)
    assert opaque_body(box, fs, 0.0 if fs is not None else 0.2)


ROOF = np.array([0.0, 0.0, 1.7])          # a vehicle's LiDAR beside the mast


def _vehicle_side(scene: list, options: BackgroundConfig) -> list[Box3D]:
    """Vehicles a roof sensor reports with the mast's map as ground and evidence only."""
    options = replace(options, static=replace(options.static, classifier="none"))
    model = BackgroundModel.from_map(_cast(scene), options)
    scan = _cast(scene, el_deg=(-25.0, 2.0), step_deg=0.12, sensor=ROOF)
    scan = scan[np.linalg.norm(scan[:, :2] - ROOF[:2], axis=1) < 60.0]
    T_map_sensor = np.eye(4)
    T_map_sensor[:3, 3] = ROOF
    dets = detect_background(scan - ROOF, T_map_sensor, model, options)
    return [b for b in dets.boxes if b.label in ("Car", "Van", "Truck")]


def test_the_vehicle_side_drops_map_structure_it_sees_through():
    ground_only = BackgroundConfig(subtraction=SubtractionConfig(enabled=False))
    found = _vehicle_side([CAR, *SHELTER], ground_only)
    assert _near(found, (20.0, -5.0))                      # the parked car hides its footprint
    assert not _near(found, (24.5, 0.0))                   # rays through the open shelter
    off = BackgroundConfig(subtraction=SubtractionConfig(enabled=False),
                           static=StaticVehicleConfig(seen_max_free=0.0))
    assert _near(_vehicle_side([CAR, *SHELTER], off), (24.5, 0.0))


def test_the_maps_view_ends_where_its_sensor_saw_nothing():
    a = np.radians(np.arange(0.0, 90.0, 0.5))
    r = np.arange(3.0, 30.0, 0.5)
    A, R = np.meshgrid(a, r)
    pts = np.c_[(R * np.cos(A)).ravel(), (R * np.sin(A)).ravel(), np.zeros(A.size)]
    model = BackgroundModel.from_map(pts, BackgroundConfig())
    inside = model.in_view(np.array([[10.0, 10.0], [28.0, 1.0], [35.0, 1.0], [-10.0, -10.0]]))
    assert inside.tolist() == [True, True, False, False]


PODIUM = [_box(22.0, 8.0, 6.0, 3.0, 3.6),                  # a ground floor ...
          _box(22.0, 9.5, 6.0, 2.0, 5.0, 3.6)]             # ... under an upper floor set back
CROWN = _box(20.0, -5.0, 3.0, 3.0, 1.5, 3.2)               # a tree crown 1.7 m over the car


def test_the_foot_of_a_taller_structure_is_not_a_vehicle_but_a_car_under_a_crown_is():
    found = _static_vehicles([CAR, CROWN, *PODIUM], BackgroundConfig())
    assert _near(found, (20.0, -5.0))
    assert not _near(found, (22.0, 8.0))
    off = BackgroundConfig(static=StaticVehicleConfig(roof_gap=0.0))
    assert _near(_static_vehicles([CAR, CROWN, *PODIUM], off), (22.0, 8.0))
