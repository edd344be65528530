"""The seed paper's experiment on TOSCA_r: value preservation alone vs. descriptor commutativity.

Nogneng & Ovsjanikov (Eurographics 2017) claim that with few descriptors, adding the
commutativity term ``Σ_p ‖C X_p − Y_p C‖²`` to descriptor (value) preservation gives much better
maps. This script measures that claim with our code on real data, and compares our default
pipeline against pyFM's on the same pairs.

Data: ``/work/shared/data/TOSCA_r`` (Bronstein et al. TOSCA, remeshed by Ren et al. 2018); the
script exits with a message when it is absent.

Pairs: ``--pairs N`` (default 64) pairs evenly spaced through ``test_pairs.txt`` — pair
``round(i · 284 / N)`` for ``i = 0 … N−1``; with N = 64 these cover all 8 classes (victoria 15,
cat 13, michael 13, dog 8, horse 6, david 5, centaur 3, wolf 1). ``--all`` takes all 284 pairs.

Rows of the paper's table (``--k``, default 100 as in the paper; ``--k-final`` default 150):

- descriptors: P = 1, 2, 10, 100 WKS channels, all from one 100-energy WKS (σ = 7 δ, on the first
  k eigenpairs): channel ``floor((i + ½) · 100 / P)`` for ``i < P``, the midpoints of P equal
  energy bins (P = 1 → energy 50, P = 2 → 25 and 75, P = 10 → 5, 15, …, 95, P = 100 → all).
  Every subset therefore uses the same narrow band-pass filters; only their number changes.
- ``value pres.``: w_desc = 0.1, w_lap = 1e-3, w_comm = 0, w_orient = 0 (descriptor preservation
  and Laplacian commutativity only).
- ``+ commutativity``: the same plus w_comm = 1 (the paper's energy, no orientation term).
- each with and without ZoomOut (``k → k_final``, step 1, on ``zoomout_samples`` FPS samples);
  the ZoomOut row refines the very map of the row above it, so it adds only the refinement time.
  ``--zoomout-descs`` limits ZoomOut to some P if time demands (default: every P).

Then, timed end to end (eigenbases, descriptors, solve, refinement) with a cold cache (a fresh
cache folder per pair, deleted after): our default pipeline (``MatchConfig()``), and the same
pipeline through pyFM 1.3.1 when it is importable: ``TriMesh.process(k_final)`` (cotangent
Laplacian), WKS with the same number of energies on the same k eigenpairs
(``compute_spectral_descriptors(k_descr=k)``, L²-normalised), ``fit`` with the same weights and
k, the squared Laplacian term (``use_resolvent_laplacian=False``, as ours) and its orientation term,
its own weight normalisation (``normalize_weights=True``, "only the ratios matter", as ours), then
its ZoomOut to the same k_final with the same step on the same number of Euclidean FPS samples
(pyFM's own ``farthest_point_sampling(geodesic=False)``; its default geodesic FPS computes one
geodesic solve per sample), one job (``n_jobs=1``).

Errors (DESIGN.md §5): strict geodesic error ``D_x[gt_x, p2p_yx[gt_y]] / sqrt(area_x)`` ×100,
heat-method geodesics (potpourri3d) cached on disk, and the symmetric-allowed error (min with the
``.sym.vts`` ground truth) beside it; PCK over [0, 0.25] pooled over all pairs, and its AUC.
Times are per pair: for the paper rows descriptors + solve (+ refine), bases precomputed once per
shape and reported separately; for the end-to-end rows everything, cold.

``--sweep`` instead runs one-at-a-time variations of ``MatchConfig`` on ``--sweep-pairs`` pairs
(default 16, a sub-subset of the 64) to choose the defaults.

Measured 2026-12-15 on the shared 2-core machine (load average 4-5, OMP_NUM_THREADS=1):

- 64 pairs, k = 100, layer only, strict / symmetric-allowed error ×100: P=1 45.2/32.1 → 34.8/22.0
  with commutativity (better on 48/64 pairs), P=2 33.0/18.8 → 24.3/9.5 (53/64), P=10 36.9/31.0 →
  19.7/4.5 (62/64), P=100 40.9/35.0 → 19.6/4.5 (63/64). Value preservation alone with P ≤ 2 is
  under-determined (P·k equations for k² unknowns): its minimiser is set by the ridge and the
  solver, so those two rows move by tens of points per pair between solver versions.
- 16 pairs, cold, end to end: our default 12.4/2.9 in 26.8 s per pair, pyFM's same pipeline
  12.8/3.2 in 35.7 s (pyFM/ours 1.33× on totals).
- Sweep (16 pairs): k = 100 with zoomout_samples = 1000 gives 7.2/3.3 in 6.4 s per pair (bases
  excluded) against the k = 50 default's 12.4/2.9 in 9.7 s: fewer left/right flips; w_orient = 0
  doubles the strict error (27.7 vs 12.6 on 8 pairs) at an unchanged symmetric error.

Run with ``OMP_NUM_THREADS=1`` on a shared machine::

    OMP_NUM_THREADS=1 python benchmarks/commutativity.py --pairs 8         # smoke run
    OMP_NUM_THREADS=1 python benchmarks/commutativity.py --out out/        # 64 pairs
    OMP_NUM_THREADS=1 python benchmarks/commutativity.py --sweep
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import sys
import tempfile
import time
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from _common import print_table  # noqa: E402

from torch_fmaps import SpectralBasis, wks  # noqa: E402
from torch_fmaps.data import ShapeDataset, shape_class  # noqa: E402
from torch_fmaps.metrics import GeodesicCache, evaluate_map, pck_auc, pck_curve  # noqa: E402
from torch_fmaps.pipeline import MatchConfig, match  # noqa: E402
from torch_fmaps.viz import save_png  # noqa: E402

DATA = "/work/shared/data/TOSCA_r"
N_ENERGIES = 100


# --------------------------------------------------------------------- pairs and descriptors
def select_pairs(pairs: list[tuple[str, str]], n: int) -> list[tuple[str, str]]:
    """``n`` pairs evenly spaced through ``pairs``: index ``round(i · len / n)``."""
    if n <= 0 or n >= len(pairs):
        return list(pairs)
    return [pairs[round(i * len(pairs) / n)] for i in range(n)]


def wks_channels(n_channels: int, n_energies: int = N_ENERGIES) -> list[int]:
    """Channels of an ``n_energies`` WKS kept for a ``P``-channel subset: bin midpoints."""
    return [int(math.floor((i + 0.5) * n_energies / n_channels)) for i in range(n_channels)]


def wks_subset(n_channels: int, n_energies: int = N_ENERGIES):
    """Descriptor function ``(mesh, basis) -> (n, P)``: evenly spaced channels of one WKS."""
    idx = torch.tensor(wks_channels(n_channels, n_energies))

    def describe(mesh, basis):
        return wks(basis, n_energies)[:, idx]

    return describe


# --------------------------------------------------------------------- evaluation
class Evaluator:
    """Strict and symmetric errors of maps on the pairs, with a disk geodesic cache."""

    def __init__(self, cache_dir: Path) -> None:
        self.geodesics = GeodesicCache(cache_dir / "geodesics", max_shapes_in_memory=2)

    def __call__(self, pair, p2p_yx):
        return evaluate_map(p2p_yx, pair.mesh_x, pair.gt_x, pair.gt_y, sym_gt_x=pair.sym_gt_x,
                            geodesics=self.geodesics)


class Row:
    """Per-pair errors and times of one method."""

    def __init__(self, label: str) -> None:
        self.label = label
        self.strict: list[torch.Tensor] = []
        self.sym: list[torch.Tensor] = []
        self.times: list[float] = []
        self.extra: dict[str, list[float]] = {}

    def add(self, errors, seconds: float, **extra: float) -> None:
        self.strict.append(errors.strict)
        if errors.symmetric is not None:
            self.sym.append(errors.symmetric)
        self.times.append(seconds)
        for k, v in extra.items():
            self.extra.setdefault(k, []).append(v)

    def per_pair(self) -> np.ndarray:
        return np.array([100 * float(e.mean()) for e in self.strict])

    def summary(self) -> dict:
        strict = torch.cat(self.strict)
        thr, frac = pck_curve(strict)
        return {"label": self.label, "pairs": len(self.strict),
                "strict_x100": float(self.per_pair().mean()),
                "symmetric_x100": (float(np.mean([100 * float(e.mean()) for e in self.sym]))
                                   if self.sym else float("nan")),
                "auc": pck_auc(thr, frac), "time_s": float(np.mean(self.times)),
                **{k: float(np.mean(v)) for k, v in self.extra.items()}}

    def curve(self):
        return pck_curve(torch.cat(self.strict))


def summary_table(rows: list[Row], extra_cols: tuple[str, ...] = ()) -> list[dict]:
    out = [r.summary() for r in rows if r.strict]
    headers = ["method", "pairs", "strict err ×100", "sym-allowed ×100", "PCK AUC", "s / pair",
               *extra_cols]
    print_table(headers, [[s["label"], s["pairs"], round(s["strict_x100"], 2),
                           round(s["symmetric_x100"], 2), round(s["auc"], 3), round(s["time_s"], 2),
                           *[round(s.get(c, float("nan")), 2) for c in extra_cols]] for s in out])
    return out


# --------------------------------------------------------------------- pyFM
def pyfm_available() -> bool:
    try:
        import pyFM.functional  # noqa: F401
        import pyFM.mesh  # noqa: F401
    except Exception:
        return False
    return True


def pyfm_match(mesh_x, mesh_y, cfg: MatchConfig, n_descr: int) -> tuple[np.ndarray, float, dict]:
    """pyFM's pipeline with our settings; returns ``(p2p_yx, seconds end to end, stage times)``."""
    from pyFM.functional import FunctionalMapping
    from pyFM.mesh import TriMesh
    from pyFM.refine.zoomout import mesh_zoomout_refine

    stages: dict[str, float] = {}
    t0 = time.perf_counter()
    if cfg.unit_area:  # the same scale handling as ours: each shape at unit area
        mesh_x, mesh_y = mesh_x.normalised(), mesh_y.normalised()
    m1 = TriMesh(mesh_x.verts.numpy(), mesh_x.faces.numpy())
    m2 = TriMesh(mesh_y.verts.numpy(), mesh_y.faces.numpy())
    model = FunctionalMapping(m1, m2)
    k_basis = max(cfg.k, cfg.k_final if cfg.zoomout else cfg.k)
    model.preprocess(n_descr=n_descr, descr_type=None, k_process=k_basis, k_descr=cfg.k)
    t1 = time.perf_counter()
    stages["basis"] = t1 - t0
    model.compute_spectral_descriptors(n_descr=n_descr, descr_type="WKS", k_descr=cfg.k)
    t2 = time.perf_counter()
    stages["descriptors"] = t2 - t1
    e = cfg.energy
    model.fit(K=(cfg.k, cfg.k), w_descr=e.w_desc, w_lap=e.w_lap, w_dcomm=e.w_comm,
              w_orient=e.w_orient, use_resolvent_laplacian=False, normalize_weights=True)
    t3 = time.perf_counter()
    stages["solve"] = t3 - t2
    if cfg.zoomout and cfg.k_final > cfg.k:
        sub = None
        if cfg.zoomout_samples and min(m1.n_vertices, m2.n_vertices) > cfg.zoomout_samples:
            sub = (model.mesh1.farthest_point_sampling(cfg.zoomout_samples, geodesic=False),
                   model.mesh2.farthest_point_sampling(cfg.zoomout_samples, geodesic=False))
        nit = (cfg.k_final - cfg.k) // cfg.zoomout_step
        _, p2p = mesh_zoomout_refine(model.FM_12, model.mesh1, model.mesh2, nit, step=cfg.zoomout_step,
                                     subsample=sub, return_p2p=True, n_jobs=1)
    else:
        p2p = model.get_p2p(n_jobs=1)
    t4 = time.perf_counter()
    stages["refine"] = t4 - t3
    return np.asarray(p2p), t4 - t0, stages


