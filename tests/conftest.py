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



def bent_tube(n_u: int = 60, n_v: int = 12, R: float = 1.0, r: float = 0.3, gap: float = 0.15) -> TriangleMesh:
    """A closed tube bent into a C whose capped ends face each other across ``gap`` radians: near
    in 3D, far along the surface."""
    u, v = np.meshgrid(np.linspace(gap / 2, 2 * np.pi - gap / 2, n_u), np.linspace(0, 2 * np.pi, n_v, endpoint=False),
                       indexing="ij")
    ring_r = R + r * np.cos(v)
    verts = np.stack([ring_r * np.cos(u), ring_r * np.sin(u), r * np.sin(v)], -1).reshape(-1, 3)
    ends = np.array([[R * np.cos(gap / 2), R * np.sin(gap / 2), 0.0], [R * np.cos(gap / 2), -R * np.sin(gap / 2), 0.0]])
    idx = np.arange(n_u * n_v).reshape(n_u, n_v)
    a, b, c = idx[:-1], idx[1:], np.roll(idx[:-1], -1, 1)
    d = np.roll(idx[1:], -1, 1)
    ring = np.arange(n_v)
    caps = [np.stack([np.full(n_v, n_u * n_v), idx[0, ring], idx[0, (ring + 1) % n_v]], 1),
            np.stack([np.full(n_v, n_u * n_v + 1), idx[-1, (ring + 1) % n_v], idx[-1, ring]], 1)]
    faces = np.concatenate([np.stack([a, b, d], -1).reshape(-1, 3), np.stack([a, d, c], -1).reshape(-1, 3), *caps])
    return TriangleMesh(torch.from_numpy(np.concatenate([verts, ends])), torch.from_numpy(faces))


def torus(n_u: int = 48, n_v: int = 16, R: float = 1.0, r: float = 0.3) -> TriangleMesh:
    """A closed torus (genus 1) on an ``n_u × n_v`` grid: rings of ``n_v`` vertices about the tube
    (radius ``r``) at ``n_u`` angles about the axis (radius ``R``)."""
    u, v = np.meshgrid(np.linspace(0, 2 * np.pi, n_u, endpoint=False), np.linspace(0, 2 * np.pi, n_v, endpoint=False),
                       indexing="ij")
    ring_r = R + r * np.cos(v)
    verts = np.stack([ring_r * np.cos(u), ring_r * np.sin(u), r * np.sin(v)], -1).reshape(-1, 3)
    idx = np.arange(n_u * n_v).reshape(n_u, n_v)
    a, b = idx, np.roll(idx, -1, 0)
    c, d = np.roll(a, -1, 1), np.roll(b, -1, 1)
    faces = np.concatenate([np.stack([a, b, d], -1).reshape(-1, 3), np.stack([a, d, c], -1).reshape(-1, 3)])
    return TriangleMesh(torch.from_numpy(verts), torch.from_numpy(faces))


@pytest.fixture
def data_dir() -> Path:
    if not (DATA_DIR / "TOSCA_r" / "off").is_dir():
        pytest.skip("benchmark data ../shared/data/TOSCA_r not present")
    return DATA_DIR
