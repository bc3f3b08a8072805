"""Configuration of map building: :class:`MappingConfig`, nested by concern.

Every section is a frozen dataclass; :func:`v2imap.core.config.from_dict` builds them from a
mapping (a ``config.yaml``), and every check names the dotted field it is about
(``ndt.resolution``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

from v2imap.core.errors import UsageError
from v2imap.maps.dynamic import DynamicConfig
from v2imap.maps.ndt import MAPPING_ENGINE_VALUES, NdtConfig

__all__ = [
    "MODES",
    "ScanConfig",
    "SourceConfig",
    "MapNdtConfig",
    "SensorConfig",
    "KeyframeConfig",
    "GroundConfig",
    "DeskewConfig",
    "BootstrapConfig",
    "GatesConfig",
    "MappingConfig",
    "ndt_config",
    "scaled_to_scan",
]

MODES = ("auto", "static", "moving")
STRUCTURE_PLANAR = ("bootstrap", "always", "never")


def _positive(value: float | None, name: str, unit: str = "m") -> None:
    if value is not None and not (value > 0 and math.isfinite(value)):
        raise UsageError(f"{name} must be a positive number of {'metres' if unit == 'm' else unit}, "
                         f"got {value}", field=name)


@dataclass(frozen=True)
class ScanConfig:
    """Which points of a scan are used: a range crop (sensor frame) and a minimum count.

    The minimum range is the smaller of ``min_range_m`` and ``min_range_ratio`` times the
    scan's median range, so the returns of a short-range sensor, most of them within a metre,
    are kept (:mod:`v2imap.maps.range_crop`); ``min_range_ratio`` None: always ``min_range_m``.
    """

    min_range_m: float = 1.0
    max_range_m: float = 100.0
    min_range_ratio: float | None = 0.25
    #: a scan with fewer points in range is skipped
    min_points: int = 200

    def __post_init__(self) -> None:
        if not 0 <= self.min_range_m < self.max_range_m:
            raise UsageError(f"need 0 <= scan.min_range_m < scan.max_range_m, got {self.min_range_m}, "
                             f"{self.max_range_m}", field="scan.max_range_m")
        if self.min_range_ratio is not None and not 0 <= self.min_range_ratio < 1:
            raise UsageError(f"scan.min_range_ratio must be in [0, 1) or null, got "
                             f"{self.min_range_ratio}", field="scan.min_range_ratio")


@dataclass(frozen=True)
class SourceConfig:
    """Downsampling of each scan into the NDT source (voxel centroids, then an even stride).

    A moving sensor's source is finer: NDT against a map built from past viewpoints only is
    biased along the travel direction, and a sparse source makes that bias larger.
    """

    #: voxel (m) of a static sensor's source; None = the map voxel
    voxel: float | None = 0.4
    #: cap of source points (even stride subsample); 0 = no cap
    max_points: int = 6000
    #: voxel (m) of a moving sensor's source; None = ``voxel``
    moving_voxel: float | None = 0.2
    moving_max_points: int = 12000

    def __post_init__(self) -> None:
        _positive(self.voxel, "source.voxel")
        _positive(self.moving_voxel, "source.moving_voxel")


@dataclass(frozen=True)
class MapNdtConfig:
    """The NDT registration of each frame against the map (see :func:`ndt_config`)."""

    #: finest NDT cell (m)
    resolution: float = 1.0
    #: coarser cells (m) run first for a moving sensor; multiples of ``resolution``
    coarse_to_fine: tuple[float, ...] = (2.0,)
    #: ...for a frame whose input's previous frame was skipped, is still finding its motion,
    #: or ended farther than this (m, deg) from its prediction; a prediction closer than that
    #: (constant velocity over 0.1 s: millimetres) lies well inside the finest cell's basin.
    #: None: always
    coarse_min_jump_m: float | None = 0.05
    coarse_min_jump_deg: float | None = 0.5
    #: a static sensor's prediction is within millimetres: no coarse level needed
    static_coarse_to_fine: tuple[float, ...] = ()
    #: the first frame of a later input starts from a rough pose: search wider
    entry_coarse_to_fine: tuple[float, ...] = (4.0, 2.0)
    neighbor_search: str = "DIRECT7"
    max_iterations: int = 30
    #: where x, y and heading come from the registration without the ground: "bootstrap"
    #: (while the map is the first sweep alone, whose ground rings travel with the sensor and
    #: pull the second frame towards "no motion"), "always" or "never"
    structure_planar: str = "bootstrap"
    #: numba threads; None = numba's default
    num_threads: int | None = None
    #: the cells (and the sources' voxels with them) are at most this times the first scan's
    #: median range (:func:`scaled_to_scan`); None = as configured
    max_cell_ratio: float | None = 0.25

    def __post_init__(self) -> None:
        _positive(self.resolution, "ndt.resolution")
        _positive(self.max_cell_ratio, "ndt.max_cell_ratio", "times the median range")
        _positive(self.coarse_min_jump_m, "ndt.coarse_min_jump_m")
        _positive(self.coarse_min_jump_deg, "ndt.coarse_min_jump_deg", "degrees")
        if self.structure_planar not in STRUCTURE_PLANAR:
            raise UsageError(f"ndt.structure_planar must be one of {', '.join(STRUCTURE_PLANAR)}, "
                             f"got {self.structure_planar!r}", field="ndt.structure_planar")
        for name in ("coarse_to_fine", "static_coarse_to_fine", "entry_coarse_to_fine"):
            for c in getattr(self, name):
                f = float(c) / self.resolution
                if not (c > 0 and abs(f - round(f)) < 1e-6):
                    raise UsageError(f"ndt.{name} level {c:g} m is not an integer multiple of the "
                                     f"resolution {self.resolution:g} m: choose multiples "
                                     f"(e.g. 2x, 4x) or set ndt.{name}: []", field=f"ndt.{name}")


@dataclass(frozen=True)
class SensorConfig:
    """What kind of sensor each input is: ``auto`` decides from the first frames' motion."""

    mode: str = "auto"
    #: auto mode: a sensor moving less than this per frame over the first frames is static
    auto_frames: int = 3
    static_motion_m: float = 0.05
    static_motion_deg: float = 0.3

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise UsageError(f"sensor.mode must be one of {', '.join(MODES)}, got {self.mode!r}",
                             field="sensor.mode")


