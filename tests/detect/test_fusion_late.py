"""V2I late fusion: association, the confidence policy, the frame chain, latency
compensation, transmission bytes, and the whole chain on the simulator's exact boxes."""

from __future__ import annotations

import numpy as np
import pytest

from v2imap.detect.boxes import Box3D, Detections
from v2imap.detect.fusion import (
    FusionOptions,
    associate,
    bytes_sent,
    fuse_boxes,
    fuse_sequences,
    roadside_to_vehicle,
    track_velocities,
)
from v2imap.errors import UsageError
from v2imap.geometry import T_from_xyzrpy, invert_T
from v2imap.trajectory import Trajectory


def car(x, y, yaw=0.0, score=0.9, label="Car"):
    return Box3D([x, y, 0.75], [4.4, 1.8, 1.5], yaw, label, score)


def test_hungarian_association_on_iou_and_distance():
    veh = [car(10, 0), car(20, 3.5), car(40, 0)]
    rs = [car(20.3, 3.4), car(10.2, 0.1), car(60, 0), Box3D([40, 0, 0.9], [0.6, 0.6, 1.7], 0, "Pedestrian")]
    pairs = associate(veh, rs, FusionOptions(match="iou"))
    assert sorted((i, j) for i, j, _ in pairs) == [(0, 1), (1, 0)]   # the pedestrian never matches a car
    pairs = associate(veh, rs, FusionOptions(match="distance", max_distance=1.0))
    assert sorted((i, j) for i, j, _ in pairs) == [(0, 1), (1, 0)]
    # one roadside box, two vehicle candidates: the assignment takes the better one
    pairs = associate([car(10, 0), car(10.8, 0)], [car(10.7, 0)])
    assert [(i, j) for i, j, _ in pairs] == [(1, 0)]


def test_confidence_policy():
    veh = [car(10, 0, score=0.6), car(30, 0, score=0.5)]
    rs = [car(10.2, 0.1, score=0.9), car(50, 10, score=0.7)]
    out, matched = fuse_boxes(veh, rs, FusionOptions())
    assert matched == 1
    by_src = {b.extra["source"]: b for b in out}
    both = by_src["both"]
    assert both.score == pytest.approx(1 - 0.4 * 0.1)                 # probabilistic OR
    np.testing.assert_allclose(both.center_xyz[:2], [10.2, 0.1])       # the roadside box
    assert by_src["vehicle"].score == pytest.approx(0.5)                # no roadside position given
    assert by_src["roadside"].score == pytest.approx(0.7 * 0.8)        # roadside only, scaled
    # the roadside sensor 20 m away saw nothing at (30, 0): the vehicle's box is scaled down
    out, _ = fuse_boxes(veh, rs, FusionOptions(), roadside_xy=np.array([40.0, 10.0, 5.0]))
    assert next(b for b in out if b.extra["source"] == "vehicle").score == pytest.approx(0.5 * 0.3)
    # beyond the roadside's coverage (70 m) it keeps its score
    out, _ = fuse_boxes(veh, rs, FusionOptions(), roadside_xy=np.array([110.0, 10.0, 5.0]))
    assert next(b for b in out if b.extra["source"] == "vehicle").score == pytest.approx(0.5)
    out, _ = fuse_boxes(veh, rs, FusionOptions(geometry="max"))
    np.testing.assert_allclose(next(b for b in out if b.extra["source"] == "both").center_xyz[:2],
                               [10.2, 0.1])                             # the higher score: roadside
    out, _ = fuse_boxes(veh, rs, FusionOptions(geometry="weighted"))
    both = next(b for b in out if b.extra["source"] == "both")
    np.testing.assert_allclose(both.center_xyz[0], (0.6 * 10 + 0.9 * 10.2) / 1.5)
    with pytest.raises(UsageError, match="geometry must be"):
        FusionOptions(geometry="mean")


def test_frame_chain_is_exact():
    T_map_rs = T_from_xyzrpy(12.0, -7.0, 5.5, 0.0, np.radians(6.0), np.radians(135.0))
    T_map_veh = T_from_xyzrpy(-3.0, 20.0, 1.65, 0.0, 0.0, np.radians(80.0))
    world = car(5.0, 9.0, yaw=0.3)
    in_rs = world.transformed(invert_T(T_map_rs), "rs")
    got = roadside_to_vehicle([in_rs], T_map_rs, T_map_veh)[0]
    want = world.transformed(invert_T(T_map_veh), "vehicle")
    np.testing.assert_allclose(got.center_xyz, want.center_xyz, atol=1e-9)
    # a 6 deg tilted roadside frame: yaw goes through the projected heading (Box3D.transformed)
    assert abs(np.angle(np.exp(1j * (got.yaw - want.yaw)))) < np.radians(0.5)


