"""Turn a mesh as given into the mesh the spectral solve sees, and say how to lift a map back.

Real meshes come with small extra components, a few non-manifold edges, duplicate or unused
vertices and zero-area faces. A functional map needs one connected surface with a well-defined
Laplacian, so :func:`prepare_mesh` repairs the mesh in this order, each step with a note that
gives the counts:

1. duplicate vertices (the same position) are merged into the first of them, and so are the two
   ends of an edge shorter than :data:`SHORT_EDGE_REL` times the median edge (quadric decimation
   of flat facets leaves such pairs: needle triangles whose cotangent weights reach 1e13 times the
   median and leave the eigen-solve unconverged);
2. faces that repeat a vertex, or have (near) zero area, are dropped (they carry no area, and
   their cotangent weights are undefined);
3. non-manifold edges (shared by more than two faces): exact duplicate faces are dropped first,
   then, while an edge still has more than two faces, the faces that make it non-manifold with
   the fewest ties to the rest of the surface (most boundary edges: fins, flaps) go;
4. the largest connected component (by area; faces connect through shared edges, so pieces that
   touch at a single vertex are separate components) is kept;
5. handles whose shortest loop is at most ``HANDLE_CUT_MAX_LOOP · sqrt(area)`` (two parts grown
   together where they touched, as scans merge limbs) are cut along that loop, which leaves two
   holes (:mod:`torch_fmaps.handles`; joined parts took 12 TOSCA_r pairs from 2.33 to 5.29 strict
   ×100, 3.34 cut);
6. holes whose boundary is shorter than ``HOLE_FILL_MAX_PERIMETER · sqrt(area)`` are closed:
   a fan around a new vertex, faired and refined in turn to the size of their neighbours
   (:mod:`torch_fmaps.holes`; a 1 % hole in one TOSCA_r cat doubled the WKS error, 7.25 -> 15.2
   strict ×100; closed by a flat lid, 7.62);
7. the faces are wound consistently (a breadth-first pass over the face adjacency flips the
   faces that disagree with their neighbours) and outward (all faces reversed when the signed
   volume about the centroid is negative): the orientation term of the layer and the safeguard
   read the winding, and one inward-wound shape of TOSCA_r david0-david1 took the error from
   2.58 to 46.9 strict ×100 (WKS; 47.3 with the default);
8. vertices no kept face uses are dropped.

Every input vertex is then *lifted* to a prepared vertex: a kept vertex to itself, a merged
duplicate to its representative, a dropped vertex to the nearest prepared vertex (a KD-tree), so
a map computed on prepared meshes gives a value for every input vertex (:func:`input_map`).
Everything is ``O(n log n)`` (sorting and trees; no ``n × n`` array).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import torch

from .config import ComponentsPolicy, HandlesPolicy, HolesPolicy, NonmanifoldPolicy
from .errors import MeshError, MeshRepairWarning
from .geometry import consistently_wound, face_components, face_cross, face_edges, unique_edges, unique_values
from .handles import HANDLE_CUT_MAX_LOOP, cut_handles
from .holes import fill_holes
from .mesh import DEGENERATE_REL_AREA, TriangleMesh


#: Fewest vertices a prepared mesh may have (a tetrahedron); below it nothing can be matched.
MIN_VERTS = 4
#: Holes with a boundary up to this times sqrt(surface area) are filled. The openings of the
#: TOSCA_fullres meshes measure 0.04-0.08, the 1 % holes of ``synthetic.damage`` 0.2-0.6; a
#: longer boundary (up to a disc of ~8 % of the area) is a partial shape rather than a hole.
HOLE_FILL_MAX_PERIMETER = 1.0
#: Edges shorter than this times the median edge length are collapsed (their ends merged). The
#: shortest edge of the 124 benchmark meshes (TOSCA_r, TOSCA_r_nonisometric, TOSCA_fullres) is
#: 2.2e-3 of its mesh's median, of the 48 held-out synthetic humans 6.9e-4; the needles that
#: quadric decimation leaves on flat facets are 0-1.3e-4 (mostly exactly 0).
SHORT_EDGE_REL = 1e-4


@dataclass(frozen=True)
class PreparedMesh:
    """A mesh ready for the spectral solve and the way back to the input vertices.

    Attributes:
        mesh: one connected, edge-manifold component (unless ``nonmanifold="keep"``), without
            duplicate or unreferenced vertices, degenerate faces or small holes: the input's kept
            vertices (in input order, positions unchanged), then the vertices that filled holes
            added (:mod:`torch_fmaps.holes`).
        kept: ``(n',)`` int64, the input vertex of each prepared vertex: itself for a kept one
            (increasing), the nearest kept input vertex for one a filled hole added.
        lift: ``(n,)`` int64, the prepared vertex standing in for each input vertex.
        notes: one human-readable line per repair done (empty: nothing changed).
    """

    mesh: TriangleMesh
    kept: torch.Tensor
    lift: torch.Tensor
    notes: tuple[str, ...] = ()

    @property
    def identity(self) -> bool:
        """``True`` when nothing was changed (``mesh`` is the input mesh itself)."""
        return not self.notes

    def lifted(self, vertices: torch.Tensor) -> torch.Tensor:
        """The prepared vertex standing in for each input vertex index in ``vertices`` (any shape).

        Raises:
            MeshError: an index outside ``[0, n)``.
        """
        vertices = torch.as_tensor(vertices, dtype=torch.int64)
        n = self.lift.numel()
        if vertices.numel() and (int(vertices.min()) < 0 or int(vertices.max()) >= n):
            raise MeshError(f"{self.mesh.name}: vertex indices span [{int(vertices.min())}, "
                            f"{int(vertices.max())}] but the mesh has {n} vertices; use 0-based indices "
                            "of this mesh.")
        return self.lift.to(vertices.device)[vertices]

    def summary(self) -> str:
        """One line: the mesh name and every note, e.g. for a warning."""
        return f"{self.mesh.name}: " + "; ".join(self.notes)


def _fail(name: str, problem: str, fix: str) -> MeshError:
    return MeshError(f"{name}: {problem}; {fix}.")


def _merge_duplicate_verts(verts: np.ndarray) -> tuple[np.ndarray, int]:
    """``(n,)`` representative (the lowest index of the same position) of each vertex, and how many merged."""
    order = np.lexsort(verts.T[::-1])  # stable: equal positions stay in index order
    ordered = verts[order]
    starts = np.concatenate([[True], np.any(ordered[1:] != ordered[:-1], axis=1)])
    rep = np.empty(verts.shape[0], dtype=np.int64)
    rep[order] = order[np.flatnonzero(starts)][np.cumsum(starts) - 1]
    return rep, int(verts.shape[0] - starts.sum())


def _merge_short_edges(verts: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, int]:
    """``(n,)`` representative (the lowest index of its cluster) of each vertex, where clusters are
    joined by edges of ``faces`` shorter than :data:`SHORT_EDGE_REL` times the median edge; and how
    many vertices merged. Only edge-connected vertices merge (two sheets that nearly touch stay apart)."""
    n = verts.shape[0]
    edges, _ = unique_edges(faces)
    edges = edges[edges[:, 0] != edges[:, 1]]  # a face repeating a vertex has no such edge
    length = np.linalg.norm(verts[edges[:, 0]] - verts[edges[:, 1]], axis=1)
    short = edges[length < SHORT_EDGE_REL * np.median(length)] if length.size else edges[:0]
    if short.shape[0] == 0:
        return np.arange(n), 0
    graph = sp.coo_matrix((np.ones(short.shape[0]), (short[:, 0], short[:, 1])), shape=(n, n))
    _, label = sp.csgraph.connected_components(graph, directed=False)
    first = np.full(int(label.max()) + 1, n)
    np.minimum.at(first, label, np.arange(n))
    rep = first[label]
    return rep, int((rep != np.arange(n)).sum())


def _degenerate_faces(verts: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """``(m,)`` bool: faces that repeat a vertex or whose area is (near) zero."""
    repeated = (faces[:, 0] == faces[:, 1]) | (faces[:, 1] == faces[:, 2]) | (faces[:, 2] == faces[:, 0])
    dbl_area = np.linalg.norm(face_cross(verts, faces), axis=1)
    mean = dbl_area[~repeated].mean() if (~repeated).any() else 0.0
    return repeated | (dbl_area <= DEGENERATE_REL_AREA * max(mean, 1e-300))


def _duplicate_faces(faces: np.ndarray) -> np.ndarray:
    """``(m,)`` bool: faces with the vertex set of an earlier face (any order or orientation)."""
    _, first = np.unique(np.sort(faces, axis=1), axis=0, return_index=True)
    dup = np.ones(faces.shape[0], dtype=bool)
    dup[first] = False
    return dup


def _nonmanifold_faces(faces: np.ndarray) -> np.ndarray:
    """``(m,)`` bool: the fewest faces found whose removal leaves every edge with at most two faces.

    Per non-manifold edge with ``c > 2`` faces, the faces are ranked by how loosely they hang on
    the surface: most non-manifold sides first (one face can fix several edges), then most
    boundary sides (a fin or flap), then the latest face; the first ``c - 2`` are dropped.
    Repeated until no edge has more than two faces (dropping faces never adds a non-manifold edge).
    """
    drop = np.zeros(faces.shape[0], dtype=bool)
    while True:
        alive = np.flatnonzero(~drop)
        _, edge_id, counts = face_edges(faces[alive])
        bad_edges = np.flatnonzero(counts > 2)
        if bad_edges.size == 0:
            return drop
        side_counts = counts[edge_id]  # (m', 3)
        score = np.stack([(side_counts > 2).sum(1), (side_counts == 1).sum(1), alive], axis=1)
        on_bad = np.isin(edge_id, bad_edges)
        rows, sides = np.nonzero(on_bad)
        # one pass over (edge, face) incidences of bad edges, sorted by edge then by rank
        order = np.lexsort((-score[rows, 2], -score[rows, 1], -score[rows, 0], edge_id[rows, sides]))
        edges_sorted = edge_id[rows, sides][order]
        start = np.searchsorted(edges_sorted, edges_sorted, side="left")
        rank = np.arange(edges_sorted.size) - start
        excess = counts[edges_sorted] - 2
        drop[alive[rows[order][rank < excess]]] = True


def _wind_consistently(faces: np.ndarray, n: int) -> tuple[np.ndarray, int]:
    """Faces flipped so that every two faces sharing an edge traverse it in opposite directions.

    The orientation double cover: node ``2f`` is face ``f`` as given, ``2f + 1`` face ``f``
    flipped; two faces sharing an edge link the nodes that agree on it. Each orientable patch of
    faces gives two components of this graph (its two windings); every face takes the winding of
    the component with the smaller label.

    Args:
        faces: ``(m, 3)`` faces of an edge-manifold mesh, ``n`` vertices.

    Returns:
        ``(faces, n_flipped)``; the faces themselves when the winding is already consistent.
    """
    if consistently_wound(faces, n):
        return faces, 0
    directed = faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
    undirected = np.sort(directed, axis=1)
    key = undirected[:, 0] * n + undirected[:, 1]
    order = np.argsort(key, kind="stable")
    shared = key[order[1:]] == key[order[:-1]]
    a, b = order[:-1][shared] // 3, order[1:][shared] // 3
    # the two faces traverse their shared edge the same way: one of them must flip
    same = (directed[order[:-1][shared], 0] == directed[order[1:][shared], 0]).astype(np.int64)
    m = faces.shape[0]
    rows = np.concatenate([2 * a, 2 * a + 1])
    cols = np.concatenate([2 * b + same, 2 * b + 1 - same])
    graph = sp.coo_matrix((np.ones(rows.size), (rows, cols)), shape=(2 * m, 2 * m))
    _, label = sp.csgraph.connected_components(graph, directed=False)
    flipped = label[0::2] > label[1::2]
    faces = faces.copy()
    faces[flipped] = faces[flipped][:, [0, 2, 1]]
    return faces, int(flipped.sum())


def _signed_volume(verts: np.ndarray, faces: np.ndarray) -> float:
    """Signed volume enclosed by the faces, about the vertices' centroid (positive: outward)."""
    v = verts - verts[unique_values(faces)].mean(axis=0)
    return float(np.einsum("ij,ij->i", v[faces[:, 0]], np.cross(v[faces[:, 1]], v[faces[:, 2]])).sum()) / 6.0


def _first(sizes, shown: int = 4) -> str:
    """``"a + b + c + d + ..."``: the first ``shown`` of ``sizes`` (so that a scan's hundreds of
    holes, or specks, stay one short warning line)."""
    sizes = [int(s) for s in sizes]
    return " + ".join(map(str, sizes[:shown])) + (" + ..." if len(sizes) > shown else "")


def _plural(count: int, word: str, plural: str | None = None) -> str:
    return f"{count} {word if count == 1 else plural or word + 's'}"


def prepare_mesh(
    mesh: TriangleMesh,
    *,
    components: ComponentsPolicy = "largest",
    nonmanifold: NonmanifoldPolicy = "repair",
    holes: HolesPolicy = "fill",
    handles: HandlesPolicy = "cut",
) -> PreparedMesh:
    """Repair a mesh for the spectral solve (see the module docstring for the steps).

    Args:
        mesh: the mesh as given, ``n`` vertices.
        components: ``"largest"`` keeps the largest connected component (by area) and lifts the
            vertices of the others to their nearest kept vertex; ``"error"`` refuses several.
        nonmanifold: ``"repair"`` drops duplicate faces, then the fewest faces that leave every
            edge with at most two faces; ``"keep"`` keeps such edges (for ``laplacian="robust"``);
            ``"error"`` refuses them.
        holes: ``"fill"`` closes holes whose boundary is shorter than
            :data:`HOLE_FILL_MAX_PERIMETER` ``· sqrt(area)`` (:mod:`torch_fmaps.holes`: refined, faired lids);
            ``"keep"`` leaves them.
        handles: ``"cut"`` cuts, shortest first, every handle whose shortest loop is at most
            :data:`~torch_fmaps.handles.HANDLE_CUT_MAX_LOOP` ``· sqrt(area)`` (the cut vertices
            are copied; the two holes are then filled unless ``holes="keep"``); ``"keep"`` keeps
            them. Nothing is cut with ``nonmanifold="keep"``.

    Returns:
        :class:`PreparedMesh`; when nothing needs changing its ``mesh`` is ``mesh`` itself.

    Raises:
        MeshError: what cannot be matched (no faces, NaN/inf coordinates, bad face indices, fewer
            than :data:`MIN_VERTS` vertices left), or what a policy ``"error"`` refuses, naming
            the fix.
    """
    if components not in ("largest", "error"):
        raise MeshError(f"components must be 'largest' or 'error', got {components!r}.")
    if nonmanifold not in ("repair", "error", "keep"):
        raise MeshError(f"nonmanifold must be 'repair', 'error' or 'keep', got {nonmanifold!r}.")
    if holes not in ("fill", "keep"):
        raise MeshError(f"holes must be 'fill' or 'keep', got {holes!r}.")
    if handles not in ("cut", "keep"):
        raise MeshError(f"handles must be 'cut' or 'keep', got {handles!r}.")
    mesh.check_matchable()
    name = mesh.name
    verts = mesh.verts.numpy()
    faces = mesh.faces.numpy()
    n = verts.shape[0]
    notes: list[str] = []

    rep, n_merged = _merge_duplicate_verts(verts)
    n_unused = n - int(unique_values(faces).size)
    if n_unused:
        notes.append(_plural(n_unused, "unreferenced vertex", "unreferenced vertices"))
    if n_merged:
        faces = rep[faces]
        notes.append(f"merged {_plural(n_merged, 'duplicate vertex', 'duplicate vertices')} (same position)")
    short_rep, n_short = _merge_short_edges(verts, faces)
    if n_short:
        rep, faces = short_rep[rep], short_rep[faces]
        notes.append(f"merged {_plural(n_short, 'vertex', 'vertices')} into a neighbour closer than "
                     f"{SHORT_EDGE_REL:g} of the median edge (needle triangles)")

    degenerate = _degenerate_faces(verts, faces)
    if degenerate.any():
        faces = faces[~degenerate]
        notes.append(f"dropped {_plural(int(degenerate.sum()), 'zero-area face')}")
    if faces.shape[0] == 0:
        raise _fail(name, "every face has zero area", "re-export the mesh with its faces")

    _, _, counts = face_edges(faces)
    n_bad = int((counts > 2).sum())
    if n_bad and nonmanifold == "error":
        raise _fail(name, f"{_plural(n_bad, 'non-manifold edge')} (shared by more than two faces)",
                    "pass nonmanifold='repair' to drop the fewest faces that cause them, or "
                    "nonmanifold='keep' with laplacian='robust'")
    if n_bad and nonmanifold == "repair":
        dup = _duplicate_faces(faces)
        rest = _nonmanifold_faces(faces[~dup])
        drop = dup.copy()
        drop[np.flatnonzero(~dup)[rest]] = True
        faces = faces[~drop]
        what = [f"{int(dup.sum())} duplicate"] if dup.any() else []
        what += [f"{int(rest.sum())}{' other' if dup.any() else ''}"] if rest.any() else []
        notes.append(f"{_plural(n_bad, 'non-manifold edge')}: dropped {' + '.join(what)} "
                     f"face{'' if drop.sum() == 1 else 's'}")

    face_label = face_components(faces)
    n_comp = int(unique_values(face_label).size)
    if n_comp > 1:
        area = np.bincount(face_label, weights=np.linalg.norm(face_cross(verts, faces), axis=1))
        corners = np.unique(np.stack([np.repeat(face_label, 3), faces.ravel()], axis=1), axis=0)
        sizes = np.bincount(corners[:, 0])  # vertices per component (a pinch vertex in each)
        order = np.argsort(-area[unique_values(face_label)], kind="stable")
        comp_ids = unique_values(face_label)[order]
        if components == "error":
            raise _fail(name, f"{n_comp} connected components (vertex counts "
                        f"{sizes[comp_ids][:5].tolist()}{'...' if n_comp > 5 else ''})",
                        "a functional map needs one connected surface; pass components='largest' to "
                        "match the largest and lift the others through their nearest vertex")
        biggest = comp_ids[0]
        faces = faces[face_label == biggest]
        notes.append(f"{n_comp} components ({_first(sizes[comp_ids])} vertices): matched the largest")

    area = 0.5 * float(np.linalg.norm(face_cross(verts, faces), axis=1).sum())
    if handles == "cut" and nonmanifold != "keep":
        verts, faces, cut = cut_handles(verts, faces, HANDLE_CUT_MAX_LOOP * area**0.5)
        if cut:
            notes.append(f"cut {_plural(len(cut), 'handle')} along {'its loop' if len(cut) == 1 else 'their loops'} "
                         f"({', '.join(f'{c / area**0.5:.2f}' for c in cut)} sqrt(area) long: parts grown together)")
    if holes == "fill":
        n_before = verts.shape[0]
        verts, faces, filled = fill_holes(verts, faces, HOLE_FILL_MAX_PERIMETER * area**0.5)
        if filled:
            added = verts.shape[0] - n_before
            notes.append(f"filled {_plural(len(filled), 'hole')} ({_first(sorted(filled, reverse=True))} boundary vertices"
                         + (f"; {_plural(added, 'vertex', 'vertices')} added)" if added else ")"))

    if nonmanifold != "keep":
        faces, n_flipped = _wind_consistently(faces, verts.shape[0])
        if n_flipped:
            notes.append(f"made the winding consistent ({_plural(n_flipped, 'face')} flipped)")
    if _signed_volume(verts, faces) < 0:
        faces = faces[:, [0, 2, 1]]
        notes.append("faces were wound inward: reversed them")

    used = np.zeros(verts.shape[0], dtype=bool)  # the input's vertices, then the lids' new ones
    used[faces.ravel()] = True
    kept = np.flatnonzero(used)
    if kept.size < MIN_VERTS:
        raise _fail(name, f"only {kept.size} usable vertices are left after repair", "re-export the mesh")
    if not notes and kept.size == n:
        ident = torch.arange(n)
        return PreparedMesh(mesh, ident, ident.clone(), ())

    from scipy.spatial import cKDTree

    index = -np.ones(verts.shape[0], dtype=np.int64)
    index[kept] = np.arange(kept.size)
    lift = index[rep]  # kept vertices and merged duplicates of kept ones
    lost = np.flatnonzero(lift < 0)
    if lost.size:  # the nearest prepared vertex, a lid's new one included
        lift[lost] = cKDTree(verts[kept]).query(verts[lost])[1]
        notes.append(f"{_plural(int(lost.size), 'vertex', 'vertices')} lifted by nearest vertex")
    source = kept.copy()  # the input vertex standing in for each prepared one
    added = kept >= n
    if added.any():  # a lid's new vertex: the nearest kept input vertex
        own = kept[~added]
        source[added] = own[cKDTree(verts[own]).query(verts[kept[added]])[1]]
    prepared = TriangleMesh(torch.from_numpy(verts[kept]), torch.from_numpy(index[faces]), name=name)
    return PreparedMesh(prepared, torch.from_numpy(source), torch.from_numpy(lift), tuple(notes))


def prepare_pair(mesh_x: TriangleMesh, mesh_y: TriangleMesh, *, components: ComponentsPolicy = "largest",
                 nonmanifold: NonmanifoldPolicy = "repair", holes: HolesPolicy = "fill",
                 handles: HandlesPolicy = "cut", threads: bool = False) -> tuple[PreparedMesh, PreparedMesh]:
    """:func:`prepare_mesh` of both shapes of a pair, with one :class:`MeshRepairWarning` per repaired
    mesh (its :meth:`PreparedMesh.summary`), x's first.

    ``threads``: the two side by side (:func:`~torch_fmaps.threads.both`; TOSCA_fullres david0 and
    david1, 52.6k vertices, 3 holes each: 1.65 -> 0.95 s on 2 cores).
    """
    from .threads import both

    prepared = both(lambda m: prepare_mesh(m, components=components, nonmanifold=nonmanifold, holes=holes,
                                           handles=handles),
                    mesh_x, mesh_y, threads=threads)
    for p in prepared:
        if not p.identity:
            warnings.warn(p.summary(), MeshRepairWarning, stacklevel=3)
    return prepared


def input_map(p2p_yx: torch.Tensor, prepared_x: PreparedMesh, prepared_y: PreparedMesh) -> torch.Tensor:
    """A map between prepared meshes as a map between the input meshes.

    Args:
        p2p_yx: ``(n'_y,)`` prepared vertex of x for each prepared vertex of y.

    Returns:
        ``(n_y,)`` input vertex of x for each input vertex of y:
        ``prepared_x.kept[p2p_yx[prepared_y.lift]]``.
    """
    device = p2p_yx.device
    return prepared_x.kept.to(device)[p2p_yx[prepared_y.lift.to(device)]]
