"""Evaluation of point maps: geodesic error, its symmetric-allowed variant, PCK curves.

Protocol (DESIGN.md §5). For a map ``p2p_yx`` (vertex of x for each vertex of y) and ground truth
``gt_x, gt_y`` (row i is the same physical point on both shapes), the error of row i is

    e_i = D_x[gt_x[i], p2p_yx[gt_y[i]]] / sqrt(area_x)

where ``D_x`` is the geodesic distance on x. **Units**: every function here returns errors as
fractions of ``sqrt(area_x)``; the number the field reports is the mean ×100
(:attr:`MapErrors.strict_x100`). The symmetric-allowed error of row i is
``min(e_i, D_x[sym_gt_x[i], p2p_yx[gt_y[i]]] / sqrt(area_x))`` with ``sym_gt_x`` the mirrored
ground truth (``.sym.vts``).

Geodesics: the heat method (Crane, Weischedel & Wardetzky 2013) on the intrinsic Delaunay ("robust")
triangulation, as potpourri3d's ``MeshHeatMethodDistanceSolver(use_robust=True)`` defines it, computed
by :mod:`torch_fmaps.geodesics`: the same operators built in numpy, factorised once per shape, then
16 sources per pair of multi-column sparse solves (0.5 ms per source on a 5k-vertex mesh, one
thread, against potpourri3d's 1.7-2.4 ms; ``benchmarks/geodesics.py``). Its rows equal
potpourri3d's to round-off (≤ 1e-13 of a row's maximum on six TOSCA_r shapes; the mean errors of
real maps move by < 1e-13 ×100). On a 52k-vertex mesh (TOSCA_fullres david0, 256 sources) the far
end of some rows differs by up to 1.2e-3 of the row's maximum (mean 1.5e-4). There the heat is
below ~1e-148; ours is accurate to 1e-14 relative (one step of iterative refinement moves it no
more) and the other rows agree to 2e-13, so this is potpourri3d's round-off in the far field.
meshes it does not build (non-manifold edges, vertices in no face) use potpourri3d itself.
potpourri3d has no exact (MMP) solver; its fast marching is first-order and measured no more
accurate here (on a 41×41 unit flat grid both are within 0.026 of the exact distance). Only the rows
of the ground-truth vertices of x are computed (duplicates once), and kept per shape in a
:class:`GeodesicCache` (memory, LRU) and optionally on disk (atomic ``.npz`` files keyed by a
hash of the mesh).
"""

from __future__ import annotations

import os
from collections import OrderedDict
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np
import torch

from .cache import cache_root, content_key, read_entry, require, write_entry
from .errors import TorchFmapsError
from .geodesics import DEFAULT_BLOCK, heat_solver
from .geometry import face_cross, unique_values, vertex_normals
from .mesh import TriangleMesh
from .pointwise import check_p2p

#: PCK thresholds used by default: 101 points in [0, 0.25] (fractions of sqrt(area)).
PCK_MAX_THRESHOLD = 0.25
PCK_N_THRESHOLDS = 101

#: 2: rows from :mod:`torch_fmaps.geodesics` (potpourri3d's distances to round-off, except at
#: Delaunay ties), not from potpourri3d itself.
GEODESIC_CACHE_VERSION = 2
#: :meth:`GeodesicCache.distances` keeps whole rows (for reuse) up to this many float32 entries
#: (sources × vertices, 1 GiB); beyond it, e.g. identity ground truth on a 52k-vertex mesh
#: (52k × 52k rows would be 11 GB), it streams: one factorisation, blocks of sources, only the
#: requested entries kept.
MAX_CACHED_ENTRIES = 2**28


class EvaluationError(TorchFmapsError):
    """Ground truth or maps that do not fit the shapes they are evaluated on."""


