"""Batched heat-method geodesics: potpourri3d's distances, closed forms, blocks, permutations, fallback."""

from __future__ import annotations

import numpy as np
import pytest
import torch

import torch_fmaps.metrics as metrics
from torch_fmaps import TriangleMesh
from torch_fmaps.geodesics import (
    DELAUNAY_EPS,
    HeatGeodesicSolver,
    PotpourriHeatSolver,
    UnsupportedMeshError,
    _face_areas,
    _halfedge_cotan,
    heat_solver,
    intrinsic_delaunay_cover,
    tufted_cover,
)
from torch_fmaps.metrics import GeodesicCache, heat_geodesic_rows, streamed_distances

from conftest import icosphere


def grid_faces(n: int) -> np.ndarray:
    """Faces of an ``n × n`` vertex grid, two triangles per cell."""
    cells = [(i * n + j, i * n + j + 1, (i + 1) * n + j + 1, (i + 1) * n + j)
             for i in range(n - 1) for j in range(n - 1)]
    return np.array([f for a, b, c, d in cells for f in ((a, b, c), (a, c, d))])


def sliver_grid(n: int = 20, seed: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """A curved sheet with a boundary whose cells are jittered into slivers (hundreds of flips)."""
    xs = np.linspace(0.0, 1.0, n)
    yy, xx = np.meshgrid(xs, xs, indexing="ij")
    verts = np.stack([xx.ravel(), yy.ravel(), np.zeros(n * n)], axis=1)
    verts[:, 0] += np.random.default_rng(seed).uniform(-0.45, 0.45, n * n) / (n - 1)
    verts[:, 2] = 0.3 * np.sin(3.0 * verts[:, 0])
    return verts, grid_faces(n)


def stretched_sphere() -> tuple[np.ndarray, np.ndarray]:
    """A closed icosphere stretched 3× along x: its thin triangles need flips."""
    sphere = icosphere(3)
    return sphere.verts.numpy() * np.array([3.0, 1.0, 1.0]), sphere.faces.numpy()


def reference_rows(verts: np.ndarray, faces: np.ndarray, sources: np.ndarray) -> np.ndarray:
    return np.concatenate([rows for _, rows in PotpourriHeatSolver(verts, faces).rows(sources)])


# ------------------------------------------------------------------ the intrinsic triangulation
def test_tufted_cover_glues_every_halfedge_to_an_opposite_one():
    verts, faces = sliver_grid(8)
    faces[::5] = faces[::5, [0, 2, 1]]  # inconsistent orientation must glue too
    tri = tufted_cover(verts, faces)
    h = np.arange(tri.twin.size)
    tail, tip = tri.faces.reshape(-1), np.roll(tri.faces, -1, axis=1).reshape(-1)
    assert np.array_equal(tri.twin[tri.twin], h) and not np.any(tri.twin == h)
    assert np.array_equal(tail[tri.twin], tip) and np.array_equal(tip[tri.twin], tail)
    assert np.array_equal(tri.lengths.reshape(-1)[tri.twin], tri.lengths.reshape(-1))


def test_flips_reach_delaunay_and_keep_area_and_topology():
    for verts, faces in (sliver_grid(), stretched_sphere()):
        before = tufted_cover(verts, faces)
        tri = intrinsic_delaunay_cover(verts, faces)
        assert tri.n_flips > 50
        weight = _halfedge_cotan(tri.lengths, _face_areas(tri.lengths)).reshape(-1)
        assert (weight + weight[tri.twin]).min() >= -DELAUNAY_EPS
        assert _face_areas(tri.lengths).sum() == pytest.approx(_face_areas(before.lengths).sum(), rel=1e-12)
        assert np.array_equal(tri.twin[tri.twin], np.arange(tri.twin.size))
        assert tri.faces.shape == before.faces.shape


# ------------------------------------------------------------------ the distances
@pytest.mark.parametrize("mesh", ["sliver_grid", "stretched_sphere"])
def test_batched_rows_equal_potpourri3d(mesh):
    verts, faces = {"sliver_grid": sliver_grid, "stretched_sphere": stretched_sphere}[mesh]()
    sources = np.array([0, 17, 101, 250, 399])
    new = HeatGeodesicSolver(verts, faces).solve(sources).T
    ref = reference_rows(verts, faces, sources)
    assert np.abs(new - ref).max() <= 1e-9 * ref.max()


def test_sphere_distance_is_radius_times_angle():
    sphere = icosphere(4, radius=2.0)
    verts = sphere.verts.numpy()
    sources = np.array([0, 7, 100, 2000])
    dist = HeatGeodesicSolver(verts, sphere.faces.numpy()).solve(sources).T
    exact = 2.0 * np.arccos(np.clip(verts[sources] @ verts.T / 4.0, -1.0, 1.0))
    err = np.abs(dist - exact) / (2.0 * np.pi)  # fractions of the half circumference
    assert err.max() < 0.02 and err.mean() < 0.008  # measured 0.0093 and 0.0041 at t = h²


def test_flat_grid_distance_is_euclidean():
    n = 21
    xs = np.linspace(0.0, 1.0, n)
    yy, xx = np.meshgrid(xs, xs, indexing="ij")
    verts = np.stack([xx.ravel(), yy.ravel(), np.zeros(n * n)], axis=1)
    sources = np.array([0, 220, 440])
    dist = HeatGeodesicSolver(verts, grid_faces(n)).solve(sources).T
    exact = np.linalg.norm(verts[sources][:, None] - verts[None], axis=2)
    assert np.abs(dist - exact).max() < 0.05 and np.abs(dist - exact).mean() < 0.015


def test_block_size_and_source_order_do_not_change_rows():
    verts, faces = stretched_sphere()
    solver = HeatGeodesicSolver(verts, faces)
    sources = np.random.default_rng(0).choice(verts.shape[0], 23, replace=False)
    by_block = {b: np.concatenate([rows for _, rows in solver.rows(sources, block=b)]) for b in (1, 7, 23)}
    assert np.allclose(by_block[1], by_block[7], rtol=0, atol=1e-12)
    assert np.allclose(by_block[1], by_block[23], rtol=0, atol=1e-12)
    perm = np.random.default_rng(1).permutation(sources.size)
    permuted = np.concatenate([rows for _, rows in solver.rows(sources[perm], block=7)])
    assert np.allclose(permuted, by_block[7][perm], rtol=0, atol=1e-12)
    assert np.all(by_block[1][np.arange(sources.size), sources] == 0.0)  # zero at the source


def test_metrics_paths_agree_and_round_trip_the_disk_cache(tmp_path):
    verts, faces = sliver_grid()
    mesh = TriangleMesh(torch.from_numpy(verts), torch.from_numpy(faces), name="sliver")
    sources = np.array([3, 50, 50, 390])
    rows = heat_geodesic_rows(mesh, torch.from_numpy(sources), block=3)
    assert np.abs(rows - reference_rows(verts, faces, sources)).max() <= 1e-9 * rows.max()
    targets = np.array([0, 399, 7, 12])
    streamed = streamed_distances(mesh, sources, targets, block=2, progress=False)
    assert np.allclose(streamed, rows[np.arange(4), targets], rtol=0, atol=1e-12)
    GeodesicCache(tmp_path).rows(mesh, torch.from_numpy(sources))
    fresh = GeodesicCache(tmp_path).rows(mesh, torch.from_numpy(sources)).numpy()  # read from disk
    assert np.array_equal(fresh, rows.astype(np.float32).astype(np.float64))


def test_non_manifold_mesh_falls_back_to_potpourri3d():
    verts, faces = sliver_grid(8)
    fin = np.array([[faces[10, 0], faces[10, 2], verts.shape[0]]])  # a third face on an interior edge
    verts, faces = np.vstack([verts, [[0.5, 0.5, 1.0]]]), np.vstack([faces, fin])
    with pytest.raises(UnsupportedMeshError, match="non-manifold"):
        HeatGeodesicSolver(verts, faces)
    with pytest.warns(UserWarning, match="fall back to potpourri3d"):
        solver = heat_solver(verts, faces, name="fin")
    assert isinstance(solver, PotpourriHeatSolver)
    mesh = TriangleMesh(torch.from_numpy(verts), torch.from_numpy(faces), name="fin")
    with pytest.warns(UserWarning, match="fall back"):
        rows = heat_geodesic_rows(mesh, torch.tensor([0, 5]))
    assert np.array_equal(rows, reference_rows(verts, faces, np.array([0, 5])))


def test_cache_key_changes_with_the_engine_version(monkeypatch):
    verts, faces = sliver_grid(5)
    mesh = TriangleMesh(torch.from_numpy(verts), torch.from_numpy(faces))
    key = metrics.mesh_hash(mesh)
    monkeypatch.setattr(metrics, "GEODESIC_CACHE_VERSION", 1)  # entries of potpourri3d's own rows
    assert metrics.mesh_hash(mesh) != key


def test_tosca_rows_equal_potpourri3d_through_a_delaunay_tie(data_dir):
    # david0 holds a cocircular quad: checking the edges in another order than geometry-central's
    # left its two sheets with different diagonals and moved rows by 3e-4 of their maximum.
    mesh = TriangleMesh.load(data_dir / "TOSCA_r" / "off" / "david0.off")
    verts, faces = mesh.verts.numpy(), mesh.faces.numpy()
    sources = np.array([180, 1535, 4000])
    new = HeatGeodesicSolver(verts, faces).solve(sources).T
    ref = reference_rows(verts, faces, sources)
    assert np.abs(new - ref).max() <= 1e-10 * ref.max()
