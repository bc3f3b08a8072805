"""Voxel Gaussians of one NDT resolution: running sums per voxel, a hash table for lookup, and
the regularised Gaussians (mean, inverse covariance) the score kernels read.

Each voxel keeps ``n``, ``Σ(x - o)`` and ``Σ(x - o)(x - o)^T`` with ``o`` the voxel's corner,
so points can be added at any time (the map builder adds scans) and only the touched voxels'
Gaussians are recomputed, when the level is next used; sums relative to the corner keep
far-from-origin maps exact.
Coarser levels whose edge is an integer multiple of a finer one are derived from the finer
sums exactly (``VoxelLevel.coarsened``), which is how one map serves coarse-to-fine NDT.

Voxel ``(i, j, k)`` covers ``origin + [i, i+1) r × ...``. PCL anchors the grid at the origin;
:class:`~v2imap.maps.ndt.NdtMap` offsets it by a few tens of centimetres by default, because a
DIRECT7 score is discontinuous across voxel faces and man-made scenes put whole planes (a road
at z = 0, walls at round coordinates) exactly on them when the grid is anchored at 0.

Gaussian model (PCL's ``VoxelGridCovariance``):
unbiased covariance ``(Σxx^T - n μμ^T)/(n-1)``; voxels with fewer than
``min_points_per_voxel`` points have none; eigenvalues below ``eigenvalue_ratio · λ_max`` are
raised to it. One deliberate difference: PCL drops a voxel whose smallest eigenvalue is
slightly negative from round-off (an exactly planar patch); we clamp it like any other small
eigenvalue, so noise-free planes keep their Gaussians.
``covariance_model="ndt_omp"`` instead reproduces koide3/ndt_omp: the ML covariance times
(n-1)/n and negative-eigenvalue voxels dropped.

The Gaussians are derived by numba kernels (``backend="numba"``, :mod:`v2imap.maps._gaussian_kernels`:
one pass per batch of voxels with a Jacobi eigen-decomposition of each 3×3 covariance) or by
the numpy twin (``backend="numpy"``: ``np.linalg.eigh``, LAPACK) that the tests compare them
against; the two agree to round-off, not to the last bit.

Line voxels (``line_ratio`` > 0): a voxel whose middle eigenvalue is below ``line_ratio`` times
the largest has no Gaussian. Its points lie along a line (in a scan: one or two scan lines
grazing the voxel, typical of the ground and of far walls); PCL's clamp then turns it into a
thin tube a few centimetres wide, a model of the *scan pattern*, not of the surface (which
extends between the lines), and another sensor's points pull towards the target's scan lines.
The clamp was designed for one degenerate direction (a plane), not two. Tested on the
eigenvalues before the clamp; 0 (off) unless asked for (``NdtConfig.line_ratio`` asks).

Line support (``line_support`` > 0 voxels, with the line rule on): a line voxel's surface is
measured where it is sampled, in the (2·support+1)³ block of voxels around it (all their points
together). When that block is planar (``PLANAR_RATIO``, and not itself a line) and the voxel's
line lies in its plane (within ``LINE_IN_PLANE_DEG``), the voxel gets a *surface* Gaussian
instead of none: its own mean, the block's normal with the voxel's own spread along it (clamped
as usual), the line's spread along the line, and across the line, in the plane, as little
information as the clamp allows (``eigenvalue_ratio`` of the along-line one): the line says
where the surface is along the normal, not where on the plane, so another scan's lines
elsewhere on the same plane are not pulled onto this one. That is the model NDT means (the
distribution of the surface in the voxel), not of the scan lines. Without it the ground of a
16-beam scan, a few rings metres apart, has almost no Gaussians, and another sensor's points
are held in height only by walls; with the line's spread across it too (a round patch), far
walls pull the other scan's rings onto this scan's heights, which at 30 m is a pitch
(docs/benchmarks.md compares the three).

Edge-on voxels (``viewpoint`` given and ``edge_on_deg`` > 0): for a level built from one scan
taken at ``viewpoint``, a planar voxel (smallest eigenvalue below ``PLANAR_RATIO`` of the
middle one) whose plane contains the line of sight from the viewpoint within ``edge_on_deg``
has no Gaussian. A real surface seen that edge-on returns (almost) nothing; such a "plane"
is the scan cone of one beam: one scan line whose points spread along their rays (range
noise, and small height changes of grazed ground, which move a hit far along its ray). Its
normal is the cone's, tilted from the surface's by the beam's elevation, and other scans'
points are pulled onto the cone. Such cones contain the line of sight within a fraction of a
degree, while real surfaces lie many degrees from it, so a small ``edge_on_deg`` separates them.
"""