# --------------------------------------------------------------------- runs
def precompute_bases(dataset, names, k_basis, cache_dir: Path) -> dict[str, SpectralBasis]:
    bases = {}
    t0 = time.perf_counter()
    for name in names:
        bases[name] = SpectralBasis.from_mesh(dataset.mesh(name), k_basis, cache_dir=cache_dir / "spectral")
    print(f"bases: {len(names)} shapes at k = {k_basis} in {time.perf_counter() - t0:.1f} s "
          f"(cache {cache_dir / 'spectral'})", flush=True)
    return bases


def timed_match(mesh_x, mesh_y, cfg: MatchConfig, **kw):
    """``match`` with a fresh spectral cache folder (cold), deleted afterwards."""
    tmp = tempfile.mkdtemp(prefix="fm_cold_")
    try:
        return match(mesh_x, mesh_y, config=cfg, cache_dir=tmp, **kw)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def run_paper(args, dataset, pairs, evaluate: Evaluator) -> dict:
    descs = [int(p) for p in args.descs.split(",")]
    zo_descs = set(descs) if args.zoomout_descs == "all" else (
        set() if args.zoomout_descs == "none" else {int(p) for p in args.zoomout_descs.split(",")})
    default = MatchConfig()
    names = sorted({n for p in pairs for n in p})
    bases = {} if args.e2e_only else precompute_bases(dataset, names, max(args.k, args.k_final),
                                                      Path(args.cache))

    base_cfg = replace(default, k=args.k, k_final=args.k_final, n_descriptors=N_ENERGIES,
                       energy=replace(default.energy, w_comm=0.0, w_orient=0.0))
    variants = {"value pres.": base_cfg, "+ commutativity": with_energy(base_cfg, w_comm=1.0)}
    rows: dict[tuple, Row] = {}
    for P in descs:
        for v in variants:
            rows[(P, v, False)] = Row(f"P={P} {v}")
            if P in zo_descs:
                rows[(P, v, True)] = Row(f"P={P} {v} + ZoomOut")
    ours = Row(f"ours default (k={default.k}→{default.k_final}, orient, ZoomOut), cold")
    ours_init = Row(f"ours default before ZoomOut (k={default.k})")
    pyfm = Row("pyFM same pipeline, cold") if not args.no_pyfm and pyfm_available() else None
    if pyfm is None:
        print("pyFM not importable (or --no-pyfm): skipping the pyFM rows.")
    if args.e2e_only:
        rows = {}
        descs = []
    e2e_idx = set() if args.no_e2e else {
        pairs.index(q) for q in select_pairs(pairs, args.e2e_pairs)}
    if args.no_e2e:
        pyfm = None
    ratios, records = [], []

    t_start = time.perf_counter()
    for i, (nx, ny) in enumerate(pairs):
        pair = dataset.pair(nx, ny)
        rec = {"x": nx, "y": ny}
        for P in descs:
            for v, cfg in variants.items():
                zo = P in zo_descs
                res = match(pair.mesh_x, pair.mesh_y, config=replace(cfg, zoomout=zo),
                            descriptor=wks_subset(P), basis_x=bases[nx], basis_y=bases[ny])
                tm = res.timings
                t_solve = tm["descriptors"] + tm["solve"]
                e0 = evaluate(pair, res.p2p_yx_init)
                rows[(P, v, False)].add(e0, t_solve)
                rec[f"P{P} {v}"] = e0.strict_x100
                if zo:
                    e1 = evaluate(pair, res.p2p_yx)
                    rows[(P, v, True)].add(e1, t_solve + tm["refine"])
                    rec[f"P{P} {v} ZO"] = e1.strict_x100
        # end to end, cold: our default pipeline and pyFM's
        if i not in e2e_idx:
            records.append(rec)
            print(f"[{i + 1}/{len(pairs)}] {nx}→{ny} elapsed {time.perf_counter() - t_start:.0f} s", flush=True)
            continue
        res = timed_match(pair.mesh_x, pair.mesh_y, default, descriptor="wks")
        t_ours = res.timings["total"]
        e_ours = evaluate(pair, res.p2p_yx)
        ours.add(e_ours, t_ours, **{f"{k}_s": res.timings[k] for k in ("basis", "descriptors", "solve", "refine")})
        ours_init.add(evaluate(pair, res.p2p_yx_init), res.timings["total"] - res.timings["refine"])
        rec["ours"], rec["ours_s"] = e_ours.strict_x100, t_ours
        if pyfm is not None:
            p2p, t_py, st = pyfm_match(pair.mesh_x, pair.mesh_y, default, default.n_descriptors)
            e_py = evaluate(pair, torch.as_tensor(p2p, dtype=torch.int64))
            pyfm.add(e_py, t_py, **{f"{k}_s": v for k, v in st.items()})
            ratios.append(t_py / t_ours)
            rec["pyfm"], rec["pyfm_s"] = e_py.strict_x100, t_py
        records.append(rec)
        el = time.perf_counter() - t_start
        print(f"[{i + 1}/{len(pairs)}] {nx}→{ny}: ours {rec['ours']:.2f} ({t_ours:.2f} s)"
              + (f", pyFM {rec['pyfm']:.2f} ({rec['pyfm_s']:.2f} s)" if pyfm is not None else "")
              + f", P=1 VP/comm {rec['P1 value pres.'] if 1 in descs else float('nan'):.1f}/"
              f"{rec['P1 + commutativity'] if 1 in descs else float('nan'):.1f}; "
              f"elapsed {el:.0f} s, eta {el / (i + 1) * (len(pairs) - i - 1):.0f} s", flush=True)

    classes = sorted({shape_class(x) for x, _ in pairs})
    print(f"\n## The paper's experiment: TOSCA_r, {len(pairs)} pairs ({len(classes)} classes: "
          f"{', '.join(classes)}), k = {args.k}, ZoomOut to {args.k_final}\n")
    print("Times: descriptors + solve (+ ZoomOut), bases precomputed.\n")
    paper = summary_table(list(rows.values())) if rows else []
    print("\nCommutativity vs. value preservation, per pair (strict error ×100):\n")
    hdr = ["P", "ZoomOut", "value pres.", "+ comm.", "comm. better on", "mean gain"]
    table = []
    for P in descs:
        for zo in (False, True):
            if (P, "value pres.", zo) not in rows:
                continue
            a = rows[(P, "value pres.", zo)].per_pair()
            b = rows[(P, "+ commutativity", zo)].per_pair()
            table.append([P, "yes" if zo else "no", round(a.mean(), 2), round(b.mean(), 2),
                          f"{int((b < a).sum())}/{len(a)}", round(float((a - b).mean()), 2)])
    print_table(hdr, table)

    print(f"\n## End to end, cold cache (eigenbases + descriptors + solve + refinement), "
          f"{len(ours.strict)} pairs\n")
    print(f"settings: {asdict(default)}\n")
    e2e_rows = [ours, ours_init] + ([pyfm] if pyfm is not None else [])
    e2e = summary_table(e2e_rows, ("basis_s", "descriptors_s", "solve_s", "refine_s"))
    out = {"paper": paper, "e2e": e2e, "pairs": pairs, "records": records, "args": vars(args)}
    if pyfm is not None:
        a, b = pyfm.per_pair(), ours.per_pair()
        r = np.array(ratios)
        print(f"\npyFM / ours end-to-end time: mean of per-pair ratios {r.mean():.2f}×, "
              f"median {np.median(r):.2f}×, ratio of totals {sum(pyfm.times) / sum(ours.times):.2f}×; "
              f"ours more accurate on {int((b < a).sum())}/{len(a)} pairs, equal on "
              f"{int((b == a).sum())}; mean strict error ours {b.mean():.2f} vs pyFM {a.mean():.2f}")
        out["ratio"] = {"mean": float(r.mean()), "median": float(np.median(r)),
                        "totals": sum(pyfm.times) / sum(ours.times)}

    outdir = Path(args.out)
    outdir.mkdir(parents=True, exist_ok=True)
    tag = "e2e" if args.e2e_only else "commutativity"
    plot_curves(rows, descs, ours, pyfm, outdir / f"pck_{tag}.png",
                f"TOSCA_r, {len(ours.strict)} pairs" if args.e2e_only else
                f"TOSCA_r, {len(pairs)} pairs, k = {args.k}")
    (outdir / f"{tag}.json").write_text(json.dumps(out, indent=1, default=str))
    print(f"\nwrote {outdir / f'pck_{tag}.png'} and {outdir / f'{tag}.json'}")
    return out


