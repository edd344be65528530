"""How well ground-truth-free scores pick the better of two candidate maps (learned, WKS).

    python benchmarks/safeguard.py /tmp/sg/tosca.pt /tmp/sg/synth_h.pt
    python benchmarks/safeguard.py /tmp/sg/tosca.pt --margins 0,0.01,0.02,0.05

Reads the records of ``benchmarks/safeguard_collect.py`` (both candidates' maps and errors per
pair), scores every map with several criteria and prints, per criterion and per class, how often
it picks the candidate with the lower error, the mean error of the picked maps against each
candidate alone and against the oracle (the better one of each pair), and the scoring time.
With ``--margins`` it scores with ``match``'s own criterion only and prints, per class and margin,
the mean error of the maps that :func:`torch_fmaps.safeguard.pick_best` keeps (the model's unless
WKS's scores higher by more than the margin, with a higher orientation) and how often it keeps WKS's.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections import defaultdict
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import print_table  # noqa: E402

TOSCA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "TOSCA_r"


def _distortion(mesh_x, mesh_y, p2ps, n_sources=50, n_targets=200):
    """Mean relative geodesic distortion of each map on FPS-sampled pairs of y (heat method)."""
    import potpourri3d as pp3d

    from torch_fmaps.pointwise import farthest_point_sampling

    targets = farthest_point_sampling(mesh_y.verts, n_targets).numpy()
    sources = targets[:n_sources]
    solver_y = pp3d.MeshHeatMethodDistanceSolver(mesh_y.verts.numpy(), mesh_y.faces.numpy())
    solver_x = pp3d.MeshHeatMethodDistanceSolver(mesh_x.verts.numpy(), mesh_x.faces.numpy())
    d_y = np.stack([solver_y.compute_distance(int(s))[targets] for s in sources])
    out = []
    for p2p in p2ps:
        p = p2p.numpy()
        d_x = np.stack([solver_x.compute_distance(int(p[s]))[p[targets]] for s in sources])
        d_x = d_x * (mesh_y.area / mesh_x.area) ** 0.5
        out.append(float(np.abs(d_x - d_y).mean() / d_y.mean()))
    return out


def _wks_terms(mesh_x, mesh_y, basis_x, basis_y, p2ps, k=50, n_channels=32):
    """Per map: WKS orientation-operator residual (0 keeps orientation, 2 mirror) and WKS
    preservation residual, both of the functional map of the point map at size k."""
    from torch_fmaps.descriptors import wks
    from torch_fmaps.fmap.operators import orientation_operators
    from torch_fmaps.pointwise import p2p_to_fmap

    bx, by = basis_x.truncate(k), basis_y.truncate(k)
    fx, fy = wks(basis_x, n_channels), wks(basis_y, n_channels)
    O_x = orientation_operators(fx, bx, mesh_x.faces)
    O_y = orientation_operators(fy, by, mesh_y.faces)
    A_x, A_y = bx.project(fx), by.project(fy)
    out = []
    for p2p in p2ps:
        C = p2p_to_fmap(p2p.long(), bx, by)
        CO, OC = C @ O_x, O_y @ C
        resid = float((CO - OC).square().sum() / (CO.square().sum() + OC.square().sum()))
        desc = float((C @ A_x - A_y).square().sum() / A_y.square().sum())
        out.append((resid, desc))
    return out


def _spectral_terms(basis_x, basis_y, p2ps, k):
    """Per map: the Laplacian commutativity ``‖C Λ_x − Λ_y C‖² / ‖Λ C‖²`` and orthogonality
    ``‖CᵀC − I‖² / k`` of its functional map at size k (both 0 for an isometry)."""
    from torch_fmaps.pointwise import p2p_to_fmap

    bx, by = basis_x.truncate(k), basis_y.truncate(k)
    out = []
    for p2p in p2ps:
        C = p2p_to_fmap(p2p.long(), bx, by)
        lam_x, lam_y = bx.evals / bx.evals[-1], by.evals / by.evals[-1]
        lap = float((C * lam_x - lam_y[:, None] * C).square().sum() / (lam_y[:, None] * C).square().sum())
        ortho = float((C.T @ C - torch.eye(k, dtype=C.dtype)).square().sum() / k)
        out.append((lap, ortho))
    return out


def _mirror_candidate(rec, mesh_x, data: str, cache: str):
    """The learned map followed by x's left-right symmetry (TOSCA_r ``.sym.vts``), and its
    per-point strict errors: an exact mirror image of a good map, the failure to catch."""
    from torch_fmaps.data import ShapeDataset
    from torch_fmaps.metrics import default_geodesic_cache, evaluate_map

    name_x, name_y = rec["label"].split("-")
    pair = ShapeDataset(data).pair(name_x, name_y)
    if pair.sym_gt_x is None:
        return None
    import potpourri3d as pp3d

    sigma = torch.arange(mesh_x.n_verts)
    sigma[pair.gt_x] = pair.sym_gt_x  # x's self-symmetry on its ground-truth vertices
    learned = rec["candidates"]["learned"]["p2p_yx"].long()
    full = sigma[learned]
    # limbs swapped: the mirror only where the image lies far from the body's centre (the limbs,
    # head and tail; the head and tail sit on the symmetry plane, so for them it changes little)
    centre = int((mesh_x.verts - mesh_x.verts.mean(0)).norm(dim=1).argmin())
    d = torch.from_numpy(pp3d.MeshHeatMethodDistanceSolver(mesh_x.verts.numpy(), mesh_x.faces.numpy())
                         .compute_distance(centre))
    far = d[learned] > d.quantile(0.6)
    limbs = torch.where(far, full, learned)
    geodesics = default_geodesic_cache(cache)
    return [(p2p, evaluate_map(p2p, mesh_x, rec["gt_x"], rec["gt_y"], geodesics=geodesics).strict)
            for p2p in (full, limbs)]


def _records(path: str, cache: str, skip: int = 0):
    """Each record of ``path`` (after the first ``skip``) with its pair rebuilt: ``(rec, (mesh_x,
    mesh_y, basis_x, basis_y, names, p2ps, errors))``, bases of 150 from ``cache``, the candidates'
    final point maps and their strict errors ×100."""
    from tqdm.auto import tqdm

    from torch_fmaps.mesh import TriangleMesh
    from torch_fmaps.spectral import SpectralBasis

    for rec in tqdm(torch.load(path, weights_only=False)[skip:], desc=Path(path).stem, unit="pair"):
        mx = TriangleMesh(rec["verts_x"], rec["faces_x"])
        my = TriangleMesh(rec["verts_y"], rec["faces_y"])
        names = list(rec["candidates"])
        yield rec, (mx, my, SpectralBasis.from_mesh(mx, 150, cache_dir=cache),
                    SpectralBasis.from_mesh(my, 150, cache_dir=cache), names,
                    [rec["candidates"][n]["p2p_yx"].long() for n in names],
                    [100 * float(rec["candidates"][n]["strict"].mean()) for n in names])


def score_records(path: str, data: str | None, cache: str, k_smooths=(10, 20, 30, 60, 100),
                  skip: int = 0) -> list[dict]:
    """Every criterion of every candidate map in the records of ``path`` (``data``: TOSCA_r, for
    the mirrored candidates; ``cache``: the collector's cache of bases and geodesics)."""
    from torch_fmaps.safeguard import MapScorer

    rows = []
    for rec, (mx, my, bx, by, names, p2ps, errors) in _records(path, cache, skip):
        mirror = None if data is None or rec["kind"] not in MIRRORED else _mirror_candidate(rec, mx, data, cache)
        for name, (p2p, err) in zip(("learned_mirror", "learned_limbswap"), mirror or []):
            names.append(name)
            p2ps.append(p2p)
            errors.append(100 * float(err.mean()))
        row = {"label": rec["label"], "kind": rec["kind"], "names": names, "error": errors,
               "crit": defaultdict(list), "seconds": defaultdict(float)}
        for ks in k_smooths:
            t0 = time.perf_counter()
            scorer = MapScorer(mx, my, bx, by, k_smooth=ks)
            s = [scorer.score(p) for p in p2ps]
            row["seconds"][f"orient{ks}"] = time.perf_counter() - t0
            row["crit"][f"orient{ks}"] = [x.orientation for x in s]
            row["crit"]["orient_raw"] = [x.orientation_raw for x in s]
            row["crit"]["coverage"] = [x.coverage for x in s]
        t0 = time.perf_counter()
        scorer = MapScorer(mx, my, bx, by)  # the defaults, on the maps before ZoomOut
        inits = [rec["candidates"][n]["p2p_yx_init"].long() for n in rec["candidates"]]
        row["crit"]["score_before_zoomout"] = [scorer.score(p).score for p in inits]
        row["crit"]["score_before_zoomout"] += [float("-inf")] * (len(names) - len(inits))
        row["crit"]["score"] = [scorer.score(p).score for p in p2ps]
        row["seconds"]["score"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        terms = _wks_terms(mx, my, bx, by, p2ps)
        row["seconds"]["wks_orient"] = time.perf_counter() - t0
        row["crit"]["wks_orient"] = [-t[0] for t in terms]  # higher is better throughout
        row["crit"]["wks_desc"] = [-t[1] for t in terms]
        t0 = time.perf_counter()
        for k in (30, 60):
            lap, ortho = zip(*_spectral_terms(bx, by, p2ps, k))
            row["crit"][f"lapcomm{k}"] = [-v for v in lap]
            row["crit"][f"ortho{k}"] = [-v for v in ortho]
        row["seconds"]["spectral"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        row["crit"]["distortion"] = [-d for d in _distortion(mx, my, p2ps)]
        row["seconds"]["distortion"] = time.perf_counter() - t0
        rows.append(row)
    return rows


#: TOSCA_r classes whose left-right symmetry the mirror candidate uses (all have .sym.vts).
MIRRORED = ("cat", "centaur", "david", "dog", "horse", "michael", "victoria", "wolf")


def _criterion(row, crit: str) -> list[float]:
    """A measured criterion, or one derived from them (``a+w*b``: a plus w times b)."""
    if "+" in crit:
        a, rest = crit.split("+")
        w, b = rest.split("*")
        return [x + float(w) * y for x, y in zip(row["crit"][a], row["crit"][b])]
    return row["crit"][crit]


DERIVED = ("orient30+2*lapcomm30", "orient30+1*lapcomm30", "orient60+2*lapcomm30", "orient30+0.5*distortion", "orient30+1*coverage")


def report(rows: list[dict], title: str, subset: tuple[str, ...], only: list[str] | None = None) -> None:
    """Per criterion and class: how often the best-scoring of ``subset`` is the better map."""
    rows = [r for r in rows if all(n in r["names"] for n in subset)]
    if not rows:
        return
    crits = [c for c in list(rows[0]["crit"]) + list(DERIVED) if only is None or c in only]
    classes = sorted({r["kind"] for r in rows})
    print(f"\n{title}: {len(rows)} pairs; candidates {', '.join(subset)} (errors: mean strict x100)")
    table = []
    for crit in crits:
        for cls in classes + ["all"]:
            sel = [r for r in rows if cls in ("all", r["kind"])]
            cols = [[r["names"].index(n) for n in subset] for r in sel]
            err = np.array([[r["error"][i] for i in c] for r, c in zip(sel, cols)])  # (pairs, cands)
            vals = np.array([[_criterion(r, crit)[i] for i in c] for r, c in zip(sel, cols)])
            picked, best = vals.argmax(1), err.argmin(1)
            spread = err.max(1) - err.min(1)
            decisive = spread > 1.0  # pairs where the choice matters
            pe = err[np.arange(len(sel)), picked]
            table.append([crit, cls, len(sel), f"{(picked == best).sum()}/{len(sel)}",
                          f"{(picked == best)[decisive].sum()}/{decisive.sum()}",
                          pe.mean(), *err.mean(0), err.min(1).mean(), np.max(pe - err.min(1))])
    print_table(["criterion", "class", "pairs", "picks better", "of decisive (>1)", "picked",
                 *subset, "oracle", "worst regret"], table)
    secs = defaultdict(list)
    for r in rows:
        for k, v in r["seconds"].items():
            secs[k].append(v)
    print("scoring seconds per pair (all candidates): " +
          ", ".join(f"{k} {np.mean(v):.3f}" for k, v in secs.items()))


def default_scores(path: str, cache: str) -> list[dict]:
    """Rows of ``path`` scored with ``match``'s criterion only (:class:`MapScorer` defaults, on the
    final maps): ``label``, ``kind``, ``names``, ``error`` and ``scores`` (:class:`MapScores`) per
    candidate."""
    from torch_fmaps.safeguard import MapScorer

    rows = []
    for rec, (mx, my, bx, by, names, p2ps, errors) in _records(path, cache):
        scorer = MapScorer(mx, my, bx, by)  # one per pair: its work is shared by the candidates
        rows.append({"label": rec["label"], "kind": rec["kind"], "names": names, "error": errors,
                     "scores": [scorer.score(p) for p in p2ps]})
    return rows


def margin_report(rows: list[dict], title: str, margins: list[float]) -> None:
    """Per class and margin: mean error of the maps ``pick_best`` keeps, and WKS's picks."""
    from torch_fmaps.safeguard import pick_best

    rows = [r for r in rows if r["names"][:2] == ["learned", "wks"]]
    classes = sorted({r["kind"] for r in rows})
    print(f"\n{title}: {len(rows)} pairs; mean strict error x100 of the kept maps "
          "(WKS kept: pairs); largest score lead of WKS among its picks at margin 0")
    table = []
    for cls in classes + ["all"]:
        sel = [r for r in rows if cls in ("all", r["kind"])]
        err = np.array([r["error"][:2] for r in sel])
        lead = np.array([r["scores"][1].score - r["scores"][0].score for r in sel])
        line = [cls, len(sel), err[:, 1].mean(), err[:, 0].mean()]
        for m in margins:
            picked = np.array([pick_best(r["scores"][:2], margin=m) for r in sel])
            line += [f"{err[np.arange(len(sel)), picked].mean():.3f} ({int(picked.sum())})"]
        line += [f"{lead[lead > 0].max():.4f}" if (lead > 0).any() else "-"]
        table.append(line)
    print_table(["class", "pairs", "WKS", "model", *(f"margin {m:g}" for m in margins), "WKS lead"], table)


def grid(all_rows: dict[str, list[dict]]) -> None:
    """``orientation(k_smooth) + w * laplacian(k)`` (laplacian stored negated) over a small grid,
    learned against WKS on every file: decisive picks right and the picked mean error."""
    crits = [f"orient{ks}+{w}*lapcomm{kl}" for ks in (30, 60) for kl in (30, 60) for w in (0.5, 1, 2, 4)]
    crits += ["orient30", "orient60", "lapcomm30", "lapcomm60"]
    header, table = ["criterion"], []
    for path in all_rows:
        header += [f"{Path(path).stem} decisive", "picked"]
    for crit in crits:
        line = [crit]
        for rows in all_rows.values():
            rows = [r for r in rows if r["names"][:2] == ["learned", "wks"]]
            err = np.array([r["error"][:2] for r in rows])
            picked = np.array([_criterion(r, crit)[:2] for r in rows]).argmax(1)
            decisive = err.max(1) - err.min(1) > 1.0
            ok = (picked == err.argmin(1))[decisive].sum()
            line += [f"{ok}/{decisive.sum()}", err[np.arange(len(rows)), picked].mean()]
        table.append(line)
    print_table(header, table)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("records", nargs="+", help="files written by safeguard_collect.py (or --scored ones)")
    parser.add_argument("--scored", action="store_true",
                        help="the files hold scored rows (from --save); rows of several files of one "
                             "kind are joined with '+': a.pt+b.pt")
    parser.add_argument("--save", default=None, help="save the scored rows (torch.save) here")
    parser.add_argument("--data", default=str(TOSCA), help="TOSCA_r, for the mirror candidate")
    parser.add_argument("--only", default=None, help="report only these criteria (comma-separated)")
    parser.add_argument("--cache", default="/tmp/sg_cache", help="the collector's cache directory")
    parser.add_argument("--grid", action="store_true", help="only the grid of orientation + Laplacian weights")
    parser.add_argument("--skip", type=int, default=0, help="score only the records after the first SKIP")
    parser.add_argument("--margins", default=None,
                        help="comma-separated safeguard margins: only match's criterion, model against WKS")
    args = parser.parse_args()
    if args.margins is not None:
        margins = [float(m) for m in args.margins.split(",")]
        for path in args.records:
            rows = sum((default_scores(p, args.cache) for p in path.split("+")), [])
            margin_report(rows, path, margins)
        return
    if args.save and len(args.records) > 1:
        parser.error("--save takes one records file at a time")
    all_rows = {}
    for path in args.records:
        rows = (sum((torch.load(p, weights_only=False) for p in path.split("+")), []) if args.scored
                else score_records(path, args.data, args.cache, skip=args.skip))
        all_rows[path] = rows
    if args.save:
        torch.save(rows, args.save)
    if args.grid:
        grid(all_rows)
        return
    for path, rows in all_rows.items():
        for subset in (("learned", "wks"), ("learned", "learned_mirror"), ("wks", "learned_mirror"),
                       ("wks", "learned_limbswap"), ("learned", "wks", "learned_mirror")):
            report(rows, path, subset, None if args.only is None else args.only.split(","))


if __name__ == "__main__":
    main()
