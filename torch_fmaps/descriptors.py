"""Spectral point descriptors: heat and wave kernel signatures, their landmark maps, normalisation.

All functions are vectorised torch (one matrix product each, no loop over vertices or scales) and
run in the dtype and on the device of the basis.

- HKS (Sun, Ovsjanikov & Guibas 2009): ``h(x, t) = Σ_i exp(-λ_i t) φ_i(x)²`` at ``T`` times
  log-spaced in ``[4 ln 10 / λ_max, 4 ln 10 / λ_1]``.
- WKS (Aubry, Schlickewei & Cremers 2011): ``w(x, e) = Σ_i c_e(λ_i) φ_i(x)² / Σ_i c_e(λ_i)`` with
  ``c_e(λ) = exp(-(e - log λ)² / (2σ²))``, energies ``e`` evenly spaced in
  ``[log λ_1 + 2σ, log λ_max - 2σ]`` and ``σ = 7 δ``, ``δ = (log λ_max - log λ_1) / E`` (the
  paper's choice). For few energies (``E < 56``) ``σ`` is capped at an eighth of the log range
  so the interval stays non-empty. The zero eigenvalue (constant mode) is excluded.
- Landmark variants (heat / wave kernel *maps*): ``Σ_i c(λ_i) φ_i(x) φ_i(l)`` for landmark
  vertices ``l``; output channels ordered landmark-major.
"""

from __future__ import annotations

import math

import torch

from .errors import BasisError
from .spectral import SpectralBasis

#: Eigenvalues at most this times the largest count as zero (constant modes).
ZERO_EVAL_REL = 1e-9


def _nonzero_modes(basis: SpectralBasis) -> tuple[torch.Tensor, torch.Tensor]:
    evals = basis.evals
    keep = evals > ZERO_EVAL_REL * evals.max()
    if int(keep.sum()) < 1:
        raise BasisError("descriptors need at least one non-zero eigenvalue; use a larger k.")
    return basis.evecs[:, keep], evals[keep]


def l2_normalise(desc: torch.Tensor, mass: torch.Tensor) -> torch.Tensor:
    """Scale each column to unit L² norm in the area metric: ``Σ_i a_i f_i² = 1``.

    Args:
        desc: ``(n, P)`` or ``(B, n, P)`` per-vertex channels.
        mass: ``(n,)`` or ``(B, n)`` vertex areas.

    Returns:
        same shape as ``desc``; zero columns stay zero.
    """
    norm2 = mass.unsqueeze(-2).to(desc.dtype) @ desc.square()  # (…, 1, P), one GEMV
    return desc / norm2.sqrt().clamp_min(torch.finfo(desc.dtype).tiny ** 0.5)


def hks_times(evals: torch.Tensor, n_times: int) -> torch.Tensor:
    """``(T,)`` log-spaced diffusion times for the non-zero eigenvalues ``evals``."""
    tmin = 4.0 * math.log(10.0) / float(evals.max())
    tmax = 4.0 * math.log(10.0) / float(evals.min())
    return torch.logspace(math.log10(tmin), math.log10(tmax), n_times, dtype=evals.dtype,
                          device=evals.device)


def wks_energies(evals: torch.Tensor, n_energies: int, sigma_factor: float = 7.0) -> tuple[torch.Tensor, float]:
    """Log-energies ``(E,)`` and ``σ`` of the WKS for the non-zero eigenvalues ``evals``."""
    e_min = math.log(float(evals.min()))
    e_max = math.log(float(evals.max()))
    span = e_max - e_min
    if span <= 0:
        raise BasisError("WKS needs at least two distinct non-zero eigenvalues; use a larger k.")
    sigma = min(sigma_factor * span / n_energies, span / 8.0)
    energies = torch.linspace(e_min + 2 * sigma, e_max - 2 * sigma, n_energies, dtype=evals.dtype,
                              device=evals.device)
    return energies, sigma


def _wks_coefs(evals: torch.Tensor, n_energies: int, sigma_factor: float) -> torch.Tensor:
    """``(E, k')`` normalised band-pass filters ``c_e(λ_i) / Σ_i c_e(λ_i)``."""
    energies, sigma = wks_energies(evals, n_energies, sigma_factor)
    coefs = torch.exp(-(energies[:, None] - torch.log(evals)[None, :]).square() / (2 * sigma**2))
    return coefs / coefs.sum(dim=1, keepdim=True)


def _hks_coefs(evals: torch.Tensor, n_times: int) -> torch.Tensor:
    """``(T, k')`` heat filters ``exp(-λ_i t) / Σ_i exp(-λ_i t)``."""
    t = hks_times(evals, n_times)
    coefs = torch.exp(-t[:, None] * evals[None, :])
    return coefs / coefs.sum(dim=1, keepdim=True)


def _signature(evecs: torch.Tensor, coefs: torch.Tensor, landmarks: torch.Tensor | None) -> torch.Tensor:
    if landmarks is None:
        return evecs.square() @ coefs.T  # (n, S)
    landmarks = torch.as_tensor(landmarks, dtype=torch.long, device=evecs.device).flatten()
    n = evecs.shape[0]
    if landmarks.numel() == 0 or int(landmarks.min()) < 0 or int(landmarks.max()) >= n:
        raise BasisError(f"landmarks must be vertex indices in [0, {n - 1}]; got "
                         f"{landmarks.tolist()[:10]}.")
    # (n, k) @ (k, L*S): one product for every landmark and scale
    weights = evecs[landmarks][:, :, None] * coefs.T[None, :, :]  # (L, k, S)
    out = evecs @ weights.permute(1, 0, 2).reshape(evecs.shape[1], -1)
    return out  # (n, L*S), landmark-major


def hks(basis: SpectralBasis, n_times: int = 16, *, landmarks: torch.Tensor | None = None,
        normalise: bool = True) -> torch.Tensor:
    """Heat kernel signature ``(n, T)``, or heat kernel maps ``(n, L*T)`` around ``landmarks``.

    Args:
        basis: eigenbasis of the shape.
        n_times: number of diffusion times ``T``.
        landmarks: optional ``(L,)`` vertex indices.
        normalise: L²(area)-normalise each channel (:func:`l2_normalise`).
    """
    evecs, evals = _nonzero_modes(basis)
    out = _signature(evecs, _hks_coefs(evals, n_times), landmarks)
    return l2_normalise(out, basis.mass) if normalise else out


def wks(basis: SpectralBasis, n_energies: int = 100, *, landmarks: torch.Tensor | None = None,
        sigma_factor: float = 7.0, normalise: bool = True) -> torch.Tensor:
    """Wave kernel signature ``(n, E)``, or wave kernel maps ``(n, L*E)`` around ``landmarks``.

    Args:
        basis: eigenbasis of the shape (the first ``k`` eigenpairs are used).
        n_energies: number of energies ``E``.
        landmarks: optional ``(L,)`` vertex indices.
        sigma_factor: ``σ`` in units of the energy increment (7 in Aubry et al.).
        normalise: L²(area)-normalise each channel (:func:`l2_normalise`).
    """
    evecs, evals = _nonzero_modes(basis)
    out = _signature(evecs, _wks_coefs(evals, n_energies, sigma_factor), landmarks)
    return l2_normalise(out, basis.mass) if normalise else out
