"""Traffic and sensor rigs of the simulated intersection: actors (class, size, track id, path),
the ego vehicle with its VLP-16 + camera, the roadside unit with its HDL-32E + camera, and the
:class:`Scenario` that answers "where is everything at stamp t".

Signal phase during a recording: north–south green. North- and southbound traffic flows
straight through; east–west traffic queues at the stop lines; a truck waiting to turn left
from the southbound inner lane hides the southbound outer lane from the ego vehicle (the
case V2I exists for); pedestrians walk the crosswalks parallel to the green phase; cyclists use
the bike crossing beside them; a few cars are parked further out. Nothing collides: every lane
moves at one speed and queues keep their gaps.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from v2imap.core.boxes import Box3D
from v2imap.core.camera import CameraModel
from v2imap.core.geometry import T_from_xyzrpy, invert_T, make_T
from v2imap.core.trajectory import Trajectory
from v2imap.sim.intersection import IntersectionLayout, build_intersection, ground_height
from v2imap.sim.lidar import HDL32E, VLP16, LidarModel
from v2imap.sim.meshes import box_mesh, merge_parts, sphere_mesh
from v2imap.sim.paths import Path2D
from v2imap.sim.scene import Scene, SceneMesh

__all__ = [
    "CLASSES",
    "Path2D",
    "Actor",
    "ObjectState",
    "Rig",
    "Scenario",
    "object_mesh",
    "default_camera",
    "build_scenario",
    "scenario",
    "vehicle_trajectory",
    "roadside_pose",
    "make_rigs",
    "mount_sway",
    "T_OPTICAL_FROM_BODY",
    "T0_NS",
]

CLASSES = ("Car", "Van", "Truck", "Pedestrian", "Cyclist")
T0_NS = 1_700_000_000_000_000_000  # first frame stamp of every simulated recording

# camera optical frame (x right, y down, z forward) from a body frame (x forward, y left, z up)
T_OPTICAL_FROM_BODY = make_T(np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]]))

_SIZES = {  # (l, w, h) ranges
    "Car": ((4.1, 4.8), (1.72, 1.9), (1.42, 1.6)),
    "Van": ((4.9, 5.5), (1.95, 2.1), (1.95, 2.3)),
    "Truck": ((7.5, 10.0), (2.4, 2.55), (3.1, 3.6)),
    "Pedestrian": ((0.45, 0.7), (0.5, 0.7), (1.6, 1.9)),
    "Cyclist": ((1.65, 1.85), (0.55, 0.7), (1.6, 1.8)),
}
_PAINT = [(0.75, 0.1, 0.1), (0.1, 0.2, 0.6), (0.85, 0.85, 0.85), (0.08, 0.08, 0.09), (0.5, 0.5, 0.52),
          (0.9, 0.75, 0.1), (0.15, 0.45, 0.2), (0.55, 0.3, 0.15)]


@dataclass
class Actor:
    """A traffic participant: moves along ``path`` at ``speed`` (m/s; slower through bends, see
    :mod:`v2imap.sim.paths`), at arc length ``s0`` at the first frame. ``mesh`` is given in its box frame (origin at the box centre, x along the
    heading), its extents are exactly ``size_lwh``."""

    track_id: int
    label: str
    size_lwh: np.ndarray
    mesh: SceneMesh
    path: Path2D
    s0: float
    speed: float = 0.0
    role: str = "moving"   # moving | queued | parked | waiting | ego

    def arc(self, t_s: float) -> float:
        return self.path.arc(self.s0, self.speed, t_s)

    def T_world_object(self, t_s: float, layout: IntersectionLayout) -> np.ndarray:
        x, y, yaw = self.path.pose(self.arc(t_s))
        z = float(ground_height(layout, x, y)) + self.size_lwh[2] / 2
        return T_from_xyzrpy(x, y, z, 0.0, 0.0, yaw)

    def velocity(self, t_s: float) -> np.ndarray:
        s = self.arc(t_s)
        if s <= 0.0 or s >= self.path.length or self.speed == 0.0:
            return np.zeros(3)
        _, _, yaw = self.path.pose(s)
        return np.array([np.cos(yaw), np.sin(yaw), 0.0]) * self.path.speed_at(self.s0, self.speed, t_s)


@dataclass
class ObjectState:
    """One object at one stamp."""

    track_id: int
    label: str
    size_lwh: np.ndarray
    T_world_object: np.ndarray
    velocity_xyz: np.ndarray
    role: str

    def box(self, frame_id: str = "world") -> Box3D:
        T = self.T_world_object
        yaw = float(np.arctan2(T[1, 0], T[0, 0]))
        return Box3D(T[:3, 3].copy(), self.size_lwh.copy(), yaw, label=self.label, score=1.0,
                     frame_id=frame_id, track_id=self.track_id,
                     extra={"role": self.role, "velocity_xyz": self.velocity_xyz.tolist()})


@dataclass
class Rig:
    """One sensor platform. ``T_platform_lidar`` / ``T_platform_camera`` place the sensors on
    the platform (the roadside mount or the vehicle's base frame: ground level under the box
    centre, x forward). Frame ids name the platform: ``roadside_lidar``, ``vehicle_camera``..."""

    name: str
    lidar_model: LidarModel
    lidar_frame: str
    camera: CameraModel
    T_platform_lidar: np.ndarray
    T_platform_camera: np.ndarray

    @property
    def camera_frame(self) -> str:
        return self.camera.frame_id

    @property
    def T_camera_lidar(self) -> np.ndarray:
        return invert_T(self.T_platform_camera) @ self.T_platform_lidar

    @property
    def T_lidar_camera(self) -> np.ndarray:
        return invert_T(self.T_camera_lidar)


def default_camera(frame_id: str, *, width: int = 1920, height: int = 1080,
                   focal_mm: float = 6.0, pixel_um: float = 3.0,
                   dist: tuple[float, ...] = (-0.12, 0.06, 0.0004, -0.0003, 0.0)) -> CameraModel:
    """A 6 mm lens on a 1920×1080 sensor with 3 µm pixels (fx = fy = 2000 px, 51° across),
    mild barrel distortion (plumb_bob), principal point a little off centre."""
    f = focal_mm * 1e-3 / (pixel_um * 1e-6)
    K = np.array([[f, 0.0, width / 2 - 3.5], [0.0, f, height / 2 + 2.5], [0.0, 0.0, 1.0]])
    return CameraModel(K, np.asarray(dist, float), width, height, "plumb_bob", frame_id)


# --------------------------------------------------------------------------- object meshes


def object_mesh(label: str, size_lwh: np.ndarray, color: tuple[float, float, float],
                track_id: int) -> SceneMesh:
    """A class-shaped mesh in its box frame whose bounding box is exactly ``size_lwh``."""
    l, w, h = (float(v) for v in size_lwh)  # noqa: E741 (KITTI's l w h)
    z0 = -h / 2
    parts = []
    if label in ("Car", "Van"):
        clear = 0.3
        body_h = (0.45 if label == "Car" else 0.55) * h
        wheel = min(0.62, body_h + clear)
        for sx in (-1, 1):
            for sy in (-1, 1):
                parts.append(box_mesh([sx * (l / 2 - 0.85), sy * (w / 2 - 0.14), z0 + wheel / 2],
                                      [wheel, 0.28, wheel]))
        parts.append(box_mesh([0, 0, z0 + clear + body_h / 2], [l, w, body_h]))
        cab_l = (0.55 if label == "Car" else 0.8) * l
        cab_x = -0.06 * l if label == "Car" else -(l - cab_l) / 2 + 0.0
        parts.append(box_mesh([cab_x, 0, (z0 + clear + body_h + h / 2) / 2], [cab_l, w - 0.12, h / 2 - (z0 + clear + body_h)]))
    elif label == "Truck":
        wheel = 1.0
        for x in (l / 2 - 1.1, -l / 2 + 1.2, -l / 2 + 2.5):
            for sy in (-1, 1):
                parts.append(box_mesh([x, sy * (w / 2 - 0.2), z0 + wheel / 2], [wheel, 0.4, wheel]))
        cab_l = 2.2
        parts.append(box_mesh([l / 2 - cab_l / 2, 0, z0 + 0.5 + (h * 0.82 - 0.5) / 2], [cab_l, w, h * 0.82 - 0.5]))
        parts.append(box_mesh([-cab_l / 2 - 0.1, 0, z0 + 0.9 + (h - 0.9) / 2], [l - cab_l - 0.2, w, h - 0.9]))
    elif label == "Pedestrian":
        parts.append(box_mesh([0, -w / 4, z0 + 0.45], [l * 0.5, w * 0.35, 0.9]))
        parts.append(box_mesh([0, w / 4, z0 + 0.45], [l * 0.5, w * 0.35, 0.9]))
        parts.append(box_mesh([0, 0, z0 + 0.9 + (h - 1.15) / 2], [l * 0.6, w, h - 1.15]))
        r = min(0.12, l / 2)
        head = sphere_mesh([0, 0, h / 2 - r], r, 4, 8)
        hv = head[0].copy()
        hv[:, :2] = np.clip(hv[:, :2], [-l / 2, -w / 2], [l / 2, w / 2])
        parts.append((hv, head[1]))
        parts.append(box_mesh([l / 2 - 0.05, 0, z0 + 1.1], [0.1, 0.1, 0.1]))  # reach the box front
        parts.append(box_mesh([-l / 2 + 0.05, 0, z0 + 1.1], [0.1, 0.1, 0.1]))
    elif label == "Cyclist":
        for sx in (-1, 1):
            parts.append(box_mesh([sx * (l / 2 - 0.35), 0, z0 + 0.35], [0.7, 0.06, 0.7]))
        parts.append(box_mesh([0, 0, z0 + 0.65], [l - 0.7, 0.08, 0.1]))
        parts.append(box_mesh([-0.1, 0, z0 + 0.8 + (h - 1.05) / 2], [0.45, w, h - 1.05]))
        r = 0.12
        parts.append(sphere_mesh([0.0, 0, h / 2 - r], r, 4, 8))
    else:
        parts.append(box_mesh([0, 0, 0], [l, w, h]))
    v, t = merge_parts(parts)
    # snap to exactly the box (parts are built inside it; numerical slack is removed)
    lo, hi = v.min(axis=0), v.max(axis=0)
    target = np.array([l, w, h]) / 2
    v = (v - (lo + hi) / 2) * (2 * target / np.maximum(hi - lo, 1e-9))
    refl = {"Pedestrian": 0.35, "Cyclist": 0.4}.get(label, 0.55)

    base_rgb = np.asarray(color, dtype=float)

    def paint(points: np.ndarray, base=base_rgb, hh=h, lab=label) -> np.ndarray:
        rgb = np.broadcast_to(base, (len(points), 3)).copy()
        z = points[:, 2]
        if lab in ("Car", "Van"):
            rgb[z > -hh / 2 + 0.3 + 0.5 * hh] = (0.12, 0.15, 0.2)   # windows
            rgb[z < -hh / 2 + 0.3] = (0.05, 0.05, 0.05)             # tyres
        elif lab in ("Pedestrian", "Cyclist"):
            rgb[z < -hh / 2 + 0.9] = (0.15, 0.17, 0.3)              # trousers / bike
            rgb[z > hh / 2 - 0.25] = (0.75, 0.6, 0.5)               # head
        return rgb

    return SceneMesh(f"{label.lower()}_{track_id}", v, t, color=color, reflectivity=refl,
                     color_fn=paint, kind="object", label=label, track_id=track_id)


def _size(rng: np.random.Generator, label: str) -> np.ndarray:
    return np.array([rng.uniform(*r) for r in _SIZES[label]])


# --------------------------------------------------------------------------- scenario


@dataclass
class Scenario:
    """The world of one recording: static ``scene``, ``actors``, the two rigs and the frame
    stamps (``n_frames`` at ``rate_hz`` from ``T0_NS``). Every query is by stamp in ns."""

    seed: int
    scene: Scene
    actors: list[Actor]
    roadside: Rig
    vehicle: Rig
    T_world_mount: np.ndarray
    n_frames: int
    rate_hz: float = 10.0
    t0_ns: int = T0_NS
    jitter: dict = field(default_factory=dict)

    @property
    def layout(self) -> IntersectionLayout:
        return self.scene.meta["layout"]

    @property
    def stamps_ns(self) -> np.ndarray:
        period = int(round(1e9 / self.rate_hz))
        return self.t0_ns + np.arange(self.n_frames, dtype=np.int64) * period

    def seconds(self, stamp_ns: int) -> float:
        return (int(stamp_ns) - self.t0_ns) * 1e-9

    @property
    def ego(self) -> Actor:
        return next(a for a in self.actors if a.role == "ego")

    def states(self, stamp_ns: int) -> list[ObjectState]:
        t = self.seconds(stamp_ns)
        return [ObjectState(a.track_id, a.label, a.size_lwh.copy(), a.T_world_object(t, self.layout),
                            a.velocity(t), a.role) for a in self.actors]

    def world_boxes(self, stamp_ns: int) -> list[Box3D]:
        """Every object's box in the world frame at ``stamp_ns`` (track id, class, role)."""
        return [s.box("world") for s in self.states(stamp_ns)]

    def object_meshes(self, stamp_ns: int, *, exclude_track_ids: tuple[int, ...] = ()) -> list[SceneMesh]:
        t = self.seconds(stamp_ns)
        return [a.mesh.posed(a.T_world_object(t, self.layout)) for a in self.actors
                if a.track_id not in exclude_track_ids]

    def scene_at(self, stamp_ns: int, *, exclude_track_ids: tuple[int, ...] = ()) -> Scene:
        """Static scene plus the traffic posed at ``stamp_ns`` (the static ray-casting structure
        is shared). The ego vehicle's own sensors pass ``exclude_track_ids=(ego id,)``."""
        return self.scene.with_meshes(self.object_meshes(stamp_ns, exclude_track_ids=exclude_track_ids))

    # ---- sensor poses (exact, continuous in time)

    def roadside_T_world_mount(self, stamp_ns: int) -> np.ndarray:
        """The mount sways a few millimetres and hundredths of a degree in the wind."""
        t = self.seconds(stamp_ns)
        j = self.jitter
        d = j["amp"] * np.sin(2 * np.pi * j["freq"] * t + j["phase"])
        return self.T_world_mount @ T_from_xyzrpy(*d)

    def roadside_T_world_lidar(self, stamp_ns: int) -> np.ndarray:
        return self.roadside_T_world_mount(stamp_ns) @ self.roadside.T_platform_lidar

    def roadside_T_world_camera(self, stamp_ns: int) -> np.ndarray:
        return self.roadside_T_world_mount(stamp_ns) @ self.roadside.T_platform_camera

    def vehicle_T_world_base(self, stamp_ns: int) -> np.ndarray:
        T = self.ego.T_world_object(self.seconds(stamp_ns), self.layout).copy()
        T[2, 3] -= self.ego.size_lwh[2] / 2
        return T

    def vehicle_T_world_lidar(self, stamp_ns: int) -> np.ndarray:
        return self.vehicle_T_world_base(stamp_ns) @ self.vehicle.T_platform_lidar

    def vehicle_T_world_camera(self, stamp_ns: int) -> np.ndarray:
        return self.vehicle_T_world_base(stamp_ns) @ self.vehicle.T_platform_camera

    def T_world_lidar(self, rig: str, stamp_ns: int) -> np.ndarray:
        return self.roadside_T_world_lidar(stamp_ns) if rig == "roadside" else self.vehicle_T_world_lidar(stamp_ns)

    def T_world_camera(self, rig: str, stamp_ns: int) -> np.ndarray:
        return self.roadside_T_world_camera(stamp_ns) if rig == "roadside" else self.vehicle_T_world_camera(stamp_ns)

    def rig(self, name: str) -> Rig:
        return self.roadside if name == "roadside" else self.vehicle

    def lidar_trajectory(self, rig: str) -> Trajectory:
        """The LiDAR's pose at every frame stamp (sweep start)."""
        st = self.stamps_ns
        return Trajectory(st, np.stack([self.T_world_lidar(rig, int(s)) for s in st]))

    def camera_trajectory(self, rig: str) -> Trajectory:
        st = self.stamps_ns
        return Trajectory(st, np.stack([self.T_world_camera(rig, int(s)) for s in st]))


