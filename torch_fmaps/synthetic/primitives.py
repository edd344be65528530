"""Implicit solids: round cones and ellipsoids, blended by a smooth union.

Distances are (approximately) signed Euclidean distances, negative inside. The body's field is
the smooth minimum of its primitives' distances, so neighbouring parts fuse with a fillet whose
size is each primitive's ``blend`` radius. All evaluation is vectorised over points; loops run
over the (few dozen) primitives only.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np


@dataclass(frozen=True)
class RoundCone:
    """Convex hull of two spheres: centres ``a``, ``b`` ``(3,)``, radii ``ra``, ``rb``.

    ``owner`` is the skeleton joint whose transform moves the primitive; ``blend`` the fillet
    radius used when it is fused with the rest of the body.
    """

    a: np.ndarray
    b: np.ndarray
    ra: float
    rb: float
    owner: int
    blend: float

    def distance(self, points: np.ndarray) -> np.ndarray:
        """Exact signed distance ``(N,)`` of ``(N, 3)`` points."""
        axis = self.b - self.a
        length = float(np.linalg.norm(axis))
        ra, rb = self.ra, self.rb
        rel = points - self.a
        if length <= abs(ra - rb) + 1e-12:  # one sphere contains the other
            big_centre, big_r = (self.a, ra) if ra >= rb else (self.b, rb)
            return np.linalg.norm(points - big_centre, axis=1) - big_r
        unit = axis / length
        u = rel @ unit  # axial coordinate
        v = np.sqrt(np.maximum(np.einsum("nd,nd->n", rel, rel) - u * u, 0.0))  # radial
        sin = (ra - rb) / length  # the side's normal is (sin, cos) in the (u, v) half-plane
        cos = np.sqrt(1.0 - sin * sin)
        along = u * cos - v * sin  # position along the side line; 0 at a's tangent point
        d_side = u * sin + v * cos - ra
        d_a = np.hypot(u, v) - ra
        d_b = np.hypot(u - length, v) - rb
        return np.where(along < 0.0, d_a, np.where(along > length * cos, d_b, d_side))

    def core(self, points: np.ndarray) -> np.ndarray:
        """``(N, 3)`` nearest points on the axis segment ``a``-``b``."""
        axis = self.b - self.a
        t = np.clip((points - self.a) @ axis / max(float(axis @ axis), 1e-24), 0.0, 1.0)
        return self.a + t[:, None] * axis

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Axis-aligned bounding box ``(lo, hi)``, each ``(3,)``."""
        lo = np.minimum(self.a - self.ra, self.b - self.rb)
        hi = np.maximum(self.a + self.ra, self.b + self.rb)
        return lo, hi

    @property
    def radius(self) -> float:
        """Typical cross-section radius (mean of the two)."""
        return 0.5 * (self.ra + self.rb)

    def scaled(self, s: float) -> "RoundCone":
        """Copy with every length multiplied by ``s``."""
        return replace(self, a=self.a * s, b=self.b * s, ra=self.ra * s, rb=self.rb * s, blend=self.blend * s)

    def thickened(self, min_radius: float) -> "RoundCone":
        """Copy with both radii at least ``min_radius``."""
        return replace(self, ra=max(self.ra, min_radius), rb=max(self.rb, min_radius))


