"""The functional-map energy of Nogneng & Ovsjanikov (2017): terms, weights, linear system.

For ``C_xy`` ``(k_y, k_x)`` (functions on x to functions on y)::

    E(C) = w_desc ‖C A_x − B_y‖² + w_lap Σ_ij M_ij C_ij² + Σ_families w_f Σ_p ‖C X_p − Y_p C‖²
           + ε ‖C‖²

``A_x = Φ_x⁺ F`` ``(k_x, P)`` and ``B_y = Φ_y⁺ G`` ``(k_y, P)`` are the projected descriptors.
The Laplacian mask ``M`` is ``(μ_i − λ_j)²`` for ``laplacian_term="squared"`` (so the term is
``‖Δ_y C − C Δ_x‖²``, the paper's) or ``|r(μ_i) − r(λ_j)|²`` with the resolvent
``r(λ) = (λ^γ − i)⁻¹`` of the eigenvalues divided by the larger of the two largest
(``"resolvent"``, Ren et al. 2019: bounded, so the term does not grow with ``k``). An operator
family is a stack of pairs ``(X_p, Y_p)``: multiplicative operators, orientation operators, or any
the user builds (:class:`OperatorFamily`).

The minimiser solves ``H(C) = R`` with (DESIGN.md §2, ``a ⊕ b`` splitting the mask's separable part)

    H(C) = C S_x + S_y C + w_lap (M − a ⊕ b) ∘ C − Σ_f w_f Σ_p (Y_pᵀ C X_p + Y_p C X_pᵀ)
    S_x = w_desc A Aᵀ + w_lap Diag(b) + Σ_f w_f Σ_p X_p X_pᵀ + ε I
    S_y = w_lap Diag(a) + Σ_f w_f Σ_p Y_pᵀ Y_p,            R = w_desc B Aᵀ

For symmetric families (multiplicative) the cross term is ``2 w_f Σ_p Y_p C X_p``. For the
squared Laplacian ``a = μ²``, ``b = λ²`` and the rest is ``−2 μ_i λ_j``, i.e. exactly the
``−2 w_lap Δ_y C Δ_x`` of the design.

**Weight normalisation** (:func:`normalised_weights`, the idea of pyFM 1.3.1): the weights are
divided by their sum, then each by a scale ``τ`` of its term, so that only their ratios matter and
the same ratios mean the same on any pair, any ``k``, any descriptor scale (``m = min(k_x, k_y)``,
``p_eff = (tr G)² / ‖G‖²_F`` the effective number of channels of the Gram matrix
``G = A[1:]ᵀ A[1:]``, averaged over both shapes)::

    τ_desc = m ‖A_x[1:]‖² / (k_x p_eff)
    τ_lap  = m Σ_ij M_ij / (k_x k_y)
    τ_f    = m / (k_x k_y p_eff) · Σ_p (k_y ‖X_p‖² + k_x ‖Y_p‖² − 2 tr X_p tr Y_p)   (symmetric)
    τ_f    = m / (k_x k_y p_eff) · Σ_p (k_y ‖X_p‖² + k_x ‖Y_p‖²)                      (others)

A degenerate scale (zero) is replaced by 1. pyFM's energy is half of ``E`` with the same
effective weights (it puts ½ before every term).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence, Union

import torch

from ..errors import ShapeError
from .config import LaplacianTerm
from .system import QuadraticSystem

#: A raw weight: a float, or a 0-dim tensor that receives gradients (learnable weights).
Weight = Union[float, torch.Tensor]


@dataclass(frozen=True)
class OperatorFamily:
    """``P`` operator pairs that enter the energy as ``w Σ_p ‖C X_p − Y_p C‖²``.

    Attributes:
        ops_x: ``(B, P, k_x, k_x)`` operators on the source shape.
        ops_y: ``(B, P, k_y, k_y)`` the corresponding operators on the target.
        weight: the family's weight ``w`` (before normalisation; a float or a 0-dim tensor).
        symmetric: every ``X_p``, ``Y_p`` is symmetric (halves the cross-term cost).
        name: label used in messages and energy breakdowns.
    """

    ops_x: torch.Tensor
    ops_y: torch.Tensor
    weight: Weight
    symmetric: bool
    name: str = "ops"

    def __post_init__(self) -> None:
        if self.ops_x.ndim != 4 or self.ops_y.ndim != 4 or self.ops_x.shape[:2] != self.ops_y.shape[:2]:
            raise ShapeError(f"operator family {self.name!r}: ops_x {tuple(self.ops_x.shape)} and "
                             f"ops_y {tuple(self.ops_y.shape)} must be (B, P, k_x, k_x) and "
                             "(B, P, k_y, k_y) with the same B and P.")

    def swapped(self) -> "OperatorFamily":
        """The same family for the opposite direction ``C_yx``."""
        return OperatorFamily(self.ops_y, self.ops_x, self.weight, self.symmetric, self.name)


@dataclass(frozen=True)
class EnergyTerms:
    """Everything that defines ``E`` for a batch of pairs, weights still raw.

    Attributes:
        desc_x: ``(B, k_x, P)`` projected source descriptors ``A``.
        desc_y: ``(B, k_y, P)`` projected target descriptors ``B``.
        evals_x: ``(B, k_x)`` source eigenvalues.
        evals_y: ``(B, k_y)`` target eigenvalues.
        w_desc: descriptor-preservation weight (a float or a 0-dim tensor, as every weight).
        w_lap: Laplacian-commutativity weight.
        families: operator families (multiplicative, orientation, ...).
        laplacian_term: ``"squared"`` or ``"resolvent"``.
        gamma: resolvent exponent ``γ`` in ``(0, 1]``.
    """

    desc_x: torch.Tensor
    desc_y: torch.Tensor
    evals_x: torch.Tensor
    evals_y: torch.Tensor
    w_desc: Weight
    w_lap: Weight
    families: Sequence[OperatorFamily] = field(default_factory=tuple)
    laplacian_term: LaplacianTerm = "squared"
    gamma: float = 0.5

    def __post_init__(self) -> None:
        B, kx, P = self.desc_x.shape
        ky = self.desc_y.shape[1]
        if self.desc_y.shape != (B, ky, P) or self.evals_x.shape != (B, kx) or self.evals_y.shape != (B, ky):
            raise ShapeError(f"energy terms disagree: desc_x {tuple(self.desc_x.shape)}, desc_y "
                             f"{tuple(self.desc_y.shape)}, evals_x {tuple(self.evals_x.shape)}, "
                             f"evals_y {tuple(self.evals_y.shape)}.")
        for fam in self.families:
            if fam.ops_x.shape[-1] != kx or fam.ops_y.shape[-1] != ky or fam.ops_x.shape[0] != B:
                raise ShapeError(f"operator family {fam.name!r} is for (B, k_x, k_y) = "
                                 f"({fam.ops_x.shape[0]}, {fam.ops_x.shape[-1]}, "
                                 f"{fam.ops_y.shape[-1]}) but the descriptors for ({B}, {kx}, {ky}).")
        if self.laplacian_term not in ("squared", "resolvent"):
            raise ShapeError(f"laplacian_term must be 'squared' or 'resolvent', got {self.laplacian_term!r}.")

    def swapped(self) -> "EnergyTerms":
        """The terms of the opposite direction (``C_yx``)."""
        return EnergyTerms(self.desc_y, self.desc_x, self.evals_y, self.evals_x, self.w_desc,
                           self.w_lap, tuple(f.swapped() for f in self.families), self.laplacian_term,
                           self.gamma)


@dataclass(frozen=True)
class Weights:
    """Effective per-pair weights ``(B,)`` of each term (after any normalisation)."""

    desc: torch.Tensor
    lap: torch.Tensor
    families: tuple[torch.Tensor, ...]


# ---------------------------------------------------------------- Laplacian masks
def laplacian_mask_parts(evals_x: torch.Tensor, evals_y: torch.Tensor, kind: LaplacianTerm,
                         gamma: float = 0.5) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Split the mask ``M`` ``(B, k_y, k_x)`` as ``M = a_i + b_j + rest_ij``.

    Returns:
        ``(a (B, k_y), b (B, k_x), rest (B, k_y, k_x))``: ``a`` goes into ``S_y``, ``b`` into
        ``S_x`` (the separable part the preconditioner inverts exactly), ``rest`` into ``Q``.
    """
    if kind == "squared":
        lam, mu = evals_x, evals_y
        return mu.square(), lam.square(), -2.0 * mu[:, :, None] * lam[:, None, :]
    if kind == "resolvent":
        scale = torch.maximum(evals_x.abs().amax(1), evals_y.abs().amax(1))[:, None]
        scale = torch.where(scale > 0, scale, torch.ones_like(scale))
        re_x, im_x = _resolvent(evals_x.abs() / scale, gamma)
        re_y, im_y = _resolvent(evals_y.abs() / scale, gamma)
        rest = -2.0 * (re_y[:, :, None] * re_x[:, None, :] + im_y[:, :, None] * im_x[:, None, :])
        return re_y.square() + im_y.square(), re_x.square() + im_x.square(), rest
    raise ShapeError(f"laplacian_term must be 'squared' or 'resolvent', got {kind!r}.")


