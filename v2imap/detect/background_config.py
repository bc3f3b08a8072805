"""The knobs of the built-in ``background`` detector: one frozen config, nested by the pipeline
step each group tunes (metres unless named).

In ``config.yaml`` they read ``background: {subtraction: {...}, ground: {...}, clustering:
{...}, box_fit: {...}, free_space: {...}, sparse: {...}, fragments: {...}, ring_link: {...},
static: {...}}`` next to the detector-wide ``min_range``, ``max_range``, ``use_kernels`` and
``output_frame``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

__all__ = ["BackgroundConfig", "SubtractionConfig", "GroundModelConfig", "ClusteringConfig",
           "BoxFitConfig", "FreeSpaceConfig", "SparseRefitConfig", "FragmentConfig",
           "RingLinkConfig", "StaticVehicleConfig", "DEFAULT_CONFIG"]


def _positive(config: object, section: str, *names: str) -> None:
    from v2imap.core.errors import ConfigError

    for name in names:
        value = getattr(config, name)
        if not value > 0:
            raise ConfigError(f"background.{section}.{name} must be > 0, got {value!r}",
                              field=f"background.{section}.{name}")


@dataclass(frozen=True)
class SubtractionConfig:
    """Background subtraction against the map's occupancy (``background.subtraction``)."""

    enabled: bool = True             # False: the map gives the ground only; all non-ground
                                     # points are clustered together (a sensor that sees faces
                                     # the map never saw: the vehicle in a roadside map)
    voxel: float = 0.3               # occupancy voxel of the map
    margin_voxels: int = 1           # a point this many voxels from map points is background

    def __post_init__(self) -> None:
        _positive(self, "subtraction", "voxel")


@dataclass(frozen=True)
class GroundModelConfig:
    """The ground grid and the height window above it (``background.ground``)."""

    cell: float = 1.0                # ground grid cell
    erosion_cells: int = 2           # minimum filter half-width: cells under cars take the road's height
    clearance: float = 0.2           # points lower than this above the ground are ground
    plane_tolerance: float = 0.2     # ground cells higher than this above the map's ground
                                     # plane saw only objects (raise it for hilly crossings)
    fill_cells: int = 5              # cells with no ground seen take the lowest ground this
                                     # many cells around (0: that of the nearest seen cell)
    level_map: bool = True           # work in a ground-aligned frame (a map built from a tilted
                                     # sensor's first scan is tilted)
    max_height: float = 4.5          # points higher than this above the ground are ignored
    tall_height: float = 3.9         # BEV cells with points higher than this are structure

    def __post_init__(self) -> None:
        _positive(self, "ground", "cell")


@dataclass(frozen=True)
class ClusteringConfig:
    """Bird's-eye-view clustering of the object points (``background.clustering``)."""

    cell: float = 0.3                # BEV clustering cell
    reach: int = 2                   # neighbouring cells that join (Chebyshev)
    min_points: int = 5              # smallest cluster kept
    min_height: float = 0.5          # smallest object height

    def __post_init__(self) -> None:
        _positive(self, "clustering", "cell")


@dataclass(frozen=True)
class BoxFitConfig:
    """Box fitting and completion of partly seen objects (``background.box_fit``)."""

    heading_step_deg: float = 1.0    # L-shape search step
    complete_partial: bool = True    # grow partly seen boxes to the class prior
    centre_roof: bool = True         # ... a parked car or van seen by its top alone (every
                                     # point within 0.3 m of the highest, no end reaching down)
                                     # is centred on it along its length
    score_points: float = 15.0       # score = n / (n + score_points)

    def __post_init__(self) -> None:
        _positive(self, "box_fit", "heading_step_deg", "score_points")


@dataclass(frozen=True)
class FreeSpaceConfig:
    """Choosing among completions by the space the scan saw free (``background.free_space``)."""

    enabled: bool = True             # choose among completions by the ground the scan saw
    rays: bool = True                # ... and by the space its rays passed through
    reach: float = 0.3               # ... within this distance of a ray only, the map voxel
                                     # (0: the ray's 0.3 x 0.7 deg direction bin and its
                                     # neighbours, a metre and more across at 50 m)


