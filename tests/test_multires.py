"""Multi-resolution matching: closest points on a proxy, lifting maps back, the budget check."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch
import trimesh

import torch_fmaps as tf
from torch_fmaps import multires
from torch_fmaps.pipeline import MatchConfig, match

from conftest import bumpy_sphere, random_rotation

# the decimation path on small meshes: min_verts=0 keeps them from being subdivided
SMALL = MatchConfig(k=20, k_final=40, n_descriptors=30, zoomout_samples=0, min_verts=0)


@pytest.fixture(scope="module")
def mesh_and_proxy():
    mesh = bumpy_sphere(4)  # 2562 vertices
    proxy = multires.make_proxy(mesh, 700)
    return mesh, proxy


def _brute_force_sq_dist(points: np.ndarray, proxy: tf.TriangleMesh) -> np.ndarray:
    """Squared distance of each point to the nearest of all proxy faces."""
    tri = proxy.verts.numpy()[proxy.faces.numpy()]
    m = tri.shape[0]
    sq, _ = multires._closest_on_triangles(np.repeat(points, m, axis=0), np.tile(tri[:, 0], (len(points), 1)),
                                           np.tile(tri[:, 1], (len(points), 1)), np.tile(tri[:, 2], (len(points), 1)))
    return sq.reshape(len(points), m).min(axis=1)


def test_closest_on_triangle_closed_forms():
    a, b, c = (np.array([[0.0, 0, 0]]), np.array([[1.0, 0, 0]]), np.array([[0.0, 1, 0]]))
    # above the interior, beyond the vertex b, and beyond the hypotenuse's midpoint
    for p, sq, bary in [([0.2, 0.3, 0.5], 0.25, [0.5, 0.2, 0.3]), ([2.0, -1.0, 0.0], 2.0, [0, 1, 0]),
                        ([1.0, 1.0, 0.0], 0.5, [0, 0.5, 0.5])]:
        got_sq, got_bary = multires._closest_on_triangles(np.array([p]), a, b, c)
        assert got_sq[0] == pytest.approx(sq)
        np.testing.assert_allclose(got_bary[0], bary, atol=1e-12)


def test_projection_finds_the_closest_point(mesh_and_proxy):
    mesh, proxy = mesh_and_proxy
    assert 600 <= proxy.mesh.n_verts <= 710 and proxy.projection.face.shape == (mesh.n_verts,)
    pts = mesh.verts.numpy()[::13]
    proj = multires.project_to_surface(torch.from_numpy(pts), proxy.mesh)
    exact = np.sqrt(_brute_force_sq_dist(pts, proxy.mesh))
    np.testing.assert_allclose(proj.dist.numpy(), exact, atol=1e-12)
    # the reported point (barycentric in the reported face) is at the reported distance
    on_surface = proj.interpolate(proxy.mesh.faces, proxy.mesh.verts)
    np.testing.assert_allclose((on_surface - torch.from_numpy(pts)).norm(dim=1).numpy(), exact, atol=1e-12)
    np.testing.assert_allclose(proj.bary.sum(dim=1).numpy(), 1.0, atol=1e-12)
    assert float(proj.bary.min()) >= -1e-12


def test_projection_in_blocks_is_the_projection_at_once(mesh_and_proxy):
    mesh, proxy = mesh_and_proxy
    whole = multires.project_to_surface(mesh.verts, proxy.mesh, block=mesh.n_verts)
    for block in (1, 7, 1000):
        parts = multires.project_to_surface(mesh.verts, proxy.mesh, block=block)
        assert all(torch.equal(a, b) for a, b in zip(parts, whole))


def test_lift_scores_only_the_candidates_yet_picks_the_whole_embeddings_best(mesh_and_proxy):
    """lift_map embeds x on y's candidates only: the map of the whole embedding's search."""
    mesh, proxy = mesh_and_proxy
    basis = tf.SpectralBasis.from_mesh(proxy.mesh, 30)
    lifted = multires.lifted_basis(basis, proxy, mesh)
    C = torch.linalg.qr(torch.randn(30, 30, generator=torch.Generator().manual_seed(2), dtype=torch.float64))[0]
    p2p_proxy = torch.randperm(proxy.mesh.n_verts, generator=torch.Generator().manual_seed(3))
    got = multires.lift_map(C, lifted, lifted, p2p_proxy, mesh.verts, proxy, proxy, n_candidates=8)
    matched = p2p_proxy[multires._proxy_vertex(mesh.n_verts, proxy)]
    candidates = multires.spatial_neighbours(mesh.verts, 8, queries=proxy.mesh.verts[matched])
    emb_x = lifted.evecs @ C.T
    scores = ((lifted.evecs[:, None, :] - emb_x[candidates]) ** 2).sum(-1)
    assert torch.equal(got, candidates.gather(1, scores.argmin(1, keepdim=True)).squeeze(1))


def test_lifting_a_mesh_to_itself_is_near_identity(mesh_and_proxy):
    """Identity on the proxy (C = I, its own basis) lifts to (almost) the identity of the mesh."""
    mesh, proxy = mesh_and_proxy
    basis = tf.SpectralBasis.from_mesh(proxy.mesh, 40)
    lifted = multires.lifted_basis(basis, proxy, mesh)
    p2p = multires.lift_map(torch.eye(40, dtype=torch.float64), lifted, lifted,
                            torch.arange(proxy.mesh.n_verts), mesh.verts, proxy, proxy)
    assert p2p.shape == (mesh.n_verts,) and p2p.dtype == torch.int64
    err = (mesh.verts[p2p] - mesh.verts).norm(dim=1) / mesh.area ** 0.5
    assert float((p2p == torch.arange(mesh.n_verts)).float().mean()) > 0.9
    assert float(err.mean()) < 0.005
    near = multires.lift_nearest(torch.arange(proxy.mesh.n_verts), mesh.verts, proxy, proxy, mesh.n_verts)
    assert float(((mesh.verts[near] - mesh.verts).norm(dim=1) / mesh.area ** 0.5).mean()) < 0.03


def test_lifted_basis_is_near_orthonormal_on_the_original_vertices(mesh_and_proxy):
    """The proxy's eigenvectors, interpolated to the 2562 original vertices, are orthonormal in
    their lumped mass up to the interpolation error (3.7 times fewer vertices here); without a proxy the basis is returned."""
    mesh, proxy = mesh_and_proxy
    basis = tf.SpectralBasis.from_mesh(proxy.mesh, 30)
    assert multires.lifted_basis(basis, None, proxy.mesh) is basis
    lifted = multires.lifted_basis(basis, proxy, mesh)
    assert lifted.evecs.shape == (mesh.n_verts, 30) and torch.equal(lifted.evals, basis.evals)
    assert float(lifted.mass.sum()) == pytest.approx(mesh.area, rel=1e-12)
    error = (lifted.evecs.T @ (lifted.mass[:, None] * lifted.evecs) - torch.eye(30, dtype=torch.float64)).abs()
    # linear interpolation loses a little of each eigenvector's energy, more at high frequency
    assert float(error[:10, :10].max()) < 0.05 and float(error.max()) < 0.15


def test_lifted_map_follows_vertex_permutations(mesh_and_proxy):
    """Reordering the original vertices of y reorders the lifted map; reordering x relabels it."""
    mesh, proxy = mesh_and_proxy
    basis = tf.SpectralBasis.from_mesh(proxy.mesh, 30)
    C = torch.eye(30, dtype=torch.float64)
    ident = torch.arange(proxy.mesh.n_verts)
    lifted = multires.lifted_basis(basis, proxy, mesh)
    base = multires.lift_map(C, lifted, lifted, ident, mesh.verts, proxy, proxy)
    perm = torch.randperm(mesh.n_verts, generator=torch.Generator().manual_seed(3))
    permuted = mesh.permuted(perm)  # vertex i of permuted is vertex perm[i] of mesh
    proxy_p = multires.Proxy(proxy.mesh, multires.project_to_surface(permuted.verts, proxy.mesh))
    lifted_p = multires.lifted_basis(basis, proxy_p, permuted)
    as_y = multires.lift_map(C, lifted, lifted_p, ident, mesh.verts, proxy, proxy_p)
    assert torch.equal(as_y, base[perm])
    as_x = multires.lift_map(C, lifted_p, lifted, ident, permuted.verts, proxy_p, proxy)
    assert torch.equal(perm[as_x], base)


def test_proxy_of_a_flat_faceted_mesh_has_no_needles():
    """Quadric decimation of flat facets (a midpoint-subdivided sphere) places pairs of vertices at
    (nearly) one point: needle triangles with cotangent weights of 1e12 times the median, on 8 %
    of the faces here. The proxy merges them, so its largest weight is an ordinary one."""
    coarse = bumpy_sphere(3)
    v, f = trimesh.remesh.subdivide(coarse.verts.numpy(), coarse.faces.numpy())
    proxy = multires.make_proxy(tf.TriangleMesh(torch.from_numpy(v), torch.from_numpy(f)), 1200)
    W, _ = tf.cotangent_laplacian(proxy.mesh.verts.numpy(), proxy.mesh.faces.numpy())
    W = W.tocoo()
    weights = -W.data[W.row != W.col]  # (cot α + cot β) / 2 per edge
    assert 1000 <= proxy.mesh.n_verts <= 1201
    assert weights.max() < 1e3 * np.median(np.abs(weights))


def test_a_failed_simplification_matches_at_full_resolution(monkeypatch):
    """No usable proxy (the decimation kept too little, say): the mesh is matched as given, with
    one warning naming the problem, and the map is the direct one."""
    mesh_x = bumpy_sphere(3)
    perm = torch.randperm(mesh_x.n_verts, generator=torch.Generator().manual_seed(0))
    mesh_y = tf.TriangleMesh(mesh_x.verts @ random_rotation(1).T, mesh_x.faces, name="y").permuted(perm)

    def failing(mesh, n_target):
        raise multires.MultiresError(f"{mesh.name}: simplification to {n_target} vertices kept only 3;")

    monkeypatch.setattr(multires, "simplify", failing)
    with pytest.warns(multires.ProxyWarning, match="kept only 3; Matched at full resolution instead") as caught:
        result = match(mesh_x, mesh_y, config=replace(SMALL, max_verts=500), descriptor="wks")
    assert sum(issubclass(w.category, multires.ProxyWarning) for w in caught) == 2  # one per mesh
    assert "simplify" not in result.timings
    assert torch.equal(result.p2p_yx, match(mesh_x, mesh_y, config=replace(SMALL, max_verts=0), descriptor="wks").p2p_yx)


def test_multires_match_agrees_with_direct_match():
    """A rotated, permuted copy: the direct path is exact; simplified to 900 vertices, lifted and
    polished, the map keeps one entry per original vertex and is exact as well."""
    mesh_x = bumpy_sphere(4)
    perm = torch.randperm(mesh_x.n_verts, generator=torch.Generator().manual_seed(0))
    mesh_y = tf.TriangleMesh(mesh_x.verts @ random_rotation(1).T, mesh_x.faces).permuted(perm)
    direct = match(mesh_x, mesh_y, config=replace(SMALL, max_verts=0))
    lifted = match(mesh_x, mesh_y, config=replace(SMALL, max_verts=900))
    assert torch.equal(direct.p2p_yx, perm)
    assert lifted.p2p_yx.shape == (mesh_y.n_verts,) and lifted.p2p_yx_init.shape == (mesh_y.n_verts,)
    assert {"simplify", "lift"} <= set(lifted.timings)
    err = (mesh_x.verts[lifted.p2p_yx] - mesh_x.verts[perm]).norm(dim=1) / mesh_x.area ** 0.5
    edge = (mesh_x.verts[mesh_x.faces[:, 0]] - mesh_x.verts[mesh_x.faces[:, 1]]).norm(dim=1).mean() / mesh_x.area ** 0.5
    assert float(err.mean()) < 0.5 * float(edge)
    # the polish runs on the original vertices after the lift (a polish of the proxies' map, lifted,
    # left 1 vertex in 2562 off): the exact map again
    assert torch.equal(lifted.p2p_yx, perm)


def test_subdivision_keeps_the_surface_and_the_vertex_order():
    """Midpoint subdivision: the input's vertices first and unchanged, every new one at an edge's
    midpoint, 4x the faces a round, the same area; rounds stop below ``max_verts``."""
    mesh = bumpy_sphere(2)  # 162 vertices, 480 edges
    fine = multires.subdivide(mesh, 600)
    assert fine.n_verts == 162 + 480 and fine.n_faces == 4 * mesh.n_faces
    assert torch.equal(fine.verts[:162], mesh.verts)
    assert abs(fine.area - mesh.area) < 1e-12 * mesh.area
    assert (fine.edges_unique()[1] == 2).all()  # closed and manifold, as the input

    def volume(m):  # signed: the winding is kept
        v, f = m.verts, m.faces
        return float(torch.linalg.det(torch.stack([v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]], dim=1)).sum()) / 6

    assert abs(volume(fine) - volume(mesh)) < 1e-12 * abs(volume(mesh))
    edges = torch.from_numpy(mesh.edges_unique()[0])
    midpoints = 0.5 * (mesh.verts[edges[:, 0]] + mesh.verts[edges[:, 1]])
    d = torch.cdist(fine.verts[162:], midpoints).min(dim=1).values
    assert float(d.max()) < 1e-6  # cdist rounding
    assert multires.subdivide(mesh, 2000).n_verts == 2562  # two rounds
    assert multires.subdivide(mesh, 2000, max_verts=2000).n_verts == 642  # a third would overshoot
    assert multires.subdivide(mesh, 100) is mesh


def test_a_coarse_mesh_is_matched_on_a_subdivided_proxy():
    """Below ``min_verts`` both meshes are solved on subdivided copies and the map comes back on
    their own vertices: a rotated, permuted copy is still matched exactly, and the map has one
    entry per vertex of y."""
    mesh_x = bumpy_sphere(3)
    perm = torch.randperm(mesh_x.n_verts, generator=torch.Generator().manual_seed(0))
    mesh_y = tf.TriangleMesh(mesh_x.verts @ random_rotation(1).T, mesh_x.faces).permuted(perm)
    result = match(mesh_x, mesh_y, config=replace(SMALL, min_verts=2000), descriptor="wks")
    assert {"subdivide", "lift"} <= set(result.timings) and "simplify" not in result.timings
    assert torch.equal(result.p2p_yx, perm)
    # a given basis fixes the discretisation: that mesh is not subdivided
    basis = tf.SpectralBasis.from_mesh(mesh_x.normalised(), k=40)
    given = match(mesh_x, mesh_x, config=replace(SMALL, min_verts=2000), descriptor="wks", basis_x=basis, basis_y=basis)
    assert "subdivide" not in given.timings


@pytest.mark.parametrize("budget", [-1, 50, 2.5, True])
def test_invalid_budget_is_refused(budget):
    mesh = bumpy_sphere(2)
    with pytest.raises(ValueError, match="max_verts"):
        match(mesh, mesh, config=replace(SMALL, max_verts=budget))


def test_cli_budget_flag(tmp_path, capsys):
    """``--max-verts`` reaches the pipeline: the map file keeps one line per original vertex of y,
    and a budget too small for the basis exits 2 with the flag named."""
    from torch_fmaps.cli import main as cli_main

    mesh = bumpy_sphere(4)
    mesh.save(tmp_path / "x.off")
    mesh.permuted(torch.randperm(mesh.n_verts, generator=torch.Generator().manual_seed(1))).save(tmp_path / "y.off")
    common = [str(tmp_path / "x.off"), str(tmp_path / "y.off"), "--out", str(tmp_path / "map.txt"),
              "--descriptor", "wks", "--k", "20", "--k-final", "40"]
    assert cli_main(["match", *common, "--max-verts", "900"]) == 0
    assert len((tmp_path / "map.txt").read_text().split()) == mesh.n_verts
    assert cli_main(["match", *common, "--max-verts", "10"]) == 2
    assert "--max-verts" in capsys.readouterr().err


def test_simplification_from_several_threads_gives_the_one_thread_result():
    """fast-simplification is not thread-safe (its C++ core keeps the mesh in globals): TOSCA_fullres
    david0 and david1 simplified at once, in two threads, came out different from one at a time
    on 3 of 16, silently. Proxies made from several threads, as matches run side by side in a
    thread pool, take turns and come out as when made one at a time."""
    from concurrent.futures import ThreadPoolExecutor

    from conftest import DATA_DIR

    paths = [DATA_DIR / "TOSCA_fullres" / "off" / f"david{i}.off" for i in (0, 1)]
    if not all(p.is_file() for p in paths):
        pytest.skip("benchmark data ../shared/data/TOSCA_fullres not present")
    meshes = [tf.TriangleMesh.load(p, validate=False) for p in paths]
    alone = [multires.simplify(m, 10000) for m in meshes]
    with ThreadPoolExecutor(2) as pool:
        proxies = list(pool.map(lambda i: multires.simplify(meshes[i % 2], 10000), range(8)))
    for i, proxy in enumerate(proxies):
        assert torch.equal(proxy.faces, alone[i % 2].faces) and torch.equal(proxy.verts, alone[i % 2].verts)
