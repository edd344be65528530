"""Pictures: correspondence by colour transfer, and PCK curves (PNG, matplotlib, no display needed).

Figures are drawn on matplotlib's Agg canvas directly (``matplotlib.figure.Figure``), so this module
never touches pyplot's global backend or state and works on a headless machine.

- :func:`plot_correspondence`: the source x coloured by its own vertex coordinates (RGB = position
  in the bounding box) and the target y coloured by pulling those colours through the map,
  ``colour_y = colour_x[p2p_yx]``; a good map shows the same smooth gradient on both shapes.
- :func:`plot_pck`: one or several PCK curves with their AUC in the legend.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path

import numpy as np
import torch

from ._io import atomic_write
from .errors import TorchFmapsError
from .mesh import TriangleMesh
from .metrics import pck_auc

#: Direction of the light used for shading (view space, roughly from the upper left front).
LIGHT_DIR = np.array([-0.4, 0.5, 1.0]) / np.linalg.norm([-0.4, 0.5, 1.0])


class VizError(TorchFmapsError):
    """Inputs that cannot be drawn (mismatched map, empty curves, unknown file type)."""


def coordinate_colours(verts: torch.Tensor) -> np.ndarray:
    """``(n, 3)`` RGB in ``[0, 1]``: each coordinate rescaled to its range over the vertices."""
    v = torch.as_tensor(verts, dtype=torch.float64).cpu().numpy()
    low, high = v.min(axis=0), v.max(axis=0)
    return (v - low) / np.where(high > low, high - low, 1.0)


def _save_png(fig, path: str | os.PathLike, dpi: int) -> Path:
    path = Path(path)
    if path.suffix.lower() != ".png":
        raise VizError(f"{path}: pictures are written as PNG; use a .png file name.")
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    FigureCanvasAgg(fig)
    return atomic_write(path, lambda fh: fig.savefig(fh, format="png", dpi=dpi))


_UP_AXES = {"x": [1, 2, 0], "y": [2, 0, 1], "z": [0, 1, 2]}


def _draw_mesh(ax, mesh: TriangleMesh, vertex_rgb: np.ndarray, elev: float, azim: float, up: str = "z") -> None:
    """Draw a mesh with per-face colours (mean of its vertices) and Lambert shading on a 3D axis."""
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    if up not in _UP_AXES:
        raise VizError(f"up must be 'x', 'y' or 'z', got {up!r}.")
    verts = mesh.verts.cpu().numpy()[:, _UP_AXES[up]]  # a cyclic permutation: a rotation
    faces = mesh.faces.cpu().numpy()
    centre = 0.5 * (verts.min(axis=0) + verts.max(axis=0))  # bounding-box centre: nothing is cut off
    verts = (verts - centre) / max(float(np.ptp(verts, axis=0).max()), 1e-12)
    tris = verts[faces]  # (m, 3, 3)
    normals = np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0])
    normals /= np.linalg.norm(normals, axis=1, keepdims=True).clip(1e-300)
    shade = 0.35 + 0.65 * np.abs(normals @ _view_light(elev, azim))  # two-sided: winding may vary
    rgb = vertex_rgb[faces].mean(axis=1) * shade[:, None]
    ax.add_collection3d(Poly3DCollection(tris, facecolors=rgb.clip(0, 1), edgecolors="none",
                                         linewidths=0))
    half = 0.5  # the shape lies in [-0.5, 0.5]³
    ax.set_xlim(-half, half)
    ax.set_ylim(-half, half)
    ax.set_zlim(-half, half)
    ax.set_box_aspect((1, 1, 1), zoom=1.35)  # matplotlib's 3D axes otherwise leave wide margins
    ax.view_init(elev=elev, azim=azim)
    ax.set_axis_off()


def _view_light(elev: float, azim: float) -> np.ndarray:
    """:data:`LIGHT_DIR` (camera space) expressed in world coordinates for matplotlib's camera."""
    e, a = np.radians(elev), np.radians(azim)
    towards_camera = np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])
    right = np.array([-np.sin(a), np.cos(a), 0.0])
    up = np.cross(towards_camera, right)
    return LIGHT_DIR[0] * right + LIGHT_DIR[1] * up + LIGHT_DIR[2] * towards_camera


