"""The ``torch-fmaps`` command line."""

from __future__ import annotations

import argparse
import contextlib
import re
import sys
import time
import warnings
from typing import Iterator, Sequence

from .errors import TorchFmapsError

#: Descriptor of ``match``/``demo``/``eval`` when none is asked for, the same as ``tf.match``'s:
#: ``auto`` runs the shipped model and WKS and keeps the map that scores best without ground truth
#: (:mod:`torch_fmaps.safeguard`), since the model alone maps limbs of real human scans onto their
#: mirror twins.
DEFAULT_DESCRIPTOR = "auto"
#: Seed of ``demo``'s pair: a humanoid held out from training (seeds 0-399) and validation
#: (100000-100015) of the shipped model, the one shown in docs/img/synthetic_contact_sheet.png.
DEMO_SEED = 1002


def _cmd_info(args: argparse.Namespace) -> int:
    import numpy as np

    from .mesh import TriangleMesh
    from .spectral import SpectralBasis

    from .prepare import prepare_mesh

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


def _add_pipeline_options(p: argparse.ArgumentParser) -> None:
    from .pipeline import MatchConfig

    d = MatchConfig()
    p.add_argument("--k", type=int, default=d.k, help=f"basis size of the commutativity solve (default {d.k})")
    p.add_argument("--k-final", type=int, default=d.k_final, help=f"basis size after ZoomOut (default {d.k_final})")
    p.add_argument("--no-zoomout", action="store_true", help="skip ZoomOut refinement")
    p.add_argument("--zoomout-step", type=int, default=d.zoomout_step,
                   help=f"basis functions added per ZoomOut iteration (default {d.zoomout_step}; 2 is "
                        "~40 %% faster, 0.15 worse on TOSCA_r)")
    p.add_argument("--zoomout-samples", type=int, default=d.zoomout_samples,
                   help=f"vertices sampled per shape for ZoomOut iterations, 0 = all (default {d.zoomout_samples})")
    p.add_argument("--max-verts", type=int, default=d.max_verts,
                   help="vertex budget of the spectral solve: larger meshes are simplified to this many and "
                        f"the map lifted to every vertex; 0 = full resolution always (default {d.max_verts})")
    p.add_argument("--components", choices=["largest", "error"], default=d.components,
                   help="several connected components: match the largest and give the other vertices their "
                        f"nearest vertex's match, or refuse (default {d.components})")
    p.add_argument("--nonmanifold", choices=["repair", "keep", "error"], default=d.nonmanifold,
                   help="edges with more than two faces: drop duplicate faces and the fewest faces causing "
                        f"them, keep them (with --laplacian robust), or refuse (default {d.nonmanifold})")
    p.add_argument("--holes", choices=["fill", "keep"], default=d.holes,
                   help=f"close small holes with triangles between their boundary vertices (default {d.holes})")
    p.add_argument("--laplacian", choices=["cotan", "robust"], default=d.laplacian,
                   help="Laplacian of the eigenbases: cotangent weights, or the robust intrinsic-Delaunay / "
                        f"tufted-cover one (default {d.laplacian})")
    p.add_argument("--descriptor", choices=["auto", "learned", "wks"], default=DEFAULT_DESCRIPTOR,
                   help="per-vertex descriptor: auto = both of the others, keeping the map that scores "
                        "best without ground truth (it sees mirror maps); learned = the shipped model "
                        f"trained on procedural shapes; wks = the axiomatic WKS (default {DEFAULT_DESCRIPTOR})")
    p.add_argument("--model", default=None,
                   help="descriptor model checkpoint instead of the shipped one (with auto: it and WKS)")
    p.add_argument("--adapt", type=int, default=0, metavar="STEPS",
                   help="test-time adaptation steps of the learned model on the pair (default 0)")
    p.add_argument("--keep-relative-scale", action="store_true",
                   help="scale both shapes by X's factor instead of each to unit area (for shapes known "
                        "to share units)")
    p.add_argument("--w-orient", type=float, default=d.w_orient,
                   help=f"orientation term weight, 0 = off (default {d.w_orient})")
    p.add_argument("--cache", default=None,
                   help="cache directory for eigenbases and geodesics (default $TORCH_FMAPS_CACHE)")
    p.add_argument("--threads", type=int, default=1,
                   help="torch and BLAS threads (default 1: on a small or busy machine more threads are slower)")


