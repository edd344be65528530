"""Test-time adaptation: a few unsupervised steps of a descriptor model on the pair at hand."""

from __future__ import annotations

import copy
import inspect

import torch

from .errors import CheckpointError
from .fmap import CommutativeFMapLayer
from .losses import SUPERVISED_KEYS, UnsupervisedObjective
from .mesh import TriangleMesh
from .spectral import DiffusionOperators, SpectralBasis
from .nn.model import DescriptorModel, TrainedWith


def trained_with(model: DescriptorModel) -> TrainedWith:
    """What ``model`` was trained with (its checkpoint's record), or the training defaults if unknown."""
    return model.trained_with or TrainedWith()


def training_layer(model: DescriptorModel) -> tuple[CommutativeFMapLayer, int]:
    """The bidirectional layer (and its ``k``) the model was trained with: its energy and solver, as recorded."""
    setup = trained_with(model)
    return setup.layer(), setup.k


def training_objective(model: DescriptorModel) -> UnsupervisedObjective:
    """The objective the model was trained with, less its ground-truth terms (adaptation has none).

    Every unsupervised weight as recorded in the checkpoint, the orientation loss included; the
    defaults for a model without a record.

    Raises:
        CheckpointError: the record names a loss term this version does not know.
    """
    settings = {k: v for k, v in trained_with(model).objective.items() if k not in SUPERVISED_KEYS}
    known = inspect.signature(UnsupervisedObjective).parameters
    unknown = sorted(set(settings) - set(known))
    if unknown:
        raise CheckpointError(f"the model was trained with loss terms {unknown} that this version of "
                              f"torch_fmaps does not know (it knows {sorted(known)}); adapt it with an "
                              "explicit objective=UnsupervisedObjective(...), or update torch_fmaps.")
    return UnsupervisedObjective(**{k: float(v) for k, v in settings.items()})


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
        objective: the loss (default: :func:`training_objective`, the model's own training
            objective without its ground-truth terms).
        ops: the network operators of x and y when already built (else made here).
        progress: show a progress bar with the loss (``None``: on a terminal only).
    """
    from tqdm.auto import tqdm

    tuned = copy.deepcopy(model)
    tuned.train()
    layer, k = training_layer(model)
    objective = objective if objective is not None else training_objective(model)
    ops_x, ops_y = ops or (tuned.operators(mesh_x, basis_x), tuned.operators(mesh_y, basis_y))
    dtype = next(tuned.parameters()).dtype
    bx, by = basis_x.truncate(k).to(dtype=dtype), basis_y.truncate(k).to(dtype=dtype)
    opt = torch.optim.Adam(tuned.parameters(), lr=lr)
    # tqdm's disable=None: shown on a terminal only
    bar = tqdm(range(steps), desc="adapting", unit="step", disable=None if progress is None else not progress)
    for _ in bar:
        feat_x, feat_y = tuned(ops_x), tuned(ops_y)
        C_xy, C_yx, _ = layer(feat_x, feat_y, bx, by, mesh_x=mesh_x, mesh_y=mesh_y)
        loss, _ = objective(C_xy, C_yx, feat_x, feat_y, bx, by, mesh_x.faces, mesh_y.faces)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        bar.set_postfix(loss=f"{loss.item():.4g}")
    bar.close()
    tuned.eval()
    return tuned
