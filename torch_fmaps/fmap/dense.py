"""Dense solver: assemble ``H`` (``(k_y k_x)²`` entries), Cholesky-factor it, reuse the factor backward.

Exact and simple to trust; ``O(P' k⁴)`` to build (one GEMM for all cross terms) and ``O(k⁶ / 3)`` to
factor, so only for small ``k`` (see :func:`torch_fmaps.fmap.solve.choose_solver`).
"""

from __future__ import annotations

import warnings

import torch

from ..errors import TorchFmapsError
from .system import compress_cross_terms, compression_rtol, system_vjp


def assemble_dense(tensors: tuple[torch.Tensor, ...]) -> torch.Tensor:
    """``H`` ``(B, N, N)``, ``N = k_y k_x``, in the row-major ``vec`` (index ``i k_x + j`` for ``C[i, j]``).

    ``vec(C S_x) = (I ⊗ S_xᵀ) vec C``, ``vec(S_y C) = (S_y ⊗ I) vec C``,
    ``vec(L C R) = (L ⊗ Rᵀ) vec C``; the sum of the ``P'`` Kronecker products is the single GEMM
    ``[vec L_p]ᵀ [vec R_pᵀ]`` followed by an index permutation (after compressing the pairs to
    their numerical Kronecker rank, :func:`~torch_fmaps.fmap.system.compress_cross_terms`).
    """
    S_x, S_y, Q, left, right, rhs = tensors
    left, right = compress_cross_terms(left, right, compression_rtol(rhs.dtype))
    B, P, ky, _ = left.shape
    kx = right.shape[-1]
    N = ky * kx
    if P > 0:
        K = left.reshape(B, P, ky * ky).transpose(1, 2) @ right.transpose(-1, -2).reshape(B, P, kx * kx)
        H = K.view(B, ky, ky, kx, kx).permute(0, 1, 3, 2, 4).reshape(B, N, N).neg_()
        del K
    else:
        H = Q.new_zeros((B, N, N))
    Hv = H.view(B, ky, kx, ky, kx)
    torch.diagonal(Hv, dim1=1, dim2=3).add_(S_x.transpose(1, 2)[..., None])  # I ⊗ S_xᵀ
    torch.diagonal(Hv, dim1=2, dim2=4).add_(S_y[..., None])  # S_y ⊗ I
    torch.diagonal(H, dim1=1, dim2=2).add_(Q.reshape(B, N))
    return 0.5 * (H + H.transpose(1, 2))


class IndefiniteSystemWarning(UserWarning):
    """The dense system needed an extra ridge to factor (round-off made it indefinite)."""


#: Extra ridges (relative to the mean diagonal) tried when round-off makes ``H`` indefinite.
JITTERS = (1e-7, 1e-6, 1e-5, 1e-4, 1e-3)


def _factor(H: torch.Tensor) -> torch.Tensor:
    """Cholesky factor of ``H``, adding a small ridge if round-off made it numerically indefinite.

    In float32 a near-singular (but mathematically semi-definite) system often fails Cholesky;
    the retry adds ``δ I`` with ``δ`` from :data:`JITTERS` times the mean diagonal, and warns
    (always in float64, where it means a singular energy; above 1e-5 in float32). The backward pass stays exact for the system solved, because ``δ``
    does not depend on the inputs.
    """
    factor, info = torch.linalg.cholesky_ex(H)
    if not bool((info > 0).any()):
        return factor
    N = H.shape[-1]
    scale = torch.diagonal(H, dim1=1, dim2=2).mean(1)[:, None, None]
    eye = torch.eye(N, dtype=H.dtype, device=H.device)
    for jitter in JITTERS:
        factor, info = torch.linalg.cholesky_ex(H + jitter * scale * eye)
        if not bool((info > 0).any()):
            if jitter > 1e-5 or H.dtype == torch.float64:
                warnings.warn(f"dense solver: the system was numerically indefinite; solved it with an "
                              f"extra ridge of {jitter:g} x its mean diagonal. Use float64 or a larger "
                              "eps for an exact solve.", IndefiniteSystemWarning, stacklevel=4)
            return factor
    raise TorchFmapsError(
        f"dense solver: the system of size {N} is not positive definite even with a ridge of "
        f"{JITTERS[-1]:g} x its mean diagonal (Cholesky failed at pivot {int(info.max())}); the "
        "energy is under-determined or not finite. Check the features for NaN, add a Laplacian "
        "term or more descriptor channels, or increase eps.")


class DenseSolve(torch.autograd.Function):
    """``C = H⁻¹ R`` by Cholesky; the backward pass solves ``H g = ∂L/∂C`` with the same factor."""

    @staticmethod
    def forward(ctx, *tensors: torch.Tensor) -> torch.Tensor:
        B, ky, kx = tensors[5].shape
        H = assemble_dense(tensors)
        factor = _factor(H)
        del H
        C = torch.cholesky_solve(tensors[5].reshape(B, -1, 1), factor).view(B, ky, kx)
        ctx.save_for_backward(factor, C, *tensors)
        return C

    @staticmethod
    def backward(ctx, grad_C: torch.Tensor):
        factor, C, *tensors = ctx.saved_tensors
        B, ky, kx = C.shape
        adj = torch.cholesky_solve(grad_C.reshape(B, -1, 1), factor).view(B, ky, kx)
        return system_vjp(tuple(tensors), C, adj, ctx.needs_input_grad)
