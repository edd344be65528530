"""What each ``torch-fmaps`` command does. Heavy imports (torch, the pipeline) happen inside.

Every command checks its output paths (:mod:`torch_fmaps.cli.outputs`) before it computes
anything, and writes every file atomically.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ..config import MatchConfig
from ..errors import TorchFmapsError
from .outputs import check_distinct, check_output_dir, check_output_file
from .parser import DEFAULT_DESCRIPTOR

if TYPE_CHECKING:
    from ..pipeline import DescriptorSpec, MatchResult


class FlagError(TorchFmapsError):
    """Command-line flags that contradict each other or are missing their partner."""


# ------------------------------------------------------------------ options -> library arguments
def match_config(args: argparse.Namespace) -> MatchConfig:
    """The :class:`MatchConfig` of the pipeline flags; contradicting flags are an error."""
    d = MatchConfig()
    if args.no_zoomout:
        given = [flag for flag, value in (("--k-final", args.k_final), ("--zoomout-step", args.zoomout_step),
                                          ("--zoomout-samples", args.zoomout_samples)) if value is not None]
        if given:
            raise FlagError(f"{' and '.join(given)} only apply to ZoomOut, which --no-zoomout turns off; "
                            "drop one or the other.")
    k_final = d.k_final if args.k_final is None else args.k_final
    if args.k < 2:
        raise FlagError(f"--k must be at least 2, got --k {args.k}.")
    if not args.no_zoomout and k_final < args.k:
        default = " (its default)" if args.k_final is None else ""
        raise FlagError(f"need 2 <= --k <= --k-final, got --k {args.k} --k-final {k_final}{default}; "
                        f"give --k-final {args.k} or more, or --no-zoomout.")
    return replace(d, k=args.k, k_final=args.k if args.no_zoomout else k_final, zoomout=not args.no_zoomout,
                   w_orient=args.w_orient, adapt_steps=args.adapt,
                   zoomout_samples=d.zoomout_samples if args.zoomout_samples is None else args.zoomout_samples,
                   zoomout_step=d.zoomout_step if args.zoomout_step is None else args.zoomout_step,
                   unit_area=not args.keep_relative_scale, max_verts=args.max_verts, components=args.components,
                   nonmanifold=args.nonmanifold, holes=args.holes, laplacian=args.laplacian)


@dataclass(frozen=True)
class DescriptorChoice:
    """The descriptor flags, small enough to send to worker processes: ``--descriptor`` and ``--model``."""

    name: str
    model: str | None = None

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> "DescriptorChoice":
        name = args.descriptor or DEFAULT_DESCRIPTOR
        if name == "wks":
            if args.adapt:
                raise FlagError("--adapt needs a learned descriptor; drop --descriptor wks.")
            if args.model is not None:
                raise FlagError("--model is a learned descriptor; drop --descriptor wks to use it.")
        if args.model is not None and not Path(args.model).is_file():
            from ..errors import CheckpointError

            raise CheckpointError(f"--model {args.model}: no such checkpoint file; check the path.")
        return cls(name, args.model)

    def spec(self) -> "DescriptorSpec":
        """What ``match(descriptor=...)`` gets: a name, a model, or candidates."""
        if self.model is None:
            return self.name
        from ..nn.model import DescriptorModel

        model = DescriptorModel.load(self.model).eval()
        return {"learned": model, "wks": None} if self.name == "auto" else model


# ------------------------------------------------------------------ output
def print_result(result: "MatchResult", label: str = "") -> None:
    """The safeguard's choice, the stage timings and (with ground truth) the errors, one line each."""
    from ..safeguard import DEFAULT_W_ISOMETRY

    if result.candidates:  # the safeguard ran: say which map it kept and why
        scores = ", ".join(f"{name} {s.score:.3f} (orientation {s.orientation:.3f}, Laplacian {s.laplacian:.3f})"
                           for name, s in result.candidates.items())
        print(f"{label}safeguard: picked {result.picked}, the highest score = orientation agreement - "
              f"{DEFAULT_W_ISOMETRY:g} x Laplacian residual: {scores}; a mirror map has orientation near 0")
    stages = ", ".join(f"{name} {sec:.2f} s" for name, sec in result.timings.items())
    print(f"{label}timings: {stages}")
    if result.errors is not None:
        sym = result.errors.symmetric_x100
        sym_txt = "" if sym is None else f", symmetric-allowed {sym:.2f}"
        print(f"{label}mean geodesic error x100: {result.errors.strict_x100:.2f}{sym_txt} "
              f"(before refinement {result.errors_init.strict_x100:.2f})")


def write_map(path: str | Path, p2p_yx) -> None:
    """Write a point map, one 0-based vertex of x per line (line j: vertex j of y), atomically."""
    from .._io import atomic_write

    text = "\n".join(str(int(i)) for i in p2p_yx.tolist()) + "\n"
    atomic_write(path, lambda fh: fh.write(text.encode()))


def write_table(path: Path, header: list[str], rows: list[list[Any]]) -> None:
    """A tab-separated table, written atomically."""
    from .._io import atomic_write

    text = "\n".join("\t".join(str(v) for v in row) for row in [header, *rows]) + "\n"
    atomic_write(path, lambda fh: fh.write(text.encode()))


