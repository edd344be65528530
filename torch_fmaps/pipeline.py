"""Two meshes in, a vertex-to-vertex map out: descriptors → CommutativeFMapLayer → ZoomOut → polish.

:func:`match` is the axiomatic pipeline of Nogneng & Ovsjanikov (2017) with the refinements the
literature relies on (orientation-preserving operators, ZoomOut), or the learned one when a
descriptor model is given. ZoomOut's map is kept unless the map from before it is clearly less
distorted (:mod:`torch_fmaps.distortion`: ZoomOut assumes a near-isometry), and the kept map's
size is then iterated on every vertex with local searches
(:func:`~torch_fmaps.pointwise.refine.polish`). Every stage is timed; with ground truth the
geodesic error is computed.
"""

from __future__ import annotations

import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Callable, Mapping, NamedTuple, Union

import torch

from .denoise import denoised
from .distortion import DistortionScorer
from .descriptors import wks
from .errors import ShapeError
from .fmap.functional import commutative_fmap
from .mesh import TriangleMesh
from .adapt import adapt
from .nn.model import DescriptorModel, load_default_model, load_reserve_model
from .metrics import MapErrors, default_geodesic_cache, evaluate_map
from .basis_sizes import check_basis_sizes
from .multires import check_budget, lift_map, lift_nearest, lifted_basis, make_proxy
from .pointwise import EdgeLengths, farthest_point_sampling, fmap_to_p2p, polish, spatial_neighbours, zoomout
from .config import MatchConfig
from .prepare import PreparedMesh, input_map, prepare_pair
from .safeguard import MapScorer, MapScores, map_agreement, pick_best, pick_reserve, rivals
from .spectral import SpectralBasis
from .threads import both, each, split_threads, thread_budget

#: A descriptor function: ``(mesh, basis) -> (n, P)`` per-vertex channels.
DescriptorFn = Callable[[TriangleMesh, SpectralBasis], torch.Tensor]
#: Named descriptors of :func:`match`: ``"auto"`` (the safeguard: the shipped model and WKS, the
#: model's map is kept unless WKS's scores clearly better without ground truth), ``"learned"``
#: (the shipped model), ``"wks"``.
DESCRIPTOR_NAMES = ("auto", "learned", "wks")
#: What ``match(descriptor=...)`` takes: a name, a function, a model, ``None`` (WKS), or a mapping
#: ``{name: descriptor}`` of candidates for the safeguard.
DescriptorSpec = Union[str, DescriptorFn, DescriptorModel, None,
                       Mapping[str, Union[DescriptorFn, DescriptorModel, None]]]


@dataclass
class MatchResult:
    """Output of :func:`match`.

    Attributes:
        p2p_yx: ``(n_y,)`` int64, the vertex of x matched to each vertex of y (input vertices,
            also when the meshes were repaired for the solve).
        C_xy: ``(k_final, k_final)`` (or ``(k, k)`` without ZoomOut) functional map x → y.
        C_xy_init: ``(k, k)`` the layer's map before refinement.
        p2p_yx_init: ``(n_y,)`` the point map of ``C_xy_init``, computed when first read (a
            nearest-neighbour search over every vertex, 0.16 s of the 2.5 s of a 5k pair, which a
            match without ground truth does not need).
        timings: seconds per stage (``prepare``: repairs and the noise test, ``basis``,
            ``descriptors``, ``solve``, ``refine``, ...; ``total``: from the repairs on).
        errors: geodesic errors of ``p2p_yx`` when ground truth was given.
        errors_init: the same for ``p2p_yx_init``.
        picked: name of the candidate descriptor whose map this is (``"learned"``, ``"wks"``, ...).
        candidates: ground-truth-free scores of each candidate that ran, by name (empty when only
            one descriptor was asked for); the picked one is the first candidate's unless another
            scores higher by more than ``MatchConfig.safeguard_margin``, or a reserve's.
        reserves: the reserve candidates that ran, because the pick scored below
            ``MatchConfig.reserve_below`` (their scores are in ``candidates``; one replaced the
            pick when it scored ``MatchConfig.reserve_margin`` higher).
        prepared: the meshes the solve saw (:class:`~torch_fmaps.prepare.PreparedMesh` of x and
            y, with their repair notes); ``C_xy`` and ``C_xy_init`` are in their bases.
        distortion: the geodesic distortion of the kept candidate's map ``{"initial": before
            ZoomOut, "zoomout": after}`` (:mod:`torch_fmaps.distortion`; empty when
            ``MatchConfig.zoomout_guard`` is ``None`` or there is no ZoomOut).
        zoomout_kept: whether ZoomOut's map was kept; ``False`` when the guard kept the map from
            before (then ``C_xy`` is ``C_xy_init``) or there is no ZoomOut.
        rivals: when candidates other than the safeguard's pick were polished too
            (``MatchConfig.polish_rivals``, or a rival's map within ``rival_agreement``), the
            stretch of each polished map by name
            (:meth:`~torch_fmaps.pointwise.isometry.EdgeLengths.stretch`), the safeguard's pick
            first; ``picked`` is the least stretched. Empty otherwise.
    """

    p2p_yx: torch.Tensor
    C_xy: torch.Tensor
    C_xy_init: torch.Tensor
    initial_point_map: Callable[[], torch.Tensor] = field(repr=False)
    timings: dict[str, float] = field(default_factory=dict)
    errors: MapErrors | None = None
    errors_init: MapErrors | None = None
    picked: str = ""
    candidates: dict[str, MapScores] = field(default_factory=dict)
    reserves: list[str] = field(default_factory=list)
    prepared: tuple[PreparedMesh, PreparedMesh] | None = None
    distortion: dict[str, float] = field(default_factory=dict)
    zoomout_kept: bool = False
    rivals: dict[str, float] = field(default_factory=dict)
    _p2p_yx_init: torch.Tensor | None = field(default=None, init=False, repr=False)

    @property
    def p2p_yx_init(self) -> torch.Tensor:
        if self._p2p_yx_init is None:
            self._p2p_yx_init = self.initial_point_map()
        return self._p2p_yx_init