def _resolvent(lam: torch.Tensor, gamma: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Real and imaginary parts of ``(λ^γ − i)⁻¹ = (λ^γ + i) / (λ^{2γ} + 1)``."""
    lg = lam.pow(gamma)
    den = lg.square() + 1.0
    return lg / den, 1.0 / den


def laplacian_mask(evals_x: torch.Tensor, evals_y: torch.Tensor, kind: LaplacianTerm,
                   gamma: float = 0.5) -> torch.Tensor:
    """The full mask ``M`` ``(B, k_y, k_x)`` of the Laplacian term ``Σ M_ij C_ij²``."""
    a, b, rest = laplacian_mask_parts(evals_x, evals_y, kind, gamma)
    return a[:, :, None] + b[:, None, :] + rest


# ---------------------------------------------------------------- weights
def effective_channels(desc: torch.Tensor) -> torch.Tensor:
    """``(B,)`` ``(tr G)² / ‖G‖²_F`` with ``G = D[1:]ᵀ D[1:]`` for ``desc`` ``(B, k, P)``."""
    D = desc[:, 1:]
    G = D.transpose(1, 2) @ D
    den = G.square().sum((1, 2))
    tr = torch.diagonal(G, dim1=1, dim2=2).sum(1)
    return torch.where(den > 0, tr.square() / torch.where(den > 0, den, torch.ones_like(den)),
                       torch.ones_like(den))


def _guard(tau: torch.Tensor, reference: torch.Tensor | None = None) -> torch.Tensor:
    """Replace non-positive (or, relative to ``reference``, negligible) scales by 1."""
    bad = tau <= 0 if reference is None else tau <= 1e-12 * reference
    return torch.where(bad, torch.ones_like(tau), tau)


def term_scales(terms: EnergyTerms) -> tuple[torch.Tensor, torch.Tensor, tuple[torch.Tensor, ...]]:
    """The scales ``τ`` ``(B,)`` of the descriptor, Laplacian and family terms (module docstring)."""
    A, Bd = terms.desc_x, terms.desc_y
    kx, ky = A.shape[1], Bd.shape[1]
    m = min(kx, ky)
    p_eff = (0.5 * (effective_channels(A) + effective_channels(Bd))).clamp_min(1e-12)
    tau_desc = _guard(m * A[:, 1:].square().sum((1, 2)) / kx / p_eff)
    mask = laplacian_mask(terms.evals_x, terms.evals_y, terms.laplacian_term, terms.gamma)
    tau_lap = _guard(m * mask.sum((1, 2)) / (kx * ky))
    taus = []
    for fam in terms.families:
        positive = (ky * fam.ops_x.square().sum((1, 2, 3)) + kx * fam.ops_y.square().sum((1, 2, 3)))
        total = positive
        if fam.symmetric:
            tr_x = torch.diagonal(fam.ops_x, dim1=-2, dim2=-1).sum(-1)
            tr_y = torch.diagonal(fam.ops_y, dim1=-2, dim2=-1).sum(-1)
            total = (positive - 2.0 * (tr_x * tr_y).sum(1)).clamp_min(0.0)
        taus.append(_guard(total * m / (kx * ky) / p_eff, positive))
    return tau_desc, tau_lap, tuple(taus)


def normalised_weights(terms: EnergyTerms, normalise: bool = True) -> Weights:
    """Effective weights ``(B,)``: raw, or divided by their sum and by each term's scale ``τ``."""
    ref = terms.desc_x
    B = ref.shape[0]
    raw = [terms.w_desc, terms.w_lap] + [f.weight for f in terms.families]
    if any(weight_value(w) < 0 for w in raw):
        raise ShapeError(f"energy weights must be non-negative, got {[weight_value(w) for w in raw]}.")
    if not normalise:
        full = [w.to(ref).expand(B) if torch.is_tensor(w) else ref.new_full((B,), float(w)) for w in raw]
        return Weights(full[0], full[1], tuple(full[2:]))
    total = sum(raw)
    if weight_value(total) <= 0:
        raise ShapeError("at least one energy weight must be positive.")
    tau_desc, tau_lap, tau_fam = term_scales(terms)
    return Weights(terms.w_desc / total / tau_desc, terms.w_lap / total / tau_lap,
                   tuple(f.weight / total / t for f, t in zip(terms.families, tau_fam)))


def weight_value(w: Weight) -> float:
    """A raw weight's value as a float (a tensor's detached)."""
    return float(w.detach()) if torch.is_tensor(w) else float(w)


# ---------------------------------------------------------------- energy and system
def energy(C: torch.Tensor, terms: EnergyTerms, weights: Weights, ridge: torch.Tensor | float = 0.0
           ) -> torch.Tensor:
    """``E(C)`` ``(B,)`` evaluated term by term from its definition (no linear system).

    Args:
        C: ``(B, k_y, k_x)`` functional maps ``C_xy``.
        terms: the energy's ingredients.
        weights: effective weights (:func:`normalised_weights`).
        ridge: ``ε`` ``(B,)`` or scalar.
    """
    e = weights.desc * (C @ terms.desc_x - terms.desc_y).square().sum((1, 2))
    mask = laplacian_mask(terms.evals_x, terms.evals_y, terms.laplacian_term, terms.gamma)
    e = e + weights.lap * (mask * C.square()).sum((1, 2))
    for fam, w in zip(terms.families, weights.families):
        diff = C[:, None] @ fam.ops_x - fam.ops_y @ C[:, None]
        e = e + w * diff.square().sum((1, 2, 3))
    return e + torch.as_tensor(ridge, dtype=C.dtype, device=C.device) * C.square().sum((1, 2))


def default_eps(dtype: torch.dtype) -> float:
    """Default relative ridge: ``1e-12`` in float64, ``1e-7`` in float32 (about its round-off)."""
    return 1e-12 if dtype == torch.float64 else 1e-7


def build_system(terms: EnergyTerms, weights: Weights, eps: float | None = None
                 ) -> tuple[QuadraticSystem, torch.Tensor]:
    """The linear system ``H(C) = R`` of ``E`` (module docstring) and the ridge ``ε`` it used.

    Args:
        terms: the energy's ingredients.
        weights: effective weights ``(B,)`` per term.
        eps: ridge relative to the mean diagonal of the separable part, so that an
            under-determined system (e.g. ``P < k`` with no Laplacian term) stays solvable
            (default :func:`default_eps`; it moves a well-posed minimiser by about
            ``eps · cond(H)`` relatively).

    Returns:
        ``(system, ridge)`` with ``ridge`` ``(B,)`` the absolute ``ε`` of ``E``.
    """
    A, Bd = terms.desc_x, terms.desc_y
    kx, ky = A.shape[1], Bd.shape[1]
    wd = weights.desc[:, None, None]
    a, b, rest = laplacian_mask_parts(terms.evals_x, terms.evals_y, terms.laplacian_term, terms.gamma)
    wl = weights.lap[:, None]
    S_x = wd * (A @ A.transpose(1, 2)) + torch.diag_embed(wl * b)
    S_y = torch.diag_embed(wl * a)
    left, right = [], []
    for fam, w in zip(terms.families, weights.families):
        X, Y = fam.ops_x, fam.ops_y
        w4 = w[:, None, None, None]
        if fam.symmetric:
            S_x = S_x + w[:, None, None] * _sum_sq(X)
            S_y = S_y + w[:, None, None] * _sum_sq(Y)
            left.append(2.0 * w4 * Y)
            right.append(X)
        else:
            S_x = S_x + w[:, None, None] * (X @ X.transpose(-1, -2)).sum(1)
            S_y = S_y + w[:, None, None] * (Y.transpose(-1, -2) @ Y).sum(1)
            left += [w4 * Y.transpose(-1, -2), w4 * Y]
            right += [X, X.transpose(-1, -2)]
    eps = default_eps(A.dtype) if eps is None else eps
    mean_diag = (torch.diagonal(S_x, dim1=1, dim2=2).mean(1) + torch.diagonal(S_y, dim1=1, dim2=2).mean(1))
    ridge = eps * mean_diag.detach()
    ridge = torch.where(ridge > 0, ridge, torch.full_like(ridge, max(eps, torch.finfo(A.dtype).tiny)))
    S_x = S_x + ridge[:, None, None] * torch.eye(kx, dtype=A.dtype, device=A.device)
    B = A.shape[0]
    if left:
        L = torch.cat(left, dim=1).contiguous()
        R = torch.cat(right, dim=1).contiguous()
    else:
        L = A.new_zeros((B, 0, ky, ky))
        R = A.new_zeros((B, 0, kx, kx))
    rhs = wd * (Bd @ A.transpose(1, 2))
    return QuadraticSystem(S_x, S_y, wl[:, :, None] * rest, L, R, rhs), ridge


def _sum_sq(X: torch.Tensor) -> torch.Tensor:
    """``Σ_p X_p²`` for symmetric ``X`` ``(B, P, k, k)`` as one GEMM: ``[X_1 … X_P] [X_1; …; X_P]``."""
    B, P, k, _ = X.shape
    return X.transpose(1, 2).reshape(B, k, P * k) @ X.reshape(B, P * k, k)
