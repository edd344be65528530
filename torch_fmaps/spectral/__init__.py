"""Laplace–Beltrami operators and eigenbases, one room each.

- :mod:`.laplacian`: the cotangent (or robust intrinsic-Delaunay) stiffness ``W`` and lumped mass ``A``;
- :mod:`.eigen`: the generalised eigen-solve ``W φ = λ A φ`` (shift-invert block Lanczos, ARPACK behind it);
- :mod:`.basis`: :class:`SpectralBasis`, the first ``k`` pairs as torch tensors (``Φᵀ A Φ = I``), cached on disk;
- :mod:`.gradients`: tangent frames and vertex gradients beside the basis (:class:`DiffusionOperators`, cached).
"""

from ..cache import CACHE_ENV
from .basis import CACHE_VERSION, SpectralBasis, spectral_cache_key
from .eigen import LANCZOS_BLOCK, LANCZOS_TOL, block_lanczos, eigenbasis
from .gradients import GRADIENT_CACHE_VERSION, DiffusionOperators, gradient_matrices, prepare_operators, tangent_frames
from .laplacian import LaplacianKind, cotangent_laplacian, robust_laplacian_matrices

__all__ = ["SpectralBasis", "cotangent_laplacian", "robust_laplacian_matrices", "eigenbasis", "block_lanczos",
           "spectral_cache_key", "LaplacianKind", "CACHE_VERSION", "CACHE_ENV", "LANCZOS_BLOCK", "LANCZOS_TOL",
           "DiffusionOperators", "prepare_operators", "tangent_frames", "gradient_matrices", "GRADIENT_CACHE_VERSION"]
