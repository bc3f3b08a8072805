"""How well one mount (or a rig of several) sees the areas that matter.

For every grid cell of every area and every reference class placed there, the points the
sensor puts on the object (:mod:`v2imap.rig.beams`) become a detection quality

    q(n) = 0                               n < N_class
    q(n) = min(1, 0.5 + 0.5 log10(n / N))  otherwise

(half credit at the detector's minimum, full credit at ten times it: detection quality grows
with the logarithm of the point count, as perception entropy models it).

*Traffic.* A vehicle on a lane rarely stands alone: in a queue cars wait ahead of it and
behind it (``headway`` metres bumper to bumper) and in the lanes beside it. Each reference
vehicle has ten neighbour slots (:data:`SLOTS`: two places ahead and two behind in its lane,
three in each neighbouring lane; reference cars), a slot existing where its centre lies on a
vehicle area running the same way; each is taken with probability ρ, the traffic level
(``traffic``; by default a simulator world's own level, measured from its traffic, and
:data:`v2imap.rig.world.DEFAULT_TRAFFIC` for a map). The kernel tests every beam that reaches
the object against the neighbours in front of it and counts the object's points once per
occupancy pattern of a fixed sample of ``PATTERNS`` patterns; a sample's quality is the mean
over the patterns, ``E[q] = mean_p q(n_p)`` (the same patterns for every candidate).

Each cell is scored in the empty scene and in every *occlusion scenario*: a queue of trucks
waiting at the stop line of one lane (each approach lane in turn), or one truck waiting in the
junction to turn across traffic (each approach's inner lane in turn); cells under the trucks
do not count in their own scenario. With a cell's weight ``w`` (its area's weight per square metre) the mount's

    score = (1 - λ) · E_w[q | empty]  +  λ · mean over scenarios E_w[q | scenario]

where λ is ``occlusion_weight`` and every q is the expectation over the traffic. Where the
world's traffic was surveyed (a simulator world: :func:`v2imap.rig.world.truck_sightings`) and
``truck_presence`` is on, each scenario weighs instead by the share of the time ``p_s`` a truck
stands at its place (at the head of its queue, or in the junction where it waits to turn):

    score = E_w[q | empty]  +  Σ_s p_s · (E_w[q | scenario s] − E_w[q | empty])

the expected quality to first order in the trucks (each one's loss counted where it stands,
as often as it stands there). A rig counts
an object if any of its sensors sees it: its quality per cell and scenario is the maximum over
its sensors. Coverage figures are the shares of the weight with ``n >= N`` for the object
alone (empty scene: ``coverage``; averaged over the scenarios: ``occlusion_coverage``) and, in
the empty scene, the expected share in traffic (``traffic_coverage``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from v2imap.core.errors import ConfigError
from v2imap.rig.areas import AreaCells, area_cells, points_in_boxes, points_in_polygon
from v2imap.rig.beams import (
    Neighbours,
    count_points,
    object_poses,
    occluder_depth,
    static_depth,
    touches,
)
from v2imap.rig.candidates import Mount
from v2imap.rig.objects import DEFAULT_MIN_POINTS, REFERENCE_OBJECTS, TRUCK
from v2imap.rig.world import PlanWorld

__all__ = ["ScoringConfig", "ScoringPlan", "CandidateScore", "RigScore", "plan_scoring",
           "score_mount", "score_rig", "rig_score_value", "quality", "occupancy_patterns", "STATUS_NAMES",
           "SLOTS"]

STATUS_NAMES = ("seen", "occluded", "blind", "out of range")
# Traffic neighbour slots of a vehicle: (name, places along the lane, lane to the left).
SLOTS = (("ahead", 1, 0), ("ahead_2", 2, 0), ("behind", -1, 0), ("behind_2", -2, 0),
         ("left_ahead", 1, 1), ("left", 0, 1), ("left_behind", -1, 1),
         ("right_ahead", 1, -1), ("right", 0, -1), ("right_behind", -1, -1))
PATTERNS = 32                                        # occupancy patterns drawn per plan
_ALIGNED = np.radians(30.0)                          # a neighbour's area runs the same way


@dataclass(frozen=True)
class ScoringConfig:
    """How candidates are scored (module docstring)."""

    grid: float = 1.0                    # m, cell of the reference-object grid
    min_points: dict[str, int] = field(default_factory=lambda: dict(DEFAULT_MIN_POINTS))
    occlusion: bool = True               # score the truck scenarios
    queue: int = 2                       # trucks per queue
    queue_gap: float = 2.0               # m between queued trucks
    occlusion_weight: float = 0.5        # λ: share of the score from the occlusion scenarios
    traffic: float | None = None         # ρ: chance each neighbour slot of a vehicle is taken (None: the world's)
    headway: float = 2.5                 # m bumper to bumper between queued vehicles
    truck_presence: bool = True          # weigh the scenarios by the world's surveyed trucks, where it has them

    def __post_init__(self) -> None:
        if not 0.1 <= self.grid <= 10.0:
            raise ConfigError(f"scoring.grid must be within 0.1..10 m, got {self.grid}", field="scoring.grid")
        for k, v in self.min_points.items():
            if k not in REFERENCE_OBJECTS:
                raise ConfigError(f"scoring.min_points: unknown class {k!r}; classes: "
                                  f"{', '.join(REFERENCE_OBJECTS)}", field="scoring.min_points")
            if not isinstance(v, int) or v < 1:
                raise ConfigError(f"scoring.min_points.{k} must be a whole number >= 1, got {v!r}",
                                  field="scoring.min_points")
        if self.queue < 1:
            raise ConfigError(f"scoring.queue must be >= 1 truck, got {self.queue}", field="scoring.queue")
        if self.queue_gap < 0:
            raise ConfigError(f"scoring.queue_gap must be >= 0 m, got {self.queue_gap}", field="scoring.queue_gap")
        if self.traffic is not None and not 0.0 <= self.traffic <= 1.0:
            raise ConfigError(f"scoring.traffic must be within 0..1, got {self.traffic}", field="scoring.traffic")
        if not 0.0 <= self.headway <= 20.0:
            raise ConfigError(f"scoring.headway must be within 0..20 m, got {self.headway}",
                              field="scoring.headway")
        if not 0.0 <= self.occlusion_weight <= 1.0:
            raise ConfigError(f"scoring.occlusion_weight must be within 0..1, got {self.occlusion_weight}",
                              field="scoring.occlusion_weight")

    def needed(self, label: str) -> int:
        return int(self.min_points.get(label, DEFAULT_MIN_POINTS[label]))


def quality(n: np.ndarray, needed: np.ndarray | int) -> np.ndarray:
    """Detection quality q(n) of the module docstring, float32."""
    n = np.asarray(n, dtype=np.float64)
    with np.errstate(divide="ignore"):
        q = 0.5 + 0.5 * np.log10(np.maximum(n, 1e-9) / needed)
    return np.where(n >= needed, np.minimum(q, 1.0), 0.0).astype(np.float32)


@dataclass
class ScoringPlan:
    """What every candidate of a world is scored on: the cells, the (cell, class) samples with
    their weights, the traffic around each vehicle sample and the occlusion scenarios (truck
    poses, samples each one excludes)."""

    cells: AreaCells
    sample_cell: np.ndarray              # (M,) cell index
    sample_class: np.ndarray             # (M,) index into classes
    classes: tuple[str, ...]
    weight: np.ndarray                   # (M,) float
    needed: np.ndarray                   # (M,) points needed
    scenarios: list[str]
    truck_poses: list[np.ndarray]        # per scenario (Q, 4)
    excluded: list[np.ndarray]           # per scenario (M,) bool: sample under a truck
    config: ScoringConfig
    traffic: float = 0.0                 # ρ used
    neighbour_offsets: np.ndarray = field(default_factory=lambda: np.zeros((0, len(SLOTS), 3)))  # (M, S, 3)
    neighbour_mask: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))   # (M,) slots present
    patterns: np.ndarray = field(default_factory=lambda: np.zeros(1, np.int64))        # (1 + K,) taken slots
    presence: np.ndarray | None = None   # (scenarios,) share of the time a truck stands there; None: λ


def _queues(world: PlanWorld, config: ScoringConfig) -> tuple[list[str], list[np.ndarray]]:
    """A queue of trucks at the downstream end of each stop-line area (lane areas without any),
    and, where there is a junction area, a truck waiting in it to turn across traffic: at the
    end of each approach's inner lane, its front 3 m short of the junction's centre."""
    kinds = {a.kind for a in world.areas}
    kind = "stop_line" if "stop_line" in kinds else "lane"
    names, poses = [], []
    L = TRUCK.size_lwh[0]
    approach = [a for a in world.areas if a.kind == kind]
    for a in approach:
        h = np.array([np.cos(a.heading), np.sin(a.heading)])
        side = np.array([-h[1], h[0]])
        front = a.polygon @ h
        lateral = float(np.mean(a.polygon @ side))
        centres = [(front.max() - k * (L + config.queue_gap) - L / 2) * h + lateral * side
                   for k in range(config.queue)]
        xy = np.asarray(centres)
        names.append(a.name)
        poses.append(object_poses(xy, world.ground_z(xy), np.full(len(xy), a.heading), TRUCK))
    junction = [a for a in world.areas if a.kind == "junction"]
    if kind != "stop_line" or not junction:
        return names, poses
    centre = junction[0].polygon.mean(axis=0)
    for a in approach:
        h = np.array([np.cos(a.heading), np.sin(a.heading)])
        side = np.array([-h[1], h[0]])
        lateral = float(np.mean(a.polygon @ side))
        same = [b for b in approach if abs((b.heading - a.heading + np.pi) % (2 * np.pi) - np.pi) < _ALIGNED]
        inner = min(same, key=lambda b: abs(float(np.mean(b.polygon @ side)) - float(centre @ side)))
        if inner is not a:
            continue
        xy = ((float(centre @ h) - 3.0 - L / 2) * h + lateral * side)[None]
        names.append(f"{a.name}_turning")
        poses.append(object_poses(xy, world.ground_z(xy), np.array([a.heading]), TRUCK))
    return names, poses


def plan_scoring(world: PlanWorld, config: ScoringConfig) -> ScoringPlan:
    """The cells, samples and scenarios of ``world`` under ``config``."""
    cells = area_cells(world.areas, config.grid)
    classes = tuple(REFERENCE_OBJECTS)
    sc, sk, sw = [], [], []
    for i, a in enumerate(world.areas):
        idx = np.flatnonzero(cells.area == i)
        for c in a.classes:
            sc.append(idx)
            sk.append(np.full(len(idx), classes.index(c)))
            sw.append(np.full(len(idx), a.weight * config.grid ** 2 / len(a.classes)))
    sample_cell = np.concatenate(sc) if sc else np.zeros(0, np.int64)
    sample_class = np.concatenate(sk) if sk else np.zeros(0, np.int64)
    weight = np.concatenate(sw) if sw else np.zeros(0)
    needed = np.array([config.needed(classes[k]) for k in range(len(classes))])[sample_class]
    names, trucks, excluded = [], [], []
    if config.occlusion:
        names, trucks = _queues(world, config)
        L, W = TRUCK.size_lwh[:2]
        for poses in trucks:
            boxes = np.column_stack([poses[:, 0], poses[:, 1], poses[:, 3], np.full(len(poses), L),
                                     np.full(len(poses), W)])
            excluded.append(points_in_boxes(cells.xy, boxes, margin=0.5)[sample_cell])
    rho = float(world.traffic if config.traffic is None else config.traffic)
    off, mask = _neighbours(world, cells, sample_cell, sample_class, classes, config.headway)
    presence = None
    if config.truck_presence and trucks and getattr(world, "trucks", None) is not None:
        presence = truck_presence(trucks, world.trucks)
    return ScoringPlan(cells, sample_cell, sample_class, classes, weight, needed, names, trucks,
                       excluded, config, rho, off, mask, occupancy_patterns(rho), presence)


def truck_presence(truck_poses: list[np.ndarray], sightings: np.ndarray) -> np.ndarray:
    """Per scenario, the share of the time a truck stands at its first place (the head of the
    queue, or the turning place): the summed weights of the ``sightings`` (N, 4: x, y, yaw,
    weight) whose centre lies within half a truck's length along and 1.5 m across that place,
    heading the same way (within 30°)."""
    out = np.zeros(len(truck_poses))
    if len(sightings) == 0:
        return out
    half = TRUCK.size_lwh[0] / 2
    for s, poses in enumerate(truck_poses):
        x, y, _, yaw = poses[0]
        d = sightings[:, :2] - (x, y)
        u = d[:, 0] * np.cos(yaw) + d[:, 1] * np.sin(yaw)
        v = -d[:, 0] * np.sin(yaw) + d[:, 1] * np.cos(yaw)
        same = np.abs((sightings[:, 2] - yaw + np.pi) % (2 * np.pi) - np.pi) < _ALIGNED
        out[s] = float(np.sum(sightings[same & (np.abs(u) < half) & (np.abs(v) < 1.5), 3]))
    return out


def _mix(empty: float, occ: list[float], plan: ScoringPlan) -> float:
    """The score from the expected quality in the empty scene and in each scenario (module
    docstring: λ-weighted mean, or weighted by the trucks' presence)."""
    if not occ:
        return empty
    if plan.presence is not None:
        return empty + float(np.dot(plan.presence, np.asarray(occ) - empty))
    lam = plan.config.occlusion_weight
    return (1 - lam) * empty + lam * float(np.mean(occ))


def _lane_width(area) -> float:
    """Width of an area across its heading, m."""
    side = np.array([-np.sin(area.heading), np.cos(area.heading)])
    return float(np.ptp(area.polygon @ side))


def _neighbours(world: PlanWorld, cells: AreaCells, sample_cell: np.ndarray, sample_class: np.ndarray,
                classes: tuple[str, ...], headway: float) -> tuple[np.ndarray, np.ndarray]:
    """Traffic neighbour slots (:data:`SLOTS`) of every vehicle sample: offsets (M, S, 3) of a
    reference car's centre in the sample object's frame, and the mask (M,) of the slots whose
    centre lies on a vehicle area running the same way (a queue's head has no car ahead; a
    one-lane road has no car beside)."""
    car = REFERENCE_OBJECTS["Car"]
    m = len(sample_cell)
    off = np.zeros((m, len(SLOTS), 3))
    mask = np.zeros(m, dtype=np.int64)
    veh = [a for a in world.areas if "Car" in a.classes or "Van" in a.classes]
    lanes = [_lane_width(a) for a in veh if _lane_width(a) < 6.0]
    default_w = float(np.median(lanes)) if lanes else 3.5
    widths = np.array([min(_lane_width(a), default_w) for a in world.areas])
    pitch = car.size_lwh[0] + headway                    # one queued car to the next
    for k, label in enumerate(classes):
        if label not in ("Car", "Van"):
            continue
        sel = np.flatnonzero(sample_class == k)
        obj = REFERENCE_OBJECTS[label]
        first = obj.size_lwh[0] / 2 + headway + car.size_lwh[0] / 2
        w = widths[cells.area[sample_cell[sel]]]
        for s_i, (_, along, side) in enumerate(SLOTS):
            if side == 0:
                off[sel, s_i, 0] = np.sign(along) * (first + (abs(along) - 1) * pitch)
            else:
                off[sel, s_i, 0] = along * pitch
                off[sel, s_i, 1] = side * w
        off[sel, :, 2] = (car.height - obj.height) / 2
    heading = cells.heading[sample_cell]
    c, s = np.cos(heading), np.sin(heading)
    xy = cells.xy[sample_cell]
    for k in range(len(SLOTS)):
        cand = np.flatnonzero(np.any(off[:, k, :2] != 0, axis=1))
        if len(cand) == 0:
            continue
        u, v = off[cand, k, 0], off[cand, k, 1]
        pts = xy[cand] + np.column_stack([c[cand] * u - s[cand] * v, s[cand] * u + c[cand] * v])
        present = np.zeros(len(cand), dtype=bool)
        for a in veh:
            gap = np.abs((heading[cand] - a.heading + np.pi) % (2 * np.pi) - np.pi)
            test = ~present & (gap < _ALIGNED)
            if np.any(test):
                present[test] = points_in_polygon(pts[test], a.polygon)
        mask[cand[present]] |= 1 << k
    return off, mask


def occupancy_patterns(rho: float, count: int = PATTERNS) -> np.ndarray:
    """(1 + count,) int64 occupancy patterns of the :data:`SLOTS`, bit k set where slot k is
    taken: first the empty pattern (the object alone), then ``count`` patterns with each slot
    taken with probability ``rho`` (none when ``rho`` is 0). A fixed draw (seed 0), the same
    for every candidate, so the expectation's sampling error does not reorder them."""
    if rho <= 0.0:
        return np.zeros(1, np.int64)
    taken = np.random.default_rng(0).random((count, len(SLOTS))) < rho
    return np.concatenate([[0], (taken.astype(np.int64) << np.arange(len(SLOTS))).sum(axis=1)])


@dataclass
class CandidateScore:
    """One mount's figures. ``quality`` (1 + scenarios, M) float32 expected quality per sample
    in traffic; ``seen`` (1 + scenarios, M) bool the object alone gets its points;
    ``traffic_seen`` (M,) float32 the chance it gets them in traffic (empty scene);
    ``car_points`` (cells,) points on the reference car in the empty scene; ``status``
    (cells,) index into :data:`STATUS_NAMES` for the car; ``figures`` the scalar and per-area
    figures."""

    mount: Mount
    quality: np.ndarray
    seen: np.ndarray
    traffic_seen: np.ndarray
    car_points: np.ndarray
    status: np.ndarray
    figures: dict


@dataclass
class RigScore:
    """A rig of several mounts: the same figures as one candidate, combined."""

    members: list[str]
    quality: np.ndarray
    seen: np.ndarray
    traffic_seen: np.ndarray
    car_points: np.ndarray
    status: np.ndarray
    figures: dict


def _counts(mount: Mount, depth: np.ndarray, plan: ScoringPlan, world: PlanWorld, use_kernels: bool,
            base: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
    """(M, 1 + K) points per sample against ``depth``, per occupancy pattern (``plan.patterns``).
    With ``base`` (counts against a depth ``base[1]``), only samples whose beams include one
    that ``depth`` shortened are counted again; the others keep their base count."""
    xy = plan.cells.xy
    gz = world.ground_z(xy)
    T = mount.T_world_sensor
    shape = (len(plan.sample_cell), len(plan.patterns))
    out = np.zeros(shape, dtype=np.int32) if base is None else base[0].copy()
    columns = None if base is None else np.any(depth < base[1], axis=0)
    car = REFERENCE_OBJECTS["Car"]
    for k, label in enumerate(plan.classes):
        sel = np.flatnonzero(plan.sample_class == k)
        if len(sel) == 0:
            continue
        obj = REFERENCE_OBJECTS[label]
        c = plan.sample_cell[sel]
        poses = object_poses(xy[c], gz[c], plan.cells.heading[c], obj)
        if columns is not None:
            hit = touches(T, mount.sensor, poses, obj, columns)
            sel, poses = sel[hit], poses[hit]
        out[sel] = count_points(T, mount.sensor, depth, poses, obj, use_kernels=use_kernels,
                                neighbours=Neighbours(plan.neighbour_offsets[sel], plan.neighbour_mask[sel],
                                                      car, plan.patterns))
    return out


def _expected(counts: np.ndarray, plan: ScoringPlan) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """From the counts per occupancy pattern (M, 1 + K): expected quality in traffic (M,), seen
    alone (M,) bool, chance of being seen in traffic (M,)."""
    need = plan.needed[:, None]
    alone = counts[:, 0]
    counts = counts[:, 1:] if counts.shape[1] > 1 else counts
    q = np.mean(quality(counts, need), axis=1, dtype=np.float64)
    seen = np.mean(counts >= need, axis=1, dtype=np.float64)
    return q.astype(np.float32), alone >= plan.needed, seen.astype(np.float32)


def _car_status(mount: Mount, depth: np.ndarray, plan: ScoringPlan, world: PlanWorld,
                use_kernels: bool) -> tuple[np.ndarray, np.ndarray]:
    """Points on the reference car at every cell, and the cell's status (seen, occluded by the
    static scene, blind under the lowest beam, out of range)."""
    car = REFERENCE_OBJECTS["Car"]
    xy = plan.cells.xy
    gz = world.ground_z(xy)
    poses = object_poses(xy, gz, plan.cells.heading, car)
    T = mount.T_world_sensor
    n = count_points(T, mount.sensor, depth, poses, car, use_kernels=use_kernels)
    free = count_points(T, mount.sensor, np.full_like(depth, np.inf), poses, car, use_kernels=use_kernels)
    need = plan.config.needed("Car")
    top = np.column_stack([xy, gz + car.height]) - T[:3, 3]
    s = top @ T[:3, :3]                                   # sensor frame
    el = np.arctan2(s[:, 2], np.hypot(s[:, 0], s[:, 1]))
    blind = el < mount.sensor.elevations_rad()[0]
    status = np.full(len(xy), 3, dtype=np.int8)
    status[(free < need) & blind] = 2
    status[(free >= need) & (n < need)] = 1
    status[n >= need] = 0
    return n, status


def _figures(q: np.ndarray, seen: np.ndarray, traffic_seen: np.ndarray, plan: ScoringPlan,
             status: np.ndarray, areas) -> dict:
    """Score, coverage, occlusion coverage, blind area, per area."""
    w = plan.weight

    def mean(values, weights):
        return float(np.sum(values * weights) / np.sum(weights)) if np.sum(weights) > 0 else 0.0

    occ_q, occ_cov = [], []
    for s, ex in enumerate(plan.excluded):
        ws = np.where(ex, 0.0, w)
        occ_q.append(mean(q[s + 1], ws))
        occ_cov.append(mean(seen[s + 1], ws))
    empty_q = mean(q[0], w)
    fig = {
        "score": _mix(empty_q, occ_q, plan),
        "quality": empty_q,
        "coverage": mean(seen[0], w),
        "traffic_coverage": mean(traffic_seen, w),
        "occlusion_coverage": float(np.mean(occ_cov)) if occ_cov else None,
        "blind_m2": float(np.count_nonzero(status == 2) * plan.cells.cell ** 2),
        "occluded_m2": float(np.count_nonzero(status == 1) * plan.cells.cell ** 2),
    }
    per_area = {}
    area_of = plan.cells.area[plan.sample_cell]
    for i, a in enumerate(areas):
        sel = area_of == i
        if not np.any(sel):
            continue
        entry = {"coverage": mean(seen[0, sel], w[sel])}
        if plan.excluded:
            entry["occlusion_coverage"] = float(np.mean([mean(seen[s + 1, sel], np.where(ex[sel], 0.0, w[sel]))
                                                         for s, ex in enumerate(plan.excluded)]))
        per_area[a.name] = {k: round(v, 4) for k, v in entry.items()}
    fig["areas"] = per_area
    per_class = {}
    for k, label in enumerate(plan.classes):
        sel = plan.sample_class == k
        if np.any(sel):
            per_class[label] = round(mean(seen[0, sel], w[sel]), 4)
    fig["class_coverage"] = per_class
    return fig


def score_mount(world: PlanWorld, plan: ScoringPlan, mount: Mount, *, use_kernels: bool = True) -> CandidateScore:
    """Score one mount (module docstring).

    Parameters
    ----------
    world
        The scene and areas.
    plan
        :func:`plan_scoring` of the world.
    mount
        The candidate.
    use_kernels
        False: numpy twins of the kernels.

    Returns
    -------
    CandidateScore
    """
    T = mount.T_world_sensor
    depth = static_depth(world.caster, T, mount.sensor)
    n0 = _counts(mount, depth, plan, world, use_kernels)
    q0, seen0, traffic_seen = _expected(n0, plan)
    q, seen = [q0], [seen0]
    for poses in plan.truck_poses:
        d = occluder_depth(T, mount.sensor, depth, poses, TRUCK, use_kernels=use_kernels)
        qs, ss, _ = _expected(_counts(mount, d, plan, world, use_kernels, base=(n0, depth)), plan)
        q.append(qs)
        seen.append(ss)
    q, seen = np.stack(q), np.stack(seen)
    car, status = _car_status(mount, depth, plan, world, use_kernels)
    fig = _figures(q, seen, traffic_seen, plan, status, world.areas)
    fig["mean_points_car"] = float(np.mean(car)) if len(car) else 0.0
    return CandidateScore(mount, q, seen, traffic_seen, car, status, fig)


def rig_score_value(plan: ScoringPlan, members: list[CandidateScore]) -> float:
    """The score of a rig alone (what the search compares; :func:`score_rig` gives every figure)."""
    q = members[0].quality if len(members) == 1 else np.max(np.stack([m.quality for m in members]), axis=0)
    w = plan.weight
    empty = float(np.dot(q[0], w) / w.sum()) if w.sum() > 0 else 0.0
    occ = []
    for s, ex in enumerate(plan.excluded):
        ws = np.where(ex, 0.0, w)
        occ.append(float(np.dot(q[s + 1], ws) / ws.sum()) if ws.sum() > 0 else 0.0)
    return _mix(empty, occ, plan)


def score_rig(plan: ScoringPlan, members: list[CandidateScore], areas) -> RigScore:
    """A rig: an object counts if any member sees it (maximum quality per sample and scenario)."""
    if not members:
        raise ValueError("a rig needs at least one member")
    q = np.max(np.stack([m.quality for m in members]), axis=0)
    seen = np.any(np.stack([m.seen for m in members]), axis=0)
    traffic_seen = np.max(np.stack([m.traffic_seen for m in members]), axis=0)
    car = np.max(np.stack([m.car_points for m in members]), axis=0)
    status = np.min(np.stack([m.status for m in members]), axis=0)
    return RigScore([m.mount.name for m in members], q, seen, traffic_seen, car, status,
                    _figures(q, seen, traffic_seen, plan, status, areas))
