"""Moving-object removal for map building: a voxel occupancy store with free-space evidence.

Every registered frame is *integrated*: its points (map frame, relative to the map's local
origin) fall into voxels of edge ``voxel``; each voxel keeps the sum of its points (for the
centroid), their intensity, how many frames hit it (``hits``), when it was first and last hit.
Every few frames the store is also *carved*: each voxel is projected into that frame's range
image, and when every ray in the voxel's angular footprint went clearly beyond it, the voxel
was seen through (a ``miss``): whatever occupied it has moved away.

:meth:`VoxelOccupancy.classify` then splits the voxels into the static map and the dynamic
rest: a voxel is dynamic when it is not persistent (hit in fewer than ``min_hits`` frames, or —
for a static roadside sensor — in too small a fraction of the frames since it was first hit)
or when later rays passed through it (too many misses overall, or several misses in a row since
its last hit). Dynamic voxels go to ``dynamic.pcd`` and never into the map.

The store is bounded by the mapped volume, not by the number of frames: a long recording of the
same intersection only updates counters. Hot loops are numba kernels (``cache=True``) with a
plain-numpy twin (``backend="numpy"``) that the tests compare against.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from v2imap.core.errors import InputError

__all__ = [
    "DynamicConfig",
    "VoxelOccupancy",
    "pack_voxel_keys",
    "unpack_voxel_keys",
    "range_image",
    "carve_misses",
]

_BITS = 21
_OFFSET = 1 << (_BITS - 1)  # keys cover +-2^20 voxels around the local origin
_MASK = (1 << _BITS) - 1
_EMPTY = np.int64(-1)
_BLOCK_SHIFT = 3  # carving decides blocks of 8 x 8 x 8 voxels at once where it can...
_BLOCK_MIN_SKIPPED = 0.15  # ...while they skip at least this share of the voxels
_BLOCK_RETRY = 16


@dataclass(frozen=True)
class DynamicConfig:
    """How moving objects are told apart from the static background.

    ``min_hits``: frames a voxel must be hit in to be kept at all (``moving_min_hits`` when a
    sensor moved: it sees each place from many positions, a passing car only briefly). ``moving_min_span``: for a
    moving sensor, frames between a voxel's first and last hit (a passing car fills a voxel for a
    few frames; background stays in view while the sensor drives by; capped at half the frames
    integrated, so the map of a single frame, which holds no evidence of motion, is that
    frame). ``static_min_fraction``: for
    a static sensor, the fraction of the frames since a voxel was first hit in which it must be
    hit again (a fixed sensor fires along the same rays every sweep, so background is hit in
    nearly every frame it is not hidden; a car that passed or waited at the light is not).
    ``static_min_span``: a static sensor must have watched a voxel for this many frames since
    its first hit before it can count as background (what appears in the last frames of a
    recording cannot be told from a car passing by; capped at half the frames integrated).
    ``max_miss_ratio``: misses allowed per hit. ``max_consecutive_misses``: misses in a row since
    the last hit that mark the voxel as vacated, however long it was occupied before.
    ``carve_every``: carve with every n-th frame (1 = all). ``margin_m`` + ``margin_per_m`` ×
    range: how far beyond a voxel the rays must end to count as seeing through it.
    ``az_res_deg``/``el_res_deg``: range-image pixel size. ``min_range_m``: voxels nearer than
    this are never carved (sensor housing, vehicle roof)."""

    enabled: bool = True
    min_hits: int = 2
    moving_min_hits: int = 4
    moving_min_span: int = 8
    static_min_fraction: float = 0.5
    static_min_span: int = 10
    max_miss_ratio: float = 0.5
    max_consecutive_misses: int = 3
    carve_every: int = 1
    margin_m: float = 0.3
    margin_per_m: float = 0.01
    az_res_deg: float = 0.25
    el_res_deg: float = 0.25
    min_range_m: float = 1.0
    max_window: int = 8


# ----------------------------------------------------------------------------------------------
# keys


def pack_voxel_keys(points_xyz: np.ndarray, voxel: float) -> np.ndarray:
    """Voxel index of each point packed into one int64 (21 bits per axis, offset to be >= 0)."""
    ijk = np.floor(np.asarray(points_xyz, dtype=np.float64) / voxel).astype(np.int64)
    if len(ijk) and (ijk.min() < -_OFFSET or ijk.max() >= _OFFSET):
        raise InputError(
            f"points lie more than {_OFFSET * voxel / 1000:.0f} km from the map origin: "
            "give an origin near the data (coordinates are stored relative to it)")
    ijk += _OFFSET
    return (ijk[:, 0] << (2 * _BITS)) | (ijk[:, 1] << _BITS) | ijk[:, 2]


def unpack_voxel_keys(keys: np.ndarray) -> np.ndarray:
    """Inverse of :func:`pack_voxel_keys`: (N,3) int64 voxel indices."""
    keys = np.asarray(keys, dtype=np.int64)
    out = np.empty((len(keys), 3), dtype=np.int64)
    out[:, 0] = (keys >> (2 * _BITS)) & _MASK
    out[:, 1] = (keys >> _BITS) & _MASK
    out[:, 2] = keys & _MASK
    return out - _OFFSET


# ----------------------------------------------------------------------------------------------
# numba kernels (compiled on first use, cached on disk)

_NB = None


def _kernels():
    global _NB
    if _NB is None:
        from v2imap.maps import _dynamic_kernels

        _NB = _dynamic_kernels
    return _NB


# ----------------------------------------------------------------------------------------------
# range image + carving, numpy twins (the kernels in _dynamic_kernels.py do the same)


def _image_geometry(points_sensor: np.ndarray, az_res: float, el_res: float,
                    backend: str = "numba"):
    el = None
    if backend == "numba":
        # the sines' extent in one pass (arcsin is monotone: the extremes' arcsines are the
        # extremes of the elevations)
        s_lo, s_hi, n_ok, finite = _kernels().sine_extent(points_sensor)
        if finite:
            el = np.arcsin(np.array([s_lo, s_hi])) if n_ok else np.zeros(0)
    if el is None:
        r = np.linalg.norm(points_sensor, axis=1)
        ok = r > 1e-6
        el = np.arcsin(np.clip(points_sensor[ok, 2] / r[ok], -1.0, 1.0))
    el_min = float(el.min()) - el_res if len(el) else -0.5
    el_max = float(el.max()) + el_res if len(el) else 0.5
    n_el = int(math.ceil((el_max - el_min) / el_res)) + 1
    n_az = int(math.ceil(2 * math.pi / az_res))
    return el_min, n_el, n_az


def range_image(points_sensor: np.ndarray, *, az_res_deg: float = 0.25, el_res_deg: float = 0.25,
                backend: str = "numba") -> tuple[np.ndarray, float]:
    """Nearest range per (elevation, azimuth) pixel of a scan in its sensor frame (inf = no
    return); returns the image and the elevation of row 0 (radians)."""
    pts = np.ascontiguousarray(points_sensor, dtype=np.float64)
    az_res, el_res = math.radians(az_res_deg), math.radians(el_res_deg)
    el_min, n_el, n_az = _image_geometry(pts, az_res, el_res, backend)
    if backend == "numba":
        img = _kernels().range_image(pts, el_min, el_res, az_res, n_el, n_az)
        return img, el_min
    img = np.full((n_el, n_az), np.inf, dtype=np.float64)
    r = np.linalg.norm(pts, axis=1)
    ok = r > 1e-6
    pts, r = pts[ok], r[ok]
    el = np.arcsin(np.clip(pts[:, 2] / r, -1.0, 1.0))
    az = np.arctan2(pts[:, 1], pts[:, 0])
    row = np.floor((el - el_min) / el_res).astype(np.int64)
    col = np.floor((az + math.pi) / az_res).astype(np.int64) % n_az
    inside = (row >= 0) & (row < n_el)
    np.minimum.at(img, (row[inside], col[inside]), r[inside])
    return img, el_min


def carve_misses(centroids_map: np.ndarray, T_sensor_map: np.ndarray, img: np.ndarray,
                 el_min: float, *, voxel: float, options: DynamicConfig,
                 skip: np.ndarray | None = None, backend: str = "numba") -> np.ndarray:
    """Boolean mask of the voxels (given by their centroids in the map frame) that the scan
    behind ``img`` saw through: every return within the voxel's angular footprint lies more
    than the margin beyond it. ``skip`` marks voxels not to test (hit by this very frame)."""
    cen = np.ascontiguousarray(centroids_map, dtype=np.float64)
    if skip is None:
        skip = np.zeros(len(cen), dtype=np.bool_)
    R = np.ascontiguousarray(T_sensor_map[:3, :3], dtype=np.float64)
    t = np.ascontiguousarray(T_sensor_map[:3, 3], dtype=np.float64)
    az_res, el_res = math.radians(options.az_res_deg), math.radians(options.el_res_deg)
    args = (el_min, el_res, az_res, voxel, options.margin_m, options.margin_per_m,
            options.min_range_m, options.max_window)
    if backend == "numba":
        return _kernels().carve(cen, np.ascontiguousarray(skip), R, t, img, *args)
    return _carve_numpy(cen, skip, R, t, img, *args)


def _carve_numpy(cen, skip, R, t, img, el_min, el_res, az_res, voxel, margin, margin_per_m,
                 min_range, max_window) -> np.ndarray:
    n_el, n_az = img.shape
    p = cen @ R.T + t
    r = np.linalg.norm(p, axis=1)
    out = np.zeros(len(cen), dtype=np.bool_)
    cand = np.nonzero((~skip) & (r >= min_range))[0]
    if len(cand) == 0:
        return out
    p, r = p[cand], r[cand]
    el = np.arcsin(np.clip(p[:, 2] / r, -1.0, 1.0))
    az = np.arctan2(p[:, 1], p[:, 0])
    row = np.floor((el - el_min) / el_res).astype(np.int64)
    col = np.floor((az + math.pi) / az_res).astype(np.int64) % n_az
    half = np.arcsin(np.minimum(1.0, 0.8660254 * voxel / r))
    k_el = np.minimum(max_window, np.ceil(half / el_res).astype(np.int64))
    cos_el = np.maximum(np.cos(el), 1e-3)
    k_az = np.minimum(max_window, np.ceil(half / (az_res * cos_el)).astype(np.int64))
    best = np.full(len(cand), np.inf)
    for de in range(-max_window, max_window + 1):
        rr = row + de
        ok_r = (np.abs(de) <= k_el) & (rr >= 0) & (rr < n_el)
        for da in range(-max_window, max_window + 1):
            ok = ok_r & (np.abs(da) <= k_az)
            if not ok.any():
                continue
            cc = (col + da) % n_az
            vals = np.full(len(cand), np.inf)
            vals[ok] = img[rr[ok], cc[ok]]
            best = np.minimum(best, vals)
    thr = r + margin + margin_per_m * r
    out[cand] = np.isfinite(best) & (best > thr)
    return out


# ----------------------------------------------------------------------------------------------
# the store


class VoxelOccupancy:
    """Per-voxel point sums and hit/miss counters of everything integrated so far.

    Coordinates are metres in the map frame relative to the map's local origin (so float64 sums
    stay exact even for georeferenced maps). ``backend`` "numba" (default) or "numpy" (the
    twin the tests compare against)."""

    _ARRAYS = ("keys", "count", "sum_xyz", "sum_intensity", "hits", "first_hit", "last_hit",
               "misses", "misses_since_hit")

    def __init__(self, voxel: float, *, backend: str = "numba", capacity: int = 1 << 16) -> None:
        if not voxel > 0:
            raise ValueError("voxel must be > 0")
        self.voxel = float(voxel)
        self.backend = backend
        self.n = 0
        self._alloc(capacity)
        self._table_bits = max(4, int(math.ceil(math.log2(capacity * 2))))
        self._table_keys = np.full(1 << self._table_bits, _EMPTY, dtype=np.int64)
        self._table_vals = np.full(1 << self._table_bits, -1, dtype=np.int64)
        self._index: dict[int, int] = {}  # numpy backend only
        # numba backend: the voxels by block for carving (start, voxels, block indices, how
        # many voxels it holds), rebuilt when enough voxels were added since
        self._blocks: tuple | None = None
        self._plain_carves = 0  # carves left before the blocks are tried again

    # -- storage -------------------------------------------------------------------------------
    def _alloc(self, capacity: int) -> None:
        self.keys = np.zeros(capacity, dtype=np.int64)
        self.count = np.zeros(capacity, dtype=np.int64)
        self.sum_xyz = np.zeros((capacity, 3), dtype=np.float64)
        self.sum_intensity = np.zeros(capacity, dtype=np.float64)
        self.hits = np.zeros(capacity, dtype=np.int32)
        self.first_hit = np.full(capacity, -1, dtype=np.int32)
        self.last_hit = np.full(capacity, -1, dtype=np.int32)
        self.misses = np.zeros(capacity, dtype=np.int32)
        self.misses_since_hit = np.zeros(capacity, dtype=np.int32)

    def _reserve(self, extra: int) -> None:
        need = self.n + extra
        cap = len(self.keys)
        if need > cap:
            new_cap = max(need, cap * 2)
            for name in self._ARRAYS:
                old = getattr(self, name)
                shape = (new_cap,) + old.shape[1:]
                fill = -1 if name in ("first_hit", "last_hit") else 0
                arr = np.full(shape, fill, dtype=old.dtype)
                arr[: self.n] = old[: self.n]
                setattr(self, name, arr)
        if self.backend == "numba" and need * 2 > len(self._table_keys):
            bits = self._table_bits
            while need * 2 > (1 << bits):
                bits += 1
            self._table_bits = bits
            self._table_keys, self._table_vals = _kernels().rehash(
                self.keys[: self.n], bits)

    def __len__(self) -> int:
        return self.n

    @property
    def nbytes(self) -> int:
        """Memory held by the store (arrays and hash table), in bytes."""
        total = sum(getattr(self, name).nbytes for name in self._ARRAYS)
        return int(total + self._table_keys.nbytes + self._table_vals.nbytes)

    # -- integration ---------------------------------------------------------------------------
    def integrate(self, points_map: np.ndarray, intensity: np.ndarray | None, frame: int) -> np.ndarray:
        """Add one frame's points (map frame, relative to the local origin); returns the index
        of the voxel each point fell into."""
        pts = np.ascontiguousarray(points_map, dtype=np.float64).reshape(-1, 3)
        inten = (np.zeros(len(pts)) if intensity is None
                 else np.ascontiguousarray(intensity, dtype=np.float64).reshape(-1))
        keys = None
        if self.backend == "numba" and len(pts):
            keys, inside = _kernels().pack_keys(pts, float(self.voxel), _OFFSET, _BITS)
            if not inside:
                keys = None
        if keys is None:
            keys = pack_voxel_keys(pts, self.voxel)  # also raises for out-of-range points
        self._reserve(len(keys))
        if self.backend == "numba":
            idx, self.n = _kernels().integrate(
                keys, pts, inten, int(frame), self._table_keys, self._table_vals,
                self._table_bits, self.n, self.keys, self.count, self.sum_xyz,
                self.sum_intensity, self.hits, self.first_hit, self.last_hit,
                self.misses_since_hit)
            return idx
        return self._integrate_numpy(keys, pts, inten, int(frame))

    def _integrate_numpy(self, keys, pts, inten, frame) -> np.ndarray:
        uniq, inverse = np.unique(keys, return_inverse=True)
        slots = np.empty(len(uniq), dtype=np.int64)
        for j, k in enumerate(uniq.tolist()):
            i = self._index.get(k)
            if i is None:
                i = self.n
                self._index[k] = i
                self.keys[i] = k
                self.n += 1
            slots[j] = i
        idx = slots[inverse]
        np.add.at(self.count, idx, 1)
        np.add.at(self.sum_xyz, idx, pts)
        np.add.at(self.sum_intensity, idx, inten)
        fresh = slots[self.last_hit[slots] != frame]
        self.hits[fresh] += 1
        self.first_hit[fresh] = np.where(self.first_hit[fresh] < 0, frame, self.first_hit[fresh])
        self.last_hit[fresh] = frame
        self.misses_since_hit[fresh] = 0
        return idx

    def lookup(self, points_map: np.ndarray) -> np.ndarray:
        """Index of the voxel holding each point, -1 where there is none."""
        pts = np.ascontiguousarray(points_map, dtype=np.float64).reshape(-1, 3)
        keys = pack_voxel_keys(pts, self.voxel)
        if self.backend == "numba":
            return _kernels().lookup(keys, self._table_keys, self._table_vals, self._table_bits)
        return np.array([self._index.get(k, -1) for k in keys.tolist()], dtype=np.int64)

    def established(self, points_map: np.ndarray, frame: int, *, min_hits: int = 3,
                    min_fraction: float = 0.5) -> np.ndarray:
        """(N,) bool: the points that fall in established background, voxels hit in at least
        ``min_hits`` frames and in at least ``min_fraction`` of the frames from their first
        hit to ``frame``, and not seen through since their last hit."""
        pts = np.ascontiguousarray(points_map, dtype=np.float64).reshape(-1, 3)
        if self.backend == "numba" and len(pts):
            ok, inside = _kernels().established(
                pts, float(self.voxel), _OFFSET, _BITS, self._table_keys, self._table_vals,
                self._table_bits, self.hits, self.first_hit, self.misses_since_hit, int(frame),
                int(min_hits), float(min_fraction))
            if inside:
                return ok
        idx = self.lookup(pts)  # also raises for out-of-range points
        ok = idx >= 0
        sel = idx[ok]
        span = np.maximum(int(frame) - self.first_hit[sel].astype(np.int64), 1)
        hits = self.hits[sel]
        ok[ok] = (hits >= min_hits) & (hits >= min_fraction * span) & (self.misses_since_hit[sel] == 0)
        return ok

    def probe_groups(self, base: np.ndarray, probe: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The distinct voxels each group of probe points falls in.

        Parameters
        ----------
        base
            (G, 3) float64, map frame (local): each group's anchor.
        probe
            (P, 3) float64: the probe points of every group, relative to its anchor.

        Returns
        -------
        group, voxel
            (M,) int64 each: every (group, voxel index) pair once, ordered by group, then voxel.
        """
        base = np.ascontiguousarray(base, dtype=np.float64).reshape(-1, 3)
        probe = np.ascontiguousarray(probe, dtype=np.float64).reshape(-1, 3)
        if self.backend == "numba" and len(base) and len(probe):
            g, v, ok = _kernels().probe_groups(base, probe, float(self.voxel), _OFFSET, _BITS,
                                               self._table_keys, self._table_vals,
                                               self._table_bits)
            if ok:
                return g, v
        return self._probe_groups_numpy(base, probe)  # also raises for out-of-range points

    def probe_grid_groups(self, base: np.ndarray, gx: np.ndarray, gy: np.ndarray,
                          gz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`probe_groups` with the probe points of a grid: every ``(gx[a], gy[b], gz[c])``
        (each 1-D and ascending), in ``np.meshgrid(gx, gy, gz, indexing="ij")`` order. The same
        pairs, found with each axis floored once per group."""
        gx, gy, gz = (np.ascontiguousarray(g, dtype=np.float64).reshape(-1) for g in (gx, gy, gz))
        base = np.ascontiguousarray(base, dtype=np.float64).reshape(-1, 3)
        if self.backend == "numba" and len(base) and len(gx) and len(gy) and len(gz):
            g, v, ok = _kernels().probe_grid_groups(base, gx, gy, gz, float(self.voxel), _OFFSET,
                                                    _BITS, self._table_keys, self._table_vals,
                                                    self._table_bits)
            if ok:
                return g, v
        mx, my, mz = np.meshgrid(gx, gy, gz, indexing="ij")
        return self.probe_groups(base, np.column_stack([mx.ravel(), my.ravel(), mz.ravel()]))

    def grid_group_heights(self, base: np.ndarray, gx: np.ndarray, gy: np.ndarray,
                           gz: np.ndarray, off: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per group of :meth:`probe_grid_groups`, over its voxels whose mean height is within
        ``off`` of the group's anchor height ``base[g, 2]``: their number, the sum of their
        heights and of the squares (float64 each, summed in voxel order)."""
        gx, gy, gz = (np.ascontiguousarray(g, dtype=np.float64).reshape(-1) for g in (gx, gy, gz))
        base = np.ascontiguousarray(base, dtype=np.float64).reshape(-1, 3)
        if self.backend == "numba" and len(base) and len(gx) and len(gy) and len(gz):
            cnt, hsum, hsq, ok = _kernels().grid_group_heights(
                base, gx, gy, gz, float(self.voxel), _OFFSET, _BITS, self._table_keys,
                self._table_vals, self._table_bits, self.sum_xyz, self.count, float(off))
            if ok:
                return cnt, hsum, hsq
        pos, vid = self.probe_grid_groups(base, gx, gy, gz)
        mz = self.sum_xyz[vid, 2] / np.maximum(self.count[vid], 1)
        close = np.abs(mz - base[pos, 2]) < off
        pos, mz = pos[close], mz[close]
        ng = len(base)
        return (np.bincount(pos, minlength=ng).astype(np.float64), np.bincount(pos, mz, ng),
                np.bincount(pos, mz ** 2, ng))

    def _probe_groups_numpy(self, base: np.ndarray, probe: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        q = base[:, None, :] + probe[None, :, :]
        idx = self.lookup(q.reshape(-1, 3))
        grp = np.repeat(np.arange(len(base)), len(probe))
        hit = idx >= 0
        pairs = np.unique(grp[hit] * (self.n + 1) + idx[hit])
        return pairs // (self.n + 1), pairs % (self.n + 1)

    # -- carving -------------------------------------------------------------------------------
    def carve(self, points_sensor: np.ndarray, T_map_sensor: np.ndarray, frame: int,
              options: DynamicConfig) -> int:
        """Count a miss for every voxel this scan saw through; returns how many."""
        if self.n == 0 or len(points_sensor) == 0:
            return 0
        img, el_min = range_image(points_sensor, az_res_deg=options.az_res_deg,
                                  el_res_deg=options.el_res_deg, backend=self.backend)
        from v2imap.core.geometry import invert_T

        if self.backend == "numba":
            # one pass over the store's own arrays (no centroid, skip or mask arrays per frame),
            # block by block: a block beyond the farthest return, outside the image's rows or
            # behind returns nearer than all of it is skipped whole (the same misses as testing
            # its voxels)
            # (a store mostly in view, a static sensor's, is cheaper tested voxel by voxel:
            # the blocks are tried again every _BLOCK_RETRY frames)
            T = invert_T(T_map_sensor)
            args = (self.sum_xyz, self.count, self.last_hit, self.n, int(frame), self.misses,
                    self.misses_since_hit, np.ascontiguousarray(T[:3, :3], dtype=np.float64),
                    np.ascontiguousarray(T[:3, 3], dtype=np.float64), img, el_min,
                    math.radians(options.el_res_deg), math.radians(options.az_res_deg),
                    self.voxel, options.margin_m, options.margin_per_m, options.min_range_m,
                    options.max_window)
            if self._plain_carves > 0:
                self._plain_carves -= 1
                return int(_kernels().carve_store(*args))
            start, vox, bijk, n_indexed = self._carve_blocks()
            carved, skipped = _kernels().carve_blocks(*args, start, vox, bijk, n_indexed,
                                                      _BLOCK_SHIFT, _OFFSET)
            if skipped < _BLOCK_MIN_SKIPPED * self.n:
                self._plain_carves = _BLOCK_RETRY
            return int(carved)
        skip = self.last_hit[: self.n] == frame
        miss = carve_misses(self.centroids(), invert_T(T_map_sensor), img, el_min,
                            voxel=self.voxel, options=options, skip=skip, backend=self.backend)
        self.misses[: self.n][miss] += 1
        self.misses_since_hit[: self.n][miss] += 1
        return int(miss.sum())

    def _carve_blocks(self) -> tuple:
        """The block index of the voxels (``_dynamic_kernels.block_index``), rebuilt once more
        than an eighth of the store (at least 8192 voxels) was added since: the voxels added
        since (near the sensor, mostly in view anyway) are tested one by one."""
        b = self._blocks
        if b is None or self.n - b[3] > max(8192, self.n >> 3):
            start, vox, bijk = _kernels().block_index(self.keys, self.n, _BITS, _BLOCK_SHIFT)
            b = self._blocks = (start, vox, bijk, self.n)
        return b

    # -- results -------------------------------------------------------------------------------
    def centroids(self) -> np.ndarray:
        """Mean of the points of each voxel (map frame, relative to the local origin)."""
        c = self.count[: self.n, None].astype(np.float64)
        return self.sum_xyz[: self.n] / np.maximum(c, 1.0)

    def mean_intensity(self) -> np.ndarray:
        return self.sum_intensity[: self.n] / np.maximum(self.count[: self.n], 1)

    def classify(self, options: DynamicConfig, *, frames_done: int, static_sensor: bool) -> np.ndarray:
        """True for voxels of the static map, False for dynamic ones (see the module text).

        ``frames_done`` is the number of frames integrated so far (for the persistence
        fraction of a static sensor)."""
        n = self.n
        hits = self.hits[:n].astype(np.int64)
        if not options.enabled:
            return hits >= 1
        need = options.min_hits if static_sensor else max(options.min_hits, options.moving_min_hits)
        keep = hits >= min(need, max(frames_done, 1))
        misses = self.misses[:n]
        keep &= misses <= options.max_miss_ratio * hits
        keep &= self.misses_since_hit[:n] < options.max_consecutive_misses
        if not static_sensor and options.moving_min_span > 0:
            # a passing car fills a voxel for a few frames only; the background stays in view
            # (and is hit) for as long as the sensor drives past it
            # (one frame has no span and no evidence of motion: its voxels are all kept)
            span = self.last_hit[:n].astype(np.int64) - self.first_hit[:n].astype(np.int64)
            keep &= span >= min(options.moving_min_span, frames_done // 2)
        if static_sensor and options.static_min_fraction > 0:
            span = np.maximum(frames_done - self.first_hit[:n].astype(np.int64), 1)
            keep &= hits >= options.static_min_fraction * span
            min_span = min(options.static_min_span, max(1, frames_done // 2))
            keep &= span >= min_span
        return keep

    # -- checkpoint ----------------------------------------------------------------------------
    def state(self) -> dict[str, np.ndarray]:
        """Arrays that restore the store exactly (:meth:`from_state`)."""
        out = {f"occ_{name}": getattr(self, name)[: self.n].copy() for name in self._ARRAYS}
        out["occ_voxel"] = np.array([self.voxel])
        return out

    @classmethod
    def from_state(cls, state: dict[str, np.ndarray], *, backend: str = "numba") -> VoxelOccupancy:
        voxel = float(state["occ_voxel"][0])
        n = len(state["occ_keys"])
        occ = cls(voxel, backend=backend, capacity=max(1 << 16, int(n * 1.5)))
        occ.n = 0
        occ._reserve(n)
        for name in cls._ARRAYS:
            getattr(occ, name)[:n] = state[f"occ_{name}"]
        occ.n = n
        if backend == "numba":
            occ._table_keys, occ._table_vals = _kernels().rehash(occ.keys[:n], occ._table_bits)
        else:
            occ._index = {int(k): i for i, k in enumerate(occ.keys[:n].tolist())}
        return occ