class GeodesicDistances(Protocol):
    """Anything that returns geodesic distances between given vertex pairs of a mesh."""

    def distances(self, mesh: TriangleMesh, sources: torch.Tensor, targets: torch.Tensor) -> torch.Tensor:
        """``(g,)`` float64 distances ``D[sources[i], targets[i]]`` for ``(g,)`` vertex indices."""
        ...


# --------------------------------------------------------------------- geodesics
def heat_geodesic_rows(mesh: TriangleMesh, sources: torch.Tensor, *, t_coef: float = 1.0,
                       block: int = DEFAULT_BLOCK, dtype: type = np.float64, progress: bool = False) -> np.ndarray:
    """Heat-method geodesic distances from each source vertex (no caching).

    Args:
        mesh: the surface (``n`` vertices).
        sources: ``(s,)`` vertex indices.
        t_coef: heat-method time step factor (potpourri3d's; 1 is the method's default).
        block: sources solved together (the result does not depend on it).
        dtype: of the result (the cache keeps ``float32``; computed in float64 either way).
        progress: show a tqdm bar (for 1000 sources or more).

    Returns:
        ``(s, n)`` distances.
    """
    sources = torch.as_tensor(sources).long().cpu().numpy()
    out = np.empty((sources.size, mesh.n_verts), dtype=dtype)
    for part, rows in _solved_blocks(mesh, sources, t_coef, block, progress):
        out[part] = rows
    return out


def _solved_blocks(mesh: TriangleMesh, sources: np.ndarray, t_coef: float, block: int, progress: bool):
    """``(slice into sources, (b, n) float64 rows)`` blocks, with a progress bar over the sources."""
    from tqdm.auto import tqdm

    solver = heat_solver(mesh.verts.cpu().numpy(), mesh.faces.cpu().numpy(), t_coef=t_coef, name=mesh.name)
    # shown for 1000 sources or more, on a terminal only (disable=None): in a log, a bar for the
    # two seconds of a 5k-vertex shape is noise
    with tqdm(total=sources.size, desc=f"geodesics {mesh.name}", unit="source",
              disable=True if not progress or sources.size < 1000 else None) as bar:
        for part, rows in solver.rows(sources, block=block):
            yield part, rows
            bar.update(part.stop - part.start)


def streamed_distances(mesh: TriangleMesh, sources: np.ndarray, targets: np.ndarray, *, t_coef: float = 1.0,
                       block: int = DEFAULT_BLOCK, progress: bool = True) -> np.ndarray:
    """``(g,)`` float64 ``D[sources[i], targets[i]]`` in ``O(n · block)`` memory.

    Each distinct source is solved once, ``block`` at a time; no row is kept beyond its block, so
    the memory does not grow with the number of sources.
    """
    out = np.empty(sources.size, dtype=np.float64)
    order = np.argsort(sources, kind="stable")
    unique, starts = np.unique(sources[order], return_index=True)
    groups = np.split(order, starts[1:])
    for part, rows in _solved_blocks(mesh, unique, t_coef, block, progress):
        for row, wanted in zip(rows, groups[part]):
            out[wanted] = row[targets[wanted]]
    return out


def mesh_hash(mesh: TriangleMesh) -> str:
    """Content hash of a mesh's vertices and faces (the geodesic cache key)."""
    return content_key("geodesic", GEODESIC_CACHE_VERSION, mesh.verts.cpu().numpy(), mesh.faces.cpu().numpy())


@dataclass
class _ShapeRows:
    """Geodesic rows known for one shape: ``sources (s,)`` sorted, ``dist (s, n)`` float32."""

    sources: np.ndarray
    dist: np.ndarray

    def missing(self, wanted: np.ndarray) -> np.ndarray:
        return np.setdiff1d(wanted, self.sources, assume_unique=False)

    def merged(self, sources: np.ndarray, dist: np.ndarray) -> "_ShapeRows":
        all_sources = np.concatenate([self.sources, sources])
        order = np.argsort(all_sources, kind="stable")
        return _ShapeRows(all_sources[order], np.concatenate([self.dist, dist])[order])

    def lookup(self, wanted: np.ndarray) -> np.ndarray:
        return self.dist[np.searchsorted(self.sources, wanted)]