def _line(x0: float, y0: float, x1: float, y1: float) -> Path2D:
    return Path2D(np.array([[x0, y0], [x1, y1]]))


_L = 200.0      # length of the straight paths through the four-way crossing


class _Placer:
    """The actors of the four-way scenario and the draws that make them; each is placed by
    where it is at mid-recording."""

    def __init__(self, rng: np.random.Generator, t_mid: float) -> None:
        self.rng, self.t_mid = rng, t_mid
        self.actors: list[Actor] = []

    def add(self, label: str, path: Path2D, s_mid: float, speed: float, role: str) -> Actor:
        tid = len(self.actors)
        size = _size(self.rng, label)
        color = _PAINT[int(self.rng.integers(len(_PAINT)))]
        a = Actor(tid, label, size, object_mesh(label, size, color, tid), path,
                  s_mid - speed * self.t_mid, speed, role)
        self.actors.append(a)
        return a


def build_scenario(seed: int = 0, frames: int = 30, *, rate_hz: float = 10.0,
                   scene: Scene | None = None, traffic_seed: int = 0) -> Scenario:
    """The intersection of ``seed`` with traffic for ``frames`` frames at ``rate_hz``.

    Track id 0 is the ego vehicle (northbound, inner lane, crossing the centre at mid-recording),
    1 the car ahead of it; the rest are numbered as placed. ``traffic_seed`` > 0 draws another
    traffic (queues, flows, crossing users, the same roles and places) over the same static
    scene; 0 is the seed's own."""
    scene = scene if scene is not None else build_intersection(seed)
    layout: IntersectionLayout = scene.meta["layout"]
    entropy = [int(seed), 5] if not traffic_seed else [int(seed), 5, int(traffic_seed)]
    rng = np.random.default_rng(np.random.SeedSequence(entropy))
    lane = [layout.lane_center(0), layout.lane_center(1)]
    duration = max(frames - 1, 1) / rate_hz
    placer = _Placer(rng, duration / 2)
    # the draws run in this order: northbound, southbound, east-west, crossings
    _northbound(placer, lane, duration)
    _southbound(placer, lane, layout.half_width)
    _east_west(placer, lane, layout)
    # resolve parked cars that landed on a queue or on each other: push them further out
    _separate_static(placer.actors)
    _crossing_users(placer, layout.half_width)

    lx, ly, lz, yaw = scene.meta["rsu_mount"]
    T_world_mount = T_from_xyzrpy(lx, ly, lz, 0.0, 0.0, yaw)
    # level (z up), so yaw-only boxes are exact in the LiDAR frame
    roadside, vehicle = make_rigs(HDL32E, VLP16, np.eye(4))
    return Scenario(int(seed), scene, placer.actors, roadside, vehicle, T_world_mount, int(frames),
                    float(rate_hz), T0_NS, mount_sway(rng))


