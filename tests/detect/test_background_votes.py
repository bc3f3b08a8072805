"""Roadside tracking of moving cars seen with a few dozen points: the track's heading is not
bound to its first box (heading votes), and a track whose velocity is not measured yet accepts
a box as far from its last position as the car may have driven -- on exact synthetic tracks
and against the simulator's ground truth."""

from __future__ import annotations

import numpy as np

from v2imap.core.boxes import Box3D, Detections, boxes_to_array
from v2imap.detect import (
    BackgroundConfig,
    BoxFitConfig,
    FreeSpaceConfig,
    StaticVehicleConfig,
    TrackConfig,
    detect_background,
    track_detections,
)
from v2imap.detect.iou import bev_iou

DT = 100_000_000
HEADING = np.radians(135.0)
SPEED = 7.0  # m/s


def _car(x, y, yaw, n):
    return Box3D([x, y, 0.75], [4.4, 1.85, 1.5], yaw, "Car", n / (n + 15.0),
                 extra={"num_points": n, "centroid_xy": [x, y]})


def _axis_deg(a, b):
    return float(np.degrees(abs(np.angle(np.exp(2j * (a - b))))) / 2)


def _along(i):
    d = SPEED * 0.1 * i
    return 30.0 + d * np.cos(HEADING), -15.0 + d * np.sin(HEADING)


def _frames(yaws, ns):
    return [Detections(i * DT, "level", [_car(*_along(i), yaw, n)])
            for i, (yaw, n) in enumerate(zip(yaws, ns, strict=True))]


def test_votes_replace_a_wrong_first_heading():
    # first box 25 deg off (22 points), then five boxes along the motion with as many points
    # (seed 26 of the simulator: a car entering the view); every box is "sparse" (< 40 points)
    yaws = [np.radians(110.0)] + [HEADING] * 5
    frames = _frames(yaws, [22, 21, 22, 20, 19, 20])
    new = track_detections(frames)
    old = track_detections(frames, options=TrackConfig(heading_votes=False))
    for i in range(2, 6):  # two boxes outvote one
        b = [x for x in new[i].boxes if x.extra.get("tracked") != "coast"][0]
        assert _axis_deg(b.yaw, HEADING) < 0.5
        assert np.linalg.norm(b.center_xyz[:2] - np.array(_along(i))) < 0.05
        o = [x for x in old[i].boxes if x.extra.get("tracked") != "coast"][0]
        assert o.extra.get("tracked") == "sparse"
        assert _axis_deg(o.yaw, np.radians(110.0)) < 0.5   # bound to its first box
    # after one disagreeing box the track's heading still stands (one against one)
    b1 = new[1].boxes[0]
    assert b1.extra.get("tracked") == "sparse" and _axis_deg(b1.yaw, np.radians(110.0)) < 0.5


def test_one_outlier_does_not_turn_a_supported_heading():
    yaws = [HEADING, HEADING, np.radians(110.0), HEADING, np.radians(110.0), HEADING]
    out = track_detections(_frames(yaws, [22, 21, 22, 20, 21, 20]))
    for i in (2, 4):  # each outlier is replaced by the track's box along the heading
        b = out[i].boxes[0]
        assert b.extra.get("tracked") == "sparse"
        assert _axis_deg(b.yaw, HEADING) < 0.5


def test_unmeasured_velocity_accepts_a_box_the_car_drove_to():
    # one well-seen-ish box (30 points), then the car 1.4 m on (14 m/s): no velocity yet, so
    # the prediction is the last position; a box as well seen (28) is the car, a fragment (12)
    # is not trusted to measure the velocity
    def run(n1, **kw):
        frames = [Detections(0, "level", [_car(0.0, 0.0, 0.0, 30)]),
                  Detections(DT, "level", [_car(1.4, 0.0, 0.0, n1)])]
        return track_detections(frames, options=TrackConfig(**kw))[1].boxes[0]

    kept = run(28)
    assert "tracked" not in kept.extra and abs(kept.center_xyz[0] - 1.4) < 1e-9
    assert run(28, unmeasured_speed=0.0).extra.get("tracked") == "sparse"
    assert run(12).extra.get("tracked") == "sparse"


