"""The basis sizes the parts of :func:`torch_fmaps.match` need, checked before any eigen-solve.

A basis of ``k`` eigenpairs needs a mesh of more than ``k`` vertices, and several parts of the
pipeline ask for their own size: the layer (``k``), ZoomOut (``k_final``), the network of a learned
descriptor (its ``k_diffusion``: 96 for the shipped model) and the safeguard of
``descriptor="auto"`` (30 eigenfunctions). The eigen-solver only knows the number it was given
("k = 96 eigenpairs requested"), so a failure there named neither the part nor the setting; here it
names both.
"""

from __future__ import annotations

from typing import Any, Iterable, Mapping, NamedTuple

from .errors import MeshError, ShapeError
from .mesh import TriangleMesh
from .nn.model import DescriptorModel
from .safeguard import DEFAULT_K_LAPLACIAN, DEFAULT_K_SMOOTH

#: Eigenfunctions :class:`~torch_fmaps.safeguard.MapScorer` scores maps in (its defaults).
SAFEGUARD_K = max(DEFAULT_K_SMOOTH, DEFAULT_K_LAPLACIAN)


class BasisNeed(NamedTuple):
    """One part's basis size: ``k`` eigenpairs, what asks for them, and the setting that avoids it
    (a format string of ``n``, the largest size a mesh allows)."""

    k: int
    part: str
    fix: str


def basis_needs(cfg: Any, candidates: Mapping[str, Any]) -> list[BasisNeed]:
    """The basis sizes ``match`` with ``cfg`` (a :class:`~torch_fmaps.pipeline.MatchConfig`) and
    these candidate descriptors asks for, in pipeline order."""
    needs = [BasisNeed(cfg.k, f"the functional map's k = {cfg.k} eigenpairs", "k={n} or less")]
    if cfg.refines:
        needs.append(BasisNeed(cfg.k_final, f"ZoomOut's k_final = {cfg.k_final} eigenpairs", "k_final={n} or less"))
    if len(candidates) > 1:
        needs.append(BasisNeed(SAFEGUARD_K, f"the safeguard of descriptor='auto' ({SAFEGUARD_K} eigenfunctions)",
                               "descriptor='wks'"))
    for descriptor in candidates.values():
        if isinstance(descriptor, DescriptorModel):
            k = descriptor.config.k_diffusion
            needs.append(BasisNeed(k, f"the learned descriptor's operator basis (k = {k} eigenpairs, the "
                                      "model's k_diffusion)", "descriptor='wks'"))
    return needs


def check_basis_sizes(meshes: Iterable[TriangleMesh], cfg: Any, candidates: Mapping[str, Any]) -> None:
    """Refuse a mesh too small for a basis the pipeline needs, or a basis too small for the safeguard.

    Raises:
        MeshError: a mesh with no more vertices than some part's ``k``, naming every such part
            and the settings that fix them together.
        ShapeError: ``descriptor="auto"`` with a basis (``k_final``, or ``k`` without ZoomOut)
            smaller than the safeguard's eigenfunctions.
    """
    needs = basis_needs(cfg, candidates)
    for mesh in sorted(meshes, key=lambda m: m.n_verts):
        n = mesh.n_verts
        failing = [need for need in needs if need.k >= n]
        if failing:
            fixes = list(dict.fromkeys(need.fix.format(n=n - 1) for need in failing))
            parts = " and ".join(filter(None, [", ".join(need.part for need in failing[:-1]), failing[-1].part]))
            raise MeshError(f"{mesh.name}: {n} vertices, too few for {parts}; use {' and '.join(fixes)}, "
                            f"or a mesh with more than {max(need.k for need in failing)} vertices.")
    k_basis = max(cfg.k, cfg.k_final if cfg.zoomout else cfg.k)
    if len(candidates) > 1 and k_basis < SAFEGUARD_K:
        raise ShapeError(f"descriptor='auto' scores its candidate maps in {SAFEGUARD_K} eigenfunctions, but the "
                         f"basis has only {k_basis} (k_final, or k without ZoomOut); use k_final={SAFEGUARD_K} "
                         f"or more (k={SAFEGUARD_K} without ZoomOut), or descriptor='wks' or descriptor='learned'.")
