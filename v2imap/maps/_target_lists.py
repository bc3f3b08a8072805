"""The score kernels' arrays of an NDT target's grids, kept up to date as the target grows.

The score kernels read, per resolution, the overlapping grids' cell tables and per cell its
neighbour voxels' Gaussians one after another (``_reference.grid_arrays``). A map that
grows by keyframes changes the Gaussians of a small part of its voxels each time; rebuilding
every cell's list and gathering every Gaussian again would cost time in proportion to the
whole map. :class:`GridLists` instead rebuilds only the lists of the cells around the voxels
whose Gaussians were derived again (``VoxelLevel`` logs them) and gathers only their entries
(``_kernels.update_cell_lists``). Each cell's list is the one a full build gives, in the same
(offset) order and with the same values, so every score is the same bits; only where the
lists lie in memory differs, and cells left without a valid voxel keep an empty list (a point
there scores nothing either way). Entries a changed list leaves behind are dropped by a full
rebuild once they outnumber the live ones, and a full rebuild also follows any change the log
cannot describe (restored Gaussians) or that it no longer holds.

The arrays handed out are updated in place by the next update: they are for the alignment
that asked for them, not to be kept across a change of the map.
"""

from __future__ import annotations

import weakref

import numpy as np

from v2imap.maps import _kernels as K
from v2imap.maps.voxel_gaussians import VoxelLevel

__all__ = ["GridLists", "grid_lists_arrays"]


def _pow2(n: int) -> int:
    size = 64
    while size < n:
        size *= 2
    return size


class GridLists:
    """The score kernels' arrays (``_reference.grid_arrays``' layout) of K grids of one
    resolution for one neighbour search, updated from the levels' change logs.

    The levels are passed to every call rather than kept (the cache holding this object is
    keyed weakly by the first of them)."""

    def __init__(self, levels: list[VoxelLevel], search: str) -> None:
        self.offsets = K.OFFSETS[search]
        self.tick = 0
        self._rebuild(levels)

    # -- a full build -------------------------------------------------------------------
    def _rebuild(self, levels: list[VoxelLevel]) -> None:
        nk = self.offsets.shape[0]
        for lvl in levels:
            lvl.valid  # noqa: B018 (derives the Gaussians changed since the last use)
        nvalid = [int(lvl._valid[: lvl.n_voxels].sum()) for lvl in levels]
        # load at most a half: a grid's cells are at most its valid voxels times the offsets
        sizes = [_pow2(2 * max(n * nk, 1)) for n in nvalid]
        self.sizes = np.array(sizes, dtype=np.int64)
        self.table_start = np.zeros(len(levels) + 1, dtype=np.int64)
        self.table_start[1:] = np.cumsum(sizes)
        self.cell_keys = np.full(int(self.table_start[-1]), -1, dtype=np.int64)
        self.cell_vals = np.full(int(self.table_start[-1]), -1, dtype=np.int32)
        self.origins = np.ascontiguousarray(np.stack([lvl.origin for lvl in levels]))
        # each valid voxel is in the lists of as many cells as there are offsets
        entries = max(sum(nvalid) * nk, 1)
        self.start = np.zeros(entries + 2, dtype=np.int64)
        self.stamp = np.full(entries + 1, -1, dtype=np.int64)
        self.gauss = np.empty((entries, 9))
        self.nc = self.nl = self.live = 0
        self.used = [0] * len(levels)
        self.pos = [0] * len(levels)
        self.tick += 1
        for g, lvl in enumerate(levels):
            self.pos[g] = lvl._log_base + len(lvl._log)
            ids = np.flatnonzero(lvl._valid[: lvl.n_voxels]).astype(np.int64)
            if not self._update(g, lvl, ids):
                raise AssertionError("a full build of the neighbour lists ran out of table room")

    # -- an update ----------------------------------------------------------------------
    def _update(self, g: int, lvl: VoxelLevel, ids: np.ndarray) -> bool:
        """Bring grid ``g``'s cells around ``ids`` up to date; False when its table is too
        full (the caller rebuilds)."""
        while True:
            nc, nl, used, live, status = K.update_cell_lists(
                ids, lvl.ijk, lvl._valid, lvl._means, lvl._icov, lvl.table_keys, lvl.table_vals,
                self.offsets, self.cell_keys, self.cell_vals, int(self.table_start[g]),
                int(self.sizes[g]), self.start, self.gauss, self.stamp, self.tick, self.nc,
                self.nl, self.used[g], self.live)
            self.nc, self.nl, self.used[g], self.live = int(nc), int(nl), int(used), int(live)
            if status == 0:
                return True
            if status == 2:
                return False
            self._grow(len(ids) * self.offsets.shape[0])

    def _grow(self, more: int) -> None:
        n = max(2 * self.start.shape[0], self.start.shape[0] + more)
        start = np.zeros(n, dtype=np.int64)
        start[: self.nc + 1] = self.start[: self.nc + 1]
        stamp = np.full(n, -1, dtype=np.int64)
        stamp[: self.nc] = self.stamp[: self.nc]
        self.start, self.stamp = start, stamp
        m = max(2 * self.gauss.shape[0], self.gauss.shape[0] + more * self.offsets.shape[0])
        gauss = np.empty((m, 9))
        gauss[: self.nl] = self.gauss[: self.nl]
        self.gauss = gauss

    def arrays(self, levels: list[VoxelLevel]) -> tuple:
        """(origins, table_start, cell_keys, cell_vals, start, gauss) of the levels as they
        are now: the score kernels' grid arguments."""
        self.tick += 1
        changes = []
        for g, lvl in enumerate(levels):
            lvl.valid  # noqa: B018 (derives the Gaussians changed since the last use)
            done = self.pos[g] - lvl._log_base
            log = lvl._log[done:] if done >= 0 else [None]
            if any(e is None for e in log):
                self._rebuild(levels)
                return self._views()
            changes.append(log)
            self.pos[g] = lvl._log_base + len(lvl._log)
        for g, (lvl, log) in enumerate(zip(levels, changes, strict=True)):
            if not log:
                continue
            ids = log[0] if len(log) == 1 else np.unique(np.concatenate(log))
            if not self._update(g, lvl, np.ascontiguousarray(ids, dtype=np.int64)):
                self._rebuild(levels)
                return self._views()
        if self.nl > 2 * self.live + 65536:  # mostly entries no cell refers to any more
            self._rebuild(levels)
        return self._views()

    def _views(self) -> tuple:
        return (self.origins, self.table_start, self.cell_keys, self.cell_vals,
                self.start[: self.nc + 1], self.gauss[: self.nl])


# per first grid's level: {(search, the other grids' levels): GridLists}
_LISTS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def grid_lists_arrays(levels: list[VoxelLevel], search: str) -> tuple:
    """The score kernels' grid arguments of ``levels`` (the first is the map's own grid) for
    one neighbour search, from their :class:`GridLists`, made on first use and updated on
    later ones."""
    per = _LISTS.setdefault(levels[0], {})
    key = (search, tuple(id(lvl) for lvl in levels[1:]))
    lists = per.get(key)
    if lists is None:
        per[key] = GridLists(levels, search)
        return per[key]._views()
    return lists.arrays(levels)
