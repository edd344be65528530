"""Batched, padded spectral bases: several shapes of different vertex counts in one tensor.

Padding rows carry **zero mass**, so they drop out of every projection ``Φᵀ A f`` and of every
operator ``Φᵀ A Diag(f) Φ``: whatever the padded features or eigenvectors hold there, the result
is the same as for the unpadded shape.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence, Union

import torch

from ..errors import ShapeError
from ..spectral import SpectralBasis


@dataclass(frozen=True)
class BasisBatch:
    """``B`` spectral bases padded to a common vertex count ``n``.

    Attributes:
        evecs: ``(B, n, k)`` eigenvectors, zero on padding rows.
        evals: ``(B, k)`` eigenvalues.
        mass: ``(B, n)`` lumped vertex areas, **zero on padding rows**.
    """

    evecs: torch.Tensor
    evals: torch.Tensor
    mass: torch.Tensor

    def __post_init__(self) -> None:
        if self.evecs.ndim != 3 or self.evals.ndim != 2 or self.mass.ndim != 2:
            raise ShapeError(f"BasisBatch needs evecs (B, n, k), evals (B, k), mass (B, n); got "
                             f"{tuple(self.evecs.shape)}, {tuple(self.evals.shape)}, "
                             f"{tuple(self.mass.shape)}.")
        B, n, k = self.evecs.shape
        if self.evals.shape != (B, k) or self.mass.shape != (B, n):
            raise ShapeError(f"BasisBatch shapes disagree: evecs {tuple(self.evecs.shape)}, evals "
                             f"{tuple(self.evals.shape)}, mass {tuple(self.mass.shape)}; expected "
                             "(B, n, k), (B, k), (B, n).")

    @property
    def batch_size(self) -> int:
        return int(self.evecs.shape[0])

    @property
    def n(self) -> int:
        return int(self.evecs.shape[1])

    @property
    def k(self) -> int:
        return int(self.evecs.shape[2])

    @property
    def area(self) -> torch.Tensor:
        """``(B,)`` total areas."""
        return self.mass.sum(dim=1)

    def truncate(self, k: int) -> "BasisBatch":
        """The first ``k`` eigenpairs of every basis."""
        if not 1 <= k <= self.k:
            raise ShapeError(f"k = {k} requested from bases with {self.k} eigenpairs; use "
                             f"1 <= k <= {self.k} or compute a larger basis.")
        return BasisBatch(self.evecs[..., :k], self.evals[:, :k], self.mass)

    def to(self, dtype: torch.dtype | None = None, device: torch.device | str | None = None) -> "BasisBatch":
        return BasisBatch(self.evecs.to(device=device, dtype=dtype),
                          self.evals.to(device=device, dtype=dtype),
                          self.mass.to(device=device, dtype=dtype))

    @classmethod
    def from_bases(cls, bases: Sequence[SpectralBasis], n: int | None = None) -> "BasisBatch":
        """Pad ``bases`` (equal ``k``) with zero-mass rows to ``n`` vertices (default: the largest)."""
        if len(bases) == 0:
            raise ShapeError("from_bases: got an empty list of bases.")
        ks = {b.k for b in bases}
        if len(ks) != 1:
            raise ShapeError(f"bases in one batch must have the same k, got {sorted(ks)}; "
                             "truncate them to the smallest with basis.truncate(k).")
        n_max = max(b.n for b in bases)
        n = n_max if n is None else n
        if n < n_max:
            raise ShapeError(f"padding length n = {n} is below the largest vertex count {n_max}.")
        k = ks.pop()
        ref = bases[0].evecs
        evecs = ref.new_zeros((len(bases), n, k))
        mass = ref.new_zeros((len(bases), n))
        for i, b in enumerate(bases):
            evecs[i, : b.n] = b.evecs.to(ref)
            mass[i, : b.n] = b.mass.to(ref)
        evals = torch.stack([b.evals.to(ref) for b in bases])
        return cls(evecs, evals, mass)


BasisLike = Union[SpectralBasis, BasisBatch, Sequence[SpectralBasis]]


def as_basis_batch(basis: BasisLike, batch_size: int, n: int, name: str) -> BasisBatch:
    """Broadcast ``basis`` to a :class:`BasisBatch` of ``batch_size`` shapes with ``n`` rows.

    Args:
        basis: one basis (shared by the whole batch), a list of ``batch_size`` bases (padded here),
            or an already padded :class:`BasisBatch`.
        batch_size: ``B`` of the features.
        n: vertex count of the (padded) features.
        name: argument name for error messages (``"basis_x"``).
    """
    if isinstance(basis, SpectralBasis):
        if basis.n != n:
            raise ShapeError(f"{name} has {basis.n} vertices but the features have {n} rows; pass "
                             "the basis of the same shape (or a list of bases for padded batches).")
        return BasisBatch(basis.evecs.expand(batch_size, -1, -1), basis.evals.expand(batch_size, -1),
                          basis.mass.expand(batch_size, -1))
    if isinstance(basis, BasisBatch):
        out = basis
    elif isinstance(basis, (list, tuple)) and all(isinstance(b, SpectralBasis) for b in basis):
        out = BasisBatch.from_bases(basis, n=n)
    else:
        raise ShapeError(f"{name} must be a SpectralBasis, a list of them or a BasisBatch, got "
                         f"{type(basis).__name__}.")
    if out.batch_size != batch_size or out.n != n:
        raise ShapeError(f"{name} holds {out.batch_size} bases of {out.n} rows but the features are "
                         f"({batch_size}, {n}, P); pad the features to the same length "
                         "(torch_fmaps.fmap.pad_features) and pass one basis per batch element.")
    return out


def pad_features(feats: Sequence[torch.Tensor], n: int | None = None) -> torch.Tensor:
    """Stack per-vertex features ``[(n_i, P)]`` into ``(B, n, P)`` with zero rows as padding."""
    if len(feats) == 0:
        raise ShapeError("pad_features: got an empty list.")
    Ps = {f.shape[-1] for f in feats}
    if len(Ps) != 1 or any(f.ndim != 2 for f in feats):
        raise ShapeError("pad_features: every feature tensor must be (n_i, P) with the same P; got "
                         f"{[tuple(f.shape) for f in feats]}.")
    n_max = max(f.shape[0] for f in feats)
    n = n_max if n is None else n
    out = feats[0].new_zeros((len(feats), n, Ps.pop()))
    for i, f in enumerate(feats):
        out[i, : f.shape[0]] = f
    return out