def wks_descriptor(n_energies: int = 100) -> DescriptorFn:
    """The default axiomatic descriptor: ``n_energies`` WKS channels."""
    def describe(mesh: TriangleMesh, basis: SpectralBasis) -> torch.Tensor:
        return wks(basis, n_energies)

    return describe


class _Timer:
    """Seconds per stage, summed over calls (and over the threads of parallel candidates)."""

    def __init__(self) -> None:
        self.timings: dict[str, float] = {}
        self._start = time.perf_counter()
        self._lock = threading.Lock()

    def lap(self, name: str, since: float) -> float:
        now = time.perf_counter()
        with self._lock:
            self.timings[name] = self.timings.get(name, 0.0) + now - since
        return now

    def total(self) -> dict[str, float]:
        self.timings["total"] = time.perf_counter() - self._start
        return self.timings


def _stage_threads(cfg: MatchConfig) -> bool:
    """Whether independent stages run side by side in threads: asked for, and this process may use
    more than one thread (:func:`~torch_fmaps.threads.thread_budget`, which they split)."""
    return cfg.concurrent_stages and thread_budget() > 1


def _bases(meshes: tuple[TriangleMesh, TriangleMesh], given: tuple[SpectralBasis | None, SpectralBasis | None],
           k: int, laplacian: str, cache_dir: str | None, threads: bool = True) -> tuple[SpectralBasis, SpectralBasis]:
    """Both shapes' bases with ``k`` eigenpairs: the given ones truncated, the others computed.

    Two missing bases are computed in two threads (the eigen-solves spend their time in BLAS and
    the sparse LU, which release the GIL): 0.96 -> 0.45 s for two 5k-vertex meshes at k = 150
    on this project's 2-core machine.
    """
    usable = [g is not None and g.k >= k for g in given]

    def build(i: int) -> SpectralBasis:
        if usable[i]:
            return given[i].truncate(k)
        return SpectralBasis.from_mesh(meshes[i], k, laplacian=laplacian, cache_dir=cache_dir)

    return both(build, 0, 1, threads=threads and not any(usable))


def _rescaled(mesh: TriangleMesh, s: float) -> TriangleMesh:
    """``mesh`` with coordinates times ``s`` (itself when ``s`` is 1 to round-off)."""
    return mesh if abs(s - 1.0) < 1e-12 else mesh.scaled(s)


def _infer(model: DescriptorModel, ops: tuple) -> tuple[torch.Tensor, torch.Tensor]:
    """Both shapes' descriptors in eval mode (no dropout, no augmentation), the mode restored after."""
    was_training = model.training
    model.eval()
    try:
        with torch.no_grad():
            return model(ops[0]), model(ops[1])
    finally:
        model.train(was_training)


class _CandidateMap(NamedTuple):
    C_xy_init: torch.Tensor
    p2p_yx_init: torch.Tensor | None  # None until asked for (only the kept map's is converted)
    C_xy: torch.Tensor | None  # None until refined
    p2p_yx: torch.Tensor | None

    def with_initial_p2p(self, bases: tuple[SpectralBasis, SpectralBasis], timer: "_Timer") -> "_CandidateMap":
        """Itself with ``p2p_yx_init``, the point map of ``C_xy_init`` (a full-resolution nearest-
        neighbour search, 0.2-0.3 s at 5k vertices: done for the kept candidate, not for every one)."""
        if self.p2p_yx_init is not None:
            return self
        t = time.perf_counter()
        k = self.C_xy_init.shape[-1]
        p2p = fmap_to_p2p(self.C_xy_init, bases[0].truncate(k), bases[1].truncate(k))
        timer.lap("solve", t)
        return self._replace(p2p_yx_init=p2p)


