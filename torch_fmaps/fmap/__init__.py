"""The differentiable functional-map layer: energy terms, linear system, dense and CG solvers.

- :mod:`.energy`: the terms of the energy, weight normalisation, the linear system they define.
- :mod:`.system`: :class:`QuadraticSystem` (``H(C) = C S_x + S_y C + Q ∘ C − Σ L_p C R_p``) and
  the implicit gradient both solvers share.
- :mod:`.dense` / :mod:`.cg`: Cholesky and matrix-free PCG solvers (custom autograd functions).
- :mod:`.layer`: :class:`CommutativeFMapLayer`.
- :mod:`.batch`: padded batches of bases and features.
"""

from .batch import BasisBatch, pad_features
from .cg import ConvergenceWarning
from .dense import IndefiniteSystemWarning
from .energy import EnergyTerms, OperatorFamily, build_system, energy, laplacian_mask, normalised_weights
from .layer import CommutativeFMapLayer
from .solve import choose_solver, solve_system
from .system import QuadraticSystem

__all__ = [
    "CommutativeFMapLayer", "BasisBatch", "pad_features", "ConvergenceWarning", "IndefiniteSystemWarning",
    "EnergyTerms", "OperatorFamily", "QuadraticSystem", "build_system", "energy",
    "laplacian_mask", "normalised_weights", "solve_system", "choose_solver",
]