def test_simulated_car_entering_the_view_is_tracked(roadside_simulation):
    # world 26, roadside only: a car 35 m out is first fitted 26 deg off and then seen with
    # 17-25 points while it drives 0.8 m per scan; it must be found (BEV IoU >= 0.5) in
    # every scan (without the track's corrections its box lags behind it)
    model, scans = roadside_simulation(26, 10, range(3, 8))
    gts = [gt for *_, gt in scans]
    # the tracker's corrections are measured on boxes fitted without the ray reach and roof
    # centring, which place this car better themselves (then the plain tracker keeps it too);
    # every parked car with >= 5 points counts, so the vehicle-evidence classifier, which
    # reports no sparse parked car 50 m out that shows no vehicle's body, is off
    no_classifier = StaticVehicleConfig(classifier="none")
    plain_fit = BackgroundConfig(box_fit=BoxFitConfig(centre_roof=False),
                                 free_space=FreeSpaceConfig(reach=0.0), static=no_classifier)
    frames = [detect_background(pts, T, model, plain_fit, stamp_ns=s, frame_id="roadside_lidar")
              for pts, T, s, _ in scans]
    current = [detect_background(pts, T, model, BackgroundConfig(static=no_classifier), stamp_ns=s,
                                 frame_id="roadside_lidar") for pts, T, s, _ in scans]

    def found(options, frames=frames):
        out = track_detections(frames, None, options)
        per_car: dict[int, list[bool]] = {}
        for g, d in zip(gts, out, strict=True):
            g = [b for b in g if b.label in ("Car", "Van", "Truck") and b.occlusion < 3
                 and b.extra.get("num_points", 0) >= 5]
            dd = [b for b in d.boxes if b.label in ("Car", "Van", "Truck")]
            iou = bev_iou(boxes_to_array(g), boxes_to_array(dd)).max(axis=1)
            for b, x in zip(g, iou, strict=True):
                per_car.setdefault(b.track_id, []).append(bool(x >= 0.5))
        return per_car

    new, old = found(TrackConfig()), found(TrackConfig(unmeasured_speed=0.0, sparse_gain=0.0))
    assert all(new[7]) and len(new[7]) == 5
    assert sum(old[7]) <= 2
    # either correction alone keeps it: the unmeasured-speed gate accepts the well-seen box the
    # car drove to, and the alpha-beta update of the sparse boxes (``sparse_gain``) pulls the
    # lagging track onto them (measured: 5 of 5 each, 2 of 5 with neither)
    assert all(found(TrackConfig(unmeasured_speed=0.0))[7])
    assert all(found(TrackConfig(sparse_gain=0.0))[7])
    total_new = sum(map(sum, new.values()))
    total_old = sum(map(sum, old.values()))
    n_gt = sum(map(len, new.values()))
    assert total_new >= total_old + 3 and total_new >= 0.93 * n_gt
    now = found(TrackConfig(), current)
    assert all(now[7]) and sum(map(sum, now.values())) >= total_new


def test_parked_car_jitter_gives_no_velocity():
    # a parked car (a box of map points) fitted 0.5 m apart in two scans, then not detected:
    # its track must coast where it stands, not drive off at the 5 m/s of the fit jitter
    def run(**kw):
        def car(x):
            b = _car(x, 0.0, 0.0, 18)
            b.extra["static"] = True
            return b
        frames = [Detections(0, "level", [car(0.0)]), Detections(DT, "level", [car(0.5)]),
                  Detections(2 * DT, "level", []), Detections(3 * DT, "level", [])]
        out = track_detections(frames, options=TrackConfig(**kw))
        return [out[i].boxes[0].center_xyz[0] for i in (2, 3)]

    assert np.allclose(run(), [0.5, 0.5], atol=1e-9)
    moved = run(static_still=False)
    assert moved[1] > 1.4   # 0.5 m per scan
