"""What each ``torch-fmaps`` command does. Heavy imports (torch, the pipeline) happen inside.

Every command checks its output paths (:mod:`torch_fmaps.cli.outputs`) before it computes
anything, and writes every file atomically.
"""

from __future__ import annotations

import argparse
import time
from typing import TYPE_CHECKING

from ..mesh_file import dataset_mesh_dir, ground_truth_file, mesh_file_format
from .options import DescriptorChoice, FlagError, match_config
from .outputs import check_distinct, check_output_dir, check_output_file, write_map

if TYPE_CHECKING:
    from ..config import MatchConfig
    from ..pipeline import MatchResult


# ------------------------------------------------------------------ output
def print_result(result: "MatchResult", config: "MatchConfig", label: str = "") -> None:
    """The safeguard's choice, the ZoomOut guard's, the stage timings and (with ground truth) the
    errors, one line each."""
    from ..safeguard import DEFAULT_W_ISOMETRY

    if result.candidates:  # the safeguard ran: say which map it kept and why
        scores = ", ".join(f"{name} {s.score:.3f} (orientation {s.orientation:.3f}, Laplacian {s.laplacian:.3f})"
                           for name, s in result.candidates.items())
        first = next(iter(result.candidates))
        picked = next(iter(result.rivals), result.picked)  # the rivals' first is the safeguard's pick
        print(f"{label}safeguard: picked {picked} (score = orientation agreement - "
              f"{DEFAULT_W_ISOMETRY:g} x Laplacian residual; {first} is kept unless another scores "
              f"{config.safeguard_margin:g} more with a higher orientation): {scores}; a mirror map has "
              f"orientation near 0")
    if result.reserves:  # the pick scored low: the reserve models ran
        kept = (f"kept {result.picked}'s map (it scored more than {config.reserve_margin:g} above the pick)"
                if result.picked in result.reserves else
                f"kept the pick (no reserve scored {config.reserve_margin:g} above it)")
        print(f"{label}reserve: the pick scored below {config.reserve_below:g} (shapes unlike the model's "
              f"training data, or far from isometric), so {' and '.join(result.reserves)} ran too; {kept}")
    if result.rivals:  # candidates were polished beside the pick
        stretches = ", ".join(f"{name} {value:.4f}" for name, value in result.rivals.items())
        why = ("close in score and orientation" if config.polish_rivals else
               f"close in score and orientation, maps within {config.rival_agreement:g} vertex spacings")
        print(f"{label}rivals: polished {' and '.join(result.rivals)} ({why}) and "
              f"kept {result.picked}'s map, which keeps y's edge lengths best: stretch {stretches}")
    if result.distortion:  # the ZoomOut guard ran
        before, after = result.distortion["initial"], result.distortion["zoomout"]
        kept = ("ZoomOut's map" if result.zoomout_kept else
                "the map before ZoomOut (the shapes are far from isometric; --zoomout-guard off keeps ZoomOut's)")
        print(f"{label}zoomout guard: kept {kept}: geodesic distortion {before:.3f} before ZoomOut, {after:.3f} "
              f"after (the map before is kept when lower by more than {config.zoomout_guard:g})")
    stages = ", ".join(f"{name} {sec:.2f} s" for name, sec in result.timings.items())
    print(f"{label}timings: {stages}")
    if result.errors is not None:
        sym = result.errors.symmetric_x100
        sym_txt = "" if sym is None else f", symmetric-allowed {sym:.2f}"
        print(f"{label}mean geodesic error x100: {result.errors.strict_x100:.2f}{sym_txt} "
              f"(before refinement {result.errors_init.strict_x100:.2f})")


