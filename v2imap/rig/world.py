"""What plan-rig scores against: the static scene as a ray caster, its ground, the areas that
matter, the pole layer and the building footprints — from a simulator world or from a real
map folder (``build-map``) plus a GeoJSON of areas.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from v2imap.core.errors import InputError, UsageError
from v2imap.rig.areas import DEFAULT_CLASSES, Area, read_areas_geojson
from v2imap.rig.structures import Structures, find_structures

__all__ = ["PlanWorld", "sim_world", "map_world", "intersection_areas", "junction_areas", "traffic_level",
           "truck_sightings", "DEFAULT_TRAFFIC", "TRAFFIC_DRAWS"]

# A real map has no traffic to measure: half the queue slots taken, as on a signalised
# junction whose red half of the approaches queue while the green half flows.
DEFAULT_TRAFFIC = 0.5
# Bumper-to-bumper gap under which two vehicles in a lane stand in one queue (queues stand
# 2-3 m apart; moving traffic keeps 10 m and more).
QUEUE_GAP = 5.0
# Traffic draws of a simulator world whose trucks give the truck scenarios' weights
# (:func:`truck_sightings`), and the first draw's traffic seed (draws apart from the seed's own
# traffic and from those the validation bench measures on).
TRAFFIC_DRAWS = 8
FIRST_SURVEY_DRAW = 100


@dataclass
class PlanWorld:
    """The scene a rig is planned for.

    Attributes
    ----------
    name
        The simulator world and seed, or the map folder.
    caster
        :class:`v2imap.sim.raycast.RayCaster` of the static scene.
    ground_z
        (M, 2) positions -> (M,) ground height.
    areas
        The areas that matter.
    structures
        Pole layer and building footprints.
    bounds
        ((xmin, xmax), (ymin, ymax)) of the modelled scene.
    traffic
        Chance that each queue slot next to a vehicle (ahead, behind, beside) is taken: a
        simulator world's own level (:func:`traffic_level`), for a map the default below.
    trucks
        (N, 4) x, y, yaw, weight: where the world's trucks stand, each sighting weighted by the
        share of the surveyed frames it stands for (:func:`truck_sightings`); None for a map
        (the truck scenarios then count alike).
    """

    name: str
    caster: object
    ground_z: Callable[[np.ndarray], np.ndarray]
    areas: list[Area]
    structures: Structures
    bounds: tuple[tuple[float, float], tuple[float, float]]
    traffic: float = DEFAULT_TRAFFIC
    trucks: np.ndarray | None = None

    def check_areas(self) -> None:
        """Every area inside the scene's bounds, else an InputError naming it."""
        (x0, x1), (y0, y1) = self.bounds
        for a in self.areas:
            p = a.polygon
            if p[:, 0].min() < x0 or p[:, 0].max() > x1 or p[:, 1].min() < y0 or p[:, 1].max() > y1:
                raise InputError(f"area {a.name!r} lies outside the map (x {x0:.1f}..{x1:.1f}, "
                                 f"y {y0:.1f}..{y1:.1f} m): give its polygon in the map frame")


def _rect(u: np.ndarray, v: np.ndarray, d0: float, d1: float, b0: float, b1: float) -> np.ndarray:
    """Rectangle d0..d1 along ``u`` and b0..b1 along ``v`` (counter-clockwise)."""
    pts = [d0 * u + b0 * v, d1 * u + b0 * v, d1 * u + b1 * v, d0 * u + b1 * v]
    poly = np.asarray(pts)
    x, y = poly[:, 0], poly[:, 1]
    if np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)) < 0:
        poly = poly[::-1]
    return poly


