"""The shipped descriptor model against the axiomatic WKS pipeline on TOSCA_r, in one run.

    python benchmarks/learned.py                       # 32 evenly spaced test pairs
    python benchmarks/learned.py --pairs 0 --model runs/default/model.pt   # all 284 pairs

Both use the same layer (weights, orientation term, k) and the same ZoomOut; only the
per-vertex descriptors differ (100 WKS energies vs the network, trained on procedural shapes
only, so TOSCA_r is zero-shot). Reports the mean strict geodesic error ×100 after and before
refinement, the symmetric-allowed error, PCK AUC, and the pipeline time per pair; writes a PCK
figure.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import print_table  # noqa: E402

TOSCA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "TOSCA_r"


def main() -> None:
    from torch_fmaps.data import ShapeDataset
    from torch_fmaps.metrics import pck_auc, pck_curve
    from torch_fmaps.nn.model import DescriptorModel, load_default_model
    from torch_fmaps.pipeline import MatchConfig, evaluate_pairs
    from torch_fmaps.viz import plot_pck

    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--data", default=str(TOSCA))
    parser.add_argument("--pairs", type=int, default=32, help="evenly spaced subset size (0 = all)")
    parser.add_argument("--model", default=None, help="checkpoint (default: the shipped model)")
    parser.add_argument("--adapt", type=int, default=0, help="also run with this many adaptation steps")
    parser.add_argument("--cache", default=None, help="spectral/geodesic cache directory")
    parser.add_argument("--out", default="out")
    parser.add_argument("--per-pair", action="store_true", help="also print each pair's error x100")
    args = parser.parse_args()
    if not Path(args.data, "off").is_dir():
        print(f"{args.data} not found: nothing to benchmark")
        return
    dataset = ShapeDataset(args.data)
    pairs = dataset.pairs
    if args.pairs:
        pairs = pairs[:: max(1, len(pairs) // args.pairs)][: args.pairs]
    model = load_default_model() if args.model is None else DescriptorModel.load(args.model).eval()
    config = MatchConfig()
    runs = {"WKS (axiomatic)": (config, None), "learned": (config, model)}
    if args.adapt:
        from dataclasses import replace

        runs[f"learned + {args.adapt} adaptation steps"] = (replace(config, adapt_steps=args.adapt), model)
    rows, curves, per_pair = [], {}, {}
    for label, (cfg, descriptor) in runs.items():
        ev = evaluate_pairs(dataset, pairs, config=cfg, descriptor=descriptor, cache_dir=args.cache)
        thr, frac = pck_curve(ev.strict)
        curves[label] = (thr, frac)
        per_pair[label] = ev.per_pair
        rows.append([label, ev.mean_x100(), ev.mean_x100("init"), ev.mean_x100("symmetric"),
                     pck_auc(thr, frac), float(np.mean(ev.seconds))])
    print(f"{len(pairs)} TOSCA_r pairs, k = {config.k} -> ZoomOut {config.k_final}")
    print_table(["descriptor", "error x100", "before ZoomOut", "sym-allowed", "PCK AUC", "s / pair"], rows)
    if args.per_pair:
        print_table(["pair"] + list(per_pair), [[f"{x}-{y}"] + [v[i] for v in per_pair.values()]
                                                 for i, (x, y) in enumerate(pairs)])
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    plot_pck(curves, out / "learned_pck.png", title=f"TOSCA_r, {len(pairs)} pairs")
    print(f"wrote {out / 'learned_pck.png'}")


if __name__ == "__main__":
    main()
