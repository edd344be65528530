"""Losses (unsupervised and ground-truth): zero exactly where theory says, positive elsewhere, chunking exact."""

from __future__ import annotations

import pytest
import torch

import torch_fmaps as tf
from torch_fmaps.losses import (BijectivityLoss, DescriptorCommutativityLoss, LaplacianCommutativityLoss,
                                OrientationLoss, OrthogonalityLoss, SoftCorrespondenceLoss, SoftMapCouplingLoss,
                                SupervisedFMapLoss, SupervisedObjective, UnsupervisedObjective)
from torch_fmaps.pointwise import p2p_to_fmap

from conftest import bumpy_sphere, icosphere, random_rotation


@pytest.fixture(scope="module")
def pair():
    mesh = bumpy_sphere(2)
    perm = torch.randperm(mesh.n_verts, generator=torch.Generator().manual_seed(0))
    basis_x = tf.SpectralBasis.from_mesh(mesh, 20)
    basis_y = tf.SpectralBasis.from_mesh(mesh.permuted(perm), 20)
    return basis_x, basis_y, perm


def random_orthogonal(k: int, seed: int) -> torch.Tensor:
    q, _ = torch.linalg.qr(torch.randn(k, k, dtype=torch.float64, generator=torch.Generator().manual_seed(seed)))
    return q


def test_orthogonality_and_bijectivity():
    Q = random_orthogonal(10, 0)
    assert OrthogonalityLoss()(Q) < 1e-24
    assert OrthogonalityLoss()(2 * Q) == pytest.approx(10 * 3**2)  # ‖4I − I‖² = 9 k
    A = torch.randn(10, 10, dtype=torch.float64, generator=torch.Generator().manual_seed(1)) + 5 * torch.eye(10)
    assert BijectivityLoss()(A, torch.linalg.inv(A)) < 1e-20
    assert BijectivityLoss()(A, A) > 1.0
    batched = torch.stack([Q, 2 * Q])
    assert OrthogonalityLoss()(batched) == pytest.approx(45.0)


def test_laplacian_commutativity_zero_for_ground_truth(pair):
    basis_x, basis_y, _ = pair
    loss = LaplacianCommutativityLoss(weight=1.0)
    eye = torch.eye(20, dtype=torch.float64)
    assert loss(eye, basis_x, basis_y) < 1e-16  # same shape, same spectrum
    swap = eye[[1, 0] + list(range(2, 20))]
    assert loss(swap, basis_x, basis_y) > 1e-6
    assert LaplacianCommutativityLoss(1.0, kind="resolvent")(eye, basis_x, basis_y) < 1e-16


def test_descriptor_commutativity_zero_for_ground_truth(pair):
    basis_x, basis_y, perm = pair
    feat_x = tf.wks(basis_x, 8)
    feat_y = feat_x[perm]
    loss = DescriptorCommutativityLoss()
    eye = torch.eye(20, dtype=torch.float64)
    assert loss(eye, feat_x, feat_y, basis_x, basis_y) < 1e-16
    assert loss(random_orthogonal(20, 3), feat_x, feat_y, basis_x, basis_y) > 1e-4


def test_soft_coupling_zero_for_sharp_matching_features(pair):
    basis_x, basis_y, perm = pair
    n = basis_x.n
    feat_x = torch.eye(n, dtype=torch.float64)  # every vertex its own direction
    feat_y = feat_x[perm]
    loss = SoftMapCouplingLoss(tau=1e-3, chunk=100)
    eye = torch.eye(20, dtype=torch.float64)
    assert loss(eye, feat_x, feat_y, basis_x, basis_y) < 1e-12


