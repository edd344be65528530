"""Laplacian, eigenbasis and its cache: closed-form spectra, invariances, orthonormality."""

from __future__ import annotations

import numpy as np
import pytest
import torch

import torch_fmaps.spectral as spectral
from torch_fmaps import BasisError, MeshError, SpectralBasis, TriangleMesh, cotangent_laplacian

from conftest import icosphere, random_rotation


def test_laplacian_symmetric_psd_annihilates_constants(bumpy):
    W, mass = cotangent_laplacian(bumpy.verts.numpy(), bumpy.faces.numpy())
    assert abs(W - W.T).max() < 1e-12
    assert np.abs(W @ np.ones(bumpy.n_verts)).max() < 1e-10
    x = np.random.default_rng(0).normal(size=bumpy.n_verts)
    assert x @ (W @ x) > 0
    assert abs(mass.sum() - bumpy.area) < 1e-10 * bumpy.area


def test_vertex_areas_are_the_lumped_mass(bumpy):
    """TriangleMesh.vertex_areas is the Laplacian's barycentric lumped mass, and follows a permutation."""
    _, mass = cotangent_laplacian(bumpy.verts.numpy(), bumpy.faces.numpy())
    np.testing.assert_allclose(bumpy.vertex_areas().numpy(), mass, rtol=1e-12)
    perm = torch.randperm(bumpy.n_verts, generator=torch.Generator().manual_seed(2))
    assert torch.allclose(bumpy.permuted(perm).vertex_areas(), bumpy.vertex_areas()[perm])


def test_cotan_weights_closed_form_on_right_triangle():
    # right isosceles triangle: angles 90, 45, 45 -> cot = 0, 1, 1
    verts = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]])
    W, mass = cotangent_laplacian(verts, np.array([[0, 1, 2]]))
    # edge (1,2) is opposite the right angle: weight cot(90)/2 = 0
    assert abs(W[1, 2]) < 1e-15
    assert W[0, 1] == pytest.approx(-0.5) and W[0, 2] == pytest.approx(-0.5)
    assert np.allclose(mass, 0.5 / 3)


def test_basis_orthonormal_in_mass_metric(bumpy):
    basis = SpectralBasis.from_mesh(bumpy, k=40)
    gram = basis.evecs.T @ (basis.mass[:, None] * basis.evecs)
    assert torch.allclose(gram, torch.eye(40, dtype=torch.float64), atol=1e-10)
    assert torch.all(basis.evals[1:] >= basis.evals[:-1])
    # first eigenvector: the positive constant 1/sqrt(area), eigenvalue 0
    assert basis.evals[0].abs() < 1e-10
    assert torch.allclose(basis.evecs[:, 0], torch.full((bumpy.n_verts,), bumpy.area**-0.5, dtype=torch.float64),
                          rtol=1e-8)


def test_eigenpairs_satisfy_generalised_problem(bumpy):
    basis = SpectralBasis.from_mesh(bumpy, k=30)
    W, mass = cotangent_laplacian(bumpy.verts.numpy(), bumpy.faces.numpy())
    phi = basis.evecs.numpy()
    residual = W @ phi - mass[:, None] * phi * basis.evals.numpy()
    assert np.abs(residual).max() < 1e-9 * basis.evals.max().item()


def test_sphere_spectrum_converges_to_l_l_plus_1():
    """Unit sphere: λ = l(l+1) with multiplicity 2l+1; the error must shrink with refinement."""
    exact = np.concatenate([np.full(2 * l + 1, l * (l + 1.0)) for l in range(4)])  # 16 values
    errors = []
    for sub in (2, 3, 4):
        evals = SpectralBasis.from_mesh(icosphere(sub), k=16).evals.numpy()
        errors.append(np.abs(evals[1:] - exact[1:]) / exact[1:])
        # multiplicities 1, 3, 5, 7: the spread inside a group is far below the gap to the next
        for l in range(1, 4):
            group = evals[l * l:(l + 1) ** 2]
            assert group.max() - group.min() < 0.05 * (2 * l + 2)
    max_err = [e.max() for e in errors]
    # second-order convergence: halving the edge length divides the error by about 4
    assert max_err[0] / max_err[1] > 3.5 and max_err[1] / max_err[2] > 3.5
    assert max_err[2] < 4e-3


