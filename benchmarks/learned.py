"""A descriptor model against the axiomatic WKS pipeline: TOSCA_r per class, and held-out synthetic humans.

    python benchmarks/learned.py                       # 32 evenly spaced TOSCA_r test pairs
    python benchmarks/learned.py --pairs 0 --model runs/x/model_best.pt   # all 284 pairs
    python benchmarks/learned.py --pairs 0 --synthetic-humans 24          # plus 24 synthetic humans
    python benchmarks/learned.py --pairs 0 --descriptors wks              # WKS only (kept for later runs)
    python benchmarks/learned.py --humans-plus 40      # all 147 human-class pairs + 40 of the others
    python benchmarks/learned.py --class-fraction 0.25  # a quarter of every class, human classes first
    python benchmarks/learned.py --pairs 0 --synthetic-damaged 12 --descriptors wks,learned,auto
    python benchmarks/learned.py --data /nonexistent --synthetic-people 12 --human-shared-mesh --human-verts 6500,7300

Both descriptors go through the same `torch_fmaps.match` (same layer weights, orientation term, k
and ZoomOut); only the per-vertex channels differ: `pipeline.wks_descriptor(100)` against the model
(trained on synthetic shapes only, so TOSCA_r is zero-shot). Each is passed explicitly, whatever
`match` defaults to. Reports the mean strict geodesic error ×100 after and before refinement, the
symmetric-allowed error, PCK AUC, the count of pairs above 10 and the pipeline time per pair,
overall and per TOSCA_r class (david, michael, victoria, cat, dog, horse, centaur, wolf).

Held-out synthetic humans (``--synthetic-humans N``): the pairs of seeds ``SYNTHETIC_HUMAN_SEED``,
``+1``, ... of the ``human`` family (4500-5500 vertices per shape). These seeds are far outside
every training and validation range in train/configs (below 200 000), so their bodies and poses
were never seen. The error is measured on 1000 fixed random vertices of y (the symmetric-allowed
one against the generator's mirror ground truth); the limb-swap rate is the share of lateral
vertices of y (side label ±1) mapped to the other side. ``--synthetic-damaged N``: the first N of
those pairs with both sides damaged (one hole, scan holes, noise, or noise and scan holes, sizes
drawn from the seed; ``torch_fmaps.synthetic.augment``), filled as ``match`` fills them.
``--synthetic-people N``: N pairs of the same seeds made of two people (each shape's phenotype moved
by ``N(0, PEOPLE_NOISE)`` from the subject's, ``PairConfig.human_noise``; ``--people-noise 1``:
unrelated people, children against adults), as real benchmarks pair different people.
``--human-relax 0`` keeps quadric decimation's anisotropic triangles (artist and decimated meshes),
``--human-shared-mesh`` gives both sides of a pair one connectivity (as registrations to a template have),
``--human-verts LO,HI`` sets the vertex counts; each applies to every synthetic section and is named in the pairs' names. ``--descriptors auto`` adds ``match``'s
default (model and WKS, the safeguard keeps one, and the reserve model when neither map scores well;
``--reserve none`` leaves it out; the pick and the scores are stored per pair).

Results are kept per descriptor (WKS, or the model file's hash) and pair in ``--results`` and
reused by later runs, so a new model costs only its own half.
"""

from __future__ import annotations

import argparse
import hashlib
import io
import re
import sys
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from _common import print_table, shard  # noqa: E402

TOSCA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "TOSCA_r"
#: First seed of the held-out synthetic humans (training and validation seeds are below 200 000).
SYNTHETIC_HUMAN_SEED = 5_000_000
#: Phenotype noise of ``--synthetic-people`` (each shape's, so a pair differs by about 0.42 a
#: parameter: another weight, build, height and often gender).
PEOPLE_NOISE = 0.3
#: Vertices of y whose geodesic error is measured on a synthetic pair.
SYNTHETIC_POINTS = 1000
HUMAN_CLASSES = ("david", "michael", "victoria")


def shape_class(name: str) -> str:
    """TOSCA class of a shape name: ``victoria12`` -> ``victoria``."""
    return re.sub(r"\d+$", "", name)


