"""Geodesic error, symmetric-allowed error, geodesic cache, PCK."""

from __future__ import annotations

import numpy as np
import pytest
import torch

import torch_fmaps.metrics as metrics
from torch_fmaps import TriangleMesh
from torch_fmaps.metrics import (
    EvaluationError,
    GeodesicCache,
    evaluate_map,
    geodesic_errors,
    pck_auc,
    pck_curve,
    pck_thresholds,
)


def grid(n: int, size: float = 1.0) -> TriangleMesh:
    """Flat ``n × n`` grid on ``[0, size]²``: geodesics are Euclidean distances."""
    xs = torch.linspace(0.0, size, n, dtype=torch.float64)
    yy, xx = torch.meshgrid(xs, xs, indexing="ij")
    verts = torch.stack([xx.flatten(), yy.flatten(), torch.zeros(n * n, dtype=torch.float64)], dim=1)
    faces = []
    for i in range(n - 1):
        for j in range(n - 1):
            a = i * n + j
            faces += [[a, a + 1, a + n + 1], [a, a + n + 1, a + n]]
    return TriangleMesh(verts, torch.tensor(faces), name=f"grid{n}")


class EuclideanRows:
    """Exact geodesics of a flat convex mesh (a :class:`GeodesicDistances` provider)."""

    def distances(self, mesh: TriangleMesh, sources: torch.Tensor, targets: torch.Tensor) -> torch.Tensor:
        return (mesh.verts[sources] - mesh.verts[targets]).norm(dim=1)


@pytest.fixture
def square() -> TriangleMesh:
    """Unit square of two triangles: vertices (0,0), (1,0), (1,1), (0,1); area 1."""
    verts = torch.tensor([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], dtype=torch.float64)
    return TriangleMesh(verts, torch.tensor([[0, 1, 2], [0, 2, 3]]), name="square")


# ------------------------------------------------------------------ errors (closed form)
def test_perfect_map_has_zero_error(square):
    gt = torch.arange(4)
    err = geodesic_errors(torch.arange(4), square, gt, gt, geodesics=EuclideanRows())
    assert torch.equal(err, torch.zeros(4, dtype=torch.float64))


def test_error_is_distance_over_sqrt_area(square):
    # y is x relabelled: y vertex j is x vertex gt_x[i] where gt_y[i] = j.
    gt_x = torch.tensor([0, 1, 2, 3])
    gt_y = torch.tensor([2, 0, 3, 1])
    p2p_yx = torch.empty(4, dtype=torch.int64)
    p2p_yx[gt_y] = gt_x
    p2p_yx[gt_y[0]] = 2  # row 0: truth is x vertex 0, map says 2 -> diagonal, sqrt(2)
    p2p_yx[gt_y[1]] = 0  # row 1: truth 1, map says 0 -> edge, 1
    err = geodesic_errors(p2p_yx, square, gt_x, gt_y, geodesics=EuclideanRows())
    assert torch.allclose(err, torch.tensor([2**0.5, 1.0, 0.0, 0.0], dtype=torch.float64))
    scaled = square.scaled(3.0)  # distances ×3, sqrt(area) ×3: same normalised error
    err3 = geodesic_errors(p2p_yx, scaled, gt_x, gt_y, geodesics=EuclideanRows())
    assert torch.allclose(err3, err)
    result = evaluate_map(p2p_yx, square, gt_x, gt_y, geodesics=EuclideanRows())
    assert result.strict_x100 == pytest.approx(100 * (2**0.5 + 1) / 4)
    assert result.symmetric is None and result.symmetric_x100 is None


def test_symmetric_error_allows_the_mirrored_map(square):
    gt = torch.arange(4)
    mirror = torch.tensor([1, 0, 3, 2])  # x ↦ 1 - x
    p2p_yx = mirror.clone()  # the map is the mirror image of the truth
    result = evaluate_map(p2p_yx, square, gt, gt, sym_gt_x=mirror, geodesics=EuclideanRows())
    assert torch.allclose(result.strict, torch.ones(4, dtype=torch.float64))
    assert torch.equal(result.symmetric, torch.zeros(4, dtype=torch.float64))
    assert result.symmetric_x100 == 0.0 and result.strict_x100 == pytest.approx(100.0)
    combined = geodesic_errors(p2p_yx, square, gt, gt, sym_gt_x=mirror, geodesics=EuclideanRows())
    assert torch.equal(combined, result.symmetric)


