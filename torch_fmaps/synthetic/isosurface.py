"""Zero level set of a scalar field sampled on a grid, by marching tetrahedra.

Every grid cube is split into the six tetrahedra of the Kuhn (Freudenthal) subdivision along its
main diagonal. This subdivision is consistent across neighbouring cubes, so the extracted surface
is a closed 2-manifold whenever no sample is exactly zero and the field is positive on the grid
boundary (both enforced here). Each tetrahedron contributes 0, 1 or 2 triangles; triangles are
oriented so that their normals point from the negative (inside) to the positive (outside) region.
Only cubes whose corners change sign are visited.
"""

from __future__ import annotations

import itertools

import numpy as np

#: The six tetrahedra of a cube as corner indices; corner ``c`` has offset ``((c>>2)&1, (c>>1)&1, c&1)``.
_KUHN_TETS = np.array(
    [[0, (1 << (2 - a)), (1 << (2 - a)) | (1 << (2 - b)), 7]
     for a, b, _ in itertools.permutations(range(3))],
    dtype=np.int64,
)
_CORNER_OFFSETS = np.array([[(c >> 2) & 1, (c >> 1) & 1, c & 1] for c in range(8)], dtype=np.int64)


def marching_tetrahedra(values: np.ndarray, spacing: float, origin: np.ndarray,
                        eps: float = 1e-3) -> tuple[np.ndarray, np.ndarray]:
    """Triangulate the zero level set of ``values``.

    Args:
        values: ``(nx, ny, nz)`` field samples at grid nodes ``origin + spacing * (i, j, k)``,
            negative inside; the boundary layer of nodes must be positive.
        spacing: grid step ``h``.
        origin: ``(3,)`` position of node ``(0, 0, 0)``.
        eps: samples with ``|value| < eps · spacing`` are moved to ``+eps · spacing``, so no
            vertex sits on a node (which would give zero-area triangles).

    Returns:
        ``(verts, faces)``: ``(n, 3)`` float64 positions (grid frame) and ``(m, 3)`` int64 faces,
        outward oriented; one vertex per grid edge crossing the surface.
    """
    tol = eps * spacing
    f = np.where(np.abs(values) < tol, tol, values).astype(np.float64)
    nx, ny, nz = f.shape
    strides = np.array([ny * nz, nz, 1], dtype=np.int64)
    flat = f.ravel()

    # cubes with a sign change among their 8 corners
    inside = f < 0
    corner_views = [inside[dx:nx - 1 + dx, dy:ny - 1 + dy, dz:nz - 1 + dz] for dx, dy, dz in _CORNER_OFFSETS]
    n_in = np.sum(corner_views, axis=0)
    active = np.argwhere((n_in > 0) & (n_in < 8))  # (c, 3) cube base indices
    base = active @ strides  # (c,)
    corner_ids = base[:, None] + _CORNER_OFFSETS @ strides  # (c, 8)
    tets = corner_ids[:, _KUHN_TETS].reshape(-1, 4)  # (6c, 4) node ids
    tin = flat[tets] < 0
    count = tin.sum(axis=1)
    crossing = (count > 0) & (count < 4)
    tets, tin, count = tets[crossing], tin[crossing], count[crossing]

    tri_edges = []  # list of (t, 3, 2) node-id pairs per triangle corner
    # one vertex on the minority side: a single triangle around it
    lone_mask = count != 2
    if lone_mask.any():
        t, ins = tets[lone_mask], tin[lone_mask]
        minority = np.where(count[lone_mask, None] == 1, ins, ~ins)
        order = np.argsort(~minority, axis=1, kind="stable")  # the lone corner first
        sorted_ids = np.take_along_axis(t, order, axis=1)
        lone = sorted_ids[:, :1]
        tri_edges.append(np.stack([np.repeat(lone, 3, axis=1), sorted_ids[:, 1:]], axis=2))
    # two inside, two outside: a quad split into two triangles
    quad_mask = count == 2
    if quad_mask.any():
        t, ins = tets[quad_mask], tin[quad_mask]
        order = np.argsort(~ins, axis=1, kind="stable")  # inside corners first
        s = np.take_along_axis(t, order, axis=1)
        i, j, k, l = s[:, 0], s[:, 1], s[:, 2], s[:, 3]
        ik, il, jl, jk = (np.stack(p, axis=1) for p in ((i, k), (i, l), (j, l), (j, k)))
        tri_edges.append(np.stack([ik, il, jl], axis=1))
        tri_edges.append(np.stack([ik, jl, jk], axis=1))
    if not tri_edges:
        return np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64)
    edges = np.concatenate(tri_edges, axis=0)  # (m, 3, 2)

    # one vertex per distinct grid edge, placed by linear interpolation
    edges = np.sort(edges, axis=2)
    keys = edges[..., 0] * flat.size + edges[..., 1]
    uniq, faces = np.unique(keys.ravel(), return_inverse=True)
    faces = faces.reshape(-1, 3).astype(np.int64)
    a, b = uniq // flat.size, uniq % flat.size
    fa, fb = flat[a], flat[b]
    t = fa / (fa - fb)
    pa = np.stack(np.unravel_index(a, f.shape), axis=1).astype(np.float64)
    pb = np.stack(np.unravel_index(b, f.shape), axis=1).astype(np.float64)
    verts = origin + spacing * (pa + t[:, None] * (pb - pa))

    # orient outwards: the normal must point along the field's increase
    tri = verts[faces]
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    e = edges[:, 0]  # a grid edge of each triangle: inside -> outside direction
    inner = np.where((flat[e[:, 0]] < 0)[:, None], e[:, :1], e[:, 1:])[:, 0]
    outer = np.where((flat[e[:, 0]] < 0)[:, None], e[:, 1:], e[:, :1])[:, 0]
    direction = np.stack(np.unravel_index(outer, f.shape), 1) - np.stack(np.unravel_index(inner, f.shape), 1)
    flip = np.einsum("md,md->m", normal, direction) < 0
    faces[flip] = faces[flip][:, [0, 2, 1]]
    return verts, faces
