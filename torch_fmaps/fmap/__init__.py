"""The differentiable functional-map layer: energy terms, linear system, dense and CG solvers.

- :mod:`.config`: :class:`EnergyConfig` (what is minimised) and :class:`SolverConfig` (how);
  importable without torch.
- :mod:`.energy`: the terms of the energy, weight normalisation, the linear system they define.
- :mod:`.operators`: the energy's multiplicative and orientation operators.
- :mod:`.system`: :class:`QuadraticSystem` (``H(C) = C S_x + S_y C + Q ∘ C − Σ L_p C R_p``) and
  the implicit gradient both solvers share.
- :mod:`.dense` / :mod:`.cg`: Cholesky and matrix-free PCG solvers (custom autograd functions).
- :mod:`.functional`: :func:`commutative_fmap`, the pure solve (tensors in, :class:`FMapSolution` out).
- :mod:`.layer`: :class:`CommutativeFMapLayer`, the ``nn.Module`` around it.
- :mod:`.batch`: padded batches of bases and features.

The names are imported on first use (PEP 562), so that ``torch_fmaps.fmap.config`` does not
import torch.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

#: Public name -> submodule that defines it.
_EXPORTS = {
    "EnergyConfig": ".config", "SolverConfig": ".config", "MATCHING_ENERGY": ".config",
    "BasisBatch": ".batch", "pad_features": ".batch",
    "ConvergenceWarning": ".cg", "IndefiniteSystemWarning": ".dense",
    "EnergyTerms": ".energy", "OperatorFamily": ".energy", "build_system": ".energy", "energy": ".energy",
    "laplacian_mask": ".energy", "normalised_weights": ".energy",
    "commutative_fmap": ".functional", "fmap_energy": ".functional", "FMapSolution": ".functional",
    "CommutativeFMapLayer": ".layer",
    "choose_solver": ".solve", "solve_system": ".solve",
    "QuadraticSystem": ".system",
}

__all__ = list(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name not in _EXPORTS:
        raise AttributeError(f"module 'torch_fmaps.fmap' has no attribute {name!r}")
    value = getattr(importlib.import_module(_EXPORTS[name], __name__), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))


if TYPE_CHECKING:
    from .batch import BasisBatch, pad_features
    from .cg import ConvergenceWarning
    from .config import MATCHING_ENERGY, EnergyConfig, SolverConfig
    from .dense import IndefiniteSystemWarning
    from .energy import EnergyTerms, OperatorFamily, build_system, energy, laplacian_mask, normalised_weights
    from .functional import FMapSolution, commutative_fmap, fmap_energy
    from .layer import CommutativeFMapLayer
    from .solve import choose_solver, solve_system
    from .system import QuadraticSystem