def test_symmetric_error_never_exceeds_strict(square):
    g = torch.Generator().manual_seed(0)
    gt = torch.arange(4)
    for _ in range(5):
        p2p = torch.randint(0, 4, (4,), generator=g)
        r = evaluate_map(p2p, square, gt, gt, sym_gt_x=torch.tensor([1, 0, 3, 2]), geodesics=EuclideanRows())
        assert bool((r.symmetric <= r.strict).all())


def test_repeated_ground_truth_rows(square):
    # TOSCA_r wolves repeat vertices in their .vts: each row still counts once.
    gt_x = torch.tensor([0, 0, 2, 2])
    gt_y = torch.tensor([1, 1, 3, 3])
    p2p_yx = torch.tensor([0, 1, 0, 2])  # y1 -> x1 (truth x0, error 1); y3 -> x2 (exact)
    err = geodesic_errors(p2p_yx, square, gt_x, gt_y, geodesics=EuclideanRows())
    assert torch.allclose(err, torch.tensor([1.0, 1.0, 0.0, 0.0], dtype=torch.float64))


def test_bad_inputs_are_refused(square):
    gt = torch.arange(4)
    with pytest.raises(EvaluationError, match="p2p_xy"):
        geodesic_errors(torch.arange(3), square, gt, gt, geodesics=EuclideanRows())
    with pytest.raises(EvaluationError, match="same ground truth|share"):
        geodesic_errors(torch.arange(4), square, gt, gt[:3], geodesics=EuclideanRows())
    with pytest.raises(EvaluationError, match="source x"):
        geodesic_errors(torch.tensor([0, 1, 2, 7]), square, gt, gt, geodesics=EuclideanRows())
    with pytest.raises(EvaluationError, match="integer"):
        geodesic_errors(torch.zeros(4), square, gt, gt, geodesics=EuclideanRows())


# ------------------------------------------------------------------ heat-method geodesics
def test_heat_geodesics_close_to_exact_on_flat_grid():
    mesh = grid(21)
    sources = torch.tensor([0, 220, 440])
    dist = GeodesicCache().rows(mesh, sources)
    exact = torch.cdist(mesh.verts[sources], mesh.verts)
    assert dist.shape == (3, mesh.n_verts)
    assert float((dist - exact).abs().max()) < 0.05  # domain size 1
    assert float((dist - exact).abs().mean()) < 0.015


def test_geodesic_cache_memory_disk_and_extension(tmp_path, monkeypatch):
    mesh = grid(9)
    calls = []
    real = metrics.heat_geodesic_rows

    def counting(mesh_, sources, **kw):
        calls.append(sources.tolist())
        return real(mesh_, sources, **kw)

    monkeypatch.setattr(metrics, "heat_geodesic_rows", counting)
    cache = GeodesicCache(tmp_path)
    first = cache.rows(mesh, torch.tensor([5, 3, 5]))
    assert calls == [[3, 5]]  # unique sources only
    assert torch.equal(first[0], first[2])
    cache.rows(mesh, torch.tensor([3]))
    assert len(calls) == 1  # memory hit
    both = cache.rows(mesh, torch.tensor([7, 3]))
    assert calls[-1] == [7]  # only the new source
    assert torch.equal(both[1], first[1])
    fresh = GeodesicCache(tmp_path)  # new process: from disk
    again = fresh.rows(mesh, torch.tensor([3, 5, 7]))
    assert len(calls) == 2
    assert torch.equal(again[0], first[1])
    assert len(list(tmp_path.glob("geodesic-*.npz"))) == 1


