"""Settings of :func:`torch_fmaps.match`, importable without torch.

The command line builds its options from :class:`MatchConfig`'s defaults, so ``torch-fmaps --help``
must not import torch (it takes seconds); this module holds the configuration and the repair
policies' names and nothing else.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, get_args

from .errors import ShapeError
from .fmap.config import MATCHING_ENERGY, MATCHING_SOLVER, EnergyConfig, SolverConfig

#: Several connected components: match the largest (the others get their nearest vertex's match) or refuse.
ComponentsPolicy = Literal["largest", "error"]
#: Edges with more than two faces: repair, refuse, or keep them (for the robust Laplacian).
NonmanifoldPolicy = Literal["repair", "error", "keep"]
#: Small holes: fill them, or keep them.
HolesPolicy = Literal["fill", "keep"]
#: Handles with a short loop (parts grown together): cut them, or keep them.
HandlesPolicy = Literal["cut", "keep"]
#: Vertex noise: smooth rough meshes for the solve, every mesh, or none (torch_fmaps.denoise).
DenoisePolicy = Literal["auto", "always", "off"]
DENOISE_POLICIES: tuple[str, ...] = get_args(DenoisePolicy)


def check_denoise(policy: str) -> None:
    """Refuse a :data:`DenoisePolicy` that is not one (the one check ``MatchConfig`` and
    :func:`torch_fmaps.denoise.denoised` share)."""
    if policy not in DENOISE_POLICIES:
        *first, last = map(repr, DENOISE_POLICIES)
        raise ShapeError(f"denoise must be {', '.join(first)} or {last}, got {policy!r}.")


#: How much higher another candidate must score than the first to replace it
#: (:func:`torch_fmaps.safeguard.pick_best`): two good maps of one pair score within a few
#: thousandths of each other, a mirror map about 1 lower than the true one. Measured with
#: ``benchmarks/safeguard.py --margins`` (shipped model against WKS): on all 284 TOSCA_r pairs the
#: kept maps go from 2.187 (margin 0) to 2.167, WKS kept on 6 pairs instead of 49, the human
#: classes 1.957 -> 1.919; on 36 synthetic pairs of the safeguard study's seeds (12 Anny humans,
#: the same damaged, 12 procedural creatures; no training, validation or held-out benchmark seed)
#: 1.966 -> 1.982, the dropped WKS picks all ties (WKS ahead by at most 0.0031).
SAFEGUARD_MARGIN = 0.02

#: ``descriptor="auto"`` also runs the reserve model (:func:`torch_fmaps.nn.model.load_reserve_model`)
#: when the safeguard's pick scores below this (``MatchConfig.reserve_below``), and keeps its map
#: when it scores higher by more than :data:`RESERVE_MARGIN`. The picks score 0.69-0.88 on 95 % of
#: the 284 TOSCA_r pairs (0.117 on centaur2 -> centaur3, WKS's map at 25.7) and at least 0.687 on 36
#: held-out one-person pairs, but -0.02-0.51 on TOSCA_r_nonisometric (gorilla -> human) and 0.24-0.78
#: on 24 held-out pairs of unrelated people (sigma 1), whose correct maps are not isometries
#: (docs/results.md, stop 44, the eleventh model as the primary; with the twelfth the pick fell
#: below it on 2 of the 284 TOSCA_r pairs, 94 of 95 gorilla pairs and 9 of 132 held-out people).
RESERVE_BELOW: float | None = 0.5
#: How much higher the reserve's map must score than the pick's to be kept (``MatchConfig.reserve_margin``).
#: On the 24 held-out pairs of unrelated people the reserve scored up to 0.067 higher with worse maps
#: (3.92 -> 14.6 at +0.033); 0.1 switched 35 maps of 513 pairs (TOSCA_r, TOSCA_r_nonisometric,
#: 132 held-out synthetic humans), each to a better one (stop 44, the eleventh model as the primary).
#: With the twelfth (stop 45) it switched one map for the worse: 2.16 -> 4.81 at +0.123.
RESERVE_MARGIN = 0.1

#: A rival whose map is this close to the safeguard's pick (mean distance between the points of x
#: the two give y's vertices, in vertex spacings ``sqrt(area / n)`` of x) is polished beside it
#: by default (``MatchConfig.rival_agreement``). Measured (mean over y, refined maps): the model's
#: and WKS's maps of TOSCA_r's wolf pairs, three shapes on one mesh, 0.014-0.042 apart; the rivals
#: on 48 held-out synthetic Anny pairs (clean, damaged, two people, two people on one mesh) 0.2-5,
#: the four where the less stretched map was the worse one 0.2-0.4; 0.1 lies between.
RIVAL_AGREEMENT = 0.1

#: How much lower the geodesic distortion of the map before ZoomOut must be than after it for the
#: map before to be kept (:mod:`torch_fmaps.distortion`; distortion is a fraction of the mean
#: distance). Chosen on 24 held-out synthetic pairs of two people far apart (Anny, phenotypes
#: N(0, 1) apart, seeds 8300000-8300023, the shipped model): 5.16 after ZoomOut -> 4.47 (the best
#: of the two maps on every pair: 4.32); 0.005 gave 4.53, 0.02 4.48. It kept ZoomOut's map on
#: every one of 32 TOSCA_r pairs and 16 synthetic pairs of two closer people (N(0, 0.3)), where
#: ZoomOut always helped.
ZOOMOUT_GUARD = 0.01

#: Weight of the polish's edge-length term against its embedding distance (both normalised, see
#: :func:`~torch_fmaps.pointwise.refine.polish`). Chosen on synthetic pairs of no benchmark (12
#: Anny pairs, seeds 7000000-7000011, the default ``auto``): 1.527 without, 1.506 / 1.500 / 1.502
#: at 0.5 / 1 / 2 (a first draft on all 16 candidates: 1.523 / 1.512 / 1.525 / 1.552 at 0.3 / 1 /
#: 3 / 10: larger weights hold the map to a stretch that a posed body does not keep).
POLISH_EDGES = 1.0


@dataclass(frozen=True)
class MatchConfig:
    """Settings of :func:`match`; the defaults are the best axiomatic pipeline we measured.

    Measured on TOSCA_r (16 pairs, benchmarks/commutativity.py --sweep): k = 100 with ZoomOut on
    1000 samples gave 7.2 strict error ×100 against 12.4 for k = 50 / 2000 samples, mostly by
    avoiding left-right flips; dropping the orientation term more than doubles the strict error.

    Attributes:
        k: basis size of the commutativity solve.
        k_final: basis size after ZoomOut (``zoomout=False`` keeps ``k``).
        n_descriptors: WKS energies (the paper's 100).
        energy: the layer's energy (:class:`~torch_fmaps.fmap.config.EnergyConfig`; weights
            normalised: only ratios matter), :data:`~torch_fmaps.fmap.config.MATCHING_ENERGY`:
            the paper's terms and orientation operators at weight 1.
        solver: how the layer solves it (:class:`~torch_fmaps.fmap.config.SolverConfig`),
            :data:`~torch_fmaps.fmap.config.MATCHING_SOLVER`: to the precision a start of ZoomOut
            needs; its ``dtype`` is left ``None``: ``solve_dtype`` picks it per descriptor.
        zoomout: refine with ZoomOut.
        zoomout_step: basis functions added per ZoomOut iteration. With the samples of y
            matched to every vertex of x (``zoomout_targets``), 40 evenly spaced TOSCA_r pairs
            (``torch-fmaps eval --max-pairs 40``, the default descriptor) gave 2.06 at step 1
            (the paper's), 2.03 at 5 and 2.07 at 10, against 2.16 with samples matched to
            samples at step 1, the earlier default; 5 is also about as fast as that was.
        zoomout_samples: vertices of y sampled for the ZoomOut iterations (farthest points;
            0 = all vertices of both shapes).
        zoomout_targets: the samples of y are matched to every vertex of x when x has at most
            this many (1 % more allowed: a proxy overshoots its budget by a few vertices), else
            to this many farthest-point samples of x; 0 = every vertex always.
            10000 is also the default budget ``max_verts``, so with both defaults every vertex of
            x (or of its proxy) is searched; the two are separate settings. Matching
            samples to samples quantises each correspondence to the sample spacing (about 3
            edges of a 5k mesh): on 5 TOSCA_fullres pairs (the shipped model alone, ground truth
            from the full-resolution identity), step 5, the TOSCA_r pairs went 1.83 -> 1.72 and
            full-resolution x against TOSCA_r y 2.15 -> 1.85 (the old draw at step 1 against the
            new at step 5; ZoomOut 0.47 -> 0.58 s).
        zoomout_polish: iterations of :func:`~torch_fmaps.pointwise.refine.polish` on the kept
            map after ZoomOut (0 = none): the final size fitted on every vertex, each vertex of
            y searching the ``polish_neighbours`` vertices of x nearest in 3D to its match.
            10: TOSCA_r 2.009 → 1.943 on 27 pairs (lower on 24), held-out synthetic humans 1.051
            → 1.055 clean and 1.787 → 1.746 damaged (12 pairs each), 0.24 s on a 5k pair. With
            a proxy (``max_verts``) it runs after the lift, on the original vertices.
        polish_neighbours: candidates per vertex in the polish.
        polish_both_ways: polish a map x → y beside the map y → x, every fit the mean of the
            two (``polish``'s ``neighbours_y``): a slide of the matches along a limb keeps edge
            lengths but not the inverse map. All 284 TOSCA_r pairs 2.084 → 2.052 (lower on 243,
            every class but wolf lower), 24 of them 2.509 → 2.474 against 2.495 for 20 one-way
            iterations (the same number of searches); held-out synthetic humans 1.03 / 1.72 /
            1.87 → 1.01 / 1.72 / 1.85 (clean, damaged, two people).
        polish_edges: weight of the polish's local isometry term (0 = none): a candidate must
            also keep the lengths of the vertex's edges to its neighbours' matches
            (:mod:`~torch_fmaps.pointwise.isometry`), which the basis cannot resolve.
        zoomout_guard: keep the map from before ZoomOut when its geodesic distortion is lower
            than ZoomOut's by more than this (:data:`ZOOMOUT_GUARD`; ``None``: always keep
            ZoomOut's). ZoomOut assumes a near-isometry and moves whole parts between shapes far
            from one (TOSCA_r_nonisometric, gorilla against person: 8.33 before, 11.17 after).
        zoomout_dtype: dtype of ZoomOut's nearest-neighbour searches (its fits stay float64).
            ``"float32"``: ZoomOut 0.77 → 0.55 s on TOSCA_r cat0 → cat1 (one thread, the same
            map), the same error on each of 24 TOSCA_r pairs matched by the shipped model; with
            it the 12 held-out Anny pairs of benchmarks/learned.py and the 24 TOSCA_fullres
            pairs of benchmarks/resolution.py gave their earlier errors (1.14; 2.10 / 2.37 / 2.10).
        laplacian: Laplacian of the eigenbases, ``"cotan"`` or ``"robust"``.
        components: several connected components: ``"largest"`` matches the largest and gives
            the other vertices their nearest vertex's match (:mod:`torch_fmaps.prepare`);
            ``"error"`` refuses them.
        nonmanifold: edges with more than two faces: ``"repair"`` drops duplicate faces and then
            the fewest faces that cause them; ``"keep"`` keeps them (with ``laplacian="robust"``);
            ``"error"`` refuses them.
        holes: ``"fill"`` closes small holes with refined, faired lids (:mod:`torch_fmaps.holes`;
            a 1 % hole in both shapes of 8 TOSCA_r pairs, benchmarks/damaged.py: the default's
            mean error 2.15 -> 3.01, 5 pairs within +10 %; 12 small holes 2.15 -> 2.45; left
            open, such holes took 4 held-out Anny pairs from 1.09 to 18.9), ``"keep"`` leaves them.
        handles: ``"cut"`` cuts every handle whose shortest loop is at most
            :data:`~torch_fmaps.handles.HANDLE_CUT_MAX_LOOP` ``· sqrt(area)`` (two parts grown
            together, as scans merge touching limbs) and fills the two holes
            (:mod:`torch_fmaps.handles`; 12 contact-damaged TOSCA_r pairs: 5.29 kept, 3.34 cut,
            clean 2.33); ``"keep"`` keeps them.
        adapt_steps: test-time adaptation steps of a learned descriptor model on the pair
            (unsupervised, :func:`torch_fmaps.adapt.adapt`); 0 = off.
        safeguard_before_refine: with several candidate descriptors (``descriptor="auto"``),
            score their maps before ZoomOut and refine only the one kept (one ZoomOut instead of
            one per candidate); ``False`` scores the refined maps.
        safeguard_margin: the first candidate (the shipped model under ``"auto"``) is kept unless
            another scores higher by more than this (:data:`SAFEGUARD_MARGIN`) and has the higher
            orientation (:func:`~torch_fmaps.safeguard.pick_best`); 0 keeps the highest score
            under that condition.
        reserve_below: with ``descriptor="auto"`` (or :class:`~torch_fmaps.pipeline.Candidates`
            with reserves), when the safeguard's pick scores below this (:data:`RESERVE_BELOW`),
            the reserve model (:func:`~torch_fmaps.nn.model.load_reserve_model`) runs too;
            ``None`` never runs it.
        reserve_margin: a reserve's map replaces the pick when it scores higher by more than this
            (:data:`RESERVE_MARGIN`; :func:`~torch_fmaps.safeguard.pick_reserve`).
        polish_rivals: also polish the candidates that the safeguard cannot tell from the kept
            one (within ``safeguard_margin``, the same orientation:
            :func:`~torch_fmaps.safeguard.rivals`), and keep the polished map that keeps y's edge
            lengths best; needs the polish's edge term (``zoomout_polish`` and ``polish_edges``
            above 0) and refined candidates. Off by default: all 284 TOSCA_r pairs 2.084 -> 2.080
            (wolf 0.067 -> 0.048, 18 of 27 changed pairs better), but 4 held-out synthetic human
            pairs changed, all for the worse (clean, damaged, two people, two people on one mesh:
            +0.02 each set), and none of 95 TOSCA_r_nonisometric pairs.
        rival_agreement: without ``polish_rivals``, such a rival is still polished (and the less
            stretched map kept) when its refined map is within this many vertex spacings of the
            kept one's (:func:`~torch_fmaps.safeguard.map_agreement`): two maps that differ only
            vertex by vertex, as on shapes that share one mesh, where the edge term decides well
            (:data:`RIVAL_AGREEMENT`); 0 turns it off.
        unit_area: scale each shape to unit surface area before matching (the default), so the
            map does not depend on either shape's units; ``False`` scales both by x's factor,
            keeping their relative size (for shapes known to share units: 32 TOSCA_r pairs, WKS
            5.88 strict error ×100 with it, 6.11 with per-shape unit area; learned 4.48 / 4.52).
        max_verts: vertex budget of the spectral solve: a mesh with more vertices is simplified to
            this many (a proxy, :mod:`torch_fmaps.multires`) and the map lifted back to every
            original vertex (``C_xy`` is then between the proxies' bases); 0 = always match at full
            resolution. 10000 keeps meshes up to 10k vertices as given. On all 3 pairs of each
            TOSCA_fullres class (benchmarks/resolution.py, the default descriptor), full-resolution
            x against TOSCA_r y gave 1.13 times the TOSCA_r-pair error at 10000 against 1.20 at
            8000 and 1.13 at 12000, and the reverse 1.00 / 1.04 / 0.99; a 52.6k pair then took
            9.8 s cold in the CLI (8.9 s at 8000, 12.8 s at 12000).
        min_verts: a mesh with fewer vertices is matched on a midpoint-subdivided copy (the same
            surface, each round about 4x the vertices; :func:`~torch_fmaps.multires.subdivide`),
            refined towards this many while it stays within ``max_verts``, and the map is lifted
            back to its own vertices; 0 = never. A coarse mesh's eigenfunctions are those of its
            few vertices: against 5k bodies, 1.5k-2k-vertex held-out synthetic humans (12 pairs,
            benchmarks/human_resolution.py) gave 1.64 / 1.64 strict error ×100 (coarse x / coarse
            y) as given and 1.30 / 1.06 subdivided, the 5k pairs 1.05. With the defaults, meshes
            below 2500 vertices are refined and 5k meshes are matched as given. A mesh whose basis
            is given is not.
        solve_dtype: dtype of the layer's system. ``"auto"``: float32, for every descriptor. It
            halves a learned model's solve (1.51 -> 0.82 s on TOSCA_r cat0-cat1 at k = 100, ``C``
            within 1.4e-4) and WKS's (0.55-0.96 -> 0.24-0.56 s at 5k, 24 TOSCA_r pairs: WKS's
            error 5.42 -> 5.35 with float64's 'auto' before, the default match's the same on all
            24, 2.085).
        denoise: vertex noise: ``"auto"`` matches a rough mesh (noise-like roughness above
            :data:`~torch_fmaps.denoise.ROUGHNESS_THRESHOLD`, and not the flat facets of a mesh
            refined without moving its surface: :func:`~torch_fmaps.denoise.flat_edge_fraction`)
            on a Taubin-smoothed copy of its positions, with a warning; ``"always"`` smooths
            every mesh, ``"off"`` none
            (:mod:`torch_fmaps.denoise`). The map is on the same vertices and evaluated on the input
            geometry; a mesh whose basis is given is not smoothed. No clean mesh of TOSCA_r,
            TOSCA_fullres or the synthetic humans is rough, so their maps are unchanged; noise of
            0.2 edge lengths on held-out synthetic human pairs: 5.86 without, 1.48 smoothed.
        concurrent_stages: on a machine with several cores, compute the two bases, and run the
            safeguard's candidates, in two threads each (same results as one after the other).
            Runs of many pairs turn it off in their worker processes, which already fill the cores.
    """

    k: int = 100
    k_final: int = 150
    n_descriptors: int = 100
    energy: EnergyConfig = MATCHING_ENERGY
    solver: SolverConfig = MATCHING_SOLVER
    zoomout: bool = True
    zoomout_step: int = 5
    zoomout_samples: int = 1000
    zoomout_targets: int = 10000
    zoomout_dtype: Literal["float32", "float64"] = "float32"
    zoomout_polish: int = 10
    polish_neighbours: int = 16
    polish_both_ways: bool = True
    polish_edges: float = POLISH_EDGES
    zoomout_guard: float | None = ZOOMOUT_GUARD
    laplacian: Literal["cotan", "robust"] = "cotan"
    components: ComponentsPolicy = "largest"
    nonmanifold: NonmanifoldPolicy = "repair"
    holes: HolesPolicy = "fill"
    handles: HandlesPolicy = "cut"
    adapt_steps: int = 0
    safeguard_before_refine: bool = False
    safeguard_margin: float = SAFEGUARD_MARGIN
    reserve_below: float | None = RESERVE_BELOW
    reserve_margin: float = RESERVE_MARGIN
    polish_rivals: bool = False
    rival_agreement: float = RIVAL_AGREEMENT
    unit_area: bool = True
    solve_dtype: Literal["auto", "float64", "float32"] = "auto"
    max_verts: int = 10000
    min_verts: int = 4000
    denoise: DenoisePolicy = "auto"
    concurrent_stages: bool = True

    @property
    def refines(self) -> bool:
        """Whether ZoomOut (and its polish) runs: asked for, and to a larger basis than ``k``."""
        return self.zoomout and self.k_final > self.k

    def __post_init__(self) -> None:
        if not isinstance(self.energy, EnergyConfig) or not isinstance(self.solver, SolverConfig):
            raise ShapeError(f"MatchConfig.energy and .solver must be an EnergyConfig and a SolverConfig "
                             f"(torch_fmaps.fmap.config), got {type(self.energy).__name__} and "
                             f"{type(self.solver).__name__}.")
        if self.solve_dtype not in ("auto", "float64", "float32"):
            raise ShapeError(f"solve_dtype must be 'auto', 'float64' or 'float32', got {self.solve_dtype!r}.")
        check_denoise(self.denoise)
        if not self.safeguard_margin >= 0:
            raise ShapeError(f"safeguard_margin must be >= 0 (0 keeps the highest score), "
                             f"got {self.safeguard_margin!r}.")
        if not self.reserve_margin >= 0:
            raise ShapeError(f"reserve_margin must be >= 0, got {self.reserve_margin!r}.")
        if self.reserve_below is not None and self.reserve_below != self.reserve_below:
            raise ShapeError("reserve_below is NaN; give a score (the reserve runs below it) or None (never).")
        if self.zoomout_dtype not in ("float32", "float64"):
            raise ShapeError(f"zoomout_dtype must be 'float32' or 'float64', got {self.zoomout_dtype!r}.")
        for name, zero in (("zoomout_samples", "every vertex"), ("zoomout_targets", "every vertex"),
                           ("zoomout_polish", "none")):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 0:
                raise ShapeError(f"{name} must be a non-negative integer (0 = {zero}), got {value!r}.")
        if self.zoomout_guard is not None and not self.zoomout_guard >= 0:
            raise ShapeError(f"zoomout_guard must be >= 0 or None (always keep ZoomOut's map), "
                             f"got {self.zoomout_guard!r}.")
        if not self.polish_edges >= 0:
            raise ShapeError(f"polish_edges must be >= 0 (0 = no edge-length term), got {self.polish_edges!r}.")
        if not self.rival_agreement >= 0:
            raise ShapeError(f"rival_agreement must be >= 0 vertex spacings (0 = off), got {self.rival_agreement!r}.")
        if not isinstance(self.polish_neighbours, int) or self.polish_neighbours < 1:
            raise ShapeError(f"polish_neighbours must be a positive integer, got {self.polish_neighbours!r}.")
        if self.solver.dtype is not None:
            raise ShapeError(f"MatchConfig.solver.dtype is chosen per descriptor by solve_dtype; set "
                             f"solve_dtype={self.solver.dtype!r} instead.")
