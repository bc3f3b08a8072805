"""Traffic at a :class:`~v2imap.sim.junction.JunctionLayout`.

The ego vehicle comes in on one approach, in its inner lane, starting 40–60 m before the
junction's centre, and goes straight through (or turns where the road ends: the stem of a T).
Signal phase: the ego's road is green. On it, a car drives ahead of the ego; the ego's other
lanes carry traffic or a truck turning right at walking pace with a queue behind it; on the
opposite approach a truck waits in the junction to turn left (hiding the lanes beside it from
the ego), a car queues behind it, and traffic flows past it. The other approaches queue at their
stop lines; pedestrians and cyclists cross them. Parking strips hold rows of parked cars.

Nothing collides: every candidate is checked against those already kept at every frame
(boxes in the ground plane) and dropped if it would touch one.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from v2imap.sim.junction import JunctionLayout
from v2imap.sim.paths import Path2D
from v2imap.sim.traffic import _PAINT, Actor, _size, object_mesh

__all__ = ["TrafficSpec", "junction_traffic", "opposite_arm", "turn_arm"]

FAR = 200.0   # paths start and end this far out along their arms


@dataclass(frozen=True)
class TrafficSpec:
    """How busy the junction is: ``density`` scales the queues and flows (1: one to three
    vehicles per queued lane); ``parked`` is the share of parking-strip slots taken;
    ``turning_truck`` the chance of a slow right-turning truck with a queue on the ego's
    road."""

    density: float = 1.0
    parked: float = 0.6
    turning_truck: float = 0.6
    pedestrians: tuple[int, int] = (2, 5)


@dataclass
class _Cand:
    label: str
    size: np.ndarray
    path: Path2D
    s0: float
    speed: float
    role: str
    color: tuple[float, float, float]


def _heading_gap(a: float, b: float) -> float:
    return abs((a - b + np.pi) % (2 * np.pi) - np.pi)


def opposite_arm(layout: JunctionLayout, i: int) -> int | None:
    """The arm straight across from arm ``i`` (within 25°), if any."""
    best = min(range(len(layout.arms)), key=lambda j: _heading_gap(layout.arms[j].heading, layout.arms[i].heading + np.pi))
    return best if _heading_gap(layout.arms[best].heading, layout.arms[i].heading + np.pi) < np.radians(25) else None


def turn_arm(layout: JunctionLayout, i: int, right: bool) -> int | None:
    """The arm a vehicle coming in on arm ``i`` turns into (right or left), if any."""
    target = layout.arms[i].heading + (np.pi / 2 if right else -np.pi / 2)
    best = min(range(len(layout.arms)), key=lambda j: _heading_gap(layout.arms[j].heading, target))
    return best if best != i and _heading_gap(layout.arms[best].heading, target) < np.radians(50) else None


def _point(layout: JunctionLayout, i: int, a: float, b: float) -> np.ndarray:
    arm = layout.arms[i]
    return a * arm.u + b * arm.n


def _route(layout: JunctionLayout, i: int, k: int, j: int | None, k2: int = 0) -> Path2D:
    """From lane ``k`` coming in on arm ``i`` into lane ``k2`` going out on arm ``j`` (None:
    stop at the centre); a turn is a cubic Bézier between the two stop points."""
    bi = layout.arms[i].lane_offset(k, True)
    p_far, p_in = _point(layout, i, FAR, bi), _point(layout, i, layout.entry(i), bi)
    if j is None:
        return Path2D(np.array([p_far, _point(layout, i, 0.0, bi)]))
    bj = layout.arms[j].lane_offset(k2, False)
    p_out, p_end = _point(layout, j, layout.entry(j), bj), _point(layout, j, FAR, bj)
    d_in, d_out = -layout.arms[i].u, layout.arms[j].u
    A = np.column_stack([d_in, -d_out])
    if abs(np.linalg.det(A)) < 1e-3:
        return Path2D(np.array([p_far, p_in, p_out, p_end]))
    t = np.linalg.solve(A, p_out - p_in)[0]
    ctrl = p_in + t * d_in
    f = np.linspace(0.0, 1.0, 41)[:, None]
    # a cubic Bézier with both inner control points at the corner: its curvature is zero at
    # both ends, so the steering winds in and out instead of jumping at the stop points
    curve = (1 - f) ** 3 * p_in + 3 * f * (1 - f) * ctrl + f ** 3 * p_out
    return Path2D(np.vstack([p_far, curve, p_end]))


def _frame_boxes(c: _Cand, times: np.ndarray) -> np.ndarray:
    """(F,4,2) ground-plane corners of a candidate at ``times`` (s)."""
    out = np.empty((len(times), 4, 2))
    half = c.size[:2] / 2
    local = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]]) * half
    for f, t in enumerate(times):
        x, y, yaw = c.path.pose(c.path.arc(c.s0, c.speed, t))
        R = np.array([[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]])
        out[f] = local @ R.T + [x, y]
    return out


def _overlap(a: np.ndarray, b: np.ndarray, gap: float) -> bool:
    """Separating-axis test of two rectangles (4,2), each grown by ``gap`` / 2."""
    for poly in (a, b):
        for k in range(2):
            e = poly[k + 1] - poly[k]
            n = np.array([-e[1], e[0]]) / max(np.linalg.norm(e), 1e-9)
            pa, pb = a @ n, b @ n
            if pa.max() + gap < pb.min() or pb.max() + gap < pa.min():
                return False
    return True


def _keep_apart(cands: list[_Cand], times: np.ndarray, gap: float = 0.3) -> list[_Cand]:
    kept: list[_Cand] = []
    boxes: list[np.ndarray] = []
    for c in cands:
        bx = _frame_boxes(c, times)
        ok = True
        for other in boxes:
            near = np.linalg.norm(bx.mean(axis=1) - other.mean(axis=1), axis=1) < (
                np.linalg.norm(bx[:, 0] - bx[:, 2], axis=1) + np.linalg.norm(other[:, 0] - other[:, 2], axis=1)) / 2 + gap
            if any(_overlap(bx[f], other[f], gap) for f in np.flatnonzero(near)):
                ok = False
                break
        if ok:
            kept.append(c)
            boxes.append(bx)
    return kept


class _Cast:
    """The candidates of one recording and the draws that make them."""

    def __init__(self, layout: JunctionLayout, rng: np.random.Generator, spec: TrafficSpec) -> None:
        self.layout, self.rng, self.spec = layout, rng, spec
        self.cands: list[_Cand] = []

    def add(self, label: str, path: Path2D, s0: float, speed: float, role: str) -> _Cand:
        c = _Cand(label, _size(self.rng, label), path, s0, speed, role,
                  _PAINT[int(self.rng.integers(len(_PAINT)))])
        self.cands.append(c)
        return c

    def label(self, p=(0.5, 0.25, 0.15, 0.1)) -> str:
        return str(self.rng.choice(["Car", "Van", "Truck", "Car"], p=p))

    def count(self, lo: int, hi: int) -> int:
        return int(round(self.rng.integers(lo, hi + 1) * self.spec.density))


def junction_traffic(layout: JunctionLayout, approach: int, rng: np.random.Generator, *,
                     frames: int, rate_hz: float, spec: TrafficSpec = TrafficSpec()) -> list[Actor]:
    """The actors of one recording (track id 0: the ego, 1: the car ahead of it)."""
    duration = max(frames - 1, 1) / rate_hz
    cast = _Cast(layout, rng, spec)
    e = approach % len(layout.arms)
    j = opposite_arm(layout, e)
    right = bool(rng.random() < 0.5)
    target = j if j is not None else turn_arm(layout, e, right) or turn_arm(layout, e, not right)
    route = _route(layout, e, 0, target, 0)
    start = rng.uniform(40.0, 60.0)            # distance from the centre at the first frame
    v_ego = float(np.clip(start / max(0.65 * duration, 1e-3), 6.0, 13.0)) * rng.uniform(0.9, 1.0)
    ego = cast.add("Car", route, FAR - start, v_ego, "ego")
    ego.size, ego.color = np.array([4.6, 1.85, 1.5]), (0.9, 0.9, 0.92)
    cast.add("Car", route, ego.s0 + rng.uniform(12.0, 18.0) + ego.size[0], v_ego, "moving")
    _ego_road(cast, e, j, target, ego, duration / 2)
    if j is not None:
        _opposite(cast, j, e, duration / 2)
    green = {e} | ({j} if j is not None else set())
    for i in range(len(layout.arms)):   # the red approaches queue at their stop lines
        if i in green:
            continue
        for k in range(layout.arms[i].lanes):
            path = _route(layout, i, k, None)
            front = FAR - layout.entry(i) - layout.stop_line - 0.6
            for _ in range(cast.count(1, 3)):
                c = cast.add(cast.label(), path, 0.0, 0.0, "queued")
                c.s0 = front - c.size[0] / 2
                front = c.s0 - c.size[0] / 2 - rng.uniform(1.8, 3.5)
    _parked_rows(layout, rng, cast.add, spec)
    _crossings(layout, rng, cast.add, green, spec)
    kept = _keep_apart(cast.cands, np.arange(frames) / rate_hz)
    return [Actor(tid, c.label, c.size, object_mesh(c.label, c.size, c.color, tid), c.path, c.s0, c.speed, c.role)
            for tid, c in enumerate(kept)]


def _ego_road(cast: _Cast, e: int, j: int | None, target: int, ego: _Cand, t_mid: float) -> None:
    """The ego's other lanes: traffic beside it, or a slow right-turning truck with a queue."""
    layout, rng = cast.layout, cast.rng
    arm_e = layout.arms[e]
    r_arm = turn_arm(layout, e, True)
    for k in range(1, arm_e.lanes):
        if k == arm_e.lanes - 1 and r_arm is not None and rng.random() < cast.spec.turning_truck:
            path = _route(layout, e, k, r_arm, layout.arms[r_arm].lanes - 1)
            v = rng.uniform(2.0, 3.5)
            truck = cast.add("Truck", path, FAR - layout.entry(e) - rng.uniform(0.0, 8.0) - v * t_mid * 0.5, v, "moving")
            s = truck.s0 - truck.size[0] / 2
            for _ in range(max(1, cast.count(1, 3))):
                c = cast.add(cast.label((0.6, 0.3, 0.0, 0.1)), path, 0.0, v, "moving")
                c.s0 = s - rng.uniform(2.0, 3.5) - c.size[0] / 2
                s = c.s0 - c.size[0] / 2
        else:
            path = _route(layout, e, k, j if j is not None else target, min(k, layout.arms[target].lanes - 1))
            v = ego.speed * rng.uniform(0.8, 1.05)
            s = ego.s0 + rng.uniform(-25.0, 10.0)
            for _ in range(max(1, cast.count(1, 2))):
                cast.add(cast.label((0.6, 0.3, 0.0, 0.1)), path, s, v, "moving")
                s += rng.uniform(14.0, 22.0)


