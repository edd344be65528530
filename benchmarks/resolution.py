"""Matching across resolutions: TOSCA_fullres (4.3k–52.6k vertices) against TOSCA_r (5k remeshings).

For every class of ``TOSCA_fullres`` and every pair of its shapes, six runs of the same pipeline:

- ``r-r``: both shapes from TOSCA_r (the baseline of this run);
- ``full-full``: both at full resolution;
- ``full-r`` / ``r-full``: full resolution against TOSCA_r, in both directions;
- ``own-r`` / ``r-own``: one side remeshed here, on its own, to its TOSCA_r vertex count, against
  the other from TOSCA_r (the controls of ``r-r``, below).

Ground truth (data README): row ``i`` of ``TOSCA_r/corres/<shape>.vts`` is the same point on every
shape of a class; on a full-resolution shape it is the full-resolution vertex nearest to that
TOSCA_r vertex (TOSCA_r is a remeshing in the same coordinates), and full-resolution shapes of a
class share their vertices (identity ground truth), so ``full-full`` uses the same rows on both.
Every run uses the same ``--gt-points`` rows (evenly spaced among the 5000), so the groups compare
row for row. Errors: strict mean geodesic error ×100 on x (heat method, DESIGN.md §5), the
geodesic rows cached on disk under ``--cache``. ``full-r`` is measured on full-resolution x, so the
tables also give each ``r-r`` map measured that way (x moved to its nearest full-resolution vertex):
the share of the ``full-r`` ratio that is the change of evaluation, not of matching. A second
table measures every group against the full-resolution identity instead (:func:`_identity_error`:
the point of x a vertex of y stands for is the same index as its nearest full-resolution vertex of
y), on full-resolution x, free of the TOSCA_r ground truth's own quantisation.

Why ``own-r``: TOSCA_r's remeshings of one class are not independent. Of the vertices of TOSCA_r
horse0, 63 % have the same nearest full-resolution vertex as a vertex of horse5 (a random 5k of
the 19k would share 26 %; michael 48 % against 10 %), so an ``r-r`` map can land on exactly the
right vertex (horse0 -> horse6: over half of them), which no other mesh of the shape offers.
``own-r`` keeps ``r-r``'s resolution and drops that: x is a remeshing of the (hole-filled)
full-resolution shape by the library's mesh route (``synthetic.mesh_remesh.remesh_mesh``, fixed
seed), a mesh nobody tuned for, as users' meshes come. It is measured on full-resolution x (each
matched vertex moved to its nearest full-resolution vertex, as ``r-r on full x``), and
``full-r / own-r`` compares two sides that differ in resolution only; ``r-own`` does the same for
y (its rows: the own vertices nearest to the TOSCA_r ones), against ``r-full``.

Each match runs in a fresh process without a spectral cache (cold), so peak RSS is that of one
match; the stage times are ``MatchResult.timings`` (wall clock), beside the process CPU time of
the match (on a shared machine the wall clock also counts other people's work).

    python benchmarks/resolution.py --classes cat,dog --max-pairs 1 --descriptor wks
    python benchmarks/resolution.py                      # all classes, both descriptors
    python benchmarks/resolution.py --descriptor auto --model runs/x/model_best.pt   # a candidate model
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections import defaultdict
from itertools import combinations
from pathlib import Path
from typing import Any

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import print_table, run_worker  # noqa: E402

DATA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data"
BASE_GROUPS = ("r-r", "full-full", "full-r", "r-full")
GROUPS = BASE_GROUPS + ("own-r", "r-own")
#: seed of the ``own-r`` remeshing (the next ones are tried if decimation fails)
OWN_REMESH_SEED = 0
STAGES = ("prepare", "simplify", "basis", "descriptors", "solve", "refine", "guard", "lift", "total")


def _mesh_path(data: Path, name: str, res: str) -> Path:
    return data / ("TOSCA_fullres" if res == "full" else "TOSCA_r") / "off" / f"{name}.off"


class NoRemeshError(RuntimeError):
    """:func:`own_remesh` found no closed genus-0 remeshing of a shape."""


def own_remesh(full_path: Path, n_verts: int, out: Path) -> Path:
    """``out``: the shape of ``full_path`` remeshed on its own to ``n_verts`` vertices (made once).

    The full-resolution mesh is prepared as ``match`` prepares it (openings filled), then remeshed
    by :func:`torch_fmaps.synthetic.mesh_remesh.remesh_mesh` with seed :data:`OWN_REMESH_SEED`
    (the next seeds when its decimation fails); the new vertices lie on the prepared surface.
    Raises :class:`NoRemeshError` when none works (TOSCA_fullres cat1 and cat2: quadric decimation
    pinches a thin part of the head into an edge of four faces, for every seed and vertex count tried).
    """
    if out.exists():
        return out
    import warnings

    from torch_fmaps.mesh import TriangleMesh
    from torch_fmaps.prepare import prepare_mesh
    from torch_fmaps.synthetic.mesh_remesh import remesh_mesh
    from torch_fmaps.synthetic.remesh import NotASphereError

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the repair warnings of the full-resolution mesh
        prepared = prepare_mesh(TriangleMesh.load(full_path)).mesh
    verts, faces = prepared.verts.numpy().astype(np.float64), prepared.faces.numpy()
    for seed in range(OWN_REMESH_SEED, OWN_REMESH_SEED + 5):
        try:
            new_faces, face, bary = remesh_mesh(verts, faces, n_verts, np.random.default_rng(seed))
            break
        except NotASphereError:
            continue
    else:
        raise NoRemeshError(f"{full_path.name}: no remeshing in 5 seeds (decimation left non-manifold edges)")
    new_verts = np.einsum("qc,qcd->qd", bary, verts[faces[face]])
    TriangleMesh(torch.from_numpy(new_verts), torch.from_numpy(new_faces), name=f"{full_path.stem} (own)").save(out)
    return out


def _worker(argv: list[str]) -> None:
    """``--worker x_path y_path descriptor max_verts out.npy [model.pt]``: match, save the map, print JSON."""
    from dataclasses import replace

    from torch_fmaps.mesh import TriangleMesh
    from torch_fmaps.nn.model import DescriptorModel, load_default_model
    from torch_fmaps.pipeline import MatchConfig, auto_candidates, match
    from _common import peak_rss_mb

    x_path, y_path, descriptor, max_verts, out = argv[:5]
    model_path = argv[5] if len(argv) > 5 else ""
    # the models are read before the clock starts; auto is match's default (the shipped model and
    # its reserve) or --model beside WKS
    given = DescriptorModel.load(model_path) if model_path else None
    if descriptor == "auto":
        spec = auto_candidates(given, MatchConfig())
    else:
        spec = None if descriptor == "wks" else given or load_default_model()
    mesh_x, mesh_y = TriangleMesh.load(x_path), TriangleMesh.load(y_path)
    cpu = time.process_time()
    result = match(mesh_x, mesh_y, config=replace(MatchConfig(), max_verts=int(max_verts)), descriptor=spec)
    cpu = time.process_time() - cpu
    np.save(out, result.p2p_yx.numpy())
    print(json.dumps({"timings": result.timings, "cpu_s": cpu, "peak_rss_mb": peak_rss_mb(),
                      "picked": result.picked, "zoomout_kept": result.zoomout_kept}))


class GroundTruth:
    """The ``rows`` of the TOSCA_r ground truth, as vertex indices of either resolution; the meshes
    (read once each) and the move of TOSCA_r vertices to their nearest full-resolution vertex."""

    def __init__(self, data: Path, n_points: int, own_dir: Path | None = None) -> None:
        self.data = data
        self.own_dir = own_dir
        self.rows = np.unique(np.linspace(0, 4999, n_points).round().astype(np.int64))
        self._cache: dict[tuple[str, str], torch.Tensor] = {}
        self._meshes: dict[tuple[str, str], Any] = {}
        self._trees: dict[tuple[str, str], Any] = {}
        self._no_remesh: dict[str, NoRemeshError] = {}

    def path(self, name: str, res: str) -> Path:
        """The mesh file of shape ``name`` at ``res``: ``"r"``, ``"full"`` or ``"own"`` (made on first use)."""
        if res != "own":
            return _mesh_path(self.data, name, res)
        if name in self._no_remesh:  # tried once: every run of this shape would redo the same 5 seeds
            raise self._no_remesh[name]
        n_verts = self.mesh(name, "r").n_verts
        try:
            return own_remesh(_mesh_path(self.data, name, "full"), n_verts, self.own_dir / f"{name}-{n_verts}.off")
        except NoRemeshError as exc:
            self._no_remesh[name] = exc
            raise

    def mesh(self, name: str, res: str):
        """The ``TriangleMesh`` of shape ``name`` at resolution ``res`` (``"r"``, ``"full"``, ``"own"``)."""
        if (name, res) not in self._meshes:
            from torch_fmaps.mesh import TriangleMesh

            self._meshes[name, res] = TriangleMesh.load(self.path(name, res))
        return self._meshes[name, res]

    def nearest(self, name: str, res: str, points: np.ndarray) -> torch.Tensor:
        """The vertex of ``name`` at ``res`` nearest to each of ``points`` ``(q, 3)``."""
        if (name, res) not in self._trees:
            from scipy.spatial import cKDTree

            self._trees[name, res] = cKDTree(self.mesh(name, res).verts.numpy())
        return torch.from_numpy(self._trees[name, res].query(points)[1].astype(np.int64))

    def to_full(self, name: str, vertices: torch.Tensor, res: str = "r") -> torch.Tensor:
        """The full-resolution vertex nearest to each vertex ``vertices`` of ``name`` at ``res``."""
        return self.nearest(name, "full", self.mesh(name, res).verts[vertices].numpy())

    def __call__(self, name: str, res: str) -> torch.Tensor:
        key = (name, res)
        if key not in self._cache:
            from torch_fmaps.data import read_vts

            low = self.mesh(name, "r")
            gt = read_vts(self.data / "TOSCA_r" / "corres" / f"{name}.vts", low.n_verts)[self.rows]
            # at another resolution: the vertex nearest to the TOSCA_r one
            self._cache[key] = gt if res == "r" else self.nearest(name, res, low.verts[gt].numpy())
        return self._cache[key]


def _runs(classes: dict[str, list[str]], max_pairs: int) -> list[tuple[str, str, str, str]]:
    """``(class, x, y, group)`` for the first ``max_pairs`` pairs of each class (0 = all)."""
    runs = []
    for cls, shapes in classes.items():
        pairs = list(combinations(shapes, 2))
        for x, y in pairs[: max_pairs or None]:
            runs += [(cls, x, y, g) for g in GROUPS]
    return runs


def main() -> None:
    if len(sys.argv) > 1 and sys.argv[1] == "--worker":
        _worker(sys.argv[2:])
        return
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--data", default=str(DATA), help="folder holding TOSCA_r and TOSCA_fullres")
    p.add_argument("--classes", default="", help="comma-separated classes (default: all of TOSCA_fullres)")
    p.add_argument("--max-pairs", type=int, default=1, help="pairs per class (default 1; 0 = all 3)")
    p.add_argument("--descriptor", default="learned,wks",
                   help="comma-separated descriptors of match(): learned, wks, auto (default learned,wks)")
    p.add_argument("--model", default="", help="checkpoint for learned and auto (default: the shipped model)")
    p.add_argument("--groups", default=",".join(GROUPS), help=f"comma-separated groups (default {','.join(GROUPS)})")
    p.add_argument("--max-verts", type=int, default=None, help="MatchConfig.max_verts (default: the library's)")
    p.add_argument("--gt-points", type=int, default=1000, help="ground-truth rows evaluated per pair (default 1000)")
    p.add_argument("--cache", default=os.path.join(os.environ.get("TMPDIR", "/tmp"), "torch_fmaps_resolution"),
                   help="geodesic cache directory (default $TMPDIR/torch_fmaps_resolution)")
    p.add_argument("--json", default=None, help="also write the per-run records to this JSON file (after each run)")
    p.add_argument("--report", default=None, metavar="JSON", help="only print the tables of a saved --json file")
    p.add_argument("--png", default=None, help="also write a bar chart of the errors per class and group")
    args = p.parse_args()
    if args.report:
        records = json.loads(Path(args.report).read_text())
        descs = list(dict.fromkeys(r["descriptor"] for r in records))
        _report(records, descs, list(dict.fromkeys(r["class"] for r in records)), records[0].get("max_verts", -1),
                records[0].get("gt_rows", -1))
        return

    from tqdm.auto import tqdm

    from torch_fmaps.data import shape_class
    from torch_fmaps.metrics import GeodesicCache
    from torch_fmaps.pipeline import MatchConfig

    data = Path(args.data)
    if not (data / "TOSCA_fullres").is_dir() or not (data / "TOSCA_r").is_dir():
        sys.exit(f"{data} must hold TOSCA_fullres/ and TOSCA_r/ (pass --data)")
    classes: dict[str, list[str]] = defaultdict(list)
    for f in sorted((data / "TOSCA_fullres" / "off").glob("*.off")):
        classes[shape_class(f.stem)].append(f.stem)
    if args.classes:
        wanted = args.classes.split(",")
        unknown = sorted(set(wanted) - set(classes))
        if unknown:
            sys.exit(f"unknown classes {unknown}; TOSCA_fullres has {sorted(classes)}")
        classes = {c: classes[c] for c in wanted}
    max_verts = MatchConfig().max_verts if args.max_verts is None else args.max_verts
    descriptors = args.descriptor.split(",")
    groups = args.groups.split(",")
    if set(descriptors) - {"learned", "wks", "auto"} or set(groups) - set(GROUPS):
        sys.exit(f"--descriptor takes learned, wks, auto; --groups takes {', '.join(GROUPS)}")
    gt = GroundTruth(data, args.gt_points, own_dir=Path(args.cache) / "own_remesh")
    geodesics = GeodesicCache(Path(args.cache) / "geodesics", max_shapes_in_memory=2)
    Path(args.cache).mkdir(parents=True, exist_ok=True)
    map_path = str(Path(args.cache) / f"map-{os.getpid()}.npy")
    records = []
    runs = [(d, *r) for d in descriptors for r in _runs(classes, args.max_pairs) if r[3] in groups]
    for desc, cls, x, y, group in tqdm(runs, desc="matches", unit="match"):
        res_x, res_y = group.split("-")
        try:
            paths = [str(gt.path(x, res_x)), str(gt.path(y, res_y))]
        except NoRemeshError as exc:  # the control is left out for this shape, and said so
            out = {"error": str(exc)}
        else:
            out = run_worker(__file__, paths + [desc, str(max_verts), map_path] + ([args.model] if args.model else []))
        rec = {"descriptor": desc, "class": cls, "x": x, "y": y, "group": group, "max_verts": max_verts,
               "gt_rows": len(gt.rows), **out}
        if "error" not in out:
            mesh_x = gt.mesh(x, res_x)
            p2p = torch.from_numpy(np.load(map_path))
            t0 = time.perf_counter()
            if res_x == "own":  # no TOSCA_r rows on x: measured on full-resolution x (as r-r on full x)
                error = _mean_error_on_full_x(x, gt, gt(x, "full"), gt.to_full(x, p2p[gt(y, res_y)], "own"),
                                              geodesics)
            else:
                gt_x = gt(x, res_x)
                gt_y = gt_x if group == "full-full" else gt(y, res_y)  # identity within a class at full resolution
                error = (geodesics.distances(mesh_x, gt_x, p2p[gt_y]) / mesh_x.area ** 0.5).mean()
            rec.update(error_x100=100.0 * float(error), eval_s=time.perf_counter() - t0,
                       n_x=mesh_x.n_verts, n_y=int(p2p.numel()))
            if group == "r-r":  # the same map measured as full-r is: x moved to full resolution
                rec["error_at_full_x100"] = 100.0 * float(_error_at_full_x(x, gt, p2p[gt(y, res_y)], geodesics))
            rec["error_identity_x100"] = 100.0 * float(_identity_error(x, res_x, y, res_y, gt, p2p, geodesics))
        else:
            tqdm.write(f"{desc} {group} {x}-{y}: {out['error']}")
        records.append(rec)
        if args.json:  # after every run, so an interrupted benchmark keeps what it measured
            from torch_fmaps._io import atomic_write

            atomic_write(args.json, lambda fh: fh.write(json.dumps(records, indent=1).encode()))
    if os.path.exists(map_path):
        os.remove(map_path)
    _report(records, descriptors, list(classes), max_verts, len(gt.rows))
    if args.png:
        _plot(records, descriptors, list(classes), args.png)


def _error_at_full_x(x: str, gt: GroundTruth, matched_r: torch.Tensor, geodesics) -> torch.Tensor:
    """Mean strict error of TOSCA_r vertices ``matched_r`` of x (one per ground-truth row) after
    moving each to its nearest full-resolution vertex, on the full-resolution x.

    This is how ``full-r`` is measured (ground truth and geodesics on full-resolution x), so an
    ``r-r`` map measured this way shows what the change of evaluation alone adds to the ratio.
    """
    return _mean_error_on_full_x(x, gt, gt(x, "full"), gt.to_full(x, matched_r), geodesics)


def _mean_error_on_full_x(x: str, gt: GroundTruth, true_full: torch.Tensor, matched_full: torch.Tensor,
                          geodesics) -> torch.Tensor:
    """Mean geodesic distance on full-resolution x between ``true_full`` and ``matched_full``
    (full-resolution vertices, one per row), over sqrt(area)."""
    full = gt.mesh(x, "full")
    return geodesics.distances(full, true_full, matched_full).mean() / full.area ** 0.5


def _identity_error(x: str, res_x: str, y: str, res_y: str, gt: GroundTruth, p2p: torch.Tensor,
                    geodesics) -> torch.Tensor:
    """Mean strict error of ``p2p`` against the full-resolution identity, on full-resolution x.

    The TOSCA_r ground truth puts row i at the TOSCA_r vertex of each shape nearest to one point,
    so two shapes' rows are apart by up to an edge of 5k quantisation on each side (0.3-0.9 x100
    on full-resolution x for the pairs here). Full-resolution shapes of a class share their
    vertices, so the point of x that a vertex of y stands for is known more precisely: its nearest
    full-resolution vertex of y, the same index on x. Every group is measured this way on the same
    surface (full-resolution x; a TOSCA_r x's match moved to its nearest full-resolution vertex),
    so only the matching differs between them.
    """
    rows_y = gt(y, res_y)  # the rows' vertices of y at its resolution
    # their nearest full-resolution vertices of y = vertices of full x
    true_x = rows_y if res_y == "full" else gt.to_full(y, rows_y, res_y)
    matched = p2p[rows_y]
    matched_full = matched if res_x == "full" else gt.to_full(x, matched, res_x)
    return _mean_error_on_full_x(x, gt, true_x, matched_full, geodesics)


def _mean(values: list[float]) -> float:
    return float(np.mean(values)) if values else float("nan")


def _ratio(value: float, base: float) -> float:
    return value / base if base == base and base > 0 else float("nan")


def _report(records: list[dict], descriptors: list[str], classes: list[str], max_verts: int, n_rows: int) -> None:
    ok = [r for r in records if "error_x100" in r]
    print(f"\nmax_verts = {max_verts}, {n_rows} ground-truth rows per pair; strict mean geodesic error x100 "
          "(ratio to r-r of the same pairs)")
    for desc in descriptors:
        print(f"\n### {desc}: error x100")
        rows = []
        for cls in classes + ["overall"]:
            sel = [r for r in ok if r["descriptor"] == desc and (cls == "overall" or r["class"] == cls)]
            base = _mean([r["error_x100"] for r in sel if r["group"] == "r-r"])
            base_full = _mean([r["error_at_full_x100"] for r in sel if "error_at_full_x100" in r])
            cells = [cls, len({(r['x'], r['y']) for r in sel}), base, base_full]
            for g in BASE_GROUPS[1:]:
                e = _mean([r["error_x100"] for r in sel if r["group"] == g])
                cells += [e, _ratio(e, base)]
                if g == "full-r":
                    cells.append(_ratio(e, base_full))
            rows.append(cells)
        print_table(["class", "pairs", "r-r", "r-r on full x", "full-full", "ratio", "full-r", "ratio",
                     "ratio to r-r on full x", "r-full", "ratio"], rows)
        guarded = [f"{r['group']} {r['x']}-{r['y']}" for r in ok if r["descriptor"] == desc and r.get("zoomout_kept") is False]
        if any("zoomout_kept" in r for r in ok):  # older --json files lack it
            print(f"the ZoomOut guard kept the map before ZoomOut on {len(guarded)} matches"
                  + (f": {', '.join(guarded)}" if guarded else ""))
        print("(r-r on full x: the r-r map with x moved to its nearest full-resolution vertex and measured on "
              "full-resolution x, as full-r is)")
        rows = []
        for cls in classes + ["overall"]:
            sel = [r for r in ok if r["descriptor"] == desc and (cls == "overall" or r["class"] == cls)
                   and "error_identity_x100" in r]
            base = _mean([r["error_identity_x100"] for r in sel if r["group"] == "r-r"])
            cells = [cls, len({(r['x'], r['y']) for r in sel}), base]
            for g in BASE_GROUPS[1:]:
                e = _mean([r["error_identity_x100"] for r in sel if r["group"] == g])
                cells += [e, _ratio(e, base)]
            rows.append(cells)
        if any("error_identity_x100" in r for r in ok if r["descriptor"] == desc):  # older --json files lack it
            print(f"\n### {desc}: error x100 against the full-resolution identity, every group on full-resolution x")
            print_table(["class", "pairs", "r-r", "full-full", "ratio", "full-r", "ratio", "r-full", "ratio"], rows)
        if any(r["group"] in ("own-r", "r-own") for r in ok if r["descriptor"] == desc):
            _report_controls([r for r in ok if r["descriptor"] == desc], desc, classes)
        print(f"\n### {desc}: seconds per match by stage (mean), peak RSS (max)")
        rows = []
        for g in GROUPS:
            sel = [r for r in ok if r["descriptor"] == desc and r["group"] == g]
            if not sel:
                continue
            sizes = f"{_mean([r['n_x'] for r in sel]) / 1e3:.1f}k-{_mean([r['n_y'] for r in sel]) / 1e3:.1f}k"
            rows.append([g, sizes] + [_mean([r["timings"].get(s, 0.0) for r in sel]) for s in STAGES]
                        + [_mean([r.get("cpu_s", float("nan")) for r in sel]), max(r["peak_rss_mb"] for r in sel)])
        print_table(["group", "mean size"] + list(STAGES) + ["CPU s", "peak RSS MB"], rows)
    largest = [r for r in ok if r["n_x"] > 50000 or r["n_y"] > 50000]
    if largest:
        print("\n### matches with a 52k side: seconds by stage, peak RSS")
        print_table(["descriptor", "pair", "group", "size"] + list(STAGES) + ["CPU s", "peak RSS MB"],
                    [[r["descriptor"], f"{r['x']}-{r['y']}", r["group"], f"{r['n_x']}-{r['n_y']}"]
                     + [r["timings"].get(s, 0.0) for s in STAGES] + [r.get("cpu_s", float("nan")), r["peak_rss_mb"]]
                     for r in largest])


def _report_controls(records: list[dict], desc: str, classes: list[str]) -> None:
    """The cross-resolution groups against the same-resolution controls (``own-r``, ``r-own``)."""
    rows = []
    for cls in classes + ["overall"]:
        sel = [r for r in records if cls == "overall" or r["class"] == cls]
        cells: list = [cls, len({(r['x'], r['y']) for r in sel})]
        for key in ("error_x100", "error_identity_x100"):
            by_pair = defaultdict(dict)
            for r in sel:
                if key in r:
                    by_pair[r["x"], r["y"]][r["group"]] = r[key]

            def paired(a: str, b: str) -> tuple[float, float]:
                """Means of groups ``a`` and ``b`` over the pairs that have both."""
                both = [v for v in by_pair.values() if a in v and b in v]
                return _mean([v[a] for v in both]), _mean([v[b] for v in both])

            full_r, own_r = paired("full-r", "own-r")
            r_full, r_own = paired("r-full", "r-own")
            cells += [_mean([v["r-r"] for v in by_pair.values() if "r-r" in v]), own_r, full_r,
                      _ratio(full_r, own_r), r_own, r_full, _ratio(r_full, r_own)]
        rows.append(cells)
    print(f"\n### {desc}: against the same-resolution controls (a side remeshed here on its own)")
    cols = ["r-r", "own-r", "full-r", "full-r / own-r", "r-own", "r-full", "r-full / r-own"]
    print_table(["class", "pairs"] + cols + [f"{c} (identity)" for c in cols], rows)
    print("(own-r: x remeshed here on its own, measured on full-resolution x as full-r is; r-own: y remeshed; "
          "full-r, own-r, r-full and r-own over the pairs that have the control; the first seven columns "
          "against the TOSCA_r ground truth, the last seven against the identity)")


def _plot(records: list[dict], descriptors: list[str], classes: list[str], path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from torch_fmaps._io import atomic_write

    fig, axes = plt.subplots(1, len(descriptors), figsize=(6 * len(descriptors), 3.5), squeeze=False)
    width = 0.8 / len(GROUPS)
    for ax, desc in zip(axes[0], descriptors):
        for i, g in enumerate(GROUPS):
            vals = [_mean([r["error_x100"] for r in records if "error_x100" in r and r["descriptor"] == desc
                           and r["class"] == c and r["group"] == g]) for c in classes]
            ax.bar(np.arange(len(classes)) + i * width, vals, width, label=g)
        ax.set_xticks(np.arange(len(classes)) + 0.4 - width / 2, classes)
        ax.set_title(desc)
        ax.set_ylabel("strict error x100")
    axes[0][0].legend()
    fig.tight_layout()
    atomic_write(path, lambda fh: fig.savefig(fh, format="png", dpi=100))


if __name__ == "__main__":
    main()
