"""Collect the candidate maps (learned model, WKS) of many pairs once, for offline safeguard study.

    OMP_NUM_THREADS=1 python benchmarks/safeguard_collect.py tosca --out /tmp/sg_tosca.pt
    OMP_NUM_THREADS=1 python benchmarks/safeguard_collect.py synth --seeds 2000-2060 --out /tmp/sg_synth.pt
    OMP_NUM_THREADS=1 python benchmarks/safeguard_collect.py synth --kinds human --damaged \
        --seeds 7000000-7000012 --out /tmp/sg_humans_damaged.pt

Each record holds both shapes (vertices, faces), both candidates' point maps and functional maps
(before and after ZoomOut), their per-point strict (and, on TOSCA_r, symmetric-allowed) errors
and timings. The file is rewritten atomically after every pair, so a partial run is usable.
``benchmarks/safeguard.py`` scores the records without ground truth and evaluates the choices.
"""

from __future__ import annotations

import argparse
import io
import sys
from dataclasses import replace
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import shard  # noqa: E402

TOSCA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "TOSCA_r"


def _pairs(args):
    """``(count, iterator of (label, kind, mesh_x, mesh_y, gt_x, gt_y, sym_gt_x))``."""
    if args.source == "tosca":
        from torch_fmaps.data import ShapeDataset

        dataset = ShapeDataset(args.data)
        pairs = dataset.pairs
        if args.pairs:
            pairs = pairs[:: max(1, len(pairs) // args.pairs)][: args.pairs]
        # visit the pairs with a stride coprime to their count, so a partial run covers every class
        stride = next(s for s in (37, 41, 43, 47) if np.gcd(s, len(pairs)) == 1)
        pairs = shard([pairs[(i * stride) % len(pairs)] for i in range(len(pairs))], args.shard)

        def tosca():
            for name_x, name_y in pairs:
                p = dataset.pair(name_x, name_y)
                kind = "".join(c for c in name_x if not c.isdigit())
                # every n-th ground-truth point: a per-pair mean within noise of all, at a fraction
                # of the geodesic rows
                keep = slice(None, None, args.gt_stride)
                yield (f"{name_x}-{name_y}", kind, p.mesh_x, p.mesh_y, p.gt_x[keep], p.gt_y[keep],
                       None if p.sym_gt_x is None else p.sym_gt_x[keep])

        return len(pairs), tosca()
    from torch_fmaps.pointwise import farthest_point_sampling
    from torch_fmaps.synthetic import PairConfig
    from torch_fmaps.synthetic.augment import DamageAugment
    from torch_fmaps.synthetic.dataset import SyntheticPairDataset

    lo, hi = (int(s) for s in args.seeds.split("-"))
    kinds = tuple(args.kinds.split(","))

    config = PairConfig(n_verts=args.n_verts, kinds=kinds)
    if kinds == ("human",):  # the anny family: about 5k vertices, as in benchmarks/learned.py
        config = replace(config, human_n_verts=(int(0.9 * args.n_verts), int(1.1 * args.n_verts)))
    # --damaged: both sides damaged as in training augmentation (drawn from the seed) and filled
    dataset = SyntheticPairDataset(shard(list(range(lo, hi)), args.shard), config,
                                   damage=DamageAugment(p=1.0) if args.damaged else None)

    def synth():
        for i in range(len(dataset)):
            item = dataset[i]
            gt_y = farthest_point_sampling(item["y"].verts, args.gt_points)
            sym = item.get("p2p_sym_yx")
            suffix = "-damaged" if args.damaged else ""
            yield (f"seed{item['seed']}{suffix}", item["kind"], item["x"], item["y"], item["p2p_yx"][gt_y],
                   gt_y, None if sym is None else sym[gt_y])

    return len(dataset), synth()


def main() -> None:
    from tqdm.auto import tqdm

    from torch_fmaps._io import atomic_write
    from torch_fmaps.nn.model import load_default_model
    from torch_fmaps.pipeline import MatchConfig, match
    from torch_fmaps.spectral import SpectralBasis

    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("source", choices=["tosca", "synth"])
    parser.add_argument("--out", required=True)
    parser.add_argument("--data", default=str(TOSCA))
    parser.add_argument("--pairs", type=int, default=0, help="evenly spaced TOSCA_r subset (0 = all)")
    parser.add_argument("--seeds", default="2000-2030", help="synthetic seeds lo-hi (hi excluded)")
    parser.add_argument("--kinds", default="humanoid,quadruped,freeform")
    parser.add_argument("--n-verts", type=int, default=5000)
    parser.add_argument("--gt-points", type=int, default=300, help="synthetic: evaluated vertices of y")
    parser.add_argument("--gt-stride", type=int, default=5, help="TOSCA_r: evaluate every n-th ground-truth point")
    parser.add_argument("--damaged", action="store_true", help="synth: damage both sides (holes, noise), as in training")
    parser.add_argument("--shard", default="0/1", metavar="I/N",
                        help="collect only part I of N (every N-th pair from I), to run N processes; "
                             "safeguard.py joins the files with '+'")
    parser.add_argument("--cache", default="/tmp/sg_cache")
    args = parser.parse_args()

    cfg = MatchConfig()
    k_basis = max(cfg.k, cfg.k_final)
    candidates = {"learned": load_default_model(), "wks": None}
    records = []
    count, jobs = _pairs(args)
    for label, kind, mx, my, gt_x, gt_y, sym in tqdm(jobs, total=count, desc="pairs", unit="pair"):
        t0 = time.perf_counter()
        bx = SpectralBasis.from_mesh(mx, k_basis, cache_dir=args.cache)
        by = SpectralBasis.from_mesh(my, k_basis, cache_dir=args.cache)
        rec = {"label": label, "kind": kind, "verts_x": mx.verts, "faces_x": mx.faces, "verts_y": my.verts,
               "faces_y": my.faces, "gt_x": gt_x, "gt_y": gt_y, "basis_seconds": time.perf_counter() - t0,
               "candidates": {}}
        for name, desc in candidates.items():
            res = match(mx, my, config=cfg, descriptor=desc, basis_x=bx, basis_y=by, gt=(gt_x, gt_y),
                        sym_gt_x=sym, cache_dir=args.cache)
            rec["candidates"][name] = {
                "p2p_yx": res.p2p_yx.int(), "p2p_yx_init": res.p2p_yx_init.int(),
                "C_xy": res.C_xy.float(), "C_xy_init": res.C_xy_init.float(),
                "strict": res.errors.strict.float(), "strict_init": res.errors_init.strict.float(),
                "symmetric": None if res.errors.symmetric is None else res.errors.symmetric.float(),
                "timings": res.timings}
        records.append(rec)
        buf = io.BytesIO()
        torch.save(records, buf)
        atomic_write(args.out, lambda fh: fh.write(buf.getvalue()))


if __name__ == "__main__":
    main()