def _northbound(placer: _Placer, lane: list[float], duration: float) -> None:
    """The ego (inner lane, passes the centre at mid-recording), the car ahead of it and the
    outer lane's traffic."""
    rng, t_mid = placer.rng, placer.t_mid
    v_ego = float(np.clip(60.0 / max(duration, 1e-3), 5.0, 10.0)) * rng.uniform(0.9, 1.0)
    nb_in = _line(lane[0], -_L / 2, lane[0], _L / 2)
    ego = placer.add("Car", nb_in, _L / 2 + rng.uniform(-3.0, 3.0), v_ego, "ego")
    ego.size_lwh[:] = (4.6, 1.85, 1.5)
    ego.mesh = object_mesh("Car", ego.size_lwh, (0.9, 0.9, 0.92), 0)
    placer.add("Car", nb_in, ego.s0 + v_ego * t_mid + rng.uniform(12.0, 18.0), v_ego, "moving")
    v_out = v_ego * rng.uniform(0.8, 1.05)
    nb_out = _line(lane[1], -_L / 2, lane[1], _L / 2)
    s = _L / 2 + rng.uniform(-25.0, -5.0)
    for _ in range(int(rng.integers(1, 3))):
        placer.add(str(rng.choice(["Car", "Van"])), nb_out, s, v_out, "moving")
        s += rng.uniform(14.0, 22.0)


