"""Score a point map without ground truth, and keep the best of several candidate maps.

A learned descriptor can fail on shapes unlike its training data, and its typical failure on
bodies with a left-right symmetry is a *mirror* map: limbs land on their twins. Intrinsic scores
(geodesic distortion, descriptor preservation, bijectivity, Laplacian commutativity) barely see
it, since a reflection is an isometry. What sees it is orientation: a correct map between
consistently (outward) oriented meshes keeps the orientation, a mirror map reverses it.

The score of a map is ``orientation - w_isometry * laplacian`` (:class:`MapScores`; weight 2):

- ``orientation``: each triangle of y is carried through a low-pass filtered copy of the point map
  (its image positions and x's normals there, filtered in y's first eigenfunctions); the area
  fraction of y whose image turns like x's surface. Near 1 for a correct map, 0 for a mirror.
- ``laplacian``: ``‖C Λ_x − Λ_y C‖² / ‖Λ_y C‖²`` of the point map's functional map ``C`` in the
  first eigenfunctions (eigenvalues in units of each shape's largest), 0 for an isometry; it
  separates a correct map from a wrong but orientation-keeping one (a front-back swap).

Measured with ``benchmarks/safeguard.py`` (records of ``benchmarks/safeguard_collect.py``).
:class:`MapScorer` scores maps of one pair, sharing the per-pair work between candidates, and
:func:`pick_best` keeps the first candidate (the primary, e.g. the learned model) unless another
scores higher by more than a margin (:data:`~torch_fmaps.config.SAFEGUARD_MARGIN`) and has the
higher orientation: two good maps of one pair differ in score by thousandths, a map and its
mirror image by about the whole orientation term (near 1 against near 0), and a lower Laplacian
residual alone is no sign of a mirror. When even the kept map scores low, ``match`` runs reserve
candidates (``MatchConfig.reserve_below``) and :func:`pick_reserve` keeps one that scores clearly
higher.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from .config import RESERVE_MARGIN, SAFEGUARD_MARGIN
from .errors import ShapeError
from .geometry import vertex_normals
from .mesh import TriangleMesh
from .pointwise import p2p_to_fmap
from .spectral import SpectralBasis


#: Defaults of :class:`MapScorer`, chosen on the measurements of ``benchmarks/safeguard.py``
#: (model against WKS on 43 TOSCA_r pairs, 40 procedural humanoids and 30 anny humans, plus
#: mirrored and limb-swapped copies of the model's TOSCA_r maps). The selection is flat in the
#: weight between 0.5 and 4 for model against WKS; 2 rather than 1 rejects more limb-swapped maps
#: (35 instead of 30 of 40 decisive TOSCA_r pairs) and never keeps a mirror image.
DEFAULT_K_SMOOTH = 30
DEFAULT_K_LAPLACIAN = 30
DEFAULT_W_ISOMETRY = 2.0
#: :func:`rivals`: a candidate is the kept one's rival when its orientation is at most this much
#: lower (a mirror image scores near 0 against near 1, a good map's varies by a few hundredths)
RIVAL_ORIENTATION = 0.05


@dataclass(frozen=True)
class MapScores:
    """Ground-truth-free scores of one map ``y → x``.

    Attributes:
        orientation: area fraction of y whose smoothed image keeps x's orientation, in
            ``[0, 1]``: near 1 for a correct map, near 0 for its mirror image.
        orientation_raw: the same without smoothing (vertex-scale noise counts as disagreement).
        laplacian: relative Laplacian commutativity residual of the map's functional map
            (0 for an isometry; blind to mirrors).
        coverage: area fraction of x hit by the map (a bijectivity proxy, in ``(0, 1]``).
        score: the selection criterion, higher is better:
            ``orientation - w_isometry * laplacian``.
    """

    orientation: float
    orientation_raw: float
    laplacian: float
    coverage: float
    score: float


class MapScorer:
    """Scores point maps ``y → x`` of one pair; the per-pair work is done once.

    Args:
        mesh_x, mesh_y: the two shapes, consistently oriented (the winding of the faces gives the
            side of the normal; the scores compare sides).
        basis_x, basis_y: their bases, with at least ``max(k_smooth, k_laplacian)`` eigenpairs.
        k_smooth: eigenfunctions of y of the low-pass filter of the map (orientation).
        k_laplacian: size of the functional map of the Laplacian term.
        w_isometry: weight of the Laplacian term in the score.
    """

    def __init__(self, mesh_x: TriangleMesh, mesh_y: TriangleMesh, basis_x: SpectralBasis,
                 basis_y: SpectralBasis, *, k_smooth: int = DEFAULT_K_SMOOTH,
                 k_laplacian: int = DEFAULT_K_LAPLACIAN, w_isometry: float = DEFAULT_W_ISOMETRY) -> None:
        for basis, mesh, side in ((basis_x, mesh_x, "x"), (basis_y, mesh_y, "y")):
            if basis.n != mesh.n_verts:
                raise ShapeError(f"basis_{side} has {basis.n} vertices but {mesh.name} has {mesh.n_verts}; "
                                 f"pass the basis of mesh_{side}.")
            for k, name in ((k_smooth, "k_smooth"), (k_laplacian, "k_laplacian")):
                if not 2 <= k <= basis.k:
                    raise ShapeError(f"{name} must be in [2, {basis.k}] (the basis size of {side}), got {k}.")
        self.mesh_x, self.mesh_y = mesh_x, mesh_y
        self.w_isometry = w_isometry
        self._lap_x, self._lap_y = (b.truncate(k_laplacian).to(dtype=torch.float64) for b in (basis_x, basis_y))
        self._phi = basis_y.evecs[:, :k_smooth].double()
        self._phi_pinv = (self._phi * basis_y.mass.double()[:, None]).T  # (k_smooth, n_y)
        scale = mesh_x.area ** -0.5  # positions in units of sqrt(area): scale-free cross products
        self._verts_x = (mesh_x.verts - mesh_x.verts.mean(0)) * scale
        # area-weighted and not unit length, as the scores were measured (their length enters the smoothing)
        self._normals_x = torch.from_numpy(vertex_normals(mesh_x.verts.numpy(), mesh_x.faces.numpy(), unit=False))
        self._area_x = mesh_x.vertex_areas().double()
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
        lap = self._laplacian(p2p)
        return MapScores(orientation=smooth, orientation_raw=raw, laplacian=lap, coverage=coverage,
                         score=smooth - self.w_isometry * lap)

    def _laplacian(self, p2p: torch.Tensor) -> float:
        """``‖C Λ_x − Λ_y C‖² / ‖Λ_y C‖²`` of ``C = Φ_y⁺ Π Φ_x``, eigenvalues over each one's largest."""
        bx, by = self._lap_x, self._lap_y
        C = p2p_to_fmap(p2p, bx, by)  # (k, k) functional map x -> y
        lam_x, lam_y = bx.evals / bx.evals[-1], by.evals / by.evals[-1]
        return float((C * lam_x - lam_y[:, None] * C).square().sum() / (lam_y[:, None] * C).square().sum())