def test_rigid_motion_invariance(bumpy):
    R = random_rotation(3)
    moved = TriangleMesh(bumpy.verts @ R.T + torch.tensor([1.0, -2.0, 0.5], dtype=torch.float64), bumpy.faces)
    a = SpectralBasis.from_mesh(bumpy, k=30)
    b = SpectralBasis.from_mesh(moved, k=30)
    assert torch.allclose(a.evals, b.evals, rtol=1e-9, atol=1e-12)
    assert torch.allclose(a.evecs, b.evecs, atol=1e-7)  # same signs: the sign rule is intrinsic


def test_vertex_permutation_equivariance(bumpy):
    perm = torch.randperm(bumpy.n_verts, generator=torch.Generator().manual_seed(0))
    a = SpectralBasis.from_mesh(bumpy, k=30)
    b = SpectralBasis.from_mesh(bumpy.permuted(perm), k=30)
    assert torch.allclose(a.evals, b.evals, rtol=1e-9, atol=1e-12)
    assert torch.allclose(a.evecs[perm], b.evecs, atol=1e-7)
    assert torch.allclose(a.mass[perm], b.mass)


def test_eigenvalues_scale_as_inverse_area(bumpy):
    a = SpectralBasis.from_mesh(bumpy, k=20)
    b = SpectralBasis.from_mesh(bumpy.scaled(3.0), k=20)
    assert torch.allclose(b.evals[1:] * b.area, a.evals[1:] * a.area, rtol=1e-9)
    assert b.area == pytest.approx(9 * a.area)


def test_robust_laplacian_close_to_cotan_on_good_mesh(bumpy):
    a = SpectralBasis.from_mesh(bumpy, k=20)
    b = SpectralBasis.from_mesh(bumpy, k=20, laplacian="robust")
    rel = (a.evals[1:] - b.evals[1:]).abs() / a.evals[1:]
    assert rel.max() < 2e-2


def test_robust_laplacian_handles_non_manifold():
    sphere = icosphere(2)
    # glue a fin onto an existing edge: that edge becomes non-manifold
    i, j = sphere.faces[0, :2].tolist()
    tip = (sphere.verts[i] + sphere.verts[j]) * 0.75
    verts = torch.cat([sphere.verts, tip[None]])
    faces = torch.cat([sphere.faces, torch.tensor([[i, j, sphere.n_verts]])])
    mesh = TriangleMesh(verts, faces).validate(allow_nonmanifold=True)
    basis = SpectralBasis.from_mesh(mesh, k=10, laplacian="robust")
    assert torch.isfinite(basis.evals).all() and basis.evals[0].abs() < 1e-8


def test_point_cloud_basis():
    pts = icosphere(3).verts
    basis = SpectralBasis.from_points(pts, k=10)
    # sphere again: three eigenvalues near 2 after the constant
    assert torch.allclose(basis.evals[1:4], torch.full((3,), 2.0, dtype=torch.float64), rtol=0.1)


