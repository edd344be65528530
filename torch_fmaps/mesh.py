"""Triangle meshes: loading without reordering, validation with clear errors, normalisation.

Vertex order is the ground truth of every correspondence benchmark (``.vts`` files index
vertices), so :meth:`TriangleMesh.load` never merges, drops or reorders vertices. Loading refuses
only what can never be matched (:meth:`TriangleMesh.check_matchable`); several components,
non-manifold edges, duplicate or isolated vertices are repaired for the spectral solve by
:func:`torch_fmaps.prepare.prepare_mesh`, and :meth:`TriangleMesh.validate` keeps the strict checks
for those who ask for them.
"""

from __future__ import annotations

import os
import re
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np
import scipy.sparse as sp
import torch

from ._io import atomic_write
from .errors import MeshError
from .geometry import unique_edges, unique_values
from .mesh_file import FORMATS_READ, MESH_FORMATS, mesh_file_format  # MESH_FORMATS: here as before

ComponentPolicy = Literal["error", "warn", "largest"]

#: Relative area below which a face counts as degenerate (times the mean face area).
DEGENERATE_REL_AREA = 1e-12

#: ``OFF`` header keywords whose files hold one vertex line and one face line per declared item
#: (texture coordinates, colours, normals or a homogeneous coordinate add columns, not lines);
#: ``nOFF`` (a dimension line first) and ``OFF BINARY`` are left to trimesh unchecked.
_OFF_KEYWORDS = re.compile(r"(ST)?C?N?4?OFF")


def _unreadable(path: Path, reason: str) -> MeshError:
    """The error for a file that is not a mesh in any format :meth:`TriangleMesh.load` reads."""
    return MeshError(f"{path}: could not be read as a mesh ({reason}); torch_fmaps reads triangle "
                     f"meshes in {FORMATS_READ}: check that the file is one, or re-export it.")


def _reader_reason(exc: Exception, fmt: str) -> str:
    """What a reader's exception says about the file, or that it is not valid ``fmt``.

    An ``ImportError`` (trimesh decodes non-UTF-8 text with an optional package) and messages that
    quote binary garbage say nothing about the file: they become "not a valid OBJ file".
    """
    text = str(exc)
    if isinstance(exc, ImportError) or not (0 < len(text) <= 120 and text.isascii() and text.isprintable()):
        return f"not a valid {fmt} file"
    return f"not a valid {fmt} file: {type(exc).__name__}: {text}"


def _is_off_face(tokens: list[str]) -> bool:
    """Whether an ``OFF`` body line reads as a face: a count ``n >= 3``, then ``n`` vertex indices."""
    if not tokens[0].isdigit():
        return False
    n = int(tokens[0])
    return n >= 3 and len(tokens) > n and all(t.isdigit() for t in tokens[1 : n + 1])


def _check_off_counts(path: Path, n_verts: int, n_faces: int, body: list[str]) -> None:
    """Refuse an ``OFF`` body that does not hold exactly the declared vertex and face lines.

    Args:
        n_verts, n_faces: the header's counts.
        body: the non-empty, comment-free lines after the counts.

    Raises:
        MeshError: naming each count the file disagrees with (the vertex lines are the lines
            before the first one that reads as a face).
    """
    if len(body) == n_verts + n_faces:
        return
    found_v = next((i for i, line in enumerate(body) if _is_off_face(line.split())), len(body))
    found_f = len(body) - found_v
    found, declared = (found_v, found_f), (n_verts, n_faces)
    problems = "; ".join(f"header declares {d} {what}, file has {f}"
                         for what, d, f in zip(("vertices", "faces"), declared, found) if d != f)
    if all(f <= d for f, d in zip(found, declared)):
        raise MeshError(f"{path}: truncated OFF file: {problems}; re-export the mesh.")
    longer = all(f >= d for f, d in zip(found, declared))
    kind = "longer than its header says" if longer else "does not match its header"
    raise MeshError(f"{path}: OFF file {kind}: {problems}; fix the header counts or re-export the mesh.")


