"""Point maps <-> functional maps, nearest neighbours, ICP and ZoomOut."""

from __future__ import annotations

import pytest
import torch

from torch_fmaps import BasisError, SpectralBasis, TriangleMesh
from torch_fmaps.metrics import GeodesicCache, geodesic_errors
from torch_fmaps.pointwise import (
    EdgeLengths,
    MapError,
    SoftMap,
    farthest_point_sampling,
    fmap_to_p2p,
    icp_refine,
    knn,
    nearest_among,
    nearest_neighbour,
    nearest_orthogonal,
    p2p_to_fmap,
    polish,
    sinkhorn_soft_map,
    sinkhorn_zoomout,
    soft_map_to_fmap,
    spatial_neighbours,
    zoomout,
    zoomout_from_p2p,
    zoomout_sizes,
)
from torch_fmaps.pointwise.convert import pullback_fmap, repulled_fmap
from torch_fmaps.pointwise.nearest import candidate_scores
from torch_fmaps.pointwise.refine import _polish_both_ways, backward_rows, inverse_map, inverse_start

from conftest import bumpy_sphere, random_rotation

K = 40


@pytest.fixture(scope="module")
def iso_pair():
    """A bumpy sphere x and a vertex-permuted, rotated, translated copy y; ``perm`` is p2p_yx."""
    mesh_x = bumpy_sphere(3)
    perm = torch.randperm(mesh_x.n_verts, generator=torch.Generator().manual_seed(0))
    moved = mesh_x.permuted(perm)
    mesh_y = TriangleMesh(moved.verts @ random_rotation(1).T + torch.tensor([0.3, -1.0, 2.0], dtype=torch.float64),
                          moved.faces, name="moved")
    basis_x = SpectralBasis.from_mesh(mesh_x, K)
    basis_y = SpectralBasis.from_mesh(mesh_y, K)
    return mesh_x, mesh_y, basis_x, basis_y, perm


def noisy(C: torch.Tensor, scale: float, seed: int) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return C + scale * torch.randn(C.shape, generator=g, dtype=C.dtype)


# ------------------------------------------------------------------ nearest neighbours
@pytest.mark.parametrize("block_size", [1, 7, 64, None, 10_000])
def test_blocked_nearest_neighbour_matches_brute_force(block_size):
    g = torch.Generator().manual_seed(3)
    query = torch.randn(300, 5, generator=g, dtype=torch.float64)
    ref = torch.randn(211, 5, generator=g, dtype=torch.float64)
    expected = torch.cdist(query, ref).argmin(dim=1)
    assert torch.equal(nearest_neighbour(query, ref, block_size=block_size), expected)


def test_default_blocks_stay_within_the_memory_budget(monkeypatch):
    import torch_fmaps.pointwise as pointwise

    monkeypatch.setattr(pointwise.nearest, "NN_BLOCK_ELEMENTS", 1000)  # the name the blocks read
    shapes = []
    real_addmm = torch.addmm

    def recording_addmm(bias, a, b, **kwargs):
        shapes.append((a.shape[0], b.shape[1]))
        return real_addmm(bias, a, b, **kwargs)

    monkeypatch.setattr(torch, "addmm", recording_addmm)
    g = torch.Generator().manual_seed(0)
    query = torch.randn(500, 4, generator=g, dtype=torch.float64)
    ref = torch.randn(300, 4, generator=g, dtype=torch.float64)
    result = nearest_neighbour(query, ref)
    monkeypatch.undo()
    assert all(rows * cols <= 1000 for rows, cols in shapes) and len(shapes) == 167
    assert torch.equal(result, torch.cdist(query, ref).argmin(dim=1))


