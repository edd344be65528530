"""Shared fixtures: small procedural meshes, so the default test run needs no data files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh

from torch_fmaps import TriangleMesh

# One torch thread: on a 2-core machine torch's spinning OpenMP pool and numpy's OpenBLAS threads
# fight each other (and any other load), which made the suite many times slower.
torch.set_num_threads(1)

DATA_DIR = Path(__file__).resolve().parents[1] / ".." / "shared" / "data"


def icosphere(subdivisions: int, radius: float = 1.0) -> TriangleMesh:
    """Unit icosphere: 642 vertices at 3 subdivisions, 2562 at 4, 10242 at 5."""
    tm = trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)
    return TriangleMesh(torch.from_numpy(np.asarray(tm.vertices)), torch.from_numpy(np.asarray(tm.faces)),
                        name=f"icosphere{subdivisions}")


def bumpy_sphere(subdivisions: int = 3, seed: int = 0) -> TriangleMesh:
    """An icosphere with smooth random radial bumps: no symmetry, so a simple spectrum."""
    sphere = icosphere(subdivisions)
    v = sphere.verts
    rng = np.random.default_rng(seed)
    dirs = torch.from_numpy(rng.normal(size=(6, 3)))
    dirs = dirs / dirs.norm(dim=1, keepdim=True)
    amp = torch.from_numpy(rng.uniform(0.1, 0.3, size=6))
    radius = 1.0 + (amp * torch.exp(4.0 * (v @ dirs.T - 1.0))).sum(1)
    stretch = torch.tensor([1.3, 1.0, 0.8], dtype=torch.float64)
    return TriangleMesh(v * radius[:, None] * stretch, sphere.faces, name=f"bumpy{seed}")


def random_rotation(seed: int = 0) -> torch.Tensor:
    """``(3, 3)`` seeded uniformly random proper rotation."""
    from torch_fmaps.geometry import random_rotation as draw

    return torch.from_numpy(draw(np.random.default_rng(seed)))


@pytest.fixture(scope="session")
def bumpy() -> TriangleMesh:
    return bumpy_sphere(3)


@pytest.fixture
def data_dir() -> Path:
    if not (DATA_DIR / "TOSCA_r" / "off").is_dir():
        pytest.skip("benchmark data ../shared/data/TOSCA_r not present")
    return DATA_DIR
