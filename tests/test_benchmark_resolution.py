"""The resolution benchmark's same-resolution control (a shape remeshed on its own, ``own_remesh``)
and the benchmarks' peak-memory reading."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

from _common import peak_rss_mb  # noqa: E402
from resolution import own_remesh  # noqa: E402

from torch_fmaps.mesh import TriangleMesh  # noqa: E402


def _sphere(path: Path) -> Path:
    ico = trimesh.creation.icosphere(subdivisions=3)  # 642 vertices on the unit sphere
    TriangleMesh(torch.from_numpy(np.asarray(ico.vertices)), torch.from_numpy(np.asarray(ico.faces))).save(path)
    return path


def test_own_remesh_is_a_new_closed_mesh_on_the_surface(tmp_path):
    full = _sphere(tmp_path / "ball.off")
    out = own_remesh(full, 200, tmp_path / "own" / "ball-200.off")
    mesh = TriangleMesh.load(out)
    original = TriangleMesh.load(full)
    assert mesh.n_verts == 200
    assert mesh.n_verts - len(mesh.edges_unique()[0]) + mesh.n_faces == 2  # closed, genus 0
    # on the input's triangles: inside the unit sphere by at most the chord sag of a 642-vertex icosphere
    radius = mesh.verts.norm(dim=1)
    assert float(radius.max()) <= 1.0 + 1e-9 and float(radius.min()) > 0.98
    assert not torch.equal(mesh.verts[:10], original.verts[:10])  # not a subset kept in order


def test_own_remesh_is_made_once(tmp_path):
    full = _sphere(tmp_path / "ball.off")
    out = own_remesh(full, 200, tmp_path / "ball-200.off")
    stamp = out.stat().st_mtime_ns
    again = own_remesh(full, 200, out)
    assert again == out and out.stat().st_mtime_ns == stamp


def test_a_workers_peak_memory_is_its_own():
    """A worker started by a large process reports its own peak, not the parent's (``ru_maxrss``
    would: Linux carries it across fork and exec)."""
    if not Path("/proc/self/status").exists():
        pytest.skip("no /proc: ru_maxrss is all there is")
    ballast = np.ones(50_000_000)  # 400 MB in this process
    code = ("import sys; sys.path.insert(0, sys.argv[1]); from _common import peak_rss_mb; "
            "print(peak_rss_mb())")
    out = subprocess.run([sys.executable, "-c", code, str(Path(__file__).resolve().parents[1] / "benchmarks")],
                         capture_output=True, text=True, check=True)
    assert peak_rss_mb() > 400.0
    assert float(out.stdout.split()[-1]) < peak_rss_mb() - 300.0
    del ballast
