"""Multiplicative and orientation operators: against direct formulas, padding, gradients, orientation."""

from __future__ import annotations

import pytest
import torch

import torch_fmaps.fmap.operators as operators
from torch_fmaps import SpectralBasis, TriangleMesh, wks
from torch_fmaps.errors import ShapeError
from torch_fmaps.fmap import BasisBatch
from torch_fmaps.fmap.operators import multiplicative_operators, orientation_operators

from layer_helpers import bumpy_sphere, random_features


@pytest.fixture(scope="module")
def mesh() -> TriangleMesh:
    return bumpy_sphere(2)


@pytest.fixture(scope="module")
def basis(mesh) -> SpectralBasis:
    return SpectralBasis.from_mesh(mesh, 12)


def test_multiplicative_matches_einsum_and_is_symmetric(basis, monkeypatch):
    monkeypatch.setattr(operators, "BLOCK_ENTRIES", 500)  # many column blocks and vertex chunks
    F = random_features(basis.n, 5, 0)
    X = multiplicative_operators(F, basis)
    ref = torch.einsum("n,na,np,nb->pab", basis.mass, basis.evecs, F, basis.evecs)
    assert X.shape == (5, 12, 12)
    assert torch.allclose(X, ref, atol=1e-13)
    assert torch.allclose(X, X.transpose(-1, -2))
    # the operator of the constant function 1 is the identity (Φᵀ A Φ = I)
    one = multiplicative_operators(torch.ones(basis.n, 1, dtype=torch.float64), basis)[0]
    assert torch.allclose(one, torch.eye(12, dtype=torch.float64), atol=1e-10)


def test_multiplicative_batched_and_padded(basis):
    F = random_features(basis.n, 3, 1)
    single = multiplicative_operators(F, basis)
    pad = 7
    feat = torch.cat([F, torch.randn(pad, 3, dtype=torch.float64)])[None]  # garbage in padding
    padded = BasisBatch(torch.cat([basis.evecs, torch.randn(pad, basis.k, dtype=torch.float64)])[None],
                        basis.evals[None], torch.cat([basis.mass, torch.zeros(pad, dtype=torch.float64)])[None])
    assert torch.allclose(multiplicative_operators(feat, padded)[0], single, atol=1e-13)


def test_multiplicative_gradcheck_features_and_basis(basis, monkeypatch):
    monkeypatch.setattr(operators, "BLOCK_ENTRIES", 40)
    n, k = 30, 4
    F = random_features(n, 3, 2).requires_grad_()
    evecs = basis.evecs[:n, :k].clone().requires_grad_()
    mass = basis.mass[:n].clone().requires_grad_()

    def fn(F, evecs, mass):
        return multiplicative_operators(F, BasisBatch(evecs[None], torch.zeros(1, k, dtype=torch.float64), mass[None]))

    assert torch.autograd.gradcheck(fn, (F, evecs, mass))


def test_multiplicative_rejects_mismatched_rows(basis):
    with pytest.raises(ShapeError, match="rows"):
        multiplicative_operators(torch.ones(basis.n + 1, 2, dtype=torch.float64), basis)


def _metric_orientation_operator(mesh: TriangleMesh, basis: SpectralBasis, f: torch.Tensor) -> torch.Tensor:
    """``∫ φ_a ⟨n × ∇f, ∇φ_b⟩`` with explicit per-face gradients and normals (slow reference)."""
    v, faces = mesh.verts, mesh.faces
    normal, area = mesh.face_normals(), mesh.face_areas()
    tri = v[faces]
    edges = [tri[:, 2] - tri[:, 1], tri[:, 0] - tri[:, 2], tri[:, 1] - tri[:, 0]]
    grad_bary = [torch.linalg.cross(normal, e, dim=1) / (2 * area[:, None]) for e in edges]

    def grad(h):  # (n,) or (n, k) -> (m, 3) or (m, k, 3)
        h = h[:, None] if h.ndim == 1 else h
        return sum(h[faces[:, i]][:, :, None] * grad_bary[i][:, None, :] for i in range(3))

    rot = torch.linalg.cross(normal, grad(f)[:, 0], dim=1)  # n × ∇f
    inner = (grad(basis.evecs) * rot[:, None, :]).sum(-1)  # (m, k)
    return basis.evecs[faces].mean(1).T @ (area[:, None] * inner)