def _candidates(descriptor: "DescriptorSpec", cfg: MatchConfig) -> dict[str, DescriptorFn | DescriptorModel]:
    """The named descriptors ``match`` tries: ``"auto"`` = the shipped model and WKS."""
    if isinstance(descriptor, Mapping):
        if not descriptor:
            raise ShapeError("descriptor: an empty mapping of candidates; give at least one.")
        return {str(name): wks_descriptor(cfg.n_descriptors) if d is None else d for name, d in descriptor.items()}
    if isinstance(descriptor, str):
        if descriptor not in DESCRIPTOR_NAMES:
            raise ShapeError(f"descriptor must be one of {', '.join(map(repr, DESCRIPTOR_NAMES))}, a descriptor "
                             f"function, a DescriptorModel or a mapping of them, got {descriptor!r}.")
        named: dict[str, DescriptorFn | DescriptorModel] = {}
        if descriptor in ("auto", "learned"):
            named["learned"] = load_default_model()
        if descriptor in ("auto", "wks"):
            named["wks"] = wks_descriptor(cfg.n_descriptors)
        return named
    if descriptor is None:
        return {"wks": wks_descriptor(cfg.n_descriptors)}
    return {"model" if isinstance(descriptor, DescriptorModel) else "custom": descriptor}


class Candidates(dict):
    """Candidate descriptors ``{name: descriptor}`` for the safeguard (tried in order, the first
    kept unless another scores better) with ``reserves``, candidates that run only when the pick
    scores below ``MatchConfig.reserve_below``; then a reserve's map replaces the pick when it
    scores ``MatchConfig.reserve_margin`` higher (:func:`~torch_fmaps.safeguard.pick_reserve`).

    ``resolve_descriptor("auto")`` is ``Candidates({"learned": model, "wks": wks},
    reserves={"reserve": reserve model})``.
    """

    def __init__(self, candidates: Mapping[str, "DescriptorFn | DescriptorModel | None"],
                 reserves: Mapping[str, "DescriptorFn | DescriptorModel | None"] | None = None) -> None:
        super().__init__(candidates)
        self.reserves = dict(reserves or {})


def _reserves(descriptor: "DescriptorSpec", cfg: MatchConfig) -> dict[str, DescriptorFn | DescriptorModel]:
    """The candidates ``match`` adds when no map scores above ``MatchConfig.reserve_below``:
    a :class:`Candidates`' reserves, the shipped reserve model under ``"auto"``, none otherwise."""
    if isinstance(descriptor, Candidates):
        return _candidates(descriptor.reserves, cfg) if descriptor.reserves else {}
    return {"reserve": load_reserve_model()} if isinstance(descriptor, str) and descriptor == "auto" else {}


def _initial_map(descriptor: DescriptorFn | DescriptorModel, cfg: MatchConfig,
                 meshes: tuple[TriangleMesh, TriangleMesh], bases: tuple[SpectralBasis, SpectralBasis],
                 cache_dir: str | None, timer: _Timer) -> _CandidateMap:
    """One descriptor's map before refinement: descriptors, the layer's solve at ``cfg.k``."""
    mesh_x, mesh_y = meshes
    basis_x, basis_y = bases
    small_x, small_y = basis_x.truncate(cfg.k), basis_y.truncate(cfg.k)
    t = time.perf_counter()
    if isinstance(descriptor, DescriptorModel):
        model = descriptor
        ops = (model.operators(mesh_x, basis_x, cache_dir), model.operators(mesh_y, basis_y, cache_dir))
        if cfg.adapt_steps > 0:
            model = adapt(model, mesh_x, mesh_y, basis_x, basis_y, steps=cfg.adapt_steps, ops=ops)
            t = timer.lap("adapt", t)
        feat_x, feat_y = _infer(model, ops)
    else:
        with torch.no_grad():
            feat_x, feat_y = descriptor(mesh_x, small_x), descriptor(mesh_y, small_y)
    t = timer.lap("descriptors", t)

    dtype = torch.float64 if cfg.solve_dtype == "float64" else torch.float32
    with torch.no_grad():  # the system is built in the features' dtype, so they are cast to the solve's
        C_init = commutative_fmap(feat_x.to(dtype), feat_y.to(dtype), small_x, small_y, energy=cfg.energy,
                                  solver=cfg.solver, mesh_x=mesh_x, mesh_y=mesh_y).C_xy.to(torch.float64)
    timer.lap("solve", t)
    return _CandidateMap(C_init, None, None, None)


#: x is searched whole by ZoomOut up to this factor above ``MatchConfig.zoomout_targets``.
TARGETS_SLACK = 1.01


def _zoomout_samples(cfg: MatchConfig, meshes: tuple[TriangleMesh, TriangleMesh]) -> tuple | None:
    """The vertices ZoomOut iterates on, ``(sub_x (s_x,), sub_y (s_y,))`` (``None``: every vertex
    of that shape), or ``None`` for all of both; one draw per pair (the candidates of the safeguard share it).

    ``cfg.zoomout_samples`` farthest-point samples of y are matched to every vertex of x, or to
    ``cfg.zoomout_targets`` farthest-point samples of x when it has more than
    :data:`TARGETS_SLACK` times that many (a proxy of the same budget comes out with a few more
    vertices, 10000-10006 on TOSCA_fullres, and sampling 10000 of its 10003 took 0.28 s).
    """
    mesh_x, mesh_y = meshes
    if not (cfg.refines and cfg.zoomout_samples):
        return None
    sample_y = mesh_y.n_verts > cfg.zoomout_samples
    sample_x = cfg.zoomout_targets != 0 and mesh_x.n_verts > TARGETS_SLACK * cfg.zoomout_targets
    if not (sample_x or sample_y):
        return None
    return (farthest_point_sampling(mesh_x.verts, cfg.zoomout_targets) if sample_x else None,
            farthest_point_sampling(mesh_y.verts, cfg.zoomout_samples) if sample_y else None)