def test_nearest_neighbour_finds_exact_copies():
    ref = torch.randn(50, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    order = torch.randperm(50, generator=torch.Generator().manual_seed(1))
    assert torch.equal(nearest_neighbour(ref[order], ref, block_size=8), order)


def test_nearest_neighbour_rejects_mismatched_dims():
    with pytest.raises(MapError, match="same d"):
        nearest_neighbour(torch.zeros(4, 3), torch.zeros(5, 2))


# ------------------------------------------------------------------ conversions
def test_identity_map_gives_identity_fmap(iso_pair):
    _, _, basis_x, _, _ = iso_pair
    C = p2p_to_fmap(torch.arange(basis_x.n), basis_x, basis_x, k_x=20, k_y=15)
    assert C.shape == (15, 20)
    assert torch.allclose(C, torch.eye(15, 20, dtype=C.dtype), atol=1e-10)


@pytest.mark.parametrize("adjoint", [False, True])
def test_ground_truth_fmap_recovers_exact_permutation(iso_pair, adjoint):
    _, _, basis_x, basis_y, perm = iso_pair
    C_gt = p2p_to_fmap(perm, basis_x, basis_y, k_x=30, k_y=30)
    assert torch.equal(fmap_to_p2p(C_gt, basis_x, basis_y, adjoint=adjoint), perm)


def test_round_trip_p2p_fmap_p2p_and_back(iso_pair):
    _, _, basis_x, basis_y, perm = iso_pair
    C_gt = p2p_to_fmap(perm, basis_x, basis_y)
    p2p = fmap_to_p2p(C_gt, basis_x, basis_y, block_size=50)
    assert torch.equal(p2p, perm)
    assert torch.allclose(p2p_to_fmap(p2p, basis_x, basis_y), C_gt, atol=1e-12)


def test_fmap_to_p2p_blocking_does_not_change_the_result(iso_pair):
    _, _, basis_x, basis_y, perm = iso_pair
    C = noisy(p2p_to_fmap(perm, basis_x, basis_y, k_x=20, k_y=20), 0.2, seed=0)
    full = fmap_to_p2p(C, basis_x, basis_y, block_size=basis_y.n)
    assert torch.equal(fmap_to_p2p(C, basis_x, basis_y, block_size=13), full)
    rows = torch.tensor([7, 0, 7, basis_y.n - 1])  # a few rows, in any order, repeats allowed
    assert torch.equal(fmap_to_p2p(C, basis_x, basis_y, rows_y=rows), full[rows])


def test_non_square_maps_use_the_leading_eigenvectors(iso_pair):
    _, _, basis_x, basis_y, perm = iso_pair
    C = p2p_to_fmap(perm, basis_x, basis_y, k_x=25, k_y=30)
    assert C.shape == (30, 25)
    assert fmap_to_p2p(C, basis_x, basis_y).shape == (basis_y.n,)


def test_bad_point_maps_are_refused(iso_pair):
    _, _, basis_x, basis_y, perm = iso_pair
    with pytest.raises(MapError, match="entries"):
        p2p_to_fmap(perm[:-1], basis_x, basis_y)
    with pytest.raises(MapError, match="0-based"):
        p2p_to_fmap(perm + 1, basis_x, basis_y)
    with pytest.raises(MapError, match="integer"):
        p2p_to_fmap(perm.double(), basis_x, basis_y)


def test_too_small_basis_is_refused(iso_pair):
    _, _, basis_x, basis_y, _ = iso_pair
    with pytest.raises(BasisError, match="k>=50"):
        fmap_to_p2p(torch.eye(50, dtype=torch.float64), basis_x, basis_y)
    with pytest.raises(BasisError):
        zoomout(torch.eye(10, dtype=torch.float64), basis_x, basis_y, k_final=K + 1)
    with pytest.raises(MapError, match="larger than k_final"):
        zoomout(torch.eye(30, dtype=torch.float64), basis_x, basis_y, k_final=20)
    with pytest.raises(MapError, match="matrix"):
        fmap_to_p2p(torch.zeros(3), basis_x, basis_y)


# ------------------------------------------------------------------ refinement
def test_nearest_orthogonal_is_orthogonal_and_fixes_orthogonal_matrices():
    g = torch.Generator().manual_seed(0)
    Q = torch.linalg.qr(torch.randn(6, 6, generator=g, dtype=torch.float64)).Q
    assert torch.allclose(nearest_orthogonal(Q), Q, atol=1e-12)
    R = nearest_orthogonal(torch.randn(4, 6, generator=g, dtype=torch.float64))
    assert torch.allclose(R @ R.T, torch.eye(4, dtype=torch.float64), atol=1e-12)


def test_icp_recovers_permutation_from_perturbed_map(iso_pair):
    _, _, basis_x, basis_y, perm = iso_pair
    C0 = noisy(p2p_to_fmap(perm, basis_x, basis_y, k_x=20, k_y=20), 0.15, seed=1)
    assert (fmap_to_p2p(C0, basis_x, basis_y) != perm).float().mean() > 0.5
    C, p2p = icp_refine(C0, basis_x, basis_y, n_iter=20)
    assert C.shape == (20, 20)
    assert torch.equal(p2p, perm)


def test_zoomout_sizes():
    assert zoomout_sizes(20, 30, 4) == [24, 28, 30]
    assert zoomout_sizes(20, 20, 1) == []
    with pytest.raises(MapError):
        zoomout_sizes(30, 20, 1)
    with pytest.raises(MapError):
        zoomout_sizes(10, 20, 0)


def test_zoomout_recovers_permutation_from_perturbed_small_map(iso_pair):
    _, _, basis_x, basis_y, perm = iso_pair
    C0 = noisy(p2p_to_fmap(perm, basis_x, basis_y, k_x=10, k_y=10), 0.1, seed=2)
    assert (fmap_to_p2p(C0, basis_x, basis_y) != perm).float().mean() > 0.2
    C, p2p = zoomout(C0, basis_x, basis_y, k_final=K, step=2)
    assert C.shape == (K, K)
    assert torch.equal(p2p, perm)


def test_zoomout_with_corresponding_samples_recovers_permutation(iso_pair):
    _, mesh_y, basis_x, basis_y, perm = iso_pair
    sub_y = farthest_point_sampling(mesh_y.verts, 200)
    C0 = noisy(p2p_to_fmap(perm, basis_x, basis_y, k_x=10, k_y=10), 0.1, seed=2)
    _, p2p = zoomout(C0, basis_x, basis_y, k_final=K, step=1, subsample=(perm[sub_y], sub_y))
    assert torch.equal(p2p, perm)
    with pytest.raises(MapError, match="fewer than k_final"):
        zoomout(C0, basis_x, basis_y, k_final=K, subsample=(sub_y[:20], sub_y[:20]))


def test_zoomout_with_independent_samples_is_close_to_full_zoomout(iso_pair):
    mesh_x, mesh_y, basis_x, basis_y, perm = iso_pair
    sub = (farthest_point_sampling(mesh_x.verts, 300), farthest_point_sampling(mesh_y.verts, 300))
    C0 = noisy(p2p_to_fmap(perm, basis_x, basis_y, k_x=10, k_y=10), 0.1, seed=2)
    gt_y = torch.arange(basis_y.n)
    err0 = geodesic_errors(fmap_to_p2p(C0, basis_x, basis_y), mesh_x, perm, gt_y).mean()
    _, p2p = zoomout(C0, basis_x, basis_y, k_final=K, step=1, subsample=sub)
    err = geodesic_errors(p2p, mesh_x, perm, gt_y).mean()
    # Samples of x and y are different points, so neighbours may swap; the map stays accurate.
    assert err < 0.5 * err0
    assert err < 0.01


def test_zoomout_with_samples_of_y_matched_to_every_vertex_of_x_recovers_permutation(iso_pair):
    """Samples of y searched among every vertex of x (``sub_x=None``) find their exact twins, so
    the fits see exact correspondences and the permutation comes back, where independent samples
    of x (the test above) only come close."""
    mesh_x, mesh_y, basis_x, basis_y, perm = iso_pair
    sub_y = farthest_point_sampling(mesh_y.verts, 300)
    C0 = noisy(p2p_to_fmap(perm, basis_x, basis_y, k_x=10, k_y=10), 0.1, seed=2)
    _, p2p = zoomout(C0, basis_x, basis_y, k_final=K, step=1, subsample=(None, sub_y))
    assert torch.equal(p2p, perm)
    sub = (farthest_point_sampling(mesh_x.verts, 300), sub_y)
    assert not torch.equal(zoomout(C0, basis_x, basis_y, k_final=K, step=1, subsample=sub).p2p_yx, perm)
    # every vertex of y (None) with every vertex of x given as indices is plain ZoomOut, fit for fit
    full = zoomout(C0, basis_x, basis_y, k_final=K, step=1)
    same = zoomout(C0, basis_x, basis_y, k_final=K, step=1, subsample=(torch.arange(basis_x.n), None))
    assert torch.equal(same.p2p_yx, full.p2p_yx) and torch.allclose(same.C_xy, full.C_xy, atol=1e-12)


def test_zoomout_features_recover_the_map_that_the_spectral_search_misses(iso_pair):
    """Features that tell the vertices apart (x's own coordinates, carried to y's vertices) bring
    ZoomOut back from an initial map too wrong for the eigenvectors alone; their scale does not
    matter (they are normalised), and weight 0 is the plain search."""
    mesh_x, _, basis_x, basis_y, perm = iso_pair
    features = (mesh_x.verts, mesh_x.verts[perm])
    C0 = noisy(p2p_to_fmap(perm, basis_x, basis_y, k_x=10, k_y=10), 1.0, seed=3)
    plain = zoomout(C0, basis_x, basis_y, k_final=K, step=5)
    assert (plain.p2p_yx != perm).float().mean() > 0.5
    assert torch.equal(zoomout(C0, basis_x, basis_y, k_final=K, step=5, features=features).p2p_yx, plain.p2p_yx)
    guided = zoomout(C0, basis_x, basis_y, k_final=K, step=5, features=features, feature_weight=10.0)
    assert torch.equal(guided.p2p_yx, perm)
    scaled = (7.0 * features[0], 7.0 * features[1])
    assert torch.equal(zoomout(C0, basis_x, basis_y, k_final=K, step=5, features=scaled, feature_weight=10.0).p2p_yx,
                       perm)
    sub_y = farthest_point_sampling(mesh_x.verts[perm], 200)  # samples of y searched among every vertex of x
    assert torch.equal(zoomout(C0, basis_x, basis_y, k_final=K, step=5, subsample=(None, sub_y), features=features,
                               feature_weight=10.0, search_dtype=torch.float32).p2p_yx, perm)
    with pytest.raises(MapError, match="feature_weight must be >= 0"):
        zoomout(C0, basis_x, basis_y, k_final=K, features=features, feature_weight=-1.0)
    with pytest.raises(MapError, match="must be"):
        zoomout(C0, basis_x, basis_y, k_final=K, features=(features[0][:-1], features[1]), feature_weight=1.0)
    with pytest.raises(MapError, match="all zero"):
        zoomout(C0, basis_x, basis_y, k_final=K, features=(0 * features[0], 0 * features[1]), feature_weight=1.0)


def test_zoomout_float32_searches_give_the_float64_result(iso_pair, monkeypatch):
    """Searches in float32 (every one of them, the last on all vertices included), fits in float64:
    the same point maps, so the same C_xy, in float64."""
    import torch_fmaps.pointwise.refine as refine

    mesh_x, mesh_y, basis_x, basis_y, perm = iso_pair
    sub = (farthest_point_sampling(mesh_x.verts, 300), farthest_point_sampling(mesh_y.verts, 300))
    C0 = noisy(p2p_to_fmap(perm, basis_x, basis_y, k_x=10, k_y=10), 0.1, seed=2)
    searched = []

    def recording(C, phi_x, phi_y, adjoint, block_size, features=None):
        searched.append((phi_x.dtype, phi_x.shape[0]))
        return embedding_p2p(C, phi_x, phi_y, adjoint, block_size, features)

    embedding_p2p = refine._embedding_p2p
    monkeypatch.setattr(refine, "_embedding_p2p", recording)
    for subsample in (None, sub, (None, sub[1])):
        C64, p2p64 = zoomout(C0, basis_x, basis_y, k_final=K, subsample=subsample)
        searched.clear()
        C32, p2p32 = zoomout(C0, basis_x, basis_y, k_final=K, subsample=subsample, search_dtype=torch.float32)
        assert {dtype for dtype, _ in searched} == {torch.float32} and searched[-1][1] == basis_x.n
        assert C32.dtype == torch.float64 and torch.equal(p2p32, p2p64)
        assert torch.allclose(C32, C64, atol=1e-12)


def test_zoomout_from_non_square_map(iso_pair):
    _, _, basis_x, basis_y, perm = iso_pair
    C0 = p2p_to_fmap(perm, basis_x, basis_y, k_x=12, k_y=16)
    C, p2p = zoomout(C0, basis_x, basis_y, k_final=30, step=5)
    assert C.shape == (30, 30)
    assert torch.equal(p2p, perm)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_zoomout_never_increases_geodesic_error(iso_pair, seed):
    mesh_x, _, basis_x, basis_y, perm = iso_pair
    g = torch.Generator().manual_seed(seed)
    # Noisy initial point map: 40 % of the vertices of y matched to a random vertex of x.
    p2p0 = perm.clone()
    wrong = torch.rand(perm.numel(), generator=g) < 0.4
    p2p0[wrong] = torch.randint(0, basis_x.n, (int(wrong.sum()),), generator=g)
    gt_y = torch.arange(basis_y.n)
    geodesics = GeodesicCache()
    err0 = geodesic_errors(p2p0, mesh_x, perm, gt_y, geodesics=geodesics).mean()
    _, p2p = zoomout_from_p2p(p2p0, basis_x, basis_y, k_init=10, k_final=K, step=2)
    err = geodesic_errors(p2p, mesh_x, perm, gt_y, geodesics=geodesics).mean()
    assert err <= err0
    assert err < 0.5 * err0


def test_farthest_point_sampling_is_distinct_and_spread():
    mesh = bumpy_sphere(3)
    sample = farthest_point_sampling(mesh.verts, 50)
    assert sample.unique().numel() == 50
    assert torch.equal(sample, farthest_point_sampling(mesh.verts, 50))
    with pytest.raises(MapError):
        farthest_point_sampling(mesh.verts, 0)


def test_float32_bases_work(iso_pair):
    _, _, basis_x, basis_y, perm = iso_pair
    bx, by = basis_x.to(dtype=torch.float32), basis_y.to(dtype=torch.float32)
    C = p2p_to_fmap(perm, bx, by, k_x=20, k_y=20)
    assert C.dtype == torch.float32
    assert (fmap_to_p2p(C, bx, by) == perm).float().mean() > 0.99


# ------------------------------------------------------------------ reference implementation
@pytest.mark.parametrize("adjoint", [False, True])
def test_fmap_to_p2p_matches_pyfm(iso_pair, adjoint):
    spectral = pytest.importorskip("pyFM.spectral")
    _, _, basis_x, basis_y, perm = iso_pair
    C = noisy(p2p_to_fmap(perm, basis_x, basis_y, k_x=20, k_y=25), 0.2, seed=4)
    expected = spectral.FM_to_p2p(C.numpy(), basis_x.evecs.numpy(), basis_y.evecs.numpy(), use_adj=adjoint)
    assert torch.equal(fmap_to_p2p(C, basis_x, basis_y, adjoint=adjoint), torch.as_tensor(expected).long())
    p2p = torch.as_tensor(expected).long()
    C_ref = spectral.p2p_to_FM(p2p.numpy(), basis_x.evecs[:, :20].numpy(), basis_y.evecs[:, :25].numpy(),
                               A2=basis_y.mass.numpy())
    assert torch.allclose(p2p_to_fmap(p2p, basis_x, basis_y, k_x=20, k_y=25), torch.from_numpy(C_ref), atol=1e-12)


@pytest.mark.parametrize("sampled", [False, True])
def test_zoomout_matches_pyfm(iso_pair, sampled):
    zo = pytest.importorskip("pyFM.refine.zoomout")
    mesh_x, mesh_y, basis_x, basis_y, perm = iso_pair
    C0 = noisy(p2p_to_fmap(perm, basis_x, basis_y, k_x=10, k_y=10), 0.15, seed=5)
    sub = None
    if sampled:
        sub = (farthest_point_sampling(mesh_x.verts, 200), farthest_point_sampling(mesh_y.verts, 200))
    C, p2p = zoomout(C0, basis_x, basis_y, k_final=K, step=3, subsample=sub)
    C_ref, p2p_ref = zo.zoomout_refine(C0.numpy(), basis_x.evecs.numpy(), basis_y.evecs.numpy(), nit=10, step=3,
                                       A2=None if sampled else basis_y.mass.numpy(), return_p2p=True,
                                       subsample=None if sub is None else tuple(s.numpy() for s in sub))
    assert torch.allclose(C, torch.from_numpy(C_ref), atol=1e-9)
    assert torch.equal(p2p, torch.as_tensor(p2p_ref).long())


# ------------------------------------------------------------------ Sinkhorn filter
def test_knn_matches_sorted_brute_force():
    g = torch.Generator().manual_seed(7)
    query = torch.randn(120, 6, generator=g, dtype=torch.float64)
    ref = torch.randn(90, 6, generator=g, dtype=torch.float64)
    sq_dist, idx = knn(query, ref, 5, block_size=17)
    full = torch.cdist(query, ref).square()
    expected = full.sort(dim=1)
    assert torch.equal(idx, expected.indices[:, :5])
    assert torch.allclose(sq_dist, expected.values[:, :5], atol=1e-12)
    assert torch.equal(idx[:, 0], nearest_neighbour(query, ref))
    with pytest.raises(MapError):
        knn(query, ref, 91)


def test_nearest_among_candidates_agrees_with_brute_force_on_each_row():
    g = torch.Generator().manual_seed(8)
    query = torch.randn(5000, 6, generator=g, dtype=torch.float64)  # more rows than one block
    ref = torch.randn(90, 6, generator=g, dtype=torch.float64)
    every = torch.arange(90).expand(5000, 90)
    assert torch.equal(nearest_among(query, ref, every), nearest_neighbour(query, ref))
    cand = torch.randint(0, 90, (5000, 7), generator=g)
    picked = nearest_among(query, ref, cand)
    dist = torch.cdist(query[:, None], ref[cand]).squeeze(1)  # (5000, 7) distances to the candidates
    assert torch.equal(picked, cand.gather(1, dist.argmin(dim=1, keepdim=True)).squeeze(1))
    with pytest.raises(MapError, match="candidates"):
        nearest_among(query, ref, cand[:10])


@pytest.mark.parametrize("dtype, atol", [(torch.float64, 1e-12), (torch.float32, 1e-4)])
def test_candidate_scores_are_the_squared_distances_to_each_candidate(dtype, atol):
    g = torch.Generator().manual_seed(11)
    query = torch.randn(300, 20, generator=g, dtype=dtype)
    ref = torch.randn(500, 20, generator=g, dtype=dtype)
    cand = torch.randint(0, 500, (300, 7), generator=g)
    expected = (query[:, None] - ref[cand]).square().sum(-1)
    assert torch.allclose(candidate_scores(query, ref, cand), expected, rtol=0, atol=atol)
    # rows of transposed storage, and the ranking form without the query norms
    assert torch.allclose(candidate_scores(query.T.contiguous().T, ref.T.contiguous().T, cand), expected, atol=atol)
    ranked = candidate_scores(query, ref, cand, distances=False)
    assert torch.allclose(ranked + query.square().sum(1, keepdim=True), expected, atol=atol)
    assert candidate_scores(query[:0], ref, cand[:0]).shape == (0, 7)
    with pytest.raises(MapError, match=r"candidate rows must be in \[0, 500\)"):
        candidate_scores(query, ref, torch.where(cand == 3, 500, cand))
    with pytest.raises(MapError, match="one dtype"):
        candidate_scores(query, ref.to(torch.float16), cand)


def test_spatial_neighbours_are_the_nearest_points_themselves_first():
    pts = torch.randn(200, 3, generator=torch.Generator().manual_seed(9), dtype=torch.float64)
    nb = spatial_neighbours(pts, 6)
    expected = torch.cdist(pts, pts).sort(dim=1).indices[:, :6]
    assert torch.equal(nb, expected)
    assert torch.equal(nb[:, 0], torch.arange(200))


def test_polish_keeps_the_exact_map_and_repairs_a_locally_perturbed_one(iso_pair):
    mesh_x, _, basis_x, basis_y, perm = iso_pair
    neighbours_x = spatial_neighbours(mesh_x.verts, 8)
    C, p2p = polish(perm, basis_x, basis_y, neighbours_x, k=K, n_iter=5)
    assert torch.equal(p2p, perm)  # the exact map is a fixed point
    assert torch.allclose(C, p2p_to_fmap(perm, basis_x, basis_y, k_x=K, k_y=K))
    # move a fifth of the vertices of y to a 3D neighbour of their true match
    g = torch.Generator().manual_seed(4)
    moved = torch.rand(perm.shape[0], generator=g) < 0.2
    step = neighbours_x[perm, torch.randint(1, 4, (perm.shape[0],), generator=g)]
    start = torch.where(moved, step, perm)
    _, p2p = polish(start, basis_x, basis_y, neighbours_x, k=K, n_iter=20)
    assert int((start != perm).sum()) > 100
    assert int((p2p != perm).sum()) <= int((start != perm).sum()) // 10
    _, once = polish(start, basis_x, basis_y, neighbours_x, k=K, n_iter=0)
    assert torch.equal(once, start)
    with pytest.raises(MapError, match="neighbours_x"):
        polish(start, basis_x, basis_y, neighbours_x[:10], k=K, n_iter=1)


def test_inverse_map_inverts_a_bijection_and_covers_every_vertex_of_x(iso_pair):
    mesh_x, _, _, _, perm = iso_pair
    neighbours_x = spatial_neighbours(mesh_x.verts, 8)
    inverse = torch.empty_like(perm)
    inverse[perm] = torch.arange(perm.numel())
    assert torch.equal(inverse_map(perm, neighbours_x), inverse)
    # a map that hits only some vertices of x: each hit vertex gets one of its preimages, each
    # other one the preimage of its nearest hit neighbour
    squeezed = neighbours_x[perm, 1]  # every vertex of y one 3D neighbour away: not injective
    start = inverse_map(squeezed, neighbours_x)
    hit = torch.zeros(mesh_x.n_verts, dtype=torch.bool)
    hit[squeezed] = True
    assert bool((~hit).any())
    assert torch.equal(squeezed[start[hit]], torch.nonzero(hit).squeeze(1))
    for i in torch.nonzero(~hit).squeeze(1).tolist():
        nearest_hit = next(j for j in neighbours_x[i].tolist() if hit[j])
        assert int(squeezed[start[i]]) == nearest_hit
    # y matched to one vertex only: the rest of x is reached in rounds, each vertex taking what its
    # nearest neighbour took in the round before; a vertex cut off from every hit one gets -1
    one = torch.zeros_like(perm)  # every vertex of y matched to vertex 0 of x
    reached = inverse_map(one, neighbours_x)
    assert bool((reached >= 0).all()) and bool((reached < perm.numel()).all())
    assert int((neighbours_x[:, 1:] == 0).any(1).sum()) < mesh_x.n_verts // 10  # most are many rounds away
    isolated = neighbours_x.clone()
    isolated[5] = 5  # vertex 5 sees only itself
    assert int(inverse_map(one, isolated)[5]) == -1


def _perturbed(perm: torch.Tensor, neighbours_x: torch.Tensor, seed: int, share: float = 0.3) -> torch.Tensor:
    """``perm`` with a share of its matches moved to one of their 1st-3rd spatial neighbours."""
    g = torch.Generator().manual_seed(seed)
    moved = torch.rand(perm.shape[0], generator=g) < share
    return torch.where(moved, neighbours_x[perm, torch.randint(1, 4, (perm.shape[0],), generator=g)], perm)


def test_polish_both_ways_keeps_the_exact_map_and_repairs_a_locally_perturbed_one(iso_pair):
    mesh_x, mesh_y, basis_x, basis_y, perm = iso_pair
    neighbours_x, neighbours_y = spatial_neighbours(mesh_x.verts, 8), spatial_neighbours(mesh_y.verts, 8)
    edges = EdgeLengths(mesh_x.verts, mesh_y.verts, mesh_y.faces)
    C, p2p = polish(perm, basis_x, basis_y, neighbours_x, k=K, n_iter=5, neighbours_y=neighbours_y,
                    edge_lengths=edges, edge_weight=1.0)
    assert torch.equal(p2p, perm)  # both the map and its inverse are fixed points
    # the mean of the two fits: the inverse permutation's fit of y is the transposed fit here
    assert torch.allclose(C, p2p_to_fmap(perm, basis_x, basis_y, k_x=K, k_y=K), atol=1e-8)
    start = _perturbed(perm, neighbours_x, seed=4)
    _, p2p = polish(start, basis_x, basis_y, neighbours_x, k=K, n_iter=20, neighbours_y=neighbours_y)
    assert int((start != perm).sum()) > 150
    assert int((p2p != perm).sum()) <= int((start != perm).sum()) // 10
    with pytest.raises(MapError, match="neighbours_y"):
        polish(start, basis_x, basis_y, neighbours_x, k=K, n_iter=1, neighbours_y=neighbours_y[:10])
    # x's vertices that no hit vertex reaches start at their nearest vertex of y in the embedding:
    # 20 vertices of y moved onto others, x's neighbours cut to themselves, the exact embedding
    inverse = torch.empty_like(perm)
    inverse[perm] = torch.arange(perm.numel())
    moved = perm.clone()
    moved[:20] = perm[20:40]
    keys = basis_x.evecs[:, :K] @ p2p_to_fmap(perm, basis_x, basis_y, k_x=K, k_y=K).T
    start = inverse_start(moved, neighbours_x[:, :1], keys, basis_y.evecs[:, :K])
    assert torch.equal(start[perm[:20]], inverse[perm[:20]])  # unhit, unreached: their true preimage
    hit = torch.zeros(perm.numel(), dtype=torch.bool)
    hit[moved] = True
    assert torch.equal(moved[start[hit]], torch.nonzero(hit).squeeze(1))


def test_polish_both_ways_on_sampled_vertices_of_x(iso_pair):
    mesh_x, mesh_y, basis_x, basis_y, perm = iso_pair
    neighbours_x, neighbours_y = spatial_neighbours(mesh_x.verts, 8), spatial_neighbours(mesh_y.verts, 8)
    edges = EdgeLengths(mesh_x.verts, mesh_y.verts, mesh_y.faces)
    start = _perturbed(perm, neighbours_x, seed=5)
    options = dict(k=K, n_iter=6, dtype=torch.float64, edge_lengths=edges, edge_weight=1.0)
    # every vertex as the sample: the candidates' keys and the reweighted fit give the whole-mesh polish
    whole = _polish_both_ways(start, basis_x, basis_y, neighbours_x, neighbours_y, **options)
    every = _polish_both_ways(start, basis_x, basis_y, neighbours_x, neighbours_y, **options,
                              rows_x=torch.arange(mesh_x.n_verts))
    assert torch.equal(every.p2p_yx, whole.p2p_yx)
    assert torch.allclose(every.C_xy, whole.C_xy, atol=1e-10)
    # a third of x: still a repair of the perturbed map, the same one as polish() picks above the budget
    rows = backward_rows(mesh_x.n_verts, mesh_x.n_verts // 3)
    assert rows.numel() == mesh_x.n_verts // 3 and torch.equal(rows, rows.unique())
    assert torch.equal(rows, backward_rows(mesh_x.n_verts, mesh_x.n_verts // 3))  # fixed: seed 0
    assert backward_rows(mesh_x.n_verts, mesh_x.n_verts) is None and backward_rows(mesh_x.n_verts, 0) is None
    sampled = polish(start, basis_x, basis_y, neighbours_x, k=K, n_iter=20, neighbours_y=neighbours_y,
                     search_dtype=torch.float64, backward_max_verts=mesh_x.n_verts // 3)
    assert int((start != perm).sum()) > 150
    assert int((sampled.p2p_yx != perm).sum()) <= int((start != perm).sum()) // 10
    exact = polish(perm, basis_x, basis_y, neighbours_x, k=K, n_iter=5, neighbours_y=neighbours_y,
                   edge_lengths=edges, edge_weight=1.0, backward_max_verts=mesh_x.n_verts // 3)
    assert torch.equal(exact.p2p_yx, perm)  # the exact map stays a fixed point
    # the reweighted sampled fit of the exact inverse is close to the whole fit (an area integral)
    assert torch.allclose(exact.C_xy, p2p_to_fmap(perm, basis_x, basis_y, k_x=K, k_y=K), atol=0.15)


def test_edge_lengths_vanish_on_the_exact_map_and_are_rigid_and_scale_invariant(iso_pair):
    mesh_x, mesh_y, _, _, perm = iso_pair
    candidates = spatial_neighbours(mesh_x.verts, 6)[perm]  # the true match first
    edges = EdgeLengths(mesh_x.verts, mesh_y.verts, mesh_y.faces)
    scores = edges.scores(perm, candidates)
    assert scores.shape == candidates.shape
    assert float(scores[:, 0].abs().max()) < 1e-8  # an isometry keeps every edge (float32 positions)
    assert float(scores[:, 1:].min()) > 1e-3  # any other candidate stretches some edge
    moved = EdgeLengths(2.5 * mesh_x.verts @ random_rotation(3).T + 1.0, 2.5 * mesh_y.verts, mesh_y.faces)
    assert torch.allclose(moved.scores(perm, candidates), scores, rtol=1e-4, atol=1e-7)
    # x twice y: every edge of the true map is stretched by its own length
    double = EdgeLengths(2.0 * mesh_x.verts, mesh_y.verts, mesh_y.faces)
    from torch_fmaps.geometry import unique_edges
    pairs, _ = unique_edges(mesh_y.faces.numpy())
    sq = (mesh_y.verts[pairs[:, 0]] - mesh_y.verts[pairs[:, 1]]).square().sum(1)  # (e,)
    per_vertex = torch.zeros(mesh_y.n_verts, dtype=torch.float64)
    for end in (0, 1):
        per_vertex.index_add_(0, torch.from_numpy(pairs[:, end]), sq)
    degree = torch.bincount(torch.from_numpy(pairs.ravel()), minlength=mesh_y.n_verts)
    expected = per_vertex / (degree * sq.mean())
    assert torch.allclose(double.scores(perm, candidates)[:, 0], expected, rtol=1e-5)
    with pytest.raises(MapError, match="candidates"):
        edges.scores(perm, candidates[:10])


def test_polish_edge_term_keeps_the_exact_map_and_repairs_more_on_a_near_isometry(iso_pair):
    mesh_x, mesh_y, basis_x, basis_y, perm = iso_pair
    neighbours_x = spatial_neighbours(mesh_x.verts, 8)
    edges = EdgeLengths(mesh_x.verts, mesh_y.verts, mesh_y.faces)
    _, p2p = polish(perm, basis_x, basis_y, neighbours_x, k=K, n_iter=5, edge_lengths=edges, edge_weight=1.0)
    assert torch.equal(p2p, perm)
    # y twisted about its axis (a near-isometry: edges stretch by a few per cent), matches moved
    # to 3D neighbours of the true ones on 30 % of y
    v = mesh_x.verts[perm]  # y before its rigid motion
    angle = 0.6 * v[:, 2]
    twisted = TriangleMesh(torch.stack([v[:, 0] * angle.cos() - v[:, 1] * angle.sin(),
                                        v[:, 0] * angle.sin() + v[:, 1] * angle.cos(), v[:, 2]], 1), mesh_y.faces)
    basis_t = SpectralBasis.from_mesh(twisted, K)
    start = _perturbed(perm, neighbours_x, seed=4)
    _, plain = polish(start, basis_x, basis_t, neighbours_x, k=K, n_iter=20)
    twisted_edges = EdgeLengths(mesh_x.verts, twisted.verts, twisted.faces)
    _, off = polish(start, basis_x, basis_t, neighbours_x, k=K, n_iter=20, edge_lengths=twisted_edges,
                    edge_weight=0.0)
    assert torch.equal(off, plain)  # weight 0 is the plain polish
    _, kept = polish(start, basis_x, basis_t, neighbours_x, k=K, n_iter=20, edge_lengths=twisted_edges,
                     edge_weight=1.0)
    wrong_plain, wrong_kept = int((plain != perm).sum()), int((kept != perm).sum())
    assert wrong_plain > 100 and wrong_kept < 0.9 * wrong_plain


def test_refit_of_the_moved_matches_equals_the_fit_from_scratch(iso_pair):
    """The polish's fit by the columns of the matches that moved (a few, or more than the refit
    share, or none) equals the fit of the new map from scratch, also after many updates."""
    _, _, basis_x, basis_y, perm = iso_pair
    pinv_y, phi_x = basis_y.pinv[:K], basis_x.evecs[:, :K]
    g = torch.Generator().manual_seed(7)
    old, C = perm, pullback_fmap(pinv_y, phi_x, perm)
    for share in (0.05, 0.3, 0.9, 0.0, 0.1, 0.1, 0.1, 0.1):
        moved = torch.rand(perm.shape[0], generator=g) < share
        new = torch.where(moved, torch.randint(0, basis_x.n, perm.shape, generator=g), old)
        C = repulled_fmap(C, pinv_y, phi_x, old, new)
        assert torch.allclose(C, pullback_fmap(pinv_y, phi_x, new), rtol=0, atol=1e-12)
        old = new
    assert not torch.allclose(C, pullback_fmap(pinv_y, phi_x, perm), atol=1e-3)  # it did move


def test_fmap_of_a_much_finer_y_sums_its_rows_into_x_with_the_same_result():
    """y with more than twice x's vertices: p2p_to_fmap (and so ZoomOut's and the polish's fits)
    sums y's rows into x's, the cheaper order; it equals the definition Φ_yᵀ A_y Π_yx Φ_x written
    with an explicit permutation-like matrix, in either direction of the pair."""
    coarse, fine = bumpy_sphere(2), bumpy_sphere(3)  # 162 and 642 vertices
    b_coarse, b_fine = SpectralBasis.from_mesh(coarse, 12), SpectralBasis.from_mesh(fine, 12)
    for (mx, bx), (my, by) in (((coarse, b_coarse), (fine, b_fine)), ((fine, b_fine), (coarse, b_coarse))):
        p2p = nearest_neighbour(my.verts, mx.verts)
        Pi = torch.zeros(my.n_verts, mx.n_verts, dtype=torch.float64)
        Pi[torch.arange(my.n_verts), p2p] = 1.0
        expected = by.evecs.T @ (by.mass[:, None] * (Pi @ bx.evecs))
        assert torch.allclose(p2p_to_fmap(p2p, bx, by), expected, rtol=0, atol=1e-12)
    C, polished = polish(p2p, b_fine, b_coarse, spatial_neighbours(fine.verts, 6), k=12, n_iter=0)
    assert torch.allclose(C, expected, rtol=0, atol=1e-12) and torch.equal(polished, p2p)


def test_soft_map_rows_are_distributions_and_dense_columns_meet_the_area_marginal(iso_pair):
    _, _, basis_x, basis_y, perm = iso_pair
    C = noisy(p2p_to_fmap(perm, basis_x, basis_y, k_x=10, k_y=10), 0.1, seed=3)
    soft = sinkhorn_soft_map(C, basis_x, basis_y, n_neighbours=8)
    assert soft.idx.shape == soft.weight.shape == (basis_y.n, 8)
    assert torch.allclose(soft.weight.sum(1), torch.ones(basis_y.n, dtype=torch.float64))
    dense = sinkhorn_soft_map(C, basis_x, basis_y, n_neighbours=basis_x.n, entropy=100.0, n_iter=30)
    a = basis_y.mass / basis_y.mass.sum()
    column_mass = torch.zeros(basis_x.n, dtype=torch.float64).index_add_(
        0, dense.idx.flatten(), (a[:, None] * dense.weight).flatten())
    assert torch.allclose(column_mass, basis_x.mass / basis_x.mass.sum(), rtol=1e-3)


def test_soft_map_of_a_hard_map_gives_its_fmap(iso_pair):
    _, _, basis_x, basis_y, perm = iso_pair
    hard = SoftMap(perm[:, None], torch.ones(perm.numel(), 1, dtype=torch.float64))
    assert torch.equal(hard.hard(), perm)
    assert torch.allclose(soft_map_to_fmap(hard, basis_x, basis_y, k_x=12, k_y=9),
                          p2p_to_fmap(perm, basis_x, basis_y, k_x=12, k_y=9))


def test_sinkhorn_zoomout_recovers_permutation(iso_pair):
    _, _, basis_x, basis_y, perm = iso_pair
    C0 = noisy(p2p_to_fmap(perm, basis_x, basis_y, k_x=10, k_y=10), 0.1, seed=2)
    C, p2p = sinkhorn_zoomout(C0, basis_x, basis_y, k_final=K, step=3)
    assert C.shape == (K, K)
    assert torch.equal(p2p, perm)


def test_orientation_agreement_tells_a_map_from_its_mirror_image():
    from torch_fmaps.metrics import orientation_agreement

    x = bumpy_sphere(2)
    ident = torch.arange(x.n_verts)
    rotated = TriangleMesh(x.verts @ random_rotation(0).T, x.faces)
    # a mirror image, re-wound so that its normals point outwards again
    mirror = TriangleMesh(x.verts * torch.tensor([-1.0, 1.0, 1.0], dtype=x.verts.dtype), x.faces[:, [0, 2, 1]])
    assert orientation_agreement(ident, x, rotated) == pytest.approx(1.0)
    assert orientation_agreement(ident, x, mirror) == pytest.approx(0.0)
    # a map that collapses everything to one vertex has no oriented image at all
    assert orientation_agreement(torch.zeros(x.n_verts, dtype=torch.long), x, rotated) == 0.5