@dataclass(frozen=True)
class KeyframeConfig:
    """When a kept frame also joins the NDT target.

    A frame registered against a map whose nearest view is far behind it is biased forward,
    and that bias accumulates into drift: a moving sensor adds a keyframe every
    ``distance_m`` or ``rotation_deg``. A static sensor adds every ``static_every``-th frame
    until ``static_count`` frames densify the background.
    """

    distance_m: float = 0.3
    rotation_deg: float = 10.0
    static_every: int = 10
    static_count: int = 5


@dataclass(frozen=True)
class GroundConfig:
    """Levelling a moving sensor's frame on the map's ground (:mod:`~v2imap.maps.mapping.ground`).

    The frame's and the map's ground heights are compared in ``cell_m`` columns; a column
    counts when its height spread is under ``max_spread_m`` in both (a curb or a wheel is not
    flat ground) and map voxels within ``max_offset_m`` of the frame's height are its ground.
    A correction larger than ``max_correction_deg`` / ``max_shift_m`` is not applied.
    """

    enabled: bool = True
    #: ground points within this horizontal range (m) of the sensor are used
    radius_m: float = 40.0
    max_correction_deg: float = 1.0
    max_shift_m: float = 0.2
    cell_m: float = 2.0
    max_spread_m: float = 0.02
    max_offset_m: float = 0.05
    #: level the second frame on the held-back reference sweep's ground
    on_reference: bool = True

    def __post_init__(self) -> None:
        for name in ("cell_m", "max_spread_m", "max_offset_m"):
            _positive(getattr(self, name), f"ground.{name}")


@dataclass(frozen=True)
class DeskewConfig:
    """De-skewing of a moving sensor's sweeps (points with ``time_offset_ns``).

    The velocity is the mean motion over the last ``window`` poses (pose differences between
    consecutive frames carry their registration noise straight into every sweep's shape; over
    a few frames it averages out). ``refine``: de-skew again with the motion the registration
    found; ``bootstrap_rounds``: de-skew / register rounds while the first motion is being
    found (both sweeps smeared). ``planar``: roll and pitch rates dropped (ground vehicles).
    ``refine_min_shift_m``: once the motion is known, a frame de-skewed again is registered
    again only when that moved some point of the sweep by more than this (bounded from the
    two twists, the sweep's duration and its farthest point); below it the frame keeps its
    first registration, and the map takes the points de-skewed again (0 = always again).
    """

    enabled: bool = True
    refine: bool = True
    planar: bool = True
    window: int = 5
    bootstrap_rounds: int = 3
    refine_min_shift_m: float = 0.002

    def __post_init__(self) -> None:
        if not (self.refine_min_shift_m >= 0 and math.isfinite(self.refine_min_shift_m)):
            raise UsageError(f"deskew.refine_min_shift_m must be 0 or a positive number of metres, "
                             f"got {self.refine_min_shift_m}", field="deskew.refine_min_shift_m")


@dataclass(frozen=True)
class BootstrapConfig:
    """Refinement of the first moving input's start-up frames (:mod:`~v2imap.maps.mapping.bootstrap`).

    Once ``frames`` frames are kept the velocity is known: they are re-de-skewed with it
    (the motion over ``window`` frames either side), re-registered each against the map of the
    others ``rounds`` times and the map is rebuilt from them. The start-up frames were
    de-skewed with a guessed motion and registered against a near-empty map; their error would
    otherwise stay in the map. ``frames`` 0 = off.
    """

    frames: int = 10
    rounds: int = 2
    window: int = 4