def test_soft_coupling_chunked_equals_unchunked_with_gradients(pair):
    basis_x, basis_y, perm = pair
    g = torch.Generator().manual_seed(4)
    feat_x = torch.randn(basis_x.n, 6, dtype=torch.float64, generator=g, requires_grad=True)
    feat_y = torch.randn(basis_y.n, 6, dtype=torch.float64, generator=g, requires_grad=True)
    C = torch.randn(20, 20, dtype=torch.float64, generator=g)
    grads = []
    for chunk in (37, 10_000):
        value = SoftMapCouplingLoss(tau=0.2, chunk=chunk)(C, feat_x, feat_y, basis_x, basis_y)
        grads.append((value.detach(), *torch.autograd.grad(value, (feat_x, feat_y))))
    for a, b in zip(*grads):
        assert torch.allclose(a, b, rtol=1e-10, atol=1e-12)


def test_losses_are_differentiable_in_C(pair):
    basis_x, basis_y, _ = pair
    C = torch.randn(20, 20, dtype=torch.float64, requires_grad=True)
    feat = tf.wks(basis_x, 4)
    total = (OrthogonalityLoss()(C) + LaplacianCommutativityLoss()(C, basis_x, basis_x)
             + DescriptorCommutativityLoss()(C, feat, feat, basis_x, basis_x) + BijectivityLoss()(C, C.T))
    total.backward()
    assert torch.isfinite(C.grad).all() and C.grad.abs().sum() > 0


def _copy_and_map(mesh: tf.TriangleMesh, mirror: bool, k: int):
    """A rigidly moved (or mirrored, faces rewound to stay outward) copy, and the functional map
    ``Φ_yᵀ A_y Φ_x`` of the identity vertex correspondence."""
    verts = mesh.verts @ random_rotation(2).T
    faces = mesh.faces
    if mirror:
        verts, faces = verts * torch.tensor([-1.0, 1.0, 1.0], dtype=verts.dtype), faces[:, [0, 2, 1]]
    copy = tf.TriangleMesh(verts, faces)
    basis_x, basis_y = tf.SpectralBasis.from_mesh(mesh, k), tf.SpectralBasis.from_mesh(copy, k)
    C_xy = basis_y.evecs.T @ (basis_y.mass[:, None] * basis_x.evecs)
    return copy, basis_x, basis_y, C_xy


@pytest.mark.parametrize("mirror, expected", [(False, 0.0), (True, 2.0)])
def test_orientation_loss_tells_a_map_from_its_mirror_image(mirror, expected):
    """0 for the map of a rigid copy, exactly 2 for the map of a mirror image (its orientation
    operators are the negated ones), although every other loss is the same for both."""
    mesh = bumpy_sphere(2)
    copy, basis_x, basis_y, C_xy = _copy_and_map(mesh, mirror, 15)
    feat = tf.wks(basis_x, 6)
    loss = OrientationLoss()(C_xy, feat, feat, basis_x, basis_y, mesh.faces, copy.faces)
    assert float(loss) == pytest.approx(expected, abs=1e-8)
    objective = UnsupervisedObjective(orientation=1.0)
    total, terms = objective(C_xy, C_xy.T, feat, feat, basis_x, basis_y, mesh.faces, copy.faces)
    assert terms["orientation"] == pytest.approx(2 * expected, abs=1e-8)
    assert terms["orthogonality"] < 1e-10 and terms["bijectivity"] < 1e-10
    with pytest.raises(ValueError, match="needs faces_x and faces_y"):
        objective(C_xy, C_xy.T, feat, feat, basis_x, basis_y)


def test_orientation_loss_gradcheck():
    mesh = bumpy_sphere(1)
    copy, basis_x, basis_y, C_xy = _copy_and_map(mesh, False, 6)
    feat_x = tf.wks(basis_x, 3).detach().requires_grad_(True)
    feat_y = tf.wks(basis_y, 3)
    C = (C_xy + 0.1 * random_orthogonal(6, 5)).requires_grad_(True)
    loss = OrientationLoss(0.7)
    assert torch.autograd.gradcheck(
        lambda C, fx: loss(C, fx, feat_y, basis_x, basis_y, mesh.faces, copy.faces), (C, feat_x))


