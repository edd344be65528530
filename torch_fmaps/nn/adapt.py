"""Test-time adaptation: a few unsupervised steps of a descriptor model on the pair at hand."""

from __future__ import annotations

import copy

import torch

from ..fmap import CommutativeFMapLayer
from ..losses import UnsupervisedObjective
from ..mesh import TriangleMesh
from ..spectral import SpectralBasis
from .geometry import DiffusionOperators
from .model import DescriptorModel


def training_layer(model: DescriptorModel) -> tuple[CommutativeFMapLayer, int]:
    """The bidirectional layer (and its ``k``) the model was trained with, from its metadata."""
    lc = dict(k=30, w_desc=0.1, w_lap=1e-3, w_comm=1.0, w_orient=1.0)
    lc.update(getattr(model, "meta", {}).get("config", {}).get("layer", {}))
    layer = CommutativeFMapLayer(w_desc=lc["w_desc"], w_lap=lc["w_lap"], w_comm=lc["w_comm"],
                                 w_orient=lc.get("w_orient", 0.0), bidirectional=True)
    return layer, int(lc["k"])


def adapt(model: DescriptorModel, mesh_x: TriangleMesh, mesh_y: TriangleMesh, basis_x: SpectralBasis,
          basis_y: SpectralBasis, *, steps: int = 10, lr: float = 1e-4,
          objective: UnsupervisedObjective | None = None,
          ops: tuple[DiffusionOperators, DiffusionOperators] | None = None,
          progress: bool | None = None) -> DescriptorModel:
    """A copy of ``model`` fine-tuned for ``steps`` Adam steps on the unsupervised loss of one pair.

    No ground truth is used. The original model is left untouched.

    Args:
        model: trained descriptor model.
        mesh_x, mesh_y: the pair; basis_x, basis_y: their bases (``k >= model.config.k_diffusion``
            preferred, else recomputed).
        steps, lr: optimisation budget.
        objective: the loss (default: the training objective's default weights).
        ops: the network operators of x and y when already built (else made here).
        progress: show a progress bar with the loss (``None``: on a terminal only).
    """
    from tqdm.auto import tqdm

    tuned = copy.deepcopy(model)
    tuned.train()
    layer, k = training_layer(model)
    objective = objective or UnsupervisedObjective()
    ops_x, ops_y = ops or (tuned.operators(mesh_x, basis_x), tuned.operators(mesh_y, basis_y))
    dtype = next(tuned.parameters()).dtype
    bx, by = basis_x.truncate(k).to(dtype=dtype), basis_y.truncate(k).to(dtype=dtype)
    opt = torch.optim.Adam(tuned.parameters(), lr=lr)
    # tqdm's disable=None: shown on a terminal only
    bar = tqdm(range(steps), desc="adapting", unit="step", disable=None if progress is None else not progress)
    for _ in bar:
        feat_x, feat_y = tuned(ops_x), tuned(ops_y)
        C_xy, C_yx = layer(feat_x, feat_y, bx, by, mesh_x=mesh_x, mesh_y=mesh_y)
        loss, _ = objective(C_xy, C_yx, feat_x, feat_y, bx, by)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        bar.set_postfix(loss=f"{loss.item():.4g}")
    bar.close()
    tuned.eval()
    return tuned
