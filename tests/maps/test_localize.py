"""Localization in a roadside map: global initialization, tracking accuracy, dropouts,
kidnapping, health gates, kernels vs their numpy twins, bad inputs. Ground truth is the
simulator's; the map is what the roadside HDL-32E sees of the static scene, in its own frame
(as build-map makes it: the map frame is the first roadside LiDAR frame)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from v2imap.cli.localize import parse_region
from v2imap.core.errors import InputError, UsageError
from v2imap.core.geometry import T_from_xyzrpy, invert_T, rotation_angle_deg
from v2imap.core.pointcloud import deskew, voxel_centroids
from v2imap.core.scan import Scan
from v2imap.maps.localization import (
    LocalizationMap,
    LocalizeConfig,
    LocalizeNdtConfig,
    Localizer,
    ScanConfig,
    SearchConfig,
    SearchRegion,
    StartConfig,
    localize_scans,
    prepare_scan,
)
from v2imap.maps.localization import _kernels as K
from v2imap.maps.localization._geometry import nms, nms_reference
from v2imap.maps.localization.prepared_scan import scan_crop
from v2imap.sim import VLP16, simulate_scan
from v2imap.sim.worlds import simulated_world

SEED = 1
FRAMES = 40


@pytest.fixture(scope="module")
def world():
    w = simulated_world(SEED, FRAMES)
    return {"scn": w.scenario, "lmap": LocalizationMap.build(w.map_points),
            "T_world_map": w.T_world_map, "scans": w.scans, "gt": list(w.gt_T_map_lidar),
            "caster": w.scenario.scene.caster()}


def _err(T, G):
    return float(np.linalg.norm(T[:3, 3] - G[:3, 3])), rotation_angle_deg(invert_T(G) @ T)


# ---------------------------------------------------------------------------- kernels


def test_kernels_match_numpy_twins():
    rng = np.random.default_rng(0)
    field = rng.random((60, 80)).astype(np.float32)
    origin = np.array([-10.0, -5.0])
    pts = rng.uniform(-8, 8, (50, 2))
    yaws = np.linspace(0, 2 * np.pi, 13, endpoint=False)
    cand = rng.uniform(-5, 20, (30, 2))
    a = K.grid_scores(field, origin, 0.5, pts, yaws, cand)
    b = K.grid_scores_numpy(field, origin, 0.5, pts, yaws, cand)
    np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6)
    poses = np.column_stack([cand, rng.uniform(-np.pi, np.pi, len(cand))])
    np.testing.assert_allclose(K.pose_scores(field, origin, 0.5, pts, poses),
                               K.pose_scores_numpy(field, origin, 0.5, pts, poses), rtol=1e-5, atol=1e-6)
    # a point set lying exactly on the field's only bright cells scores 1 at the right pose
    f = np.zeros((40, 40), np.float32)
    f[10, 20] = f[25, 5] = 1.0
    pts2 = np.array([[20.5, 10.5], [5.5, 25.5]]) * 0.5 - 3.0      # cell centres, shifted by -3
    s = K.pose_scores(f, np.zeros(2), 0.5, pts2, np.array([[3.0, 3.0, 0.0], [3.2, 3.0, 0.0], [0, 0, 0]]))
    assert s[0] == pytest.approx(1.0) and s[1] == pytest.approx(1.0) and s[2] == 0.0


def test_subgrid_scores_are_pose_scores_bit_for_bit():
    rng = np.random.default_rng(3)
    field = rng.random((70, 90)).astype(np.float32)
    origin = np.array([-12.0, -6.0])
    pts = rng.uniform(-9, 9, (60, 2))
    seeds = np.column_stack([rng.uniform(-4, 30, (17, 2)), rng.uniform(-np.pi, np.pi, 17)])
    dxy, dyaw = np.linspace(-0.75, 0.75, 5), np.linspace(-0.1, 0.1, 5)
    off = K.subgrid_offsets(dxy, dyaw)
    poses = (seeds[:, None, :] + off[None, :, :]).reshape(-1, 3)
    ref = K.pose_scores(field, origin, 0.5, pts, poses).reshape(len(seeds), -1)
    got = K.subgrid_scores(field, origin, 0.5, pts, seeds, dxy, dyaw)
    assert got.shape == (17, 125) and np.array_equal(got, ref)
    np.testing.assert_allclose(got, K.subgrid_scores_numpy(field, origin, 0.5, pts, seeds, dxy, dyaw),
                               rtol=1e-5, atol=1e-6)
    assert K.subgrid_scores(field, origin, 0.5, pts, seeds[:0], dxy, dyaw).shape == (0, 125)


def test_crop_deskew_matches_numpy_twin(world):
    scan = world["scans"][12]
    pts, t = scan.points_xyz, scan.fields["time_offset_ns"]
    keep = scan_crop(pts, LocalizeConfig()).keep
    for twist in ([8.0, 0.3, 0.0, 0.0, 0.0, 0.25], [5.0, -1.0, 0.2, 0.01, -0.02, 0.4],
                  [3.0, 0.0, 0.0, 0.0, 0.0, 0.0]):
        a = K.crop_deskew(pts, keep, t, np.array(twist))
        b = K.crop_deskew_numpy(pts, keep, t, np.array(twist))
        assert a.shape == (int(keep.sum()), 3)
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-12)
    with pytest.raises(ValueError, match="time offsets"):
        K.crop_deskew(pts, keep, t[:-1], np.zeros(6))
    # the prepared scan: deskewed with the kernel, downsampled like voxel_centroids
    v = np.array([8.0, 0.3, 0.0, 0.0, 0.0, 0.25])
    prep = prepare_scan(pts, LocalizeConfig(), time_offset_ns=t, velocity=v)
    ref = deskew(pts[keep], t[keep], v)
    np.testing.assert_allclose(prep.cropped_xyz, ref, rtol=0, atol=1e-12)
    np.testing.assert_allclose(prep.points_xyz, voxel_centroids(ref, 0.5)[0], rtol=0, atol=1e-9)


def test_nms_matches_seed_by_seed_reference():
    rng = np.random.default_rng(7)
    for k in (0, 1, 5, 60, 400):
        xy = np.round(rng.uniform(-10, 10, (k, 2)), 1)     # ties and exact threshold distances
        seeds = np.column_stack([xy, rng.uniform(-np.pi, np.pi, k)])
        for dist, dyaw, keep in ((1.5, 0.2, 200), (3.0, 0.5, 20), (0.5, 0.05, 1)):
            assert np.array_equal(nms(seeds, dist, dyaw, keep), nms_reference(seeds, dist, dyaw, keep))


# ---------------------------------------------------------------------------- bad input


def test_region_parse_and_errors():
    r = parse_region("1 2 30")
    assert r.center_xy == (1.0, 2.0) and r.radius == 30.0
    assert r.contains(np.array([[1, 31], [1, 33]])).tolist() == [True, False]
    b = parse_region("-5, -5, 5, 5")
    assert b.contains(np.array([[0, 0], [6, 0]])).tolist() == [True, False]
    with pytest.raises(UsageError, match=r'--region takes "x y radius" or "xmin ymin xmax ymax"'):
        parse_region("1 2")
    with pytest.raises(UsageError, match="--region takes"):
        parse_region("0 0 -3")
    with pytest.raises(UsageError, match="voxel must be > 0 m"):
        ScanConfig(voxel=0)


def test_map_too_small():
    with pytest.raises(InputError, match="the map has 10 finite points; a localization map needs at least 1000"):
        LocalizationMap.build(np.zeros((10, 3)))


def test_stamp_needed_for_dropped_frame(world):
    with pytest.raises(UsageError, match=r"a dropped frame \(None\) needs its stamp"):
        localize_scans([None], world["lmap"])


# ---------------------------------------------------------------------------- global search


def test_level_frame_matches_the_true_ground(world):
    """The map frame is the tilted roadside LiDAR frame; the fitted level frame's z axis must be
    the world's up axis and its origin on the road."""
    T_world_level = world["T_world_map"] @ world["lmap"].T_map_level
    up = T_world_level[:3, 2]
    assert math.degrees(math.acos(np.clip(up[2], -1, 1))) < 0.3
    assert abs(T_world_level[2, 3]) < 0.1