class GeodesicCache:
    """Heat-method geodesic rows per shape, computed on demand and cached.

    Rows are stored as float32 (relative precision 1e-7, far below the heat method's error).

    Args:
        cache_dir: folder for on-disk entries (``geodesic-<mesh hash>.npz``, written atomically,
            extended when new sources are requested); ``None`` keeps them in memory only.
        max_shapes_in_memory: shapes kept in memory (least recently used dropped first); a 5k-vertex
            shape with 5k rows takes 100 MB.
        t_coef: heat-method time factor, see :func:`heat_geodesic_rows`.
    """

    def __init__(self, cache_dir: str | os.PathLike | None = None, *, max_shapes_in_memory: int = 4,
                 t_coef: float = 1.0) -> None:
        self.cache_dir = None if cache_dir is None else Path(cache_dir)
        self.max_shapes_in_memory = max_shapes_in_memory
        self.t_coef = t_coef
        self._memory: OrderedDict[str, _ShapeRows] = OrderedDict()

    def _path(self, key: str) -> Path | None:
        suffix = "" if self.t_coef == 1.0 else f"-t{self.t_coef:g}"
        return None if self.cache_dir is None else self.cache_dir / f"geodesic-{key}{suffix}.npz"

    def _load_disk(self, key: str, n: int) -> _ShapeRows | None:
        def check(z) -> None:
            require(z["dist"].shape == (z["sources"].size, n) and bool(np.all(np.isfinite(z["dist"]))),
                    "arrays do not match the mesh")
            require(z["sources"].size == 0 or (z["sources"].min() >= 0 and z["sources"].max() < n),
                    "sources outside the mesh")

        z = read_entry(self._path(key), key, check, "geodesic")
        return None if z is None else _ShapeRows(z["sources"], z["dist"])

    def _save_disk(self, key: str, entry: _ShapeRows) -> None:
        write_entry(self._path(key), key, {"sources": entry.sources, "dist": entry.dist})

    def _remember(self, key: str, entry: _ShapeRows) -> None:
        self._memory[key] = entry
        self._memory.move_to_end(key)
        while len(self._memory) > self.max_shapes_in_memory:
            self._memory.popitem(last=False)

    def _entry(self, mesh: TriangleMesh, sources: np.ndarray, *, progress: bool = True) -> _ShapeRows:
        """The cached rows of ``mesh``, extended (and saved) to cover ``sources``."""
        if sources.size and (sources.min() < 0 or sources.max() >= mesh.n_verts):
            raise EvaluationError(f"{mesh.name}: geodesic sources span [{sources.min()}, {sources.max()}] "
                                  f"but the mesh has {mesh.n_verts} vertices.")
        key = mesh_hash(mesh)
        entry = self._memory.get(key) or self._load_disk(key, mesh.n_verts)
        if entry is None:
            entry = _ShapeRows(np.zeros(0, dtype=np.int64), np.zeros((0, mesh.n_verts), dtype=np.float32))
        missing = entry.missing(unique_values(sources))
        if missing.size:
            dist = heat_geodesic_rows(mesh, torch.from_numpy(missing), t_coef=self.t_coef, dtype=np.float32,
                                      progress=progress)
            entry = entry.merged(missing, dist)
            self._save_disk(key, entry)
        self._remember(key, entry)
        return entry

    def rows(self, mesh: TriangleMesh, sources: torch.Tensor) -> torch.Tensor:
        """Geodesic distances from each source vertex to every vertex of ``mesh``.

        Args:
            mesh: the surface (``n`` vertices).
            sources: ``(s,)`` vertex indices (repeats allowed; each is computed once).

        Returns:
            ``(s, n)`` float64 distances, row ``r`` from ``sources[r]``.
        """
        wanted = torch.as_tensor(sources).long().cpu().numpy()
        return torch.from_numpy(self._entry(mesh, wanted).lookup(wanted).astype(np.float64))

    def distances(self, mesh: TriangleMesh, sources: torch.Tensor, targets: torch.Tensor) -> torch.Tensor:
        """``(g,)`` float64 distances ``D[sources[i], targets[i]]``; only the source rows are computed."""
        src = torch.as_tensor(sources).long().cpu().numpy()
        dst = torch.as_tensor(targets).long().cpu().numpy()
        if src.shape != dst.shape:
            raise EvaluationError(f"distances: sources {src.shape} and targets {dst.shape} must match.")
        if unique_values(src).size * mesh.n_verts > MAX_CACHED_ENTRIES:
            if src.size and (src.min() < 0 or src.max() >= mesh.n_verts):
                raise EvaluationError(f"{mesh.name}: geodesic sources span [{src.min()}, {src.max()}] "
                                      f"but the mesh has {mesh.n_verts} vertices.")
            return torch.from_numpy(streamed_distances(mesh, src, dst, t_coef=self.t_coef))
        entry = self._entry(mesh, src)
        return torch.from_numpy(entry.dist[np.searchsorted(entry.sources, src), dst].astype(np.float64))


    def precompute(self, jobs: Iterable[tuple[TriangleMesh, torch.Tensor]], *, workers: int = 1,
                   progress: bool = False) -> None:
        """Fill the disk cache for many shapes, in parallel worker processes.

        Each job is ``(mesh, sources (s,))``; shapes whose entry already covers the sources are
        skipped. Workers write their own entries (atomically), so nothing large crosses processes.

        Args:
            jobs: shapes and the source vertices needed on each (e.g. the ground truth and
                mirrored ground truth of a dataset's shapes).
            workers: processes (``1`` computes in this process).
            progress: show a tqdm progress bar.

        Raises:
            EvaluationError: the cache has no ``cache_dir`` (results would be lost).
        """
        from tqdm.auto import tqdm

        if self.cache_dir is None:
            raise EvaluationError("GeodesicCache.precompute needs a cache_dir to write to; create the "
                                  "cache with GeodesicCache(cache_dir=...).")
        args = [(str(self.cache_dir), self.t_coef, mesh, torch.as_tensor(src).long().cpu().numpy())
                for mesh, src in jobs]
        bar = tqdm(total=len(args), desc="geodesics", disable=not progress)
        if workers <= 1:
            for job in args:
                _fill_cache_entry(*job)
                bar.update()
        else:
            import multiprocessing as mp
            from concurrent.futures import ProcessPoolExecutor

            with ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn")) as pool:
                for _ in pool.map(_fill_cache_entry, *zip(*args)):
                    bar.update()
        bar.close()


