"""Laplacian + eigenbasis: wall time and peak memory against pyFM, in one run.

    python benchmarks/spectral.py                 # 5k, 20k, 50k procedural tori, k = 30, 100, 200
    python benchmarks/spectral.py --sizes 5000 --k 100 --tosca 3

Each measurement runs in a fresh process, so the peak-memory figure (growth of the peak RSS over
the process's state before the solve) belongs to that solve alone. Times are the best of
``--repeats`` runs. The baseline is pyFM's ``TriMesh.process(k)`` (cotangent Laplacian, lumped
mass, scipy ``eigsh`` in shift-invert mode) when ``pyfmaps`` is installed; the table also gives
the largest relative eigenvalue difference between the two (constant mode excluded).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import best_time, bumpy_torus, peak_rss_mb, print_table, run_worker  # noqa: E402

TOSCA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "TOSCA_r" / "off"


def load_mesh(spec: str):
    from torch_fmaps import TriangleMesh

    if spec.startswith("torus:"):
        return bumpy_torus(int(spec.split(":")[1]))
    return TriangleMesh.load(spec)


def worker(spec: str, k: int, method: str, repeats: int) -> dict:
    mesh = load_mesh(spec)
    if method == "ours":
        from torch_fmaps.spectral import cotangent_laplacian, eigenbasis

        v, f = mesh.verts.numpy(), mesh.faces.numpy()

        def solve():
            W, mass = cotangent_laplacian(v, f)
            return eigenbasis(W, mass, k)[0]
    else:
        from pyFM.mesh import TriMesh

        def solve():
            return TriMesh(mesh.verts.numpy(), mesh.faces.numpy()).process(k=k).eigenvalues

    base = peak_rss_mb()
    seconds, evals = best_time(solve, repeats)
    return {"n": mesh.n_verts, "seconds": seconds, "peak_mb": peak_rss_mb() - base,
            "evals": np.asarray(evals).tolist()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sizes", type=int, nargs="+", default=[5000, 20000, 50000])
    parser.add_argument("--k", type=int, nargs="+", default=[30, 100, 200])
    parser.add_argument("--tosca", type=int, default=2, help="number of TOSCA_r meshes (when present)")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--worker", nargs=3, metavar=("MESH", "K", "METHOD"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker:
        spec, k, method = args.worker
        print(json.dumps(worker(spec, int(k), method, args.repeats)))
        return

    try:
        import pyFM  # noqa: F401
        methods = ["ours", "pyfm"]
    except ImportError:
        methods = ["ours"]
        print("pyfmaps not installed: no baseline (pip install pyfmaps)")
    specs = [f"torus:{n}" for n in args.sizes]
    if TOSCA.is_dir():
        specs += [str(p) for p in sorted(TOSCA.glob("*.off"))[: args.tosca]]
    rows = []
    for spec in specs:
        for k in args.k:
            res = {m: run_worker(__file__, [spec, str(k), m, "--repeats", str(args.repeats)]) for m in methods}
            ours = res["ours"]
            if "error" in ours:
                rows.append([Path(spec).name, "?", k, ours["error"], "", "", "", "", ""])
                continue
            row = [Path(spec).name, ours["n"], k, ours["seconds"], ours["peak_mb"]]
            ref = res.get("pyfm")
            if ref and "error" not in ref:
                a, b = np.array(ours["evals"][1:]), np.array(ref["evals"][1:])
                row += [ref["seconds"], ref["peak_mb"], ours["seconds"] / ref["seconds"],
                        float(np.max(np.abs(a - b) / np.abs(b)))]
            else:
                row += ["-", "-", "-", "-"]
            rows.append(row)
            print(f"done {row[:4]}", file=sys.stderr, flush=True)
    print_table(["mesh", "n", "k", "ours s", "ours MB", "pyFM s", "pyFM MB", "ratio", "max rel Δλ"], rows)


if __name__ == "__main__":
    main()