@dataclass(frozen=True)
class SparseRefitConfig:
    """Headings and refits of sparsely seen vehicles (``background.sparse``)."""

    align: bool = True               # sparse vehicles take the headings of well-seen ones
    refit_max_deg: float = 0.0       # > 0: ... refitted at that heading when this close (mod 90;
                                     # off by default: a road direction snapped to without a
                                     # neighbour on its axis is as often wrong as right)
    refit_radius: float = 35.0       # > 0: a sparse vehicle box with a well-seen vehicle this
                                     # close (a queue, a parking row) is refitted at its axis
    refit_points: int = 80           # ... "sparse": fewer points than this (= not well seen)
    refit_max_width: float = 1.2     # ... and, if not a map (parked) cluster, a visible
                                     # footprint narrower than this on one axis
    refit_same_kind: bool = True     # ... a parked box's row neighbour is parked, a moving one's moving
    refit_lateral: float = 3.0       # > 0: ... and within this of that vehicle's axis line


@dataclass(frozen=True)
class FragmentConfig:
    """Fragments joining a sparse vehicle box (``background.fragments``)."""

    merge_reach: bool = True         # fragments join a sparse vehicle box anywhere it could lie
    merge_reach_points: int = 40     # ... when it has fewer points than this


@dataclass(frozen=True)
class RingLinkConfig:
    """Linking scan-ring pieces along the sensor's rays (``background.ring_link``)."""

    enabled: bool = True             # pieces that are no object on their own (too few points,
                                     # no class shape) join along the sensor's ray when within
                                     # the gap between scan rings expected at their range
    spacing_deg: float = 1.33        # ... the sensor's vertical beam spacing (HDL-32E: 41.3/31)
    factor: float = 2.5              # ... radial gap allowed: this x range x spacing (a body
                                     # panel inclined to the ray spreads the rings along it)
    lateral: float = 0.6             # ... and at most this far apart across the ray
    sparse: bool = True              # ... a piece also links to a sparse object (fewer than
                                     # fragments.merge_reach_points points) that is one on its
                                     # own: a far car's windscreen ring and its bumper ring