def _read_ascii_off(path: Path) -> tuple[np.ndarray, np.ndarray] | None:
    """Vertices and faces of an ASCII ``OFF`` file, or ``None`` if it needs trimesh.

    Every ASCII ``OFF`` file is checked first: an ``OFF`` header and exactly as many vertex and
    face lines as the header declares (trimesh silently reads a truncated file as a mesh with a
    hole). The common case (``OFF`` header, ``#`` comments, one ``3 i j k`` line per face) is then
    read with numpy alone: 10 ms for a 5k-vertex TOSCA_r file against trimesh's 38 ms plus its
    0.2 s import, same arrays in the same order (all 124 meshes of ``../shared/data``). Anything
    else (``COFF``/``NOFF``/``4OFF``/binary variants, polygons, extra columns, out-of-range
    indices) returns ``None`` and goes through trimesh, which also reports those errors.

    Raises:
        MeshError: no ``OFF`` header, malformed counts, or a body that disagrees with them.
    """
    lines = [ln for ln in (raw.split("#", 1)[0].strip()
                           for raw in path.read_bytes().decode("ascii", errors="replace").splitlines()) if ln]
    keyword, *head = lines[0].split() if lines else ["", ""]
    if not keyword.endswith("OFF"):
        raise _unreadable(path, "no OFF header: an OFF file starts with the keyword OFF")
    if not _OFF_KEYWORDS.fullmatch(keyword) or head[:1] == ["BINARY"]:
        return None  # nOFF (any dimension) and binary OFF: trimesh
    counts, body = (head, lines[1:]) if head else (lines[1].split() if len(lines) > 1 else [], lines[2:])
    if len(counts) < 2 or not all(c.isdigit() for c in counts[:2]):
        raise MeshError(f"{path}: malformed OFF header: expected the counts 'vertices faces edges' after "
                        f"{keyword}, got {' '.join(counts)!r}; re-export the mesh.")
    n_verts, n_faces = int(counts[0]), int(counts[1])
    _check_off_counts(path, n_verts, n_faces, body)
    if keyword != "OFF":
        return None
    try:
        verts = np.array(" ".join(body[:n_verts]).split(), dtype=np.float64)
        # numpy's C tokenizer: a 105k-face body in 0.04 s instead of 0.16 s; ragged rows raise
        faces = np.loadtxt(body[n_verts:], dtype=np.int64, ndmin=2) if n_faces else np.zeros((0, 4), np.int64)
    except ValueError:
        return None
    if verts.size != 3 * n_verts or faces.shape != (n_faces, 4):
        return None
    if n_faces and (np.any(faces[:, 0] != 3) or faces[:, 1:].min() < 0 or faces[:, 1:].max() >= n_verts):
        return None
    return verts.reshape(n_verts, 3), faces[:, 1:]


def _read_with_trimesh(path: Path, fmt: str) -> tuple[np.ndarray, np.ndarray]:
    """``(n, 3)`` float64 vertices and ``(m, 3)`` int64 faces of ``path`` read by trimesh, in file order.

    Raises:
        MeshError: a file trimesh cannot read as ``fmt``, or one with no vertices, saying so
            (never an inner message about a missing optional package).
    """
    if fmt == "OBJ":
        with path.open("rb") as fh:
            if b"\0" in fh.read(1 << 16):
                raise _unreadable(path, "binary data where OBJ text was expected")
    import trimesh

    def read(**force: str):
        try:
            return trimesh.load(path, process=False, maintain_order=True, **force)
        except Exception as exc:  # trimesh raises many types on malformed files
            raise _unreadable(path, _reader_reason(exc, fmt)) from None

    empty = np.zeros((0, 3))
    loaded = read(force="mesh")
    verts, faces = getattr(loaded, "vertices", empty), getattr(loaded, "faces", empty)
    if len(verts) == 0:  # force="mesh" empties a point cloud: read the file as what it is
        verts, faces = getattr(read(), "vertices", empty), empty
    if len(verts) == 0:
        raise _unreadable(path, f"no vertices found in it as {fmt}")
    return np.asarray(verts, dtype=np.float64), np.asarray(faces, dtype=np.int64).reshape(-1, 3)