def intersection_areas(layout, extent: float = 40.0) -> list[Area]:
    """The areas of the simulator's four-way crossing out to ``extent`` metres from its centre:
    per arm the two approach lanes (the first 6 m behind the stop line as ``stop_line``, the
    rest as ``lane``), the two exit lanes and the crosswalk; and the junction box."""
    hw, lw = layout.half_width, layout.lane_width
    c0, c1 = layout.crosswalk
    stop = hw + layout.stop_line
    areas: list[Area] = []
    veh, ped = DEFAULT_CLASSES["lane"], DEFAULT_CLASSES["crosswalk"]
    for arm, ang in (("east", 0.0), ("north", np.pi / 2), ("west", np.pi), ("south", -np.pi / 2)):
        u = np.array([np.cos(ang), np.sin(ang)])
        v = np.array([-u[1], u[0]])                       # left of the outward direction
        inbound = ang + np.pi                            # right-hand traffic: inbound on the left of u
        for k in range(2):
            b0, b1 = k * lw, (k + 1) * lw
            areas.append(Area(f"{arm}_in{k}_stop", "stop_line", _rect(u, v, stop, stop + 6.0, b0, b1),
                              inbound, veh))
            areas.append(Area(f"{arm}_in{k}", "lane", _rect(u, v, stop + 6.0, extent, b0, b1), inbound, veh))
            areas.append(Area(f"{arm}_out{k}", "lane", _rect(u, v, hw + c1, extent, -b1, -b0), ang, veh))
        areas.append(Area(f"{arm}_crosswalk", "crosswalk", _rect(u, v, hw + c0, hw + c1, -hw, hw),
                          ang + np.pi / 2, ped))
    box = np.array([[-hw, -hw], [hw, -hw], [hw, hw], [-hw, hw]], dtype=float)
    areas.append(Area("junction", "junction", box, 0.0, veh))
    return areas


def traffic_level(scenario, areas: list[Area], *, every: int = 5) -> float:
    """Share of the queue slots (ahead, behind) taken next to the vehicles on the vehicle areas
    of a simulated recording, over every ``every``-th frame: a slot is taken where another
    vehicle heading the same way (within 30°) stands in the lane (within 1 m sideways) with a
    bumper gap under :data:`QUEUE_GAP`."""
    from v2imap.rig.areas import points_in_polygon

    veh_areas = [a for a in areas if "Car" in a.classes or "Van" in a.classes]
    taken = slots = 0
    for st in scenario.stamps_ns[::every]:
        boxes = [b for b in scenario.world_boxes(int(st)) if b.label in ("Car", "Van", "Truck")]
        if not boxes:
            continue
        c = np.array([b.center_xyz[:2] for b in boxes])
        yaw = np.array([b.yaw for b in boxes])
        half = np.array([b.size_lwh[0] / 2 for b in boxes])
        on = np.zeros(len(boxes), dtype=bool)
        for a in veh_areas:
            on |= points_in_polygon(c, a.polygon)
        for i in np.flatnonzero(on):
            d = c - c[i]
            u = d[:, 0] * np.cos(yaw[i]) + d[:, 1] * np.sin(yaw[i])
            v = -d[:, 0] * np.sin(yaw[i]) + d[:, 1] * np.cos(yaw[i])
            same = (np.abs((yaw - yaw[i] + np.pi) % (2 * np.pi) - np.pi) < np.radians(30.0)) & (np.abs(v) < 1.0)
            same[i] = False
            gap = np.abs(u) - half - half[i]
            near = same & (gap < QUEUE_GAP)
            taken += int(np.any(near & (u > 0))) + int(np.any(near & (u < 0)))
            slots += 2
    return taken / slots if slots else 0.0


def _static_points(scene, spacing: float = 0.25) -> np.ndarray:
    """Surface samples of the scene's structures (the ground surfaces carry none)."""
    from v2imap.sim.scene import sample_surface

    rng = np.random.default_rng(0)
    out = [sample_surface(m, spacing=spacing, rng=rng)[0] for m in scene.meshes
           if m.kind == "static" and m.name != "road" and not m.name.startswith("sidewalk")]
    return np.vstack(out) if out else np.zeros((0, 3))


