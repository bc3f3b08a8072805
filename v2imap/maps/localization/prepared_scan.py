"""A scan made ready for the localizer: range crop, deskew (when per-point times and a
velocity are known), downsampling, and — on first use by the pose search — its ground and
bird's-eye structure points."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from v2imap.core.geometry import make_T
from v2imap.core.pointcloud import voxel_centroids
from v2imap.maps import voxel_filter
from v2imap.maps.localization._kernels import crop_deskew
from v2imap.maps.localization.config import LocalizeConfig
from v2imap.maps.localization.ground import scan_level
from v2imap.maps.range_crop import RangeCrop, range_crop

__all__ = ["PreparedScan", "prepare_scan", "scan_crop"]


@dataclass
class PreparedScan:
    """A scan ready for NDT (``points_xyz``) and, computed on first use by the pose search,
    its ground (``T_level_lidar``: roll, pitch and height over the scan's own ground plane) and
    bird's-eye structure points (``bev_xy``)."""

    points_xyz: np.ndarray          # (N,3) downsampled, cropped, lidar frame (for NDT)
    n_raw: int
    cropped_xyz: np.ndarray         # (M,3) deskewed, cropped, full density
    config: LocalizeConfig
    seed: int = 0
    _search: tuple[np.ndarray, np.ndarray, bool, np.ndarray] | None = None

    def _ensure(self) -> tuple[np.ndarray, np.ndarray, bool, np.ndarray]:
        if self._search is None:
            self._search = _search_features(self.points_xyz, self.cropped_xyz, self.config,
                                            np.random.default_rng(self.seed))
        return self._search

    @property
    def bev_xy(self) -> np.ndarray:
        """Bird's-eye structure points (K,2) in the scan's level frame."""
        return self._ensure()[0]

    @property
    def T_level_lidar(self) -> np.ndarray:
        """The lidar frame in the scan's level frame (4,4): roll, pitch and height."""
        return self._ensure()[1]

    @property
    def ground_found(self) -> bool:
        return self._ensure()[2]

    @property
    def nonground_xyz(self) -> np.ndarray:
        """Downsampled points more than 0.3 m above the scan's ground (lidar frame)."""
        return self._ensure()[3]


def scan_crop(points_xyz: np.ndarray, config: LocalizeConfig) -> RangeCrop:
    """The range crop of a scan ((N, 3) lidar frame) with ``config.scan``'s ranges."""
    o = config.scan
    return range_crop(points_xyz, o.min_range, o.max_range, o.min_range_ratio)


def prepare_scan(points_xyz: np.ndarray, config: LocalizeConfig,
                 rng: np.random.Generator | None = None, *,
                 time_offset_ns: np.ndarray | None = None,
                 velocity: np.ndarray | None = None) -> PreparedScan:
    """Crop, deskew and downsample a scan.

    Parameters
    ----------
    points_xyz
        (N,3) scan points, lidar frame.
    config
        The localizer's config (``scan`` and ``search`` are used).
    rng
        Draws the seed of the scan's later ground fit and subsampling.
    time_offset_ns
        (N,) int per-point time after the sweep start, or None.
    velocity
        (6,) body twist per second (v, ω) to deskew with, or None (no deskew).
    """
    o = config.scan
    rng = rng or np.random.default_rng(config.seed)
    pts = np.asarray(points_xyz, float).reshape(-1, 3)
    n_raw = len(pts)
    keep = scan_crop(pts, config).keep
    if o.deskew and time_offset_ns is not None and velocity is not None:
        pts = crop_deskew(pts, keep, time_offset_ns, velocity)   # one pass over the sweep
    else:
        pts = pts[keep]
    ds = voxel_filter.voxel_centroids(pts, o.voxel) if len(pts) else pts
    return PreparedScan(ds, n_raw, pts, config, int(rng.integers(0, 2**31)))


def _search_features(ds: np.ndarray, pts: np.ndarray, config: LocalizeConfig,
                     rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, bool, np.ndarray]:
    """The scan's level frame, its bird's-eye structure points in it and its non-ground
    points (``ds``: downsampled, ``pts``: full density; lidar frame)."""
    o = config.search
    R_lidar_level, height, found = scan_level(ds, rng)
    T_level_lidar = make_T(R_lidar_level.T, [0.0, 0.0, height])
    lvl = pts @ R_lidar_level + np.array([0.0, 0.0, height]) if len(pts) else pts
    if len(lvl):
        sel = (lvl[:, 2] > o.band_m[0]) & (lvl[:, 2] < o.band_m[1]) & \
              (np.linalg.norm(lvl[:, :2], axis=1) < o.bev_max_range)
        bev = voxel_centroids(lvl[sel, :2], 0.5)[0] if sel.any() else np.zeros((0, 2))
    else:
        bev = np.zeros((0, 2))
    if len(bev) > o.bev_points:
        bev = bev[np.sort(rng.choice(len(bev), o.bev_points, replace=False))]
    h = ds @ R_lidar_level[:, 2] + height if len(ds) else np.zeros(0)
    nonground = ds[h > 0.3] if np.count_nonzero(h > 0.3) >= 50 else ds
    return bev, T_level_lidar, found, nonground