def _opposite(cast: _Cast, j: int, e: int, t_mid: float) -> None:
    """The opposite approach: a truck waiting in the junction to turn left, a car behind it,
    and traffic flowing past it (hidden from the ego by the truck)."""
    layout, rng = cast.layout, cast.rng
    arm_j = layout.arms[j]
    first_free = 0
    if arm_j.lanes >= 2:
        b = arm_j.lane_offset(0, True)
        wait = Path2D(np.array([_point(layout, j, FAR, b), _point(layout, j, -FAR, b)]))
        truck = cast.add("Truck", wait, 0.0, 0.0, "waiting")
        truck.s0 = FAR - 3.0 - truck.size[0] / 2
        behind = cast.add("Car", wait, 0.0, 0.0, "queued")
        behind.s0 = truck.s0 - truck.size[0] / 2 - rng.uniform(2.0, 3.5) - behind.size[0] / 2
        first_free = 1
    v = rng.uniform(6.0, 9.0)
    for k in range(first_free, arm_j.lanes):
        path = _route(layout, j, k, e, min(k, layout.arms[e].lanes - 1))
        s = FAR + rng.uniform(-6.0, 6.0) - v * t_mid   # near the centre at mid-recording
        for _ in range(max(1, cast.count(2, 3))):
            cast.add(cast.label((0.6, 0.3, 0.0, 0.1)), path, s, v, "moving")
            s -= rng.uniform(15.0, 25.0)