def _fill_cache_entry(cache_dir: str, t_coef: float, mesh: TriangleMesh, sources: np.ndarray) -> None:
    """Worker of :meth:`GeodesicCache.precompute`: make the disk entry of one shape cover ``sources``."""
    GeodesicCache(cache_dir, max_shapes_in_memory=0, t_coef=t_coef)._entry(mesh, sources, progress=False)


_DEFAULT_CACHES: dict[str | None, GeodesicCache] = {}


def default_geodesic_cache(cache_dir: str | os.PathLike | None = None) -> GeodesicCache:
    """The process-wide :class:`GeodesicCache` used when none is passed.

    In memory, and on disk under ``<cache_dir>/geodesics`` (default ``$TORCH_FMAPS_CACHE``, the
    same opt-in as the spectral cache), so repeated evaluations do not recompute geodesics.
    """
    root = cache_root(cache_dir)
    key = None if root is None else str(root / "geodesics")
    if key not in _DEFAULT_CACHES:
        _DEFAULT_CACHES[key] = GeodesicCache(key)
    return _DEFAULT_CACHES[key]


# --------------------------------------------------------------------- errors
def _check_inputs(p2p_yx: torch.Tensor, mesh_x: TriangleMesh, gt_x: torch.Tensor, gt_y: torch.Tensor,
                  sym_gt_x: torch.Tensor | None) -> None:
    if p2p_yx.ndim != 1 or p2p_yx.dtype.is_floating_point:
        raise EvaluationError(f"p2p_yx must be a 1-D integer tensor, got {p2p_yx.dtype} {tuple(p2p_yx.shape)}.")
    if gt_x.shape != gt_y.shape or gt_x.ndim != 1:
        raise EvaluationError(f"gt_x {tuple(gt_x.shape)} and gt_y {tuple(gt_y.shape)} must be 1-D with one "
                              "row per ground-truth point; pair only shapes that share a ground truth.")
    if sym_gt_x is not None and sym_gt_x.shape != gt_x.shape:
        raise EvaluationError(f"sym_gt_x {tuple(sym_gt_x.shape)} must have the shape of gt_x {tuple(gt_x.shape)}.")
    if gt_x.numel() == 0:
        raise EvaluationError("no ground-truth points to evaluate (empty gt_x / gt_y).")
    if int(gt_y.max()) >= p2p_yx.numel() or int(gt_y.min()) < 0:
        raise EvaluationError(f"gt_y indexes vertices up to {int(gt_y.max())} but p2p_yx has {p2p_yx.numel()} "
                              "entries; p2p_yx must give a vertex of x for every vertex of y (not p2p_xy?).")
    if int(p2p_yx.max()) >= mesh_x.n_verts or int(p2p_yx.min()) < 0:
        raise EvaluationError(f"p2p_yx holds vertex {int(p2p_yx.max())} but {mesh_x.name} has "
                              f"{mesh_x.n_verts} vertices; mesh_x must be the source x of the map.")