def _deferred_refines(candidates: dict[str, DescriptorFn | DescriptorModel], side_by_side: bool) -> set[str]:
    """The candidates whose ZoomOut waits until the others are done and then has every thread.

    A model's initial map (network, 64 channels) takes longer than WKS's initial and refined maps
    together, so when models run side by side with another kind of candidate, their ZoomOut is
    deferred (TOSCA_r cat0 -> cat1 on 2 cores: candidates 2.4 -> 2.2 s). Nothing is deferred when
    the candidates run one after the other, or are all models.
    """
    models = {name for name, c in candidates.items() if isinstance(c, DescriptorModel)}
    return models if side_by_side and len(models) < len(candidates) else set()


def _refined(initial: _CandidateMap, cfg: MatchConfig, bases: tuple[SpectralBasis, SpectralBasis],
             subsample: tuple | None, timer: _Timer) -> _CandidateMap:
    """``initial`` with its ZoomOut refinement on ``subsample`` (itself when ``cfg`` asks for none)."""
    if not cfg.refines:
        initial = initial.with_initial_p2p(bases, timer)
        return initial._replace(C_xy=initial.C_xy_init, p2p_yx=initial.p2p_yx_init)
    t = time.perf_counter()
    refined = zoomout(initial.C_xy_init, bases[0], bases[1], k_final=cfg.k_final, step=cfg.zoomout_step,
                      subsample=subsample, search_dtype=getattr(torch, cfg.zoomout_dtype))
    timer.lap("refine", t)
    return initial._replace(C_xy=refined.C_xy, p2p_yx=refined.p2p_yx)


class _RefineAids(NamedTuple):
    """What the guard and the polish need that does not depend on any map, made beside the
    candidates' solves (:func:`_refine_aids`); ``None`` where that stage does not run."""

    scorer: DistortionScorer | None  # the guard's, on the meshes the candidates are matched on
    neighbours_x: torch.Tensor | None  # (n_x, m) the polish's candidates: x's nearest vertices in 3D
    neighbours_y: torch.Tensor | None  # (n_y, m) the same of y, when the polish runs both ways
    edge_lengths: EdgeLengths | None  # the polish's edge-length term


def _refine_aids(cfg: MatchConfig, meshes: tuple[TriangleMesh, TriangleMesh],
                 full: tuple[TriangleMesh, TriangleMesh], timer: _Timer) -> _RefineAids:
    """The guard's scorer on ``meshes`` and the polish's neighbours and edge lengths on ``full``
    (the original vertices, which the polish runs on after a lift). None of it needs a map, so
    with several candidates it runs in their pool and takes the core a finished candidate leaves
    (at 5k vertices y's geodesics, x's KD-tree and y's rings: 0.15-0.35 s, the import of
    scipy.spatial included)."""
    t = time.perf_counter()
    scorer = DistortionScorer(*meshes) if cfg.refines and cfg.zoomout_guard is not None else None
    t = timer.lap("guard", t)
    polishing = cfg.refines and cfg.zoomout_polish > 0
    full_x, full_y = full
    aids = _RefineAids(scorer, spatial_neighbours(full_x.verts, cfg.polish_neighbours) if polishing else None,
                       spatial_neighbours(full_y.verts, cfg.polish_neighbours)
                       if polishing and cfg.polish_both_ways else None,
                       EdgeLengths(full_x.verts, full_y.verts, full_y.faces)
                       if polishing and cfg.polish_edges > 0 else None)
    timer.lap("refine", t)
    return aids


def _guarded(kept: _CandidateMap, cfg: MatchConfig, scorer: DistortionScorer, bases: tuple[SpectralBasis, SpectralBasis],
             timer: _Timer) -> tuple[_CandidateMap, dict[str, float]]:
    """``kept`` (refined), or its map from before ZoomOut when that one's geodesic distortion
    (``scorer``'s) is lower by more than ``cfg.zoomout_guard``; and both distortions. The initial
    map is converted on the sampled vertices of y only, and on every vertex only when it is kept."""
    t = time.perf_counter()
    initial = fmap_to_p2p(kept.C_xy_init, *bases, rows_y=scorer.samples)  # its leading k eigenvectors
    distortion = {"initial": scorer.distortion(initial), "zoomout": scorer.distortion(kept.p2p_yx[scorer.samples])}
    timer.lap("guard", t)
    if distortion["initial"] < distortion["zoomout"] - cfg.zoomout_guard:
        kept = kept.with_initial_p2p(bases, timer)
        kept = kept._replace(C_xy=kept.C_xy_init, p2p_yx=kept.p2p_yx_init)
    return kept, distortion


