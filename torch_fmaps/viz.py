"""Pictures of meshes, maps and PCK curves (PNG, matplotlib, no display needed): the one renderer.

Figures are drawn on matplotlib's Agg canvas directly (``matplotlib.figure.Figure``), so this module
never touches pyplot's global backend or state and works on a headless machine. Every picture is
written atomically, as PNG only (:func:`save_png`).

What all pictures share:

- **colour of a map**: :func:`coordinate_colours` gives the source x the colours of its own vertex
  coordinates (RGB = position in the bounding box); :func:`map_colours` pulls them through a map,
  ``colour_y = colour_x[p2p_yx]``, so a good map shows the same smooth gradient on both shapes;
- **camera**: :func:`view_rotation`, matplotlib's elevation and azimuth about a chosen up axis;
- **shading**: flat Lambert shading of each face under a light fixed in camera space.

Two ways of drawing a mesh, and the pictures built on them:

- on a 3-D axis with matplotlib's own camera: :func:`plot_correspondence` (x beside y through a
  map, the picture of ``torch-fmaps match --png``);
- as flat polygons sorted back to front (painter's algorithm) in an orthographic view on a 2-D axis,
  which is fast enough for sheets of 5k-vertex meshes (:func:`draw_mesh`): :func:`contact_sheet`
  (a grid of shapes) and :func:`correspondence_figure` (ground-truth colour transfer, one pair a row);
- :func:`plot_pck`: one or several PCK curves with their AUC in the legend.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import torch

from ._io import atomic_write
from .errors import TorchFmapsError
from .geometry import face_cross
from .mesh import TriangleMesh
from .metrics import pck_auc

#: Direction of the light used for shading on 3-D axes (camera space, roughly from the upper left front).
LIGHT_DIR = np.array([-0.4, 0.5, 1.0]) / np.linalg.norm([-0.4, 0.5, 1.0])
#: Direction of the light of the flat (2-D axis) drawing, camera space (upper right front).
_FLAT_LIGHT = np.array([0.3, 0.5, 1.0]) / np.linalg.norm([0.3, 0.5, 1.0])

#: Coordinate order that puts the named axis last (matplotlib's vertical); a cyclic permutation.
_UP_AXES = {"x": [1, 2, 0], "y": [2, 0, 1], "z": [0, 1, 2]}


class VizError(TorchFmapsError):
    """Inputs that cannot be drawn (mismatched map, empty curves, unknown file type)."""


def coordinate_colours(verts: torch.Tensor | np.ndarray, margin: float = 0.0) -> np.ndarray:
    """``(n, 3)`` RGB: each coordinate rescaled to its range over the vertices.

    Args:
        verts: ``(n, 3)`` positions.
        margin: the colours span ``[margin, 1 - margin]`` (0: the whole unit cube; a margin keeps
            the darkest and brightest corners away from black and white).
    """
    v = torch.as_tensor(verts, dtype=torch.float64).cpu().numpy()
    low, high = v.min(axis=0), v.max(axis=0)
    return margin + (1.0 - 2.0 * margin) * (v - low) / np.where(high > low, high - low, 1.0)


def map_colours(verts_x: torch.Tensor | np.ndarray, p2p_yx: torch.Tensor | np.ndarray, n_y: int, *,
                margin: float = 0.0, name_x: str = "x", name_y: str = "y") -> tuple[np.ndarray, np.ndarray]:
    """Colours of x by its coordinates and of y pulled through the map.

    Args:
        verts_x: ``(n_x, 3)`` positions of the source x.
        p2p_yx: ``(n_y,)`` integer map, vertex of x for each vertex of y.
        n_y: the number of vertices of y.
        margin: as in :func:`coordinate_colours`.
        name_x, name_y: the shapes' names for the error messages.

    Returns:
        ``(colours_x (n_x, 3), colours_y (n_y, 3))`` with ``colours_y = colours_x[p2p_yx]``.

    Raises:
        VizError: the map is not one integer per vertex of y, or points outside x.
    """
    p2p_yx = torch.as_tensor(p2p_yx).cpu()
    n_x = len(verts_x)
    if p2p_yx.ndim != 1 or p2p_yx.numel() != n_y or p2p_yx.dtype.is_floating_point:
        raise VizError(f"p2p_yx must be an integer tensor of one entry per vertex of {name_y} "
                       f"({n_y}), got {p2p_yx.dtype} {tuple(p2p_yx.shape)}.")
    if int(p2p_yx.min()) < 0 or int(p2p_yx.max()) >= n_x:
        raise VizError(f"p2p_yx indices span [{int(p2p_yx.min())}, {int(p2p_yx.max())}] but "
                       f"{name_x} has {n_x} vertices.")
    colours_x = coordinate_colours(verts_x, margin)
    return colours_x, colours_x[p2p_yx.long().numpy()]


def view_rotation(elev: float, azim: float, up: str = "z") -> np.ndarray:
    """``(3, 3)`` world-to-camera rotation of matplotlib's camera angles about the axis ``up``.

    Rows: the camera's right, up and towards-the-camera directions in the mesh's coordinates
    (the camera looks along minus the last row).

    Args:
        elev: elevation in degrees above the plane orthogonal to ``up``.
        azim: azimuth in degrees about ``up``.
        up: the coordinate axis drawn vertically (``"x"``, ``"y"`` or ``"z"``).
    """
    if up not in _UP_AXES:
        raise VizError(f"up must be 'x', 'y' or 'z', got {up!r}.")
    e, a = np.radians(elev), np.radians(azim)
    towards_camera = np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])
    right = np.array([-np.sin(a), np.cos(a), 0.0])
    frame = np.stack([right, np.cross(towards_camera, right), towards_camera])  # in z-up coordinates
    rotation = np.empty_like(frame)
    rotation[:, _UP_AXES[up]] = frame  # back to the mesh's own coordinate order
    return rotation


def _face_colours(verts: np.ndarray, faces: np.ndarray, vertex_rgb: np.ndarray, light: np.ndarray, *,
                  ambient: float, two_sided: bool) -> tuple[np.ndarray, np.ndarray]:
    """Unit face normals ``(m, 3)`` and Lambert-shaded face colours ``(m, 3)`` (mean of the vertices').

    The shade is ``ambient + (1 - ambient) cos``, with the cosine between normal and ``light``
    (same coordinates as ``verts``) taken absolute (``two_sided``: winding may vary) or clipped at 0.
    """
    normals = face_cross(verts, faces)
    normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-30)
    cosine = normals @ light
    cosine = np.abs(cosine) if two_sided else np.clip(cosine, 0, 1)
    shade = ambient + (1.0 - ambient) * cosine
    return normals, np.clip(vertex_rgb[faces].mean(axis=1) * shade[:, None], 0, 1)


def save_png(fig, path: str | os.PathLike, dpi: int = 120) -> Path:
    """Write a matplotlib ``Figure`` (no pyplot needed) to ``path`` as PNG, atomically.

    Raises:
        VizError: ``path`` does not end in ``.png``.
    """
    path = Path(path)
    if path.suffix.lower() != ".png":
        raise VizError(f"{path}: pictures are written as PNG; use a .png file name.")
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    FigureCanvasAgg(fig)
    return atomic_write(path, lambda fh: fig.savefig(fh, format="png", dpi=dpi))


def _draw_mesh_3d(ax, mesh: TriangleMesh, vertex_rgb: np.ndarray, elev: float, azim: float, up: str = "z") -> None:
    """Draw a mesh with per-face colours and two-sided shading on a matplotlib 3-D axis."""
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    rotation = view_rotation(elev, azim, up)  # refuses an unknown ``up``
    light = rotation[:, _UP_AXES[up]].T @ LIGHT_DIR  # in matplotlib's z-up world
    verts = mesh.verts.cpu().numpy()[:, _UP_AXES[up]]  # a cyclic permutation: a rotation
    faces = mesh.faces.cpu().numpy()
    centre = 0.5 * (verts.min(axis=0) + verts.max(axis=0))  # bounding-box centre: nothing is cut off
    verts = (verts - centre) / max(float(np.ptp(verts, axis=0).max()), 1e-12)
    _, rgb = _face_colours(verts, faces, vertex_rgb, light, ambient=0.35, two_sided=True)
    ax.add_collection3d(Poly3DCollection(verts[faces], facecolors=rgb, edgecolors="none", linewidths=0))
    half = 0.5  # the shape lies in [-0.5, 0.5]³
    ax.set_xlim(-half, half)
    ax.set_ylim(-half, half)
    ax.set_zlim(-half, half)
    ax.set_box_aspect((1, 1, 1), zoom=1.35)  # matplotlib's 3D axes otherwise leave wide margins
    ax.view_init(elev=elev, azim=azim)
    ax.set_axis_off()


def draw_mesh(ax, verts: np.ndarray, faces: np.ndarray, vertex_colors: np.ndarray | None = None,
              *, elevation: float = 15.0, azimuth: float = 30.0, title: str | None = None) -> None:
    """Draw a mesh on a 2-D matplotlib axis: front faces, flat shaded, back to front, orthographic.

    Args:
        ax: a matplotlib ``Axes``.
        verts: ``(n, 3)`` positions (y up).
        faces: ``(m, 3)`` vertex indices, outward oriented.
        vertex_colors: ``(n, 3)`` RGB in [0, 1]; default light grey.
        elevation, azimuth: view angles in degrees (about the y axis).
        title: optional axis title.
    """
    from matplotlib.collections import PolyCollection

    cam = (verts - verts.mean(0)) @ view_rotation(elevation, azimuth, up="y").T
    base = np.full((len(verts), 3), 0.8) if vertex_colors is None else vertex_colors
    normal, colors = _face_colours(cam, faces, base, _FLAT_LIGHT, ambient=0.25, two_sided=False)
    tri = cam[faces]
    order = np.argsort(tri[:, :, 2].mean(1))
    order = order[normal[order, 2] > 0]  # the faces turned towards the camera
    ax.add_collection(PolyCollection(tri[order, :, :2], facecolors=colors[order], edgecolors="none",
                                     antialiased=False))
    lo, hi = cam[:, :2].min(0), cam[:, :2].max(0)
    half = 0.55 * float(np.max(hi - lo))
    mid = 0.5 * (lo + hi)
    ax.set_xlim(mid[0] - half, mid[0] + half)
    ax.set_ylim(mid[1] - half, mid[1] + half)
    ax.set_aspect("equal")
    ax.axis("off")
    if title:
        ax.set_title(title, fontsize=8)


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

    colours_x, colours_y = map_colours(mesh_x.verts, p2p_yx, mesh_y.n_verts, name_x=mesh_x.name,
                                       name_y=mesh_y.name)
    fig = Figure(figsize=(10, 5))
    for i, (mesh, rgb, label) in enumerate([(mesh_x, colours_x, f"source x: {mesh_x.name}"),
                                            (mesh_y, colours_y, f"target y: {mesh_y.name} (via map)")]):
        ax = fig.add_subplot(1, 2, i + 1, projection="3d")
        _draw_mesh_3d(ax, mesh, rgb, elev, azim, up)
        ax.set_title(label, fontsize=10)
    if title:
        fig.suptitle(title)
    fig.subplots_adjust(left=0, right=1, bottom=0, top=0.9, wspace=0)
    return save_png(fig, path, dpi)


def contact_sheet(meshes: Sequence[tuple[np.ndarray, np.ndarray]], path: str | os.PathLike, *,
                  titles: Sequence[str] | None = None, columns: int = 4, dpi: int = 110) -> Path:
    """Write a grid of shaded meshes to a PNG.

    Args:
        meshes: ``(verts (n, 3), faces (m, 3))`` per shape (y up).
        path: output ``.png`` (written atomically).
        titles: one caption per shape.
        columns: shapes per row.
        dpi: resolution.

    Returns:
        The written path.
    """
    from matplotlib.figure import Figure

    rows = -(-len(meshes) // columns)
    fig = Figure(figsize=(3 * columns, 3 * rows))
    axes = fig.subplots(rows, columns, squeeze=False)
    for i, ax in enumerate(axes.ravel()):
        if i < len(meshes):
            draw_mesh(ax, *meshes[i], title=None if titles is None else titles[i])
        else:
            ax.axis("off")
    fig.tight_layout()
    return save_png(fig, path, dpi)


def correspondence_figure(pairs: Sequence[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]],
                          path: str | os.PathLike, *, titles: Sequence[str] | None = None,
                          dpi: int = 110) -> Path:
    """Write ground-truth colour transfer for pairs: one row per pair, x left, y right.

    x is coloured by its own vertex positions; vertex ``j`` of y gets the colour of vertex
    ``p2p_yx[j]`` of x, so a correct map paints y like x in its own pose.

    Args:
        pairs: ``(verts_x (n_x, 3), faces_x, verts_y (n_y, 3), faces_y, p2p_yx (n_y,))`` each (y up).
        path: output ``.png`` (written atomically).
        titles: one caption per pair.
        dpi: resolution.

    Returns:
        The written path.
    """
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6, 3 * len(pairs)))
    axes = fig.subplots(len(pairs), 2, squeeze=False)
    for i, (vx, fx, vy, fy, p2p_yx) in enumerate(pairs):
        colors_x, colors_y = map_colours(vx, p2p_yx, len(vy), margin=0.1)
        caption = "" if titles is None else titles[i] + ": "
        draw_mesh(axes[i, 0], vx, fx, colors_x, title=f"{caption}x ({len(vx)} vertices)")
        draw_mesh(axes[i, 1], vy, fy, colors_y, title=f"y ({len(vy)} vertices), colours from x")
    fig.tight_layout()
    return save_png(fig, path, dpi)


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
    return save_png(fig, path, dpi)