# ------------------------------------------------------------------ ground-truth losses
def mirror_symmetric_shape() -> tuple[tf.TriangleMesh, torch.Tensor]:
    """A bumpy ellipsoid symmetric under x -> -x (its bumps come in mirrored pairs; the icosphere's
    vertices are mapped onto vertices by the reflection), and the mirror map ``(n,)``."""
    sphere = icosphere(3)
    v = sphere.verts
    dirs = torch.tensor([[0.6, 0.7, 0.2], [-0.6, 0.7, 0.2], [0.0, -0.5, 0.8]], dtype=torch.float64)
    dirs = dirs / dirs.norm(dim=1, keepdim=True)
    radius = 1.0 + (torch.tensor([0.3, 0.3, 0.2], dtype=torch.float64) * torch.exp(4.0 * (v @ dirs.T - 1.0))).sum(1)
    verts = v * radius[:, None] * torch.tensor([1.0, 1.3, 0.8], dtype=torch.float64)
    reflected = verts * torch.tensor([-1.0, 1.0, 1.0], dtype=torch.float64)
    dist, mirror = torch.cdist(reflected, verts).min(1)
    assert float(dist.max()) < 1e-6
    return tf.TriangleMesh(verts, sphere.faces), mirror


def test_supervised_fmap_loss_is_zero_for_the_ground_truth(pair):
    """A permuted copy: the ground truth is the identity in the spectral domain, so the loss of
    ``I`` is 0 and of any other orthogonal map positive."""
    basis_x, basis_y, perm = pair
    eye = torch.eye(20, dtype=torch.float64)
    loss = SupervisedFMapLoss()
    assert float(loss(eye, eye, perm, basis_x, basis_y)) < 1e-18
    assert float(loss(eye[:12, :15], None, perm, basis_x, basis_y)) < 1e-18  # truncated, one direction
    Q = random_orthogonal(20, 7)
    assert float(loss(Q, Q.T, perm, basis_x, basis_y)) > 1.0


def test_supervised_fmap_loss_tells_a_map_from_its_mirror_image():
    """On a left-right symmetric shape the mirror map's C is ``diag(±1)`` (–1 on antisymmetric
    eigenfunctions): orthogonal, so the unsupervised terms cannot tell it from the truth, while the
    supervised loss is exactly ``4`` per antisymmetric function and direction."""
    mesh, mirror = mirror_symmetric_shape()
    basis = tf.SpectralBasis.from_mesh(mesh, 12)
    identity = torch.arange(mesh.n_verts)
    C_true = p2p_to_fmap(identity, basis, basis)
    C_mirror = p2p_to_fmap(mirror, basis, basis)
    signs = C_mirror.diagonal()
    assert torch.allclose(C_mirror, torch.diag(signs), atol=1e-9) and torch.allclose(signs.abs(), torch.ones_like(signs))
    n_odd = int((signs < 0).sum())
    assert n_odd >= 2
    loss = SupervisedFMapLoss(0.5)
    assert float(loss(C_true, C_true.T, identity, basis, basis)) < 1e-18
    assert float(loss(C_mirror, C_mirror.T, identity, basis, basis)) == pytest.approx(0.5 * 2 * 4 * n_odd)
    assert float(OrthogonalityLoss()(C_mirror)) < 1e-16 and float(BijectivityLoss()(C_mirror, C_mirror.T)) < 1e-16