def _polished(kept: _CandidateMap, cfg: MatchConfig, aids: _RefineAids,
              bases: tuple[SpectralBasis, SpectralBasis], timer: _Timer) -> _CandidateMap:
    """The kept map after ``cfg.zoomout_polish`` polish iterations (itself when there are none);
    ``bases`` are those of the vertices the map is on (the original ones, with the proxies' bases
    interpolated, after a lift), as are ``aids``' neighbours and edge lengths."""
    if aids.neighbours_x is None:
        return kept
    t = time.perf_counter()
    polished = polish(kept.p2p_yx, bases[0], bases[1], aids.neighbours_x,
                      k=kept.C_xy.shape[-1], n_iter=cfg.zoomout_polish, search_dtype=getattr(torch, cfg.zoomout_dtype),
                      edge_lengths=aids.edge_lengths, edge_weight=cfg.polish_edges, neighbours_y=aids.neighbours_y)
    timer.lap("refine", t)
    return kept._replace(C_xy=polished.C_xy, p2p_yx=polished.p2p_yx)


def _rival_names(cfg: MatchConfig, scores: dict[str, MapScores], picked: str, maps: dict[str, _CandidateMap],
                 aids: _RefineAids, zoomout_kept: bool, mesh_x: TriangleMesh) -> list[str]:
    """The candidates polished beside the safeguard's ``picked`` one (:func:`~torch_fmaps.safeguard.rivals`),
    if the polish has its edge term and ``picked``'s ZoomOut map was kept (the scores are of the
    refined maps): all of them with ``cfg.polish_rivals``, else those whose refined map is within
    ``cfg.rival_agreement`` vertex spacings of ``picked``'s (on ``mesh_x``, which the maps index)."""
    wanted = cfg.polish_rivals or cfg.rival_agreement > 0
    if not (wanted and scores and zoomout_kept and aids.edge_lengths is not None):
        return []
    names = list(scores)
    found = [names[i] for i in rivals([scores[n] for n in names], names.index(picked), margin=cfg.safeguard_margin)
             if maps[names[i]].p2p_yx is not None]
    if cfg.polish_rivals:
        return found
    return [name for name in found if map_agreement(mesh_x.verts, mesh_x.area, maps[name].p2p_yx,
                                                    maps[picked].p2p_yx) <= cfg.rival_agreement]


