"""Vertex noise found and removed before the spectral solve: a roughness test and Taubin smoothing.

A scanner's noise of a fraction of an edge length hardly moves a surface, but it makes the
triangles skew, adds area and shifts the Laplacian's spectrum. On six held-out synthetic human
pairs (seeds 5000000-5000005, about 5k vertices a side, the shipped model alone), isotropic noise
of 0.2 mean edge lengths took the strict error ×100 from 1.10 to 5.86 (one pair 0.95 -> 22.0).
Three steps of Taubin's filter ("A signal processing approach to fair surface design", SIGGRAPH
1995) brought them back to 1.48; moving the vertices along their normals only gave 2.03 (the skew
triangles are much of the damage).

Smoothing is not free on clean meshes, though: any change of a few hundredths of an edge moves
single pairs by whole units, and on 24 evenly spaced clean TOSCA_r pairs the default went from 2.18
to 2.32 with the filter on every mesh (worse on 20 of 24), 2.43 with the normal-only one. So it
runs only where the surface is rough (:func:`roughness`): noise makes the umbrella vector's
normal component ``u`` jump from vertex to vertex, curvature makes it vary smoothly. The
roughness is ``median |u − W u| / median |u|`` (``W``: the mean over the neighbours), a ratio that
neither the scale, the resolution nor the curvature sets: measured 0.43–0.78 on the 76 TOSCA_r
meshes, 0.15–0.50 on the 24 TOSCA_fullres ones, 0.43–0.49 on TOSCA_r_nonisometric and 0.50–0.55
on synthetic humans; with noise of 0.05 / 0.1 / 0.2 edge lengths 0.77–1.03 / 0.89–1.16 /
1.13–1.23 on TOSCA_r shapes (isotropic or along the normals), 0.73–0.80 / 0.89–0.97 / 0.98–1.09
on synthetic humans. :data:`ROUGHNESS_THRESHOLD` sits between the roughest clean mesh and noise
of 0.1; noise of 0.05, which it mostly lets through, did not change the error of six held-out
human pairs (1.12 with and without the filter).

A mesh refined without moving its surface (midpoint subdivision, or edges split where they lie,
as an up-sampled low-poly mesh or a registration refined to more vertices comes) reads as rough
too: its new vertices sit on the old triangles, whose facets the umbrella vector sees as an
alternating pattern (0.83-0.95 on TOSCA_r shapes with a quarter of their faces split or more). Such
a mesh has many exactly flat edges (:func:`flat_edge_fraction`; half of them when subdivided once)
where noise leaves none, so ``"auto"`` leaves it as it is. On 6 held-out synthetic human pairs
whose full-resolution sides are the 5k shapes subdivided (``benchmarks/human_resolution.py --pairs 6
--facets subdivided``), full-r / r-full / full-full went 1.16 / 1.23 / 1.12 smoothed to
1.11 / 1.04 / 1.08 as given (r-r 1.06), and with those shapes decimated back to twice their vertices
(``--facets decimated``, 9.3k-11k) 1.14 / 1.18 / 1.13 to 1.09 / 1.04 / 1.10; on 16 TOSCA_r pairs
with 40 % of each side's faces split flat (11k vertices, a one-off script) 2.272 smoothed and 2.294
as given (clean 2.186).

Only the positions the spectral solve sees are filtered; the map is on the same vertices, and
:func:`torch_fmaps.match` evaluates it on the input geometry.
"""

from __future__ import annotations

import warnings
import numpy as np
import scipy.sparse as sp
import torch

from .config import DenoisePolicy, check_denoise
from .errors import ShapeError
from .geometry import face_cross, face_edges, interior_edge_sides, unique_edges, vertex_adjacency, vertex_normals
from .mesh import TriangleMesh
from .prepare import MeshRepairWarning