def _parked_rows(layout: JunctionLayout, rng: np.random.Generator, add, spec: TrafficSpec) -> None:
    for i, arm in enumerate(layout.arms):
        if arm.parking <= 0:
            continue
        for left in (True, False):
            b = arm.parking_offset(left)
            a = layout.entry(i) + layout.stop_line + rng.uniform(6.0, 12.0)
            while a < layout.extent - 5:
                label = "Car" if rng.random() < 0.8 else "Van"
                # parked with the traffic: the row's direction is the lane's next to it
                sign = -1.0 if left else 1.0
                path = Path2D(np.array([_point(layout, i, a - sign * 10.0, b), _point(layout, i, a + sign * 10.0, b)]))
                if rng.random() < spec.parked:
                    c = add(label, path, 10.0, 0.0, "parked")
                    a += c.size[0] + rng.uniform(0.8, 3.0)
                else:
                    a += rng.uniform(4.5, 6.5)


def _crossings(layout: JunctionLayout, rng: np.random.Generator, add, green: set[int], spec: TrafficSpec) -> None:
    """Pedestrians on the crosswalks of the red approaches, cyclists on the bike crossing."""
    slots = [(i, d) for i in range(len(layout.arms)) if i not in green for d in (1.3, 2.3)]
    rng.shuffle(slots)
    for i, d in slots[: int(rng.integers(*spec.pedestrians))]:
        hw = layout.arms[i].half_width + 2.5
        a = layout.entry(i) + d
        sign = float(rng.choice([1.0, -1.0]))
        path = Path2D(np.array([_point(layout, i, a, -sign * hw), _point(layout, i, a, sign * hw)]))
        add("Pedestrian", path, rng.uniform(0.0, 2 * hw), rng.uniform(1.1, 1.6), "moving")
    red = [i for i in range(len(layout.arms)) if i not in green]
    for i in red[: int(rng.integers(1, 3))]:
        hw = layout.arms[i].half_width + 2.5
        a = layout.entry(i) + layout.crosswalk[1] - 0.5
        sign = float(rng.choice([1.0, -1.0]))
        path = Path2D(np.array([_point(layout, i, a, -sign * hw), _point(layout, i, a, sign * hw)]))
        add("Cyclist", path, rng.uniform(-4.0, hw), rng.uniform(3.0, 4.5), "moving")
