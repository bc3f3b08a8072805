"""The localizer's configuration: one frozen dataclass per concern, nested in
:class:`LocalizeConfig`, which is also the ``v2imap localize`` command's config (its inputs
are fields too, so that the ``config.yaml`` a run writes reproduces it).

Build one from a mapping with :func:`v2imap.core.config.from_dict`; every check names the
dotted field it is about (``scan.voxel``), never a command-line flag.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from v2imap.core.errors import UsageError
from v2imap.io.flat_binary import parse_bin_fields

__all__ = [
    "SearchRegion",
    "ScanConfig",
    "LocalizeNdtConfig",
    "GatesConfig",
    "TrackingConfig",
    "StartConfig",
    "RecoveryConfig",
    "SearchConfig",
    "LocalizeConfig",
]


def _positive(value: float, name: str, unit: str = "") -> None:
    if not value > 0:
        raise UsageError(f"{name} must be > 0{' ' + unit if unit else ''}, got {value}", field=name)


@dataclass(frozen=True)
class SearchRegion:
    """Where the global search looks, in map x/y (metres): a disc (``center_xy`` and
    ``radius``) or a box (``xmin ymin xmax ymax``); neither = everywhere."""

    center_xy: tuple[float, float] | None = None
    radius: float | None = None
    box: tuple[float, float, float, float] | None = None  # xmin ymin xmax ymax

    def __post_init__(self) -> None:
        where = "search.region"
        if self.box is not None:
            if self.center_xy is not None or self.radius is not None:
                raise UsageError(f"{where} is a disc (center_xy, radius) or a box, not both", field=where)
            x0, y0, x1, y1 = self.box
            if not (x1 > x0 and y1 > y0):
                raise UsageError(f"{where}.box must be xmin ymin xmax ymax with max > min, got "
                                 f"{list(self.box)}", field=where)
        elif (self.center_xy is None) != (self.radius is None):
            raise UsageError(f"{where} needs both center_xy and radius", field=where)
        elif self.radius is not None and not self.radius > 0:
            raise UsageError(f"{where}.radius must be > 0 m, got {self.radius}", field=where)

    def contains(self, xy: np.ndarray) -> np.ndarray:
        """Which of the map-frame points ``xy`` (N,2) lie in the region, (N,) bool."""
        xy = np.asarray(xy, float).reshape(-1, 2)
        if self.box is not None:
            x0, y0, x1, y1 = self.box
            return (xy[:, 0] >= x0) & (xy[:, 0] <= x1) & (xy[:, 1] >= y0) & (xy[:, 1] <= y1)
        if self.center_xy is not None and self.radius is not None:
            return np.hypot(xy[:, 0] - self.center_xy[0], xy[:, 1] - self.center_xy[1]) <= self.radius
        return np.ones(len(xy), dtype=bool)

    def shifted(self, d_xy: np.ndarray) -> SearchRegion:
        """The same region moved by ``d_xy`` (2,), metres (into another frame's origin)."""
        dx, dy = float(d_xy[0]), float(d_xy[1])
        if self.box is not None:
            x0, y0, x1, y1 = self.box
            return SearchRegion(box=(x0 + dx, y0 + dy, x1 + dx, y1 + dy))
        if self.center_xy is not None:
            return SearchRegion(center_xy=(self.center_xy[0] + dx, self.center_xy[1] + dy),
                                radius=self.radius)
        return self


@dataclass(frozen=True)
class ScanConfig:
    """How each scan is prepared: range crop, motion undistortion, downsampling.

    The minimum range is the smaller of ``min_range`` and ``min_range_ratio`` times the scan's
    median range: the returns a vehicle's roof gives lie within ``min_range`` of the sensor,
    but a short-range sensor has most of its returns there, and they are its scene
    (:mod:`v2imap.maps.range_crop`); ``min_range_ratio`` None: always ``min_range``."""

    voxel: float = 0.5                    # tracking downsample [m]
    min_range: float = 1.5                # m: closer returns are the ego vehicle's roof
    max_range: float = 80.0               # m
    min_range_ratio: float | None = 0.25  # ... at most this times the scan's median range
    min_points: int = 100                 # fewer points = an empty frame (bridged)
    deskew: bool = True                   # undo motion within the sweep (per-point time)

    def __post_init__(self) -> None:
        if not self.voxel > 0:
            raise UsageError(f"scan.voxel must be > 0 m, got {self.voxel}", field="scan.voxel")
        if not self.max_range > self.min_range:
            raise UsageError(f"scan.max_range must be above scan.min_range, got {self.max_range} "
                             f"<= {self.min_range}", field="scan.max_range")
        if self.min_range_ratio is not None and not 0 <= self.min_range_ratio < 1:
            raise UsageError(f"scan.min_range_ratio must be in [0, 1) or null, got "
                             f"{self.min_range_ratio}", field="scan.min_range_ratio")


@dataclass(frozen=True)
class LocalizeNdtConfig:
    """The NDT engine as the localizer drives it (:mod:`v2imap.maps.ndt`)."""

    resolution: float = 1.0               # NDT resolution of the final level [m]
    # coarser levels while tracking: the 1 m level alone settles in shallow local optima
    # (roll/pitch off by a few tenths of a degree, drifting) where the map thins out
    coarse_to_fine: tuple[float, ...] = (2.0,)
    search_coarse_to_fine: tuple[float, ...] = (2.0,)   # ... when aligning search hypotheses
    score_resolution: float = 2.0         # m: NDT scoring of search survivors (coarse)
    max_iterations: int = 30              # Newton iterations per level
    transformation_epsilon: float = 0.005  # m: Newton step that counts as converged
    rotation_epsilon: float = 0.0005       # rad
    engine_min_nvtl_ratio: float = 0.05   # the engine's own plausibility floor (NVTL/-d1)
    # an accepted pose is aligned again (same levels) with the line rule and line support
    # (the v2imap register model); tracking, gates and recovery use the gated model
    refine_line_support: bool = True

    def __post_init__(self) -> None:
        for name in ("resolution", "score_resolution"):
            _positive(getattr(self, name), f"ndt.{name}", "m")
        for name in ("coarse_to_fine", "search_coarse_to_fine"):
            if any(not r > 0 for r in getattr(self, name)):
                raise UsageError(f"ndt.{name} must hold resolutions > 0 m, got "
                                 f"{list(getattr(self, name))}", field=f"ndt.{name}")
        if self.max_iterations < 1:
            raise UsageError(f"ndt.max_iterations must be at least 1, got {self.max_iterations}",
                             field="ndt.max_iterations")


@dataclass(frozen=True)
class GatesConfig:
    """Health gates on each NDT result; any failure is a suspected divergence."""

    min_nvtl: float = 0.2                 # absolute NVTL floor (max is 2.2 at 1 m)
    nvtl_ratio: float = 0.7               # ... and vs the median of the last accepted frames
    min_transform_probability: float = 0.0
    max_total_iterations: int = 50        # iterations over all levels
    max_jump_m: float = 1.0               # jump of the NDT result against the prediction
    max_jump_deg: float = 5.0
    jump_growth_m_per_s: float = 2.0      # allowance grows with time since the last fix
    jump_growth_deg_per_s: float = 10.0
    max_speed_mps: float = 40.0
    max_yaw_rate_dps: float = 120.0
    max_std_m: float = 0.5                # largest translational standard deviation


@dataclass(frozen=True)
class TrackingConfig:
    """Prediction, attitude smoothing and bridging between fixes."""

    attitude_gain: float = 0.4            # <1: blend NDT roll/pitch with the prediction
    planar_rates: bool = True             # roll/pitch rates of the motion estimate taken as 0
    # a frame failing only the NVTL floor whose local search lands next to the prediction
    # keeps tracking (not a restart)
    reverify: bool = True
    velocity_window_s: float = 0.5        # motion estimate over this window
    # fit a constant acceleration over the window (5+ poses; per axis where it stands out of
    # the fixes' scatter by 3 standard errors): a car brakes and pulls away at
    # 2-4 m/s^2, and a window's mean velocity lags the current one by a * window / 2 (0.75 m/s
    # at 3 m/s^2), which the deskew of the next sweep turns into centimetres of skew
    acceleration: bool = True
    # deskew a tracked sweep again with the velocity its own fix implies when that moves the
    # sweep's last point by more than this against the velocity it was deskewed with (the
    # prediction lags a turn's wind-in and hard braking); 0 and 0: never
    redeskew_m: float = 0.01
    redeskew_deg: float = 0.1
    max_bridge_s: float = 3.0             # longer gaps: state lost, local search when back
    process_noise_m_per_s: float = 0.5    # covariance growth while bridging
    process_noise_deg_per_s: float = 2.0

    def __post_init__(self) -> None:
        if not 0.0 <= self.attitude_gain <= 1.0:
            raise UsageError(f"tracking.attitude_gain must be in [0, 1], got {self.attitude_gain}",
                             field="tracking.attitude_gain")
        _positive(self.velocity_window_s, "tracking.velocity_window_s", "s")


@dataclass(frozen=True)
class StartConfig:
    """Checks on a global start before the localizer builds on it."""

    forward_motion: bool = True           # first velocity guess: along the LiDAR x axis only
    # the first motion (the two deskewed first poses) must be one a car can make: at most
    # this sideways speed and this lateral acceleration (speed x yaw rate); a wrong start and
    # its next frame can agree with each other on a slide or a skid
    max_side_mps: float = 2.0
    max_lateral_accel: float = 8.0        # m/s², ~0.8 g
    # after a global start, this many frames must track cleanly; a failure restarts the search
    probation_frames: int = 2
    # floor on the winner's 2 m non-ground NVTL (0 = off: with traffic in view right starts
    # score as low as wrong ones on an empty road)
    min_rank_score: float = 0.0
    # a global start must be confirmed by the vehicle's own motion: over this many frames the
    # motion tracked in the map must agree with the scan-to-scan odometry of its sweeps (which
    # never sees the map); a wrong place held by NDT moves differently (0 = off)
    motion_frames: int = 10
    # allowed disagreement: this many metres, plus this share of the distance travelled, plus
    # 3σ of the odometry's own covariance (its Hessian, accumulated over the frames); the
    # start is rejected when it is exceeded on two frames in a row, or twice over on one
    motion_tol_m: float = 0.25
    motion_tol_ratio: float = 0.05
    motion_tol_deg: float = 2.0
    # at the end of those frames the global search runs again on the last one and must find
    # the tracked pose (a symmetric copy of the layout moves like the car); a view where it
    # trusts no winner is retried on up to this many next frames
    place_retries: int = 5


@dataclass(frozen=True)
class RecoveryConfig:
    """Where a failed frame is searched for."""

    local_radius_m: float = 6.0           # local search around the prediction first
    local_yaw_deg: float = 40.0
    global_after: int = 3                 # failed frames before the global search ...
    # ... and seconds without a fix (a recovery first searches where the vehicle can have gone)
    global_after_s: float = 2.0

    def __post_init__(self) -> None:
        _positive(self.local_radius_m, "recovery.local_radius_m", "m")


@dataclass(frozen=True)
class SearchConfig:
    """The multi-hypothesis pose search (bird's-eye cascade, then NDT)."""

    band_m: tuple[float, float] = (0.5, 3.0)   # structure band above ground [m]
    bev_max_range: float = 45.0           # m
    bev_points: int = 400                 # bird's-eye points of a scan
    coarse_step_m: float = 2.0            # stage-0 lattice
    coarse_yaw_deg: float = 8.0
    coarse_points: int = 150              # bird's-eye points used at stage 0
    keep_coarse: int = 120
    keep_fine: int = 10
    keep_ndt: int = 3                     # distinct hypotheses aligned with NDT
    search_points: int = 2000             # NDT points per hypothesis
    ambiguity_ratio: float = 1.05         # winner's NVTL must beat a distinct runner-up by this
    local_ambiguity_ratio: float = 1.02   # ... and a runner-up 0.3-1 m away (ill-defined optimum)
    region: SearchRegion | None = None    # global search area (map frame); None = the whole map

    def __post_init__(self) -> None:
        if not self.band_m[1] > self.band_m[0]:
            raise UsageError(f"search.band_m must be [low, high] with high > low, got "
                             f"{list(self.band_m)}", field="search.band_m")
        for name in ("coarse_step_m", "coarse_yaw_deg"):
            _positive(getattr(self, name), f"search.{name}")
        for name in ("bev_points", "coarse_points", "keep_coarse", "keep_fine", "keep_ndt",
                     "search_points"):
            if getattr(self, name) < 1:
                raise UsageError(f"search.{name} must be at least 1, got {getattr(self, name)}",
                                 field=f"search.{name}")


@dataclass(frozen=True)
class LocalizeConfig:
    """Everything a localization run uses: its inputs (for the ``localize`` command; the
    library ignores them) and every knob of the localizer, nested by concern."""

    mapdir: str | None = None             # map folder written by build-map
    input: str | None = None              # bag, folder of clouds or extract index.csv
    topic: str | None = None              # point-cloud topic of a bag input (None: the only one)
    prior_topic: str | None = None        # odometry / GNSS pose topic predicting the motion
    # layout of flat binary .bin clouds (v2imap.io.flat_binary); empty: by file name
    bin_fields: tuple[str, ...] = ()
    # first pose T_map_lidar as x y z roll pitch yaw (m, deg); None: automatic global search
    init: tuple[float, float, float, float, float, float] | None = None
    max_frames: int | None = None         # stop after this many frames
    scan: ScanConfig = field(default_factory=ScanConfig)
    ndt: LocalizeNdtConfig = field(default_factory=LocalizeNdtConfig)
    gates: GatesConfig = field(default_factory=GatesConfig)
    tracking: TrackingConfig = field(default_factory=TrackingConfig)
    start: StartConfig = field(default_factory=StartConfig)
    recovery: RecoveryConfig = field(default_factory=RecoveryConfig)
    search: SearchConfig = field(default_factory=SearchConfig)
    seed: int = 0                         # random draws (RANSAC, subsampling)

    def __post_init__(self) -> None:
        parse_bin_fields(self.bin_fields)
        if self.max_frames is not None and self.max_frames < 1:
            raise UsageError(f"max_frames must be at least 1, got {self.max_frames}", field="max_frames")
        if self.init is not None and self.search.region is not None:
            raise UsageError("init and search.region contradict each other: give one", field="init")

    @property
    def init_T_map_lidar(self) -> np.ndarray | None:
        """``init`` as a 4x4 transform ``T_map_lidar`` (None when not given)."""
        if self.init is None:
            return None
        from v2imap.core.geometry import T_from_xyzrpy

        x, y, z, roll, pitch, yaw = self.init
        return T_from_xyzrpy(x, y, z, *np.radians([roll, pitch, yaw]))
