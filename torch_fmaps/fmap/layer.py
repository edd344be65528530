"""``CommutativeFMapLayer``: the exact, differentiable minimiser of the commutativity energy, as an ``nn.Module``."""

from __future__ import annotations

from dataclasses import replace
from typing import Sequence

import torch
from torch import nn

from ..errors import ShapeError
from .batch import BasisLike
from .config import WEIGHT_NAMES, EnergyConfig, SolverConfig
from .functional import FMapSolution, MeshLike, commutative_fmap, fmap_energy


class CommutativeFMapLayer(nn.Module):
    """Functional map ``C_xy`` minimising the descriptor-commutativity energy, with exact gradients.

    ``C_xy, C_yx, info = layer(feat_x, feat_y, basis_x, basis_y)`` minimises (Nogneng &
    Ovsjanikov 2017)::

        w_desc ‖C A_x − B_y‖² + w_lap ‖Δ_y C − C Δ_x‖² + w_comm Σ_p ‖C X_p − Y_p C‖²
          + w_orient Σ_p ‖C O^x_p − O^y_p C‖² + ε ‖C‖²

    with ``A_x, B_y`` the projected channels, ``X_p, Y_p`` their multiplication operators and
    ``O_p`` the orientation-preserving operators (Ren et al. 2018; needs ``mesh_x``/``mesh_y``).
    The energy is quadratic, so ``C`` solves a linear system (DESIGN.md §2), exactly by Cholesky
    or matrix-free by preconditioned CG; gradients w.r.t. the features (and bases, and learnable
    weights) are implicit: one adjoint solve, never backpropagation through iterations. A thin
    module around the pure :func:`~torch_fmaps.fmap.functional.commutative_fmap`: ``forward``
    has no side effects.

    Args:
        energy: the energy (:class:`~torch_fmaps.fmap.config.EnergyConfig`; the default is the
            paper's, without orientation term).
        solver: how to solve it (:class:`~torch_fmaps.fmap.config.SolverConfig`).
        k_x, k_y: use the first ``k`` eigenpairs of larger bases (default: all).
        bidirectional: also solve the opposite direction, ``C_yx``.
        learn_weights: the positive weights become learnable parameters (``log w``, so they stay
            positive), trained through the implicit gradient of the solve; weights of 0 stay off.
            Otherwise the weights are buffers. Either way they are in ``state_dict``.

    Shapes:
        feat_x: ``(n_x, P)`` or ``(B, n_x, P)``; batches of different vertex counts are padded
        (:func:`~torch_fmaps.fmap.pad_features`) and come with one basis per element (a list or a
        :class:`~torch_fmaps.fmap.BasisBatch`), padding rows carrying zero mass.
        basis_x: a :class:`~torch_fmaps.SpectralBasis` (shared by the batch), a list of ``B``, or a
        ``BasisBatch``. Likewise ``feat_y``, ``basis_y``.
        Returns :class:`~torch_fmaps.fmap.functional.FMapSolution`: ``C_xy`` ``(k_y, k_x)`` or
        ``(B, k_y, k_x)``, ``C_yx`` (``None`` unless ``bidirectional``), the solver's ``info``.
    """

    def __init__(self, energy: EnergyConfig = EnergyConfig(), solver: SolverConfig = SolverConfig(), *,
                 k_x: int | None = None, k_y: int | None = None, bidirectional: bool = False,
                 learn_weights: bool = False, **unknown) -> None:
        super().__init__()
        if unknown:
            names = ", ".join(sorted(unknown))
            raise TypeError(f"CommutativeFMapLayer got unknown arguments ({names}); the energy's and the "
                            "solver's settings are given as CommutativeFMapLayer(EnergyConfig(w_orient=1.0, "
                            "...), SolverConfig(solver='cg', ...)) (torch_fmaps.fmap.config).")
        if not isinstance(energy, EnergyConfig) or not isinstance(solver, SolverConfig):
            raise ShapeError(f"energy and solver must be an EnergyConfig and a SolverConfig, got "
                             f"{type(energy).__name__} and {type(solver).__name__}.")
        self._energy = energy
        self.solver_config = solver
        self.k_x, self.k_y, self.bidirectional = k_x, k_y, bidirectional
        for name, w in zip(WEIGHT_NAMES, energy.weights):
            value = torch.tensor(float(w), dtype=torch.float64)
            if learn_weights and w > 0:
                self.register_parameter("log_" + name, nn.Parameter(value.log()))
            else:
                self.register_buffer(name, value)

    @property
    def weights(self) -> tuple[torch.Tensor, ...]:
        """The four raw weights ``(w_desc, w_lap, w_comm, w_orient)`` as 0-dim tensors (differentiable when learnt)."""
        return tuple(getattr(self, name) if name in self._buffers else getattr(self, "log_" + name).exp()
                     for name in WEIGHT_NAMES)

    @property
    def energy_config(self) -> EnergyConfig:
        """The energy this layer minimises now (learnt or loaded weights included)."""
        values = {name: float(w.detach()) for name, w in zip(WEIGHT_NAMES, self.weights)}
        return replace(self._energy, **values)

    def extra_repr(self) -> str:
        e, s = self.energy_config, self.solver_config
        weights = ", ".join(f"{n}={w:.4g}" for n, w in zip(WEIGHT_NAMES, e.weights))
        return (f"{weights}, laplacian_term={e.laplacian_term!r}, solver={s.solver!r}, "
                f"bidirectional={self.bidirectional}, fix_constant={e.fix_constant}")

    def _options(self) -> dict:
        return dict(energy=self._energy, solver=self.solver_config, k_x=self.k_x, k_y=self.k_y,
                    weights=self.weights)

    def forward(self, feat_x: torch.Tensor, feat_y: torch.Tensor, basis_x: BasisLike, basis_y: BasisLike,
                mesh_x: MeshLike | Sequence[MeshLike] | None = None,
                mesh_y: MeshLike | Sequence[MeshLike] | None = None) -> FMapSolution:
        """:class:`FMapSolution` ``(C_xy, C_yx or None, info)`` of these inputs."""
        return commutative_fmap(feat_x, feat_y, basis_x, basis_y, mesh_x=mesh_x, mesh_y=mesh_y,
                                bidirectional=self.bidirectional, **self._options())

    def energy(self, C_xy: torch.Tensor, feat_x: torch.Tensor, feat_y: torch.Tensor, basis_x: BasisLike,
               basis_y: BasisLike, mesh_x=None, mesh_y=None) -> torch.Tensor:
        """The energy ``E(C_xy)`` that ``forward`` minimises (ridge included), ``()`` or ``(B,)``.

        Evaluated term by term from the definition, so ``torch.autograd`` gives its gradient.
        """
        return fmap_energy(C_xy, feat_x, feat_y, basis_x, basis_y, mesh_x=mesh_x, mesh_y=mesh_y,
                           **self._options())
