"""The ``torch-fmaps`` argument parser, built without importing torch.

Everything here is argparse and :class:`~torch_fmaps.config.MatchConfig`'s defaults, so that
``torch-fmaps --help`` and ``torch-fmaps CMD --help`` answer in a fraction of a second; the commands
(:mod:`torch_fmaps.cli.commands`) import what they need when they run.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from ..config import DENOISE_POLICIES, SAFEGUARD_MARGIN, MatchConfig
from .options import DEFAULT_DESCRIPTOR, DEMO_SEED
from ..threads import available_cores


def _number_or_off(expected: str):
    """An argparse type: ``"off"`` or a number, else an error saying ``expected`` (a flag's range is
    checked with the other flags)."""
    def parse(text: str) -> float | str:
        if text == "off":
            return text
        try:
            return float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {expected} or 'off', got {text!r}") from None
    return parse


def _add_pipeline_options(p: argparse.ArgumentParser) -> None:
    d = MatchConfig()
    p.add_argument("--k", type=int, default=d.k, help=f"basis size of the commutativity solve (default {d.k})")
    p.add_argument("--k-final", type=int, default=None,
                   help=f"basis size after ZoomOut (default {d.k_final}; not with --no-zoomout)")
    p.add_argument("--no-zoomout", action="store_true", help="skip ZoomOut refinement")
    p.add_argument("--zoomout-step", type=int, default=None,
                   help=f"basis functions added per ZoomOut iteration (default {d.zoomout_step}; 1, the "
                        "paper's, was no better on 40 TOSCA_r pairs, 2.06 against 2.03, and slower)")
    p.add_argument("--zoomout-samples", type=int, default=None,
                   help=f"vertices of y sampled for the ZoomOut iterations, 0 = all vertices of both shapes "
                        f"(default {d.zoomout_samples})")
    p.add_argument("--zoomout-targets", type=int, default=None,
                   help="the samples of y are matched to every vertex of x up to this many, else to this many "
                        f"samples of x; 0 = every vertex always (default {d.zoomout_targets})")
    p.add_argument("--zoomout-polish", type=int, default=None,
                   help="iterations of the final size fitted on every vertex after ZoomOut, each vertex "
                        f"searching near its match; 0 = none (default {d.zoomout_polish})")
    p.add_argument("--polish-edges", type=float, default=None, metavar="W",
                   help="weight of the polish's edge-length term: each vertex's match must also keep the lengths "
                        f"of its edges to its neighbours' matches; 0 = none (default {d.polish_edges})")
    p.add_argument("--polish-one-way", action="store_true",
                   help="polish the map y -> x alone (default: beside the map x -> y, each fit the mean of the two)")
    p.add_argument("--polish-rivals", action="store_true",
                   help="when the safeguard cannot tell the candidates apart (scores within its margin, the same "
                        "orientation), polish each and keep the map that keeps the edge lengths best (by default "
                        "only when their maps agree vertex by vertex, within 0.1 vertex spacings: better on "
                        "TOSCA_r, worse on held-out synthetic humans)")
    p.add_argument("--zoomout-guard", type=_number_or_off("a margin >= 0"), default=None, metavar="M|off",
                   help="keep the map from before ZoomOut when its geodesic distortion is lower than ZoomOut's "
                        f"by more than M, as between shapes far from isometric (default {d.zoomout_guard}; "
                        "off: always keep ZoomOut's map)")
    p.add_argument("--reserve-below", type=_number_or_off("a safeguard score (e.g. 0.3)"), default=d.reserve_below, metavar="S|off",
                   help="with --descriptor auto: when the safeguard's pick scores below S, the shipped reserve model "
                        "(trained on broader builds than people) runs too, and its map is kept when it scores "
                        f"{d.reserve_margin:g} more (default {'off' if d.reserve_below is None else d.reserve_below})")
    p.add_argument("--max-verts", type=int, default=d.max_verts,
                   help="vertex budget of the spectral solve: larger meshes are simplified to this many and "
                        f"the map lifted to every vertex; 0 = full resolution always (default {d.max_verts})")
    p.add_argument("--min-verts", type=int, default=d.min_verts,
                   help="smaller meshes are matched on a subdivided copy (the same surface, finer), refined towards "
                        "this many vertices while within --max-verts, and the map lifted back to their own vertices; "
                        f"0 = never (default {d.min_verts})")
    p.add_argument("--denoise", choices=DENOISE_POLICIES, default=d.denoise,
                   help="vertex noise: match a rough mesh (noise-like roughness, not flat facets) on a smoothed copy "
                        f"of its positions, every mesh, or none; the map is on the same vertices (default {d.denoise})")
    p.add_argument("--components", choices=["largest", "error"], default=d.components,
                   help="several connected components: match the largest and give the other vertices their "
                        f"nearest vertex's match, or refuse (default {d.components})")
    p.add_argument("--nonmanifold", choices=["repair", "keep", "error"], default=d.nonmanifold,
                   help="edges with more than two faces: drop duplicate faces and the fewest faces causing "
                        f"them, keep them (with --laplacian robust), or refuse (default {d.nonmanifold})")
    p.add_argument("--holes", choices=["fill", "keep"], default=d.holes,
                   help=f"close small holes with triangles between their boundary vertices (default {d.holes})")
    p.add_argument("--handles", choices=["cut", "keep"], default=d.handles,
                   help="handles with a short loop (parts grown together where they touched, as scans merge "
                        f"limbs): cut them along the loop and fill both holes, or keep them (default {d.handles})")
    p.add_argument("--laplacian", choices=["cotan", "robust"], default=d.laplacian,
                   help="Laplacian of the eigenbases: cotangent weights, or the robust intrinsic-Delaunay / "
                        f"tufted-cover one (default {d.laplacian})")
    p.add_argument("--descriptor", choices=["auto", "learned", "wks"], default=None,
                   help="per-vertex descriptor: auto = both of the others, keeping the model's map unless "
                        f"WKS's scores better without ground truth by {SAFEGUARD_MARGIN:g} (it sees mirror maps); learned = "
                        "the shipped model, trained on synthetic creatures and Anny bodies; wks = the "
                        f"axiomatic WKS (default {DEFAULT_DESCRIPTOR})")
    p.add_argument("--model", default=None,
                   help="descriptor model checkpoint instead of the shipped one (with auto: it and WKS)")
    p.add_argument("--adapt", type=int, default=0, metavar="STEPS",
                   help="test-time adaptation steps of the learned model on the pair (default 0)")
    p.add_argument("--keep-relative-scale", action="store_true",
                   help="scale both shapes by X's factor instead of each to unit area (for shapes known "
                        "to share units)")
    p.add_argument("--w-orient", type=float, default=d.energy.w_orient,
                   help=f"orientation term weight, 0 = off (default {d.energy.w_orient})")
    p.add_argument("--cache", default=None,
                   help="cache directory for eigenbases and geodesics (default $TORCH_FMAPS_CACHE)")
    p.add_argument("--threads", type=int, default=None,
                   help="torch and BLAS threads per process (default: the cores this process may use, "
                        "shared by the stages that run side by side; with several worker processes, "
                        "an equal share of the cores each)")


def _add_many_pairs_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--workers", type=int, default=0,
                   help="worker processes, one pair at a time each (default 0 = one per core, here "
                        f"{available_cores()}; under torchrun: one per launched process)")


def add_synth_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Add ``synth`` to a subparser set; its ``func`` is :func:`torch_fmaps.cli.commands.cmd_synth`."""
    from .commands import cmd_synth

    p = subparsers.add_parser("synth", help="write procedural near-isometric shapes in the TOSCA_r layout",
                              description="Write synthetic shape pairs with ground truth in the TOSCA_r layout.")
    p.add_argument("out_dir", type=Path, help="output directory")
    p.add_argument("--n", type=int, default=100, help="number of creatures (default 100)")
    p.add_argument("--seed", type=int, default=0, help="first seed (default 0)")
    p.add_argument("--n-verts", type=int, default=5000, help="vertices per mesh, nominal (default 5000)")
    p.add_argument("--poses", type=int, default=2, help="shapes per creature (default 2)")
    p.add_argument("--pose-strength", type=float, default=1.0, help="joint rotation scale (default 1)")
    p.add_argument("--noise", type=float, default=0.0,
                   help="non-isometric noise: 0 none, 0.05 mild, 0.2 strong (default 0)")
    p.add_argument("--anisotropic", action="store_true",
                   help="harder variant: anisotropic triangles (no relaxation after decimation)")
    p.add_argument("--shared-mesh", action="store_true",
                   help="human family: one connectivity for the shapes of a body (as registrations have)")
    p.add_argument("--kinds", "--family", dest="kinds", default=None,
                   help="comma-separated families cycled over the seeds: humanoid, quadruped, freeform, "
                        "human (Anny bodies: pip install -e \".[humans]\"); default the three creatures")
    p.add_argument("--workers", type=int, default=1, help="parallel processes (default 1)")
    p.add_argument("--no-sheet", action="store_true", help="skip contact_sheet.png")
    p.set_defaults(func=cmd_synth)
    return p


