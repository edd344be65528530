"""Test-time adaptation: the model's own training objective, lowered on the pair, and a better map."""

from __future__ import annotations

import pytest
import torch

import torch_fmaps as tf
from torch_fmaps.errors import CheckpointError
from torch_fmaps.losses import OrientationLoss
from torch_fmaps.metrics import evaluate_map
from torch_fmaps.adapt import adapt, training_layer, training_objective
from torch_fmaps.fmap import EnergyConfig, SolverConfig
from torch_fmaps.nn.model import DescriptorModel, ModelConfig, TrainedWith, load_default_model
from torch_fmaps.spectral import SpectralBasis

from conftest import bumpy_sphere

TINY = ModelConfig(n_wks=16, k_diffusion=40, out_channels=16, width=16, n_blocks=2)


@pytest.fixture(scope="module")
def stretched_pair():
    """x and a copy stretched by 25 % along one axis: same vertices (identity ground truth), not isometric."""
    x = bumpy_sphere(3).normalised()
    y = tf.TriangleMesh(x.verts * torch.tensor([1.0, 1.25, 0.9], dtype=torch.float64), x.faces).normalised()
    return x, y, SpectralBasis.from_mesh(x, 60), SpectralBasis.from_mesh(y, 60)


def _model(loss: dict) -> DescriptorModel:
    torch.manual_seed(0)
    model = DescriptorModel(TINY)
    model.trained_with = TrainedWith(k=30, objective=loss)
    return model


def _objective_and_map(model, pair) -> tuple[float, torch.Tensor]:
    """The model's training objective on the pair, and the layer's point map."""
    x, y, basis_x, basis_y = pair
    layer, k = training_layer(model)
    bx, by = (b.truncate(k).to(dtype=torch.float32) for b in (basis_x, basis_y))
    model.eval()
    with torch.no_grad():
        feat_x, feat_y = model(model.operators(x, basis_x)), model(model.operators(y, basis_y))
        C_xy, C_yx, _ = layer(feat_x, feat_y, bx, by, mesh_x=x, mesh_y=y)
        loss, _ = training_objective(model)(C_xy, C_yx, feat_x, feat_y, bx, by, x.faces, y.faces)
    return float(loss), tf.fmap_to_p2p(C_xy.double(), basis_x.truncate(k), basis_y.truncate(k))


def test_training_objective_comes_from_the_checkpoint(tmp_path):
    loss = {"orthogonality": 2.0, "bijectivity": 0.5, "laplacian": 0.01, "coupling": 0.0, "tau": 0.1,
            "orientation": 5.0, "fmap_supervision": 1.0, "soft_correspondence": 0.5, "tau_correspondence": 0.07}
    path = _model(loss).save(tmp_path / "m.pt", meta={"config": {"loss": loss}})
    objective = training_objective(DescriptorModel.load(path))
    assert (objective.ortho.weight, objective.bij.weight, objective.lap.weight, objective.couple.weight,
            objective.orient.weight) == (2.0, 0.5, 0.01, 0.0, 5.0)
    assert objective.couple.tau == 0.1  # the ground-truth weights are dropped, the rest kept as trained
    assert training_objective(DescriptorModel(TINY)).orient.weight == 0.0  # no metadata: the defaults
    with pytest.raises(CheckpointError, match="loss terms \\['curvature'\\]"):
        training_objective(_model({"curvature": 1.0}))


def test_adapt_uses_the_orientation_loss_it_was_trained_with(stretched_pair, monkeypatch):
    calls = []
    forward = OrientationLoss.forward

    def spy(self, *args):
        calls.append(self.weight)
        return forward(self, *args)

    monkeypatch.setattr(OrientationLoss, "forward", spy)
    x, y, basis_x, basis_y = stretched_pair
    adapt(_model({"orientation": 5.0}), x, y, basis_x, basis_y, steps=1, progress=False)
    assert calls and set(calls) == {5.0}  # both directions, at the trained weight, with the faces


def test_adapt_lowers_the_objective_and_improves_the_map(stretched_pair):
    model = _model({})
    before, p2p_before = _objective_and_map(model, stretched_pair)
    x, y, basis_x, basis_y = stretched_pair
    tuned = adapt(model, x, y, basis_x, basis_y, steps=10, lr=1e-3, progress=False)
    after, p2p_after = _objective_and_map(tuned, stretched_pair)
    assert after < before
    gt = torch.arange(x.n_verts)
    error_before = evaluate_map(p2p_before, x, gt, gt).strict_x100
    error_after = evaluate_map(p2p_after, x, gt, gt).strict_x100
    assert (p2p_after != p2p_before).float().mean() > 0.1
    assert error_after < 0.9 * error_before  # measured 5.29 -> 4.04
    assert _objective_and_map(model, stretched_pair)[0] == before  # the original is untouched


def test_adapt_solves_the_layer_the_model_was_trained_with(stretched_pair, tmp_path, monkeypatch):
    """The energy, k and solver recorded at training (typed checkpoint fields) are adaptation's layer."""
    import torch_fmaps.fmap.layer as layer_module

    energy = EnergyConfig(w_lap=1e-2, w_orient=5.0, laplacian_term="resolvent", fix_constant=True)
    model = _model({})
    model.trained_with = TrainedWith(energy, k=24, solver=SolverConfig(solver="dense"), objective={"coupling": 0.5})
    loaded = DescriptorModel.load(model.save(tmp_path / "m.pt"))
    assert loaded.trained_with == model.trained_with
    seen = []
    solve = layer_module.commutative_fmap

    def spy(feat_x, feat_y, basis_x, basis_y, **options):
        seen.append((options["energy"], options["solver"], basis_x.k, options["bidirectional"],
                     [float(w) for w in options["weights"]]))
        return solve(feat_x, feat_y, basis_x, basis_y, **options)

    monkeypatch.setattr(layer_module, "commutative_fmap", spy)
    x, y, basis_x, basis_y = stretched_pair
    adapt(loaded, x, y, basis_x, basis_y, steps=1, progress=False)
    assert seen == [(energy, SolverConfig(solver="dense"), 24, True, list(energy.weights))]


def test_version_1_checkpoints_are_read_with_their_training_config(tmp_path):
    model = _model({})
    payload = model.checkpoint(meta={"config": {"layer": {"k": 40, "w_comm": 0.5, "solver": "cg"},
                                                "loss": {"orientation": 2.0}}})
    payload["version"] = 1
    del payload["trained_with"]
    torch.save(payload, tmp_path / "v1.pt")
    old = DescriptorModel.load(tmp_path / "v1.pt")
    # what the old adaptation read: the section's weights over the training defaults
    assert old.trained_with == TrainedWith(EnergyConfig(w_comm=0.5, w_orient=1.0), 40, SolverConfig(solver="cg"),
                                           {"orientation": 2.0})
    assert training_objective(old).orient.weight == 2.0
    payload["meta"] = {}
    torch.save(payload, tmp_path / "bare.pt")
    assert DescriptorModel.load(tmp_path / "bare.pt").trained_with is None  # adaptation then uses the defaults
    broken = model.checkpoint()
    broken["trained_with"] = {"energy": {"w_desc": "x"}, "k": 30, "solver": {}, "objective": {}}
    torch.save(broken, tmp_path / "broken.pt")
    with pytest.raises(CheckpointError, match="training layer and objective"):
        DescriptorModel.load(tmp_path / "broken.pt")
    assert load_default_model().trained_with is not None  # the shipped model says what it was trained with