def _southbound(placer: _Placer, lane: list[float], hw: float) -> None:
    """A truck waiting in the crossing to turn left with a car queued behind it, and the outer
    lane flowing past the truck (hidden from the ego by it)."""
    rng = placer.rng
    sb_in = _line(-lane[0], _L / 2, -lane[0], -_L / 2)
    truck = placer.add("Truck", sb_in, _L / 2 - hw + 3.0, 0.0, "waiting")
    truck.s0 = _L / 2 - 3.0 - truck.size_lwh[0] / 2
    behind = placer.add("Car", sb_in, 0.0, 0.0, "queued")
    behind.s0 = truck.s0 - truck.size_lwh[0] / 2 - rng.uniform(2.0, 3.5) - behind.size_lwh[0] / 2
    v_sb = rng.uniform(6.0, 9.0)
    sb_out = _line(-lane[1], _L / 2, -lane[1], -_L / 2)
    s = _L / 2 + rng.uniform(-6.0, 6.0)
    for _ in range(int(rng.integers(2, 4))):
        placer.add(str(rng.choice(["Car", "Car", "Van"])), sb_out, s, v_sb, "moving")
        s -= rng.uniform(15.0, 25.0)


def _east_west(placer: _Placer, lane: list[float], layout: IntersectionLayout) -> None:
    """Queues at the east-west stop lines and parked cars further out on that road."""
    rng = placer.rng
    for direction in (1, -1):      # 1: eastbound (south half, y < 0), -1: westbound
        for k in range(2):
            y = -direction * lane[k]
            path = _line(-direction * _L / 2, y, direction * _L / 2, y)
            front = _L / 2 - layout.half_width - layout.stop_line - 0.6
            for _ in range(int(rng.integers(1, 4))):
                label = str(rng.choice(["Car", "Car", "Van", "Truck"], p=[0.45, 0.25, 0.2, 0.1]))
                a = placer.add(label, path, 0.0, 0.0, "queued")
                a.s0 = front - a.size_lwh[0] / 2
                front = a.s0 - a.size_lwh[0] / 2 - rng.uniform(1.8, 3.5)
    for _ in range(int(rng.integers(2, 5))):
        direction = int(rng.choice([1, -1]))
        y = -direction * lane[1]
        path = _line(-direction * _L / 2, y, direction * _L / 2, y)
        a = placer.add("Car", path, 0.0, 0.0, "parked")
        a.s0 = _L / 2 - rng.uniform(32.0, 60.0)