def _normalised_distances(p2p_yx: torch.Tensor, mesh_x: TriangleMesh, gt_y: torch.Tensor,
                          truths_x: list[torch.Tensor], geodesics: GeodesicDistances | None) -> list[torch.Tensor]:
    """``D_x[truth, p2p_yx[gt_y]] / sqrt(area_x)`` for each ``(g,)`` truth, in one geodesic query."""
    geodesics = default_geodesic_cache() if geodesics is None else geodesics
    matched = p2p_yx.long()[gt_y.long()]  # (g,) the vertex of x the map gives for each gt point
    dist = geodesics.distances(mesh_x, torch.cat(truths_x).long(), matched.repeat(len(truths_x)))
    return list((dist / mesh_x.area ** 0.5).split(matched.numel()))


def _as_cpu(*tensors: torch.Tensor | None) -> list[torch.Tensor | None]:
    return [None if t is None else torch.as_tensor(t).cpu() for t in tensors]


def geodesic_errors(
    p2p_yx: torch.Tensor,
    mesh_x: TriangleMesh,
    gt_x: torch.Tensor,
    gt_y: torch.Tensor,
    *,
    sym_gt_x: torch.Tensor | None = None,
    geodesics: GeodesicDistances | None = None,
) -> torch.Tensor:
    """Per-point geodesic errors of a map, as fractions of ``sqrt(area_x)`` (not ×100).

    Args:
        p2p_yx: ``(n_y,)`` integer map, vertex of x for each vertex of y.
        mesh_x: the source x (geodesics and area are measured on it).
        gt_x, gt_y: ``(g,)`` 0-based ground truth; row i is the same point on x and y.
        sym_gt_x: ``(g,)`` mirrored ground truth of x; when given, each error is the minimum of the
            strict and the mirrored one (symmetric-allowed error).
        geodesics: distance provider (default :func:`default_geodesic_cache`).

    Returns:
        ``(g,)`` float64 errors ``D_x[gt_x, p2p_yx[gt_y]] / sqrt(area_x)``.
    """
    result = evaluate_map(p2p_yx, mesh_x, gt_x, gt_y, sym_gt_x=sym_gt_x, geodesics=geodesics)
    return result.strict if result.symmetric is None else result.symmetric