@dataclass(frozen=True)
class StaticVehicleConfig:
    """Vehicles among the map's own points: parked cars (``background.static``)."""

    enabled: bool = True             # also report vehicle-shaped clusters of static points
    score_scale: float = 0.6
    min_visible: float = 1.3         # shortest visible extent of a static (map) vehicle cluster
    min_step: float = 0.0            # > 0: ... and the body of a vehicle along its length
    max_roof_share: float = 0.85     # (boxfit.cabin_profile): an end at least this far
                                     # below the top, the top over at most this share of the
                                     # length. The values come from how vehicles are built, not
                                     # from a scene: a car's bonnet and boot lie 0.4-0.6 m below
                                     # its roof, whose cabin covers 50-60 % of its length; a van's
                                     # bonnet and a truck's cab lie lower than their bodies; a
                                     # skip, kiosk, container or shelter has a flat top end to end.
                                     # Off by default (0: extents alone): it removes flat-topped
                                     # furniture, but parked cars seen from straight above or
                                     # end-on show no profile and are lost with it
    profile_length: float = 0.0      # ... the profile judged only on clusters seen over at
                                     # least this length (m); shorter ones (end-on, half hidden)
                                     # are kept
    max_free: float = 0.2            # > 0: ... and a body the scan did not see through: at
                                     # most this share of the completed box's interior seen free
                                     # (ground hit inside it, rays passing through it at 35 % and
                                     # 60 % of its height; FreeSpace.fraction). A vehicle's body is
                                     # opaque and the ground under it lies in its own shadow, so
                                     # only fit error and the ground under a high chassis (a
                                     # truck's, 0.17 at most on the tuning seeds) are seen there;
                                     # a bus shelter, a rack of bicycles, a bush or planter that
                                     # the class prior completes beyond its real size is seen
                                     # through (0.2-1). A share of the box, not a distance, so it
                                     # holds for any sensor and range (0: off)
    seen_max_free: float = 0.3       # > 0: with subtraction off (a vehicle in a roadside map),
                                     # a vehicle box of static structure — at least map_share of
                                     # its points are map points, or it lies beyond the map's
                                     # view, where nothing tells a parked from a moving object —
                                     # must hide as much: at most this share seen free. Higher
                                     # than max_free because a sensor on a car roof sees under a
                                     # vehicle's chassis between its wheels (a parked car's
                                     # footprint: 0.24 at the 95th percentile on the tuning
                                     # seeds, furniture 0.34 at the median) (0: off)
    roof_gap: float = 0.5            # > 0: a vehicle has open space over its roof: a static box
                                     # with scan points over its footprint within this height
                                     # above its top is the lower part of something taller (a
                                     # wall under a podium or canopy, a facade set back above
                                     # the ground floor). Cars stand with more than this clear
                                     # above them under trees and in car ports; a structure
                                     # continues straight on (0: off)
    classifier: str = "builtin"      # the vehicle-evidence classifier that judges every box
                                     # of static structure that passed the rules above
                                     # (v2imap.detect.vehicle_evidence): "builtin" (the shipped
                                     # ONNX model), a path to an .onnx model with its sidecar
                                     # YAML, or "none"
    min_probability: float = 0.5     # ... a box it gives a lower probability of being a vehicle
                                     # is background; a kept box's score is multiplied by it.
                                     # 0.5: more likely a vehicle than not (a probability, not a
                                     # value fitted to a scene)
    map_share: float = 0.3           # ... "static structure": this share of map points; a moving
                                     # vehicle's points are not in the map (0.21 at the 95th
                                     # percentile on the tuning seeds: the lowest points of a
                                     # car within a voxel of the road)


@dataclass(frozen=True)
class BackgroundConfig:
    """Every knob of the background detector (metres unless named otherwise): the
    sensor-centred range crop, the kernels and the output frame of the whole run, then one
    section per pipeline step: map subtraction, ground, clustering, box fitting and
    completion, free space, sparse refits, fragment merging, ring linking, static (map)
    vehicles.
    """

    min_range: float = 2.0           # sensor-centred range crop
    max_range: float = 80.0
    use_kernels: bool = True         # numba kernels (False: the numpy twins)
    output_frame: Literal["sensor", "map", "level"] = "sensor"  # "level": the ground-aligned map frame
    subtraction: SubtractionConfig = field(default_factory=SubtractionConfig)
    ground: GroundModelConfig = field(default_factory=GroundModelConfig)
    clustering: ClusteringConfig = field(default_factory=ClusteringConfig)
    box_fit: BoxFitConfig = field(default_factory=BoxFitConfig)
    free_space: FreeSpaceConfig = field(default_factory=FreeSpaceConfig)
    sparse: SparseRefitConfig = field(default_factory=SparseRefitConfig)
    fragments: FragmentConfig = field(default_factory=FragmentConfig)
    ring_link: RingLinkConfig = field(default_factory=RingLinkConfig)
    static: StaticVehicleConfig = field(default_factory=StaticVehicleConfig)

    def __post_init__(self) -> None:
        from v2imap.core.errors import ConfigError

        if self.output_frame not in ("sensor", "map", "level"):
            raise ConfigError("background.output_frame must be sensor, map or level, "
                              f"got {self.output_frame!r}", field="background.output_frame")
        if not 0 <= self.min_range < self.max_range:
            raise ConfigError(f"background.min_range ({self.min_range:g}) must be >= 0 and below "
                              f"background.max_range ({self.max_range:g})", field="background.min_range")


#: the defaults (a frozen instance, shared as the default argument of the detector's functions)
DEFAULT_CONFIG = BackgroundConfig()
