"""Functional operators of descriptors in a spectral basis, for the commutativity energy.

Two families, both ``(P, k, k)`` (or batched ``(B, P, k, k)``) stacks with one operator per
descriptor channel ``f_p``:

- **multiplicative** (Nogneng & Ovsjanikov 2017): ``X_p = Φ⁺ Diag(f_p) Φ = Φᵀ A Diag(f_p) Φ``,
  symmetric. All ``P`` operators come from one GEMM: the mass-weighted channels ``(A F)ᵀ`` ``(P, n)``
  times the row-wise Khatri–Rao product ``Φ ⊙ Φ`` ``(n, k(k+1)/2)`` (row ``i`` holds the products
  ``φ_a(i) φ_b(i)``, ``a <= b``), built in chunks of vertices so that memory stays
  ``O(chunk · k²)``; the backward pass recomputes the chunks instead of storing them.
- **orientation-preserving** (Ren, Poulenard, Wonka & Ovsjanikov 2018): ``h ↦ ⟨n × ∇f_p, ∇h⟩``,
  discretised by Galerkin projection on piecewise-linear functions,
  ``X_p[a, b] = ∫ φ_a ⟨n × ∇f_p, ∇φ_b⟩``. On one triangle ``α ⟨n × ∇f, ∇h⟩`` is the discrete
  2-form ``df ∧ dh``, ``½ Σ_i h_i (f_{i+2} − f_{i+1})`` over its corners in winding order, so
  the operator needs only the faces (consistently oriented, same convention on both shapes), no
  metric. ``n × ∇f`` is divergence-free, so on a closed mesh ``X_p`` is antisymmetric; this is the
  operator family that tells a map from its mirror image. An orientation-*reversing* map
  anticommutes with it: build the target operators with ``reversing=True`` to look for one.

Rows of the inputs with zero mass (padding) contribute nothing to the multiplicative operators.
"""

from __future__ import annotations

from typing import Protocol

import torch

from .errors import ShapeError

#: Target number of entries of one Khatri–Rao chunk (8 MB in float64).
KR_CHUNK_ENTRIES = 1 << 20


class _HasEvecsMass(Protocol):
    evecs: torch.Tensor
    mass: torch.Tensor