def test_global_initialization_anywhere_on_the_roads(world):
    scn, lmap = world["scn"], world["lmap"]
    loc = Localizer(lmap)
    rng = np.random.default_rng(11)
    hw = scn.layout.half_width
    correct = 0
    trials = 8
    for _ in range(trials):
        along, across = rng.uniform(-45, 45), rng.uniform(-hw + 1, hw - 1)
        x, y = (along, across) if rng.random() < 0.5 else (across, along)
        Tw = T_from_xyzrpy(x, y, 1.65, 0, 0, rng.uniform(-np.pi, np.pi))
        G = invert_T(world["T_world_map"]) @ Tw
        scan = simulate_scan(world["caster"], Tw, VLP16, rng)
        best, why, _ = loc.find_pose(scan.points_xyz)
        if best is not None:
            e, a = _err(best.T_map_lidar, G)
            correct += e < 0.2 and a < 1.0
    assert correct >= trials - 1


def test_region_restricts_the_search(world):
    """A region that excludes the true position cannot yield it."""
    lmap = world["lmap"]
    G = world["gt"][20]
    far = SearchRegion(center_xy=(float(G[0, 3]) + 60.0, float(G[1, 3])), radius=5.0)
    loc = Localizer(lmap, LocalizeConfig(search=SearchConfig(region=far)))
    prep = prepare_scan(world["scans"][20].points_xyz, loc.config, loc.rng)
    for h in loc.search(prep):
        assert np.linalg.norm(h.T_map_lidar[:2, 3] - G[:2, 3]) > 20.0


