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
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np
import scipy.sparse as sp
import torch

from ._io import atomic_write
from .errors import MeshError
from .geometry import unique_edges

ComponentPolicy = Literal["error", "warn", "largest"]

#: Relative area below which a face counts as degenerate (times the mean face area).
DEGENERATE_REL_AREA = 1e-12


def _read_ascii_off(path: Path) -> tuple[np.ndarray, np.ndarray] | None:
    """Vertices and faces of a plain ASCII triangle ``OFF`` file, or ``None`` if it needs trimesh.

    The common case (``OFF`` header, ``#`` comments, one ``3 i j k`` line per face) read with
    numpy alone: 10 ms for a 5k-vertex TOSCA_r file against trimesh's 38 ms plus its 0.2 s import,
    same arrays in the same order (all 100 meshes of ``../shared/data``). Anything else (``COFF``/``NOFF``/binary variants, polygons, extra columns,
    truncated files) returns ``None`` and goes through trimesh, which also reports the errors.
    """
    try:
        text = path.read_bytes().decode("ascii")
    except (OSError, UnicodeDecodeError):
        return None
    lines = [ln for ln in (raw.split("#", 1)[0].strip() for raw in text.splitlines()) if ln]
    if not lines or lines[0].split()[0] != "OFF":
        return None
    head = lines[0].split()[1:]
    counts, body = (head, lines[1:]) if head else (lines[1].split() if len(lines) > 1 else [], lines[2:])
    try:
        n_verts, n_faces = int(counts[0]), int(counts[1])
        verts = np.array(" ".join(body[:n_verts]).split(), dtype=np.float64)
        faces = np.array(" ".join(body[n_verts : n_verts + n_faces]).split(), dtype=np.int64)
    except (IndexError, ValueError):
        return None
    if len(body) != n_verts + n_faces or verts.size != 3 * n_verts or faces.size != 4 * n_faces:
        return None
    faces = faces.reshape(n_faces, 4)
    if n_faces == 0 or np.any(faces[:, 0] != 3) or faces[:, 1:].min() < 0 or faces[:, 1:].max() >= n_verts:
        return None
    return verts.reshape(n_verts, 3), faces[:, 1:]


@dataclass(frozen=True)
class TriangleMesh:
    """A triangle mesh.

    Attributes:
        verts: ``(n, 3)`` float64 vertex positions.
        faces: ``(m, 3)`` int64 vertex indices, 0-based.
        name: optional label (the file stem when loaded), used in error messages.
    """

    verts: torch.Tensor
    faces: torch.Tensor
    name: str = field(default="mesh", compare=False)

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
        """Read an OFF/OBJ/PLY (any format trimesh reads) without touching vertex order.

        Args:
            path: mesh file.
            validate: refuse what can never be matched (:meth:`check_matchable`: no faces, NaN/inf
                coordinates, face indices out of range). Several components, non-manifold edges
                and isolated vertices are accepted: :func:`torch_fmaps.match` repairs them.
            components, allow_nonmanifold: when either is given, run the strict :meth:`validate`
                with it instead (``components="error"`` refuses several components, ...).

        Raises:
            MeshError: unreadable or empty file, or a failed check.
        """
        path = Path(path)
        name = path.name
        if not path.is_file():
            raise MeshError(f"{path}: no such file; check the path.")
        if path.stat().st_size == 0:
            raise MeshError(f"{path}: the file is empty; re-export the mesh.")
        arrays = _read_ascii_off(path) if path.suffix.lower() == ".off" else None
        if arrays is None:
            import trimesh

            try:
                loaded = trimesh.load(path, process=False, maintain_order=True, force="mesh")
            except Exception as exc:  # trimesh raises many types on malformed files
                raise MeshError(
                    f"{path}: could not be read as a mesh ({type(exc).__name__}: {exc}); "
                    "check that the file is a valid OFF/OBJ/PLY triangle mesh."
                ) from exc
            arrays = (getattr(loaded, "vertices", np.zeros((0, 3))), getattr(loaded, "faces", np.zeros((0, 3))))
        verts = np.asarray(arrays[0], dtype=np.float64)
        faces = np.asarray(arrays[1], dtype=np.int64)
        if verts.shape[0] == 0:
            raise MeshError(f"{path}: the file holds no vertices; re-export the mesh.")
        mesh = cls(torch.from_numpy(verts.copy()), torch.from_numpy(faces.reshape(-1, 3).copy()), name=name)
        if components is not None or allow_nonmanifold is not None:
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

    def face_areas(self) -> torch.Tensor:
        """``(m,)`` triangle areas."""
        v = self.verts
        f = self.faces
        cross = torch.linalg.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]], dim=1)
        return 0.5 * torch.linalg.norm(cross, dim=1)

    def face_normals(self) -> torch.Tensor:
        """``(m, 3)`` unit face normals (orientation from the face winding)."""
        v = self.verts
        f = self.faces
        cross = torch.linalg.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]], dim=1)
        return cross / torch.linalg.norm(cross, dim=1, keepdim=True).clamp_min(1e-300)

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
        n_comp = int(np.unique(labels).size)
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
