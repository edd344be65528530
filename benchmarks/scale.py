"""Meshes above any benchmark's size: a TOSCA_fullres shape subdivided to 4x and 16x its vertices.

``torch-fmaps match`` of one full-resolution shape (52.6k vertices for david and michael), as
given and midpoint-subdivided once and twice (210k, 840k vertices, the surface unchanged, the
original vertices first), randomly rotated and scaled, against a TOSCA_r shape of another pose
(5k). Each match is the command line in a fresh process, as a user runs it (cold: imports, mesh
reading, repairs, the match, writing the map); its wall time and its own peak RSS (``VmHWM``) are
measured in that process. Error: strict mean geodesic error ×100 on the full-resolution shape at
``--gt-points`` rows of the TOSCA_r ground truth (DESIGN.md §5), every matched vertex of a
subdivided x moved to the nearest original vertex first, so the levels compare on one surface and
one set of geodesics (the rounding to the original vertices is part of every level's figure but
the first). ``--side y`` puts the big mesh on the other side (TOSCA_r shape → big mesh, the map a
line per vertex of the big mesh): the error is then measured on the TOSCA_r shape, at
``--gt-points`` original vertices of the big one, against the TOSCA_r vertex nearest to their
point.

    python benchmarks/scale.py                              # david0 (full) vs TOSCA_r david1, levels 0,1,2
    python benchmarks/scale.py --shape michael0 --target michael1 --levels 0,1
    python benchmarks/scale.py --side y                     # TOSCA_r david1 -> david0 at 52.6k, 210k, 840k
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

DEFAULT_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"


def _worker(argv: list[str]) -> None:
    """``--worker x y out``: ``torch-fmaps match x y --out out`` in this process; JSON of its cost."""
    from _common import peak_rss_mb

    start = time.perf_counter()
    from torch_fmaps.cli import main

    status = main(["match", argv[0], argv[1], "--out", argv[2]])
    print(json.dumps({"status": status, "wall_s": time.perf_counter() - start, "peak_rss_mb": peak_rss_mb()}))


def _subdivided(verts: np.ndarray, faces: np.ndarray, times: int) -> tuple[np.ndarray, np.ndarray]:
    import trimesh

    for _ in range(times):
        verts, faces = trimesh.remesh.subdivide(verts, faces)  # the old vertices first, in order
    return verts, faces


def main() -> None:
    if len(sys.argv) > 1 and sys.argv[1] == "--worker":
        _worker(sys.argv[2:])
        return
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", type=Path, default=DEFAULT_DATA, help="folder holding TOSCA_r and TOSCA_fullres")
    p.add_argument("--shape", default="david0", help="full-resolution shape, x (default david0)")
    p.add_argument("--target", default="david1", help="TOSCA_r shape of the same class, y (default david1)")
    p.add_argument("--levels", default="0,1,2", help="midpoint subdivisions of x, comma-separated (default 0,1,2)")
    p.add_argument("--gt-points", type=int, default=300, help="ground-truth rows evaluated (default 300)")
    p.add_argument("--seed", type=int, default=0, help="of the rotation and scale of the big mesh (default 0)")
    p.add_argument("--side", choices=("x", "y"), default="x",
                   help="the side of the big mesh: x (default; the map a line per vertex of the TOSCA_r shape) or y")
    args = p.parse_args()

    full_dir, r_dir = args.data / "TOSCA_fullres" / "off", args.data / "TOSCA_r" / "off"
    if not (full_dir / f"{args.shape}.off").exists() or not (r_dir / f"{args.target}.off").exists():
        raise SystemExit(f"{args.data}: needs TOSCA_fullres/off/{args.shape}.off and TOSCA_r/off/{args.target}.off")
    import torch
    import trimesh
    from scipy.spatial import cKDTree

    from _common import print_table
    from torch_fmaps.geometry import random_rotation
    from torch_fmaps.mesh import TriangleMesh
    from torch_fmaps.metrics import geodesic_errors

    full_x = TriangleMesh.load(full_dir / f"{args.shape}.off")
    full_y = TriangleMesh.load(full_dir / f"{args.target}.off")  # shares full_x's vertices (identity)
    r_y = TriangleMesh.load(r_dir / f"{args.target}.off")
    if args.side == "x":  # rows of the TOSCA_r side; their point: the vertex of full_x (identity)
        rows = np.linspace(0, r_y.n_verts - 1, args.gt_points).round().astype(np.int64)
        gt = cKDTree(full_y.verts.numpy()).query(r_y.verts.numpy()[rows])[1]
    else:  # original vertices of the big side; their point: the TOSCA_r vertex nearest to it
        rows = np.linspace(0, full_x.n_verts - 1, args.gt_points).round().astype(np.int64)
        gt = cKDTree(r_y.verts.numpy()).query(full_y.verts.numpy()[rows])[1]
    rng = np.random.default_rng(args.seed)
    rotation = random_rotation(rng)  # proper: a reflection would hand the pipeline a mirror image
    scale = float(10.0 ** rng.uniform(-2, 2))
    records = []
    with tempfile.TemporaryDirectory() as tmp:
        for level in (int(v) for v in args.levels.split(",")):
            verts, faces = _subdivided(full_x.verts.numpy(), full_x.faces.numpy(), level)
            big_path, out = Path(tmp) / f"{args.shape}_x{4 ** level}.ply", Path(tmp) / f"map{level}.txt"
            trimesh.Trimesh(verts @ rotation.T * scale, faces, process=False).export(big_path)
            pair = [str(big_path), str(r_dir / f"{args.target}.off")]
            proc = subprocess.run([sys.executable, __file__, "--worker", *(pair if args.side == "x" else pair[::-1]),
                                   str(out)], capture_output=True, text=True, env=dict(os.environ))
            if proc.returncode != 0 or not proc.stdout.strip():
                print(f"level {level}: failed: {proc.stderr.strip().splitlines()[-1:]}", file=sys.stderr)
                continue
            cost = json.loads(proc.stdout.strip().splitlines()[-1])
            timings = next((line for line in (proc.stdout + proc.stderr).splitlines() if line.startswith("timings:")), "")
            p2p = np.loadtxt(out, dtype=np.int64)[rows]
            if args.side == "x":
                on_full = cKDTree(verts[: full_x.n_verts]).query(verts[p2p])[1]  # an original vertex of x
                err = geodesic_errors(torch.from_numpy(on_full), full_x, torch.from_numpy(gt), torch.arange(rows.size))
            else:
                err = geodesic_errors(torch.from_numpy(p2p), r_y, torch.from_numpy(gt), torch.arange(rows.size))
            records.append((level, verts.shape[0], cost["wall_s"], cost["peak_rss_mb"] / 1024, 100 * float(err.mean())))
            print(f"level {level} ({verts.shape[0]} vertices): {timings}", file=sys.stderr)
    base = records[0] if records and records[0][0] == 0 else None
    big, small = f"{args.shape} (TOSCA_fullres, subdivided)", f"{args.target} (TOSCA_r)"
    print(f"\n{big} -> {small}" if args.side == "x" else f"\n{small} -> {big}",
          f"cold `torch-fmaps match`, {args.gt_points} ground-truth rows")
    print_table(["subdivisions", f"vertices of {args.side}", "wall s", "peak RSS GB", "error x100", "error / level 0"],
                [(lv, n, w, m, e, e / base[4] if base else float("nan")) for lv, n, w, m, e in records])


if __name__ == "__main__":
    main()
