"""The map builder's hot loops against their numpy twins: carving (with voxels beyond the
farthest return), grouped voxel probes, and the voxel-row grouping of the NDT target."""

from __future__ import annotations

import numpy as np

from v2imap.core.geometry import T_from_xyzrpy, invert_T
from v2imap.maps.dynamic import DynamicConfig, VoxelOccupancy, carve_misses, range_image
from v2imap.maps.voxel_gaussians import _unique_rows, pack_ijk_limit


def _store(backend: str, rng: np.random.Generator) -> VoxelOccupancy:
    occ = VoxelOccupancy(0.2, backend=backend, capacity=64)
    pts = rng.uniform(-60, 60, (20000, 3))
    pts[:, 2] = rng.uniform(-2, 4, len(pts))
    occ.integrate(pts, None, 0)
    return occ


def test_carve_kernel_equals_numpy_twin_beyond_the_farthest_return():
    rng = np.random.default_rng(3)
    occ = _store("numba", rng)
    # the scan reaches 25 m: most voxels lie beyond its farthest return
    scan = rng.uniform(-1, 1, (8000, 3))
    scan *= (rng.uniform(3, 25, len(scan)) / np.linalg.norm(scan, axis=1))[:, None]
    T = T_from_xyzrpy(1.0, -2.0, 0.5, 0.01, -0.02, 0.3)
    opts = DynamicConfig()
    for backend in ("numba", "numpy"):
        img, el_min = range_image(scan, backend=backend)
        masks = [carve_misses(occ.centroids(), invert_T(T), img, el_min, voxel=0.2, options=opts,
                              backend=b) for b in ("numba", "numpy")]
        np.testing.assert_array_equal(masks[0], masks[1])
        assert masks[0].any() and not masks[0].all()


def test_carving_by_blocks_counts_the_misses_of_every_voxel_tested(monkeypatch):
    """Blocks of voxels behind nearer returns, beyond the farthest one or outside the image's
    rows are skipped whole; the voxels added since the block index are tested one by one:
    the misses are those of the twin, frame after frame, from near and far poses."""
    from v2imap.maps import dynamic

    monkeypatch.setattr(dynamic, "_BLOCK_MIN_SKIPPED", 0.0)  # the blocks every frame
    rng = np.random.default_rng(8)
    a = VoxelOccupancy(0.2, backend="numba", capacity=64)
    b = VoxelOccupancy(0.2, backend="numpy", capacity=64)
    # a street: ground, two facades, a box in front of one; a ring sensor driving along it
    g = rng.uniform([-60, -8, -0.05], [60, 8, 0.05], (30000, 3))
    walls = rng.uniform([-60, -8, 0], [60, 8, 12], (30000, 3))
    walls[:, 1] = np.where(walls[:, 1] > 0, 8.0, -8.0) + rng.normal(0, 0.03, len(walls))
    box = rng.uniform([5, 2, 0], [9, 4, 2], (3000, 3))
    world = np.vstack([g, walls, box])
    opts = DynamicConfig()
    az = np.linspace(-np.pi, np.pi, 1800, endpoint=False)
    el = np.radians(np.arange(-15, 16, 2.0))
    for f in range(8):
        T = T_from_xyzrpy(-40.0 + 12.0 * f, 0.5, 1.8, 0.01, -0.01, 0.05 * f)
        pts = (world - T[:3, 3]) @ T[:3, :3]  # sensor frame
        r = np.linalg.norm(pts, axis=1)
        # the first returns along a 16-ring pattern: the nearest point per (ring, azimuth)
        e = np.arcsin(pts[:, 2] / r)
        ring = np.abs(e[:, None] - el[None, :]).argmin(1)
        cell = ring * len(az) + np.floor((np.arctan2(pts[:, 1], pts[:, 0]) + np.pi)
                                         / (2 * np.pi) * len(az)).astype(int)
        near = (np.abs(e - el[ring]) < np.radians(0.3)) & (r < 70)
        order = np.lexsort((r[near], cell[near]))
        first = np.unique(cell[near][order], return_index=True)[1]
        scan = pts[near][order][first]
        if f % 3 == 2:  # the box drove off
            world = world[~((world[:, 0] > 5) & (world[:, 0] < 9) & (world[:, 2] > 0.2))]
        local = scan @ T[:3, :3].T + T[:3, 3]
        a.integrate(local, None, f)
        b.integrate(local, None, f)
        assert a.carve(scan, T, f, opts) == b.carve(scan, T, f, opts)
        ia, ib = np.argsort(a.keys[: a.n]), np.argsort(b.keys[: b.n])
        np.testing.assert_array_equal(a.misses[: a.n][ia], b.misses[: b.n][ib])
        np.testing.assert_array_equal(a.misses_since_hit[: a.n][ia], b.misses_since_hit[: b.n][ib])
    assert a._blocks is not None and 0 < a._blocks[3] < a.n and a._plain_carves == 0
    assert a.misses[: a.n].sum() > 100