def plot_curves(rows, descs, ours, pyfm, path: Path, title: str) -> None:
    """Two panels: without and with ZoomOut; colour = P, dashed = value preservation alone."""
    from matplotlib.figure import Figure

    colours = dict(zip(descs, ["tab:red", "tab:orange", "tab:green", "tab:blue", "tab:purple"]))
    has_e2e = any(r is not None and r.strict for r in (ours, pyfm))
    panels = [zo for zo in (False, True)
              if any(k[2] == zo and r.strict for k, r in rows.items()) or (zo and has_e2e)]
    fig = Figure(figsize=(6 * max(1, len(panels)), 4.8))
    for j, zo in enumerate(panels):
        ax = fig.add_subplot(1, len(panels), j + 1)
        for P in descs:
            for v, style in (("value pres.", "--"), ("+ commutativity", "-")):
                row = rows.get((P, v, zo))
                if row is None or not row.strict:
                    continue
                thr, frac = row.curve()
                auc = pck_auc(thr, frac)
                ax.plot(thr.numpy(), frac.numpy(), style, color=colours[P],
                        label=f"P={P} {v} (AUC {auc:.3f})")
        if zo:
            for row, colour in ((ours, "black"), (pyfm, "grey")):
                if row is not None and row.strict:
                    thr, frac = row.curve()
                    ax.plot(thr.numpy(), frac.numpy(), ":", color=colour, lw=2,
                            label=f"{row.label.split(',')[0]} (AUC {pck_auc(thr, frac):.3f})")
        ax.set_xlabel("geodesic error / sqrt(area)")
        ax.set_ylabel("fraction of points")
        ax.set_xlim(0, 0.25)
        ax.set_ylim(0, 1)
        ax.grid(alpha=0.3)
        ax.set_title(f"{title}: {'with ZoomOut' if zo else 'layer only'}", fontsize=10)
        ax.legend(fontsize=6.5, loc="lower right")
    fig.tight_layout()
    save_png(fig, path, 120)  # atomic, like every picture of the package