#: Taubin's pass band: ``λ = 0.5``, ``μ = −0.53`` (``k_PB = 1/λ + 1/μ ≈ 0.11``).
TAUBIN_LAMBDA = 0.5
TAUBIN_MU = -0.53
#: λ|μ steps applied to a rough mesh.
DENOISE_STEPS = 3
#: ``"auto"`` smooths a mesh whose :func:`roughness` exceeds this (see the module's figures).
ROUGHNESS_THRESHOLD = 0.85
#: ... unless at least this share of its interior edges is flat (:func:`flat_edge_fraction`):
#: then the roughness is that of flat facets, not noise. A mesh refined without moving its
#: surface (midpoint subdivision, edges split where they are) reads as rough, 0.83-0.95 with a
#: quarter of a TOSCA_r shape's faces split or more, and has 29-50 % flat edges; the 124
#: benchmark meshes have at most 0.44 % (TOSCA_fullres), TOSCA_r shapes with noise of 0.05-0.2
#: edge lengths at most 0.02 %.
FLAT_EDGES_FRACTION = 0.05
#: Two faces are coplanar when their unit normals have ``1 - |cos|`` below this (rounding only).
FLAT_COS_TOL = 1e-10


class NoiseWarning(MeshRepairWarning):
    """A mesh was matched on a smoothed copy of its positions (one line per mesh, as a repair)."""


class _Umbrella:
    """The umbrella operator of a mesh, built once for the roughness test and the smoothing.

    Attributes:
        W: ``(n, n)`` sparse, the mean over each vertex's neighbours.
        inner: ``(n,)`` the vertices it moves: in a face and not on the boundary (an edge of one face).
    """

    def __init__(self, faces: np.ndarray, n: int) -> None:
        edges, counts = unique_edges(faces)
        adjacency = vertex_adjacency(edges, n)
        degree = np.asarray(adjacency.sum(axis=1)).ravel()
        self.inner = degree > 0
        self.inner[edges[counts == 1].ravel()] = False
        self.W = sp.diags(np.where(degree > 0, 1.0 / np.maximum(degree, 1.0), 0.0)) @ adjacency

    def roughness(self, verts: np.ndarray, faces: np.ndarray) -> float:
        u = ((self.W @ verts - verts) * vertex_normals(verts, faces)).sum(axis=1)
        scale = np.median(np.abs(u[self.inner])) if self.inner.any() else 0.0
        return float(np.median(np.abs(u - self.W @ u)[self.inner]) / scale) if scale > 0 else 0.0

    def smooth(self, verts: np.ndarray, steps: int, lam: float, mu: float) -> np.ndarray:
        out = np.array(verts, dtype=np.float64)
        hold = ~self.inner
        for _ in range(steps):
            for factor in (lam, mu):
                step = self.W @ out - out
                step[hold] = 0.0
                out += factor * step
        return out


def roughness(verts: np.ndarray, faces: np.ndarray) -> float:
    """How noisy a surface is: ``median |u − W u| / median |u|`` over the inner vertices, where
    ``u = nᵀ (W x − x)`` is the normal component of the umbrella vector (0.15–0.78 on every clean
    mesh measured, 0.89 and more with noise of 0.1 edge lengths; invariant to rigid motion, scale
    and vertex order).

    Args:
        verts: ``(n, 3)`` positions; faces: ``(m, 3)`` triangles.
    """
    verts, faces = np.asarray(verts, dtype=np.float64), np.asarray(faces)
    return _Umbrella(faces, verts.shape[0]).roughness(verts, faces)


