"""The score kernels' arrays of a growing NDT target (``_target_lists``): updated around the
changed voxels, they hold every cell's list of a full build, and score the same bits."""

from __future__ import annotations

import numpy as np
import pytest

from v2imap.maps import _reference as R
from v2imap.maps import _score_kernels as S
from v2imap.maps import _target_lists as TL
from v2imap.maps import voxel_gaussians as VG
from v2imap.maps.ndt import NdtMap, gauss_constants


def _cells(arrays) -> dict:
    """Per (grid, packed cell key) its list of gathered Gaussians; cells with an empty list
    are left out (a point there scores nothing, as in a cell that is not in the table)."""
    _, table_start, keys, vals, start, gauss = arrays
    out = {}
    for g in range(len(table_start) - 1):
        for slot in range(table_start[g], table_start[g + 1]):
            if keys[slot] != -1:
                c = vals[slot]
                if start[c + 1] > start[c]:
                    out[(g, int(keys[slot]))] = gauss[start[c]:start[c + 1]].copy()
    return out


def _full(levels, search):
    return R.grid_arrays([lvl.kernel_args(search) for lvl in levels])


def _cloud(rng, n, lo, hi):
    """Points on a ground patch and a wall in the box lo..hi, with scatter."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    p = lo + rng.random((n, 3)) * (hi - lo)
    p[: n // 2, 2] = lo[2] + 0.02 * rng.standard_normal(n // 2)
    p[n // 2: 3 * n // 4, 0] = lo[0] + 0.02 * rng.standard_normal(n // 4)
    return p


def _assert_same(inc, full, src):
    a, b = _cells(inc), _cells(full)
    assert a.keys() == b.keys()
    for k in a:
        assert np.array_equal(a[k], b[k]), k
    R, t = np.eye(3), np.array([0.05, -0.03, 0.02])
    d1, d2 = gauss_constants(1.0)
    for kern in (S.score_derivatives, S.score_metrics):
        x = kern(src, R, t, 1.0, 0.0, *inc, d1, d2)
        y = kern(src, R, t, 1.0, 0.0, *full, d1, d2)
        for u, v in zip(x, y, strict=True):
            assert np.array_equal(np.asarray(u), np.asarray(v))


@pytest.mark.parametrize("search", ["DIRECT1", "DIRECT7", "DIRECT26"])
@pytest.mark.parametrize("model", [{}, {"line_ratio": 0.1, "line_support": 1}],
                         ids=["map-model", "line-support"])
def test_updated_lists_equal_a_full_build(search, model):
    rng = np.random.default_rng(3)
    m = NdtMap.build(_cloud(rng, 6000, [0, 0, 0], [12, 10, 4]), 1.0, overlapping_grids=2)
    # with line support a line voxel's Gaussian changes with its block's sums
    levels = [m.level(1.0, **model), m.shifted[0].level(1.0, **model)]
    TL.grid_lists_arrays(levels, search)
    src = _cloud(rng, 3000, [-2, -2, 0], [30, 12, 4])
    for step in range(6):
        # overlapping and new ground: Gaussians change, voxels become valid, new cells appear
        m.add_points(_cloud(rng, 2500, [3 * step, 0, 0], [3 * step + 10, 10, 4]))
        inc = TL.grid_lists_arrays(levels, search)
        _assert_same(inc, _full(levels, search), src)


def test_updates_survive_growth_compaction_and_an_unknown_change(monkeypatch):
    rng = np.random.default_rng(4)
    m = NdtMap.build(_cloud(rng, 800, [0, 0, 0], [4, 4, 3]), 1.0, overlapping_grids=1)
    lvl = m.level(1.0)
    src = _cloud(rng, 2000, [-2, -2, 0], [40, 8, 3])
    first = TL.grid_lists_arrays([lvl], "DIRECT7")
    lists = TL._LISTS[lvl][("DIRECT7", ())]
    assert first[2] is lists.cell_keys
    for step in range(8):  # the map grows far beyond the first table and arrays
        m.add_points(_cloud(rng, 3000, [4 * step, 0, 0], [4 * step + 6, 8, 3]))
        _assert_same(TL.grid_lists_arrays([lvl], "DIRECT7"), _full([lvl], "DIRECT7"), src)
    # more derivations than the log keeps, between two uses: a full rebuild
    monkeypatch.setattr(VG, "_LOG_ENTRIES", 4)
    for step in range(6):
        m.add_points(_cloud(rng, 500, [step, 0, 0], [step + 3, 8, 3]))
        lvl.valid  # noqa: B018 (derive now: one log entry per addition)
    _assert_same(TL.grid_lists_arrays([lvl], "DIRECT7"), _full([lvl], "DIRECT7"), src)
    # restored Gaussians: any voxel may have changed
    lvl.valid = lvl.valid.copy()
    _assert_same(TL.grid_lists_arrays([lvl], "DIRECT7"), _full([lvl], "DIRECT7"), src)


def test_a_voxel_losing_its_gaussian_empties_its_cells():
    rng = np.random.default_rng(5)
    m = NdtMap.build(_cloud(rng, 3000, [0, 0, 0], [6, 6, 3]), 1.0, overlapping_grids=1)
    lvl = m.level(1.0)
    TL.grid_lists_arrays([lvl], "DIRECT26")
    # collinear points make their voxels' covariances degenerate in two directions: with the
    # line rule those voxels lose their Gaussians; here a fresh line-rule level of the same
    # sums, grown by a line of points along x through occupied voxels
    line = m.level(1.0, line_ratio=0.1)
    TL.grid_lists_arrays([line], "DIRECT26")
    before = int(line.valid[: line.n_voxels].sum())
    x = np.linspace(0.0, 6.0, 4000)
    m.add_points(np.stack([x, np.full_like(x, 2.5), np.full_like(x, 1.5)], axis=1))
    assert int(line.valid[: line.n_voxels].sum()) != before
    src = _cloud(rng, 2000, [-1, -1, 0], [7, 7, 3])
    _assert_same(TL.grid_lists_arrays([line], "DIRECT26"), _full([line], "DIRECT26"), src)
    _assert_same(TL.grid_lists_arrays([lvl], "DIRECT26"), _full([lvl], "DIRECT26"), src)