# ---------------------------------------------------------------------------- tracking


def test_tracking_accuracy_from_automatic_start(world):
    res = localize_scans(world["scans"], world["lmap"])
    states = [f.state for f in res.frames]
    assert states[0] == "init" and res.init_frame == 0
    assert all(s in ("tracking", "init") for s in states), states
    et, er = zip(*[_err(f.T_map_lidar, G) for f, G in zip(res.frames, world["gt"], strict=True)], strict=True)
    assert math.sqrt(np.mean(np.square(et))) <= 0.05
    assert math.sqrt(np.mean(np.square(er))) <= 0.1
    f = res.frames[10]
    assert f.covariance.shape == (6, 6) and np.all(np.isfinite(f.std_xyz_m))
    msg = f.pose_message()
    assert msg["valid"] and len(msg["covariance"]) == 36 and msg["stamp_ns"] == f.stamp_ns


def test_line_support_refinement_tightens_tracking(world):
    """ndt.refine_line_support: accepted poses aligned again with the line-support model (the
    roadside map's sparse far parts hold one scan line per voxel) track more closely."""
    rmse = {}
    for refine in (True, False):
        res = localize_scans(world["scans"], world["lmap"],
                             LocalizeConfig(ndt=LocalizeNdtConfig(refine_line_support=refine)))
        et, er = zip(*[_err(f.T_map_lidar, G) for f, G in zip(res.frames, world["gt"], strict=True)],
                     strict=True)
        rmse[refine] = (math.sqrt(np.mean(np.square(et))), math.sqrt(np.mean(np.square(er))))
    assert rmse[True][0] <= 0.005 and rmse[True][1] <= 0.02, rmse
    assert rmse[False][1] > 2 * rmse[True][1], rmse


def test_dropout_bridged_and_recovered(world):
    scans = list(world["scans"])
    stamps = [s.stamp_ns for s in scans]
    for i in range(15, 25):
        scans[i] = None
    scans[27] = Scan(np.zeros((0, 3)), stamps[27])     # an empty frame too
    res = localize_scans(scans, world["lmap"], stamps_ns=stamps)
    assert [f.state for f in res.frames[15:25]] == ["bridged"] * 10
    assert res.frames[15].reason == "dropped frame"
    assert res.frames[27].state == "bridged" and "empty frame" in res.frames[27].reason
    # bridged frames carry a growing covariance
    assert res.frames[24].std_xyz_m[0] > res.frames[15].std_xyz_m[0]
    back = [i for i in range(25, 30) if res.frames[i].state in ("tracking", "recovered")
            and _err(res.frames[i].T_map_lidar, world["gt"][i])[0] < 0.1]
    assert back and back[0] <= 25 + 4