def test_cache_distances_are_entries_of_rows_and_sym_costs_one_solve(monkeypatch):
    mesh = grid(9)
    cache = GeodesicCache()
    src, dst = torch.tensor([4, 0, 4, 80]), torch.tensor([1, 2, 3, 40])
    rows = cache.rows(mesh, src)
    assert torch.equal(cache.distances(mesh, src, dst), rows[torch.arange(4), dst])
    calls = []
    real = metrics.heat_geodesic_rows
    monkeypatch.setattr(metrics, "heat_geodesic_rows", lambda m, s, **kw: calls.append(1) or real(m, s, **kw))
    gt = torch.arange(0, 81, 5)
    evaluate_map(torch.arange(81), mesh, gt, gt, sym_gt_x=80 - gt, geodesics=GeodesicCache())
    assert len(calls) == 1


@pytest.mark.parametrize("workers", [1, pytest.param(2, marks=pytest.mark.slow)])  # spawn: ~3-8 s
def test_precompute_fills_the_disk_cache(tmp_path, workers, monkeypatch):
    meshes = [grid(5), grid(6)]
    GeodesicCache(tmp_path).precompute([(m, torch.tensor([0, 3, 3])) for m in meshes], workers=workers)
    assert len(list(tmp_path.glob("geodesic-*.npz"))) == 2
    monkeypatch.setattr(metrics, "heat_geodesic_rows", lambda *a, **k: pytest.fail("not cached"))
    cache = GeodesicCache(tmp_path)
    for m in meshes:
        assert cache.rows(m, torch.tensor([3, 0])).shape == (2, m.n_verts)
    with pytest.raises(EvaluationError, match="cache_dir"):
        GeodesicCache().precompute([(meshes[0], torch.tensor([0]))])


def test_corrupt_geodesic_cache_entry_is_recomputed(tmp_path):
    mesh = grid(7)
    expected = GeodesicCache(tmp_path).rows(mesh, torch.tensor([0, 4]))
    (entry,) = tmp_path.glob("geodesic-*.npz")
    entry.write_bytes(b"not a zip file")
    with pytest.warns(UserWarning, match="corrupt"):
        got = GeodesicCache(tmp_path).rows(mesh, torch.tensor([0, 4]))
    assert torch.allclose(got, expected)


def test_geodesic_sources_out_of_range(square):
    with pytest.raises(EvaluationError, match="4 vertices"):
        GeodesicCache().rows(square, torch.tensor([4]))


def test_geodesic_cache_drops_least_recently_used_shapes():
    cache = GeodesicCache(max_shapes_in_memory=1)
    cache.rows(grid(5), torch.tensor([0]))
    cache.rows(grid(6), torch.tensor([0]))
    assert len(cache._memory) == 1


# ------------------------------------------------------------------ PCK
def test_pck_curve_counts_errors_at_or_below_threshold():
    errors = torch.tensor([0.0, 0.1, 0.2, 0.3])
    thresholds, fractions = pck_curve(errors, torch.tensor([0.0, 0.1, 0.15, 0.25]))
    assert torch.allclose(fractions, torch.tensor([0.25, 0.5, 0.5, 0.75], dtype=torch.float64))
    assert thresholds.dtype == torch.float64


def test_pck_defaults_and_auc():
    thresholds = pck_thresholds()
    assert thresholds[0] == 0 and thresholds[-1] == pytest.approx(0.25) and thresholds.numel() == 101
    t, f = pck_curve(torch.zeros(10))
    assert pck_auc(t, f) == pytest.approx(1.0)
    t, f = pck_curve(torch.full((10,), 0.3))
    assert pck_auc(t, f) == 0.0
    # errors uniform on [0, 0.25]: the curve is the diagonal, AUC 1/2
    t, f = pck_curve(torch.linspace(0, 0.25, 100_001))
    assert pck_auc(t, f) == pytest.approx(0.5, abs=1e-3)
    assert bool((f[1:] >= f[:-1]).all())