def pick_best(scores: list[MapScores], margin: float = SAFEGUARD_MARGIN) -> int:
    """Index of the candidate to keep: the first (the primary), unless others beat its
    :attr:`MapScores.score` by more than ``margin`` *and* its :attr:`MapScores.orientation`;
    then the highest scoring of those (the earliest of equal ones). ``margin=0`` keeps the
    highest score under the same orientation condition.

    Why the condition: the safeguard is there for the primary's mirror and limb-swapped maps,
    which lower its orientation. A candidate that scores higher on the Laplacian term alone is
    no sign of such a failure, and on pairs of two people, whose correct maps are not isometries,
    that term misled it (``benchmarks/learned.py --synthetic-people 12 --human-shared-mesh``: one
    WKS map of 9.06 kept over the model's 3.92, with orientation 0.761 against 0.777). On
    TOSCA_r the condition holds on every one of the 6 pairs that keep WKS's map.
    """
    if not scores:
        raise ShapeError("pick_best needs at least one candidate's scores.")
    if margin < 0:
        raise ShapeError(f"pick_best: margin must be >= 0, got {margin}.")
    first = scores[0]
    eligible = [i for i, s in enumerate(scores)
                if s.score > first.score + margin and s.orientation > first.orientation]
    return max(eligible, key=lambda i: (scores[i].score, -i), default=0)


