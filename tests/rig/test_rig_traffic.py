"""Traffic around the reference vehicles: the world's traffic level, the neighbour slots each
vehicle sample gets, and what the traffic takes from a mount's score."""

from __future__ import annotations

import numpy as np
import pytest

from v2imap.rig import (
    SLOTS,
    ScoringConfig,
    candidate_mounts,
    occupancy_patterns,
    plan_scoring,
    score_mount,
    sensor_model,
)


@pytest.fixture(scope="module")
def plans(rig_world):
    cfg = dict(grid=2.0, occlusion=False)
    return {rho: plan_scoring(rig_world, ScoringConfig(traffic=rho, **cfg)) for rho in (0.0, 0.5, 1.0)}


def test_world_traffic_level(rig_world):
    """The four-way world queues cars at its red approaches: some queue slots are taken, not all."""
    assert 0.1 < rig_world.traffic < 0.9
    assert plan_scoring(rig_world, ScoringConfig(grid=4.0, occlusion=False)).traffic == rig_world.traffic


def test_occupancy_patterns():
    assert occupancy_patterns(0.0).tolist() == [0]
    p = occupancy_patterns(0.5)
    assert p[0] == 0 and len(p) == 33
    taken = (p[1:, None] >> np.arange(len(SLOTS))) & 1
    assert 0.35 < taken.mean() < 0.65
    assert np.all(occupancy_patterns(1.0)[1:] == (1 << len(SLOTS)) - 1)


def test_neighbour_slots():
    """Vehicles get slots where a neighbour could stand: none ahead of a car at the head of a
    stop-line queue (the crosswalk is there), both ways in the middle of a lane; pedestrians and
    cyclists get none."""
    from v2imap.rig import sim_world

    world = sim_world("fourway", 0, extent=40.0)
    plan = plan_scoring(world, ScoringConfig(grid=2.0, occlusion=False))
    names = [a.name for a in world.areas]
    area = plan.cells.area[plan.sample_cell]
    cls = np.array(plan.classes)[plan.sample_class]
    ahead = (plan.neighbour_mask >> 0) & 1
    behind = (plan.neighbour_mask >> 2) & 1
    assert np.all(plan.neighbour_mask[np.isin(cls, ["Pedestrian", "Cyclist"])] == 0)
    stop = (area == names.index("east_in0_stop")) & (cls == "Car")
    head = stop & (plan.cells.xy[plan.sample_cell][:, 0] == plan.cells.xy[plan.sample_cell][stop, 0].min())
    assert head.any() and np.all(ahead[head] == 0) and np.all(behind[head] == 1)
    lane = (area == names.index("east_in0")) & (cls == "Car")
    assert np.mean(ahead[lane] & behind[lane]) > 0.5


def test_traffic_lowers_a_low_mount_more(rig_world, plans):
    """Cars queued around each reference vehicle hide more of the lanes from 2.5 m than from
    6 m; without traffic the score is that of the objects alone."""
    hdl = sensor_model("HDL-32E")
    low, high = candidate_mounts(rig_world, ((9.0, -9.0),), False, (2.5, 6.0), (0.0,), [hdl])
    fig = {rho: [score_mount(rig_world, p, m).figures for m in (low, high)] for rho, p in plans.items()}
    for f in fig[0.0]:
        assert f["traffic_coverage"] == pytest.approx(f["coverage"])
    drop = [fig[0.0][i]["quality"] - fig[1.0][i]["quality"] for i in (0, 1)]
    assert drop[0] > drop[1] > 0, drop
    assert fig[0.0][0]["quality"] >= fig[0.5][0]["quality"] >= fig[1.0][0]["quality"]


@pytest.mark.parametrize("world", ["fourway", "tjunction"])
def test_traffic_draws_share_the_world(world):
    """The bench measures each candidate over traffic draws of one world
    (``build_world(traffic_seed=k)``): draw 0 is the seed's own traffic, other draws change the
    traffic and keep the static scene and the mount."""
    from v2imap.sim import build_world

    own = build_world(world, 1, 10)
    zero, other = (build_world(world, 1, 10, traffic_seed=k) for k in (0, 3))
    st = int(own.stamps_ns[5])

    def centres(scn):
        return np.array([b.center_xyz for b in scn.world_boxes(st)])

    assert np.array_equal(centres(own), centres(zero))
    assert centres(own).shape != centres(other).shape or not np.allclose(centres(own), centres(other))
    np.testing.assert_array_equal(own.T_world_mount, other.T_world_mount)
    assert [m.name for m in own.scene.meshes] == [m.name for m in other.scene.meshes]
    for a, b in zip(own.scene.meshes, other.scene.meshes, strict=True):
        np.testing.assert_array_equal(a.vertices, b.vertices)


def test_truck_presence_weighs_the_scenarios(rig_world):
    """The four-way world's survey finds its truck waiting to turn at one place all the time:
    that scenario weighs 1, and the score is the empty scene's quality less that truck's loss
    (plus the rarer queue trucks' losses); without the survey the λ-weighted mean is used."""
    from v2imap.rig.scoring import truck_presence

    plan = plan_scoring(rig_world, ScoringConfig(grid=4.0))
    assert plan.presence is not None and len(plan.presence) == len(plan.scenarios)
    turning = [p for n, p in zip(plan.scenarios, plan.presence, strict=True) if n.endswith("_turning")]
    assert sorted(turning)[-1] == pytest.approx(1.0) and sum(turning) == pytest.approx(1.0)
    assert np.all(plan.presence >= 0)
    # a sighting counts at its place only (heading and position), weighted by its share
    poses = plan.truck_poses[0]
    x, y, _, yaw = poses[0]
    sight = np.array([[x + 1.0, y, yaw, 0.25], [x, y, yaw + np.pi, 0.5], [x + 20.0, y + 20.0, yaw, 0.5]])
    assert truck_presence([poses], sight)[0] == pytest.approx(0.25)

    mount = candidate_mounts(rig_world, ((6.0, -6.0),), False, (4.5,), (0.0,), [sensor_model("VLP-16")])[0]
    s = score_mount(rig_world, plan, mount)
    w = plan.weight
    empty = float(np.dot(s.quality[0], w) / w.sum())
    occ = [float(np.dot(s.quality[k + 1], np.where(ex, 0, w)) / np.where(ex, 0, w).sum())
           for k, ex in enumerate(plan.excluded)]
    assert s.figures["score"] == pytest.approx(empty + float(np.dot(plan.presence, np.subtract(occ, empty))), rel=1e-5)
    uniform = plan_scoring(rig_world, ScoringConfig(grid=4.0, truck_presence=False))
    assert uniform.presence is None
    lam = uniform.config.occlusion_weight
    assert score_mount(rig_world, uniform, mount).figures["score"] == pytest.approx(
        (1 - lam) * empty + lam * float(np.mean(occ)), rel=1e-5)