@dataclass(frozen=True)
class MapErrors:
    """Errors of one map against ground truth, per point, in fractions of ``sqrt(area_x)``.

    Attributes:
        strict: ``(g,)`` strict errors.
        symmetric: ``(g,)`` symmetric-allowed errors (``<= strict``), or ``None`` without ``.sym.vts``.
    """

    strict: torch.Tensor
    symmetric: torch.Tensor | None = None

    @property
    def strict_x100(self) -> float:
        """Mean strict error ×100, the number reported in tables."""
        return 100.0 * float(self.strict.mean())

    @property
    def symmetric_x100(self) -> float | None:
        """Mean symmetric-allowed error ×100 (``None`` without mirrored ground truth)."""
        return None if self.symmetric is None else 100.0 * float(self.symmetric.mean())


def evaluate_map(
    p2p_yx: torch.Tensor,
    mesh_x: TriangleMesh,
    gt_x: torch.Tensor,
    gt_y: torch.Tensor,
    *,
    sym_gt_x: torch.Tensor | None = None,
    geodesics: GeodesicDistances | None = None,
) -> MapErrors:
    """Strict and (when ``sym_gt_x`` is given) symmetric-allowed errors of a map.

    Arguments as in :func:`geodesic_errors`; one geodesic query serves both errors.
    """
    p2p_yx, gt_x, gt_y, sym_gt_x = _as_cpu(p2p_yx, gt_x, gt_y, sym_gt_x)
    _check_inputs(p2p_yx, mesh_x, gt_x, gt_y, sym_gt_x)
    truths = [gt_x] if sym_gt_x is None else [gt_x, sym_gt_x]
    errors = _normalised_distances(p2p_yx, mesh_x, gt_y, truths, geodesics)
    if sym_gt_x is None:
        return MapErrors(errors[0])
    return MapErrors(errors[0], torch.minimum(errors[0], errors[1]))


# --------------------------------------------------------------------- PCK
def pck_thresholds(max_threshold: float = PCK_MAX_THRESHOLD, n: int = PCK_N_THRESHOLDS) -> torch.Tensor:
    """``(n,)`` evenly spaced thresholds in ``[0, max_threshold]`` (fractions of sqrt(area))."""
    return torch.linspace(0.0, max_threshold, n, dtype=torch.float64)


