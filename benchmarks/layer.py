"""CommutativeFMapLayer: forward and forward+backward time, peak memory and energy, beside pyFM.

    python benchmarks/layer.py                          # k in {30,50,100,150,200} x P in {16,64,128}
    python benchmarks/layer.py --k 50 --P 100           # one row (both solvers where they fit)
    python benchmarks/layer.py --k 200 --P 64 --solvers cg --tol 1e-6

Pair: TOSCA_r ``cat0`` -> ``cat1`` (5k vertices; real data, used here for timing only). Both
methods get the same eigenbasis (ours, 200 eigenpairs, cached on disk) and the same descriptors:
``P`` L²-normalised WKS channels from the first 100 eigenpairs. The layer is configured as pyFM
1.3.1's ``fit`` defaults (w_desc 0.1, w_lap 1e-3, w_dcomm 1, resolvent Laplacian, fixed constant
column, normalised weights), so both minimise the same energy; "E" is that energy evaluated by
pyFM's own ``energy_func_std`` for both maps (lower is better; ours is the exact minimiser up to
the CG tolerance, pyFM's L-BFGS stops early).

Every measurement runs in a fresh process: "peak MB" is the growth of the peak RSS over the
process's state before the timed calls (so inputs and bases are excluded). Times are the best of
``--repeats``; "fwd" is features -> C (normalisation, operators, system, solve; pyFM: ``fit``),
"fwd+bwd" adds ``C.square().sum().backward()`` w.r.t. both feature tensors. Both methods use
``--threads`` threads (default 1). The machine is shared, so compare within one run only.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import best_time, peak_rss_mb, print_table, run_worker  # noqa: E402

TOSCA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "TOSCA_r" / "off"
K_BASIS = 200
K_DESC = 100
PYFM_WEIGHTS = dict(w_descr=0.1, w_lap=1e-3, w_dcomm=1.0)


def load_inputs(shape_x: str, shape_y: str, P: int, cache: str):
    """Meshes, bases (``K_BASIS``) and ``P`` WKS channels of both shapes (float64)."""
    from torch_fmaps import SpectralBasis, TriangleMesh, wks

    out = []
    for name in (shape_x, shape_y):
        mesh = TriangleMesh.load(TOSCA / f"{name}.off")
        basis = SpectralBasis.from_mesh(mesh, K_BASIS, cache_dir=cache)
        out.append((mesh, basis, wks(basis.truncate(K_DESC), P)))
    return out


def ours_worker(a: argparse.Namespace) -> dict:
    import torch

    from torch_fmaps.fmap import CommutativeFMapLayer, EnergyConfig, SolverConfig

    torch.set_num_threads(a.threads)
    (_, bx, fx), (_, by, fy) = load_inputs(a.shape_x, a.shape_y, a.P, a.cache)
    dtype = getattr(torch, a.dtype)
    bx, by, fx, fy = bx.to(dtype=dtype), by.to(dtype=dtype), fx.to(dtype), fy.to(dtype)
    layer = CommutativeFMapLayer(EnergyConfig(w_desc=0.1, w_lap=1e-3, w_comm=1.0, laplacian_term="resolvent",
                                              fix_constant=True), SolverConfig(solver=a.solver, tol=a.tol),
                                 k_x=a.k, k_y=a.k)
    base = peak_rss_mb()
    with torch.no_grad():
        t_fwd, (C, _, info) = best_time(lambda: layer(fx, fy, bx, by), a.repeats)
    peak_fwd = peak_rss_mb() - base
    info = dict(info["xy"])

    def fwd_bwd():
        gx, gy = fx.clone().requires_grad_(), fy.clone().requires_grad_()
        layer(gx, gy, bx, by).C_xy.square().sum().backward()
        return gx.grad

    t_bwd, _ = best_time(fwd_bwd, a.repeats) if not a.no_backward else (float("nan"), None)
    np.save(a.out, C.double().numpy())
    it = info.get("iterations")
    return dict(fwd=t_fwd, fwd_bwd=t_bwd, peak_mb=peak_fwd, solver=info["solver"],
                iters=-1 if it is None else int(it), pairs=int(info.get("compressed_pairs", -1)),
                precond=info.get("preconditioner"), mixed=info.get("mixed_precision"))


def _pyfm_model(a: argparse.Namespace):
    import scipy.sparse as sp
    from pyFM.functional import FunctionalMapping
    from pyFM.mesh import TriMesh

    inputs = load_inputs(a.shape_x, a.shape_y, a.P, a.cache)
    meshes = []
    for mesh, basis, _ in inputs:
        tm = TriMesh(mesh.verts.numpy(), mesh.faces.numpy())
        tm.mass = sp.diags(basis.mass.numpy()).tocsc()
        tm.eigenvalues = basis.evals.numpy().copy()
        tm.eigenvectors = basis.evecs.numpy().copy()
        meshes.append(tm)
    model = FunctionalMapping(*meshes)
    model.add_descriptors(inputs[0][2].numpy(), inputs[1][2].numpy(), normalize=False)
    return model


def pyfm_energy(model, C: np.ndarray, k: int) -> float:
    """pyFM's own energy (``energy_func_std`` with ``fit``'s normalised weights) of ``C``."""
    from pyFM.optimize import energy_func_std
    from pyFM.optimize.weights import canonical_taus, resolvent_mask

    model._set_k(k)
    d1 = model.mesh1.project(model.descr1, k=k)
    d2 = model.mesh2.project(model.descr2, k=k)
    ops = model._compute_descr_op()
    mask = resolvent_mask(model.mesh1.eigenvalues[:k], model.mesh2.eigenvalues[:k], gamma=0.5)
    t_d, t_l, t_c, _ = canonical_taus(d1, d2, ops, [], mask)
    total = sum(PYFM_WEIGHTS.values())
    w = {key: v / total for key, v in PYFM_WEIGHTS.items()}
    return float(energy_func_std(C, w["w_descr"] / t_d, w["w_lap"] / t_l, w["w_dcomm"] / t_c, 0.0,
                                 d1, d2, ops, [], mask))


def pyfm_worker(a: argparse.Namespace) -> dict:
    import threadpoolctl

    with threadpoolctl.threadpool_limits(a.threads):
        model = _pyfm_model(a)
        base = peak_rss_mb()
        t_fit, _ = best_time(lambda: model.fit(K=(a.k, a.k), **PYFM_WEIGHTS), a.repeats)
        peak = peak_rss_mb() - base
        C_pyfm = model.FM_12.copy()
        energies = {"pyfm": pyfm_energy(model, C_pyfm, a.k)}
        for path in a.compare:
            energies[path] = pyfm_energy(model, np.load(path), a.k)
    return dict(fit=t_fit, peak_mb=peak, energies=energies)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--k", type=int, nargs="+", default=[30, 50, 100, 150, 200])
    p.add_argument("--P", type=int, nargs="+", default=[16, 64, 128])
    p.add_argument("--solvers", nargs="+", default=["dense", "cg"], choices=["dense", "cg", "auto"])
    p.add_argument("--dense-max-k", type=int, default=60, help="skip the dense solver above this k")
    p.add_argument("--tol", type=float, default=None, help="CG tolerance (default: the layer's)")
    p.add_argument("--dtype", default="float64", choices=["float64", "float32"])
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--threads", type=int, default=1,
                   help="torch / BLAS threads for both methods (1: on the shared 2-core machine two "
                        "OpenMP threads made small solves 20x slower)")
    p.add_argument("--no-pyfm", action="store_true")
    p.add_argument("--no-backward", action="store_true")
    p.add_argument("--shape-x", default="cat0")
    p.add_argument("--shape-y", default="cat1")
    p.add_argument("--cache", default=str(Path(tempfile.gettempdir()) / "torch_fmaps_bench_cache"))
    p.add_argument("--worker", choices=["ours", "pyfm"], help=argparse.SUPPRESS)
    p.add_argument("--solver", help=argparse.SUPPRESS)
    p.add_argument("--out", help=argparse.SUPPRESS)
    p.add_argument("--compare", nargs="*", default=[], help=argparse.SUPPRESS)
    a = p.parse_args()
    if a.worker:
        a.k, a.P = a.k[0], a.P[0]
        res = ours_worker(a) if a.worker == "ours" else pyfm_worker(a)
        print(json.dumps(res))
        return
    if not TOSCA.is_dir():
        sys.exit(f"{TOSCA} not found: this benchmark needs the TOSCA_r meshes.")
    try:
        import pyFM  # noqa: F401
        have_pyfm = not a.no_pyfm
    except ImportError:
        have_pyfm = False
    common = ["--shape-x", a.shape_x, "--shape-y", a.shape_y, "--cache", a.cache,
              "--repeats", str(a.repeats), "--threads", str(a.threads)]
    rows = []
    tmp = Path(tempfile.mkdtemp(prefix="bench_layer_"))
    for k in a.k:
        for P in a.P:
            ours = {}
            for solver in a.solvers:
                if solver == "dense" and k > a.dense_max_k:
                    continue
                out = tmp / f"C_{k}_{P}_{solver}.npy"
                args = common + ["--k", str(k), "--P", str(P), "--solver", solver, "--out", str(out),
                                 "--dtype", a.dtype] + (["--tol", str(a.tol)] if a.tol else []) \
                    + (["--no-backward"] if a.no_backward else [])
                ours[solver] = (run_worker(__file__, ["ours"] + args), out)
            ref = None
            if have_pyfm:
                outs = [str(o) for r, o in ours.values() if "error" not in r]
                ref = run_worker(__file__, ["pyfm"] + common + ["--k", str(k), "--P", str(P),
                                                                "--compare", *outs])
            for solver, (r, out) in ours.items():
                if "error" in r:
                    rows.append([k, P, solver, r["error"][:60]] + [""] * 10)
                    continue
                row = [k, P, f"{solver}->{r['solver']}" if solver == "auto" else solver, r["fwd"],
                       r["fwd_bwd"], r["peak_mb"], r["iters"], r["pairs"]]
                if ref and "error" not in ref:
                    e_ours, e_ref = ref["energies"][str(out)], ref["energies"]["pyfm"]
                    row += [f"{e_ours:.6g}", ref["fit"], ref["peak_mb"], f"{e_ref:.6g}", ref["fit"] / r["fwd"],
                            f"{e_ours / e_ref:.6f}"]
                else:
                    row += [float("nan")] * 6
                rows.append(row)
                print(json.dumps({"k": k, "P": P, "solver": solver, "ours": r, "pyfm": ref}), file=sys.stderr,
                      flush=True)
    print_table(["k", "P", "solver", "fwd s", "fwd+bwd s", "peak MB", "CG it", "pairs", "E ours",
                 "pyFM fit s", "pyFM MB", "E pyFM", "speed-up", "E ours/pyFM"], rows)


if __name__ == "__main__":
    main()
