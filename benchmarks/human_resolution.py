"""Held-out synthetic humans across resolutions: a 20k-50k body against a 5k one, and the 5k pair.

    python benchmarks/human_resolution.py                      # 12 pairs, the default descriptor
    python benchmarks/human_resolution.py --pairs 4 --high 45000,50000 --json runs/hr.json
    python benchmarks/human_resolution.py --pairs 6 --groups r-r,full-r,r-full,full-full --facets subdivided --denoise off
    python benchmarks/human_resolution.py --pairs 12 --high 1500,2000 --groups r-r,full-r,r-full,full-full   # coarse "full"
    python benchmarks/human_resolution.py --people --full-relax 0 --damage component,fins,scan_holes \
        --groups r-r,full-r,r-full,full-full                       # as mixed-source sets come

TOSCA_fullres (``benchmarks/resolution.py``) has three pairs a class, and its cross-resolution
ground truth goes through the TOSCA_r remeshing. Here both resolutions come from one Anny body, so
the ground truth is exact at either (``synthetic.human.human_ground_truth``, through the shared
Anny topology). For each held-out seed (``learned.SYNTHETIC_HUMAN_SEED`` on, never trained or
validated on) the ``human`` family makes the pair twice, at 4500-5500 vertices a shape ("r") and at
``--high`` vertices ("full"): the same body and the same two poses, remeshed on their own (the
vertex count is drawn from the shape's random stream before the pose, and the pose does not depend
on it). Groups, x then y: ``r-r``, ``full-r`` and ``r-full`` (``full-full`` on request). Above
``MatchConfig.max_verts`` a side goes through the multi-resolution path. The error is the strict
geodesic error ×100 on 1000 fixed vertices of y, as in ``benchmarks/learned.py``; the table gives
each group against r-r on the same seeds.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import peak_rss_mb, print_table  # noqa: E402
from learned import PEOPLE_NOISE, SYNTHETIC_HUMAN_SEED, SYNTHETIC_POINTS  # noqa: E402

GROUPS = ("r-r", "full-r", "r-full", "full-full")
LOW = (4500, 5500)


def _mesh(shape, name: str):
    from torch_fmaps.mesh import TriangleMesh

    return TriangleMesh(torch.from_numpy(shape.verts), torch.from_numpy(shape.faces), name=name)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--pairs", type=int, default=12, help="held-out seeds (default 12)")
    p.add_argument("--high", default="20000,50000", help="lo,hi vertex counts of the full-resolution shapes")
    p.add_argument("--groups", default="r-r,full-r,r-full", help=f"comma-separated, of {','.join(GROUPS)}")
    p.add_argument("--descriptor", default="auto", help="match()'s descriptor (default auto)")
    p.add_argument("--damage", default="",
                   help="comma-separated synthetic.damage kinds applied in turn to each full-resolution shape "
                        "(as mixed-source scans come: e.g. component,fins,scan_holes)")
    p.add_argument("--facets", choices=("subdivided", "decimated"), default=None,
                   help="the full-resolution shapes are the 5k ones with flat facets instead of fresh 20k-50k bodies: "
                        "midpoint-subdivided once ('subdivided': 4x the vertices, 19k-22k; as an up-sampled low-poly "
                        "mesh comes), or subdivided and decimated back to twice the vertices ('decimated': 9k-11k, "
                        "needle triangles on the facets; the ground truth through the nearest vertex)")
    p.add_argument("--people", action="store_true",
                   help=f"pairs of two people (phenotypes moved by N(0, {PEOPLE_NOISE}), as in learned.py "
                        "--synthetic-people)")
    p.add_argument("--full-relax", type=int, default=None, metavar="R",
                   help="relaxation rounds of the full-resolution remeshing (default 3; 0: quadric decimation's "
                        "anisotropic triangles, as artist and decimated meshes come)")
    p.add_argument("--denoise", default=None, help="MatchConfig.denoise (default: the library's)")
    p.add_argument("--max-verts", type=int, default=None, help="MatchConfig.max_verts (default: the library's)")
    p.add_argument("--min-verts", type=int, default=None, help="MatchConfig.min_verts (default: the library's)")
    p.add_argument("--zoomout-polish", type=int, default=None, help="MatchConfig.zoomout_polish (default: the library's)")
    p.add_argument("--k", type=int, default=None, help="MatchConfig.k (default: the library's)")
    p.add_argument("--k-final", type=int, default=None, help="MatchConfig.k_final (default: the library's)")
    p.add_argument("--json", default=None, help="also write the per-match records here (after each match)")
    args = p.parse_args()
    groups = args.groups.split(",")
    if not set(groups) <= set(GROUPS) or "r-r" not in groups:
        p.error(f"--groups must include r-r and come from {', '.join(GROUPS)}")
    high = tuple(int(v) for v in args.high.split(","))
    kinds = [k for k in args.damage.split(",") if k]

    import fast_simplification
    import trimesh
    from scipy.spatial import cKDTree
    from tqdm.auto import tqdm
    from torch_fmaps.mesh import TriangleMesh
    from torch_fmaps.pipeline import MatchConfig, match
    from torch_fmaps.synthetic import PairConfig
    from torch_fmaps.synthetic.damage import DAMAGE_KINDS, damage
    from torch_fmaps.synthetic.human import human_ground_truth, make_human_shapes
    from train.unsupervised import validation_points

    config = MatchConfig(**{name: value for name, value in (("max_verts", args.max_verts), ("min_verts", args.min_verts),
                                                            ("denoise", args.denoise),
                                                            ("zoomout_polish", args.zoomout_polish), ("k", args.k),
                                                            ("k_final", args.k_final)) if value is not None})
    if not set(kinds) <= set(DAMAGE_KINDS):
        p.error(f"--damage kinds come from {', '.join(DAMAGE_KINDS)}")

    def mesh(shape, res: str, name: str, damage_seed: int):
        """The shape as a mesh, and the mesh vertex standing for each shape vertex ``(n,)``; a
        full-resolution one damaged (vertex indices kept, so is the ground truth)."""
        out, index = _mesh(shape, name), np.arange(len(shape.verts))
        if args.facets and res == "full":  # midpoint subdivision keeps the vertices first, the ground truth with them
            verts, faces = trimesh.remesh.subdivide(shape.verts, shape.faces)
            if args.facets == "decimated":
                verts, faces = fast_simplification.simplify(verts, faces.astype(np.int32), target_count=2 * len(shape.faces))
                verts, faces = np.asarray(verts, dtype=np.float64), np.asarray(faces, dtype=np.int64)
                index = cKDTree(verts).query(shape.verts)[1]
            out = TriangleMesh(torch.from_numpy(verts), torch.from_numpy(faces), name=name)
        for i, kind in enumerate(kinds if res == "full" else []):
            out = damage(out, kind, seed=damage_seed + i)
        return out, torch.from_numpy(index)

    base_config = replace(PairConfig(), kinds=("human",), human_noise=PEOPLE_NOISE if args.people else 0.0)
    configs = {"r": replace(base_config, human_n_verts=LOW), "full": replace(base_config, human_n_verts=high)}
    if args.full_relax is not None:
        configs["full"] = replace(configs["full"], relax_iterations=args.full_relax)
    records = []
    bar = tqdm(total=args.pairs * len(groups), desc="matches", unit="match")
    for seed in range(SYNTHETIC_HUMAN_SEED, SYNTHETIC_HUMAN_SEED + args.pairs):
        shapes = {res: make_human_shapes(seed, 2, cfg)[1] for res, cfg in configs.items()
                  if res == "r" or not args.facets}
        if args.facets:
            shapes["full"] = shapes["r"]  # subdivided in mesh()
        for group in groups:
            res_x, res_y = group.split("-")
            x, y = shapes[res_x][0], shapes[res_y][1]
            p2p_yx = human_ground_truth(x, y)[0]
            gt_y = validation_points(len(y.verts), SYNTHETIC_POINTS, seed)
            try:
                mesh_x, index_x = mesh(x, res_x, f"human{seed}_x_{res_x}", 100 * seed)
                mesh_y, index_y = mesh(y, res_y, f"human{seed}_y_{res_y}", 100 * seed + 50)
            except ValueError as exc:  # a damage that does not apply (contact: no two parts near)
                tqdm.write(f"seed {seed} {group}: left out, {exc}")
                bar.update()
                continue
            t = time.perf_counter()
            result = match(mesh_x, mesh_y, config=config, descriptor=args.descriptor,
                           gt=(index_x[torch.from_numpy(p2p_yx)[gt_y]], index_y[gt_y]))
            records.append(dict(seed=seed, group=group, n_x=mesh_x.n_verts, n_y=mesh_y.n_verts,
                                error_x100=100 * float(result.errors.strict.double().mean()),
                                seconds=time.perf_counter() - t - result.timings.get("evaluate", 0.0),
                                picked=result.picked, zoomout_kept=result.zoomout_kept))
            bar.update()
            if args.json:
                Path(args.json).write_text(json.dumps(records, indent=1))
    bar.close()

    by = {(r["seed"], r["group"]): r for r in records}
    seeds = sorted(s for s in {r["seed"] for r in records} if all((s, g) in by for g in groups))  # every group matched
    if not seeds:
        sys.exit("no pair was matched in every group (every pair left out above); nothing to tabulate")
    base = np.mean([by[(s, "r-r")]["error_x100"] for s in seeds])
    rows = []
    for group in groups:
        rs = [by[(s, group)] for s in seeds]
        err = np.mean([r["error_x100"] for r in rs])
        lower = sum(r["error_x100"] < by[(r["seed"], "r-r")]["error_x100"] for r in rs)
        rows.append([group, len(rs), f"{min(r['n_x'] for r in rs)}-{max(r['n_x'] for r in rs)}",
                     f"{min(r['n_y'] for r in rs)}-{max(r['n_y'] for r in rs)}", err, err / base,
                     f"{lower}/{len(rs)}", np.mean([r["seconds"] for r in rs])])
    print(f"\n{len(seeds)} held-out synthetic human pairs (seeds {seeds[0]}-{seeds[-1]}), descriptor "
          f"{args.descriptor}, max_verts {config.max_verts}, min_verts {config.min_verts}, polish {config.zoomout_polish}, denoise {config.denoise}, "
          f"full resolution {'the 5k shapes ' + args.facets if args.facets else 'fresh'}, damaged: {', '.join(kinds) or 'no'}, "
          f"{'two people' if args.people else 'one person'}, full-resolution relaxation {configs['full'].relax_iterations}; "
          f"strict error x100 on {SYNTHETIC_POINTS} vertices of y")
    print_table(["group", "pairs", "n_x", "n_y", "error x100", "ratio to r-r", "below r-r", "s / match"], rows)
    guarded = [f"{r['group']} {r['seed']}" for r in records if not r["zoomout_kept"]]
    print(f"the ZoomOut guard kept the map before ZoomOut on {len(guarded)} of {len(records)} matches"
          + (f": {', '.join(guarded)}" if guarded else ""))
    print(f"peak RSS {peak_rss_mb():.0f} MB")


if __name__ == "__main__":
    main()