from __future__ import annotations

import numpy as np

from v2imap.maps import _kernels as K

__all__ = ["BACKENDS", "COVARIANCE_MODELS", "LINE_IN_PLANE_DEG", "PLANAR_RATIO", "VoxelLevel",
           "pack_ijk_limit"]

pack_ijk_limit = 1 << 20
# a voxel counts as planar (its normal is defined) when λ0 < PLANAR_RATIO · λ1
PLANAR_RATIO = 0.1
# a line voxel takes its support block's plane only if its line lies within this of the plane
LINE_IN_PLANE_DEG = 10.0
_SXX_PAIRS = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))
# derivations a level's change log keeps (a user further behind rebuilds in full)
_LOG_ENTRIES = 32


def _unique_rows(ijk: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``np.unique(ijk, axis=0, return_inverse=True)`` for voxel indices within
    ``±pack_ijk_limit``: the same rows in the same (lexicographic) order and the same inverse,
    through one int64 key per row (21 bits per axis), whose 1-D sort is far cheaper than a sort
    over rows."""
    lim = pack_ijk_limit
    key = ((ijk[:, 0] + lim) << 42) | ((ijk[:, 1] + lim) << 21) | (ijk[:, 2] + lim)
    uk, inv = np.unique(key, return_inverse=True)
    return _unpack_rows(uk), inv.reshape(-1)


def _unpack_rows(uk: np.ndarray) -> np.ndarray:
    """The voxel indices (M, 3) of packed keys (``_unique_rows``, ``_kernels._pack``)."""
    lim = pack_ijk_limit
    mask = 2 * lim - 1
    return np.stack([(uk >> 42) - lim, ((uk >> 21) & mask) - lim, (uk & mask) - lim], axis=1)

def _moved_sums(n: np.ndarray, s: np.ndarray, q: np.ndarray, d: np.ndarray):
    """Per-voxel sums ``Σ(x - o)`` and ``Σ(x - o)(x - o)^T`` (6 columns) re-taken relative to
    the corner ``o - d`` (``d``: each voxel's corner relative to the coarser voxel's or the
    block's), so that sums of several voxels can be added."""
    s2 = s + n[:, None] * d
    q2 = np.stack([q[:, c] + s[:, a] * d[:, b] + d[:, a] * s[:, b] + n * d[:, a] * d[:, b]
                   for c, (a, b) in enumerate(_SXX_PAIRS)], axis=1)
    return s2, q2


def _summed(group: np.ndarray, m: int, n: np.ndarray, s: np.ndarray, q: np.ndarray):
    """The sums of rows with the same ``group`` index (0..m-1)."""
    return (np.bincount(group, n, m), np.stack([np.bincount(group, s[:, a], m) for a in range(3)], axis=1),
            np.stack([np.bincount(group, q[:, c], m) for c in range(6)], axis=1))


def _covariances(n: np.ndarray, s: np.ndarray, q: np.ndarray, norm: np.ndarray):
    """Means (relative to the sums' corner) and covariances ``(Σxx^T - n μμ^T) / norm``."""
    mu = s / n[:, None]
    S = np.empty((len(n), 3, 3))
    for c, (a, b) in enumerate(_SXX_PAIRS):
        S[:, a, b] = S[:, b, a] = (q[:, c] - n * mu[:, a] * mu[:, b]) / norm
    return mu, S


# "pcl": PCL 1.13 / master, unbiased covariance, round-off-negative eigenvalues clamped (ours).
# "ndt_omp": koide3/ndt_omp's older PCL copy: the ML covariance times (n-1)/n, i.e.
# (Σxx^T - n μμ^T)(n-1)/n², and a voxel with λ0 < 0, λ1 < 0 or λ2 <= 0 is dropped.
COVARIANCE_MODELS = ("pcl", "ndt_omp")
# how the Gaussians are derived (module docstring)
BACKENDS = ("numba", "numpy")


class VoxelLevel:
    """Voxel Gaussians at one resolution (edge length in metres); ``backend``: ``"numba"``
    (the kernels) or ``"numpy"`` (their twin), see the module docstring."""

    def __init__(self, resolution: float, *, min_points_per_voxel: int = 6,
                 eigenvalue_ratio: float = 0.01, origin=(0.0, 0.0, 0.0),
                 covariance_model: str = "pcl", line_ratio: float = 0.0,
                 viewpoint=None, edge_on_deg: float = 0.0, line_support: int = 0,
                 backend: str = "numba") -> None:
        from v2imap.core.errors import UsageError

        if covariance_model not in COVARIANCE_MODELS:
            raise UsageError(f"covariance_model must be one of {', '.join(COVARIANCE_MODELS)}, "
                             f"got {covariance_model!r}")
        if backend not in BACKENDS:
            raise UsageError(f"backend must be one of {', '.join(BACKENDS)}, got {backend!r}")
        self.backend = backend
        self.covariance_model = covariance_model
        self.resolution = float(resolution)
        # voxel (i, j, k) spans origin + [i, i+1) r ... ; every level of one map shares it
        self.origin = np.ascontiguousarray(np.asarray(origin, dtype=np.float64).reshape(3))
        self.min_points_per_voxel = int(min_points_per_voxel)
        self.eigenvalue_ratio = float(eigenvalue_ratio)
        self.line_ratio = float(line_ratio)
        self.line_support = int(line_support)  # voxels around a line voxel (module docstring)
        # the sensor origin of a single-scan level (same frame as the points), or None
        self.viewpoint = (None if viewpoint is None
                          else np.asarray(viewpoint, dtype=np.float64).reshape(3).copy())
        self.edge_on_deg = float(edge_on_deg)
        self.n_voxels = 0
        cap = 16
        self.ijk = np.zeros((cap, 3), dtype=np.int64)
        self.count = np.zeros(cap, dtype=np.int64)
        self.sum = np.zeros((cap, 3))
        self.sxx = np.zeros((cap, 6))
        self._means = np.zeros((cap, 3))
        self._icov = np.zeros((cap, 6))
        self._valid = np.zeros(cap, dtype=np.uint8)
        # per voxel: whether its last Gaussian came from the line rule (a line voxel's Gaussian
        # depends on its block, any other voxel's on its own sums alone); 1 = unknown
        self._line = np.zeros(cap, dtype=np.uint8)
        self.table_keys = np.full(64, -1, dtype=np.int64)
        self.table_vals = np.full(64, -1, dtype=np.int32)
        self._neighbors: dict[str, tuple] = {}  # search mode -> per-cell neighbour lists
        self._dirty: list[np.ndarray] = []  # ids whose sums changed since the Gaussians were derived
        # the ids of the voxels each derivation may have changed, newest last (None: any voxel
        # may have changed), for the score kernels' arrays to follow (``_target_lists``);
        # _log_base counts the entries dropped from its front
        self._log: list[np.ndarray | None] = []
        self._log_base = 0

    # -- the Gaussians, derived on first use after a change ------------------------------
    # A voxel's Gaussian is a function of its sums (and, for a line voxel, of its block's), so
    # deriving it once on use, from the sums as they are then, gives the same bits as deriving
    # it after every addition; a level nobody scores (the map's own line-rule-free level under
    # the mapping engine's derived ones) then costs no eigen-decomposition at all.
    @property
    def means(self) -> np.ndarray:
        self._refresh()
        return self._means

    @means.setter
    def means(self, value: np.ndarray) -> None:
        self._means = value

    @property
    def icov(self) -> np.ndarray:
        self._refresh()
        return self._icov

    @icov.setter
    def icov(self, value: np.ndarray) -> None:
        self._icov = value

    @property
    def valid(self) -> np.ndarray:
        self._refresh()
        return self._valid

    @valid.setter
    def valid(self, value: np.ndarray) -> None:
        self._valid = value
        # restored Gaussians: which voxels are line voxels is not known, so any of them may
        # depend on its block (re-deriving one that does not gives the same bits)
        self._line = np.ones(len(value), dtype=np.uint8)
        self._dirty = []
        self._logged(None)

    def _logged(self, ids: np.ndarray | None) -> None:
        """Log the voxels a derivation may have changed (None: any)."""
        self._log.append(ids)
        if len(self._log) > _LOG_ENTRIES:
            drop = len(self._log) - _LOG_ENTRIES // 2
            del self._log[:drop]
            self._log_base += drop

    def _refresh(self) -> None:
        """Derive the Gaussians of the voxels changed since the last use."""
        if self._dirty:
            ids = self._dirty[0] if len(self._dirty) == 1 else np.unique(np.concatenate(self._dirty))
            self._dirty = []
            changed = ids
            if self.line_ratio > 0 and self.line_support > 0:
                # a line voxel's Gaussian depends on its block: the derivation takes the line
                # voxels of the blocks around ids too (_update_gaussians, derive_level)
                around = K.flagged_block_ids(np.ascontiguousarray(self.ijk[ids]), self.table_keys,
                                             self.table_vals, self.line_support, self._line)
                changed = np.unique(np.concatenate([ids, around])) if len(around) else ids
            self._update_gaussians(ids)
            self._logged(changed)

    # -- growth -------------------------------------------------------------------------
    def _reserve(self, n_new: int) -> None:
        need = self.n_voxels + n_new
        cap = self.ijk.shape[0]
        if need > cap:
            new_cap = max(need, 2 * cap)
            for name in ("ijk", "count", "sum", "sxx", "_means", "_icov", "_valid", "_line"):
                old = getattr(self, name)
                arr = np.zeros((new_cap,) + old.shape[1:], dtype=old.dtype)
                arr[: self.n_voxels] = old[: self.n_voxels]
                setattr(self, name, arr)
        if 2 * need > self.table_keys.shape[0]:
            size = self.table_keys.shape[0]
            while 2 * need > size:
                size *= 2
            self.table_keys, self.table_vals = K.rehash(self.ijk, self.n_voxels, size)

    # -- adding data --------------------------------------------------------------------
    def add_points(self, points_xyz: np.ndarray) -> np.ndarray:
        """Accumulate points (N,3 finite float64); returns the ids of the voxels touched."""
        return self._add_sums(*self.point_sums(points_xyz))

    def point_sums(self, points_xyz: np.ndarray):
        """The voxels (M,3, lexicographic order) of points (N,3 finite float64) on this level's
        grid with their point counts and sums (:meth:`add_sums` adds them): the same for every
        level of this resolution and origin."""
        r = self.resolution
        if (len(points_xyz) and isinstance(points_xyz, np.ndarray) and points_xyz.dtype == np.float64
                and points_xyz.ndim == 2 and points_xyz.shape[1] == 3):
            # the kernels: one hash probe per point, only the distinct voxels sorted, the sums
            # added in point order (the same bits as the numpy path below)
            pts = np.ascontiguousarray(points_xyz)
            ijk, gid, keys, ok = K.point_voxels(pts, self.origin, r)
            if ok:
                order = np.argsort(keys)
                rank = np.empty(len(keys), dtype=np.int64)
                rank[order] = np.arange(len(keys))
                n, s, sxx = K.voxel_point_sums(pts, self.origin, r, ijk, gid, rank, len(keys))
                return _unpack_rows(keys[order]), n, s, sxx
        ijk = np.floor((points_xyz - self.origin) / r).astype(np.int64)
        if len(ijk) and (ijk.min() < -pack_ijk_limit or ijk.max() >= pack_ijk_limit):
            from v2imap.core.errors import InputError

            raise InputError(f"points lie more than {pack_ijk_limit * r:.0f} m from the origin "
                             f"at resolution {r} m; shift the cloud nearer to the origin")
        uniq, inv = _unique_rows(ijk)
        rel = points_xyz - (self.origin + ijk * r)  # relative to the voxel corner: small numbers
        n = np.bincount(inv, minlength=len(uniq)).astype(np.int64)
        s = np.stack([np.bincount(inv, rel[:, a], len(uniq)) for a in range(3)], axis=1)
        sxx = np.stack([np.bincount(inv, rel[:, a] * rel[:, b], len(uniq)) for a, b in _SXX_PAIRS],
                       axis=1)
        return uniq, n, s, sxx

    def add_sums(self, sums) -> np.ndarray:
        """Add what :meth:`point_sums` returned (of this level or one of the same resolution
        and origin); returns the ids of the voxels touched."""
        return self._add_sums(*sums)

    def _add_sums(self, ijk: np.ndarray, n: np.ndarray, s: np.ndarray, sxx: np.ndarray) -> np.ndarray:
        self._reserve(len(ijk))
        if self.n_voxels == 0:
            # an empty level: the voxels (distinct) take ids 0..m-1 in order, and the table
            # that inserting them one by one builds is the one rehash builds (same probes)
            ids, next_id = np.arange(len(ijk), dtype=np.int64), len(ijk)
            self.ijk[: len(ijk)] = ijk
            self.table_keys, self.table_vals = K.rehash(self.ijk, len(ijk),
                                                        self.table_keys.shape[0])
        else:
            ids, next_id = K.insert_voxels(self.table_keys, self.table_vals,
                                           np.ascontiguousarray(ijk), self.n_voxels)
        fresh = ids >= self.n_voxels
        self.ijk[ids[fresh]] = ijk[fresh]
        self.n_voxels = int(next_id)
        self.count[ids] += n
        self.sum[ids] += s
        self.sxx[ids] += sxx
        self._dirty.append(ids)
        self._neighbors = {}  # the set of valid voxels may change
        return ids

    def _update_gaussians(self, ids: np.ndarray) -> None:
        """Derive the Gaussians of the voxels ``ids`` (distinct) from their sums."""
        if self.backend == "numba":
            self._derive_kernels(ids)
            return
        if self.line_ratio > 0 and self.line_support > 0:
            # a line voxel's Gaussian depends on its block: recompute the line voxels of the
            # blocks around ids too (any other voxel's Gaussian depends on its own sums only)
            around = K.flagged_block_ids(np.ascontiguousarray(self.ijk[ids]), self.table_keys,
                                         self.table_vals, self.line_support, self._line)
            ids = np.unique(np.concatenate([ids, around]))
        n = self.count[ids].astype(float)
        s = self.sum[ids]
        q = self.sxx[ids]
        ok = n >= max(self.min_points_per_voxel, 3)
        self._valid[ids] = 0
        self._line[ids] = 0
        if not ok.any():
            return
        ids, n, s, q = ids[ok], n[ok], s[ok], q[ok]
        omp = self.covariance_model == "ndt_omp"
        mu, S = _covariances(n, s, q, n * n / (n - 1.0) if omp else n - 1.0)
        lam, vec = np.linalg.eigh(S)
        lmax = lam[:, 2]
        good = np.isfinite(lmax) & (lmax > 0)
        if omp:  # ndt_omp drops (not clamps) voxels with a negative eigenvalue
            good &= (lam[:, 0] >= 0) & (lam[:, 1] >= 0)
        line = np.zeros(len(ids), dtype=bool)
        if self.line_ratio > 0:  # points along a line: a scan-pattern tube (module docstring)
            line = good & (lam[:, 1] < self.line_ratio * lmax)
            good &= ~line
            self._line[ids[line]] = 1
        if self.viewpoint is not None and self.edge_on_deg > 0:  # a beam's scan cone (docstring)
            sight = mu + self.origin + self.ijk[ids] * self.resolution - self.viewpoint
            sight /= np.maximum(np.linalg.norm(sight, axis=1), 1e-12)[:, None]
            cos_n = np.abs(np.einsum("ni,ni->n", vec[:, :, 0], sight))
            edge_on = (lam[:, 0] < PLANAR_RATIO * lam[:, 1]) & (cos_n < np.sin(np.radians(self.edge_on_deg)))
            good &= ~edge_on
        clamped = np.maximum(lam[good], self.eigenvalue_ratio * lmax[good, None])
        with np.errstate(divide="ignore", invalid="ignore"):
            C = np.einsum("nij,nj,nkj->nik", vec[good], 1.0 / clamped, vec[good])
        kept = ids[good]
        self._means[kept] = mu[good] + self.origin + self.ijk[kept] * self.resolution
        self._icov[kept] = np.stack([C[:, a, b] for a, b in _SXX_PAIRS], axis=1)
        self._valid[kept] = 1
        if self.line_support > 0 and line.any():
            self._line_surfaces(ids[line], mu[line], lam[line], vec[line], S[line])

    def _derive_kernels(self, ids: np.ndarray) -> None:
        """:meth:`_update_gaussians` by the kernels: the same steps, in one kernel call
        (``_gaussian_kernels.derive_level``)."""
        from v2imap.maps import _gaussian_kernels as G

        edge_on = self.viewpoint is not None and self.edge_on_deg > 0
        sin_edge = float(np.sin(np.radians(self.edge_on_deg))) if edge_on else 0.0
        G.derive_level(
            np.ascontiguousarray(ids, dtype=np.int64), self.count, self.sum, self.sxx, self.ijk,
            self.origin, self.resolution, self.min_points_per_voxel,
            self.covariance_model == "ndt_omp", self.eigenvalue_ratio, self.line_ratio,
            self.line_support, self.viewpoint if edge_on else np.zeros(3), sin_edge,
            PLANAR_RATIO, float(np.sin(np.radians(LINE_IN_PLANE_DEG))), self.table_keys,
            self.table_vals, self._means, self._icov, self._valid, self._line)

    def _line_surfaces(self, ids: np.ndarray, mu: np.ndarray, lam: np.ndarray, vec: np.ndarray,
                       S: np.ndarray) -> None:
        """Surface Gaussians for line voxels whose support block is a plane (module docstring).
        ``mu`` is relative to each voxel's corner, ``S`` its covariance, ``lam``/``vec`` its
        eigen-decomposition."""
        r = self.resolution
        # the block's sums relative to this voxel's corner (_moved_sums, _summed), in one pass
        N, Sw, Q = K.block_sums(np.ascontiguousarray(self.ijk[ids]), self.table_keys,
                                self.table_vals, self.line_support, self.ijk, self.count,
                                self.sum, self.sxx, r)
        lamN, vecN = np.linalg.eigh(_covariances(N, Sw, Q, N - 1.0)[1])
        normal, along = vecN[:, :, 0], vec[:, :, 2]
        good = ((lamN[:, 0] < PLANAR_RATIO * lamN[:, 1])
                & (lamN[:, 1] >= self.line_ratio * lamN[:, 2])
                & (np.abs(np.einsum("ni,ni->n", along, normal)) < np.sin(np.radians(LINE_IN_PLANE_DEG))))
        centre = mu + self.origin + self.ijk[ids] * r
        if self.viewpoint is not None and self.edge_on_deg > 0:  # the block's plane edge-on
            sight = centre - self.viewpoint
            sight /= np.maximum(np.linalg.norm(sight, axis=1), 1e-12)[:, None]
            good &= np.abs(np.einsum("ni,ni->n", normal, sight)) >= np.sin(np.radians(self.edge_on_deg))
        if not good.any():
            return
        ids, centre, normal, along, S = ids[good], centre[good], normal[good], along[good], S[good]
        spread = lam[good, 2]
        along = along - np.einsum("ni,ni->n", along, normal)[:, None] * normal
        along /= np.linalg.norm(along, axis=1)[:, None]
        across = np.cross(normal, along)
        thick = np.maximum(np.einsum("ni,nij,nj->n", normal, S, normal), self.eigenvalue_ratio * spread)
        # across the line, in the plane, the line says nothing about where the surface is:
        # that direction gets the least information the clamp allows (eigenvalue_ratio of
        # the along-line one), so another scan's lines elsewhere on the plane are not pulled
        # onto this one (module docstring)
        C = (np.einsum("ni,nj->nij", along, along) / spread[:, None, None]
             + np.einsum("ni,nj->nij", across, across) * (self.eigenvalue_ratio / spread)[:, None, None]
             + np.einsum("ni,nj->nij", normal, normal) / thick[:, None, None])
        self._means[ids] = centre
        self._icov[ids] = np.stack([C[:, a, b] for a, b in _SXX_PAIRS], axis=1)
        self._valid[ids] = 1

    # -- derived levels -----------------------------------------------------------------
    def coarsened(self, factor: int, *, min_points_per_voxel: int | None = None,
                  eigenvalue_ratio: float | None = None,
                  line_ratio: float | None = None,
                  edge_on_deg: float | None = None,
                  line_support: int | None = None) -> VoxelLevel:
        """The level with voxels ``factor`` times larger, from these sums (exact); factor 1
        with other regularisation settings re-derives the Gaussians of the same voxels."""
        out = VoxelLevel(
            self.resolution * factor,
            min_points_per_voxel=(self.min_points_per_voxel if min_points_per_voxel is None
                                  else min_points_per_voxel),
            eigenvalue_ratio=self.eigenvalue_ratio if eigenvalue_ratio is None else eigenvalue_ratio,
            origin=self.origin, covariance_model=self.covariance_model,
            line_ratio=self.line_ratio if line_ratio is None else line_ratio,
            viewpoint=self.viewpoint,
            edge_on_deg=self.edge_on_deg if edge_on_deg is None else edge_on_deg,
            line_support=self.line_support if line_support is None else line_support,
            backend=self.backend)
        nv = self.n_voxels
        if nv == 0:
            return out
        ijk = self.ijk[:nv]
        cijk = np.floor_divide(ijk, factor)
        uniq, inv = _unique_rows(cijk)
        d = (ijk - cijk * factor) * self.resolution  # fine corner relative to coarse corner
        n = self.count[:nv].astype(float)
        cn, cs, cq = _summed(inv, len(uniq), n, *_moved_sums(n, self.sum[:nv], self.sxx[:nv], d))
        out._add_sums(uniq, cn.round().astype(np.int64), cs, cq)
        return out

    @property
    def num_gaussians(self) -> int:
        return int(self.valid[: self.n_voxels].sum())

    def neighbor_lists(self, search: str) -> tuple:
        """(cell_keys, cell_vals, start, nbr) for a search mode (built on first use after any
        change; see ``_kernels.build_neighbor_lists``)."""
        lists = self._neighbors.get(search)
        if lists is None:
            lists = K.build_neighbor_lists(self.ijk, self.valid, self.n_voxels, self.table_keys,
                                           self.table_vals, K.OFFSETS[search])
            self._neighbors[search] = lists
        return lists

    def kernel_args(self, search: str) -> tuple:
        """The arrays the score kernels take, in their order, for one search mode."""
        nv = max(self.n_voxels, 1)
        return (self.origin, *self.neighbor_lists(search), self.means[:nv], self.icov[:nv])
