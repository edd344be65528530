"""The polish after ZoomOut, with its functional map refitted by the moved matches or from scratch.

    python benchmarks/polish.py                   # TOSCA_r cat0 -> cat1, TOSCA_fullres david0 -> david1
    python benchmarks/polish.py --repeats 5

Each pair is matched once by the default ``match``; the inputs it hands to
:func:`torch_fmaps.pointwise.polish` (ZoomOut's point map, the bases, on the original vertices
when a proxy was used, and x's 3D neighbours) are kept and the polish is timed on them (best of
``--repeats``, one thread): as shipped, where each iteration refits ``C_xy`` by the columns of the
matches that moved (``pointwise.convert.repulled_fmap``), and, as the baseline of the same run,
refitting from scratch every iteration (``REFIT_SHARE = 0``). Both must give the same point map;
the table says whether they do and how far apart the two maps ``C_xy`` are.
"""

from __future__ import annotations

import argparse
import sys
import warnings
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from _common import best_time, print_table  # noqa: E402

import torch_fmaps.pipeline as pipeline  # noqa: E402
from torch_fmaps.mesh import TriangleMesh  # noqa: E402
from torch_fmaps.pointwise import convert  # noqa: E402

DATA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data"
PAIRS = {"cat0 -> cat1 (TOSCA_r)": ("TOSCA_r", "cat0", "cat1"),
         "david0 -> david1 (TOSCA_fullres)": ("TOSCA_fullres", "david0", "david1")}


def polish_inputs(mesh_x: TriangleMesh, mesh_y: TriangleMesh) -> tuple[tuple, dict]:
    """The arguments ``match`` passes to the polish on this pair (captured from one default run)."""
    captured = []
    shipped = pipeline.polish

    def capture(*args, **kwargs):
        captured.append((args, kwargs))
        return shipped(*args, **kwargs)

    pipeline.polish = capture
    try:
        pipeline.match(mesh_x, mesh_y)
    finally:
        pipeline.polish = shipped
    return captured[-1]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--repeats", type=int, default=3, help="timed runs per variant, best kept (default 3)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    warnings.simplefilter("ignore")
    rows = []
    for label, (folder, name_x, name_y) in PAIRS.items():
        off = DATA / folder / "off"
        if not off.is_dir():
            print(f"{label}: skipped, {off} is missing")
            continue
        mesh_x, mesh_y = TriangleMesh.load(off / f"{name_x}.off"), TriangleMesh.load(off / f"{name_y}.off")
        inputs, options = polish_inputs(mesh_x, mesh_y)
        t_moved, (C_moved, p2p_moved) = best_time(lambda: pipeline.polish(*inputs, **options), args.repeats)
        shipped_share = convert.REFIT_SHARE
        convert.REFIT_SHARE = 0.0  # every iteration refits from scratch
        try:
            t_full, (C_full, p2p_full) = best_time(lambda: pipeline.polish(*inputs, **options), args.repeats)
        finally:
            convert.REFIT_SHARE = shipped_share
        n_y = inputs[0].numel()
        rows.append([label, inputs[1].n, n_y, t_full, t_moved, f"{t_moved / t_full:.2f}",
                     "yes" if torch.equal(p2p_moved, p2p_full) else f"no ({int((p2p_moved != p2p_full).sum())} differ)",
                     f"{float((C_moved - C_full).abs().max()):.1e}"])
        print(f"{label}: {t_full:.3f} s -> {t_moved:.3f} s", flush=True)
    print_table(["pair", "n_x", "n_y", "refit from scratch (s)", "refit by moved matches (s)", "ratio",
                 "same point map", "max |C difference|"], rows)


if __name__ == "__main__":
    main()