def with_energy(cfg: MatchConfig, **weights: float) -> MatchConfig:
    """``cfg`` with some of its energy's weights changed."""
    return replace(cfg, energy=replace(cfg.energy, **weights))


def sweep_configs() -> list[tuple[str, MatchConfig]]:
    d = MatchConfig()
    out = [("default", d)]
    for k in (30, 80, 100):
        out.append((f"k={k}", replace(d, k=k)))
    for kf in (100, 200):
        out.append((f"k_final={kf}", replace(d, k_final=kf)))
    for wo in (0.0, 0.1, 10.0):
        out.append((f"w_orient={wo:g}", with_energy(d, w_orient=wo)))
    for wc in (0.0, 0.1, 10.0):
        out.append((f"w_comm={wc:g}", with_energy(d, w_comm=wc)))
    for wd in (0.01, 1.0):
        out.append((f"w_desc={wd:g}", with_energy(d, w_desc=wd)))
    for wl in (0.0, 1e-2):
        out.append((f"w_lap={wl:g}", with_energy(d, w_lap=wl)))
    for s in (1000, 0):
        out.append((f"zoomout_samples={s}", replace(d, zoomout_samples=s)))
    for st in (2, 5):
        out.append((f"zoomout_step={st}", replace(d, zoomout_step=st)))
    for nd in (50, 200):
        out.append((f"n_descriptors={nd}", replace(d, n_descriptors=nd)))
    out.append(("no ZoomOut", replace(d, zoomout=False)))
    return out