@dataclass(frozen=True)
class GatesConfig:
    """Health gates: a frame failing one is skipped with its reason; ``max_consecutive_failures``
    in a row stop the run (:class:`~v2imap.maps.mapping.stitcher.BuildMapAborted`)."""

    #: NVTL / its maximum
    min_nvtl_ratio: float = 0.1
    #: share of the matched points that fit their NDT cell
    min_fit_ratio: float = 0.3
    #: jump from the prediction (moving sensor)
    max_jump_m: float = 1.0
    max_jump_deg: float = 5.0
    #: the speed limit that bounds the jump while no velocity is known
    max_speed_mps: float = 30.0
    #: jump from the reference pose (static sensor)
    static_max_jump_m: float = 0.3
    static_max_jump_deg: float = 2.0
    max_consecutive_failures: int = 10

    def __post_init__(self) -> None:
        if self.max_consecutive_failures < 1:
            raise UsageError("gates.max_consecutive_failures must be at least 1",
                             field="gates.max_consecutive_failures")


@dataclass(frozen=True)
class MappingConfig:
    """Every knob of map building (the keys of a build-map ``config.yaml`` besides its inputs
    and outputs).

    ``voxel`` is the map voxel edge (m): the map holds one point, the centroid, per static voxel.
    """

    voxel: float = 0.2
    scan: ScanConfig = field(default_factory=ScanConfig)
    source: SourceConfig = field(default_factory=SourceConfig)
    ndt: MapNdtConfig = field(default_factory=MapNdtConfig)
    sensor: SensorConfig = field(default_factory=SensorConfig)
    keyframes: KeyframeConfig = field(default_factory=KeyframeConfig)
    ground: GroundConfig = field(default_factory=GroundConfig)
    deskew: DeskewConfig = field(default_factory=DeskewConfig)
    bootstrap: BootstrapConfig = field(default_factory=BootstrapConfig)
    gates: GatesConfig = field(default_factory=GatesConfig)
    dynamic: DynamicConfig = field(default_factory=DynamicConfig)

    def __post_init__(self) -> None:
        _positive(self.voxel, "voxel")


def ndt_config(config: MappingConfig, *, static: bool = False, entry: bool = False) -> NdtConfig:
    """The :class:`~v2imap.maps.ndt.NdtConfig` of one frame's registration.

    The mapping engine values (:data:`~v2imap.maps.ndt.MAPPING_ENGINE_VALUES`: minimum points
    per voxel, no edge-on rule, one grid) except its line rule: line voxels (at the map's far
    edge, a few sweeps deep, a voxel holds one scan line) take their block's plane as in
    pairwise registration (NdtConfig's ``line_ratio`` / ``line_support`` defaults). The
    builder applies its own plausibility gates (:class:`GatesConfig`), so NDT's are open.

    Parameters
    ----------
    config
        The mapping config.
    static
        A static sensor's (or a refinement's) levels: ``ndt.static_coarse_to_fine``.
    entry
        The first frame of a later input: ``ndt.entry_coarse_to_fine``.
    """
    n = config.ndt
    if entry:
        levels = n.entry_coarse_to_fine
    else:
        levels = n.static_coarse_to_fine if static else n.coarse_to_fine
    return NdtConfig(
        resolution=n.resolution, coarse_to_fine=tuple(levels), neighbor_search=n.neighbor_search,
        max_iterations=n.max_iterations, num_threads=n.num_threads,
        min_points_per_voxel=MAPPING_ENGINE_VALUES["min_points_per_voxel"],
        edge_on_deg=MAPPING_ENGINE_VALUES["edge_on_deg"],
        overlapping_grids=MAPPING_ENGINE_VALUES["overlapping_grids"],
        min_nvtl_ratio=0.0, min_fit_ratio=0.0, min_overlap=0.05)


def scaled_to_scan(config: MappingConfig, median_range_m: float) -> MappingConfig:
    """``config`` with its NDT cells and source voxels scaled down to the scene's size.

    NDT models the surfaces in a cell by one Gaussian: in a room a few metres across, a 1 m
    cell holds a corner or two walls, and the registration of a short-range sensor's scan
    slides and turns by degrees. So the finest cell is at most ``ndt.max_cell_ratio`` times
    the first scan's median range, and every other registration length (the coarse levels,
    the sources' voxels) shrinks by the same factor. A scan whose median range is at least
    ``ndt.resolution / ndt.max_cell_ratio`` (4 m with the defaults) keeps ``config`` as it is.

    Parameters
    ----------
    config
        The mapping config.
    median_range_m
        The median range of the first scan's points (m).
    """
    n, src = config.ndt, config.source
    if n.max_cell_ratio is None or not median_range_m > 0:
        return config
    s = n.max_cell_ratio * median_range_m / n.resolution
    if s >= 1.0:
        return config

    def levels(values: tuple[float, ...]) -> tuple[float, ...]:
        return tuple(v * s for v in values)

    ndt = replace(n, resolution=n.resolution * s, coarse_to_fine=levels(n.coarse_to_fine),
                  static_coarse_to_fine=levels(n.static_coarse_to_fine),
                  entry_coarse_to_fine=levels(n.entry_coarse_to_fine))
    voxel = (src.voxel or config.voxel) * s
    source = replace(src, voxel=voxel, moving_voxel=(src.moving_voxel or src.voxel or config.voxel) * s)
    return replace(config, ndt=ndt, source=source)
