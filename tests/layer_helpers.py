"""Helpers (no tests): small procedural shapes and pairs with known ground truth for the layer tests."""

from __future__ import annotations

import numpy as np
import torch
import trimesh

from torch_fmaps import SpectralBasis, TriangleMesh, wks


def bumpy_sphere(subdiv: int = 2, mirror_symmetric: bool = False) -> TriangleMesh:
    """An icosphere with smooth bumps: no symmetry, or exactly one (``x -> -x``) if asked."""
    tm = trimesh.creation.icosphere(subdiv)
    v = torch.tensor(tm.vertices)
    x, y, z = v[:, 0], v[:, 1], v[:, 2]
    xs = x.square() if mirror_symmetric else x
    r = 1 + 0.15 * torch.sin(3 * xs + 1) * torch.cos(2 * y + 0.3) + 0.1 * z**3 + 0.08 * y
    return TriangleMesh(v * r[:, None], torch.tensor(tm.faces), name="bumpy")


def rotation(seed: int = 0) -> torch.Tensor:
    q, _ = torch.linalg.qr(torch.randn(3, 3, generator=torch.Generator().manual_seed(seed),
                                       dtype=torch.float64))
    return q * torch.sign(torch.det(q))


def permuted_pair(mesh: TriangleMesh, k: int, seed: int = 0, rigid: bool = False):
    """``(basis_x, basis_y, perm, C_gt)`` for ``y`` = a vertex-permuted (optionally rotated) copy.

    Vertex ``j`` of ``y`` is vertex ``perm[j]`` of ``x``; ``C_gt = Φ_y⁺ Π Φ_x`` ``(k, k)``.
    """
    perm = torch.randperm(mesh.n_verts, generator=torch.Generator().manual_seed(seed))
    mesh_y = mesh.permuted(perm)
    if rigid:
        mesh_y = TriangleMesh(mesh_y.verts @ rotation(seed).T + 0.3, mesh_y.faces)
    bx = SpectralBasis.from_mesh(mesh, k)
    by = SpectralBasis.from_mesh(mesh_y, k)
    # flip some eigenvector signs (still a valid basis) so that C_gt is not the identity
    signs = torch.ones(k, dtype=torch.float64)
    signs[1::2] = -1.0
    by = SpectralBasis(by.evecs * signs, by.evals, by.mass)
    C_gt = by.pinv @ bx.evecs[perm]
    return bx, by, perm, C_gt, mesh_y


def wks_pair(bx: SpectralBasis, by: SpectralBasis, P: int) -> tuple[torch.Tensor, torch.Tensor]:
    return wks(bx, P), wks(by, P)


def rel(a: torch.Tensor, b: torch.Tensor) -> float:
    return float((a - b).detach().norm() / b.detach().norm())


def random_features(n: int, P: int, seed: int, dtype=torch.float64) -> torch.Tensor:
    g = np.random.default_rng(seed)
    return torch.tensor(g.standard_normal((n, P)), dtype=dtype)


def fmap_layer(**options):
    """A :class:`CommutativeFMapLayer` from flat options: :class:`EnergyConfig` and
    :class:`SolverConfig` fields by name, the rest (``k_x``, ``k_y``, ``bidirectional``,
    ``learn_weights``) as the layer's own arguments."""
    from dataclasses import fields

    from torch_fmaps.fmap import CommutativeFMapLayer, EnergyConfig, SolverConfig

    def take(cls):
        names = {f.name for f in fields(cls)}
        return cls(**{k: options.pop(k) for k in list(options) if k in names})

    return CommutativeFMapLayer(take(EnergyConfig), take(SolverConfig), **options)
