"""Damaged TOSCA_r meshes matched by default: extra component, non-manifold edges, a hole.

    python benchmarks/damaged.py                          # 4 test pairs: the default (auto), WKS, the shipped model
    python benchmarks/damaged.py --pairs 8 --descriptors wks
    python benchmarks/damaged.py --study nonmanifold      # repair vs keeping the edges (cotan / robust)
    python benchmarks/damaged.py --study denoise --pairs 16 --damage-seeds 2   # noise smoothed or not
    python benchmarks/damaged.py --study handles --pairs 16 --descriptors auto wks   # contact cut or kept
    python benchmarks/damaged.py --model runs/x/model_best.pt   # a candidate model instead of the shipped one
    python benchmarks/damaged.py --pairs 16 --damage-seeds 3 --descriptors auto --kinds hole scan_holes

Both shapes of each pair are damaged (``torch_fmaps.synthetic.damage``, seeds 0 for x and 1 for
y; ``--damage-seeds K`` repeats each damage K times, seeds 2s and 2s+1, since a single pair's
error moves by whole units with where its hole lands): ``component`` adds a detached icosphere
(162 vertices, 3 % of the bounding-box diagonal);
``duplicate_faces`` appends 5 faces a second time (15 edges with 3 faces); ``fins`` adds 5
triangles standing on interior edges; ``hole`` removes the faces around the 1 % of vertices nearest
a random vertex (``--hole-fraction``), leaving those vertices unreferenced; ``scan_holes`` cuts
12 such patches of 0.1-0.5 % each (a scan's small holes; patches that meet make one); ``noise``
moves every vertex by Gaussian noise of 0.2 mean edge lengths (a scanner's; nothing to repair, but
the default smooths it for the solve and warns); ``split_vertices``
duplicates 10 vertices and rewires a face of each to its copy; ``contact`` grows two parts
together where they nearly touch (a handle between two 1-rings at most 0.1 sqrt(area) apart in 3D
and at least 0.4 apart along the surface, as a scan merges thighs or a hand on the hip; a pair
with no such place on a shape is left out of that kind's means). Vertex indices are kept, so the clean ground
truth applies. Each damaged pair goes through ``torch_fmaps.match`` with the default
configuration; the table gives the clean and damaged strict geodesic errors ×100, the relative
change, and the repair warnings ``match`` emitted (one per mesh expected).

``--study nonmanifold`` compares, on the non-manifold damages and the clean pair, the default
repair (cotan Laplacian on the repaired mesh) with keeping the non-manifold edges, under the cotan
and the robust (intrinsic Delaunay / tufted cover) Laplacian.
``--study denoise`` compares, on the noise damage and the clean pair, the default (a rough mesh is
matched on a Taubin-smoothed copy, ``torch_fmaps.denoise``) with ``denoise="off"``.
``--study handles`` compares, on the contact damage and the clean pair, the default (a handle with
a short loop is cut and both holes filled, ``torch_fmaps.handles``) with ``handles="keep"``.
"""

from __future__ import annotations

import argparse
import sys
import warnings
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from _common import print_table  # noqa: E402

import torch_fmaps as tf  # noqa: E402
from torch_fmaps.data import ShapeDataset  # noqa: E402
from torch_fmaps.pipeline import MatchConfig, auto_candidates, wks_descriptor  # noqa: E402
from torch_fmaps.prepare import MeshRepairWarning  # noqa: E402
from torch_fmaps.synthetic.damage import DAMAGE_KINDS, damage  # noqa: E402

TOSCA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "TOSCA_r"

#: ``--study nonmanifold``: label -> (damage kinds, MatchConfig changes).
NONMANIFOLD_VARIANTS = {
    "repair, cotan (default)": {},
    "keep, cotan": {"nonmanifold": "keep"},
    "keep, robust": {"nonmanifold": "keep", "laplacian": "robust"},
}
#: ``--study denoise``: rough meshes smoothed for the solve (the default) or not.
DENOISE_VARIANTS = {
    "denoise auto (default)": {},
    "denoise off": {"denoise": "off"},
}
#: ``--study handles``: handles where parts grew together cut (the default) or kept.
HANDLES_VARIANTS = {
    "handles cut (default)": {},
    "handles keep": {"handles": "keep"},
}