def match(
    mesh_x: TriangleMesh,
    mesh_y: TriangleMesh,
    *,
    config: MatchConfig = MatchConfig(),
    descriptor: DescriptorSpec = "auto",
    basis_x: SpectralBasis | None = None,
    basis_y: SpectralBasis | None = None,
    gt: tuple[torch.Tensor, torch.Tensor] | None = None,
    sym_gt_x: torch.Tensor | None = None,
    cache_dir: str | None = None,
) -> MatchResult:
    """Match ``mesh_x`` to ``mesh_y``.

    The result does not depend on the shapes' scale or units: both are matched at unit surface
    area (given bases are rescaled to match; ``config.unit_area=False`` keeps their relative size).

    Args:
        mesh_x, mesh_y: the source and target shapes.
        config: pipeline settings (:class:`MatchConfig`).
        descriptor: ``"auto"`` (default): the shipped descriptor model and WKS both run, on
            the same bases, and the model's map is kept unless WKS's scores higher without ground
            truth by more than ``config.safeguard_margin``, with a higher orientation
            (:mod:`torch_fmaps.safeguard`; it sees mirror maps); ``"learned"``: the shipped model;
            ``"wks"`` or ``None``: WKS (``config.n_descriptors`` energies); or per-vertex channels
            ``(mesh, basis) -> (n, P)`` (called on the unit-area mesh and its basis); or a trained
            :class:`~torch_fmaps.nn.model.DescriptorModel`; or a mapping ``{name: descriptor}``
            of candidates for the safeguard, tried in order (the first is kept unless another
            scores higher by the margin, with a higher orientation); a :class:`Candidates`
            mapping also names reserves, which run only when the pick scores below
            ``config.reserve_below`` (``"auto"``: the shipped reserve model).
        basis_x, basis_y: precomputed bases (of the meshes as given) with at least
            ``max(k, k_final)`` eigenpairs; not used for a mesh that needs repair.
        gt: ``(gt_x, gt_y)`` 0-based ground-truth vertex indices (row i of both is one point).
        sym_gt_x: the left-right mirrored ground truth of x, for the symmetric-allowed error.
        cache_dir: cache directory for eigenbases and geodesics (default ``$TORCH_FMAPS_CACHE``).

    Returns:
        :class:`MatchResult`.
    """
    cfg = config
    k_basis = max(cfg.k, cfg.k_final if cfg.zoomout else cfg.k)
    # settings checked before any work
    check_budget(cfg.max_verts, k_basis, cfg.min_verts)
    candidates = _candidates(descriptor, cfg)
    # Repair what the spectral solve cannot take (extra components, non-manifold edges, duplicate
    # vertices, handles, holes: torch_fmaps.prepare, one warning per repaired mesh); lifted back at the end.
    threads = _stage_threads(cfg)
    timer = _Timer()
    t = time.perf_counter()
    prep_x, prep_y = prepare_pair(mesh_x, mesh_y, components=cfg.components, nonmanifold=cfg.nonmanifold,
                                  holes=cfg.holes, handles=cfg.handles, threads=threads)
    mesh_x, mesh_y = prep_x.mesh, prep_y.mesh
    check_basis_sizes((mesh_x, mesh_y), cfg, candidates)  # each part's k named, before any solve
    basis_x = basis_x if prep_x.identity else None  # given bases are of the input meshes
    basis_y = basis_y if prep_y.identity else None
    # The energy and the point-map recovery compare eigenvalues and eigenvector values across the
    # two shapes, which depend on scale (a copy scaled by 2 gave 49 error x100): match unit-area
    # shapes. Vertex indices, hence the map, are unchanged; errors are relative to sqrt(area).
    mesh_x_in = mesh_x
    # Scanner noise skews the triangles and shifts the spectrum: the solve sees filtered positions
    # (torch_fmaps.denoise) of the same vertices; a given basis fixes its mesh's geometry.
    mesh_x = mesh_x if basis_x is not None else denoised(mesh_x, cfg.denoise)
    mesh_y = mesh_y if basis_y is not None else denoised(mesh_y, cfg.denoise)
    s_x = mesh_x.area ** -0.5
    s_y = mesh_y.area ** -0.5 if cfg.unit_area else s_x
    mesh_x, mesh_y = _rescaled(mesh_x, s_x), _rescaled(mesh_y, s_y)
    basis_x = None if basis_x is None else basis_x.scaled(s_x)
    basis_y = None if basis_y is None else basis_y.scaled(s_y)
    t = timer.lap("prepare", t)  # the repairs and the noise test: 0.3-0.7 s for a 52.6k and a 5k mesh
    # Above the budget the spectral part runs on simplified proxies (given bases do not fit them),
    # below cfg.min_verts on subdivided ones (unless a basis is given: it fixes the discretisation).
    full_x, full_y = mesh_x, mesh_y

    def proxy_of(mesh_and_basis: tuple[TriangleMesh, SpectralBasis | None]):
        mesh, basis = mesh_and_basis
        return make_proxy(mesh, cfg.max_verts, cfg.min_verts if basis is None else 0)

    proxy_x, proxy_y = both(proxy_of, (mesh_x, basis_x), (mesh_y, basis_y), threads=threads)
    if proxy_x is not None or proxy_y is not None:
        mesh_x, basis_x = (mesh_x, basis_x) if proxy_x is None else (proxy_x.mesh, None)
        mesh_y, basis_y = (mesh_y, basis_y) if proxy_y is None else (proxy_y.mesh, None)
        finer = all(p is None or p.mesh.n_verts > m.n_verts for p, m in ((proxy_x, full_x), (proxy_y, full_y)))
        t = timer.lap("subdivide" if finer else "simplify", t)
    basis_x, basis_y = _bases((mesh_x, mesh_y), (basis_x, basis_y), k_basis, cfg.laplacian, cache_dir,
                               threads=threads)
    t = timer.lap("basis", t)

    # The safeguard: with several candidates, keep the first unless another's map scores better
    # without ground truth by the margin and keeps the orientation better (a mirror map loses;
    # torch_fmaps.safeguard.pick_best).
    scorer = MapScorer(mesh_x, mesh_y, basis_x, basis_y) if len(candidates) > 1 else None
    meshes, bases = (mesh_x, mesh_y), (basis_x, basis_y)
    early = scorer is not None and cfg.safeguard_before_refine
    t = time.perf_counter()
    subsample = _zoomout_samples(cfg, meshes)
    timer.lap("refine", t)

    side_by_side = len(candidates) > 1 and threads
    deferred = _deferred_refines(candidates, side_by_side and not early)

    def run(name: str) -> _CandidateMap:
        initial = _initial_map(candidates[name], cfg, meshes, bases, cache_dir, timer)
        if early:
            return initial.with_initial_p2p(bases, timer)
        return initial if name in deferred else _refined(initial, cfg, bases, subsample, timer)

    # Candidates are independent: on several cores they run in threads (the solves and ZoomOut
    # spend their time in BLAS and the sparse solvers, which release the GIL), as the bases do.
    if side_by_side:
        with split_threads(len(candidates)), ThreadPoolExecutor(max_workers=len(candidates)) as pool:
            futures = {name: pool.submit(run, name) for name in candidates}
            aids_future = pool.submit(_refine_aids, cfg, meshes, (full_x, full_y), timer)  # on the first free worker
            maps = {name: future.result() for name, future in futures.items()}
            aids = aids_future.result()
    else:
        maps = {name: run(name) for name in candidates}
        aids = _refine_aids(cfg, meshes, (full_x, full_y), timer)
    for name in deferred:
        maps[name] = _refined(maps[name], cfg, bases, subsample, timer)
    scores: dict[str, MapScores] = {}

    def score(names: list[str]) -> None:
        t = time.perf_counter()
        scores.update({name: scorer.score(maps[name].p2p_yx_init if early else maps[name].p2p_yx) for name in names})
        timer.lap("safeguard", t)

    if scorer is not None:
        score(list(maps))
    names = list(scores)
    picked = names[pick_best([scores[n] for n in names], cfg.safeguard_margin)] if scores else next(iter(maps))
    reserves: dict[str, DescriptorFn | DescriptorModel] = {}
    if scores and cfg.reserve_below is not None and scores[picked].score < cfg.reserve_below:
        # no candidate's map scores well: the reserve models run too, and one replaces the pick when
        # it scores clearly higher (torch_fmaps.safeguard.pick_reserve)
        reserves = _reserves(descriptor, cfg)
        if reserves:
            check_basis_sizes(meshes, cfg, reserves)
            candidates.update(reserves)
            maps.update({name: run(name) for name in reserves})
            score(list(reserves))
            names = list(reserves)
            better = pick_reserve(scores[picked], [scores[n] for n in names], cfg.reserve_margin)
            picked = picked if better is None else names[better]
    if maps[picked].p2p_yx is None:
        maps[picked] = _refined(maps[picked], cfg, bases, subsample, timer)
    distortion: dict[str, float] = {}
    if aids.scorer is not None:  # the guard runs (cfg.refines, a zoomout_guard margin)
        maps[picked], distortion = _guarded(maps[picked], cfg, aids.scorer, bases, timer)
    zoomout_kept = cfg.refines and maps[picked].C_xy is not maps[picked].C_xy_init
    lifted = proxy_x is not None or proxy_y is not None
    # with a proxy the polish runs after the lift, on the original vertices (the proxies' bases
    # interpolated to them, once for every map): finer than polishing the proxies' map and
    # lifting it, at the same cost
    full_bases = bases
    if lifted:
        t = time.perf_counter()
        full_bases = (lifted_basis(basis_x, proxy_x, full_x), lifted_basis(basis_y, proxy_y, full_y))
        timer.lap("lift", t)

    def finished(m: _CandidateMap) -> _CandidateMap:
        """``m`` lifted to the original vertices (with a proxy) and polished there."""
        if lifted:
            t = time.perf_counter()
            m = m._replace(p2p_yx=lift_map(m.C_xy, *full_bases, m.p2p_yx, full_x.verts, proxy_x, proxy_y))
            timer.lap("lift", t)
        return _polished(m, cfg, aids, full_bases, timer)

    contenders = [picked] + _rival_names(cfg, scores, picked, maps, aids, zoomout_kept, mesh_x)
    finals = dict(zip(contenders, each(finished, [maps[n] for n in contenders], threads=threads)))
    stretch: dict[str, float] = {}
    if len(contenders) > 1:  # the least stretched polished map; the safeguard's pick on a tie
        t = time.perf_counter()
        stretch = {name: aids.edge_lengths.stretch(finals[name].p2p_yx) for name in contenders}
        picked = min(contenders, key=stretch.__getitem__)
        timer.lap("rivals", t)
    kept = finals[picked]
    p2p = kept.p2p_yx
    t = time.perf_counter()

    def initial_point_map() -> torch.Tensor:
        """The kept candidate's map before ZoomOut, on the input vertices."""
        p2p_init = kept.with_initial_p2p(bases, _Timer()).p2p_yx_init
        if lifted:
            p2p_init = lift_nearest(p2p_init, full_x.verts, proxy_x, proxy_y, full_y.n_verts)
        return input_map(p2p_init, prep_x, prep_y)

    result = MatchResult(input_map(p2p, prep_x, prep_y), kept.C_xy, kept.C_xy_init, initial_point_map,
                         picked=picked, candidates=scores, reserves=list(reserves), prepared=(prep_x, prep_y),
                         distortion=distortion,
                         zoomout_kept=zoomout_kept, rivals=stretch)
    if gt is not None:
        # on prepared x (one surface: geodesics are defined), input ground truth lifted to it
        gt_x, gt_y = prep_x.lifted(gt[0]), gt[1]
        sym_x = None if sym_gt_x is None else prep_x.lifted(sym_gt_x)
        geodesics = default_geodesic_cache(cache_dir)
        result.errors, result.errors_init = (
            evaluate_map(prep_x.lifted(m), mesh_x_in, gt_x, gt_y, sym_gt_x=sym_x, geodesics=geodesics)
            for m in (result.p2p_yx, result.p2p_yx_init))
        t = timer.lap("evaluate", t)
    result.timings = timer.total()
    return result