def test_probe_groups_kernel_equals_numpy_twin():
    rng = np.random.default_rng(4)
    a = _store("numba", rng)
    b = VoxelOccupancy.from_state(a.state(), backend="numpy")
    base = np.column_stack([np.floor(rng.uniform(-30, 30, (300, 2)) / 2.0) * 2.0,
                            rng.uniform(-2, 4, 300)])
    g1 = (np.arange(10) + 0.5) * 0.2
    gx, gy, gz = np.meshgrid(g1, g1, np.linspace(-0.3, 0.3, 4), indexing="ij")
    probe = np.column_stack([gx.ravel(), gy.ravel(), gz.ravel()])
    ga, va = a.probe_groups(base, probe)
    gb, vb = b.probe_groups(base, probe)
    assert len(ga) > 100
    np.testing.assert_array_equal(ga, gb)
    np.testing.assert_array_equal(a.keys[va], b.keys[vb])
    # the kernel's own order: by group, then voxel, each pair once
    np.testing.assert_array_equal(ga, a._probe_groups_numpy(base, probe)[0])
    np.testing.assert_array_equal(va, a._probe_groups_numpy(base, probe)[1])


def test_unique_rows_is_numpy_unique_over_rows():
    rng = np.random.default_rng(5)
    ijk = rng.integers(-40, 40, (5000, 3))
    lim = pack_ijk_limit
    ijk[:6] = [[-lim, lim - 1, 0], [lim - 1, -lim, -lim], [0, 0, lim - 1], [-1, -1, -1],
               [-lim, -lim, -lim], [lim - 1, lim - 1, lim - 1]]
    u, inv = _unique_rows(ijk)
    u0, inv0 = np.unique(ijk, axis=0, return_inverse=True)
    np.testing.assert_array_equal(u, u0)
    np.testing.assert_array_equal(inv, inv0.reshape(-1))