def junction_areas(layout, extent: float = 40.0) -> list[Area]:
    """The areas of a simulator junction family (:class:`v2imap.sim.junction.JunctionLayout`),
    as :func:`intersection_areas` draws them, per arm from its own entry distance, lanes and
    median; the junction box is the hull of the arms' entries."""
    from scipy.spatial import ConvexHull

    c0, c1 = layout.crosswalk
    areas: list[Area] = []
    veh, ped = DEFAULT_CLASSES["lane"], DEFAULT_CLASSES["crosswalk"]
    corners = []
    for i, arm in enumerate(layout.arms):
        u, v, e = arm.u, arm.n, float(layout.entry(i))
        stop = e + layout.stop_line
        name = f"arm{i}"
        for k in range(arm.lanes):
            b0 = arm.median / 2 + k * arm.lane_width
            b1 = b0 + arm.lane_width
            if stop + 6.0 < extent:
                areas.append(Area(f"{name}_in{k}_stop", "stop_line", _rect(u, v, stop, stop + 6.0, b0, b1),
                                  arm.heading + np.pi, veh))
                areas.append(Area(f"{name}_in{k}", "lane", _rect(u, v, stop + 6.0, extent, b0, b1),
                                  arm.heading + np.pi, veh))
            if e + c1 < extent:
                areas.append(Area(f"{name}_out{k}", "lane", _rect(u, v, e + c1, extent, -b1, -b0),
                                  arm.heading, veh))
        hw = arm.half_width
        areas.append(Area(f"{name}_crosswalk", "crosswalk", _rect(u, v, e + c0, e + c1, -hw, hw),
                          arm.heading + np.pi / 2, ped))
        corners += [e * u + hw * v, e * u - hw * v]
    pts = np.asarray(corners)
    hull = pts[ConvexHull(pts).vertices]
    areas.append(Area("junction", "junction", hull, 0.0, veh))
    return areas


def sim_world(name: str = "fourway", seed: int = 0, *, extent: float = 40.0,
              traffic_draws: int = TRAFFIC_DRAWS) -> PlanWorld:
    """A simulator world (:func:`v2imap.sim.build_world`): its static scene, ground and areas
    out to ``extent`` metres from the centre, the traffic level of its recording of 30
    frames (:func:`traffic_level`) and where its trucks stand over ``traffic_draws`` draws of
    its traffic (:func:`truck_sightings`; 0: none, the truck scenarios then count alike).

    Raises
    ------
    UsageError
        Unknown world name, or an extent beyond the modelled scene.
    """
    from v2imap.sim import build_world, list_worlds
    from v2imap.sim.intersection import ground_height

    if name not in list_worlds():
        raise UsageError(f"unknown world {name!r}: use {', '.join(list_worlds())}", field="world.world")
    scenario = build_world(name, seed, frames=30)
    scene = scenario.scene
    layout = scene.meta["layout"]
    if not 0 < extent <= layout.extent:
        raise UsageError(f"world.extent must be within 0..{layout.extent:g} m, got {extent}",
                         field="world.extent")
    junction = hasattr(layout, "arms")

    def gz(xy: np.ndarray) -> np.ndarray:
        xy = np.asarray(xy, dtype=float).reshape(-1, 2)
        if junction:
            return layout.ground_height(xy[:, 0], xy[:, 1])
        return ground_height(layout, xy[:, 0], xy[:, 1])

    areas = junction_areas(layout, extent) if junction else intersection_areas(layout, extent)
    structures = find_structures(_static_points(scene), gz)
    e = float(layout.extent)
    trucks = truck_sightings(name, seed, traffic_draws) if traffic_draws > 0 else None
    return PlanWorld(f"{name} seed {seed}", scene.caster(), gz, areas, structures, ((-e, e), (-e, e)),
                     traffic_level(scenario, areas), trucks)