def pick_reserve(kept: MapScores, reserves: list[MapScores], margin: float = RESERVE_MARGIN) -> int | None:
    """Index of the reserve candidate whose map replaces the ``kept`` one, or ``None``: the highest
    scoring of the reserves that beat ``kept``'s :attr:`MapScores.score` by more than ``margin``.

    Reserves run only when the kept map scores low (``MatchConfig.reserve_below``): on shapes far
    from isometric, where the Laplacian term is what separates a good map from a poor one, so
    there is no orientation condition as in :func:`pick_best`; the margin is wider instead
    (:data:`~torch_fmaps.config.RESERVE_MARGIN`: between two people the reserve's worse maps scored
    up to 0.067 higher).
    """
    if margin < 0:
        raise ShapeError(f"pick_reserve: margin must be >= 0, got {margin}.")
    better = [i for i, s in enumerate(reserves) if s.score > kept.score + margin]
    return max(better, key=lambda i: (reserves[i].score, -i), default=None)


def map_agreement(verts_x: torch.Tensor, area_x: float, p2p_a: torch.Tensor, p2p_b: torch.Tensor) -> float:
    """How far apart two maps y → x are: the mean distance between the points of x they give
    each vertex of y, in vertex spacings ``sqrt(area_x / n_x)`` of x (0 for the same map; about
    1 when they differ by a neighbouring vertex everywhere).

    Args:
        verts_x: ``(n_x, 3)`` vertices of x.
        area_x: surface area of x.
        p2p_a, p2p_b: ``(n_y,)`` vertex indices of x.
    """
    n_x = verts_x.shape[0]
    if p2p_a.shape != p2p_b.shape or p2p_a.ndim != 1:
        raise ShapeError(f"map_agreement: the maps must be two (n_y,) index vectors, got shapes "
                         f"{tuple(p2p_a.shape)} and {tuple(p2p_b.shape)}.")
    if p2p_a.numel() and (int(torch.minimum(p2p_a.min(), p2p_b.min())) < 0
                          or int(torch.maximum(p2p_a.max(), p2p_b.max())) >= n_x):
        raise ShapeError(f"map_agreement: the maps must index x's {n_x} vertices.")
    if not area_x > 0:
        raise ShapeError(f"map_agreement: area_x must be positive, got {area_x!r}.")
    spacing = (area_x / n_x) ** 0.5
    return float((verts_x[p2p_a] - verts_x[p2p_b]).norm(dim=1).mean()) / spacing


def rivals(scores: list[MapScores], kept: int, *, margin: float = SAFEGUARD_MARGIN,
           orientation_tol: float = RIVAL_ORIENTATION) -> list[int]:
    """The candidates that may still replace the ``kept`` one (:func:`pick_best`'s pick) once all
    are polished: those the safeguard cannot tell from it, whose score is at most ``margin``
    lower and whose orientation is within ``orientation_tol`` of its orientation (not a mirror
    image of it). ``match`` polishes them beside the kept map and keeps the polished map that
    keeps y's edge lengths best (:meth:`~torch_fmaps.pointwise.isometry.EdgeLengths.stretch`).

    Why: two maps of one pair that differ by local patches (a few edges) or a small region score
    alike, but their polished maps keep y's edge lengths differently, and the less stretched one
    was the more accurate on all but near-ties on TOSCA_r (one-off study of 73 pairs, learned
    against WKS). The score condition is needed because stretch is blind to mirrors: on all 284
    TOSCA_r pairs without it (2.12 against 2.08), four quadruped pairs took WKS's partly
    mirrored map (cat1 -> cat10: 3.39 -> 10.35, symmetric-allowed 3.38), which the safeguard
    had scored 0.04-0.09 lower; with it the mean is 2.080 and wolf 0.067 -> 0.048 (WKS 0.052).
    On held-out synthetic humans, though, the less stretched map was the worse one on all 4 pairs
    where it changed the pick (0.92 -> 1.24 on one; twists and slides along limbs keep lengths
    too), so ``match`` asks for this only with ``MatchConfig.polish_rivals``, or by default for
    a rival whose map agrees with the kept one vertex by vertex (``MatchConfig.rival_agreement``,
    :func:`map_agreement`; on those 4 pairs the two maps were 0.2-0.4 vertex spacings apart,
    on TOSCA_r's wolf 0.014-0.042).
    """
    if not 0 <= kept < len(scores):
        raise ShapeError(f"rivals: kept must index one of the {len(scores)} candidates, got {kept}.")
    if margin < 0 or orientation_tol < 0:
        raise ShapeError(f"rivals: margin and orientation_tol must be >= 0, got {margin} and {orientation_tol}.")
    first = scores[kept]
    return [i for i, s in enumerate(scores) if i != kept and s.score >= first.score - margin
            and s.orientation >= first.orientation - orientation_tol]
