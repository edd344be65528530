"""The ``torch-fmaps`` command line."""

from __future__ import annotations

import argparse
import sys
import time
from typing import Sequence

from .errors import TorchFmapsError


def _cmd_info(args: argparse.Namespace) -> int:
    import numpy as np

    from .mesh import TriangleMesh
    from .spectral import SpectralBasis

    mesh = TriangleMesh.load(args.mesh, components="warn", allow_nonmanifold=True)
    _, edge_faces = mesh.edges_unique()
    labels = mesh.connected_components()
    print(f"{mesh.name}: {mesh.n_verts} vertices, {mesh.n_faces} faces, area {mesh.area:.6g}")
    print(f"  components: {np.unique(labels).size}; boundary edges: {int((edge_faces == 1).sum())}; "
          f"non-manifold edges: {int((edge_faces > 2).sum())}")
    t0 = time.perf_counter()
    basis = SpectralBasis.from_mesh(mesh, k=args.k, laplacian=args.laplacian, cache_dir=args.cache)
    seconds = time.perf_counter() - t0
    evals = basis.evals.numpy()
    print(f"  first {basis.k} eigenvalues ({args.laplacian} Laplacian, {seconds:.2f} s):")
    print("   " + " ".join(f"{x:.5g}" for x in evals[: min(10, basis.k)]) + (" ..." if basis.k > 10 else ""))
    print(f"  area-normalised λ_k·area/(4π) at k={basis.k - 1}: {evals[-1] * mesh.area / (4 * np.pi):.4g} "
          "(Weyl's law predicts about k)")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="torch-fmaps", description="Functional maps with descriptor "
                                     "commutativity: shape correspondence from mesh files.")
    sub = parser.add_subparsers(dest="command", required=True)

    info = sub.add_parser("info", help="check a mesh and print its spectrum")
    info.add_argument("mesh", help="OFF/OBJ/PLY file")
    info.add_argument("--k", type=int, default=30, help="number of eigenpairs (default 30)")
    info.add_argument("--laplacian", choices=["cotan", "robust"], default="cotan")
    info.add_argument("--cache", default=None, help="spectral cache directory (default $TORCH_FMAPS_CACHE)")
    info.set_defaults(func=_cmd_info)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``torch-fmaps`` console script."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except TorchFmapsError as exc:
        print(f"torch-fmaps {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
