"""Static (map) clusters are parked vehicles only on the evidence of a vehicle's body.

Exact synthetic surfaces seen from a mast: a car's side (bonnet, cabin, boot) against a
builder's skip and a kiosk of the same footprint (flat tops end to end)."""
from __future__ import annotations

import numpy as np

from v2imap.detect import BackgroundConfig, FreeSpaceConfig, box_from_cluster
from v2imap.detect.boxfit import cabin_profile, static_vehicle


def _surface(length: float, top_of_x, width: float = 1.8, step: float = 0.1) -> np.ndarray:
    """Points on the top and the near side (y = -width / 2) of a body along x whose height
    at x is ``top_of_x(x)``."""
    xs = np.arange(-length / 2, length / 2 + 1e-9, step)
    ys = np.arange(-width / 2, width / 2 + 1e-9, 0.3)
    top = [(x, y, top_of_x(x)) for x in xs for y in ys]
    side = [(x, -width / 2, z) for x in xs for z in np.arange(0.35, top_of_x(x), 0.2)]
    return np.array(top + side, dtype=float) + np.array([12.0, 6.0, 0.0])


def _car_top(x: float) -> float:
    return 1.48 if -1.3 <= x <= 1.1 else 0.98     # cabin over 55 % of a 4.4 m body


def test_a_cars_body_has_a_step_and_a_partial_roof():
    step, share = cabin_profile(_surface(4.4, _car_top), 0.0, 0.0)
    assert step > 0.4
    assert share < 0.7


def test_flat_tops_have_no_cabin():
    for top in (1.5, 2.7):                          # a skip, a kiosk
        step, share = cabin_profile(_surface(4.4, lambda x, t=top: t), 0.0, 0.0)
        assert step < 0.05
        assert share == 1.0


def test_a_cluster_shorter_than_two_slices_has_no_profile():
    pts = np.array([[0.0, 0.0, 1.4], [0.2, 0.1, 1.0], [0.1, 0.4, 0.6]])
    assert cabin_profile(pts, 0.0, 0.0) == (0.0, 1.0)


def test_a_static_skip_is_background_and_a_parked_car_is_kept():
    opts = BackgroundConfig(free_space=FreeSpaceConfig(enabled=False))
    sensor_xy = np.zeros(2)
    car = box_from_cluster(_surface(4.4, _car_top), 0.0, sensor_xy, opts, parked=True)
    skip = box_from_cluster(_surface(4.4, lambda x: 1.5), 0.0, sensor_xy, opts, parked=True)
    assert car is not None and skip is not None
    assert car.label == skip.label == "Car"
    args = (opts.static.min_visible, 0.3, opts.static.max_roof_share)
    assert static_vehicle(car, *args)
    assert not static_vehicle(skip, *args)
    # extents alone (min_step 0) cannot tell them apart
    assert static_vehicle(skip, opts.static.min_visible, 0.0)
    # a moving cluster carries no profile: the test is for map points only
    assert "cabin_profile" not in box_from_cluster(_surface(4.4, lambda x: 1.5), 0.0, sensor_xy,
                                                   opts).extra


def test_the_profile_judges_only_clusters_seen_over_the_profile_length():
    opts = BackgroundConfig(free_space=FreeSpaceConfig(enabled=False))
    sensor_xy = np.zeros(2)
    skip = box_from_cluster(_surface(4.4, lambda x: 1.5), 0.0, sensor_xy, opts, parked=True)
    short = box_from_cluster(_surface(2.0, lambda x: 1.5), 0.0, sensor_xy, opts, parked=True)
    args = (opts.static.min_visible, 0.3, opts.static.max_roof_share, 3.0)
    assert not static_vehicle(skip, *args)          # seen over 4.4 m: flat end to end
    assert static_vehicle(short, *args)             # 2 m seen: a car's end could be hidden
    assert not static_vehicle(short, *args[:3])     # without the length rule it is judged