@dataclass
class PairEvaluation:
    """:func:`match` on one ground-truth pair, evaluated (what a worker process sends back).

    Attributes:
        name_x, name_y: the pair.
        strict, strict_init: ``(g,)`` per-point strict errors after / before refinement.
        symmetric: ``(g,)`` symmetric-allowed errors, or ``None`` without mirrored ground truth.
        match_seconds: the pipeline's time, without the evaluation.
        eval_seconds: the ground-truth geodesic evaluation's time.
        picked: the descriptor whose map was kept.
        zoomout_kept: whether ZoomOut's map was kept (:attr:`MatchResult.zoomout_kept`).
        scores: the safeguard's score of each candidate that ran, by name (empty for one).
        reserves: the reserve candidates that ran (:attr:`MatchResult.reserves`).
    """

    name_x: str
    name_y: str
    strict: torch.Tensor
    strict_init: torch.Tensor
    symmetric: torch.Tensor | None
    match_seconds: float
    eval_seconds: float
    picked: str
    zoomout_kept: bool
    scores: dict[str, float] = field(default_factory=dict)
    reserves: list[str] = field(default_factory=list)


def evaluate_pair(dataset, name_x: str, name_y: str, *, config: MatchConfig = MatchConfig(),
                  descriptor: DescriptorSpec = "auto", cache_dir: str | None = None) -> PairEvaluation:
    """:func:`match` on the pair ``(name_x, name_y)`` of a :class:`~torch_fmaps.data.ShapeDataset`."""
    pair = dataset.pair(name_x, name_y)
    res = match(pair.mesh_x, pair.mesh_y, config=config, descriptor=descriptor, gt=(pair.gt_x, pair.gt_y),
                sym_gt_x=pair.sym_gt_x, cache_dir=cache_dir)
    evaluate = res.timings.get("evaluate", 0.0)
    return PairEvaluation(name_x, name_y, res.errors.strict, res.errors_init.strict, res.errors.symmetric,
                          res.timings["total"] - evaluate, evaluate, res.picked, res.zoomout_kept,
                          {name: sc.score for name, sc in res.candidates.items()}, res.reserves)