# ------------------------------------------------------------------ commands
def cmd_info(args: argparse.Namespace) -> int:
    import numpy as np

    from ..mesh import TriangleMesh
    from ..prepare import prepare_mesh
    from ..spectral import SpectralBasis

    mesh = TriangleMesh.load(args.mesh)
    _, edge_faces = mesh.edges_unique()
    labels = mesh.connected_components()
    print(f"{mesh.name}: {mesh.n_verts} vertices, {mesh.n_faces} faces, area {mesh.area:.6g}")
    print(f"  components: {np.unique(labels).size}; boundary edges: {int((edge_faces == 1).sum())}; "
          f"non-manifold edges: {int((edge_faces > 2).sum())}")
    notes = prepare_mesh(mesh).notes
    print(f"  match repairs: {'; '.join(notes) if notes else 'none needed'}")
    t0 = time.perf_counter()
    basis = SpectralBasis.from_mesh(mesh, k=args.k, laplacian=args.laplacian, cache_dir=args.cache)
    seconds = time.perf_counter() - t0
    evals = basis.evals.numpy()
    print(f"  first {basis.k} eigenvalues ({args.laplacian} Laplacian, {seconds:.2f} s):")
    print("   " + " ".join(f"{x:.5g}" for x in evals[: min(10, basis.k)]) + (" ..." if basis.k > 10 else ""))
    print(f"  area-normalised λ_k·area/(4π) at k={basis.k - 1}: {evals[-1] * mesh.area / (4 * np.pi):.4g} "
          "(Weyl's law predicts about k)")
    return 0


def cmd_match(args: argparse.Namespace) -> int:
    if args.pairs is not None:
        from .batch import match_pairs

        return match_pairs(args)
    if args.out_dir is not None:
        raise FlagError("--out-dir goes with --pairs FILE; for one pair give --out FILE.")
    if args.x is None or args.y is None or args.out is None:
        missing = [name for name, v in (("X", args.x), ("Y", args.y), ("--out", args.out)) if v is None]
        raise FlagError(f"match needs X Y --out MAP (missing {', '.join(missing)}), or --pairs FILE --out-dir DIR.")
    if (args.gt_x is None) != (args.gt_y is None):
        raise FlagError("give both --gt-x and --gt-y (ground truth of both shapes), or neither.")
    if args.sym_gt_x is not None and args.gt_x is None:
        raise FlagError("--sym-gt-x needs --gt-x and --gt-y (it is the mirror of that ground truth).")
    outputs = {"--out": check_output_file(args.out, "--out")}
    if args.png:
        outputs["--png"] = check_output_file(args.png, "--png")
    check_distinct(outputs)
    config, descriptor = match_config(args), DescriptorChoice.from_args(args)

    from ..data import read_vts
    from ..mesh import TriangleMesh
    from ..pipeline import match
    from ..viz import plot_correspondence

    mesh_x, mesh_y = TriangleMesh.load(args.x), TriangleMesh.load(args.y)
    gt = sym = None
    if args.gt_x is not None:
        gt = (read_vts(args.gt_x, mesh_x.n_verts), read_vts(args.gt_y, mesh_y.n_verts))
        if args.sym_gt_x is not None:
            sym = read_vts(args.sym_gt_x, mesh_x.n_verts)
    result = match(mesh_x, mesh_y, config=config, descriptor=descriptor.spec(), gt=gt, sym_gt_x=sym,
                   cache_dir=args.cache)
    write_map(args.out, result.p2p_yx)
    print(f"wrote {args.out}: {mesh_y.n_verts} lines, vertex of {mesh_x.name} for each vertex of {mesh_y.name}")
    print_result(result)
    if args.png:
        plot_correspondence(mesh_x, mesh_y, result.p2p_yx, args.png, up=args.up)
        print(f"wrote {args.png}")
    return 0


def cmd_demo(args: argparse.Namespace) -> int:
    out = check_output_dir(args.out, "--out")
    config, descriptor = match_config(args), DescriptorChoice.from_args(args)

    import torch

    from ..pipeline import match
    from ..synthetic import PairConfig, make_pair
    from ..viz import plot_correspondence

    print(f"making synthetic pair (seed {args.seed}, about {args.n_verts} vertices) ...", flush=True)
    t0 = time.perf_counter()
    pair = make_pair(seed=args.seed, config=PairConfig(n_verts=args.n_verts))
    print(f"  {pair.kind}: x {pair.x.n_verts} vertices, y {pair.y.n_verts} vertices, "
          f"{time.perf_counter() - t0:.2f} s", flush=True)
    gt = (pair.p2p_yx, torch.arange(pair.y.n_verts))
    result = match(pair.x, pair.y, config=config, descriptor=descriptor.spec(), gt=gt, cache_dir=args.cache)
    print_result(result)
    write_map(out / "map.txt", result.p2p_yx)
    png = out / "demo_match.png"
    err = "" if result.errors is None else f": error x100 {result.errors.strict_x100:.2f}"
    plot_correspondence(pair.x, pair.y, result.p2p_yx, png, up="y", title=f"synthetic {pair.kind} pair{err}")
    print(f"wrote {out / 'map.txt'} and {png}")
    return 0


def cmd_eval(args: argparse.Namespace) -> int:
    from .batch import evaluate_dataset

    return evaluate_dataset(args)


def cmd_synth(args: argparse.Namespace) -> int:
    """``torch-fmaps synth``: write synthetic shapes in the TOSCA_r layout."""
    out = check_output_dir(str(args.out_dir), "OUT_DIR")
    from ..synthetic.export import export_dataset

    kinds = None if args.kinds is None else tuple(k.strip() for k in args.kinds.split(","))
    export_dataset(out, args.n, seed=args.seed, n_verts=args.n_verts, poses=args.poses,
                   pose_strength=args.pose_strength, noise=args.noise, anisotropic=args.anisotropic,
                   kinds=kinds, workers=args.workers, sheet=not args.no_sheet)
    print(f"wrote {args.n} creatures x {args.poses} shapes to {out}")
    return 0