@dataclass(frozen=True)
class Ellipsoid:
    """Ellipsoid with centre ``(3,)``, orthonormal principal ``axes`` ``(3, 3)`` (rows) and
    semi-axis ``radii`` ``(3,)``; ``owner`` and ``blend`` as for :class:`RoundCone`."""

    centre: np.ndarray
    axes: np.ndarray
    radii: np.ndarray
    owner: int
    blend: float

    def distance(self, points: np.ndarray) -> np.ndarray:
        """Approximate signed distance ``(N,)`` (exact on the surface, first order near it)."""
        local = (points - self.centre) @ self.axes.T
        k0 = np.linalg.norm(local / self.radii, axis=1)
        k1 = np.linalg.norm(local / self.radii**2, axis=1)
        return k0 * (k0 - 1.0) / np.maximum(k1, 1e-12)

    def core(self, points: np.ndarray) -> np.ndarray:
        """``(N, 3)`` copies of the centre."""
        return np.broadcast_to(self.centre, points.shape)

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Axis-aligned bounding box ``(lo, hi)``, each ``(3,)``."""
        half = np.sqrt(((self.axes * self.radii[:, None]) ** 2).sum(axis=0))
        return self.centre - half, self.centre + half

    @property
    def radius(self) -> float:
        """Typical cross-section radius (geometric mean of the two smallest semi-axes)."""
        r = np.sort(self.radii)
        return float(np.sqrt(r[0] * r[1]))

    def scaled(self, s: float) -> "Ellipsoid":
        """Copy with every length multiplied by ``s``."""
        return replace(self, centre=self.centre * s, radii=self.radii * s, blend=self.blend * s)

    def thickened(self, min_radius: float) -> "Ellipsoid":
        """Copy with every semi-axis at least ``min_radius``."""
        return replace(self, radii=np.maximum(self.radii, min_radius))


Primitive = RoundCone | Ellipsoid


def smooth_min(d1: np.ndarray, d2: np.ndarray, blend: float) -> np.ndarray:
    """Quadratic smooth minimum: ``min(d1, d2)`` minus a fillet where they differ by < ``blend``."""
    if blend <= 0:
        return np.minimum(d1, d2)
    h = np.maximum(blend - np.abs(d1 - d2), 0.0) / blend
    return np.minimum(d1, d2) - 0.25 * blend * h * h


def primitive_distances(primitives: list[Primitive], points: np.ndarray) -> np.ndarray:
    """Signed distances ``(N, P)`` of ``(N, 3)`` points to every primitive."""
    return np.stack([p.distance(points) for p in primitives], axis=1)


def nearby_points(primitives: list[Primitive], points: np.ndarray, margin: float) -> list[np.ndarray]:
    """For each primitive, the indices of the ``(N, 3)`` points inside its bounding box grown by
    its fillet plus ``margin`` (elsewhere its distance exceeds ``margin``)."""
    out = []
    for p in primitives:
        lo, hi = p.bounds()
        grow = p.blend + margin
        out.append(np.flatnonzero(np.all((points >= lo - grow) & (points <= hi + grow), axis=1)))
    return out


def body_field(primitives: list[Primitive], points: np.ndarray, margin: float | None = None,
               nearby: list[np.ndarray] | None = None) -> np.ndarray:
    """The body's implicit function ``(N,)`` at ``(N, 3)`` points (negative inside).

    With ``margin``, each primitive is evaluated only at the points of
    :func:`nearby_points` (or the given ``nearby`` index lists, one per primitive), so the
    result is exact wherever the field is below ``margin`` and stays above it (possibly
    ``inf``) elsewhere.
    """
    field = np.full(points.shape[0], np.inf)
    if margin is None and nearby is None:
        for p in primitives:
            field = smooth_min(field, p.distance(points), p.blend)
        return field
    if nearby is None:
        nearby = nearby_points(primitives, points, margin)
    for p, idx in zip(primitives, nearby):
        field[idx] = smooth_min(field[idx], p.distance(points[idx]), p.blend)
    return field


def sample_body_field(primitives: list[Primitive], rotation: np.ndarray, origin: np.ndarray,
                      spacing: float, shape: tuple[int, int, int], *, block: int = 6,
                      lipschitz: float = 1.5) -> np.ndarray:
    """The body field on a rotated grid, evaluated exactly only in a band around the surface.

    Node ``(i, j, k)`` sits at world position ``rotation @ (origin + spacing * (i, j, k))``.
    The grid is cut into cubic blocks of ``block`` nodes per side; the field is evaluated at each
    block centre, and a block whose centre value exceeds (``lipschitz`` times) its half-diagonal
    cannot contain the surface: its nodes only get the sign of the centre value (times a large
    magnitude), which is all that level-set extraction reads there.

    Args:
        primitives: the body's parts.
        rotation: ``(3, 3)`` grid-to-world rotation.
        origin: ``(3,)`` grid-frame position of node ``(0, 0, 0)``.
        spacing: grid step.
        shape: number of nodes per axis.
        block: block size in nodes.
        lipschitz: safety factor on the distance bound (the ellipsoid distance is approximate).

    Returns:
        ``shape`` array of field values, negative inside.
    """
    shape_arr = np.array(shape)
    n_blocks = -(-shape_arr // block)
    block_idx = np.stack(np.meshgrid(*[np.arange(n) for n in n_blocks], indexing="ij"), -1).reshape(-1, 3)
    centres = origin + spacing * (block * block_idx + 0.5 * (block - 1))
    half_diagonal = 0.5 * (block - 1) * spacing * np.sqrt(3.0)
    threshold = lipschitz * half_diagonal + 2.0 * spacing
    centre_field = body_field(primitives, centres @ rotation.T, margin=threshold)
    near = np.abs(centre_field) <= threshold
    far = 1e3 * spacing * float(shape_arr.max())
    coarse_sign = np.where(centre_field < 0, -far, far).reshape(tuple(n_blocks))
    fine_shape = tuple(int(n) * block for n in n_blocks)
    field = np.broadcast_to(coarse_sign[:, None, :, None, :, None],
                            (n_blocks[0], block, n_blocks[1], block, n_blocks[2], block))
    field = field.reshape(fine_shape)[: shape[0], : shape[1], : shape[2]].copy()

    # exact values in the near blocks, each primitive evaluated only in blocks its box reaches
    offsets = np.stack(np.meshgrid(*[np.arange(block)] * 3, indexing="ij"), -1).reshape(-1, 3)
    nodes = (block * block_idx[near])[:, None, :] + offsets[None]  # (b, block^3, 3) node indices
    points = (origin + spacing * nodes) @ rotation.T  # (b, block^3, 3) world positions
    near_centres = centres[near] @ rotation.T
    values = np.full(nodes.shape[:2], far)
    for p in primitives:
        lo, hi = p.bounds()
        grow = p.blend + 2.0 * spacing + half_diagonal
        rows = np.flatnonzero(np.all((near_centres >= lo - grow) & (near_centres <= hi + grow), axis=1))
        if rows.size:
            d = p.distance(points[rows].reshape(-1, 3)).reshape(rows.size, -1)
            values[rows] = smooth_min(values[rows], d, p.blend)
    inside = np.all(nodes < shape_arr, axis=2)
    kept = nodes[inside]
    field[kept[:, 0], kept[:, 1], kept[:, 2]] = values[inside]
    return field