def pck_curve(errors: torch.Tensor, thresholds: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """Percentage of correct keypoints: fraction of errors ``<= r`` for each threshold ``r``.

    Args:
        errors: ``(g,)`` errors in fractions of sqrt(area) (e.g. :attr:`MapErrors.strict`), or
            ``(B, g)`` / any shape: all entries count (pool several pairs by concatenating).
        thresholds: ``(T,)`` increasing; default :func:`pck_thresholds`.

    Returns:
        ``(thresholds (T,), fractions (T,))``, fractions in ``[0, 1]``, non-decreasing.
    """
    thresholds = pck_thresholds() if thresholds is None else torch.as_tensor(thresholds, dtype=torch.float64)
    flat = torch.as_tensor(errors, dtype=torch.float64).flatten()
    if flat.numel() == 0:
        raise EvaluationError("pck_curve: no errors given.")
    sorted_err = flat.sort().values
    counts = torch.searchsorted(sorted_err, thresholds, right=True)
    return thresholds, counts.to(torch.float64) / flat.numel()


def pck_auc(thresholds: torch.Tensor, fractions: torch.Tensor) -> float:
    """Area under a PCK curve (trapezoid rule), normalised by the threshold range: in ``[0, 1]``."""
    thresholds = torch.as_tensor(thresholds, dtype=torch.float64)
    span = float(thresholds[-1] - thresholds[0])
    if thresholds.numel() < 2 or span <= 0:
        raise EvaluationError("pck_auc: need at least two increasing thresholds.")
    return float(torch.trapezoid(torch.as_tensor(fractions, dtype=torch.float64), thresholds)) / span


# --------------------------------------------------------------------- limb swaps
def side_swap_rate(p2p_yx: torch.Tensor, side_x: torch.Tensor, side_y: torch.Tensor) -> float:
    """Fraction of the lateral vertices of y that a map sends to the opposite side of x.

    Args:
        p2p_yx: ``(n_y,)`` integer map, vertex of x for each vertex of y.
        side_x, side_y: ``(n_x,)``, ``(n_y,)`` side labels: ``+1`` / ``-1`` on the two sides of a
            left-right symmetric body (arms, legs, ...), ``0`` on the midline parts.

    Returns:
        ``#{j : side_y[j] ≠ 0 and side_x[p2p_yx[j]] = −side_y[j]} / #{j : side_y[j] ≠ 0}``, in
        ``[0, 1]``: 0 for a map that keeps every limb on its side, 1 for a mirror image (midline
        targets count as not swapped).

    Raises:
        EvaluationError: wrong sizes, or no lateral vertex on y.
    """
    p2p_yx, side_x, side_y = (torch.as_tensor(t).cpu() for t in (p2p_yx, side_x, side_y))
    if p2p_yx.shape != side_y.shape or side_x.ndim != 1:
        raise EvaluationError(f"side_swap_rate: p2p_yx {tuple(p2p_yx.shape)} and side_y {tuple(side_y.shape)} "
                              "need one entry per vertex of y, side_x one per vertex of x.")
    lateral = side_y != 0
    if not bool(lateral.any()):
        raise EvaluationError("side_swap_rate: no vertex of y has a side label (+1 or -1); nothing to count.")
    swapped = side_x[p2p_yx.long()] == -side_y
    return float((swapped & lateral).sum()) / float(lateral.sum())


# --------------------------------------------------------------------- orientation
def orientation_agreement(p2p_yx: torch.Tensor, mesh_x: TriangleMesh, mesh_y: TriangleMesh) -> float:
    """Area fraction of ``y``'s triangles that the point map carries to consistently oriented ones.

    Face ``(i, j, l)`` of ``y`` goes to the triangle ``(p(i), p(j), p(l))`` of ``x``'s vertices;
    it agrees when that triangle's normal points the same way as ``x``'s area-weighted vertex
    normals there. An orientation-preserving map (the true map between consistently oriented
    meshes) scores near 1; its mirror image (a left-right flip of a symmetric shape) near 0.
    Faces whose three images are not distinct are skipped. Needs no ground truth.

    Args:
        p2p_yx: ``(n_y,)`` index of the vertex of ``x`` matched to each vertex of ``y``.
        mesh_x, mesh_y: the two shapes.

    Returns:
        a fraction in ``[0, 1]`` (0.5 when no face keeps distinct images).
    """
    p2p = check_p2p(p2p_yx, mesh_x.n_verts, mesh_y.n_verts).cpu().numpy()
    vx = mesh_x.verts.cpu().numpy()
    img = p2p[mesh_y.faces.cpu().numpy()]  # (m_y, 3) image triangles in x
    distinct = (img[:, 0] != img[:, 1]) & (img[:, 1] != img[:, 2]) & (img[:, 0] != img[:, 2])
    vert_n = vertex_normals(vx, mesh_x.faces.cpu().numpy())
    agree = np.einsum("fc,fc->f", face_cross(vx, img), vert_n[img].sum(1)) > 0
    w = mesh_y.face_areas().cpu().numpy() * distinct
    total = float(w.sum())
    return 0.5 if total == 0 else float((w * agree).sum()) / total