def truck_sightings(name: str, seed: int, draws: int = TRAFFIC_DRAWS, *, frames: int = 30,
                    every: int = 5) -> np.ndarray:
    """Where the trucks of simulator world ``name``, ``seed`` stand: every truck box of every
    ``every``-th of ``frames`` frames of ``draws`` traffic draws (traffic seeds from
    :data:`FIRST_SURVEY_DRAW` on: a survey of the world's traffic, not the recordings a
    validation measures on), as (N, 4) x, y, yaw and weight ``1 / (draws · frames surveyed)``
    (the weights of the sightings at one place sum to the share of the time a truck stands
    there)."""
    from v2imap.sim import build_world

    rows = []
    for k in range(draws):
        scn = build_world(name, seed, frames=frames, traffic_seed=FIRST_SURVEY_DRAW + k)
        stamps = scn.stamps_ns[::every]
        for st in stamps:
            rows += [(b.center_xyz[0], b.center_xyz[1], b.yaw, 1.0 / (draws * len(stamps)))
                     for b in scn.world_boxes(int(st)) if b.label == "Truck"]
    return np.asarray(rows, dtype=np.float64).reshape(-1, 4)


def _voxel_mesh(keys: np.ndarray, origin: np.ndarray, voxel: float):
    """One cube per occupied voxel (``keys`` (N, 3) integer indices) as (vertices, triangles)."""
    from v2imap.sim.meshes import box_mesh

    v0, t0 = box_mesh([0.5, 0.5, 0.5], [1.0, 1.0, 1.0])
    verts = (keys[:, None, :] + v0[None]) * voxel + origin
    tris = t0[None] + (np.arange(len(keys)) * len(v0))[:, None, None]
    return verts.reshape(-1, 3), tris.reshape(-1, 3)


def _ground_mesh(grid) -> tuple[np.ndarray, np.ndarray]:
    """The ground grid as a height field of two triangles per cell."""
    h = grid.heights
    ny, nx = h.shape
    gx = grid.origin_xy[0] + (np.arange(nx) + 0.5) * grid.cell
    gy = grid.origin_xy[1] + (np.arange(ny) + 0.5) * grid.cell
    X, Y = np.meshgrid(gx, gy)
    verts = np.column_stack([X.ravel(), Y.ravel(), h.ravel()])
    i = np.arange(ny - 1)[:, None] * nx + np.arange(nx - 1)[None, :]
    i = i.ravel()
    tris = np.concatenate([np.column_stack([i, i + 1, i + nx + 1]), np.column_stack([i, i + nx + 1, i + nx])])
    return verts, tris.astype(np.int32)


def map_world(map_dir: str, areas_file: str, *, voxel: float = 0.3) -> PlanWorld:
    """A real intersection: the map folder of ``build-map`` and the areas GeoJSON (map frame).

    The static map is cast as its non-ground voxels (cubes of ``voxel`` metres) over a height
    field of its ground grid.

    Raises
    ------
    InputError, FormatError
        Missing or unreadable map or areas; an area outside the map.
    """
    from v2imap.detect.ground import GroundGrid
    from v2imap.io.map_files import read_map
    from v2imap.sim.raycast import RayCaster
    from v2imap.sim.scene import SceneMesh

    mp = read_map(map_dir)
    pts = mp.points_map()
    pts = pts[np.isfinite(pts).all(axis=1)]
    if len(pts) < 100:
        raise InputError(f"the map in {map_dir} has {len(pts)} points: pass a map folder build-map wrote")
    areas = read_areas_geojson(areas_file)
    grid = GroundGrid.from_points(pts, 1.0, 2)
    gz = grid.height_at
    rel = pts[:, 2] - gz(pts[:, :2])
    above = pts[rel > 0.3]
    origin = np.floor(pts.min(axis=0))
    keys = np.unique(np.floor((above - origin) / voxel).astype(np.int64), axis=0)
    meshes = [SceneMesh("ground", *_ground_mesh(grid))]
    if len(keys):
        meshes.append(SceneMesh("structure", *_voxel_mesh(keys, origin, voxel)))
    lo, hi = pts[:, :2].min(axis=0), pts[:, :2].max(axis=0)
    world = PlanWorld(str(map_dir), RayCaster(meshes), gz, areas, find_structures(pts, gz),
                      ((float(lo[0]), float(hi[0])), (float(lo[1]), float(hi[1]))))
    world.check_areas()
    return world
