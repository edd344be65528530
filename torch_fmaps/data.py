"""Benchmark datasets: ``.vts`` ground truth and folders in the TOSCA_r / FAUST_r layout.

Layout (``root/``)::

    off/<shape>.off          meshes
    corres/<shape>.vts       ground truth: one 1-based vertex index per line; row i is the same
                             physical point on every shape that shares the ground truth
    corres/<shape>.sym.vts   optional: the left-right mirrored ground truth
    test_pairs.txt           optional: one pair per line, two shape names separated by a tab

Ground truth may repeat vertex indices (the TOSCA_r wolves were not remeshed, so several rows land
on the same vertex); nothing here assumes the rows are distinct. Meshes and ground truth are read
lazily, on first use, and kept in memory.

This data is for evaluation only (DESIGN.md §5): never a training set.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np
import torch

from ._io import atomic_write
from .errors import DatasetError
from .mesh import TriangleMesh
from .mesh_file import dataset_mesh_dir, ground_truth_file


# --------------------------------------------------------------------- .vts files
def read_vts(path: str | os.PathLike, n_verts: int | None = None) -> torch.Tensor:
    """Read a ``.vts`` ground-truth file (1-based vertex indices) as 0-based indices.

    Args:
        path: the file; one positive integer per line (blank lines are ignored).
        n_verts: vertex count of the mesh the file indexes; when given, every index must lie in
            ``[1, n_verts]``.

    Returns:
        ``(g,)`` int64 0-based vertex indices, in file order (repeats kept).

    Raises:
        DatasetError: missing or empty file, a line that is not one integer, or an index out of
            range (e.g. a 0-based file, or the ground truth of another mesh).
    """
    path = ground_truth_file(path)
    lines = path.read_text().split("\n")
    values = []
    for lineno, line in enumerate(lines, start=1):
        token = line.strip()
        if not token:
            continue
        if not re.fullmatch(r"[+-]?\d+", token):
            raise DatasetError(f"{path}:{lineno}: {token!r} is not a vertex index; a .vts file holds "
                               "one integer per line.")
        values.append(int(token))
    if not values:
        raise DatasetError(f"{path}: the ground-truth file is empty.")
    one_based = np.asarray(values, dtype=np.int64)
    low, high = int(one_based.min()), int(one_based.max())
    if low < 1:
        raise DatasetError(f"{path}: index {low} at line {int(np.argmin(one_based)) + 1}; .vts indices "
                           "are 1-based (>= 1). A 0-based file must be shifted by +1.")
    if n_verts is not None and high > n_verts:
        raise DatasetError(f"{path}: index {high} at line {int(np.argmax(one_based)) + 1} exceeds the "
                           f"mesh's {n_verts} vertices; the file belongs to another mesh, or the mesh "
                           "was reordered or cleaned after loading (load it with TriangleMesh.load).")
    return torch.from_numpy(one_based - 1)


def write_vts(path: str | os.PathLike, indices: torch.Tensor) -> Path:
    """Write 0-based vertex indices ``(g,)`` as a 1-based ``.vts`` file (atomically)."""
    indices = torch.as_tensor(indices)
    if indices.ndim != 1 or indices.dtype.is_floating_point:
        raise DatasetError(f"write_vts: indices must be a 1-D integer tensor, got {indices.dtype} "
                           f"{tuple(indices.shape)}.")
    if indices.numel() and int(indices.min()) < 0:
        raise DatasetError("write_vts: indices must be 0-based vertex indices (>= 0).")
    text = "".join(f"{int(i) + 1}\n" for i in indices.tolist())
    return atomic_write(path, lambda fh: fh.write(text.encode()))


def shape_class(name: str) -> str:
    """Class of a shape from its name: the name without trailing digits (``"cat10"`` → ``"cat"``)."""
    return name.rstrip("0123456789") or name


# --------------------------------------------------------------------- datasets
@dataclass(frozen=True)
class ShapePair:
    """One evaluation pair: source x, target y and their ground truth.

    Attributes:
        name_x, name_y: shape names.
        mesh_x, mesh_y: the meshes (``n_x`` and ``n_y`` vertices).
        gt_x, gt_y: ``(g,)`` int64 0-based; row i of both is the same physical point.
        sym_gt_x: ``(g,)`` the mirrored ground truth of x, or ``None`` when the dataset has none.
    """

    name_x: str
    name_y: str
    mesh_x: TriangleMesh
    mesh_y: TriangleMesh
    gt_x: torch.Tensor
    gt_y: torch.Tensor
    sym_gt_x: torch.Tensor | None


class ShapeDataset:
    """A folder of meshes with ``.vts`` ground truth (the TOSCA_r layout, see the module docstring).

    Args:
        root: the dataset folder.
        mesh_suffix: mesh file extension inside ``off/``.

    Raises:
        DatasetError: the folder or its ``off/`` subfolder is missing, or holds no meshes.
    """

    def __init__(self, root: str | os.PathLike, *, mesh_suffix: str = ".off") -> None:
        self.root = Path(root)
        self.mesh_dir = dataset_mesh_dir(self.root, mesh_suffix)
        self.corres_dir = self.root / "corres"
        self.mesh_suffix = mesh_suffix
        self._meshes: dict[str, TriangleMesh] = {}
        self._gt: dict[tuple[str, bool], torch.Tensor | None] = {}

    def __repr__(self) -> str:
        return f"ShapeDataset({str(self.root)!r}, {len(self.shapes)} shapes)"

    @cached_property
    def shapes(self) -> list[str]:
        """Shape names (file stems in ``off/``), sorted."""
        return sorted(p.stem for p in self.mesh_dir.glob(f"*{self.mesh_suffix}"))

    @cached_property
    def pairs(self) -> list[tuple[str, str]]:
        """The listed test pairs ``(x, y)`` from ``test_pairs.txt`` (empty list if absent)."""
        path = self.root / "test_pairs.txt"
        if not path.is_file():
            return []
        known = set(self.shapes)
        pairs = []
        for lineno, line in enumerate(path.read_text().splitlines(), start=1):
            if not line.strip():
                continue
            names = line.split("\t") if "\t" in line else line.split()
            names = [n.strip() for n in names if n.strip()]
            if len(names) != 2:
                raise DatasetError(f"{path}:{lineno}: expected two shape names separated by a tab, got "
                                   f"{line!r}.")
            missing = [n for n in names if n not in known]
            if missing:
                raise DatasetError(f"{path}:{lineno}: unknown shape(s) {missing}; no such file in "
                                   f"{self.mesh_dir}.")
            pairs.append((names[0], names[1]))
        return pairs

    def classes(self) -> dict[str, list[str]]:
        """Shape names grouped by :func:`shape_class`."""
        groups: dict[str, list[str]] = {}
        for name in self.shapes:
            groups.setdefault(shape_class(name), []).append(name)
        return groups

    def intra_class_pairs(self) -> list[tuple[str, str]]:
        """All ordered pairs ``(x, y)``, ``x != y``, of shapes of the same class."""
        return [(a, b) for names in self.classes().values() for a in names for b in names if a != b]

    def _check_name(self, name: str) -> None:
        if name not in self.shapes:
            raise DatasetError(f"{self.root}: unknown shape {name!r}; known shapes are "
                               f"{self.shapes[:5]}{'...' if len(self.shapes) > 5 else ''}.")

    def mesh_path(self, name: str) -> Path:
        self._check_name(name)
        return self.mesh_dir / f"{name}{self.mesh_suffix}"

    def mesh(self, name: str) -> TriangleMesh:
        """The mesh of a shape, loaded on first use (vertex order kept; see ``TriangleMesh.load``)."""
        if name not in self._meshes:
            # Meshes are kept as they are (open, several parts, ...): match() repairs them for the
            # solve and maps every input vertex, so the ground truth indices stay valid.
            self._meshes[name] = TriangleMesh.load(self.mesh_path(name))
        return self._meshes[name]

    def _read_gt(self, name: str, symmetric: bool) -> torch.Tensor | None:
        key = (name, symmetric)
        if key not in self._gt:
            suffix = ".sym.vts" if symmetric else ".vts"
            path = self.corres_dir / f"{name}{suffix}"
            if not path.is_file():
                if not symmetric:
                    raise DatasetError(f"{path}: no ground truth for shape {name!r}; a dataset needs "
                                       f"corres/<shape>.vts for evaluation.")
                self._gt[key] = None
            else:
                self._gt[key] = read_vts(path, n_verts=self.mesh(name).n_verts)
        return self._gt[key]

    def gt(self, name: str) -> torch.Tensor:
        """``(g,)`` int64 0-based ground truth of a shape, validated against its mesh."""
        self._check_name(name)
        gt = self._read_gt(name, symmetric=False)
        assert gt is not None
        return gt

    def sym_gt(self, name: str) -> torch.Tensor | None:
        """``(g,)`` the mirrored ground truth (``.sym.vts``), or ``None`` when there is none."""
        self._check_name(name)
        return self._read_gt(name, symmetric=True)

    def pair(self, name_x: str, name_y: str) -> ShapePair:
        """The :class:`ShapePair` of two shapes (the map to evaluate goes y → x)."""
        gt_x, gt_y = self.gt(name_x), self.gt(name_y)
        if gt_x.numel() != gt_y.numel():
            raise DatasetError(f"{self.root}: ground truth of {name_x!r} has {gt_x.numel()} rows and "
                               f"{name_y!r} {gt_y.numel()}; only shapes that share a ground truth "
                               "(same class) can be paired.")
        return ShapePair(name_x, name_y, self.mesh(name_x), self.mesh(name_y), gt_x, gt_y,
                         self.sym_gt(name_x))


class PairDataset(torch.utils.data.Dataset):
    """Indexable list of evaluation pairs of a :class:`ShapeDataset`.

    Args:
        dataset: a :class:`ShapeDataset` or the path of its folder.
        pairs: ``(x, y)`` names; default the dataset's ``test_pairs.txt``.

    Items are :class:`ShapePair` (loaded lazily and cached by the underlying dataset). Use
    ``collate_fn=lambda batch: batch`` with a ``DataLoader``: meshes differ in size.
    """

    def __init__(self, dataset: ShapeDataset | str | os.PathLike,
                 pairs: list[tuple[str, str]] | None = None) -> None:
        self.dataset = dataset if isinstance(dataset, ShapeDataset) else ShapeDataset(dataset)
        self.pairs = list(self.dataset.pairs if pairs is None else pairs)
        if not self.pairs:
            raise DatasetError(f"{self.dataset.root}: no pairs (test_pairs.txt missing or empty); pass "
                               "pairs=dataset.intra_class_pairs() or an explicit list.")
        for name_x, name_y in self.pairs:
            self.dataset._check_name(name_x)
            self.dataset._check_name(name_y)

    def __len__(self) -> int:
        return len(self.pairs)

    def __getitem__(self, index: int) -> ShapePair:
        name_x, name_y = self.pairs[index]
        return self.dataset.pair(name_x, name_y)
