"""A DiffusionNet-style descriptor network (after Sharp, Attaiki, Crane & Ovsjanikov, TOG 2022).

Each block: learned per-channel heat diffusion (in the spectral basis), spatial-gradient features
(rotation-invariant products of the diffused features' tangent gradients), and a per-vertex MLP
with a residual connection. Everything is intrinsic when the input is (e.g. WKS), so the output
is invariant to rigid motion and equivariant to vertex permutation; diffusion times and gradients
are measured in units of the shape's area, so with scale-free input it is invariant to scale too.
"""

from __future__ import annotations

import torch
from torch import nn

from ..spectral import DiffusionOperators


class LearnedDiffusion(nn.Module):
    """``x ↦ Φ diag(exp(-λ · area · τ_c)) Φᵀ A x`` with one learned time ``τ_c > 0`` per channel.

    Times are in units of the shape's area, so the diffusion does not depend on the shape's
    scale. They are learned in log space, initialised log-spaced in ``[1e-4, 1e-1]`` (from almost
    no smoothing to a large fraction of the shape). Input ``(n, C)``, output ``(n, C)``.
    """

    def __init__(self, channels: int, tau_range: tuple[float, float] = (1e-4, 1e-1)):
        super().__init__()
        lo, hi = (torch.log(torch.tensor(t)) for t in tau_range)
        self.log_tau = nn.Parameter(torch.linspace(float(lo), float(hi), channels))

    def forward(self, x: torch.Tensor, ops: DiffusionOperators) -> torch.Tensor:
        b = ops.basis
        coeffs = b.evecs.T @ (b.mass[:, None] * x)  # (k, C)
        scaled_evals = b.evals * b.mass.sum()  # (k,) scale-invariant
        filt = torch.exp(-scaled_evals[:, None] * torch.exp(self.log_tau)[None, :])
        return b.evecs @ (filt * coeffs)


class GradientFeatures(nn.Module):
    """Rotation-invariant gradient features ``tanh(⟨g_c, (A g)_c⟩)`` of a field ``(n, C)``.

    ``g`` is the per-vertex tangent gradient as a complex number ``gx + i gy``; ``A`` is a learned
    complex-linear map across channels (a rotation+scaling per channel pair), so the feature does
    not depend on the choice of tangent frame.
    """

    def __init__(self, channels: int):
        super().__init__()
        self.re = nn.Linear(channels, channels, bias=False)
        self.im = nn.Linear(channels, channels, bias=False)

    def forward(self, x: torch.Tensor, ops: DiffusionOperators) -> torch.Tensor:
        # gradients in units of sqrt(area): the features do not depend on the shape's scale
        scale = ops.basis.mass.sum().sqrt()
        gx = torch.sparse.mm(ops.grad_x, x) * scale
        gy = torch.sparse.mm(ops.grad_y, x) * scale
        ax = self.re(gx) - self.im(gy)
        ay = self.re(gy) + self.im(gx)
        return torch.tanh(gx * ax + gy * ay)


class DiffusionBlock(nn.Module):
    """Diffusion, gradient features and a two-layer MLP with residual: ``(n, C) → (n, C)``."""

    def __init__(self, width: int, dropout: float = 0.0):
        super().__init__()
        self.diffusion = LearnedDiffusion(width)
        self.gradients = GradientFeatures(width)
        self.mlp = nn.Sequential(nn.Linear(3 * width, width), nn.ReLU(), nn.Dropout(dropout),
                                 nn.Linear(width, width))

    def forward(self, x: torch.Tensor, ops: DiffusionOperators) -> torch.Tensor:
        diffused = self.diffusion(x, ops)
        grads = self.gradients(diffused, ops)
        return x + self.mlp(torch.cat([x, diffused, grads], dim=-1))


class DiffusionNet(nn.Module):
    """Per-vertex descriptor network.

    Args:
        in_channels: input feature channels (e.g. 128 WKS energies).
        out_channels: descriptor channels fed to the functional-map layer.
        width: hidden channels.
        n_blocks: number of :class:`DiffusionBlock`.
        dropout: dropout inside the block MLPs.

    Shapes:
        ``forward(x (n, in_channels), ops) -> (n, out_channels)``.
    """

    def __init__(self, in_channels: int, out_channels: int, width: int = 128, n_blocks: int = 4,
                 dropout: float = 0.0):
        super().__init__()
        self.config = dict(in_channels=in_channels, out_channels=out_channels, width=width,
                           n_blocks=n_blocks, dropout=dropout)
        self.first = nn.Linear(in_channels, width)
        self.blocks = nn.ModuleList(DiffusionBlock(width, dropout) for _ in range(n_blocks))
        self.last = nn.Linear(width, out_channels)

    def forward(self, x: torch.Tensor, ops: DiffusionOperators) -> torch.Tensor:
        if x.ndim != 2 or x.shape[0] != ops.n:
            raise ValueError(f"DiffusionNet: input must be (n={ops.n}, C), got {tuple(x.shape)}.")
        h = self.first(x)
        for block in self.blocks:
            h = block(h, ops)
        return self.last(h)