def plot_correspondence(
    mesh_x: TriangleMesh,
    mesh_y: TriangleMesh,
    p2p_yx: torch.Tensor,
    path: str | os.PathLike,
    *,
    title: str | None = None,
    elev: float = 10.0,
    azim: float = -60.0,
    up: str = "z",
    dpi: int = 120,
) -> Path:
    """Write a PNG of x (coloured by its coordinates) beside y (coloured through the map).

    Args:
        mesh_x: the source x (``n_x`` vertices).
        mesh_y: the target y (``n_y`` vertices).
        p2p_yx: ``(n_y,)`` integer map, vertex of x for each vertex of y.
        path: output ``.png`` (written atomically; parent folders created).
        title: optional figure title (e.g. the error).
        elev, azim: matplotlib camera angles in degrees, the same for both shapes.
        up: the coordinate axis drawn vertically (TOSCA is ``"z"``-up, the synthetic shapes
            and most OBJ files ``"y"``-up).
        dpi: resolution.

    Returns:
        The path written.
    """
    from matplotlib.figure import Figure

    p2p_yx = torch.as_tensor(p2p_yx).cpu()
    if p2p_yx.ndim != 1 or p2p_yx.numel() != mesh_y.n_verts or p2p_yx.dtype.is_floating_point:
        raise VizError(f"p2p_yx must be an integer tensor of one entry per vertex of {mesh_y.name} "
                       f"({mesh_y.n_verts}), got {p2p_yx.dtype} {tuple(p2p_yx.shape)}.")
    if int(p2p_yx.min()) < 0 or int(p2p_yx.max()) >= mesh_x.n_verts:
        raise VizError(f"p2p_yx indices span [{int(p2p_yx.min())}, {int(p2p_yx.max())}] but "
                       f"{mesh_x.name} has {mesh_x.n_verts} vertices.")
    colours_x = coordinate_colours(mesh_x.verts)
    colours_y = colours_x[p2p_yx.long().numpy()]
    fig = Figure(figsize=(10, 5))
    for i, (mesh, rgb, label) in enumerate([(mesh_x, colours_x, f"source x: {mesh_x.name}"),
                                            (mesh_y, colours_y, f"target y: {mesh_y.name} (via map)")]):
        ax = fig.add_subplot(1, 2, i + 1, projection="3d")
        _draw_mesh(ax, mesh, rgb, elev, azim, up)
        ax.set_title(label, fontsize=10)
    if title:
        fig.suptitle(title)
    fig.subplots_adjust(left=0, right=1, bottom=0, top=0.9, wspace=0)
    return _save_png(fig, path, dpi)


def plot_pck(
    curves: Mapping[str, tuple[torch.Tensor, torch.Tensor]],
    path: str | os.PathLike,
    *,
    title: str | None = None,
    dpi: int = 120,
) -> Path:
    """Write a PNG of PCK curves, one line per entry, labelled with its AUC.

    Args:
        curves: ``label -> (thresholds (T,), fractions (T,))`` as from
            :func:`torch_fmaps.metrics.pck_curve` (thresholds in fractions of sqrt(area)).
        path: output ``.png``.
        title: optional axis title.
        dpi: resolution.

    Returns:
        The path written.
    """
    from matplotlib.figure import Figure

    if not curves:
        raise VizError("plot_pck: no curves given.")
    fig = Figure(figsize=(6, 4.5))
    ax = fig.add_subplot(1, 1, 1)
    for label, (thresholds, fractions) in curves.items():
        t = torch.as_tensor(thresholds, dtype=torch.float64)
        f = torch.as_tensor(fractions, dtype=torch.float64)
        if t.shape != f.shape or t.ndim != 1:
            raise VizError(f"plot_pck: curve {label!r} has thresholds {tuple(t.shape)} and fractions "
                           f"{tuple(f.shape)}; both must be (T,).")
        ax.plot(t.numpy(), 100.0 * f.numpy(), label=f"{label} (AUC {pck_auc(t, f):.3f})")
    ax.set_xlabel("geodesic error / sqrt(area)")
    ax.set_ylabel("% correspondences")
    ax.set_ylim(0, 100)
    ax.set_xlim(left=0)
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right", fontsize=8)
    if title:
        ax.set_title(title)
    fig.tight_layout()
    return _save_png(fig, path, dpi)