def build_parser() -> argparse.ArgumentParser:
    """The ``torch-fmaps`` parser: ``info``, ``match``, ``demo``, ``eval``, ``synth``."""
    from . import commands as c

    parser = argparse.ArgumentParser(prog="torch-fmaps", description="Functional maps with descriptor "
                                     "commutativity: shape correspondence from mesh files.")
    sub = parser.add_subparsers(dest="command", required=True)

    info = sub.add_parser("info", help="check a mesh and print its spectrum")
    info.add_argument("mesh", help="OFF/OBJ/PLY file")
    info.add_argument("--k", type=int, default=30, help="number of eigenpairs (default 30)")
    info.add_argument("--laplacian", choices=["cotan", "robust"], default="cotan")
    info.add_argument("--cache", default=None, help="spectral cache directory (default $TORCH_FMAPS_CACHE)")
    info.set_defaults(func=c.cmd_info)

    m = sub.add_parser("match", help="match two meshes (or a list of pairs): write the point map, print "
                                     "timings and error")
    m.add_argument("x", nargs="?", help="source mesh X")
    m.add_argument("y", nargs="?", help="target mesh Y")
    m.add_argument("--out", default=None,
                   help="map file: line j = 0-based vertex of X matched to vertex j of Y")
    m.add_argument("--png", default=None, help="write a picture of the correspondence")
    m.add_argument("--gt-x", default=None, help="ground truth of X (.vts, 1-based)")
    m.add_argument("--gt-y", default=None, help="ground truth of Y (.vts, 1-based)")
    m.add_argument("--sym-gt-x", default=None, help="mirrored ground truth of X (.sym.vts)")
    m.add_argument("--up", choices=["x", "y", "z"], default="z", help="vertical axis of the picture (default z)")
    m.add_argument("--pairs", default=None, metavar="FILE",
                   help="match many pairs instead of X and Y: one 'X Y' pair of mesh paths per line (relative "
                        "to FILE's folder; '#' starts a comment); with --out-dir")
    m.add_argument("--out-dir", default=None,
                   help="with --pairs: folder for one map per pair (<X stem>__<Y stem>.txt) and pairs.tsv")
    _add_pipeline_options(m)
    _add_many_pairs_options(m)
    m.set_defaults(func=c.cmd_match)

    demo = sub.add_parser("demo", help="match a synthetic pair made on the fly; print the error, write a picture")
    demo.add_argument("--out", default="out", help="output directory for map.txt and demo_match.png (default ./out)")
    demo.add_argument("--seed", type=int, default=DEMO_SEED,
                      help=f"pair seed (default {DEMO_SEED}: held out from the shipped model's training)")
    demo.add_argument("--n-verts", type=int, default=5000)
    _add_pipeline_options(demo)
    demo.set_defaults(func=c.cmd_demo)

    ev = sub.add_parser("eval", help="run the pipeline on every listed pair of a dataset folder")
    ev.add_argument("dataset", help="folder with off/, corres/ and test_pairs.txt (TOSCA_r layout)")
    ev.add_argument("--max-pairs", type=int, default=0, help="evenly spaced subset of the pairs (0 = all)")
    ev.add_argument("--out", default="out", help="output directory for pck.png and pairs.tsv (default ./out)")
    _add_pipeline_options(ev)
    _add_many_pairs_options(ev)
    ev.set_defaults(func=c.cmd_eval)

    add_synth_parser(sub)
    return parser