@dataclass(frozen=True)
class TriangleMesh:
    """A triangle mesh.

    Attributes:
        verts: ``(n, 3)`` float64 vertex positions.
        faces: ``(m, 3)`` int64 vertex indices, 0-based.
        name: optional label (the file stem when loaded), used in error messages.

    The face geometry (areas, normals) is computed once per mesh and kept while neither tensor
    is modified in place (the cache is keyed by their version counters): a match asks for the
    areas five times.
    """

    verts: torch.Tensor
    faces: torch.Tensor
    name: str = field(default="mesh", compare=False)
    _face_cross: tuple = field(default=(), init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        verts = torch.as_tensor(self.verts, dtype=torch.float64)
        faces = torch.as_tensor(self.faces, dtype=torch.int64)
        object.__setattr__(self, "verts", verts)
        object.__setattr__(self, "faces", faces)
        if verts.ndim != 2 or verts.shape[1] != 3:
            raise MeshError(f"{self.name}: verts must have shape (n, 3), got {tuple(verts.shape)}.")
        if faces.ndim != 2 or faces.shape[1] != 3:
            raise MeshError(
                f"{self.name}: faces must have shape (m, 3) (triangles), got {tuple(faces.shape)}; "
                "triangulate polygon faces first (e.g. trimesh with process=False)."
            )

    # ------------------------------------------------------------------ I/O
    @classmethod
    def load(
        cls,
        path: str | os.PathLike,
        *,
        validate: bool = True,
        components: ComponentPolicy | None = None,
        allow_nonmanifold: bool | None = None,
    ) -> "TriangleMesh":
        """Read an OFF, OBJ, PLY or STL triangle mesh (:data:`MESH_FORMATS`) without touching vertex order.

        Args:
            path: mesh file.
            validate: refuse what can never be matched (:meth:`check_matchable`: no faces, NaN/inf
                coordinates, face indices out of range). Several components, non-manifold edges
                and isolated vertices are accepted: :func:`torch_fmaps.match` repairs them.
            components, allow_nonmanifold: when either is given, run the strict :meth:`validate`
                with it instead (``components="error"`` refuses several components, ...).

        Raises:
            MeshError: missing, empty, truncated or unreadable file, unsupported suffix, a file
                with no faces (a point cloud), or a failed check.
        """
        path = Path(path)
        name = path.name
        fmt = mesh_file_format(path)
        arrays = _read_ascii_off(path) if fmt == "OFF" else None
        verts, faces = arrays if arrays is not None else _read_with_trimesh(path, fmt)
        strict = components is not None or allow_nonmanifold is not None
        if verts.shape[0] == 0:
            raise MeshError(f"{path}: the file holds no vertices; re-export the mesh.")
        if faces.size == 0 and (validate or strict):
            raise MeshError(f"{path} holds {verts.shape[0]} vertices and no faces (a point cloud); torch_fmaps "
                            "matches triangle meshes: reconstruct a surface first (e.g. Poisson or ball-pivoting "
                            "reconstruction in Open3D or MeshLab), or use SpectralBasis.from_points for a "
                            "point-cloud basis.")
        mesh = cls(torch.from_numpy(verts.copy()), torch.from_numpy(faces.reshape(-1, 3).copy()), name=name)
        if strict:
            return mesh.validate(components=components or "error", allow_nonmanifold=bool(allow_nonmanifold))
        if validate:
            mesh.check_matchable()
        return mesh

    def save(self, path: str | os.PathLike) -> None:
        """Write the mesh (format from the suffix: .off, .obj, .ply); vertex order is kept.

        The file is written to a temporary name and renamed, so a crash never leaves half a mesh.
        """
        import trimesh

        path = Path(path)
        tm = trimesh.Trimesh(self.verts.numpy(), self.faces.numpy(), process=False)
        file_type = path.suffix.lstrip(".").lower()
        atomic_write(path, lambda fh: tm.export(fh, file_type=file_type))

    # ------------------------------------------------------------ geometry
    @property
    def n_verts(self) -> int:
        return int(self.verts.shape[0])

    @property
    def n_faces(self) -> int:
        return int(self.faces.shape[0])

    def __getstate__(self) -> dict:
        # the cache is keyed by version counters, which restart in a copy: copies recompute it
        return {**self.__dict__, "_face_cross": ()}

    def _cross_and_norm(self) -> tuple[torch.Tensor, torch.Tensor]:
        """``(m, 3)`` edge cross products and ``(m,)`` their norms (twice the areas), cached."""
        key = (self.verts._version, self.faces._version)
        if self._face_cross and self._face_cross[0] == key:
            return self._face_cross[1], self._face_cross[2]
        v, f = self.verts, self.faces
        cross = torch.linalg.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]], dim=1)
        norm = torch.linalg.norm(cross, dim=1)
        if not v.requires_grad:  # a cached graph would be freed by the first backward pass
            object.__setattr__(self, "_face_cross", (key, cross, norm))
        return cross, norm

    def face_areas(self) -> torch.Tensor:
        """``(m,)`` triangle areas."""
        return 0.5 * self._cross_and_norm()[1]

    def vertex_areas(self) -> torch.Tensor:
        """``(n,)`` lumped (barycentric) vertex areas: a third of each adjacent triangle's area."""
        areas = torch.zeros(self.n_verts, dtype=self.verts.dtype)
        third = self.face_areas().detach() / 3
        for c in range(3):
            areas.index_add_(0, self.faces[:, c], third)
        return areas

    def face_normals(self) -> torch.Tensor:
        """``(m, 3)`` unit face normals (orientation from the face winding)."""
        cross, norm = self._cross_and_norm()
        return cross / norm[:, None].clamp_min(1e-300)

    @property
    def area(self) -> float:
        """Total surface area."""
        return float(self.face_areas().sum())

    def centred(self) -> "TriangleMesh":
        """Copy translated so that the area-weighted centroid is at the origin."""
        v = self.verts
        f = self.faces
        w = self.face_areas()
        centroids = v[f].mean(dim=1)
        c = (w[:, None] * centroids).sum(0) / w.sum()
        return TriangleMesh(v - c, f, name=self.name)

    def scaled(self, s: float) -> "TriangleMesh":
        """Copy with all coordinates multiplied by ``s``."""
        return TriangleMesh(self.verts * s, self.faces, name=self.name)

    def normalised(self, area: float = 1.0) -> "TriangleMesh":
        """Centred copy scaled to the given total surface area (default 1)."""
        return self.centred().scaled((area / self.area) ** 0.5)

    def permuted(self, perm: torch.Tensor) -> "TriangleMesh":
        """Copy with vertices reordered: new vertex ``i`` is old vertex ``perm[i]``."""
        perm = torch.as_tensor(perm, dtype=torch.int64)
        inv = torch.empty_like(perm)
        inv[perm] = torch.arange(perm.numel())
        return TriangleMesh(self.verts[perm], inv[self.faces], name=self.name)

    # ---------------------------------------------------------- topology
    def edges_unique(self) -> tuple[np.ndarray, np.ndarray]:
        """Unique undirected edges ``(e, 2)`` (sorted pairs) and how many faces use each ``(e,)``."""
        return unique_edges(self.faces.numpy())

    def connected_components(self) -> np.ndarray:
        """``(n,)`` component label per vertex (isolated vertices get their own label)."""
        n = self.n_verts
        f = self.faces.numpy()
        rows = np.concatenate([f[:, 0], f[:, 1], f[:, 2]])
        cols = np.concatenate([f[:, 1], f[:, 2], f[:, 0]])
        adj = sp.coo_matrix((np.ones(rows.size), (rows, cols)), shape=(n, n))
        _, labels = sp.csgraph.connected_components(adj, directed=False)
        return labels

    def largest_component(self) -> tuple["TriangleMesh", torch.Tensor]:
        """The largest connected component (by vertex count) and the kept vertex indices.

        Returns:
            ``(mesh, kept)`` where ``kept`` is ``(n',)`` int64: new vertex ``i`` is old vertex
            ``kept[i]``; relative vertex order is preserved.
        """
        labels = self.connected_components()
        ref = np.zeros(self.n_verts, dtype=bool)
        ref[self.faces.numpy().ravel()] = True
        counts = np.bincount(labels[ref]) if ref.any() else np.array([0])
        biggest = int(np.argmax(counts))
        keep = np.flatnonzero((labels == biggest) & ref)
        remap = -np.ones(self.n_verts, dtype=np.int64)
        remap[keep] = np.arange(keep.size)
        f = self.faces.numpy()
        fkeep = np.all(remap[f] >= 0, axis=1)
        kept = torch.from_numpy(keep)
        mesh = TriangleMesh(self.verts[kept], torch.from_numpy(remap[f[fkeep]]), name=self.name)
        return mesh, kept

    # -------------------------------------------------------- validation
    def validate(
        self,
        *,
        components: ComponentPolicy = "error",
        allow_nonmanifold: bool = False,
        allow_degenerate: bool = False,
        allow_isolated: bool = False,
    ) -> "TriangleMesh":
        """Check the mesh and return it (or its largest component), raising on problems.

        Checks, in order: :meth:`check_matchable` (no faces, NaN/inf coordinates, face indices
        out of range); faces that
        repeat a vertex or have (near) zero area; non-manifold edges (shared by more than two
        faces); isolated (unreferenced) vertices; several connected components. (:func:`torch_fmaps.match`
        does not need these strict checks: it repairs what they refuse, see
        :func:`torch_fmaps.prepare.prepare_mesh`.)

        Component policy: ``"error"`` (default) raises, because a disconnected mesh has one zero
        eigenvalue per component and its functional maps are ill-posed; ``"warn"`` keeps the mesh
        and warns with the component count and sizes; ``"largest"`` keeps the largest component
        (warning with the number of dropped vertices) -- vertex indices then change, so ground
        truth files no longer apply.

        Raises:
            MeshError: naming the mesh, the problem and a fix.
        """
        self.check_matchable()
        name = self.name
        f = self.faces
        n = self.n_verts
        if not allow_degenerate:
            areas = self.face_areas()
            repeated = (f[:, 0] == f[:, 1]) | (f[:, 1] == f[:, 2]) | (f[:, 2] == f[:, 0])
            tiny = areas <= DEGENERATE_REL_AREA * float(areas.mean().clamp_min(1e-300))
            degen = repeated | tiny
            if bool(degen.any()):
                idx = torch.nonzero(degen).flatten()[:5].tolist()
                raise MeshError(f"{name}: {int(degen.sum())} degenerate (zero-area) faces "
                                f"(first: {idx}); remove them, or pass allow_degenerate=True and use "
                                "laplacian='robust'.")
        if not allow_nonmanifold:
            edges, counts = self.edges_unique()
            nm = counts > 2
            if nm.any():
                raise MeshError(f"{name}: {int(nm.sum())} non-manifold edges (shared by more than "
                                f"two faces, first: {edges[nm][0].tolist()}); repair the mesh, or load "
                                "with allow_nonmanifold=True and use laplacian='robust'.")
        referenced = torch.zeros(n, dtype=torch.bool)
        referenced[f.flatten()] = True
        if not allow_isolated and not bool(referenced.all()):
            idx = torch.nonzero(~referenced).flatten()[:5].tolist()
            raise MeshError(f"{name}: {int((~referenced).sum())} isolated vertices used by no face "
                            f"(first: {idx}); they get zero mass. Remove them (mesh.largest_component()) "
                            "or pass allow_isolated=True.")
        labels = self.connected_components()[referenced.numpy()]
        n_comp = int(unique_values(labels).size)
        if n_comp > 1:
            sizes = np.sort(np.bincount(labels))[::-1]
            sizes = sizes[sizes > 0]
            msg = (f"{name}: {n_comp} connected components (vertex counts {sizes[:5].tolist()}"
                   f"{'...' if n_comp > 5 else ''})")
            if components == "error":
                raise MeshError(msg + "; a functional map needs one connected surface. Load with "
                                "components='largest' to keep the largest one, or 'warn' to go on.")
            if components == "largest":
                mesh, kept = self.largest_component()
                warnings.warn(msg + f"; kept the largest ({mesh.n_verts} of {n} vertices). "
                              "Vertex indices changed.", stacklevel=2)
                return mesh
            if components == "warn":
                warnings.warn(msg + "; the spectrum has one zero eigenvalue per component.",
                              stacklevel=2)
            else:
                raise ValueError(f"components must be 'error', 'warn' or 'largest', got {components!r}")
        return self

    def check_matchable(self) -> "TriangleMesh":
        """Refuse what no repair can match; return the mesh.

        Raises:
            MeshError: no faces, NaN/inf coordinates, or face indices out of range, naming the fix.
        """
        name = self.name
        v = self.verts
        f = self.faces
        n = self.n_verts
        if f.shape[0] == 0:
            raise MeshError(f"{name}: the mesh has no faces (a point cloud?); use "
                            "SpectralBasis.from_points for point clouds, or export the faces.")
        bad = ~torch.isfinite(v).all(dim=1)
        if bool(bad.any()):
            idx = torch.nonzero(bad).flatten()[:5].tolist()
            raise MeshError(f"{name}: {int(bad.sum())} vertices have NaN/inf coordinates "
                            f"(first: {idx}); repair or re-export the mesh.")
        if int(f.min()) < 0 or int(f.max()) >= n:
            raise MeshError(f"{name}: face indices must lie in [0, {n - 1}] but span "
                            f"[{int(f.min())}, {int(f.max())}]; the file is corrupt or 1-based.")
        return self

    def check_basis_size(self, k: int) -> None:
        """Raise when the mesh has too few vertices for ``k`` eigenpairs."""
        if k < 1:
            raise MeshError(f"{self.name}: the basis size k must be >= 1, got {k}.")
        if k >= self.n_verts:
            raise MeshError(f"{self.name}: k = {k} eigenpairs requested but the mesh has only "
                            f"{self.n_verts} vertices; use k < {self.n_verts} or a finer mesh.")
