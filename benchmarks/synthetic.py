"""Synthetic pairs: time per pair, and isometry distortion beside real TOSCA_r pairs.

    python benchmarks/synthetic.py                       # 20 pairs at 5k, noise 0 / 0.1 / 0.3
    python benchmarks/synthetic.py --n 50 --noise 0 --real-pairs 40
    python benchmarks/synthetic.py --pictures out/       # also the contact sheet and 4 pairs
    python benchmarks/synthetic.py --kinds human --n 20 --noise 0 --real-pairs 0   # Anny bodies

Time: wall and CPU (process) seconds of ``make_pair`` (creature, two independent remeshings,
poses, ground truth) in this one process; on a loaded machine the CPU time is the steadier one.
Human pairs (``--kinds human``) have 3k-15k vertices per shape whatever ``--n-verts`` says. Distortion: for every pair, geodesic distances between ``--samples``
ground-truth correspondences on both shapes (heat method), their Pearson correlation and mean
relative change, and the mean relative edge-length change of each shape from its rest pose
(synthetic only). Real rows use the ``.vts`` ground truth of pairs spread over
``test_pairs.txt`` of ``../shared/data/TOSCA_r`` (and ``TOSCA_r_nonisometric``) when present;
they are read here only, never by the generator.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import print_table  # noqa: E402

DATA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data"


def synthetic_rows(n: int, n_verts: int, noises: list[float], samples: int, pictures: Path | None,
                   kinds: tuple[str, ...] | None = None):
    from torch_fmaps.synthetic import PairConfig, make_pair

    base = PairConfig() if kinds is None else replace(PairConfig(), kinds=kinds)
    if kinds is not None and "human" in kinds:
        from torch_fmaps.synthetic.human_body import anny_body

        anny_body()  # load anny once, outside the timings
    rows, times, timed_pairs = [], [], []
    for noise in noises:
        config = replace(base, n_verts=n_verts, noise=noise)
        corr, rel, edge = [], [], []
        for seed in range(n):
            t0, c0 = time.perf_counter(), time.process_time()
            pair = make_pair(seed, config)
            if noise == noises[0]:
                times.append((time.perf_counter() - t0, pair.kind, pair.x.n_verts, pair.y.n_verts,
                              time.process_time() - c0))
                timed_pairs.append(pair)
            g = pair.geodesic_distortion(n_samples=samples, seed=seed)
            corr.append(g.correlation)
            rel.append(g.mean_relative_change)
            edge.append(0.5 * (pair.edge_change_x + pair.edge_change_y))
        rows.append([f"synthetic, noise {noise:g}", n, np.mean(corr), np.min(corr), np.mean(rel),
                     np.mean(edge)])
    if pictures is not None:
        write_pictures(pictures, timed_pairs, n_verts, base)
    return rows, times


def real_rows(name: str, n_pairs: int, samples: int):
    from torch_fmaps import TriangleMesh
    from torch_fmaps.synthetic import geodesic_distortion

    root = DATA / name
    if n_pairs < 1 or not (root / "test_pairs.txt").is_file():
        return []
    lines = [ln.split() for ln in (root / "test_pairs.txt").read_text().splitlines() if ln.strip()]
    chosen = [lines[i] for i in np.linspace(0, len(lines) - 1, min(n_pairs, len(lines))).astype(int)]
    corr, rel = [], []
    for i, (a, b) in enumerate(chosen):
        mesh_a = TriangleMesh.load(root / "off" / f"{a}.off", validate=False)
        mesh_b = TriangleMesh.load(root / "off" / f"{b}.off", validate=False)
        gt_a = np.loadtxt(root / "corres" / f"{a}.vts", dtype=np.int64) - 1
        gt_b = np.loadtxt(root / "corres" / f"{b}.vts", dtype=np.int64) - 1
        g = geodesic_distortion(mesh_a.verts.numpy(), mesh_a.faces.numpy(), mesh_b.verts.numpy(),
                                mesh_b.faces.numpy(), gt_a, gt_b, n_samples=samples, seed=i)
        corr.append(g.correlation)
        rel.append(g.mean_relative_change)
    return [[name, len(chosen), np.mean(corr), np.min(corr), np.mean(rel), "-"]]


def write_pictures(out: Path, pairs, n_verts: int, base) -> None:
    """Contact sheet of 16 random shapes (seeds 1000+) and ground-truth colour transfer of 4 pairs,
    as ``synthetic_*.png`` (``<kinds>_*.png`` when the families are not the default ones)."""
    from torch_fmaps.synthetic import PairConfig, make_shapes
    from torch_fmaps.viz import contact_sheet, correspondence_figure

    config = replace(base, n_verts=n_verts)
    prefix = "synthetic" if base.kinds == PairConfig().kinds else "_".join(base.kinds)
    meshes, titles = [], []
    for seed in range(1000, 1016):
        creature, (shape,) = make_shapes(seed, 1, config)
        meshes.append((shape.verts, shape.faces))
        titles.append(f"seed {seed}: {creature.kind}, {len(shape.verts)} v")
    print("wrote", contact_sheet(meshes, out / f"{prefix}_contact_sheet.png", titles=titles))
    first_of_kind = {}
    for i, p in enumerate(pairs):  # one pair of each family first, then fill up in seed order
        first_of_kind.setdefault(p.kind, i)
    order = sorted(first_of_kind.values()) + [i for i in range(len(pairs)) if i not in first_of_kind.values()]
    shown = [pairs[i] for i in order[:4]]
    print("wrote", correspondence_figure(
        [(p.x.verts.numpy(), p.x.faces.numpy(), p.y.verts.numpy(), p.y.faces.numpy(), p.p2p_yx.numpy())
         for p in shown], out / f"{prefix}_pairs.png", titles=[f"seed {p.seed} {p.kind}" for p in shown]))


def timing_rows(times: list[tuple[float, str, int, int, float]]) -> list[list[object]]:
    """One row per family and one for all: count, mean/median/max wall seconds, median/max CPU
    seconds, mean vertex counts."""
    def row(label: str, chosen: list[tuple[float, str, int, int, float]]) -> list[object]:
        sec = np.array([t[0] for t in chosen])
        cpu = np.array([t[4] for t in chosen])
        return [label, len(chosen), float(sec.mean()), float(np.median(sec)), float(sec.max()),
                float(np.median(cpu)), float(cpu.max()),
                round(np.mean([t[2] for t in chosen])), round(np.mean([t[3] for t in chosen]))]

    kinds = sorted({t[1] for t in times})
    return [row(k, [t for t in times if t[1] == k]) for k in kinds] + [row("all", times)]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--n", type=int, default=20, help="synthetic pairs per noise level")
    parser.add_argument("--n-verts", type=int, default=5000)
    parser.add_argument("--noise", type=float, nargs="+", default=[0.0, 0.1, 0.3])
    parser.add_argument("--samples", type=int, default=64, help="correspondences per pair for geodesics")
    parser.add_argument("--real-pairs", type=int, default=20, help="real pairs per data set")
    parser.add_argument("--pictures", type=Path, default=None, help="directory for the PNGs")
    parser.add_argument("--kinds", default=None,
                        help="comma-separated families (default: the creatures; 'human' needs anny)")
    args = parser.parse_args()

    kinds = None if args.kinds is None else tuple(k.strip() for k in args.kinds.split(","))
    rows, times = synthetic_rows(args.n, args.n_verts, args.noise, args.samples, args.pictures, kinds)
    for name in ("TOSCA_r", "TOSCA_r_nonisometric"):
        rows += real_rows(name, args.real_pairs, args.samples)

    print(f"\nTime per pair (generation + 2 remeshings + ground truth), nominal {args.n_verts} vertices, "
          f"{len(times)} pairs, one process:")
    print_table(["family", "pairs", "mean s", "median s", "max s", "median cpu s", "max cpu s",
                 "mean n_x", "mean n_y"],
                timing_rows(times))
    print(f"\nIsometry distortion of ground truth ({args.samples} sampled correspondences per pair, "
          "heat-method geodesics over sqrt(area)):")
    print_table(["pairs", "n", "geodesic corr (mean)", "corr (min)", "rel. geodesic change",
                 "rel. edge change"], rows)


if __name__ == "__main__":
    main()