def evenly_spaced(items: list, n: int) -> list:
    """``n`` evenly spaced items (all when ``n`` is 0 or at least ``len(items)``)."""
    if n <= 0 or n >= len(items):
        return list(items)
    return items[:: max(1, len(items) // n)][:n]


def class_subset(pairs: list[tuple[str, str]], fraction: float) -> list[tuple[str, str]]:
    """``max(1, round(fraction · n_c))`` evenly spaced pairs of each class (``n_c`` its pairs), the
    human classes first, so that an interrupted run has covered them."""
    by_class: dict[str, list[tuple[str, str]]] = {}
    for p in pairs:
        by_class.setdefault(shape_class(p[0]), []).append(p)
    order = sorted(by_class, key=lambda c: (c not in HUMAN_CLASSES, c))
    chosen = []
    for c in order:
        members = by_class[c]
        n = min(len(members), max(1, round(fraction * len(members))))
        chosen += [members[int(i)] for i in np.unique(np.round(np.linspace(0, len(members) - 1, n)).astype(int))]
    return chosen


def descriptor_key(model_path: str | None) -> str:
    """Results key of a descriptor: ``wks`` or ``model-<sha256 of the checkpoint file, 12 hex>``."""
    if model_path is None:
        return "wks"
    return "model-" + hashlib.sha256(Path(model_path).read_bytes()).hexdigest()[:12]


def load_results(path: Path) -> dict:
    return torch.load(path, weights_only=False) if path.is_file() else {}


def save_results(path: Path, results: dict) -> None:
    from torch_fmaps._io import atomic_write

    buf = io.BytesIO()
    torch.save(results, buf)
    atomic_write(path, lambda fh: fh.write(buf.getvalue()))


def run_pairs(jobs, descriptor, config, cache, store: dict, results: dict, results_path: Path, label: str) -> None:
    """Match every job ``(name, make) -> (mesh_x, mesh_y, gt, sym_gt_x, sides)`` missing from ``store``."""
    from tqdm.auto import tqdm

    from torch_fmaps.metrics import side_swap_rate
    from torch_fmaps.pipeline import match

    todo = [(name, make) for name, make in jobs if name not in store]
    for name, make in tqdm(todo, desc=label, unit="pair"):
        mesh_x, mesh_y, gt, sym_gt_x, sides = make()
        res = match(mesh_x, mesh_y, config=config, descriptor=descriptor, gt=gt, sym_gt_x=sym_gt_x,
                    cache_dir=cache)
        store[name] = {"strict": res.errors.strict.float(), "init": res.errors_init.strict.float(),
                       "sym": None if res.errors.symmetric is None else res.errors.symmetric.float(),
                       "seconds": res.timings["total"] - res.timings.get("evaluate", 0.0),
                       "swap": None if sides is None else side_swap_rate(res.p2p_yx, *sides),
                       "picked": res.picked, "scores": {name: asdict(sc) for name, sc in res.candidates.items()},
                       "zoomout_kept": res.zoomout_kept, "distortion": res.distortion}
        save_results(results_path, results)  # after every pair: an interrupted run loses nothing


def summary_row(label: str, entries: list[dict]) -> list:
    """Pooled means ×100 (all points of the pairs), PCK AUC, pairs above 10, s / pair."""
    from torch_fmaps.metrics import pck_auc, pck_curve

    strict = torch.cat([e["strict"] for e in entries]).double()
    init = torch.cat([e["init"] for e in entries]).double()
    sym = [e["sym"] for e in entries]
    sym_mean = 100 * float(torch.cat(sym).double().mean()) if all(s is not None for s in sym) else float("nan")
    above = sum(100 * float(e["strict"].double().mean()) > 10 for e in entries)
    return [label, 100 * float(strict.mean()), 100 * float(init.mean()), sym_mean,
            pck_auc(*pck_curve(strict)), above, float(np.mean([e["seconds"] for e in entries]))]


def pair_mean(entry: dict) -> float:
    return 100 * float(entry["strict"].double().mean())


def compare_tables(names: list[str], stores: dict[str, dict], group) -> None:
    """Per-group table: pooled error and pairs above 10 of each descriptor; wins of the last over the first."""
    labels = list(stores)
    groups: dict[str, list[str]] = {}
    for name in names:
        groups.setdefault(group(name), []).append(name)
    rows = []
    for g, members in groups.items():
        row = [g, len(members)]
        for label in labels:
            row.append(100 * float(torch.cat([stores[label][n]["strict"] for n in members]).double().mean()))
        for label in labels:
            row.append(sum(pair_mean(stores[label][n]) > 10 for n in members))
        if len(labels) == 2:
            row.append(sum(pair_mean(stores[labels[1]][n]) < pair_mean(stores[labels[0]][n]) for n in members))
        rows.append(row)
    headers = ["class", "pairs"] + [f"{lb} x100" for lb in labels] + [f"{lb} >10" for lb in labels]
    if len(labels) == 2:
        headers.append(f"{labels[1]} better")
    print_table(headers, rows)


def tosca_jobs(dataset, pairs):
    def make(x, y):
        def build():
            p = dataset.pair(x, y)
            return p.mesh_x, p.mesh_y, (p.gt_x, p.gt_y), p.sym_gt_x, None
        return build

    return [(f"{x}-{y}", make(x, y)) for x, y in pairs]


#: Tags of the ``PairConfig`` fields a synthetic human pair's name records when changed.
MESHING_TAGS = {"human_noise": "people", "relax_iterations": "relax", "human_shared_mesh": "shared",
                "human_n_verts": "verts"}


def _tag_value(value) -> str:
    if isinstance(value, bool):
        return ""
    if isinstance(value, tuple):
        return "-".join(map(str, value))
    return f"{value:g}"


def synthetic_human_jobs(n: int, cache_dir: str | None, damaged: bool = False, **meshing):
    """The first ``n`` held-out synthetic human pairs; ``damaged``: the same pairs with both sides
    damaged as in training augmentation (``synthetic.augment``, ``p = 1``, drawn from the seed) and
    prepared as ``match`` prepares them, the error measured on the prepared y; ``meshing``:
    :class:`~torch_fmaps.synthetic.PairConfig` fields to change (``human_noise``: pairs of two
    people; ``relax_iterations`` 0: the anisotropic triangles of quadric decimation;
    ``human_shared_mesh``: one connectivity for both sides; ``human_n_verts``), each named in the
    pairs' names when it differs from the benchmark's default."""
    from torch_fmaps.synthetic import PairConfig
    from torch_fmaps.synthetic.augment import DamageAugment
    from torch_fmaps.synthetic.dataset import SyntheticPairDataset
    from train.unsupervised import validation_points

    default = replace(PairConfig(), kinds=("human",), human_n_verts=(4500, 5500))
    config = replace(default, **meshing)
    seeds = range(SYNTHETIC_HUMAN_SEED, SYNTHETIC_HUMAN_SEED + n)
    dataset = SyntheticPairDataset(seeds, config, cache_dir=None if cache_dir is None else Path(cache_dir) / "synthetic",
                                   damage=DamageAugment(p=1.0) if damaged else None)

    def make(i):
        def build():
            item = dataset[i]
            gt_y = validation_points(item["y"].n_verts, SYNTHETIC_POINTS, item["seed"])
            sym = None if item.get("p2p_sym_yx") is None else item["p2p_sym_yx"][gt_y]
            sides = None if item.get("side_x") is None else (item["side_x"], item["side_y"])
            return item["x"], item["y"], (item["p2p_yx"][gt_y], gt_y), sym, sides
        return build

    suffix = ("-damaged" if damaged else "") + "".join(
        f"-{tag}{_tag_value(getattr(config, name))}" for name, tag in MESHING_TAGS.items()
        if getattr(config, name) != getattr(default, name))
    return [(f"human{seed}{suffix}", make(i)) for i, seed in enumerate(seeds)]


def main() -> None:
    from torch_fmaps.data import ShapeDataset
    from torch_fmaps.metrics import pck_curve
    from torch_fmaps.nn.model import RESERVE_MODEL, SHIPPED_MODEL, DescriptorModel
    from torch_fmaps.pipeline import Candidates, MatchConfig, wks_descriptor
    from torch_fmaps.viz import plot_pck

    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--data", default=str(TOSCA))
    parser.add_argument("--pairs", type=int, default=32, help="evenly spaced TOSCA_r subset size (0 = all 284)")
    parser.add_argument("--humans-plus", type=int, default=None, metavar="K",
                        help="instead of --pairs: every pair of the human classes, then K evenly spaced "
                             "pairs of the other classes")
    parser.add_argument("--class-fraction", type=float, default=None, metavar="F",
                        help="instead of --pairs: F of each class's pairs (at least one), evenly spaced, "
                             "the human classes first")
    parser.add_argument("--classes", default=None, help="comma list: keep only these TOSCA_r classes")
    parser.add_argument("--model", default=None, help="checkpoint (default: the shipped model)")
    parser.add_argument("--descriptors", default="wks,learned",
                        help="comma list of wks, learned, auto (match's default: both, the safeguard keeps one)")
    parser.add_argument("--adapt", type=int, default=0, help="also run with this many adaptation steps")
    parser.add_argument("--reserve", default=None,
                        help="auto's reserve model, run when no map scores above MatchConfig.reserve_below "
                             "(default: the shipped one with the shipped model, none with --model, as match does)")
    parser.add_argument("--synthetic-humans", type=int, default=0, metavar="N",
                        help="also evaluate N held-out synthetic human pairs (the anny family)")
    parser.add_argument("--synthetic-damaged", type=int, default=0, metavar="N",
                        help="also evaluate the first N of those pairs damaged (holes, noise; filled as match does)")
    parser.add_argument("--synthetic-people", type=int, default=0, metavar="N",
                        help="also evaluate N held-out pairs of two people (phenotypes moved by N(0, SIGMA))")
    parser.add_argument("--people-noise", type=float, default=PEOPLE_NOISE, metavar="SIGMA",
                        help=f"phenotype noise of --synthetic-people (default {PEOPLE_NOISE}: related builds; "
                             "1: unrelated people, children against adults)")
    parser.add_argument("--human-relax", type=int, default=None, metavar="R",
                        help="relaxation rounds of the synthetic humans' remeshing (default 3; 0: the "
                             "anisotropic triangles of quadric decimation, as artist and decimated meshes come)")
    parser.add_argument("--human-shared-mesh", action="store_true",
                        help="one connectivity for both sides of a synthetic human pair (as registrations have)")
    parser.add_argument("--human-verts", default=None, metavar="LO,HI",
                        help="vertex counts of the synthetic humans (default 4500,5500)")
    parser.add_argument("--cache", default=None, help="spectral/geodesic cache directory")
    parser.add_argument("--out", default="out")
    parser.add_argument("--results", default=None, help="per-pair results store (default OUT/learned_results.pt)")
    parser.add_argument("--merge", nargs="*", default=[], metavar="FILE",
                        help="also read these results stores (e.g. the shards' own) before running")
    parser.add_argument("--shard", default=None, metavar="I/N",
                        help="run only every N-th pair from the I-th (0-based; give each shard its own "
                             "--results, then --merge them) and print no tables")
    parser.add_argument("--per-pair", action="store_true", help="also print each pair's error x100")
    args = parser.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    results_path = Path(args.results) if args.results else out / "learned_results.pt"
    results = load_results(results_path)
    for extra in args.merge:
        for key, store in load_results(Path(extra)).items():
            results.setdefault(key, {}).update(store)

    config = MatchConfig()
    model_path = str(SHIPPED_MODEL) if args.model is None else args.model
    names = args.descriptors.split(",")
    model = DescriptorModel.load(model_path).eval() if {"learned", "auto"} & set(names) else None
    runs = {}
    for name in names:
        if name == "wks":
            runs["WKS"] = ("wks", config, wks_descriptor(config.n_descriptors))
        elif name == "learned":
            runs["learned"] = (descriptor_key(model_path), config, model)
            if args.adapt:
                runs[f"learned + {args.adapt} adapt"] = (f"{descriptor_key(model_path)}-adapt{args.adapt}",
                                                         replace(config, adapt_steps=args.adapt), model)
        elif name == "auto":  # match's default: the model, WKS, and the reserve when no map scores well
            candidates = {"learned": model, "wks": wks_descriptor(config.n_descriptors)}
            key = f"auto-{descriptor_key(model_path)}"
            reserve = args.reserve or ("none" if args.model else str(RESERVE_MODEL))
            if reserve != "none" and config.reserve_below is not None:
                candidates = Candidates(candidates, {"reserve": DescriptorModel.load(reserve).eval()})
                key += f"-reserve-{descriptor_key(reserve)}-{config.reserve_below:g}-{config.reserve_margin:g}"
            runs["auto"] = (key, config, candidates)
        else:
            raise SystemExit(f"--descriptors: unknown {name!r}; use wks, learned and/or auto")
    if model is not None:
        print(f"model: {model_path} ({descriptor_key(model_path)})")

    sections = []
    if Path(args.data, "off").is_dir():
        dataset = ShapeDataset(args.data)
        pairs = dataset.pairs
        if args.humans_plus is not None:
            others = [p for p in pairs if shape_class(p[0]) not in HUMAN_CLASSES]
            pairs = [p for p in pairs if shape_class(p[0]) in HUMAN_CLASSES] + evenly_spaced(others, args.humans_plus)
        elif args.class_fraction is not None:
            pairs = class_subset(pairs, args.class_fraction)
        elif args.pairs:
            pairs = evenly_spaced(pairs, args.pairs)
        if args.classes:
            pairs = [p for p in pairs if shape_class(p[0]) in args.classes.split(",")]
        if pairs:
            sections.append(("TOSCA_r", tosca_jobs(dataset, pairs), lambda n: shape_class(n.split("-")[0])))
        else:
            print("no TOSCA_r pair selected (--classes?)")
    else:
        print(f"{args.data} not found: no TOSCA_r")
    meshing = {}
    if args.human_relax is not None:
        meshing["relax_iterations"] = args.human_relax
    if args.human_shared_mesh:
        meshing["human_shared_mesh"] = True
    if args.human_verts:
        meshing["human_n_verts"] = tuple(int(v) for v in args.human_verts.split(","))
    if args.synthetic_humans:
        sections.append(("synthetic humans", synthetic_human_jobs(args.synthetic_humans, args.cache, **meshing),
                         lambda n: "human"))
    if args.synthetic_damaged:
        sections.append(("damaged synthetic humans",
                         synthetic_human_jobs(args.synthetic_damaged, args.cache, True, **meshing), lambda n: "human"))
    if args.synthetic_people:
        sections.append((f"synthetic pairs of two people (sigma {args.people_noise:g})",
                         synthetic_human_jobs(args.synthetic_people, args.cache, human_noise=args.people_noise, **meshing),
                         lambda n: "human"))

    for title, jobs, group in sections:
        if args.shard:
            jobs = shard(jobs, args.shard)
        stores = {}
        for label, (key, cfg, descriptor) in runs.items():
            store = results.setdefault(key, {})
            run_pairs(jobs, descriptor, cfg, args.cache, store, results, results_path, f"{title}, {label}")
            stores[label] = {name: store[name] for name, _ in jobs}
        if args.shard:
            continue
        names = [name for name, _ in jobs]
        print(f"\n{title}: {len(names)} pairs, k = {config.k} -> ZoomOut {config.k_final}")
        rows = [summary_row(label, list(st.values())) for label, st in stores.items()]
        headers = ["descriptor", "error x100", "before ZoomOut", "sym-allowed", "PCK AUC", "pairs > 10", "s / pair"]
        swaps = {label: [e["swap"] for e in st.values()] for label, st in stores.items()}
        if all(s is not None for v in swaps.values() for s in v):
            headers.append("limb swaps %")
            for row, v in zip(rows, swaps.values()):
                row.append(100 * float(np.mean(v)))
        print_table(headers, rows)
        picks = [e.get("picked") for e in stores.get("auto", {}).values()]
        if picks and all(picks):  # stores written before picks were recorded have none
            print("auto kept " + ", ".join(f"{name}'s map on {picks.count(name)}" for name in sorted(set(picks)))
                  + f" of {len(picks)} pairs")
        guarded = {label: sum(e.get("zoomout_kept") is False for e in st.values()) for label, st in stores.items()}
        if any(guarded.values()):  # stores written before the guard have no zoomout_kept
            print("the guard kept the map before ZoomOut on " + ", ".join(f"{n} ({label})" for label, n in guarded.items())
                  + f" of {len(names)} pairs")
        if title == "TOSCA_r":
            compare_tables(names, stores, group)
            humans = [n for n in names if group(n) in HUMAN_CLASSES]
            if humans:
                print(f"human classes ({', '.join(HUMAN_CLASSES)}):")
                compare_tables(humans, stores, lambda n: "humans")
        if args.per_pair:
            print_table(["pair"] + list(stores), [[n] + [pair_mean(st[n]) for st in stores.values()] for n in names])
        if title == "TOSCA_r":
            curves = {label: pck_curve(torch.cat([e["strict"] for e in st.values()]).double())
                      for label, st in stores.items()}
            plot_pck(curves, out / "learned_pck.png", title=f"TOSCA_r, {len(names)} pairs")
            print(f"wrote {out / 'learned_pck.png'}")


if __name__ == "__main__":
    main()
