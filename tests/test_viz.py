"""Pictures are written as non-empty PNG files, and bad inputs are refused."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from torch_fmaps.metrics import pck_curve
from torch_fmaps.viz import (VizError, contact_sheet, coordinate_colours, correspondence_figure, map_colours,
                             plot_correspondence, plot_pck, view_rotation)

from conftest import bumpy_sphere

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def test_coordinate_colours_span_unit_cube():
    rgb = coordinate_colours(bumpy_sphere(1).verts)
    assert rgb.shape[1] == 3 and rgb.min() == 0.0 and rgb.max() == 1.0


def test_map_colours_pull_the_source_colours_through_the_map():
    mesh = bumpy_sphere(1)
    perm = torch.randperm(mesh.n_verts, generator=torch.Generator().manual_seed(1))
    colours_x, colours_y = map_colours(mesh.verts, perm, mesh.n_verts, margin=0.1)
    assert colours_x.min() == pytest.approx(0.1) and colours_x.max() == pytest.approx(0.9)
    assert (colours_y == colours_x[perm.numpy()]).all()


@pytest.mark.parametrize("up", ["x", "y", "z"])
def test_view_rotation_is_the_camera_of_matplotlib_angles(up):
    """A rotation whose last row points to the camera: elevation above the plane, azimuth about ``up``."""
    e, a = np.radians(20.0), np.radians(-35.0)
    R = view_rotation(20.0, -35.0, up)
    assert np.allclose(R @ R.T, np.eye(3), atol=1e-15) and np.linalg.det(R) == pytest.approx(1.0)
    # the two axes the azimuth turns through (right-handed about the up axis), then the up axis
    first, second, vertical = np.eye(3)[{"z": [0, 1, 2], "y": [2, 0, 1], "x": [1, 2, 0]}[up]]
    towards = np.cos(e) * np.cos(a) * first + np.cos(e) * np.sin(a) * second + np.sin(e) * vertical
    assert np.allclose(R[2], towards, atol=1e-15)
    assert R[1] @ vertical > 0  # the camera's up leans along the up axis
    with pytest.raises(VizError, match="up must be"):
        view_rotation(0.0, 0.0, "w")


def test_sheets_refuse_bad_maps_and_other_formats(tmp_path):
    mesh = bumpy_sphere(1)
    v, f = mesh.verts.numpy(), mesh.faces.numpy()
    with pytest.raises(VizError, match="indices span"):
        correspondence_figure([(v, f, v, f, np.arange(len(v)) + 1)], tmp_path / "pairs.png")
    with pytest.raises(VizError, match="PNG"):
        contact_sheet([(v, f)], tmp_path / "sheet.jpg")
    assert not list(tmp_path.iterdir())
    data = contact_sheet([(v, f)] * 3, tmp_path / "sheet.png", columns=2).read_bytes()
    assert data.startswith(PNG_MAGIC) and len(data) > 5_000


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
