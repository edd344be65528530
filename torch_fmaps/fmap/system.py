"""The linear system of a quadratic functional-map energy, in structured (never ``k⁴``) form.

Every energy of DESIGN.md §2 is ``E(C) = ⟨C, H(C)⟩ − 2 ⟨C, R⟩ + const`` with ``H`` symmetric
positive semi-definite and of the form

    H(C) = C S_x + S_y C + Q ∘ C − Σ_p L_p C R_p

for ``C`` of shape ``(k_y, k_x)``: two symmetric ``k × k`` matrices (the separable part), an
elementwise mask ``Q`` (the non-separable rest of the Laplacian term) and ``P'`` operator pairs
(the cross terms of every commutativity term, weights folded into ``L_p``). Its minimiser solves
``H(C) = R``. Both solvers consume this class; :func:`system_vjp` is the implicit gradient that
both backward passes share.
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace

import torch


@dataclass(frozen=True)
class QuadraticSystem:
    """``H(C) = C S_x + S_y C + Q ∘ C − Σ_p L_p C R_p`` and right-hand side ``R`` (batched).

    Attributes:
        S_x: ``(B, k_x, k_x)`` symmetric, acts on the right of ``C``.
        S_y: ``(B, k_y, k_y)`` symmetric, acts on the left of ``C``.
        Q: ``(B, k_y, k_x)`` elementwise mask.
        left: ``(B, P', k_y, k_y)`` the ``L_p``.
        right: ``(B, P', k_x, k_x)`` the ``R_p``.
        rhs: ``(B, k_y, k_x)`` the ``R``.
    """

    S_x: torch.Tensor
    S_y: torch.Tensor
    Q: torch.Tensor
    left: torch.Tensor
    right: torch.Tensor
    rhs: torch.Tensor

    @property
    def tensors(self) -> tuple[torch.Tensor, ...]:
        return tuple(getattr(self, f.name) for f in fields(self))

    @property
    def shape(self) -> tuple[int, int, int]:
        """``(B, k_y, k_x)`` of the unknown."""
        return tuple(self.rhs.shape)  # type: ignore[return-value]

    def apply(self, C: torch.Tensor) -> torch.Tensor:
        """``H(C)`` for ``C`` ``(B, k_y, k_x)``: ``O(P' k³)`` in two GEMMs, memory ``O(P' k²)``."""
        return apply_operator(self.tensors, C)

    def cross(self, C: torch.Tensor) -> torch.Tensor:
        """``Σ_p L_p C R_p`` ``(B, k_y, k_x)``."""
        return _cross(self.left, self.right, C)

    def detach(self) -> "QuadraticSystem":
        return QuadraticSystem(*(t.detach() for t in self.tensors))

    def fix_first_column(self, c0: torch.Tensor) -> "QuadraticSystem":
        """The system for the columns ``1:`` of ``C`` when column 0 is fixed to ``c0`` ``(B, k_y)``.

        ``C = [c0, C']``: ``H``'s restriction to ``C'`` has the same structure with the rows and
        columns ``1:`` on the ``x`` side, and the right-hand side becomes ``(R − H([c0, 0]))[:, :, 1:]``.
        """
        C0 = torch.zeros_like(self.rhs)
        C0[:, :, 0] = c0
        rhs = (self.rhs - self.apply(C0))[:, :, 1:]
        return replace(self, S_x=self.S_x[:, 1:, 1:], Q=self.Q[:, :, 1:],
                       right=self.right[:, :, 1:, 1:], rhs=rhs)


def compress_cross_terms(left: torch.Tensor, right: torch.Tensor, rtol: float
                         ) -> tuple[torch.Tensor, torch.Tensor]:
    """Fewer pairs with the same cross term ``Σ_p L_p C R_p`` up to a relative ``rtol``.

    The cross term is the linear map ``K = Σ_p vec(L_p) vec(R_p)ᵀ`` of Kronecker rank at most
    ``P'``; descriptor channels are often highly redundant (WKS operators of 100 energies have
    numerical rank ~20-35 at 1e-14), so its exact rank is much lower. With thin QRs
    ``[vec L_p] = Q_L T_L``, ``[vec R_p] = Q_R T_R`` and the SVD ``T_L T_Rᵀ = U Σ Vᵀ``,
    ``L̃_q = (Q_L U Σ)_q`` and ``R̃_q = (Q_R V)_q`` for the singular values above
    ``rtol · σ_max``: the discarded part has relative size below ``rtol`` (times ``√P'``).
    Used inside the solvers only (the implicit gradient uses the original pairs).

    Args:
        left: ``(B, P', k_y, k_y)``.
        right: ``(B, P', k_x, k_x)``.
        rtol: relative singular-value threshold.

    Returns:
        ``(left, right)`` of ``(B, r, k, k)`` with ``r <= P'`` the largest rank in the batch.
    """
    B, P, ky, _ = left.shape
    kx = right.shape[-1]
    if P <= 1:
        return left, right
    QL, TL = torch.linalg.qr(left.reshape(B, P, ky * ky).transpose(1, 2))
    QR, TR = torch.linalg.qr(right.reshape(B, P, kx * kx).transpose(1, 2))
    U, sig, Vh = torch.linalg.svd(TL @ TR.transpose(1, 2))
    r = int((sig > rtol * sig[:, :1]).sum(1).max())
    r = max(r, 1)
    if r >= P:
        return left, right
    L = (QL @ (U[:, :, :r] * sig[:, None, :r])).transpose(1, 2).reshape(B, r, ky, ky)
    R = (QR @ Vh[:, :r].transpose(1, 2)).transpose(1, 2).reshape(B, r, kx, kx)
    return L.contiguous(), R.contiguous()


def compression_rtol(dtype: torch.dtype) -> float:
    """Singular-value threshold of :func:`compress_cross_terms`: ``1e-13`` (float64), ``1e-7`` (float32)."""
    return 1e-13 if dtype == torch.float64 else 1e-7


def _cross(left: torch.Tensor, right: torch.Tensor, C: torch.Tensor) -> torch.Tensor:
    B, P, ky, _ = left.shape
    kx = right.shape[-1]
    if P == 0:
        return torch.zeros_like(C)
    LC = (left.reshape(B, P * ky, ky) @ C).reshape(B, P, ky, kx)
    return LC.transpose(1, 2).reshape(B, ky, P * kx) @ right.reshape(B, P * kx, kx)


def apply_operator(tensors: tuple[torch.Tensor, ...], C: torch.Tensor) -> torch.Tensor:
    """``H(C)`` from ``(S_x, S_y, Q, left, right, rhs)`` (``rhs`` unused)."""
    S_x, S_y, Q, left, right, _ = tensors
    return C @ S_x + S_y @ C + Q * C - _cross(left, right, C)


def system_vjp(tensors: tuple[torch.Tensor, ...], C: torch.Tensor, adj: torch.Tensor,
               needs: tuple[bool, ...]) -> tuple[torch.Tensor | None, ...]:
    """Implicit gradient of the solution ``C`` of ``H(θ) C = R(θ)`` w.r.t. the system tensors.

    With ``adj`` the solution of the adjoint system ``H g = ∂L/∂C`` (``H`` is symmetric),
    ``∂L/∂θ = −⟨g, ∂(H(θ) C − R(θ))/∂θ⟩`` at fixed ``C``, in closed form per tensor:
    ``∂S_x = −Cᵀ g``, ``∂S_y = −g Cᵀ``, ``∂Q = −g ∘ C``, ``∂L_p = g (C R_p)ᵀ``,
    ``∂R_p = (L_p C)ᵀ g``, ``∂R = g``. ``O(P' k³)``, no iteration is differentiated.

    Args:
        tensors: ``(S_x, S_y, Q, left, right, rhs)`` of the system.
        C: ``(B, k_y, k_x)`` the solution.
        adj: ``(B, k_y, k_x)`` the adjoint solution ``g``.
        needs: which of the six gradients to compute.
    """
    _, _, _, left, right, _ = tensors
    g_Sx = -(C.transpose(1, 2) @ adj) if needs[0] else None
    g_Sy = -(adj @ C.transpose(1, 2)) if needs[1] else None
    g_Q = -(adj * C) if needs[2] else None
    g_left = g_right = None
    if needs[3]:
        CR = C[:, None] @ right  # (B, P, k_y, k_x)
        g_left = adj[:, None] @ CR.transpose(-1, -2)
    if needs[4]:
        LC = left @ C[:, None]  # (B, P, k_y, k_x)
        g_right = LC.transpose(-1, -2) @ adj[:, None]
    g_rhs = adj if needs[5] else None
    return g_Sx, g_Sy, g_Q, g_left, g_right, g_rhs