def test_pck_pools_several_pairs_and_refuses_empty():
    t, f = pck_curve(torch.tensor([[0.0, 1.0], [0.0, 0.0]]), torch.tensor([0.0, 0.5]))
    assert torch.allclose(f, torch.tensor([0.75, 0.75], dtype=torch.float64))
    with pytest.raises(EvaluationError):
        pck_curve(torch.zeros(0))
    with pytest.raises(EvaluationError):
        pck_auc(torch.tensor([0.1]), torch.tensor([1.0]))


# ------------------------------------------------------------------ real data
def test_tosca_pair_identity_and_mirror(data_dir):
    from torch_fmaps.data import ShapeDataset

    ds = ShapeDataset(data_dir / "TOSCA_r")
    name = "cat0"
    mesh, gt, sym = ds.mesh(name), ds.gt(name), ds.sym_gt(name)
    sub = torch.arange(0, gt.numel(), 50)  # 100 rows keep the test fast
    gt, sym = gt[sub], sym[sub]
    identity = torch.arange(mesh.n_verts)
    cache = GeodesicCache()
    r = evaluate_map(identity, mesh, gt, gt, sym_gt_x=sym, geodesics=cache)
    assert r.strict_x100 == pytest.approx(0.0, abs=1e-3)
    mirror = identity.clone()
    mirror[gt] = sym  # send every ground-truth point to its mirror image
    r = evaluate_map(mirror, mesh, gt, gt, sym_gt_x=sym, geodesics=cache)
    assert r.symmetric_x100 == pytest.approx(0.0, abs=1e-3)
    assert r.strict_x100 > 5.0
    assert np.isfinite(r.strict_x100)


def test_side_swap_rate_counts_lateral_vertices_sent_to_the_other_side():
    """On an icosphere (symmetric under x -> -x) with sides sign(x): the identity swaps nothing,
    the mirror map swaps every lateral vertex, and a map mirrored on one side only swaps that side."""
    from conftest import icosphere

    from torch_fmaps.metrics import side_swap_rate

    verts = icosphere(2).verts
    side = torch.sign(torch.where(verts[:, 0].abs() < 1e-9, torch.zeros(()), verts[:, 0])).long()
    mirror = torch.cdist(verts * torch.tensor([-1.0, 1.0, 1.0], dtype=verts.dtype), verts).argmin(1)
    identity = torch.arange(len(verts))
    n_left, n_lateral = int((side < 0).sum()), int((side != 0).sum())
    assert 0 < n_left < n_lateral and n_lateral < len(verts)  # some midline vertices
    assert side_swap_rate(identity, side, side) == 0.0
    assert side_swap_rate(mirror, side, side) == 1.0
    half = torch.where(side < 0, mirror, identity)  # the left side lands on the right
    assert side_swap_rate(half, side, side) == pytest.approx(n_left / n_lateral)
    with pytest.raises(metrics.EvaluationError, match="no vertex of y has a side label"):
        side_swap_rate(identity, side, torch.zeros_like(side))
    with pytest.raises(metrics.EvaluationError, match="one entry per vertex of y"):
        side_swap_rate(identity[:-1], side, side)


def test_distances_stream_beyond_the_cache_budget(monkeypatch):
    """Above MAX_CACHED_ENTRIES the distances are streamed (no rows kept) and equal the cached ones."""
    mesh = grid(9)
    src = torch.tensor([4, 0, 4, 80, 17, 17])
    dst = torch.tensor([1, 2, 3, 40, 17, 60])
    cached = GeodesicCache().distances(mesh, src, dst)
    monkeypatch.setattr(metrics, "MAX_CACHED_ENTRIES", 10)
    cache = GeodesicCache()
    streamed = cache.distances(mesh, src, dst)
    assert torch.allclose(streamed, cached, atol=1e-6)  # the cache stores float32 rows
    assert streamed[4] == 0.0 and not cache._memory  # nothing was cached
    with pytest.raises(EvaluationError, match="sources span"):
        cache.distances(mesh, torch.tensor([0, 81]), torch.tensor([0, 0]))
