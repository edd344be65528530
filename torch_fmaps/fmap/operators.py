"""Functional operators of descriptors in a spectral basis, for the commutativity energy.

Two families, both ``(P, k, k)`` (or batched ``(B, P, k, k)``) stacks with one operator per
descriptor channel ``f_p``:

- **multiplicative** (Nogneng & Ovsjanikov 2017): ``X_p = Φ⁺ Diag(f_p) Φ = Φᵀ A Diag(f_p) Φ``,
  symmetric. The mass-weighted channels are first reduced to their numerical rank ``r``
  (WKS channels are highly redundant), then blocks of columns ``φ_a ∘ (A f_q)`` ``(n, s r)`` meet
  ``Φᵀ`` in one GEMM each (lower triangle only, mirrored), so memory stays ``O(n s r)`` beyond
  the output; the backward pass recomputes what it needs instead of storing it.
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

from ..errors import ShapeError

#: Target number of entries of one intermediate block (8 MB in float64).
BLOCK_ENTRIES = 1 << 20


class _HasEvecsMass(Protocol):
    evecs: torch.Tensor
    mass: torch.Tensor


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


def _weighted_grams(w: torch.Tensor, evecs: torch.Tensor) -> torch.Tensor:
    """``out[b, q] = Φ_bᵀ Diag(w[b, :, q]) Φ_b`` for ``w`` ``(B, n, r)``, ``evecs`` ``(B, n, k)`` → ``(B, r, k, k)``.

    Blocks of ``s`` columns ``a`` of ``Φ``: ``Y = [φ_a ∘ w_q]`` ``(n, s r)`` and one GEMM
    ``Φ[:, a0:]ᵀ Y`` give the entries ``(c, a)`` with ``c >= a0`` of every ``X_q``; the strict upper
    triangle is mirrored at the end. ``n k² r`` multiply-adds (half of the full products, by
    symmetry) in a few well-shaped GEMMs, memory ``O(BLOCK_ENTRIES)`` beyond the output.
    """
    B, n, r = w.shape
    k = evecs.shape[-1]
    evecs = evecs.contiguous()  # a truncated basis is a strided view: copy once, not per block
    out = w.new_zeros((B, r, k, k))
    step = max(1, min(k, BLOCK_ENTRIES // max(n * r, 1)))
    for a0 in range(0, k, step):
        a1 = min(k, a0 + step)
        Y = (evecs[:, :, a0:a1, None] * w[:, :, None, :]).reshape(B, n, (a1 - a0) * r)
        G = evecs[:, :, a0:].transpose(1, 2) @ Y  # (B, k - a0, (a1 - a0) r): rows c >= a0
        out[:, :, a0:, a0:a1] = G.view(B, k - a0, a1 - a0, r).permute(0, 3, 1, 2)
    lower = torch.tril(out, -1)
    return torch.tril(out) + lower.transpose(-1, -2)


def _quadratic_forms(G: torch.Tensor, evecs: torch.Tensor) -> torch.Tensor:
    """``out[b, i, q] = φ_b(i)ᵀ G[b, q] φ_b(i)`` for ``G`` ``(B, r, k, k)`` → ``(B, n, r)``, chunked over ``i``."""
    B, r, k, _ = G.shape
    n = evecs.shape[1]
    Gcat = G.transpose(1, 2).reshape(B, k, r * k)  # [a, (q, c)]
    out = evecs.new_empty((B, n, r))
    step = max(1, min(n, BLOCK_ENTRIES // max(r * k, 1)))
    for s in range(0, n, step):
        phi = evecs[:, s : s + step]
        out[:, s : s + step] = ((phi @ Gcat).view(B, -1, r, k) * phi[:, :, None, :]).sum(-1)
    return out


class _MultiplicationOperators(torch.autograd.Function):
    """``out[b, p] = Φ_bᵀ Diag(w[b, :, p]) Φ_b`` ``(B, P, k, k)`` for ``w`` ``(B, n, P)``, ``evecs`` ``(B, n, k)``.

    Redundant channels are handled exactly: ``w = Q_r M`` (thin QR and SVD of ``R``, singular
    values below :data:`CHANNEL_RTOL` of the largest dropped), the products run on the ``r``
    columns of ``Q_r`` and ``M`` maps back to the ``P`` channels (WKS with 100 energies on a
    5k-vertex TOSCA shape, k = 50: ``r`` = 30); the backward pass compresses ``∂L/∂out`` the same way and recomputes what it
    needs instead of storing intermediates.
    """

    @staticmethod
    def forward(ctx, w: torch.Tensor, evecs: torch.Tensor) -> torch.Tensor:
        B, _, P = w.shape
        k = evecs.shape[-1]
        basis, mix = _channel_basis(w)  # w = basis @ mix, basis (B, n, r)
        out = _weighted_grams(basis, evecs)
        if mix is not None:
            out = (mix.transpose(1, 2) @ out.reshape(B, -1, k * k)).reshape(B, P, k, k)
        ctx.save_for_backward(evecs, basis, mix)
        return out

    @staticmethod
    def backward(ctx, grad_out: torch.Tensor):
        evecs, basis, mix = ctx.saved_tensors
        B, P, k, _ = grad_out.shape
        n = evecs.shape[1]
        grad_w = grad_e = None
        # only the symmetric part of ∂L/∂X_p matters (X_p is symmetric)
        G = 0.5 * (grad_out + grad_out.transpose(-1, -2))
        if ctx.needs_input_grad[0]:
            # ∂L/∂w[i, p] = φ(i)ᵀ G_p φ(i); G is linear in the operators, so as redundant: compress
            g_basis, g_mix = _channel_basis(G.reshape(B, P, k * k).transpose(1, 2))  # (B, k², r')
            r = g_basis.shape[-1]
            forms = _quadratic_forms(g_basis.transpose(1, 2).reshape(B, r, k, k), evecs)
            grad_w = forms if g_mix is None else forms @ g_mix
        if ctx.needs_input_grad[1]:
            # ∂L/∂φ_d(i) = 2 Σ_p w[i, p] (G_p φ(i))_d, on the compressed channels w = basis @ mix
            Gq = G if mix is None else (mix @ G.reshape(B, P, k * k)).reshape(B, -1, k, k)
            r = Gq.shape[1]
            Gcat = Gq.transpose(1, 2).reshape(B, k, r * k)  # [d, (q, c)]
            grad_e = torch.empty_like(evecs)
            step = max(1, min(n, BLOCK_ENTRIES // max(r * k, 1)))
            for s in range(0, n, step):
                phi = evecs[:, s : s + step]
                wphi = (basis[:, s : s + step, :, None] * phi[:, :, None, :]).flatten(2)  # (B, m, r k)
                grad_e[:, s : s + step] = 2.0 * (wphi @ Gcat.transpose(1, 2))
        return grad_w, grad_e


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
    ops = _MultiplicationOperators.apply(mass[..., None] * f, evecs)  # (B, P, k, k)
    return ops[0] if single else ops


def orientation_operators(feat: torch.Tensor, basis: _HasEvecsMass, faces: torch.Tensor, *,
                          reversing: bool = False, channel_chunk: int | None = None) -> torch.Tensor:
    """Orientation-preserving operators ``X_p[a, b] = ∫ φ_a ⟨n × ∇f_p, ∇φ_b⟩`` (Ren et al. 2018).

    Args:
        feat: ``(n, P)`` per-vertex channels of one shape.
        basis: its basis (``evecs (n, k)``); padding rows are allowed if no face uses them.
        faces: ``(m, 3)`` consistently oriented triangles (the winding defines the normal ``n``).
        reversing: negate the operators (orientation-*reversing* variant, for the target shape).
        channel_chunk: channels per block (bounds the ``(m, chunk, k)`` intermediate, or the
            ``(n, chunk, k)`` one without autograd; default so that it holds about 4M entries, 8M
            without autograd: 16 channels a block at 5k vertices and k = 100, 0.23 -> 0.19 s).

    Returns:
        ``(P, k, k)``; antisymmetric on a closed mesh. Differentiable w.r.t. ``feat`` and the basis.
        When no gradient is needed it is built on the vertices
        (:func:`_orientation_operators_vertexwise`, about 2x faster), else on the faces.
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
    needs_grad = torch.is_grad_enabled() and (feat.requires_grad or evecs.requires_grad)
    if not needs_grad:
        ops = _orientation_operators_vertexwise(feat, evecs, faces, channel_chunk)
        return -ops if reversing else ops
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