@dataclass
class DatasetEvaluation:
    """Errors of a pipeline over pairs of a dataset, pooled over all ground-truth points.

    Attributes:
        pairs: the ``(name_x, name_y)`` evaluated.
        strict, strict_init: ``(G,)`` per-point strict errors after / before refinement
            (fractions of sqrt(area)).
        symmetric: ``(G,)`` symmetric-allowed errors after refinement, or ``None``.
        seconds: per-pair pipeline time without the evaluation itself.
        per_pair: per-pair mean strict errors ×100 (after refinement).
        eval_seconds: per-pair time of the ground-truth geodesic evaluation.
        picked: per-pair descriptor whose map was kept.
    """

    pairs: list[tuple[str, str]]
    strict: torch.Tensor
    strict_init: torch.Tensor
    symmetric: torch.Tensor | None
    seconds: list[float]
    per_pair: list[float]
    eval_seconds: list[float] = field(default_factory=list)
    picked: list[str] = field(default_factory=list)

    @classmethod
    def merged(cls, results: list[PairEvaluation]) -> "DatasetEvaluation":
        """The pooled evaluation of per-pair results, in their order."""
        sym = [r.symmetric for r in results]
        return cls([(r.name_x, r.name_y) for r in results], torch.cat([r.strict for r in results]),
                   torch.cat([r.strict_init for r in results]),
                   torch.cat(sym) if results and all(s is not None for s in sym) else None,
                   [r.match_seconds for r in results], [100.0 * float(r.strict.mean()) for r in results],
                   [r.eval_seconds for r in results], [r.picked for r in results])

    def mean_x100(self, which: str = "strict") -> float:
        values = {"strict": self.strict, "init": self.strict_init, "symmetric": self.symmetric}[which]
        return float("nan") if values is None else 100.0 * float(values.mean())


def auto_candidates(model: DescriptorModel | None, config: MatchConfig) -> Candidates:
    """``"auto"``'s candidates for ``model``: ``None``, the shipped model with the reserve (as
    ``match``'s default); another model with WKS and no reserve (as ``--model`` on the command line)."""
    if model is None:
        return resolve_descriptor("auto", config)
    return Candidates({"learned": model, "wks": wks_descriptor(config.n_descriptors)})


def resolve_descriptor(descriptor: DescriptorSpec, config: MatchConfig) -> DescriptorSpec:
    """A named descriptor as the models and functions it stands for (with its reserves, as
    :class:`Candidates`), loaded once for many pairs."""
    if not (isinstance(descriptor, str) or descriptor is None):
        return descriptor
    return Candidates(_candidates(descriptor, config), _reserves(descriptor, config))


def evaluate_pairs(dataset, pairs: list[tuple[str, str]], *, config: MatchConfig = MatchConfig(),
                   descriptor: DescriptorSpec = "auto", cache_dir: str | None = None,
                   progress: bool = True) -> DatasetEvaluation:
    """Run :func:`match` on ``pairs`` of a :class:`~torch_fmaps.data.ShapeDataset` with a progress bar.

    In this process; ``torch-fmaps eval`` runs the same per pair (:func:`evaluate_pair`) on every
    core and merges to the same result.
    """
    from tqdm.auto import tqdm

    descriptor = resolve_descriptor(descriptor, config)  # load the shipped model once, not per pair
    return DatasetEvaluation.merged([
        evaluate_pair(dataset, x, y, config=config, descriptor=descriptor, cache_dir=cache_dir)
        for x, y in tqdm(pairs, desc="pairs", unit="pair", disable=not progress)])