def flat_edge_fraction(verts: np.ndarray, faces: np.ndarray) -> float:
    """Share of the interior edges (those of two faces) whose two faces lie in one plane, up to
    rounding (:data:`FLAT_COS_TOL`): 0 on scanned, remeshed and noisy surfaces, a third or more
    where a mesh was refined without moving its surface (each split triangle's pieces are
    coplanar; half the edges of a midpoint-subdivided mesh).

    Args:
        verts: ``(n, 3)`` positions; faces: ``(m, 3)`` triangles.
    """
    verts, faces = np.asarray(verts, dtype=np.float64), np.asarray(faces)
    _, edge_id, counts = face_edges(faces)
    inner, side_a, side_b = interior_edge_sides(edge_id, counts)
    if inner.size == 0:
        return 0.0
    normals = face_cross(verts, faces)
    normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-300)
    cos = (normals[side_a // 3] * normals[side_b // 3]).sum(axis=1)
    return float(np.mean(1.0 - np.abs(cos) < FLAT_COS_TOL))


def taubin_smooth(verts: np.ndarray, faces: np.ndarray, steps: int = DENOISE_STEPS, *,
                  lam: float = TAUBIN_LAMBDA, mu: float = TAUBIN_MU) -> np.ndarray:
    """``verts`` after ``steps`` λ|μ steps of Taubin smoothing with umbrella weights.

    Each step shrinks, ``x += λ (W x − x)``, then inflates, ``x += μ (W x − x)`` with ``μ < −λ``:
    the highest frequencies (per-vertex noise) are damped, the low ones (the shape the basis sees)
    kept. Boundary vertices (on an edge of one face) stay where they are, so an open rim neither
    shrinks nor frays; isolated vertices too.

    Args:
        verts: ``(n, 3)`` positions; faces: ``(m, 3)`` triangles.
        steps: λ|μ pairs; 0 returns a copy of ``verts``.
        lam, mu: the shrinking and inflating factors, ``0 < lam < -mu``.

    Returns:
        ``(n, 3)`` float64 filtered positions (the same vertices, in the same order).
    """
    if not isinstance(steps, (int, np.integer)) or isinstance(steps, bool) or steps < 0:
        raise ShapeError(f"smoothing steps must be a non-negative integer (0 = none), got {steps!r}.")
    if not 0.0 < lam < -mu:
        raise ShapeError(f"Taubin smoothing needs 0 < lam < -mu (shrink, then inflate more), got "
                         f"lam={lam}, mu={mu}.")
    if steps == 0 or len(faces) == 0:
        return np.array(verts, dtype=np.float64)
    return _Umbrella(np.asarray(faces), len(verts)).smooth(verts, steps, lam, mu)


def denoised(mesh: TriangleMesh, policy: DenoisePolicy = "auto") -> TriangleMesh:
    """``mesh`` itself, or, when ``policy`` asks for it, a copy with :func:`taubin_smooth`'s
    positions (same vertices and faces) and a :class:`NoiseWarning` that names the roughness.

    ``"auto"`` smooths when :func:`roughness` exceeds :data:`ROUGHNESS_THRESHOLD` and fewer than
    :data:`FLAT_EDGES_FRACTION` of the edges are flat (:func:`flat_edge_fraction`: a refined
    mesh's facets, which read as rough), ``"always"`` smooths, ``"off"`` never does.
    """
    check_denoise(policy)
    if policy == "off":
        return mesh
    verts, faces = mesh.verts.numpy(), mesh.faces.numpy()
    umbrella = _Umbrella(faces, mesh.n_verts)  # one operator for the test and the filter
    rough = umbrella.roughness(verts, faces)
    if policy == "auto" and (rough <= ROUGHNESS_THRESHOLD or flat_edge_fraction(verts, faces) >= FLAT_EDGES_FRACTION):
        return mesh  # smooth, or rough from the flat facets of a refined mesh, not from noise
    why = "denoise='always'" if policy == "always" else \
        f"roughness {rough:.3f} > {ROUGHNESS_THRESHOLD}, as from scanner noise; denoise='off' keeps it"
    warnings.warn(f"{mesh.name}: matched on a smoothed copy of its positions ({DENOISE_STEPS} Taubin "
                  f"steps; {why})", NoiseWarning, stacklevel=3)
    smoothed = umbrella.smooth(verts, DENOISE_STEPS, TAUBIN_LAMBDA, TAUBIN_MU)
    return TriangleMesh(torch.from_numpy(smoothed), mesh.faces, name=mesh.name)
