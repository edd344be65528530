"""Score a point map without ground truth, and keep the best of several candidate maps.

A learned descriptor can fail on shapes unlike its training data, and its typical failure on
bodies with a left-right symmetry is a *mirror* map: limbs land on their twins. Intrinsic scores
(geodesic distortion, descriptor preservation, bijectivity) barely see it, since a reflection is
an isometry. What sees it is orientation: a correct map between consistently (outward) oriented
meshes keeps the orientation, a mirror map reverses it.

:func:`orientation_score` transports each triangle of y through a low-pass filtered copy of the
point map and asks whether the image keeps the orientation of x's surface there.
:class:`MapScorer` scores maps of one pair, sharing all per-pair work between candidates, and
:func:`pick_best` keeps the candidate with the highest score.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from .errors import ShapeError
from .mesh import TriangleMesh
from .spectral import SpectralBasis


def _vertex_normals(mesh: TriangleMesh) -> torch.Tensor:
    """``(n, 3)`` area-weighted vertex normals (not normalised; the winding sets the side)."""
    f = mesh.faces
    v = mesh.verts
    cross = torch.linalg.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]], dim=1)
    normals = torch.zeros_like(v)
    for c in range(3):
        normals.index_add_(0, f[:, c], cross)
    return normals


@dataclass(frozen=True)
class MapScores:
    """Ground-truth-free scores of one map ``y → x``.

    Attributes:
        orientation: area fraction of y whose smoothed image keeps x's orientation, in
            ``[0, 1]``: near 1 for a correct map, near 0 for its mirror image.
        orientation_raw: the same without smoothing (vertex-scale noise counts as disagreement).
        coverage: area fraction of x hit by the map (a bijectivity proxy, in ``(0, 1]``).
    """

    orientation: float
    orientation_raw: float
    coverage: float

    @property
    def score(self) -> float:
        """The selection criterion, higher is better: :attr:`orientation`."""
        return self.orientation


class MapScorer:
    """Scores point maps ``y → x`` of one pair; the per-pair work is done once.

    Args:
        mesh_x, mesh_y: the two shapes, consistently oriented (the winding of the faces gives the
            side of the normal; the scores compare sides).
        basis_y: a basis of y with at least ``k_smooth`` eigenpairs; the image positions are
            low-pass filtered in its first ``k_smooth`` functions.
        k_smooth: number of eigenfunctions of the filter.
    """

    def __init__(self, mesh_x: TriangleMesh, mesh_y: TriangleMesh, basis_y: SpectralBasis, *,
                 k_smooth: int = 30) -> None:
        if basis_y.n != mesh_y.n_verts:
            raise ShapeError(f"basis_y has {basis_y.n} vertices but {mesh_y.name} has {mesh_y.n_verts}; "
                             "pass the basis of mesh_y.")
        if not 1 <= k_smooth <= basis_y.k:
            raise ShapeError(f"k_smooth must be in [1, {basis_y.k}] (the basis size of y), got {k_smooth}.")
        self.mesh_x, self.mesh_y = mesh_x, mesh_y
        self._phi = basis_y.evecs[:, :k_smooth].double()
        self._phi_pinv = (self._phi * basis_y.mass.double()[:, None]).T  # (k_smooth, n_y)
        scale = mesh_x.area ** -0.5  # positions in units of sqrt(area): scale-free cross products
        self._verts_x = (mesh_x.verts - mesh_x.verts.mean(0)) * scale
        self._normals_x = _vertex_normals(mesh_x)
        self._area_x = torch.zeros(mesh_x.n_verts, dtype=torch.float64)
        fa_x = mesh_x.face_areas()
        for c in range(3):
            self._area_x.index_add_(0, mesh_x.faces[:, c], fa_x / 3)
        self._faces_y = mesh_y.faces
        self._face_area_y = mesh_y.face_areas()

    def _smooth(self, f: torch.Tensor) -> torch.Tensor:
        """``(n_y, d)`` low-pass copy of ``(n_y, d)`` values on y."""
        return self._phi @ (self._phi_pinv @ f)

    def _agreement(self, pos: torch.Tensor, normals: torch.Tensor, valid: torch.Tensor | None = None) -> float:
        """Area fraction of y's faces whose image triangle ``pos[face]`` turns like ``normals``,
        among the ``valid`` ones ``(m_y,)`` and those not edge-on to the normal."""
        tri = pos[self._faces_y]  # (m_y, 3, 3)
        cross = torch.linalg.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0], dim=1)
        normal = normals[self._faces_y].sum(1)
        side = (cross * normal).sum(1)
        keep = side.abs() > 1e-9 * cross.norm(dim=1) * normal.norm(dim=1)
        w = self._face_area_y * (keep if valid is None else keep & valid)
        total = float(w.sum())
        return 0.5 if total == 0 else float((w * (side > 0)).sum()) / total

    def score(self, p2p_yx: torch.Tensor) -> MapScores:
        """Scores of ``(n_y,)`` integer map ``p2p_yx`` (vertex of x for each vertex of y)."""
        p2p = torch.as_tensor(p2p_yx).long()
        if p2p.shape != (self.mesh_y.n_verts,) or int(p2p.min()) < 0 or int(p2p.max()) >= self.mesh_x.n_verts:
            raise ShapeError(f"p2p_yx must hold a vertex of {self.mesh_x.name} (0..{self.mesh_x.n_verts - 1}) "
                             f"for each of the {self.mesh_y.n_verts} vertices of {self.mesh_y.name}.")
        pos, normals = self._verts_x[p2p], self._normals_x[p2p]
        img = p2p[self._faces_y]
        distinct = (img[:, 0] != img[:, 1]) & (img[:, 1] != img[:, 2]) & (img[:, 0] != img[:, 2])
        raw = self._agreement(pos, normals, distinct)  # a repeated vertex has no orientation
        smooth = self._agreement(self._smooth(pos), self._smooth(normals))
        hit = torch.zeros(self.mesh_x.n_verts, dtype=torch.bool)
        hit[p2p] = True
        coverage = float(self._area_x[hit].sum() / self._area_x.sum())
        return MapScores(orientation=smooth, orientation_raw=raw, coverage=coverage)


def pick_best(scores: list[MapScores]) -> int:
    """Index of the candidate with the highest :attr:`MapScores.score` (the first on ties)."""
    if not scores:
        raise ShapeError("pick_best needs at least one candidate's scores.")
    best = max(s.score for s in scores)
    return next(i for i, s in enumerate(scores) if s.score == best)