def test_latency_compensation_with_tracks():
    v = np.array([8.0, -3.0, 0.0])
    stamps = np.arange(6) * 100_000_000
    rs_frames = [Detections(int(t), "map", [car(*(np.array([0.0, 0.0, 0]) + v * t * 1e-9)[:2], yaw=-0.36),
                                           car(30, 30)]) for t in stamps]
    vel = track_velocities(rs_frames)
    np.testing.assert_allclose(vel[3][0], v, atol=1e-6)
    np.testing.assert_allclose(vel[3][1], 0.0, atol=1e-9)
    # the vehicle frames come 60 ms after each roadside frame
    vtraj = Trajectory(stamps + 60_000_000, np.repeat(np.eye(4)[None], 6, axis=0))
    vframes = [Detections(int(t), "vehicle", []) for t in vtraj.stamps_ns]
    truth = [v[:2] * (t * 1e-9) for t in vtraj.stamps_ns]
    # (the vehicle frame sits on the moving car here: keep it, drop_ego would remove it)
    comp = fuse_sequences(vframes, rs_frames, vtraj, np.eye(4), FusionOptions(drop_ego=False))
    raw = fuse_sequences(vframes, rs_frames, vtraj, np.eye(4),
                         FusionOptions(latency_compensation=False, drop_ego=False))
    for k in range(1, 6):
        mover = min(comp.frames[k].roadside_in_vehicle, key=lambda b: np.linalg.norm(b.center_xyz[:2] - truth[k]))
        assert np.linalg.norm(mover.center_xyz[:2] - truth[k]) < 1e-6
        moved = min(raw.frames[k].roadside_in_vehicle, key=lambda b: np.linalg.norm(b.center_xyz[:2] - truth[k]))
        assert np.linalg.norm(moved.center_xyz[:2] - truth[k]) == pytest.approx(np.linalg.norm(v[:2]) * 0.06)
    assert comp.summary["latency_ms_mean"] == pytest.approx(60.0)
    # DAIR counting: 8 bytes per number, 7 box + score + label (+ 2 velocity) per box, + stamp
    assert comp.frames[0].bytes_sent == bytes_sent(2, with_velocity=True) == 8 + 2 * 8 * 11
    assert raw.frames[0].bytes_sent == 8 + 2 * 72


def test_no_roadside_frame_in_time_keeps_vehicle_boxes():
    vtraj = Trajectory([0, 10**9], np.repeat(np.eye(4)[None], 2, axis=0))
    vframes = [Detections(0, "vehicle", [car(5, 0)])]
    rs = [Detections(2 * 10**9, "map", [car(20, 0)])]            # later than the vehicle frame
    res = fuse_sequences(vframes, rs, vtraj, np.eye(4))
    assert res.frames[0].roadside_stamp_ns is None and len(res.frames[0].detections.boxes) == 1


def test_chain_on_simulated_ground_truth():
    """Roadside boxes = the exact boxes of what the roadside sees; vehicle boxes = what the
    vehicle sees. After fusion every car hidden from the vehicle but seen by the roadside is
    found (BEV IoU >= 0.5) in the vehicle frame; the vehicle alone finds none of them."""
    from v2imap.detect.coop_eval import hidden_recall
    from v2imap.sim import build_scenario
    from v2imap.sim.groundtruth import sensor_truth

    scn = build_scenario(12, frames=20)
    st = [int(s) for s in scn.stamps_ns[::6]]
    T_map_world = invert_T(scn.roadside_T_world_lidar(st[0]))  # map = first roadside frame
    vtraj = Trajectory(scn.stamps_ns, np.stack([T_map_world @ scn.vehicle_T_world_lidar(int(s))
                                                for s in scn.stamps_ns]))
    rs_traj = Trajectory(scn.stamps_ns, np.stack([T_map_world @ scn.roadside_T_world_lidar(int(s))
                                                  for s in scn.stamps_ns]))
    gts, vfr, rfr = [], [], []
    for s in st:
        v = sensor_truth(scn, "vehicle", s).lidar_boxes
        r = sensor_truth(scn, "roadside", s).lidar_boxes
        seen_by_rs = {b.track_id for b in r if b.occlusion < 3}
        for b in v:
            b.extra["rs_seen"] = b.track_id in seen_by_rs
        gts.append(v)
        vfr.append(Detections(s, "vehicle_lidar", [b for b in v if b.occlusion < 3]))
        rfr.append(Detections(s, "roadside_lidar", [b for b in r if b.occlusion < 3]))
    res = fuse_sequences(vfr, rfr, vtraj, rs_traj, FusionOptions())
    target = [[b for b in g if b.extra["rs_seen"] or b.occlusion < 3] for g in gts]
    fused = hidden_recall(target, [f.detections.boxes for f in res.frames], range_xyz=None)
    alone = hidden_recall(target, [d.boxes for d in vfr], range_xyz=None)
    assert fused["hidden_gt"] >= 5
    assert alone["recall"] == 0.0
    assert fused["recall"] == 1.0
    assert res.summary["bytes_per_frame_mean"] > 0


def test_the_vehicle_itself_in_the_roadside_boxes_is_dropped():
    """The roadside sees the arriving vehicle too; the box that holds the vehicle's own sensor
    (the origin of the vehicle frame) is not an obstacle and is not fused."""
    vtraj = Trajectory([0, 10**9], np.stack([T_from_xyzrpy(10, 0, 0, 0, 0, 0)] * 2))
    rs = [Detections(0, "map", [car(9.8, 0.1), car(30, 0)])]     # the ego car, another car
    res = fuse_sequences([Detections(0, "vehicle", [])], rs, vtraj, np.eye(4))
    got = res.frames[0].roadside_in_vehicle
    assert len(got) == 1 and np.linalg.norm(got[0].center_xyz[:2] - [20, 0]) < 1e-6
    kept = fuse_sequences([Detections(0, "vehicle", [])], rs, vtraj, np.eye(4),
                          FusionOptions(drop_ego=False))
    assert len(kept.frames[0].roadside_in_vehicle) == 2