def _upper_indices(k: int, device: torch.device) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``(iu, ju, full)``: upper-triangle index pairs ``(T,)`` and the ``(k, k)`` map to them."""
    iu, ju = torch.triu_indices(k, k, device=device)
    full = torch.empty((k, k), dtype=torch.long, device=device)
    t = torch.arange(iu.numel(), device=device)
    full[iu, ju] = t
    full[ju, iu] = t
    return iu, ju, full


#: Relative singular-value threshold below which channel combinations are treated as zero.
CHANNEL_RTOL = {torch.float64: 1e-14, torch.float32: 1e-7}


def _channel_basis(w: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None]:
    """``w`` ``(B, n, P)`` as ``basis @ mix`` with ``basis`` ``(B, n, r)``, ``r`` its numerical rank.

    Returns ``(w, None)`` when compressing would not save at least a quarter of the channels.
    """
    B, n, P = w.shape
    if P < 8 or n < P:
        return w, None
    Q, R = torch.linalg.qr(w)
    U, sig, Vh = torch.linalg.svd(R)
    rtol = CHANNEL_RTOL.get(w.dtype, 1e-7)
    r = max(1, int((sig > rtol * sig[:, :1]).sum(1).max()))
    if r > 0.75 * P:
        return w, None
    return Q @ U[:, :, :r], sig[:, :r, None] * Vh[:, :r]


def _chunk_rows(n: int, width: int) -> int:
    return max(1, min(n, KR_CHUNK_ENTRIES // max(width, 1)))


def _khatri_rao_rows(phi_t: torch.Tensor, out: torch.Tensor) -> torch.Tensor:
    """Row-wise Khatri–Rao product, transposed: ``out[b, t, i] = φ_a(i) φ_c(i)`` for ``t = (a, c)``, ``a <= c``.

    ``phi_t`` is ``(B, k, m)`` (a chunk of ``m`` vertices), ``out`` ``(B, T, m)``; rows ``t`` are
    in ``torch.triu_indices`` order. Built row block by row block (one broadcast product per
    ``a``), so each entry is written once and nothing is gathered.
    """
    k = phi_t.shape[1]
    t = 0
    for a in range(k):
        torch.mul(phi_t[:, a : a + 1], phi_t[:, a:], out=out[:, t : t + k - a])
        t += k - a
    return out


class _KhatriRaoGemm(torch.autograd.Function):
    """``out[b, p, t] = Σ_i w[b, i, p] φ[b, i, a_t] φ[b, i, c_t]``, chunked over vertices ``i``.

    Each chunk is one GEMM ``(T, m) @ (m, r)`` against the chunk's Khatri–Rao rows; the backward
    pass rebuilds the chunks instead of storing them. Redundant channels are handled exactly:
    ``w = Q_r M`` (thin QR and SVD of ``R``, singular values below :data:`CHANNEL_RTOL` of the
    largest dropped), the GEMM runs on the ``r`` columns of ``Q_r`` and ``M`` maps back to the ``P``
    channels (WKS with 100 energies has ``r`` ≈ 25); the backward pass compresses ``∂L/∂out`` the
    same way.
    """

    @staticmethod
    def forward(ctx, w: torch.Tensor, evecs: torch.Tensor, iu: torch.Tensor, ju: torch.Tensor) -> torch.Tensor:
        B, n, P = w.shape
        T = iu.numel()
        step = _chunk_rows(n, T)
        evecs_t = evecs.transpose(1, 2).contiguous()  # (B, k, n)
        basis, mix = _channel_basis(w)  # w = basis @ mix, basis (B, n, r)
        r = basis.shape[-1]
        buf = w.new_empty((B, T, step))
        out_t = w.new_zeros((B, T, r))
        for s in range(0, n, step):
            m = min(step, n - s)
            kr = _khatri_rao_rows(evecs_t[:, :, s : s + m], buf[:, :, :m])
            out_t.baddbmm_(kr, basis[:, s : s + m])
        ctx.save_for_backward(w, evecs, iu, ju)
        return (out_t if mix is None else out_t @ mix).transpose(1, 2)

    @staticmethod
    def backward(ctx, grad_out: torch.Tensor):
        w, evecs, iu, ju = ctx.saved_tensors
        B, n, P = w.shape
        k = evecs.shape[-1]
        T = iu.numel()
        grad_w = grad_e = None
        step = _chunk_rows(n, max(T, P * k))
        if ctx.needs_input_grad[0]:
            grad_w = torch.empty_like(w)
            # ∂L/∂X_p is linear in the operators, so it is as redundant as the channels: compress
            g_basis, g_mix = _channel_basis(grad_out.transpose(1, 2))  # (B, T, P) = (B, T, r) @ (B, r, P)
            evecs_t = evecs.transpose(1, 2).contiguous()
            buf = w.new_empty((B, T, step))
        if ctx.needs_input_grad[1]:
            # d out[p, (a, c)] / d φ_d = δ_ad φ_c + δ_cd φ_a  ->  Σ_p w_p (G_p + G_pᵀ) φ
            G = grad_out.new_zeros((B, P, k, k))
            G[:, :, iu, ju] = grad_out
            Gs = (G + G.transpose(-1, -2)).transpose(1, 2).reshape(B, k, P * k)  # [d, (p, c)]
            grad_e = torch.empty_like(evecs)
        for s in range(0, n, step):
            m = min(step, n - s)
            if grad_w is not None:
                kr = _khatri_rao_rows(evecs_t[:, :, s : s + m], buf[:, :, :m])
                part = kr.transpose(1, 2) @ g_basis
                grad_w[:, s : s + m] = part if g_mix is None else part @ g_mix
            if grad_e is not None:
                phi = evecs[:, s : s + m]
                wphi = (w[:, s : s + m, :, None] * phi[:, :, None, :]).flatten(2)  # (B, m, P*k)
                grad_e[:, s : s + m] = wphi @ Gs.transpose(1, 2)
        return grad_w, grad_e, None, None


def _batched(feat: torch.Tensor, evecs: torch.Tensor, mass: torch.Tensor, what: str
             ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, bool]:
    """Bring ``feat (n, P) | (B, n, P)``, ``evecs (n, k) | (B, n, k)``, ``mass`` to batched form."""
    single = feat.ndim == 2
    if feat.ndim not in (2, 3):
        raise ShapeError(f"{what}: features must be (n, P) or (B, n, P), got {tuple(feat.shape)}.")
    f = feat[None] if single else feat
    e = evecs[None] if evecs.ndim == 2 else evecs
    m = mass[None] if mass.ndim == 1 else mass
    B, n, _ = f.shape
    if e.shape[-2] != n or m.shape[-1] != n:
        raise ShapeError(f"{what}: features have {n} rows but the basis has {e.shape[-2]} vertices; "
                         "use the basis of the shape the features live on (pad both alike).")
    e = e.expand(B, -1, -1)
    m = m.expand(B, -1)
    return f, e.to(f.dtype), m.to(f.dtype), single


def multiplicative_operators(feat: torch.Tensor, basis: _HasEvecsMass) -> torch.Tensor:
    """Multiplication operators ``X_p = Φᵀ A Diag(f_p) Φ`` of every channel.

    Args:
        feat: ``(n, P)`` or ``(B, n, P)`` per-vertex channels.
        basis: a :class:`~torch_fmaps.SpectralBasis` (``evecs (n, k)``, ``mass (n,)``) or a
            batched basis (``evecs (B, n, k)``, ``mass (B, n)``, zero mass on padding).

    Returns:
        ``(P, k, k)`` or ``(B, P, k, k)`` symmetric operators, differentiable w.r.t. ``feat``,
        the eigenvectors and the mass.
    """
    f, evecs, mass, single = _batched(feat, basis.evecs, basis.mass, "multiplicative_operators")
    k = evecs.shape[-1]
    iu, ju, full = _upper_indices(k, f.device)
    upper = _KhatriRaoGemm.apply(mass[..., None] * f, evecs, iu, ju)  # (B, P, T)
    ops = upper[..., full.flatten()].unflatten(-1, (k, k))
    return ops[0] if single else ops


def orientation_operators(feat: torch.Tensor, basis: _HasEvecsMass, faces: torch.Tensor, *,
                          reversing: bool = False, channel_chunk: int | None = None) -> torch.Tensor:
    """Orientation-preserving operators ``X_p[a, b] = ∫ φ_a ⟨n × ∇f_p, ∇φ_b⟩`` (Ren et al. 2018).

    Args:
        feat: ``(n, P)`` per-vertex channels of one shape.
        basis: its basis (``evecs (n, k)``); padding rows are allowed if no face uses them.
        faces: ``(m, 3)`` consistently oriented triangles (the winding defines the normal ``n``).
        reversing: negate the operators (orientation-*reversing* variant, for the target shape).
        channel_chunk: channels per block (bounds the ``(m, chunk, k)`` intermediate; default so
            that it holds about 4M entries).

    Returns:
        ``(P, k, k)``; antisymmetric on a closed mesh. Differentiable w.r.t. ``feat`` and the basis.
    """
    if feat.ndim != 2:
        raise ShapeError(f"orientation_operators: features must be (n, P) for one shape, got "
                         f"{tuple(feat.shape)}; call it per batch element.")
    evecs = basis.evecs.to(feat.dtype)
    n, k = evecs.shape
    faces = torch.as_tensor(faces, dtype=torch.long, device=feat.device)
    if feat.shape[0] != n:
        raise ShapeError(f"orientation_operators: features have {feat.shape[0]} rows but the basis "
                         f"has {n} vertices.")
    if faces.ndim != 2 or faces.shape[1] != 3 or (faces.numel() and int(faces.max()) >= n):
        raise ShapeError(f"orientation_operators: faces must be (m, 3) indices below n = {n}, got "
                         f"shape {tuple(faces.shape)}.")
    m, P = faces.shape[0], feat.shape[1]
    chunk = channel_chunk or max(1, (1 << 22) // max(m * k, 1))
    phi_c = evecs[faces]  # (m, 3, k): basis values at the corners
    f_c = feat[faces]  # (m, 3, P)
    # ½ (f_{i+2} − f_{i+1}): coefficient of h_i in df ∧ dh on each triangle
    d = 0.5 * (f_c.roll(-2, dims=1) - f_c.roll(-1, dims=1))  # (m, 3, P)
    # ∫_t φ_a = α_t · mean of φ_a at the corners: contract faces against it with one GEMM per
    # channel block (faster than scattering to vertices and projecting there; same numbers)
    face_mean = phi_c.mean(dim=1)  # (m, k)
    blocks = []
    for s in range(0, P, chunk):
        dc = d[..., s : s + chunk]
        lam = dc.transpose(1, 2) @ phi_c  # (m, c, k): α_t ⟨n × ∇f_p, ∇φ_b⟩ on each face
        blocks.append((face_mean.T @ lam.reshape(m, -1)).unflatten(1, (-1, k)).transpose(0, 1))  # (c, k, k)
    ops = torch.cat(blocks, dim=0)
    return -ops if reversing else ops