def run_sweep(args, dataset, pairs, evaluate: Evaluator) -> dict:
    configs = sweep_configs()
    if args.sweep_only:
        known = dict(configs)
        configs = []
        for name in args.sweep_only.split(";"):
            if name in known:
                configs.append((name, known[name]))
            else:  # "k=100,zoomout_samples=1000": overrides of the defaults
                over = {}
                for item in name.split(","):
                    key, value = item.split("=")
                    field_type = type(getattr(MatchConfig(), key))
                    over[key] = field_type(float(value)) if field_type in (int, float) else field_type(value)
                configs.append((name, replace(MatchConfig(), **over)))
    names = sorted({n for p in pairs for n in p})
    k_basis = max(max(c.k, c.k_final) for _, c in configs)
    bases = precompute_bases(dataset, names, k_basis, Path(args.cache))
    rows = {name: Row(name) for name, _ in configs}
    t_start = time.perf_counter()
    for i, (nx, ny) in enumerate(pairs):
        pair = dataset.pair(nx, ny)
        for name, cfg in configs:
            res = match(pair.mesh_x, pair.mesh_y, config=cfg, descriptor="wks", basis_x=bases[nx],
                        basis_y=bases[ny])
            tm = res.timings
            rows[name].add(evaluate(pair, res.p2p_yx), tm["total"] - tm["basis"],
                           init_x100=evaluate(pair, res.p2p_yx_init).strict_x100)
        el = time.perf_counter() - t_start
        print(f"[{i + 1}/{len(pairs)}] {nx}→{ny} elapsed {el:.0f} s", flush=True)
    print(f"\n## MatchConfig sweep: {len(pairs)} pairs, one setting changed at a time from "
          f"{asdict(MatchConfig())}\n")
    print("Times: descriptors + solve + ZoomOut (bases precomputed; a cold k=150 basis pair adds "
          "the 'basis' time of the end-to-end table).\n")
    out = summary_table(list(rows.values()), ("init_x100",))
    outdir = Path(args.out)
    outdir.mkdir(parents=True, exist_ok=True)
    (outdir / "commutativity_sweep.json").write_text(json.dumps(
        {"sweep": out, "pairs": pairs, "per_pair": {n: r.per_pair().tolist() for n, r in rows.items()}},
        indent=1, default=str))
    print(f"\nwrote {outdir / 'commutativity_sweep.json'}")
    return {"sweep": out}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", default=DATA, help=f"TOSCA_r folder (default {DATA})")
    ap.add_argument("--pairs", type=int, default=64, help="evenly spaced test pairs (default 64)")
    ap.add_argument("--all", action="store_true", help="all listed test pairs")
    ap.add_argument("--k", type=int, default=100, help="basis size of the solve (default 100, the paper's)")
    ap.add_argument("--k-final", type=int, default=150, help="ZoomOut's final size (default 150)")
    ap.add_argument("--descs", default="1,2,10,100", help="descriptor counts P (default 1,2,10,100)")
    ap.add_argument("--zoomout-descs", default="all",
                    help="P values that also get a ZoomOut row: 'all', 'none' or a list (default all)")
    ap.add_argument("--no-e2e", action="store_true", help="skip the cold end-to-end rows (ours, pyFM)")
    ap.add_argument("--e2e-only", action="store_true", help="only the cold end-to-end rows")
    ap.add_argument("--e2e-pairs", type=int, default=0,
                    help="end-to-end rows on this many evenly spaced pairs of the subset (0 = all)")
    ap.add_argument("--no-pyfm", action="store_true", help="skip the pyFM comparison")
    ap.add_argument("--cache", default=os.environ.get("TORCH_FMAPS_CACHE", "/tmp/fm_cache"),
                    help="cache folder for bases and geodesics (default $TORCH_FMAPS_CACHE or /tmp/fm_cache)")
    ap.add_argument("--out", default="out", help="output folder for the PNG and JSON (default out/)")
    ap.add_argument("--sweep", action="store_true", help="run the MatchConfig sweep instead")
    ap.add_argument("--sweep-pairs", type=int, default=16, help="pairs of the sweep (default 16)")
    ap.add_argument("--sweep-only", default="", help="';'-separated sweep setting names to run, or combinations of "
                    "overrides such as 'k=100,zoomout_samples=1000'")
    args = ap.parse_args(argv)

    if not Path(args.data, "off").is_dir():
        print(f"{args.data}: dataset not found (needs off/, corres/, test_pairs.txt); skipping the "
              "commutativity benchmark.")
        return 0
    dataset = ShapeDataset(args.data)
    all_pairs = dataset.pairs
    pairs = list(all_pairs) if args.all else select_pairs(all_pairs, args.pairs)
    evaluate = Evaluator(Path(args.cache))
    print(f"torch {torch.__version__}, threads {torch.get_num_threads()}, "
          f"load average {os.getloadavg()[0]:.2f} {os.getloadavg()[1]:.2f}", flush=True)
    if args.sweep:
        # every 4th pair of the 64-pair subset (its geodesics are already cached), all classes
        sub = select_pairs(select_pairs(all_pairs, 64), args.sweep_pairs)
        run_sweep(args, dataset, sub, evaluate)
    else:
        run_paper(args, dataset, pairs, evaluate)
    print(f"load average at the end {os.getloadavg()[0]:.2f} {os.getloadavg()[1]:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