def test_orientation_matches_metric_formula_and_is_antisymmetric(mesh, basis):
    F = wks(basis, 4)
    O = orientation_operators(F, basis, mesh.faces)
    assert O.shape == (4, 12, 12)
    for p in range(4):
        assert torch.allclose(O[p], _metric_orientation_operator(mesh, basis, F[:, p]), atol=1e-12)
    # n × ∇f is divergence-free, so the operator is antisymmetric on a closed mesh
    assert float((O + O.transpose(-1, -2)).abs().max()) < 1e-12 * float(O.abs().max())
    assert torch.allclose(orientation_operators(F, basis, mesh.faces, reversing=True), -O)
    # chunking over channels does not change anything
    assert torch.allclose(orientation_operators(F, basis, mesh.faces, channel_chunk=1), O, atol=1e-14)


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_orientation_vertexwise_path_equals_face_form(mesh, basis, dtype):
    """Without autograd the operators are built on the vertices (one sparse product and one GEMM);
    with it, on the faces. Same numbers on a closed mesh, on one with a boundary (faces removed)
    and on one with non-manifold edges (faces repeated, some reversed), for every channel
    chunking and in both dtypes."""
    keep = torch.arange(mesh.faces.shape[0]) % 7 != 0  # holes everywhere: many boundary edges
    repeated = torch.cat([mesh.faces, mesh.faces[:3], mesh.faces[3:6, [0, 2, 1]]])
    F = random_features(basis.n, 5, 4).to(dtype)
    tol = 1e-12 if dtype == torch.float64 else 1e-5
    for faces in (mesh.faces, mesh.faces[keep], repeated):
        with torch.no_grad():
            fast = orientation_operators(F, basis, faces)
            chunked = orientation_operators(F, basis, faces, channel_chunk=2, reversing=True)
        face_form = orientation_operators(F.clone().requires_grad_(), basis, faces).detach()
        scale = float(face_form.abs().max())
        assert float((fast - face_form).abs().max()) < tol * scale
        assert float((chunked + face_form).abs().max()) < tol * scale
        assert fast.dtype == dtype and fast.shape == (5, basis.k, basis.k)


def test_orientation_gradcheck():
    mesh = bumpy_sphere(1)
    basis = SpectralBasis.from_mesh(mesh, 5)
    F = random_features(mesh.n_verts, 2, 3).requires_grad_()
    assert torch.autograd.gradcheck(lambda F: orientation_operators(F, basis, mesh.faces), (F,))


def test_orientation_tells_a_map_from_its_mirror_image():
    """On a mirror-symmetric shape the reflection commutes with every multiplicative operator of an
    intrinsic descriptor, like the identity; only the orientation operators tell them apart."""
    mesh = bumpy_sphere(2, mirror_symmetric=True)
    v = mesh.verts
    mirrored = v * torch.tensor([-1.0, 1.0, 1.0], dtype=torch.float64)
    refl = torch.cdist(mirrored, v).argmin(1)  # vertex i of the mirror image is vertex refl[i]
    assert torch.allclose(v[refl], mirrored, atol=1e-9)
    basis = SpectralBasis.from_mesh(mesh, 10)
    C_id = torch.eye(10, dtype=torch.float64)
    C_refl = basis.pinv @ basis.evecs[refl]
    F = wks(basis, 6)
    X = multiplicative_operators(F, basis)
    O = orientation_operators(F, basis, mesh.faces)

    def comm(C, A, B):
        return float((C @ A - B @ C).norm() / A.norm())

    assert comm(C_refl, X, X) < 1e-6  # intrinsic descriptors cannot tell
    assert comm(C_id, O, O) < 1e-12
    assert comm(C_refl, O, O) > 0.5  # the reflection reverses orientation ...
    assert comm(C_refl, O, -O) < 1e-6  # ... so it anticommutes with these operators


def test_multiplicative_with_redundant_channels_is_exact(basis):
    """12 channels spanning only 4 directions take the rank-compressed path; same result, same
    gradients (features and eigenvectors) as the direct formula."""
    F = (random_features(basis.n, 4, 9) @ random_features(4, 12, 10)).requires_grad_()
    evecs = basis.evecs.clone().requires_grad_()
    X = multiplicative_operators(F, SpectralBasis(evecs, basis.evals, basis.mass))
    ref = torch.einsum("n,na,np,nb->pab", basis.mass, evecs, F, evecs)
    assert torch.allclose(X, ref, atol=1e-12)
    G = torch.randn_like(X)
    g = torch.autograd.grad((X * G).sum(), (F, evecs))
    g_ref = torch.autograd.grad((ref * G).sum(), (F, evecs))
    for a, b in zip(g, g_ref):
        assert torch.allclose(a, b, atol=1e-12)
