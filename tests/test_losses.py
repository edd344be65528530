"""Unsupervised losses: zero exactly where theory says, positive elsewhere, chunking exact."""

from __future__ import annotations

import pytest
import torch

import torch_fmaps as tf
from torch_fmaps.losses import (BijectivityLoss, DescriptorCommutativityLoss, LaplacianCommutativityLoss,
                                OrientationLoss, OrthogonalityLoss, SoftMapCouplingLoss, UnsupervisedObjective)

from conftest import bumpy_sphere, random_rotation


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
