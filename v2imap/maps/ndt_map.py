"""The NDT target model: voxel Gaussians of a cloud at several resolutions, on overlapping grids.

:class:`NdtMap` keeps running sums (count, sum, outer products) per voxel for each built
resolution, so points can be added incrementally (only touched voxels are recomputed) and
coarser resolutions that are integer multiples of a built one are derived exactly from its
sums. With ``overlapping_grids`` > 1 the map keeps the same sums on grids offset by half a
voxel (``GRID_OFFSETS``), which :func:`v2imap.maps.ndt.ndt_align` scores together at its final
level. The per-voxel Gaussians themselves are :class:`v2imap.maps.voxel_gaussians.VoxelLevel`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

from v2imap.core.errors import FormatError, InputError, RegistrationError, UsageError
from v2imap.maps.voxel_gaussians import COVARIANCE_MODELS, VoxelLevel

if TYPE_CHECKING:
    from v2imap.maps.ndt import NdtConfig

__all__ = ["NdtMap", "DEFAULT_GRID_ORIGIN", "GRID_OFFSETS"]

# Where voxel (0, 0, 0) starts, in metres. Not PCL's (0, 0, 0): man-made and simulated scenes
# put whole planes on round coordinates (a road at z = 0), and a plane lying on a voxel face
# turns the DIRECT7 score into a ridge that Newton cannot cross (NdtMap docstring).
DEFAULT_GRID_ORIGIN = (0.3183, 0.2718, 0.1414)
# overlapping grids (v2imap.maps.ndt docstring): each grid's offset, in units of the finest resolution
GRID_OFFSETS: dict[int, tuple[tuple[float, float, float], ...]] = {
    1: ((0.0, 0.0, 0.0),),
    2: ((0.0, 0.0, 0.0), (0.5, 0.5, 0.5)),
    4: ((0.0, 0.0, 0.0), (0.5, 0.5, 0.0), (0.5, 0.0, 0.5), (0.0, 0.5, 0.5)),
    8: tuple((a, b, c) for a in (0.0, 0.5) for b in (0.0, 0.5) for c in (0.0, 0.5)),
}


def _check_grids(k: int) -> None:
    if k not in GRID_OFFSETS:
        raise UsageError(f"overlapping_grids must be one of {', '.join(map(str, GRID_OFFSETS))}, "
                         f"got {k}", field="overlapping_grids")


def _check_points(points_xyz: np.ndarray, what: str) -> np.ndarray:
    pts = np.asarray(points_xyz, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise InputError(f"{what} must be an (N, 3) array of x y z, got shape {pts.shape}")
    # one flat pass decides (a per-row reduction over axis 1 costs ten times more); the rows
    # are counted only for the error message
    if not np.isfinite(pts).all():
        bad = ~np.all(np.isfinite(pts), axis=1)
        raise InputError(f"{what} has {int(bad.sum())} points with NaN or infinite coordinates; "
                         f"drop them first (points[np.isfinite(points).all(1)])")
    return np.ascontiguousarray(pts)


def _same(a: float, b: float) -> bool:
    return abs(a - b) <= 1e-9 * max(abs(a), abs(b))


# every array of a voxel level in a map's state: the running sums, the Gaussians derived from
# them and the hash table, so that a restored level is the same bits (re-deriving the Gaussians
# or the coarse levels from the sums would add them in another order, and a last-bit
# difference changes where NDT's step criterion stops)
_LEVEL_ARRAYS = ("ijk", "count", "sum", "sxx", "means", "icov", "valid", "table_keys", "table_vals")


class NdtMap:
    """Voxel Gaussians of a target cloud at one or more resolutions.

    The grid starts at ``grid_origin`` (default ``DEFAULT_GRID_ORIGIN``, a few decimetres off
    zero): with a grid anchored at 0 (PCL), a plane on round coordinates (a road at z = 0)
    lies on voxel faces; a point just below a face sees other DIRECT7 neighbours than one
    just above, so the score has a ridge there that Newton's method cannot cross. Pass
    ``grid_origin=(0, 0, 0)`` for PCL's grid.

    Parameters
    ----------
    resolutions
        Voxel edge(s) to build from points, metres; coarser integer multiples are derived
        on use (:meth:`level`).
    min_points_per_voxel, eigenvalue_ratio, covariance_model, line_ratio
        The map's own Gaussian model (see :mod:`v2imap.maps.voxel_gaussians`).
    grid_origin
        Where voxel (0, 0, 0) starts, metres, target frame.
    viewpoint
        For a map of one scan: its sensor origin, target frame; None for a map of many scans.
    overlapping_grids
        1, 2, 4 or 8 grids offset by fractions of the finest resolution (``GRID_OFFSETS``).
    """

    def __init__(self, resolutions: Sequence[float] | float, *, min_points_per_voxel: int = 6,
                 eigenvalue_ratio: float = 0.01,
                 grid_origin: Sequence[float] = DEFAULT_GRID_ORIGIN,
                 covariance_model: str = "pcl", line_ratio: float = 0.0,
                 viewpoint: Sequence[float] | None = None, overlapping_grids: int = 2) -> None:
        res = [float(resolutions)] if np.isscalar(resolutions) else [float(r) for r in resolutions]
        if not res or any(not (r > 0 and math.isfinite(r)) for r in res):
            raise UsageError(f"NDT map resolutions must be positive numbers of metres, got {resolutions}")
        if min_points_per_voxel < 3:
            raise UsageError(f"min_points_per_voxel must be at least 3 (a covariance needs them), "
                             f"got {min_points_per_voxel}")
        if not 0.0 < eigenvalue_ratio <= 1.0:
            raise UsageError(f"eigenvalue_ratio must be in (0, 1], got {eigenvalue_ratio}")
        if covariance_model not in COVARIANCE_MODELS:
            raise UsageError(f"covariance_model must be one of {', '.join(COVARIANCE_MODELS)}, "
                             f"got {covariance_model!r}")
        if not 0.0 <= line_ratio < 1.0:
            raise UsageError(f"line_ratio must be in [0, 1), got {line_ratio}")
        _check_grids(overlapping_grids)
        self.covariance_model = covariance_model
        self.min_points_per_voxel = int(min_points_per_voxel)
        self.eigenvalue_ratio = float(eigenvalue_ratio)
        self.line_ratio = float(line_ratio)
        self.edge_on_deg = 0.0  # the map's own: off (NdtConfig.edge_on_deg turns it on)
        self.line_support = 0  # the map's own: off (NdtConfig.line_support turns it on)
        self.viewpoint = None if viewpoint is None else np.asarray(viewpoint, float).reshape(3)
        if self.viewpoint is not None and not np.all(np.isfinite(self.viewpoint)):
            raise UsageError(f"viewpoint must be three finite numbers, got {viewpoint}")
        self.grid_origin = np.asarray(grid_origin, dtype=np.float64).reshape(3)
        if not np.all(np.isfinite(self.grid_origin)):
            raise UsageError(f"grid_origin must be three finite numbers, got {grid_origin}")
        self._built = sorted(set(res))
        # (resolution, min points, eigenvalue ratio, line ratio, edge-on angle, line support)
        # -> level; the built ones plus derived ones
        self._levels: dict[tuple[float, int, float, float, float, int], VoxelLevel] = {
            self._key(r): VoxelLevel(r, min_points_per_voxel=self.min_points_per_voxel,
                                     eigenvalue_ratio=self.eigenvalue_ratio, origin=self.grid_origin,
                                     covariance_model=self.covariance_model,
                                     line_ratio=self.line_ratio, viewpoint=self.viewpoint,
                                     edge_on_deg=self.edge_on_deg, line_support=self.line_support)
            for r in self._built}
        # the same map on the other overlapping grids (GRID_OFFSETS), offset by fractions of
        # the finest built resolution; they take every point this map takes
        self.overlapping_grids = int(overlapping_grids)
        self.shifted: list[NdtMap] = [
            NdtMap(self._built, min_points_per_voxel=min_points_per_voxel,
                   eigenvalue_ratio=eigenvalue_ratio,
                   grid_origin=self.grid_origin + np.asarray(off) * self._built[0],
                   covariance_model=covariance_model, line_ratio=line_ratio, viewpoint=viewpoint,
                   overlapping_grids=1)
            for off in GRID_OFFSETS[self.overlapping_grids][1:]]

    def _key(self, r: float) -> tuple[float, int, float, float, float, int]:
        """The cache key of a built level (the map's own regularisation)."""
        return (r, self.min_points_per_voxel, self.eigenvalue_ratio, self.line_ratio,
                self.edge_on_deg, self.line_support)

    @classmethod
    def build(cls, points_xyz: np.ndarray, resolutions: Sequence[float] | float, *,
              min_points_per_voxel: int = 6, eigenvalue_ratio: float = 0.01,
              grid_origin: Sequence[float] = DEFAULT_GRID_ORIGIN,
              covariance_model: str = "pcl", line_ratio: float = 0.0,
              viewpoint: Sequence[float] | None = None, overlapping_grids: int = 2) -> NdtMap:
        """Voxel Gaussians of ``points_xyz`` (N,3, target frame) at ``resolutions`` (m).

        ``grid_origin`` (m) is where voxel (0, 0, 0) starts; ``(0, 0, 0)`` is PCL's grid.
        ``covariance_model``: ``"pcl"`` (unbiased, PCL 1.13) or ``"ndt_omp"`` (koide3/ndt_omp's
        ``(n-1)/n²`` normaliser and dropped negative-eigenvalue voxels). ``line_ratio``: the
        map's own line-voxel rule (0 = off); :func:`ndt_align` applies
        ``NdtConfig.line_ratio`` (0.1) over it, deriving those Gaussians from the same sums.
        ``viewpoint``: for a target that is *one scan*, its sensor origin in the target frame
        (``(0, 0, 0)`` for a scan in its own sensor frame); enables
        ``NdtConfig.edge_on_deg``. Leave it None for maps of many scans.
        ``overlapping_grids``: 1, 2, 4 or 8 grids (``GRID_OFFSETS``), for
        ``NdtConfig.overlapping_grids``; each costs one more build of the finest levels."""
        m = cls(resolutions, min_points_per_voxel=min_points_per_voxel,
                eigenvalue_ratio=eigenvalue_ratio, grid_origin=grid_origin,
                covariance_model=covariance_model, line_ratio=line_ratio, viewpoint=viewpoint,
                overlapping_grids=overlapping_grids)
        m.add_points(points_xyz)
        return m

    @classmethod
    def build_ndt_omp_compatible(cls, points_xyz: np.ndarray,
                                 resolutions: Sequence[float] | float = 1.0) -> NdtMap:
        """The target model of koide3/ndt_omp: PCL's grid
        anchored at 0, 6 points per voxel, eigenvalue ratio 0.01, ndt_omp's covariance; align
        with :meth:`NdtConfig.ndt_omp_compatible`."""
        return cls.build(points_xyz, resolutions, grid_origin=(0.0, 0.0, 0.0),
                         covariance_model="ndt_omp", overlapping_grids=1)

    def add_points(self, points_xyz: np.ndarray) -> None:
        """Add points (target frame) to every level; only the touched voxels are recomputed."""
        pts = _check_points(points_xyz, "map points")
        if len(pts) == 0:
            return
        # levels of one resolution share the grid (the map's origin): their voxels and sums
        # of these points are the same, taken once
        sums: dict[tuple[float, bytes], tuple] = {}
        for level in self._levels.values():
            grid = (level.resolution, level.origin.tobytes())
            if grid not in sums:
                sums[grid] = level.point_sums(pts)
            level.add_sums(sums[grid])
        for m in self.shifted:
            m.add_points(pts)

    def state(self) -> dict[str, np.ndarray]:
        """The whole map as plain arrays (no objects: an ``.npz`` of them loads with
        ``allow_pickle=False``), which :meth:`from_state` turns back into the same map, bit
        for bit: every level, built and derived, on every grid.

        Returns
        -------
        dict[str, numpy.ndarray]
            ``resolutions`` (R,) float64, m: the built resolutions; ``grid_origin`` (3,)
            float64, m, target frame; ``viewpoint`` (3,) or (0,) float64 (none), target
            frame; ``settings`` (6,) float64: min points per voxel, eigenvalue ratio, line
            ratio, edge-on angle (deg), line support, overlapping grids;
            ``covariance_model`` () str; ``levels`` (L, 6) float64: each level's resolution
            and regularisation, and per level ``k`` its arrays ``level{k}_ijk`` (V, 3)
            int64, ``level{k}_count`` (V,) int64, ``level{k}_sum`` (V, 3),
            ``level{k}_sxx`` (V, 6), ``level{k}_means`` (V, 3), ``level{k}_icov`` (V, 6),
            ``level{k}_valid`` (V,) uint8, ``level{k}_table_keys`` and
            ``level{k}_table_vals`` (the hash table); the other grids' levels under
            ``grid{g}_`` (g = 1 ... overlapping grids - 1). Copies, not views.
        """
        out: dict[str, np.ndarray] = {
            "resolutions": np.array(self._built, dtype=np.float64),
            "grid_origin": self.grid_origin.copy(),
            "viewpoint": (np.zeros(0) if self.viewpoint is None else self.viewpoint.copy()),
            "settings": np.array([self.min_points_per_voxel, self.eigenvalue_ratio,
                                  self.line_ratio, self.edge_on_deg, self.line_support,
                                  self.overlapping_grids], dtype=np.float64),
            "covariance_model": np.array(self.covariance_model),
        }
        out.update(self._levels_state())
        for g, m in enumerate(self.shifted, 1):
            out.update({f"grid{g}_{k}": v for k, v in m._levels_state().items()})
        return out

    def _levels_state(self) -> dict[str, np.ndarray]:
        out = {"levels": np.array([list(key) for key in self._levels], dtype=np.float64).reshape(-1, 6)}
        for k, lvl in enumerate(self._levels.values()):
            n = lvl.n_voxels
            for name in _LEVEL_ARRAYS:
                a = getattr(lvl, name)
                out[f"level{k}_{name}"] = np.array(a if name.startswith("table") else a[:n])
        return out

    @classmethod
    def from_state(cls, state: dict[str, np.ndarray]) -> NdtMap:
        """The map :meth:`state` captured (its neighbour lists are rebuilt on use, or by
        :meth:`prepare`).

        Parameters
        ----------
        state
            What :meth:`state` returned (for example read back from an ``.npz``).

        Returns
        -------
        NdtMap
            The same map, bit for bit.

        Raises
        ------
        FormatError
            ``state`` lacks one of the arrays :meth:`state` gives.
        """
        try:
            mp, er, lr, ed, ls, grids = np.asarray(state["settings"], dtype=np.float64).tolist()
            viewpoint = np.asarray(state["viewpoint"], dtype=np.float64)
            m = cls([float(r) for r in np.asarray(state["resolutions"])],
                    min_points_per_voxel=int(mp), eigenvalue_ratio=er,
                    grid_origin=np.asarray(state["grid_origin"], dtype=np.float64),
                    covariance_model=str(state["covariance_model"]), line_ratio=lr,
                    viewpoint=viewpoint if viewpoint.size else None,
                    overlapping_grids=int(grids))
            for g, sub in enumerate([m, *m.shifted]):
                sub.edge_on_deg, sub.line_support = float(ed), int(ls)
                sub._restore_levels(state, f"grid{g}_" if g else "")
        except (KeyError, ValueError) as exc:
            raise FormatError(f"not the state of an NDT map ({exc})") from None
        return m

    def _restore_levels(self, state: dict[str, np.ndarray], prefix: str) -> None:
        self._levels = {}
        for k, (r, mp, er, lr, ed, ls) in enumerate(np.asarray(state[f"{prefix}levels"]).tolist()):
            lvl = VoxelLevel(r, min_points_per_voxel=int(mp), eigenvalue_ratio=er,
                             origin=self.grid_origin, covariance_model=self.covariance_model,
                             line_ratio=lr, viewpoint=self.viewpoint, edge_on_deg=ed,
                             line_support=int(ls))
            for name in _LEVEL_ARRAYS:
                setattr(lvl, name, np.array(state[f"{prefix}level{k}_{name}"]))
            lvl.n_voxels = len(lvl.ijk)
            self._levels[(float(r), int(mp), float(er), float(lr), float(ed), int(ls))] = lvl

    @property
    def num_points(self) -> int:
        """Points added so far (from the voxel counts, so restored sums count too)."""
        lvl = self._levels[self._key(self._built[0])]
        return int(lvl.count[: lvl.n_voxels].sum())

    @property
    def resolutions(self) -> tuple[float, ...]:
        """Resolutions built from points (derived coarser ones are not listed)."""
        return tuple(self._built)

    @property
    def num_voxels(self) -> int:
        """Voxels with a Gaussian at the finest built resolution."""
        return self._levels[self._key(self._built[0])].num_gaussians

    def num_voxels_at(self, resolution: float) -> int:
        return self.level(resolution).num_gaussians

    def level(self, resolution: float, min_points_per_voxel: int | None = None,
              eigenvalue_ratio: float | None = None, line_ratio: float | None = None,
              edge_on_deg: float | None = None, line_support: int | None = None) -> VoxelLevel:
        """The voxel level at ``resolution`` (derived from a finer built level if needed);
        ``None`` regularisation settings are the map's. ``edge_on_deg`` has no effect on a
        map without a viewpoint, ``line_support`` none without the line rule."""
        mp = self.min_points_per_voxel if min_points_per_voxel is None else int(min_points_per_voxel)
        er = self.eigenvalue_ratio if eigenvalue_ratio is None else float(eigenvalue_ratio)
        lr_ = self.line_ratio if line_ratio is None else float(line_ratio)
        ed = self.edge_on_deg if edge_on_deg is None or self.viewpoint is None else float(edge_on_deg)
        ls = self.line_support if line_support is None or lr_ == 0 else int(line_support)
        r = float(resolution)
        for (lr, lmp, ler, llr, led, lls), lvl in self._levels.items():
            if _same(lr, r) and lmp == mp and ler == er and llr == lr_ and led == ed and lls == ls:
                return lvl
        if mp < 3:
            raise UsageError(f"min_points_per_voxel must be at least 3, got {mp}")
        # derive from the coarsest built level that divides r into an integer factor
        for b in sorted(self._built, reverse=True):
            f = r / b
            if f >= 1 - 1e-9 and abs(f - round(f)) < 1e-6:
                src = self._levels[self._key(b)]
                lvl = src.coarsened(int(round(f)), min_points_per_voxel=mp, eigenvalue_ratio=er,
                                    line_ratio=lr_, edge_on_deg=ed, line_support=ls)
                self._levels[(r, mp, er, lr_, ed, ls)] = lvl
                return lvl
        raise RegistrationError(
            f"the NDT map has resolutions {', '.join(f'{b:g}' for b in self._built)} m and "
            f"{r:g} m is not an integer multiple of any; build the map at {r:g} m or a divisor of it")

    def level_for(self, resolution: float, options: NdtConfig) -> VoxelLevel:
        """The level at ``resolution`` with ``options``' regularisation settings."""
        return self.level(resolution, options.min_points_per_voxel, options.eigenvalue_ratio,
                          options.line_ratio, options.edge_on_deg, options.line_support)

    def prepare(self, options: NdtConfig) -> None:
        """Derive every level ``options`` will use, with the score kernels' arrays of its
        grids (neighbour lists, gathered Gaussians), now, so later alignments do not pay for
        it (after ``add_points`` they are updated on use, around the changed voxels only)."""
        from v2imap.maps._target_lists import grid_lists_arrays

        levels = options.levels()
        for r in levels[:-1]:
            lvl = self.level_for(r, options)
            if lvl.num_gaussians:
                grid_lists_arrays([lvl], options.neighbor_search)
        # the final level with its other overlapping grids, as ndt_align scores them
        shifted = [lvl for lvl in (m.level_for(levels[-1], options)
                                   for m in self.shifted[: options.overlapping_grids - 1])
                   if lvl.num_gaussians]
        grid_lists_arrays([self.level_for(levels[-1], options), *shifted], options.neighbor_search)
