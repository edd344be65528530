"""DiffusionNet: gradients operator, invariances, parameter reachability, operator cache."""

from __future__ import annotations

import pytest
import torch

import torch_fmaps as tf
from torch_fmaps.nn import DiffusionNet, prepare_operators, tangent_frames

from conftest import bumpy_sphere, icosphere, random_rotation


@pytest.fixture(scope="module")
def mesh():
    return bumpy_sphere(3)


@pytest.fixture(scope="module")
def ops(mesh):
    return prepare_operators(mesh, 48)


def test_gradient_of_linear_function_on_flat_grid():
    # on a planar mesh the least-squares gradient of a linear function is exact
    import numpy as np

    xs, ys = np.meshgrid(np.linspace(0, 1, 12), np.linspace(0, 1, 10), indexing="ij")
    verts = np.stack([xs.ravel(), ys.ravel(), np.zeros(xs.size)], 1)
    idx = np.arange(xs.size).reshape(xs.shape)
    a, b, c, d = idx[:-1, :-1], idx[1:, :-1], idx[:-1, 1:], idx[1:, 1:]
    faces = np.concatenate([np.stack([a, b, d], -1).reshape(-1, 3), np.stack([a, d, c], -1).reshape(-1, 3)])
    mesh = tf.TriangleMesh(torch.from_numpy(verts), torch.from_numpy(faces))
    basis = tf.SpectralBasis.from_mesh(mesh, 5)
    ops = prepare_operators(mesh, basis=basis)
    grad = torch.tensor([0.7, -1.3, 0.0], dtype=torch.float64)
    f = mesh.verts @ grad
    frames = torch.from_numpy(tangent_frames(verts, faces))
    gx = torch.sparse.mm(ops.grad_x, f[:, None])[:, 0]
    gy = torch.sparse.mm(ops.grad_y, f[:, None])[:, 0]
    assert torch.allclose(gx, frames[:, 0] @ grad, atol=1e-6)
    assert torch.allclose(gy, frames[:, 1] @ grad, atol=1e-6)


def test_invariant_to_rigid_motion_and_permutation(mesh, ops):
    torch.manual_seed(0)
    net = DiffusionNet(16, 8, width=24, n_blocks=2).double()
    out = net(tf.wks(ops.basis, 16), ops)
    perm = torch.randperm(mesh.n_verts, generator=torch.Generator().manual_seed(3))
    R = random_rotation(5)
    moved = tf.TriangleMesh(mesh.verts @ R.T + 1.0, mesh.faces).permuted(perm)
    ops2 = prepare_operators(moved, 48)
    out2 = net(tf.wks(ops2.basis, 16), ops2)
    assert torch.allclose(out2, out[perm], atol=1e-8)


def test_gradients_reach_every_parameter(ops):
    torch.manual_seed(0)
    net = DiffusionNet(16, 8, width=24, n_blocks=2).double()
    out = net(tf.wks(ops.basis, 16), ops)
    (out**2).sum().backward()
    for name, p in net.named_parameters():
        assert p.grad is not None and p.grad.abs().sum() > 0, name


def test_float32(ops):
    net = DiffusionNet(16, 8, width=24, n_blocks=1)
    ops32 = ops.to(dtype=torch.float32)
    out = net(tf.wks(ops32.basis, 16), ops32)
    assert out.dtype == torch.float32 and torch.isfinite(out).all()


def test_bad_input_shape(ops):
    net = DiffusionNet(16, 8, width=8, n_blocks=1).double()
    with pytest.raises(ValueError, match=r"input must be \(n="):
        net(torch.zeros(ops.n + 1, 16, dtype=torch.float64), ops)