# ------------------------------------------------------------------ commands
def cmd_info(args: argparse.Namespace) -> int:
    mesh_file_format(args.mesh)  # a mistyped path fails before the imports below (1.5 s)
    import numpy as np

    from ..config import MatchConfig
    from ..denoise import ROUGHNESS_THRESHOLD, roughness
    from ..geometry import face_components, genus, unique_values
    from ..handles import HANDLE_CUT_MAX_LOOP, shortest_handle_loop
    from ..holes import boundary_loops
    from ..mesh import TriangleMesh
    from ..multires import subdivide
    from ..prepare import prepare_mesh
    from ..spectral import SpectralBasis

    mesh = TriangleMesh.load(args.mesh)
    _, edge_faces = mesh.edges_unique()
    faces = mesh.faces.numpy()
    # counted as match counts them: faces joined through shared edges; unreferenced vertices apart
    n_components = unique_values(face_components(faces)).size if faces.size else 0
    unreferenced = mesh.n_verts - unique_values(faces).size
    print(f"{mesh.name}: {mesh.n_verts} vertices, {mesh.n_faces} faces, area {mesh.area:.6g}")
    print(f"  components: {n_components}" + (f" (+{unreferenced} unreferenced vertices)" if unreferenced else "")
          + f"; boundary edges: {int((edge_faces == 1).sum())}; non-manifold edges: {int((edge_faces > 2).sum())}")
    prepared = prepare_mesh(mesh)
    notes = prepared.notes
    print(f"  match repairs: {'; '.join(notes) if notes else 'none needed'}")
    solved = prepared.mesh.faces.numpy()
    loops = len(boundary_loops(solved))
    handles = genus(solved, loops)
    kept = ""
    if handles:  # longer than match cuts: the shape's own
        shortest = shortest_handle_loop(prepared.mesh.verts.numpy(), solved)[1] / prepared.mesh.area ** 0.5
        kept = (f"; its shortest handle loop is {shortest:.2f} sqrt(area), longer than the {HANDLE_CUT_MAX_LOOP:g} "
                "that match cuts (--handles): taken as the shape's own and kept")
    print(f"  topology (as match solves it): genus {handles}" + (f", {loops} open boundary loops" if loops else "")
          + kept)
    defaults = MatchConfig()
    budget = defaults.max_verts
    if prepared.mesh.n_verts > budget:
        print(f"  resolution: above match's budget of {budget} vertices (--max-verts): it solves on a "
              f"simplified proxy of about {budget} and lifts the map to every vertex")
    elif (finer := subdivide(prepared.mesh, defaults.min_verts, budget)) is not prepared.mesh:
        print(f"  resolution: below {defaults.min_verts} vertices (--min-verts): match solves on a subdivided "
              f"copy of {finer.n_verts} vertices (the same surface) and lifts the map to these vertices")
    rough = roughness(prepared.mesh.verts.numpy(), prepared.mesh.faces.numpy())
    print(f"  roughness: {rough:.3f} ({'above' if rough > ROUGHNESS_THRESHOLD else 'at most'} "
          f"{ROUGHNESS_THRESHOLD}: match {'smooths' if rough > ROUGHNESS_THRESHOLD else 'keeps'} its positions "
          "for the solve by default)")
    # the spectrum of what match solves on: an unrepaired mesh may have no Laplacian at all
    # (unreferenced vertices have no mass) or one zero eigenvalue per component
    spectral = prepared.mesh
    t0 = time.perf_counter()
    basis = SpectralBasis.from_mesh(spectral, k=args.k, laplacian=args.laplacian, cache_dir=args.cache)
    seconds = time.perf_counter() - t0
    evals = basis.evals.numpy()
    of = f"of the repaired mesh, {spectral.n_verts} vertices, " if notes else ""
    print(f"  first {basis.k} eigenvalues ({of}{args.laplacian} Laplacian, {seconds:.2f} s):")
    print("   " + " ".join(f"{x:.5g}" for x in evals[: min(10, basis.k)]) + (" ..." if basis.k > 10 else ""))
    print(f"  area-normalised λ_k·area/(4π) at k={basis.k - 1}: {evals[-1] * spectral.area / (4 * np.pi):.4g} "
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
    for path in (args.x, args.y):  # a mistyped path fails before the imports below (1.5 s)
        mesh_file_format(path)
    for path in (args.gt_x, args.gt_y, args.sym_gt_x):
        if path is not None:
            ground_truth_file(path)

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
    print_result(result, config)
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
    print_result(result, config)
    write_map(out / "map.txt", result.p2p_yx)
    png = out / "demo_match.png"
    err = "" if result.errors is None else f": error x100 {result.errors.strict_x100:.2f}"
    plot_correspondence(pair.x, pair.y, result.p2p_yx, png, up="y", title=f"synthetic {pair.kind} pair{err}")
    print(f"wrote {out / 'map.txt'} and {png}")
    return 0


def cmd_eval(args: argparse.Namespace) -> int:
    dataset_mesh_dir(args.dataset)  # a mistyped folder fails before the imports of a run (1.5-3 s)
    from .batch import evaluate_dataset

    return evaluate_dataset(args)


def cmd_synth(args: argparse.Namespace) -> int:
    """``torch-fmaps synth``: write synthetic shapes in the TOSCA_r layout."""
    out = check_output_dir(str(args.out_dir), "OUT_DIR")
    from ..synthetic.export import export_dataset

    kinds = None if args.kinds is None else tuple(k.strip() for k in args.kinds.split(","))
    export_dataset(out, args.n, seed=args.seed, n_verts=args.n_verts, poses=args.poses,
                   pose_strength=args.pose_strength, noise=args.noise, anisotropic=args.anisotropic,
                   kinds=kinds, shared_mesh=args.shared_mesh, workers=args.workers, sheet=not args.no_sheet)
    print(f"wrote {args.n} creatures x {args.poses} shapes to {out}")
    return 0
