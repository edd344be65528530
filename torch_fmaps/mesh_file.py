"""Mesh files before they are read: the formats :meth:`TriangleMesh.load` reads, and the checks
that need no reader (the file exists, has a known suffix, is not empty); likewise for ground-truth
files and dataset folders (:mod:`torch_fmaps.data`).

This module imports neither torch nor numpy, so the command line checks its input files in a
fraction of a second before the heavy imports of a match (about 1.5 s).
"""

from __future__ import annotations

import os
from pathlib import Path

from .errors import DatasetError, MeshError

#: The mesh formats :meth:`TriangleMesh.load` reads, by file suffix (read by trimesh except plain
#: ASCII ``OFF``). STL works but stores each triangle's corners separately (no shared vertices).
MESH_FORMATS = {".off": "OFF", ".obj": "OBJ", ".ply": "PLY", ".stl": "STL"}
#: The formats, as the error messages name them.
FORMATS_READ = "OFF, OBJ, PLY or STL"


def mesh_file_format(path: str | os.PathLike) -> str:
    """The format of mesh file ``path`` (a value of :data:`MESH_FORMATS`), after checking that it can be read.

    Raises:
        MeshError: no such file, an unsupported suffix, or an empty file, each naming the fix.
    """
    path = Path(path)
    if not path.is_file():
        raise MeshError(f"{path}: no such file; check the path.")
    fmt = MESH_FORMATS.get(path.suffix.lower())
    if fmt is None:
        suffix = f"'{path.suffix}'" if path.suffix else "(no file suffix)"
        raise MeshError(f"{path}: unsupported mesh format {suffix}: use {FORMATS_READ} (files ending "
                        f"{', '.join(MESH_FORMATS)}); convert the mesh to one of them.")
    if path.stat().st_size == 0:
        raise MeshError(f"{path}: the file is empty; re-export the mesh.")
    return fmt


def ground_truth_file(path: str | os.PathLike) -> Path:
    """``path`` as a :class:`~pathlib.Path`, after checking that the ground-truth file exists.

    Raises:
        DatasetError: no such file.
    """
    path = Path(path)
    if not path.is_file():
        raise DatasetError(f"{path}: no such ground-truth file; check the path.")
    return path


def dataset_mesh_dir(root: str | os.PathLike, mesh_suffix: str = ".off") -> Path:
    """The ``off/`` folder of dataset folder ``root``, after checking that it holds meshes.

    Raises:
        DatasetError: no ``off/`` folder, or no ``*mesh_suffix`` file in it.
    """
    root = Path(root)
    mesh_dir = root / "off"
    if not mesh_dir.is_dir():
        raise DatasetError(f"{root}: no 'off/' folder of meshes; a dataset folder holds off/, "
                           "corres/ and test_pairs.txt (see torch_fmaps.data).")
    if next(mesh_dir.glob(f"*{mesh_suffix}"), None) is None:
        raise DatasetError(f"{mesh_dir}: no '*{mesh_suffix}' meshes found.")
    return mesh_dir