def _crossing_users(placer: _Placer, hw: float) -> None:
    """Pedestrians on the crosswalks over the east-west road, cyclists on the bike crossing."""
    rng = placer.rng
    slots = [(sx, x) for sx in (-1, 1) for x in (hw + 1.3, hw + 2.3)]
    rng.shuffle(slots)
    for sx, x in slots[: int(rng.integers(2, 5))]:
        d = int(rng.choice([1, -1]))
        path = _line(sx * x, -d * 18.0, sx * x, d * 18.0)
        placer.add("Pedestrian", path, 18.0 + rng.uniform(-8.0, 8.0), rng.uniform(1.1, 1.6), "moving")
    for sx in [int(v) for v in rng.permutation([-1, 1])[: int(rng.integers(1, 3))]]:
        d = int(rng.choice([1, -1]))
        path = _line(sx * (hw + 3.3), -d * 18.0, sx * (hw + 3.3), d * 18.0)
        placer.add("Cyclist", path, 18.0 + rng.uniform(-10.0, 6.0), rng.uniform(3.0, 4.5), "moving")


def make_rigs(roadside_model: LidarModel, vehicle_model: LidarModel,
              T_mount_lidar: np.ndarray) -> tuple[Rig, Rig]:
    """The two rigs: the roadside LiDAR at ``T_mount_lidar`` on its mount with the camera
    beside it looking down at the centre of the crossing; the vehicle's LiDAR 1.65 m above the
    ground and its camera behind the windscreen."""
    T_mount_camera = T_from_xyzrpy(0.05, 0.25, 0.35, 0.0, np.radians(16.0), np.radians(-8.0)) @ T_OPTICAL_FROM_BODY.T
    roadside = Rig("roadside", roadside_model, "roadside_lidar", default_camera("roadside_camera"),
                   T_mount_lidar, T_mount_camera)
    T_base_lidar = T_from_xyzrpy(0.2, 0.0, 1.65, 0.0, 0.0, 0.0)
    T_base_camera = T_from_xyzrpy(0.9, 0.05, 1.42, 0.0, np.radians(2.0), 0.0) @ T_OPTICAL_FROM_BODY.T
    vehicle = Rig("vehicle", vehicle_model, "vehicle_lidar", default_camera("vehicle_camera"),
                  T_base_lidar, T_base_camera)
    return roadside, vehicle