def _corner_pairs_by_degree(faces: torch.Tensor, n: int
                            ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, list[tuple[int, int]]]:
    """The vertex pairs ``(u, v)`` that share a triangle (``u = v`` included), grouped by ``u``.

    Rows ``u`` come in the order ``order`` (by increasing number of pairs ``D``, then index), so
    the rows with ``D`` pairs each form one contiguous run of pairs.

    Returns ``order (n',)`` (the vertices used by a face), ``cols (s,)`` the ``v`` of every pair,
    ``slot (m, 3, 3)``: corners ``(i, j)`` of triangle ``t`` form pair ``slot[t, i, j]``, and the
    runs ``[(D, rows with D pairs), ...]``.
    """
    used = torch.zeros(n, dtype=torch.bool, device=faces.device)
    used[faces.reshape(-1)] = True
    key = faces[:, :, None] * n + faces[:, None, :]  # (m, 3, 3): row corner i, column corner j
    degree = torch.bincount(torch.unique(key.reshape(-1)) // n, minlength=n)
    order = torch.nonzero(used).squeeze(1)
    order = order[torch.sort(degree[order], stable=True).indices]
    rank = torch.empty(n, dtype=torch.int64, device=faces.device)
    rank[order] = torch.arange(order.numel(), device=faces.device)
    ranked = rank[faces][:, :, None] * n + faces[:, None, :]
    pairs, slot = torch.unique(ranked.reshape(-1), sorted=True, return_inverse=True)
    D, count = torch.unique_consecutive(degree[order], return_counts=True)
    return order, pairs % n, slot.view(key.shape), list(zip(D.tolist(), count.tolist()))


def _orientation_operators_vertexwise(feat: torch.Tensor, evecs: torch.Tensor, faces: torch.Tensor,
                                      channel_chunk: int | None) -> torch.Tensor:
    """:func:`orientation_operators` without autograd, as ``X_p = Φᵀ S_p Φ`` on the vertices.

    ``S_p[u, v] = Σ_{t ∋ u, v} ⅓ d[t, j(v), p]`` is the operator's sparse vertex matrix (the face
    form's ``Σ_t mean_t(φ_a) Σ_j d[t, j, p] φ_b(v_j)`` regrouped by vertex pairs). ``S_p Φ`` for
    all channels is one batched product per row length (the ``n_D`` rows with ``D`` pairs give
    ``(n_D, P, D) @ (n_D, D, k)``), and ``Φᵀ (S Φ)`` one GEMM over ``n`` rows, instead of the face
    form's ``m ≈ 2n`` rows and its ``(m, P, k)`` intermediate: about 2x faster on 5k-vertex
    meshes, the same numbers up to round-off (``tests/test_operators.py``).
    """
    n, k = evecs.shape
    P = feat.shape[1]
    order, cols, slot, runs = _corner_pairs_by_degree(faces, n)
    f_c = feat[faces]  # (m, 3, P)
    d = 0.5 * (f_c.roll(-2, dims=1) - f_c.roll(-1, dims=1))  # as in the face form
    contributions = d[:, None].expand(-1, 3, -1, -1).reshape(-1, P)  # d[t, j] for each pair (i, j)
    values = feat.new_zeros(cols.numel(), P).index_add_(0, slot.reshape(-1), contributions) / 3.0
    phi = evecs[cols]  # (s, k): φ(v) of every pair
    phi_rows = evecs[order]  # (n', k): φ(u) of every row, in row order
    n_used = order.numel()
    chunk = channel_chunk or max(1, (1 << 23) // max(n_used * k, 1))
    blocks = []
    for s0 in range(0, P, chunk):
        c = min(P, s0 + chunk) - s0
        SE = evecs.new_empty(n_used, c, k)  # (S_p Φ)[u] for the chunk's channels, rows in ``order``
        row = pair = 0
        for D, count in runs:
            vals = values[pair : pair + count * D, s0 : s0 + c].reshape(count, D, c)
            torch.matmul(vals.transpose(1, 2), phi[pair : pair + count * D].view(count, D, k),
                         out=SE[row : row + count])
            row, pair = row + count, pair + count * D
        blocks.append((phi_rows.T @ SE.view(n_used, c * k)).view(k, c, k).transpose(0, 1))
    return torch.cat(blocks, dim=0)