def _config(args: argparse.Namespace):
    from dataclasses import replace

    from .pipeline import MatchConfig

    if args.k < 2 or args.k_final < args.k and not args.no_zoomout:
        raise TorchFmapsError(f"need 2 <= --k <= --k-final, got --k {args.k} --k-final {args.k_final}.")
    return replace(MatchConfig(), k=args.k, k_final=args.k_final, zoomout=not args.no_zoomout,
                   w_orient=args.w_orient, adapt_steps=args.adapt, zoomout_samples=args.zoomout_samples,
                   zoomout_step=args.zoomout_step, unit_area=not args.keep_relative_scale,
                   max_verts=args.max_verts, components=args.components, nonmanifold=args.nonmanifold,
                   holes=args.holes, laplacian=args.laplacian)


def _descriptor(args: argparse.Namespace):
    """What ``match(descriptor=...)`` gets for the options: a name, a model, or candidates."""
    if args.descriptor == "wks":
        if args.adapt:
            raise TorchFmapsError("--adapt needs a learned descriptor; drop --descriptor wks.")
        if args.model is not None:
            raise TorchFmapsError("--model is a learned descriptor; drop --descriptor wks to use it.")
        return "wks"
    if args.model is None:
        return args.descriptor
    from .nn.model import DescriptorModel

    model = DescriptorModel.load(args.model).eval()
    return {"learned": model, "wks": None} if args.descriptor == "auto" else model


def _print_result(result, label: str = "") -> None:
    from .safeguard import DEFAULT_W_ISOMETRY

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


def _write_map(path: str, p2p_yx) -> None:
    from ._io import atomic_write

    text = "\n".join(str(int(i)) for i in p2p_yx.tolist()) + "\n"
    atomic_write(path, lambda fh: fh.write(text.encode()))


def _cmd_match(args: argparse.Namespace) -> int:
    from .data import read_vts
    from .mesh import TriangleMesh
    from .pipeline import match
    from .viz import plot_correspondence

    if (args.gt_x is None) != (args.gt_y is None):
        raise TorchFmapsError("give both --gt-x and --gt-y (ground truth of both shapes), or neither.")
    mesh_x, mesh_y = TriangleMesh.load(args.x), TriangleMesh.load(args.y)
    gt = sym = None
    if args.gt_x is not None:
        gt = (read_vts(args.gt_x, mesh_x.n_verts), read_vts(args.gt_y, mesh_y.n_verts))
        if args.sym_gt_x is not None:
            sym = read_vts(args.sym_gt_x, mesh_x.n_verts)
    result = match(mesh_x, mesh_y, config=_config(args), descriptor=_descriptor(args), gt=gt, sym_gt_x=sym,
                   cache_dir=args.cache)
    _write_map(args.out, result.p2p_yx)
    print(f"wrote {args.out}: {mesh_y.n_verts} lines, vertex of {mesh_x.name} for each vertex of {mesh_y.name}")
    _print_result(result)
    if args.png:
        plot_correspondence(mesh_x, mesh_y, result.p2p_yx, args.png, up=args.up)
        print(f"wrote {args.png}")
    return 0


def _cmd_demo(args: argparse.Namespace) -> int:
    from pathlib import Path

    import torch

    from .pipeline import match
    from .synthetic import PairConfig, make_pair
    from .viz import plot_correspondence

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    print(f"making synthetic pair (seed {args.seed}, about {args.n_verts} vertices) ...")
    t0 = time.perf_counter()
    pair = make_pair(seed=args.seed, config=PairConfig(n_verts=args.n_verts))
    print(f"  {pair.kind}: x {pair.x.n_verts} vertices, y {pair.y.n_verts} vertices, "
          f"{time.perf_counter() - t0:.2f} s")
    gt = (pair.p2p_yx, torch.arange(pair.y.n_verts))
    result = match(pair.x, pair.y, config=_config(args), descriptor=_descriptor(args), gt=gt,
                   cache_dir=args.cache)
    _print_result(result)
    _write_map(str(out / "map.txt"), result.p2p_yx)
    png = out / "demo_match.png"
    err = "" if result.errors is None else f": error x100 {result.errors.strict_x100:.2f}"
    plot_correspondence(pair.x, pair.y, result.p2p_yx, png, up="y", title=f"synthetic {pair.kind} pair{err}")
    print(f"wrote {out / 'map.txt'} and {png}")
    return 0