def test_operator_cache_round_trip(tmp_path):
    mesh = icosphere(2)
    a = prepare_operators(mesh, 10, cache_dir=tmp_path)
    files = sorted(p.name.split("-")[0] for p in tmp_path.glob("*.npz"))
    assert files == ["gradients", "spectral"]
    b = prepare_operators(mesh, 10, cache_dir=tmp_path)
    assert torch.equal(a.grad_x.to_dense(), b.grad_x.to_dense())
    assert torch.equal(a.grad_y.to_dense(), b.grad_y.to_dense())
    (grad_file,) = tmp_path.glob("gradients-*.npz")
    grad_file.write_bytes(b"corrupt")
    with pytest.warns(UserWarning, match="corrupt"):
        c = prepare_operators(mesh, 10, cache_dir=tmp_path)
    assert torch.allclose(a.grad_x.to_dense(), c.grad_x.to_dense())


def test_descriptor_model_is_scale_invariant(mesh):
    from torch_fmaps.nn.model import DescriptorModel, ModelConfig

    torch.manual_seed(0)
    model = DescriptorModel(ModelConfig(n_wks=16, k_diffusion=40, out_channels=8, width=16, n_blocks=2)).double()
    small = model(model.operators(mesh))
    big = model(model.operators(mesh.scaled(150.0)))  # TOSCA-sized: area x 22500
    assert torch.allclose(small, big, rtol=1e-6, atol=1e-8)


def _xyz_model(augment: str = "so3"):
    from torch_fmaps.nn.model import DescriptorModel, ModelConfig

    torch.manual_seed(0)
    cfg = ModelConfig(inputs="xyz", k_diffusion=40, out_channels=8, width=16, n_blocks=2, augment_rotation=augment)
    return DescriptorModel(cfg).double()


def test_xyz_model_sees_rotation_but_not_translation_scale_or_vertex_order(mesh):
    model = _xyz_model().eval()
    out = model(model.operators(mesh))
    perm = torch.randperm(mesh.n_verts, generator=torch.Generator().manual_seed(4))
    moved = tf.TriangleMesh(mesh.verts * 3.0 + torch.tensor([1.0, -2.0, 0.5], dtype=torch.float64),
                            mesh.faces).permuted(perm)
    assert torch.allclose(model(model.operators(moved)), out[perm], rtol=1e-6, atol=1e-8)
    turned = tf.TriangleMesh(mesh.verts @ random_rotation(2).T, mesh.faces)
    assert (model(model.operators(turned)) - out).abs().max() > 1e-3 * out.abs().max()  # extrinsic input


def test_xyz_augmentation_rotates_the_input_in_training_mode_only(mesh):
    from torch_fmaps.nn.model import random_rotation as draw

    model = _xyz_model().train()
    ops = model.operators(mesh)
    torch.manual_seed(7)
    R = draw("so3")
    torch.manual_seed(7)
    augmented = model(ops)
    model.eval()
    assert not torch.allclose(augmented, model(ops), atol=1e-6)
    turned = tf.TriangleMesh(mesh.verts @ R.T, mesh.faces)
    assert torch.allclose(augmented, model(model.operators(turned)), rtol=1e-6, atol=1e-8)
    assert torch.equal(model(ops), model(ops))  # eval mode draws nothing


@pytest.mark.parametrize("kind", ["so3", "x", "y", "z"])
def test_random_rotation_is_proper_and_keeps_its_axis(kind):
    from torch_fmaps.nn.model import random_rotation as draw

    torch.manual_seed(3)
    R = draw(kind)
    assert torch.allclose(R @ R.T, torch.eye(3, dtype=R.dtype), atol=1e-12)
    assert abs(float(torch.linalg.det(R)) - 1.0) < 1e-12
    if kind != "so3":
        axis = torch.eye(3, dtype=R.dtype)["xyz".index(kind)]
        assert torch.allclose(R @ axis, axis, atol=1e-12)
        assert not torch.allclose(R, torch.eye(3, dtype=R.dtype), atol=1e-3)


def test_model_config_rejects_unknown_inputs():
    from torch_fmaps.nn.model import ModelConfig

    with pytest.raises(ValueError, match="inputs='normals'"):
        ModelConfig(inputs="normals")
    with pytest.raises(ValueError, match="augment_rotation='up'"):
        ModelConfig(inputs="xyz", augment_rotation="up")