def test_carve_kernels_on_a_ring_scan_equal_numpy_twin():
    """A sparse multi-beam sweep (16 rings 2 deg apart) fills few rows of the range image: the
    rows without a return are skipped, and the store's one-pass kernel counts the same misses
    as the twin."""
    from v2imap.maps.dynamic import _kernels

    rng = np.random.default_rng(6)
    az = rng.uniform(-np.pi, np.pi, 20000)
    el = np.radians(rng.integers(-15, 16, len(az)) // 2 * 2.0)
    rr = rng.uniform(3, 40, len(az))
    scan = np.column_stack([rr * np.cos(el) * np.cos(az), rr * np.cos(el) * np.sin(az), rr * np.sin(el)])
    T = T_from_xyzrpy(0.5, 1.0, 0.2, 0.0, 0.01, -0.4)
    a = _store("numba", rng)
    b = VoxelOccupancy.from_state(a.state(), backend="numpy")
    opts = DynamicConfig()
    img, el_min = range_image(scan)
    cen = a.centroids()
    skip = np.zeros(len(cen), dtype=bool)
    skip[::7] = True
    masks = [carve_misses(cen, invert_T(T), img, el_min, voxel=0.2, options=opts, skip=skip,
                          backend=k) for k in ("numba", "numpy")]
    np.testing.assert_array_equal(masks[0], masks[1])
    assert masks[0].sum() > 100
    assert a.carve(scan, T, 0, opts) == b.carve(scan, T, 0, opts) == 0  # all hit this frame
    assert a.carve(scan, T, 1, opts) == b.carve(scan, T, 1, opts) > 100
    np.testing.assert_array_equal(a.misses[: a.n], b.misses[: b.n])
    np.testing.assert_array_equal(a.misses_since_hit[: a.n], b.misses_since_hit[: b.n])
    assert _kernels().carve_store.__name__ == "carve_store"


def test_probe_grid_groups_equals_probe_groups():
    rng = np.random.default_rng(7)
    a = _store("numba", rng)
    b = VoxelOccupancy.from_state(a.state(), backend="numpy")
    base = np.column_stack([np.floor(rng.uniform(-30, 30, (300, 2)) / 2.0) * 2.0,
                            rng.uniform(-2, 4, 300)])
    g1 = (np.arange(10) + 0.5) * 0.2
    gz = np.linspace(-0.05, 0.05, 2)
    gx, gy, gzz = np.meshgrid(g1, g1, gz, indexing="ij")
    probe = np.column_stack([gx.ravel(), gy.ravel(), gzz.ravel()])
    want = a.probe_groups(base, probe)
    assert len(want[0]) > 30
    for occ in (a, b):
        g, v = occ.probe_grid_groups(base, g1, g1, gz)
        np.testing.assert_array_equal(g, want[0])
        np.testing.assert_array_equal(occ.keys[v], a.keys[want[1]])


def test_ground_kernels_equal_numpy_twins():
    from v2imap.maps.mapping.ground import _frame_columns, ground_mask

    rng = np.random.default_rng(8)
    pts = np.column_stack([rng.uniform(-40, 40, (20000, 2)), rng.normal(-1.7, 0.3, 20000)])
    pts[:50] = pts[50]  # repeated points
    np.testing.assert_array_equal(ground_mask(pts), ground_mask(pts, backend="numpy"))
    got, want = _frame_columns(pts, 2.0), _frame_columns(pts, 2.0, backend="numpy")
    for x, y in zip(got, want, strict=True):
        assert x.dtype == y.dtype
        np.testing.assert_array_equal(x, y)


def test_voxel_centroids_kernel_equals_numpy_twin():
    from v2imap.core.pointcloud import voxel_centroids as twin
    from v2imap.maps.voxel_filter import voxel_centroids

    rng = np.random.default_rng(9)
    for n, scale, offset in ((1, 1.0, 0.0), (9000, 30.0, 0.0), (9000, 30.0, 4e5), (3000, 0.3, -7.1)):
        p = rng.normal(size=(n, 3)) * scale + offset
        p[: n // 3] = p[0]
        for voxel in (0.2, 0.4):
            got, want = voxel_centroids(p, voxel), twin(p, voxel)[0]
            assert got.dtype == want.dtype
            np.testing.assert_array_equal(got, want)
    np.testing.assert_array_equal(voxel_centroids(p.astype(np.float32), 0.2),
                                  twin(p.astype(np.float32), 0.2)[0])


def test_gaussians_derived_on_use_equal_derived_after_every_addition():
    """A level's Gaussians are derived when first used after a change: the same bits as
    deriving them after every addition, line voxels (whose Gaussian depends on their block)
    included."""
    from v2imap.maps.ndt import NdtConfig, NdtMap

    rng = np.random.default_rng(10)
    ground = np.column_stack([rng.uniform(-20, 20, (6000, 2)), rng.normal(0.0, 0.01, 6000)])
    rings = [np.column_stack([r * np.cos(a), r * np.sin(a), np.full_like(a, 0.05)])
             for r in (5.0, 9.0, 14.0) for a in [rng.uniform(-np.pi, np.pi, 800)]]
    wall = np.column_stack([np.full(3000, 8.0), rng.uniform(-5, 5, 3000), rng.uniform(0, 3, 3000)])
    parts = np.array_split(np.vstack([ground, *rings, wall])[rng.permutation(6000 + 2400 + 3000)], 6)
    opts = NdtConfig()
    maps = [NdtMap.build(parts[0], 1.0, overlapping_grids=1) for _ in range(2)]
    eager = maps[0].level_for(1.0, opts)
    lazy = maps[1].level_for(1.0, opts)
    for p in parts[1:]:
        for m in maps:
            m.add_points(p)
        eager.valid  # noqa: B018 - derived now
    assert eager._line.any() and eager.num_gaussians > 100
    for name in ("valid", "means", "icov"):
        np.testing.assert_array_equal(getattr(lazy, name)[: lazy.n_voxels],
                                      getattr(eager, name)[: eager.n_voxels])


def test_range_image_and_established_background_equal_numpy_twins():
    rng = np.random.default_rng(11)
    scan = rng.normal(size=(5000, 3)) * [20.0, 20.0, 2.0]
    scan[:3] = [[0.0, 0.0, 0.0], [1e-9, 0.0, 0.0], [0.0, 0.0, 5.0]]  # at the origin, straight up
    imgs = [range_image(scan, backend=b) for b in ("numba", "numpy")]
    assert imgs[0][1] == imgs[1][1]
    np.testing.assert_array_equal(imgs[0][0], imgs[1][0])
    a = _store("numba", rng)
    background = rng.uniform(-20, 20, (4000, 3))
    for f in range(1, 6):  # background hit in every frame, traffic in one
        a.integrate(np.vstack([background, rng.uniform(-20, 20, (500, 3))]), None, f)
    a.misses_since_hit[: a.n : 5] = 1  # and some seen through since
    b = VoxelOccupancy.from_state(a.state(), backend="numpy")
    probe = np.vstack([background[:3000], rng.uniform(-25, 25, (3000, 3))])
    got, want = a.established(probe, 6), b.established(probe, 6)
    np.testing.assert_array_equal(got, want)
    assert 0 < got.sum() < len(got)


def test_grid_group_heights_equal_numpy_twin():
    rng = np.random.default_rng(12)
    a = VoxelOccupancy(0.2, capacity=64)
    ground = np.column_stack([rng.uniform(-30, 30, (40000, 2)), rng.normal(-1.7, 0.03, 40000)])
    a.integrate(ground, None, 0)
    b = VoxelOccupancy.from_state(a.state(), backend="numpy")
    base = np.column_stack([np.floor(rng.uniform(-30, 30, (300, 2)) / 2.0) * 2.0,
                            rng.normal(-1.7, 0.03, 300)])
    g1 = (np.arange(10) + 0.5) * 0.2
    gz = np.linspace(-0.05, 0.05, 2)
    got, want = a.grid_group_heights(base, g1, g1, gz, 0.05), b.grid_group_heights(base, g1, g1, gz, 0.05)
    assert got[0].sum() > 1000
    for x, y in zip(got, want, strict=True):
        np.testing.assert_array_equal(x, y)


def test_block_sums_kernel_equals_numpy_twin():
    """The line-support block sums: the kernel's one pass against ``_moved_sums`` and
    ``_summed`` over the block voxels found by ``block_ids``."""
    from v2imap.maps import _kernels as K
    from v2imap.maps.ndt import NdtMap
    from v2imap.maps.voxel_gaussians import _moved_sums, _summed

    rng = np.random.default_rng(13)
    lvl = NdtMap.build(rng.uniform(-6, 6, (20000, 3)), 1.0, overlapping_grids=1).level(1.0)
    ids = rng.choice(lvl.n_voxels, 300, replace=False)
    q = np.ascontiguousarray(lvl.ijk[ids])
    block = K.block_ids(q, lvl.table_keys, lvl.table_vals, 1)
    rows, cols = np.nonzero(block >= 0)
    j = block[rows, cols]
    d = (lvl.ijk[j] - lvl.ijk[ids][rows]) * lvl.resolution
    nj = lvl.count[j].astype(float)
    want = _summed(rows, len(ids), nj, *_moved_sums(nj, lvl.sum[j], lvl.sxx[j], d))
    got = K.block_sums(q, lvl.table_keys, lvl.table_vals, 1, lvl.ijk, lvl.count, lvl.sum,
                       lvl.sxx, lvl.resolution)
    for x, y in zip(got, want, strict=True):
        np.testing.assert_array_equal(x, y)
    # the flagged voxels of the same blocks, in block order
    flag = (rng.random(lvl.n_voxels) < 0.3).astype(np.uint8)
    np.testing.assert_array_equal(K.flagged_block_ids(q, lvl.table_keys, lvl.table_vals, 1, flag),
                                  j[flag[j] != 0])


def test_level_point_sums_equal_numpy_path():
    """A voxel level's sums from the kernels (float64 (N, 3) points) and from the numpy path
    (any other array): the same voxels in the same order, the same bits."""
    from v2imap.maps.voxel_gaussians import VoxelLevel

    rng = np.random.default_rng(14)
    pts = rng.normal(size=(20000, 3)) * [30.0, 30.0, 3.0] + [1e4, -2e3, 5.0]
    pts[:2000] = pts[0]
    a = VoxelLevel(1.0, origin=(0.3183, 0.2718, 0.1414), line_ratio=0.1, line_support=1)
    b = VoxelLevel(1.0, origin=(0.3183, 0.2718, 0.1414), line_ratio=0.1, line_support=1)
    for part in np.array_split(pts, 3):
        ids_a = a.add_points(part)
        ids_b = b.add_points(part.astype(">f8"))  # not native float64: the numpy path
        np.testing.assert_array_equal(ids_a, ids_b)
    for name in ("ijk", "count", "sum", "sxx", "valid", "means", "icov"):
        np.testing.assert_array_equal(getattr(a, name)[: a.n_voxels], getattr(b, name)[: b.n_voxels])


def test_pack_keys_kernel_equals_numpy_twin_and_keeps_the_range_check():
    import pytest

    from v2imap.core.errors import InputError
    from v2imap.maps.dynamic import _BITS, _OFFSET, _kernels, pack_voxel_keys

    rng = np.random.default_rng(15)
    pts = rng.uniform(-2e4, 2e4, (5000, 3))
    keys, inside = _kernels().pack_keys(pts, 0.2, _OFFSET, _BITS)
    assert inside
    np.testing.assert_array_equal(keys, pack_voxel_keys(pts, 0.2))
    occ = VoxelOccupancy(0.2)
    with pytest.raises(InputError, match="km from the map origin"):
        occ.integrate(np.array([[1e6, 0.0, 0.0]]), None, 0)
    assert len(occ) == 0


def test_eigh3_equals_numpy_eigh_on_degenerate_matrices():
    """The kernels' 3×3 Jacobi eigen-decomposition against LAPACK's: random covariances and the
    degenerate ones voxels give (all zero, isotropic, planar, a line, two equal eigenvalues)."""
    from v2imap.maps._gaussian_kernels import eigh3

    rng = np.random.default_rng(12)
    X = rng.normal(size=(400, 3, 3)) * rng.uniform(1e-3, 1.0, (400, 1, 3))
    S = X @ X.transpose(0, 2, 1)
    R = np.linalg.qr(rng.normal(size=(100, 3, 3)))[0]
    S[:100] = R @ np.diag([1e-9, 1e-3, 1.0]) @ R.transpose(0, 2, 1)  # a plane
    S[100:200] = R @ np.diag([0.2, 0.2, 1.0]) @ R.transpose(0, 2, 1)  # two equal
    S[200:300] = R @ np.diag([1e-12, 1e-12, 4.0]) @ R.transpose(0, 2, 1)  # a line
    S[300], S[301] = 0.0, np.eye(3) * 0.3
    lam, vec, work = np.empty((len(S), 3)), np.empty((len(S), 3, 3)), np.empty((3, 3))
    for i in range(len(S)):
        eigh3(S[i], lam[i], vec[i], work)
    lam0 = np.linalg.eigh(S)[0]
    scale = np.maximum(np.abs(lam0).max(axis=1), 1e-300)
    assert (np.abs(lam - lam0).max(axis=1) / scale).max() < 1e-13
    assert np.all(np.diff(lam, axis=1) >= 0)
    np.testing.assert_allclose(vec.transpose(0, 2, 1) @ vec, np.broadcast_to(np.eye(3), S.shape),
                               atol=1e-13)
    rebuilt = np.einsum("nij,nj,nkj->nik", vec, lam, vec)
    assert (np.abs(rebuilt - S).max(axis=(1, 2)) / scale).max() < 1e-13


def test_gaussian_kernels_equal_numpy_twin():
    """The voxel Gaussians derived by the kernels against the numpy twin (LAPACK's eigh), with
    the line rule and line support, the edge-on rule and ndt_omp's covariance model, the
    sums added in several batches: the same voxels, Gaussians to round-off."""
    from v2imap.maps.voxel_gaussians import VoxelLevel

    rng = np.random.default_rng(13)
    ground = np.column_stack([rng.uniform(-20, 20, (8000, 2)), rng.normal(0.0, 0.01, 8000)])
    rings = [np.column_stack([r * np.cos(a), r * np.sin(a), np.full_like(a, 0.05)])
             for r in (5.0, 9.0, 14.0) for a in [rng.uniform(-np.pi, np.pi, 800)]]
    wall = np.column_stack([np.full(3000, 8.0), rng.uniform(-5, 5, 3000), rng.uniform(0, 3, 3000)])
    blob = rng.normal(size=(2000, 3)) * [1.5, 1.0, 0.6] + [-6.0, 4.0, 1.0]
    pts = np.vstack([ground, *rings, wall, blob])[rng.permutation(8000 + 2400 + 3000 + 2000)]
    settings = ({"line_ratio": 0.1, "line_support": 1},
                {"line_ratio": 0.1, "line_support": 1, "viewpoint": (0.0, 0.0, 1.5),
                 "edge_on_deg": 2.0},
                {"covariance_model": "ndt_omp"}, {})
    for kw in settings:
        levels = [VoxelLevel(1.0, origin=(0.3183, 0.2718, 0.1414), backend=b, **kw)
                  for b in ("numba", "numpy")]
        for part in np.array_split(pts, 4):
            for lvl in levels:
                lvl.add_points(part)
                lvl.valid  # noqa: B018 - derived now, the next batch re-derives its voxels
        a, b = levels
        n = a.n_voxels
        np.testing.assert_array_equal(a.valid[:n], b.valid[:n])
        np.testing.assert_array_equal(a._line[:n], b._line[:n])
        assert a.num_gaussians > 100, kw
        assert a._line[:n].any() == (kw.get("line_ratio", 0) > 0)
        ok = a.valid[:n] == 1
        np.testing.assert_allclose(a.means[:n][ok], b.means[:n][ok], rtol=0, atol=1e-12)
        scale = np.abs(b.icov[:n][ok]).max(axis=1, keepdims=True)
        assert (np.abs(a.icov[:n][ok] - b.icov[:n][ok]) / scale).max() < 1e-10, kw
    assert levels[0].coarsened(2).backend == "numba"
    assert VoxelLevel(1.0, backend="numpy").coarsened(2).backend == "numpy"


def test_grid_probes_find_voxels_stored_past_their_home_slot():
    # scattered voxels in small frames (the table stays near its full load): many keys sit
    # after a collision, off their home slot, and the batched table reads must follow those
    # chains as the single lookups do
    from v2imap.maps._dynamic_kernels import _slot

    rng = np.random.default_rng(3)
    a = VoxelOccupancy(0.2, capacity=64)
    pts = np.column_stack([rng.uniform(-8, 8, (30000, 2)), rng.uniform(-1.8, -1.6, 30000)])
    pts = np.vstack([pts, rng.uniform(-500, 500, (30000, 3))])[rng.permutation(60000)]
    for part in np.array_split(pts, 600):
        a.integrate(part, None, 0)
    home = np.array([_slot(k, a._table_bits) for k in a.keys[: a.n]])
    where = {int(k): s for s, k in enumerate(a._table_keys) if k >= 0}
    assert sum(where[int(k)] != h for k, h in zip(a.keys[: a.n], home, strict=True)) > 100
    base = np.column_stack([np.floor(rng.uniform(-8, 8, (200, 2)) / 2.0) * 2.0,
                            rng.uniform(-1.8, -1.6, 200)])
    g1 = (np.arange(10) + 0.5) * 0.2
    gz = np.linspace(-0.05, 0.05, 2)
    gx, gy, gzz = np.meshgrid(g1, g1, gz, indexing="ij")
    want = a.probe_groups(base, np.column_stack([gx.ravel(), gy.ravel(), gzz.ravel()]))
    got = a.probe_grid_groups(base, g1, g1, gz)
    assert len(want[0]) > 1000
    for x, y in zip(got, want, strict=True):
        np.testing.assert_array_equal(x, y)
