"""Scene families: worlds the simulator builds by name, each a distribution over layouts,
kerbs, street furniture, roadside mounts, traffic and LiDAR models that a seed draws from.

``fourway`` is the original four-way intersection (:func:`v2imap.sim.traffic.build_scenario`,
byte for byte). The others are built from a :class:`~v2imap.sim.junction.JunctionLayout`:

==============  ==============================================================================
``fourway``     four-way, 2 x 2 lanes, kerbs, corner gantry with the HDL-32E level at 4.5–5.5 m;
                ego from the south; VLP-16 on the car
``tjunction``   T-junction, 1–2 lanes per direction per road, 3.0–3.6 m lanes, kerbs, parking
                on the stem, furniture; corner pole 4–7 m pitched 0–15°; HDL-32E / VLP-32C
``skewed``      two roads crossing at 55–75°, 1–3 lanes each, a median on a 3-lane road, flat
                ground without kerbs, furniture; gantry over the centre 5.5–7 m; OS1-64 / VLP-16
``boulevard``   four-way: a 3-lane road with a median and parking rows crossing a 1-lane street
                with parking, kerbs, dense traffic; corner pole; OS1-64 / VLP-32C
``plaza``       four-way on flat ground without kerbs, wide sidewalks full of furniture of every
                size (vehicle-sized included, some at the kerb); corner pole 5–6 m pitched
                6–10°; HDL-32E / VLP-16
==============  ==============================================================================

In every junction family the ego approaches from arm ``seed % arms`` (so consecutive seeds
cover every approach), starting 40–60 m before the centre; the rest is drawn from the seed.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from v2imap.core.errors import UsageError
from v2imap.sim.config import DEFAULT_WORLD, WORLDS
from v2imap.sim.junction import Arm, JunctionLayout
from v2imap.sim.junction_scene import MountSpec, build_junction
from v2imap.sim.junction_traffic import TrafficSpec, junction_traffic
from v2imap.sim.lidar import HDL32E, OS1_64, VLP16, VLP32C
from v2imap.sim.traffic import T0_NS, Scenario, build_scenario, make_rigs, mount_sway

__all__ = ["WORLDS", "DEFAULT_WORLD", "TUNING", "build_world", "list_worlds", "world_summary"]


# what the detector, the fusion and the localizer were tuned on; everything else is held out
TUNING = {"world": "fourway", "seeds": (0, 75)}


def _lane_w(rng: np.random.Generator) -> float:
    return float(rng.uniform(3.0, 3.6))


def _tjunction(rng: np.random.Generator):
    phi = float(rng.uniform(-0.4, 0.4))
    through = int(rng.integers(1, 3))
    stem = int(rng.integers(1, 3))
    w, sw = _lane_w(rng), float(rng.uniform(3.5, 5.5))
    park = 2.2 if rng.random() < 0.6 else 0.0
    arms = (Arm(phi, through, w, sidewalk_width=sw), Arm(phi + np.pi / 2, stem, w, parking=park, sidewalk_width=sw),
            Arm(phi + np.pi, through, w, sidewalk_width=sw))
    layout = JunctionLayout(arms, curb_height=float(rng.uniform(0.12, 0.18)))
    mount = MountSpec("pole", int(rng.integers(0, 4)), float(rng.uniform(4.0, 7.0)), float(rng.uniform(0.0, 15.0)))
    traffic = TrafficSpec(density=float(rng.uniform(0.7, 1.3)), parked=float(rng.uniform(0.3, 0.9)))
    return layout, mount, traffic, 0.12, HDL32E, VLP32C


def _skewed(rng: np.random.Generator):
    phi = float(rng.uniform(-0.3, 0.3))
    alpha = float(np.radians(rng.uniform(55.0, 75.0)))
    main, side = int(rng.integers(2, 4)), int(rng.integers(1, 3))
    w, sw = _lane_w(rng), float(rng.uniform(3.5, 5.0))
    med = 2.0 if main == 3 else 0.0
    arms = (Arm(phi, main, w, median=med, sidewalk_width=sw), Arm(phi + alpha, side, w, sidewalk_width=sw),
            Arm(phi + np.pi, main, w, median=med, sidewalk_width=sw),
            Arm(phi + alpha + np.pi, side, w, sidewalk_width=sw))
    layout = JunctionLayout(arms, curb_height=0.0)
    mount = MountSpec("span", int(rng.integers(0, 4)), float(rng.uniform(5.5, 7.0)), 0.0)
    traffic = TrafficSpec(density=float(rng.uniform(0.6, 1.4)), parked=0.0)
    return layout, mount, traffic, 0.2, OS1_64, VLP16


def _boulevard(rng: np.random.Generator):
    phi = float(rng.uniform(-0.2, 0.2))
    w, sw = _lane_w(rng), float(rng.uniform(4.0, 6.0))
    med = float(rng.uniform(2.0, 4.0))
    arms = (Arm(phi, 3, w, median=med, parking=2.2, sidewalk_width=sw),
            Arm(phi + np.pi / 2, 1, w, parking=2.2, sidewalk_width=sw),
            Arm(phi + np.pi, 3, w, median=med, parking=2.2, sidewalk_width=sw),
            Arm(phi + 3 * np.pi / 2, 1, w, parking=2.2, sidewalk_width=sw))
    layout = JunctionLayout(arms, curb_height=float(rng.uniform(0.12, 0.18)))
    mount = MountSpec("pole", int(rng.integers(0, 4)), float(rng.uniform(4.5, 7.0)), float(rng.uniform(3.0, 15.0)))
    traffic = TrafficSpec(density=float(rng.uniform(1.2, 1.7)), parked=float(rng.uniform(0.6, 0.95)))
    return layout, mount, traffic, 0.15, OS1_64, VLP32C


def _plaza(rng: np.random.Generator):
    phi = float(rng.uniform(-0.5, 0.5))
    w, sw = _lane_w(rng), float(rng.uniform(5.0, 7.0))
    arms = tuple(Arm(phi + k * np.pi / 2, 2, w, sidewalk_width=sw) for k in range(4))
    layout = JunctionLayout(arms, curb_height=0.0)
    mount = MountSpec("pole", int(rng.integers(0, 4)), float(rng.uniform(5.0, 6.0)), float(rng.uniform(6.0, 10.0)))
    traffic = TrafficSpec(density=float(rng.uniform(0.8, 1.2)), parked=0.0)
    return layout, mount, traffic, 0.3, HDL32E, VLP16


_FAMILIES: dict[str, Callable] = {"tjunction": _tjunction, "skewed": _skewed, "boulevard": _boulevard,
                                  "plaza": _plaza}
assert WORLDS == (DEFAULT_WORLD, *_FAMILIES), "v2imap.sim.config.WORLDS lists the families"


def list_worlds() -> tuple[str, ...]:
    """The names ``build_world`` accepts, the default first."""
    return WORLDS


def build_world(name: str = DEFAULT_WORLD, seed: int = 0, frames: int = 30, *,
                rate_hz: float = 10.0, traffic_seed: int = 0) -> Scenario:
    """The scenario of world family ``name`` for ``seed``: static scene, traffic for ``frames``
    frames at ``rate_hz``, both rigs.

    Parameters
    ----------
    name
        One of :data:`WORLDS`; ``fourway`` is :func:`~v2imap.sim.traffic.build_scenario`.
    seed
        Draws the layout, furniture, mount, traffic and the ego's approach.
    frames, rate_hz
        Length and rate of the recording.
    traffic_seed
        0: the seed's own traffic. Any other value draws another traffic over the same layout,
        static scene, mount and traffic level (``TrafficSpec``): in the junction families the
        ego's approach (the green road) is arm ``(seed + traffic_seed) % arms``; in ``fourway``
        the roles keep their places (:func:`~v2imap.sim.traffic.build_scenario`).

    Returns
    -------
    Scenario
        Queried by stamp like every scenario (``scene_at``, ``world_boxes``, ``T_world_lidar``);
        the ego is track id 0.
    """
    if name == DEFAULT_WORLD:
        return build_scenario(seed, frames, rate_hz=rate_hz, traffic_seed=traffic_seed)
    if name not in _FAMILIES:
        raise UsageError(f"unknown world {name!r}: use one of {', '.join(WORLDS)}", field="world")
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 41, WORLDS.index(name)]))
    layout, mount, traffic, furniture, rs_model, v_model = _FAMILIES[name](rng)
    scene = build_junction(layout, mount, seed, furniture_density=furniture)
    if traffic_seed:
        rng = np.random.default_rng(np.random.SeedSequence([int(seed), 41, WORLDS.index(name), int(traffic_seed)]))
    approach = (int(seed) + int(traffic_seed)) % len(layout.arms)
    actors = junction_traffic(layout, approach, rng, frames=frames, rate_hz=rate_hz, spec=traffic)
    roadside, vehicle = make_rigs(rs_model, v_model, scene.meta["T_mount_lidar"])
    scene.meta["world"] = name
    return Scenario(int(seed), scene, actors, roadside, vehicle, scene.meta["T_world_mount"], int(frames),
                    float(rate_hz), T0_NS, mount_sway(rng))


def world_summary(scn: Scenario) -> dict:
    """What a seed drew: world, roadside mount (kind, height, pitch), LiDAR models, the
    ego's start distance from the centre, object counts by role."""
    T = scn.T_world_mount @ scn.roadside.T_platform_lidar
    pitch = float(np.degrees(np.arcsin(np.clip(-T[2, 0], -1, 1))))
    mount = scn.scene.meta.get("mount")
    ego0 = scn.vehicle_T_world_base(int(scn.stamps_ns[0]))[:2, 3]
    roles: dict[str, int] = {}
    for a in scn.actors:
        roles[a.role] = roles.get(a.role, 0) + 1
    return {"world": scn.scene.meta.get("world", DEFAULT_WORLD), "seed": scn.seed,
            "mount": getattr(mount, "kind", "gantry"), "rsu_height_m": round(float(T[2, 3]), 2),
            "rsu_pitch_deg": round(pitch, 2), "roadside_lidar": scn.roadside.lidar_model.name,
            "vehicle_lidar": scn.vehicle.lidar_model.name,
            "ego_start_m": round(float(np.linalg.norm(ego0)), 1), "objects": roles}

