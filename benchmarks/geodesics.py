"""Ground-truth geodesics: potpourri3d one source at a time against the batched heat method.

For each shape, every ground-truth source (``.vts`` and ``.sym.vts`` rows, distinct vertices) is
solved by both engines in the same run, one thread each (``OMP_NUM_THREADS=1`` and
``threadpoolctl``): the old path (``PotpourriHeatSolver``: potpourri3d's
``MeshHeatMethodDistanceSolver(use_robust=True)``, factorisation included) and the new one
(``HeatGeodesicSolver``: cover, flips, factorisations and block solves). The rows are compared
(``|new - old|`` over the row's maximum, max and mean over rows). On one TOSCA_fullres shape only
``--fullres-sources`` evenly spaced sources are timed (all 52k would take half an hour per engine).
``cache cold`` is ``GeodesicCache.distances`` of the pair's ground truth in a fresh disk cache
(new engine, ``.npz`` write included).

Then what matters: the mean geodesic error ×100 of real maps (``match(..., descriptor="wks")`` on
TOSCA_r pairs), evaluated with the rows of each engine (strict and symmetric-allowed).

    python benchmarks/geodesics.py                      # 6 TOSCA_r shapes + fullres david0, 6 pairs
    python benchmarks/geodesics.py --shapes cat0 --pairs cat0:cat1 --fullres none
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import torch  # noqa: E402
from threadpoolctl import threadpool_limits  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import print_table  # noqa: E402

from torch_fmaps import TriangleMesh, match  # noqa: E402
from torch_fmaps.data import read_vts  # noqa: E402
from torch_fmaps.geodesics import HeatGeodesicSolver, PotpourriHeatSolver  # noqa: E402
from torch_fmaps.metrics import GeodesicCache, evaluate_map  # noqa: E402

DATA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data"


class StoredRows:
    """A :class:`~torch_fmaps.metrics.GeodesicDistances` provider from precomputed float64 rows."""

    def __init__(self, sources: np.ndarray, rows: np.ndarray) -> None:
        self.sources, self.rows = sources, rows  # sources sorted

    def distances(self, mesh: TriangleMesh, sources: torch.Tensor, targets: torch.Tensor) -> torch.Tensor:
        r = np.searchsorted(self.sources, sources.numpy())
        return torch.from_numpy(self.rows[r, targets.numpy()])


def ground_truth(name: str, n_verts: int) -> tuple[torch.Tensor, torch.Tensor]:
    corres = DATA / "TOSCA_r" / "corres"
    return read_vts(corres / f"{name}.vts", n_verts), read_vts(corres / f"{name}.sym.vts", n_verts)


def timed_rows(engine, mesh: TriangleMesh, sources: np.ndarray) -> tuple[float, float, np.ndarray]:
    """Setup seconds, solve seconds (one thread) and ``(s, n)`` rows of one engine."""
    verts, faces = mesh.verts.numpy(), mesh.faces.numpy()
    with threadpool_limits(1):
        t0 = time.perf_counter()
        solver = engine(verts, faces)
        t1 = time.perf_counter()
        rows = np.concatenate([r for _, r in solver.rows(sources)])
        return t1 - t0, time.perf_counter() - t1, rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--shapes", default="cat0,david0,horse0,centaur0,wolf0,michael0")
    ap.add_argument("--fullres", default="david0", help="a TOSCA_fullres shape, or 'none'")
    ap.add_argument("--fullres-sources", type=int, default=256)
    ap.add_argument("--pairs", default="cat0:cat1,david0:david1,david0:david6,horse0:horse5,centaur0:centaur1,"
                                       "wolf0:wolf1,michael0:michael1")
    args = ap.parse_args()
    if not (DATA / "TOSCA_r" / "off").is_dir():
        sys.exit(f"benchmark data not found at {DATA}")
    torch.set_num_threads(1)
    rows_of: dict[str, StoredRows] = {}
    table = []
    jobs = [("TOSCA_r", s) for s in args.shapes.split(",") if s]
    if args.fullres != "none":
        jobs.append(("TOSCA_fullres", args.fullres))
    for dataset, name in jobs:
        mesh = TriangleMesh.load(DATA / dataset / "off" / f"{name}.off")
        if dataset == "TOSCA_r":
            gt, sym = ground_truth(name, mesh.n_verts)
            sources = np.unique(torch.cat([gt, sym]).numpy())
        else:
            sources = np.linspace(0, mesh.n_verts - 1, args.fullres_sources).round().astype(np.int64)
        setup_old, solve_old, old = timed_rows(PotpourriHeatSolver, mesh, sources)
        setup_new, solve_new, new = timed_rows(HeatGeodesicSolver, mesh, sources)
        t_old, t_new = setup_old + solve_old, setup_new + solve_new
        rel = np.abs(new - old).max(axis=1) / old.max(axis=1)
        cold = float("nan")
        if dataset == "TOSCA_r":
            rows_of[name] = {"old": StoredRows(sources, old), "new": StoredRows(sources, new)}
            with tempfile.TemporaryDirectory() as tmp, threadpool_limits(1):
                t0 = time.perf_counter()
                GeodesicCache(tmp).distances(mesh, torch.cat([gt, sym]), torch.cat([gt, sym]))
                cold = time.perf_counter() - t0
        table.append([f"{dataset}/{name}", mesh.n_verts, sources.size, setup_old, setup_new,
                      1e3 * solve_old / sources.size, 1e3 * solve_new / sources.size, solve_old / solve_new,
                      t_old, t_new, t_old / t_new, cold, f"{rel.max():.1e}", f"{rel.mean():.1e}"])
        print(f"{name}: old {t_old:.1f} s, new {t_new:.1f} s", flush=True)
    print("\nGeodesic rows, one thread (total = setup + all listed sources)\n")
    print_table(["shape", "verts", "sources", "old setup s", "new setup s", "old ms/src", "new ms/src",
                 "ratio/src", "old total s", "new total s", "ratio total", "cache cold s", "max rel diff",
                 "mean rel diff"], table)

    pair_rows = []
    for pair in [p for p in args.pairs.split(",") if p]:
        name_x, name_y = pair.split(":")
        if name_x not in rows_of:
            print(f"skipping {pair}: {name_x} is not among --shapes")
            continue
        mesh_x = TriangleMesh.load(DATA / "TOSCA_r" / "off" / f"{name_x}.off")
        mesh_y = TriangleMesh.load(DATA / "TOSCA_r" / "off" / f"{name_y}.off")
        gt_x, sym_x = ground_truth(name_x, mesh_x.n_verts)
        gt_y, _ = ground_truth(name_y, mesh_y.n_verts)
        p2p_yx = match(mesh_x, mesh_y, descriptor="wks").p2p_yx
        err = {k: evaluate_map(p2p_yx, mesh_x, gt_x, gt_y, sym_gt_x=sym_x, geodesics=rows_of[name_x][k])
               for k in ("old", "new")}
        pair_rows.append([pair, err["old"].strict_x100, err["new"].strict_x100,
                          f"{err['new'].strict_x100 - err['old'].strict_x100:+.1e}",
                          err["old"].symmetric_x100,
                          f"{err['new'].symmetric_x100 - err['old'].symmetric_x100:+.1e}",
                          f"{float((err['new'].strict - err['old'].strict).abs().max()) * 100:.1e}"])
    if pair_rows:
        print("\nMean geodesic error x100 of WKS maps, evaluated with the rows of each engine\n")
        print_table(["pair", "strict old", "strict new", "Δ strict", "sym old", "Δ sym", "max |Δ| per point ×100"],
                    pair_rows)


if __name__ == "__main__":
    main()
