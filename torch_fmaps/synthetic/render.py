"""PNG pictures of synthetic shapes: a contact sheet and ground-truth colour transfer.

Meshes are drawn with matplotlib as flat-shaded polygons sorted back to front (painter's
algorithm) in an orthographic view, which is fast enough for sheets of 5k-vertex meshes.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Sequence

import numpy as np

from .._io import atomic_write

_LIGHT = np.array([0.3, 0.5, 1.0]) / np.linalg.norm([0.3, 0.5, 1.0])


def _view_rotation(elevation: float, azimuth: float) -> np.ndarray:
    """``(3, 3)`` world-to-camera rotation; the camera looks along -z of its frame, y up."""
    a, e = np.radians(azimuth), np.radians(elevation)
    turn = np.array([[np.cos(a), 0, -np.sin(a)], [0, 1, 0], [np.sin(a), 0, np.cos(a)]])
    tilt = np.array([[1, 0, 0], [0, np.cos(e), -np.sin(e)], [0, np.sin(e), np.cos(e)]])
    return tilt @ turn


def draw_mesh(ax, verts: np.ndarray, faces: np.ndarray, vertex_colors: np.ndarray | None = None,
              *, elevation: float = 15.0, azimuth: float = 30.0, title: str | None = None) -> None:
    """Draw a mesh on a 2-D matplotlib axis.

    Args:
        ax: a matplotlib ``Axes``.
        verts: ``(n, 3)`` positions (y up).
        faces: ``(m, 3)`` vertex indices, outward oriented.
        vertex_colors: ``(n, 3)`` RGB in [0, 1]; default light grey.
        elevation, azimuth: view angles in degrees.
        title: optional axis title.
    """
    from matplotlib.collections import PolyCollection

    cam = (verts - verts.mean(0)) @ _view_rotation(elevation, azimuth).T
    tri = cam[faces]
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-30)
    front = normal[:, 2] > 0
    shade = 0.25 + 0.75 * np.clip(normal @ _LIGHT, 0, 1)
    base = np.full((len(faces), 3), 0.8) if vertex_colors is None else vertex_colors[faces].mean(1)
    colors = np.clip(base * shade[:, None], 0, 1)
    order = np.argsort(tri[:, :, 2].mean(1))
    order = order[front[order]]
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


def position_colors(points: np.ndarray) -> np.ndarray:
    """``(n, 3)`` RGB colours from ``(n, 3)`` positions (min-max normalised per axis)."""
    lo, hi = points.min(0), points.max(0)
    return 0.1 + 0.8 * (points - lo) / np.maximum(hi - lo, 1e-12)


def _save_figure(fig, path: str | os.PathLike, dpi: int) -> Path:
    import matplotlib.pyplot as plt

    path = Path(path)
    atomic_write(path, lambda fh: fig.savefig(fh, format="png", dpi=dpi))
    plt.close(fig)
    return path


def contact_sheet(meshes: Sequence[tuple[np.ndarray, np.ndarray]], path: str | os.PathLike, *,
                  titles: Sequence[str] | None = None, columns: int = 4, dpi: int = 110) -> Path:
    """Write a grid of shaded meshes to a PNG.

    Args:
        meshes: ``(verts (n, 3), faces (m, 3))`` per shape.
        path: output PNG.
        titles: one caption per shape.
        columns: shapes per row.

    Returns:
        The written path.
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    rows = -(-len(meshes) // columns)
    fig, axes = plt.subplots(rows, columns, figsize=(3 * columns, 3 * rows), squeeze=False)
    for i, ax in enumerate(axes.ravel()):
        if i < len(meshes):
            draw_mesh(ax, *meshes[i], title=None if titles is None else titles[i])
        else:
            ax.axis("off")
    fig.tight_layout()
    return _save_figure(fig, path, dpi)


def correspondence_figure(pairs: Sequence[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]],
                          path: str | os.PathLike, *, titles: Sequence[str] | None = None,
                          dpi: int = 110) -> Path:
    """Write ground-truth colour transfer for pairs: one row per pair, x left, y right.

    x is coloured by its own vertex positions; vertex ``j`` of y gets the colour of vertex
    ``p2p_yx[j]`` of x, so a correct map paints y like x in its own pose.

    Args:
        pairs: ``(verts_x (n_x, 3), faces_x, verts_y (n_y, 3), faces_y, p2p_yx (n_y,))`` each.
        path: output PNG.
        titles: one caption per pair.

    Returns:
        The written path.
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(pairs), 2, figsize=(6, 3 * len(pairs)), squeeze=False)
    for i, (vx, fx, vy, fy, p2p_yx) in enumerate(pairs):
        colors_x = position_colors(vx)
        caption = "" if titles is None else titles[i] + ": "
        draw_mesh(axes[i, 0], vx, fx, colors_x, title=f"{caption}x ({len(vx)} vertices)")
        draw_mesh(axes[i, 1], vy, fy, colors_x[p2p_yx], title=f"y ({len(vy)} vertices), colours from x")
    fig.tight_layout()
    return _save_figure(fig, path, dpi)