def mount_sway(rng: np.random.Generator) -> dict:
    """The roadside mount's sway: a few millimetres and hundredths of a degree per axis."""
    return {
        "amp": np.array([0.003, 0.003, 0.001, np.radians(0.02), np.radians(0.02), np.radians(0.01)]),
        "freq": rng.uniform(0.3, 1.2, 6),
        "phase": rng.uniform(0, 2 * np.pi, 6),
    }


def _separate_static(actors: list[Actor]) -> None:
    """Parked cars must not overlap queued ones on the same path: move them back along it."""
    fixed = [a for a in actors if a.role == "queued"]
    for a in [a for a in actors if a.role == "parked"]:
        for _ in range(20):
            clash = False
            for b in fixed:
                if b.path is not a.path and not np.allclose(b.path.points, a.path.points):
                    continue
                if abs(a.s0 - b.s0) < (a.size_lwh[0] + b.size_lwh[0]) / 2 + 1.5:
                    a.s0 = b.s0 - (a.size_lwh[0] + b.size_lwh[0]) / 2 - 2.0
                    clash = True
            if not clash:
                break
        fixed.append(a)


# the brief's names for the two entry points
scenario = build_scenario


def vehicle_trajectory(scn: Scenario) -> Trajectory:
    """The vehicle LiDAR's exact pose at every frame stamp."""
    return scn.lidar_trajectory("vehicle")


def roadside_pose(scn: Scenario, stamp_ns: int | None = None) -> np.ndarray:
    """The roadside LiDAR's pose (nominal mount without sway when ``stamp_ns`` is None)."""
    if stamp_ns is None:
        return scn.T_world_mount @ scn.roadside.T_platform_lidar
    return scn.roadside_T_world_lidar(stamp_ns)