def _cmd_eval(args: argparse.Namespace) -> int:
    from pathlib import Path

    import numpy as np

    from .data import ShapeDataset
    from .metrics import pck_auc, pck_curve
    from .pipeline import evaluate_pairs
    from .viz import plot_pck

    dataset = ShapeDataset(args.dataset)
    pairs = dataset.pairs
    if args.max_pairs:
        pairs = pairs[:: max(1, len(pairs) // args.max_pairs)][: args.max_pairs]
    ev = evaluate_pairs(dataset, pairs, config=_config(args), descriptor=_descriptor(args), cache_dir=args.cache)
    thresholds, fractions = pck_curve(ev.strict)
    thr0, frac0 = pck_curve(ev.strict_init)
    sym = "" if ev.symmetric is None else f", symmetric-allowed {ev.mean_x100('symmetric'):.2f}"
    print(f"{len(pairs)} pairs of {dataset.root}")
    print(f"mean geodesic error x100: {ev.mean_x100():.2f} (before refinement {ev.mean_x100('init'):.2f}){sym}")
    print(f"PCK AUC: {pck_auc(thresholds, fractions):.4f}; time per pair {np.mean(ev.seconds):.2f} s")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    plot_pck({"refined": (thresholds, fractions), "layer only": (thr0, frac0)}, out / "pck.png",
             title=f"{Path(args.dataset).name}: {len(pairs)} pairs")
    print(f"wrote {out / 'pck.png'}")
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

    m = sub.add_parser("match", help="match two meshes: write the point map, print timings and error")
    m.add_argument("x", help="source mesh X")
    m.add_argument("y", help="target mesh Y")
    m.add_argument("--out", required=True, help="map file: line j = 0-based vertex of X matched to vertex j of Y")
    m.add_argument("--png", default=None, help="write a picture of the correspondence")
    m.add_argument("--gt-x", default=None, help="ground truth of X (.vts, 1-based)")
    m.add_argument("--gt-y", default=None, help="ground truth of Y (.vts, 1-based)")
    m.add_argument("--sym-gt-x", default=None, help="mirrored ground truth of X (.sym.vts)")
    m.add_argument("--up", choices=["x", "y", "z"], default="z", help="vertical axis of the picture (default z)")
    _add_pipeline_options(m)
    m.set_defaults(func=_cmd_match)

    demo = sub.add_parser("demo", help="match a synthetic pair made on the fly; print the error, write a picture")
    demo.add_argument("--out", default="out", help="output directory (default ./out)")
    demo.add_argument("--seed", type=int, default=DEMO_SEED,
                      help=f"pair seed (default {DEMO_SEED}: held out from the shipped model's training)")
    demo.add_argument("--n-verts", type=int, default=5000)
    _add_pipeline_options(demo)
    demo.set_defaults(func=_cmd_demo)

    ev = sub.add_parser("eval", help="run the pipeline on every listed pair of a dataset folder")
    ev.add_argument("dataset", help="folder with off/, corres/ and test_pairs.txt (TOSCA_r layout)")
    ev.add_argument("--max-pairs", type=int, default=0, help="evenly spaced subset of the pairs (0 = all)")
    ev.add_argument("--out", default="out", help="output directory for pck.png (default ./out)")
    _add_pipeline_options(ev)
    ev.set_defaults(func=_cmd_eval)

    from .synthetic.export import add_synth_parser

    add_synth_parser(sub)
    return parser


#: Python keywords that messages name, and the flags that set them here.
_FLAGS = {"components": "--components", "nonmanifold": "--nonmanifold", "holes": "--holes",
          "laplacian": "--laplacian", "max_verts": "--max-verts", "k_final": "--k-final"}


def _cli_wording(message: str) -> str:
    """A library message with its ``keyword='value'`` fixes spelt as this command's flags."""
    pattern = r"\b(" + "|".join(_FLAGS) + r")=(['\"]?)([\w.-]+)\2"
    return re.sub(pattern, lambda m: f"{_FLAGS[m.group(1)]} {m.group(3)}", message)


@contextlib.contextmanager
def _repair_warnings(command: str) -> Iterator[None]:
    """Print each :class:`~torch_fmaps.prepare.MeshRepairWarning` as one line on stderr, as it comes."""
    from .prepare import MeshRepairWarning

    with warnings.catch_warnings():
        warnings.simplefilter("always", MeshRepairWarning)
        show = warnings.showwarning

        def show_line(message, category, filename, lineno, file=None, line=None):
            if issubclass(category, MeshRepairWarning):
                print(f"torch-fmaps {command}: warning: {message}", file=sys.stderr)
            else:
                show(message, category, filename, lineno, file, line)

        warnings.showwarning = show_line
        yield


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``torch-fmaps`` console script."""
    parser = build_parser()
    args = parser.parse_args(argv)
    limits = contextlib.nullcontext()
    if getattr(args, "threads", None):
        import torch
        from threadpoolctl import threadpool_limits

        torch.set_num_threads(args.threads)
        # numpy/scipy's BLAS too: unlimited, its threads fight the eigen-solver's small GEMMs
        # (a 5k-vertex basis took 20 s instead of 0.5 s on a busy 2-core machine)
        limits = threadpool_limits(limits=args.threads)
    try:
        with limits, _repair_warnings(args.command):
            return int(args.func(args) or 0)
    except TorchFmapsError as exc:
        print(f"torch-fmaps {args.command}: error: {_cli_wording(str(exc))}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
