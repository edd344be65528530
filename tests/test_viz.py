"""Pictures are written as non-empty PNG files, and bad inputs are refused."""

from __future__ import annotations

import pytest
import torch

from torch_fmaps.metrics import pck_curve
from torch_fmaps.viz import VizError, coordinate_colours, plot_correspondence, plot_pck

from conftest import bumpy_sphere

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def test_coordinate_colours_span_unit_cube():
    rgb = coordinate_colours(bumpy_sphere(1).verts)
    assert rgb.shape[1] == 3 and rgb.min() == 0.0 and rgb.max() == 1.0


def test_correspondence_picture(tmp_path):
    mesh_x = bumpy_sphere(2, seed=0)
    perm = torch.randperm(mesh_x.n_verts, generator=torch.Generator().manual_seed(0))
    mesh_y = mesh_x.permuted(perm)
    out = plot_correspondence(mesh_x, mesh_y, perm, tmp_path / "sub" / "map.png", title="error 0.0")
    data = out.read_bytes()
    assert out == tmp_path / "sub" / "map.png"
    assert data.startswith(PNG_MAGIC) and len(data) > 10_000


def test_correspondence_picture_refuses_bad_maps(tmp_path):
    mesh = bumpy_sphere(1)
    with pytest.raises(VizError, match="one entry per vertex"):
        plot_correspondence(mesh, mesh, torch.arange(mesh.n_verts - 1), tmp_path / "a.png")
    with pytest.raises(VizError, match="indices span"):
        plot_correspondence(mesh, mesh, torch.arange(mesh.n_verts) + 1, tmp_path / "a.png")
    with pytest.raises(VizError, match="PNG"):
        plot_correspondence(mesh, mesh, torch.arange(mesh.n_verts), tmp_path / "a.jpg")
    assert not list(tmp_path.iterdir())


def test_pck_picture(tmp_path):
    g = torch.Generator().manual_seed(0)
    curves = {"strict": pck_curve(0.2 * torch.rand(200, generator=g)),
              "symmetric": pck_curve(0.1 * torch.rand(200, generator=g))}
    out = plot_pck(curves, tmp_path / "pck.png", title="TOSCA_r")
    assert out.read_bytes().startswith(PNG_MAGIC) and out.stat().st_size > 5_000
    with pytest.raises(VizError, match="no curves"):
        plot_pck({}, tmp_path / "empty.png")
    with pytest.raises(VizError, match=r"\(T,\)"):
        plot_pck({"bad": (torch.zeros(3), torch.zeros(4))}, tmp_path / "bad.png")