def test_soft_correspondence_closed_form():
    """One-hot features: every similarity is 1 (the true vertex) or 0, so the cross-entropy per row
    is ``log(1 + (n-1) e^{-1/τ})`` at the truth and ``log(e^{1/τ} + n - 1)`` at a wrong vertex;
    the loss is their area-weighted mean."""
    mesh, mirror = mirror_symmetric_shape()
    n, tau = mesh.n_verts, 0.5
    perm = torch.randperm(n, generator=torch.Generator().manual_seed(2))
    feat_x = torch.eye(n, dtype=torch.float64)
    feat_y = feat_x[perm]
    mass = tf.SpectralBasis.from_mesh(mesh, 4).mass[perm]
    loss = SoftCorrespondenceLoss(2.0, tau=tau, chunk=100)
    right = torch.log1p(torch.tensor((n - 1) * torch.e ** (-1 / tau), dtype=torch.float64))
    wrong = torch.log(torch.tensor(torch.e ** (1 / tau) + n - 1, dtype=torch.float64))
    assert float(loss(feat_x, feat_y, perm, mass)) == pytest.approx(2.0 * float(right), rel=1e-12)
    target = mirror[perm]  # the mirror image of each vertex's truth
    moved = (target != perm).to(torch.float64)
    expected = 2.0 * float((mass * (moved * wrong + (1 - moved) * right)).sum() / mass.sum())
    assert float(loss(feat_x, feat_y, target, mass)) == pytest.approx(expected, rel=1e-12)
    with pytest.raises(ValueError, match="one entry per vertex of y"):
        loss(feat_x, feat_y, perm[:-1], mass)


def test_ground_truth_losses_gradcheck():
    g = torch.Generator().manual_seed(3)
    mesh = bumpy_sphere(1)
    basis = tf.SpectralBasis.from_mesh(mesh, 6)
    perm = torch.randperm(mesh.n_verts, generator=g)
    C_xy = torch.randn(6, 6, dtype=torch.float64, generator=g, requires_grad=True)
    C_yx = torch.randn(6, 6, dtype=torch.float64, generator=g, requires_grad=True)
    assert torch.autograd.gradcheck(lambda a, b: SupervisedFMapLoss(0.3)(a, b, perm, basis, basis), (C_xy, C_yx))
    n = 30
    feat_x = torch.randn(n, 4, dtype=torch.float64, generator=g, requires_grad=True)
    feat_y = torch.randn(n, 4, dtype=torch.float64, generator=g, requires_grad=True)
    target = torch.randint(0, n, (n,), generator=g)
    mass = torch.rand(n, dtype=torch.float64, generator=g) + 0.5
    loss = SoftCorrespondenceLoss(0.7, tau=0.3, chunk=7)  # several chunks, checkpointed
    assert torch.autograd.gradcheck(lambda a, b: loss(a, b, target, mass), (feat_x, feat_y))


def test_supervised_objective_adds_the_ground_truth_terms(pair):
    basis_x, basis_y, perm = pair
    g = torch.Generator().manual_seed(5)
    feat_x = torch.randn(basis_x.n, 5, dtype=torch.float64, generator=g)
    feat_y = feat_x[perm]
    C = random_orthogonal(20, 9)
    unsup = dict(orthogonality=1.0, bijectivity=1.0, laplacian=1e-3, coupling=1.0, tau=0.07)
    base_total, base_terms = UnsupervisedObjective(**unsup)(C, C.T, feat_x, feat_y, basis_x, basis_y)
    objective = SupervisedObjective(fmap_supervision=0.5, soft_correspondence=0.2, tau_correspondence=0.1, **unsup)
    total, terms = objective(C, C.T, feat_x, feat_y, basis_x, basis_y, p2p_yx=perm)
    assert terms["fmap_supervision"] == pytest.approx(float(SupervisedFMapLoss(0.5)(C, C.T, perm, basis_x, basis_y)))
    assert terms["soft_correspondence"] == pytest.approx(
        float(SoftCorrespondenceLoss(0.2, tau=0.1)(feat_x, feat_y, perm, basis_y.mass)))
    assert float(total) == pytest.approx(float(base_total) + terms["fmap_supervision"] + terms["soft_correspondence"])
    assert {k: terms[k] for k in base_terms} == pytest.approx(base_terms)