def run(mesh_x, mesh_y, pair, config, descriptor) -> tuple[float, float, int]:
    """Strict error ×100, seconds without evaluation, and the number of repair warnings."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", MeshRepairWarning)
        res = tf.match(mesh_x, mesh_y, config=config, descriptor=descriptor, gt=(pair.gt_x, pair.gt_y))
    n_warn = sum(issubclass(w.category, MeshRepairWarning) for w in caught)
    return res.errors.strict_x100, res.timings["total"] - res.timings.get("evaluate", 0.0), n_warn


def damaged_pair(pair, kind: str, s: int, size: dict) -> tuple | None:
    """Both shapes of ``pair`` damaged by ``kind`` (seeds ``2s`` and ``2s + 1``), or ``None`` where
    the damage does not apply to one of them (``contact`` on a shape with no two parts near each
    other); such pairs are left out of that kind's means."""
    try:
        return damage(pair.mesh_x, kind, seed=2 * s, **size), damage(pair.mesh_y, kind, seed=2 * s + 1, **size)
    except ValueError as exc:
        print(f"{pair.mesh_x.name}-{pair.mesh_y.name} {kind}: not applied ({exc})", flush=True)
        return None


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--pairs", type=int, default=4, help="evenly spaced TOSCA_r test pairs (default 4)")
    parser.add_argument("--descriptors", nargs="+", choices=["auto", "wks", "learned"],
                        default=["auto", "wks", "learned"],
                        help="auto: match's default (the model and WKS, the safeguard keeps one)")
    parser.add_argument("--kinds", nargs="+", choices=DAMAGE_KINDS, default=list(DAMAGE_KINDS))
    parser.add_argument("--study", choices=["default", "nonmanifold", "denoise", "handles"], default="default")
    parser.add_argument("--damage-seeds", type=int, default=1, metavar="K",
                        help="damage each pair K times (seeds 2s for x, 2s+1 for y; default 1: seeds 0 and 1)")
    parser.add_argument("--model", help="checkpoint for 'learned' and 'auto' (default: the shipped model)")
    parser.add_argument("--hole-fraction", type=float, default=0.01,
                        help="share of the vertices whose faces the hole removes (default 0.01)")
    args = parser.parse_args()
    torch.set_num_threads(1)

    dataset = ShapeDataset(TOSCA)
    pairs = dataset.pairs[:: max(1, len(dataset.pairs) // args.pairs)][: args.pairs]
    # match's default with the shipped model (its reserve included), or --model beside WKS
    auto = auto_candidates(tf.DescriptorModel.load(args.model) if args.model else None, MatchConfig())
    descriptors = {"wks": wks_descriptor(), "learned": auto["learned"], "auto": auto}
    if args.study == "nonmanifold":
        variants = NONMANIFOLD_VARIANTS
        kinds = [k for k in args.kinds if k in ("duplicate_faces", "fins")]
    elif args.study == "denoise":
        variants = DENOISE_VARIANTS
        kinds = [k for k in args.kinds if k == "noise"]
    elif args.study == "handles":
        variants = HANDLES_VARIANTS
        kinds = [k for k in args.kinds if k == "contact"]
    else:
        variants = {"default": {}}
        kinds = args.kinds
    rows, summary = [], {}
    for name_x, name_y in pairs:
        pair = dataset.pair(name_x, name_y)
        size = {"hole_fraction": args.hole_fraction}
        damaged = [{k: damaged_pair(pair, k, s, size) for k in kinds} for s in range(args.damage_seeds)]
        for desc in args.descriptors:
            for label, changes in variants.items():
                config = replace(MatchConfig(), **changes)
                clean, seconds, _ = run(pair.mesh_x, pair.mesh_y, pair, config, descriptors[desc])
                summary.setdefault((desc, label, "clean"), []).append((clean, clean))
                for s in range(args.damage_seeds):
                    name = f"{name_x}-{name_y}" + (f" seed {s}" if args.damage_seeds > 1 else "")
                    row = [name, desc, label, clean]
                    for kind in kinds:
                        if damaged[s][kind] is None:  # this damage does not apply to these shapes
                            row += ["-", "n/a", 0]
                            continue
                        err, sec, n_warn = run(*damaged[s][kind], pair, config, descriptors[desc])
                        row += [err, f"{100 * (err / clean - 1):+.1f} %", n_warn]
                        summary.setdefault((desc, label, kind), []).append((clean, err))
                    rows.append(row)
                print(f"{name_x}-{name_y} {desc} {label}: clean {clean:.2f} ({seconds:.1f} s)", flush=True)
    headers = ["pair", "descriptor", "variant", "clean"]
    for kind in kinds:
        headers += [kind, "change", "warnings"]
    print_table(headers, rows)
    print()
    means = []
    for (desc, label, kind), values in summary.items():
        if kind == "clean":
            continue
        clean, err = np.array(values).T
        means.append([desc, label, kind, len(values), clean.mean(), err.mean(),
                      f"{100 * (err.mean() / clean.mean() - 1):+.1f} %", int(np.sum(err <= 1.1 * clean)),
                      f"{100 * np.max(err / clean - 1):+.1f} %"])
    print_table(["descriptor", "variant", "damage", "matches", "clean mean", "damaged mean", "change of mean",
                 "within +10 %", "worst match"], means)


if __name__ == "__main__":
    main()