def test_project_unproject_round_trip(bumpy):
    basis = SpectralBasis.from_mesh(bumpy, k=25)
    coeffs = torch.randn(25, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    assert torch.allclose(basis.project(basis.unproject(coeffs)), coeffs, atol=1e-10)
    assert basis.project(torch.ones(bumpy.n_verts)).shape == (25,)
    with pytest.raises(BasisError, match="rows but the basis has"):
        basis.project(torch.ones(bumpy.n_verts + 1))
    with pytest.raises(BasisError, match="coefficients for a basis of size 25"):
        basis.unproject(torch.ones(24))


def test_truncate_and_to(bumpy):
    basis = SpectralBasis.from_mesh(bumpy, k=25)
    small = basis.truncate(10)
    assert small.k == 10 and torch.equal(small.evecs, basis.evecs[:, :10])
    assert torch.allclose(SpectralBasis.from_mesh(bumpy, k=10).evals, small.evals, rtol=1e-9, atol=1e-12)
    f32 = basis.to(dtype=torch.float32)
    assert f32.evecs.dtype == torch.float32 and f32.mass.dtype == torch.float32
    with pytest.raises(BasisError):
        basis.truncate(26)


def test_too_few_vertices_for_k():
    with pytest.raises(MeshError, match="only 42 vertices"):
        SpectralBasis.from_mesh(icosphere(1), k=50)


# ------------------------------------------------------------ cache
def test_cache_hit_returns_identical_arrays(tmp_path, bumpy, monkeypatch):
    first = SpectralBasis.from_mesh(bumpy, k=20, cache_dir=tmp_path)
    files = list(tmp_path.glob("spectral-*.npz"))
    assert len(files) == 1

    def fail(*args, **kwargs):
        raise AssertionError("cache hit must not recompute")

    monkeypatch.setattr(spectral.basis, "eigenbasis", fail)  # the name the basis calls
    second = SpectralBasis.from_mesh(bumpy, k=20, cache_dir=tmp_path)
    assert torch.equal(first.evecs, second.evecs) and torch.equal(first.evals, second.evals)
    assert torch.equal(first.mass, second.mass)


def test_cache_key_depends_on_geometry_k_and_kind(tmp_path, bumpy):
    SpectralBasis.from_mesh(bumpy, k=20, cache_dir=tmp_path)
    SpectralBasis.from_mesh(bumpy, k=21, cache_dir=tmp_path)
    SpectralBasis.from_mesh(bumpy, k=20, cache_dir=tmp_path, laplacian="robust")
    SpectralBasis.from_mesh(bumpy.scaled(2.0), k=20, cache_dir=tmp_path)
    assert len(list(tmp_path.glob("spectral-*.npz"))) == 4


@pytest.mark.parametrize("damage", ["garbage", "truncate"])
def test_corrupt_cache_entry_is_recomputed(tmp_path, bumpy, damage):
    first = SpectralBasis.from_mesh(bumpy, k=20, cache_dir=tmp_path)
    (path,) = tmp_path.glob("spectral-*.npz")
    data = path.read_bytes()
    path.write_bytes(b"not an npz file" if damage == "garbage" else data[: len(data) // 2])
    with pytest.warns(UserWarning, match="corrupt.*recomputing"):
        second = SpectralBasis.from_mesh(bumpy, k=20, cache_dir=tmp_path)
    assert torch.allclose(first.evecs, second.evecs, atol=1e-12)
    third = SpectralBasis.from_mesh(bumpy, k=20, cache_dir=tmp_path)  # rewritten, healthy again
    assert torch.equal(second.evecs, third.evecs)


def test_cache_entry_with_wrong_content_is_not_trusted(tmp_path, bumpy):
    SpectralBasis.from_mesh(bumpy, k=20, cache_dir=tmp_path)
    (path,) = tmp_path.glob("spectral-*.npz")
    with np.load(path) as z:
        arrays = dict(z)
    arrays["evecs"] = arrays["evecs"][:, :19]
    np.savez(path, **arrays)
    with pytest.warns(UserWarning, match="shapes do not match"):
        SpectralBasis.from_mesh(bumpy, k=20, cache_dir=tmp_path)


def test_cache_from_environment(tmp_path, bumpy, monkeypatch):
    monkeypatch.setenv(spectral.CACHE_ENV, str(tmp_path / "envcache"))
    SpectralBasis.from_mesh(bumpy, k=12)
    assert len(list((tmp_path / "envcache").glob("spectral-*.npz"))) == 1


def test_no_cache_by_default(tmp_path, bumpy, monkeypatch):
    monkeypatch.delenv(spectral.CACHE_ENV, raising=False)
    monkeypatch.chdir(tmp_path)
    SpectralBasis.from_mesh(bumpy, k=12)
    assert not list(tmp_path.rglob("*.npz"))


def test_tosca_matches_pyfm_eigenvalues(data_dir):
    pyfm_mesh = pytest.importorskip("pyFM.mesh")
    path = data_dir / "TOSCA_r" / "off" / "cat0.off"
    ours = SpectralBasis.from_mesh(TriangleMesh.load(path), k=50).evals.numpy()
    ref = pyfm_mesh.TriMesh.load(str(path)).process(k=50).eigenvalues
    assert np.max(np.abs(ours[1:] - ref[1:]) / ref[1:]) < 1e-6


def _standard_form(mesh: TriangleMesh):
    import scipy.sparse as sp
    import scipy.sparse.linalg as sla

    W, mass = cotangent_laplacian(mesh.verts.numpy(), mesh.faces.numpy())
    D = sp.diags(1.0 / np.sqrt(mass))
    L = (D @ W @ D).tocsc()
    sigma = -0.01 * 4 * np.pi / mass.sum()
    lu = sla.splu((L - sigma * sp.eye(L.shape[0], format="csc")).tocsc())
    return L, lu.solve, sigma, mass


@pytest.mark.parametrize("k", [10, 40])
def test_block_lanczos_matches_dense_eigh(bumpy, k):
    """The default eigen-solver against LAPACK on the dense matrix: eigenvalues and eigenvectors."""
    L, solve, sigma, mass = _standard_form(bumpy)
    evals, vecs = spectral.block_lanczos(solve, k, sigma, np.sqrt(mass) + 0.1)
    order = np.argsort(evals)
    evals, vecs = evals[order], vecs[:, order]
    ref_vals, ref_vecs = np.linalg.eigh(L.toarray())
    assert np.allclose(evals, ref_vals[:k], rtol=1e-10, atol=1e-10)
    assert np.allclose(vecs.T @ vecs, np.eye(k), atol=1e-12)
    # each eigenvector equals the reference up to sign (the bumpy sphere has simple eigenvalues)
    assert np.allclose(np.abs(np.sum(vecs * ref_vecs[:, :k], axis=0)), 1.0, atol=1e-9)


def test_block_lanczos_deflates_an_exact_eigenvector_start(bumpy):
    """Starting from the constant mode itself (an invariant subspace) still finds all k pairs."""
    L, solve, sigma, mass = _standard_form(bumpy)
    evals, _ = spectral.block_lanczos(solve, 20, sigma, np.sqrt(mass))
    assert np.allclose(np.sort(evals), np.linalg.eigvalsh(L.toarray())[:20], rtol=1e-10, atol=1e-10)


def test_block_lanczos_finds_sevenfold_eigenvalues():
    """Multiplicity 7 > the block size 4 (the sphere's l = 3): all copies found, none skipped."""
    sphere = icosphere(3)
    L, solve, sigma, mass = _standard_form(sphere)
    evals, _ = spectral.block_lanczos(solve, 25, sigma, np.sqrt(mass) + 0.1)
    assert np.allclose(np.sort(evals), np.linalg.eigvalsh(L.toarray())[:25], rtol=1e-9, atol=1e-9)


def test_arpack_fallback_gives_the_same_basis(bumpy, monkeypatch):
    """When the block solver gives up (returns None) ARPACK takes over with the same result."""
    W, mass = cotangent_laplacian(bumpy.verts.numpy(), bumpy.faces.numpy())
    evals, evecs = spectral.eigenbasis(W, mass, 30)
    monkeypatch.setattr(spectral.eigen, "block_lanczos", lambda *a, **kw: None)
    evals_a, evecs_a = spectral.eigenbasis(W, mass, 30)
    assert np.allclose(evals, evals_a, rtol=1e-10, atol=1e-12)
    assert np.allclose(np.abs(np.sum(mass[:, None] * evecs * evecs_a, axis=0)), 1.0, atol=1e-8)