def test_kidnap_detected_and_recovered(world):
    loc = Localizer(world["lmap"])
    frames = []
    for i, scan in enumerate(world["scans"]):
        if i == 20:
            loc.perturb(T_from_xyzrpy(3.0 * math.cos(0.7), 3.0 * math.sin(0.7), 0, 0, 0,
                                      math.radians(20)))
        frames.append(loc.process(scan))
    assert frames[20].state in ("recovered", "lost")
    assert "vs prediction" in frames[20].reason or "nvtl" in frames[20].reason
    good = [i for i in range(20, 25) if _err(frames[i].T_map_lidar, world["gt"][i])[0] < 0.1]
    assert good and good[0] <= 24
    assert all(_err(f.T_map_lidar, G)[0] < 0.1 for f, G in zip(frames[25:], world["gt"][25:], strict=True))


def test_given_init_pose(world):
    G = world["gt"][0]
    init = G @ T_from_xyzrpy(1.0, -0.8, 0.1, 0, 0, math.radians(8))
    res = localize_scans(world["scans"][:5], world["lmap"], init_T_map_lidar=init)
    assert res.frames[0].state == "init" and res.frames[0].source == "init"
    assert _err(res.frames[4].T_map_lidar, world["gt"][4])[0] < 0.05


def test_real_hdl32_second_scan_localizes_in_map_of_first(shared_data):
    """Real HDL-32E pair: no initial pose; the result must be the NDT optimum of the reference
    (koide3/ndt_omp DIRECT7, REFERENCE.md) within 10 cm and 1 degree."""
    from v2imap.io.clouds import read_pcd

    pair = shared_data / "hdl32_pair"
    lmap = LocalizationMap.build(read_pcd(pair / "target.pcd").points_xyz)
    res = localize_scans([read_pcd(pair / "source.pcd")], lmap)
    f = res.frames[0]
    assert f.state == "init" and f.source == "global"
    ref = np.array([[0.999940395, 0.0107783535, -0.00173688447, 0.480848938],
                    [-0.0107895471, 0.999920189, -0.0065701222, 0.11264015],
                    [0.00166593073, 0.00658847066, 0.999976933, -0.0212911814],
                    [0, 0, 0, 1]])
    e, a = _err(f.T_map_lidar, ref)
    assert e < 0.1 and a < 1.0


def test_wrong_global_start_is_rejected_during_probation(world):
    """A start whose next frame does not track (here: the belief is kidnapped 3 m / 20° right
    after the start) loses its pose and the global search runs again on that frame."""
    loc = Localizer(world["lmap"])
    f0 = loc.process(world["scans"][0])
    assert f0.state == "init" and loc.probation == loc.config.start.probation_frames
    loc.perturb(T_from_xyzrpy(3.0, 0.0, 0, 0, 0, math.radians(20)))
    frames = [f0] + [loc.process(s) for s in world["scans"][1:6]]
    assert frames[0].state == "uninitialized" and "start rejected" in frames[0].reason
    assert not frames[0].has_pose
    restart = next(i for i, f in enumerate(frames) if f.state == "init")
    assert restart <= 3 and frames[restart].source == "global"
    assert all(f.state == "uninitialized" for f in frames[:restart])   # no wrong pose kept
    for i in range(restart, 6):
        assert _err(frames[i].T_map_lidar, world["gt"][i])[0] < 0.1
    assert loc.probation == 0                        # the new start passed its probation
    # a car's roll/pitch rates are not estimated from NDT noise
    assert loc.velocity is not None and np.all(loc.velocity[3:5] == 0.0)


def test_global_start_refuses_a_weak_or_locally_ambiguous_winner(world):
    scan = world["scans"][20].points_xyz
    best, why, hyps = Localizer(world["lmap"], LocalizeConfig(start=StartConfig(min_rank_score=5.0))).find_pose(scan)
    assert best is None and why.startswith("weak") and hyps
    best, why, _ = Localizer(world["lmap"]).find_pose(scan)
    # one sweep, not deskewed (find_pose has no velocity): a rigid fit of the smeared sweep
    # lands between its start (the truth) and its middle, so the right place is within half
    # the sweep's travel (the wrong places are far farther away)
    travel = float(np.linalg.norm(world["gt"][21][:3, 3] - world["gt"][20][:3, 3]))
    assert best is not None and _err(best.T_map_lidar, world["gt"][20])[0] < 0.5 * travel + 0.05
