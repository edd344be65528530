"""Helpers shared by the benchmark scripts: procedural meshes, timing, peak memory, tables."""

from __future__ import annotations

import json
import resource
import subprocess
import sys
import time
from typing import Callable, Sequence

import numpy as np
import torch

from torch_fmaps import TriangleMesh


def bumpy_torus(n_verts: int, seed: int = 0) -> TriangleMesh:
    """A closed genus-1 mesh with about ``n_verts`` vertices and smooth random bumps.

    A ``u × v`` grid on a torus (``u = 2 v``), radially displaced by a few random low-frequency
    waves so the spectrum has no symmetry-induced multiplicities.
    """
    nv = max(8, int(round((n_verts / 2) ** 0.5)))
    nu = max(8, int(round(n_verts / nv)))
    u, v = np.meshgrid(np.linspace(0, 2 * np.pi, nu, endpoint=False),
                       np.linspace(0, 2 * np.pi, nv, endpoint=False), indexing="ij")
    rng = np.random.default_rng(seed)
    bump = sum(a * np.cos(i * u + p) * np.cos(j * v + q)
               for a, i, j, p, q in zip(rng.uniform(0.02, 0.08, 5), rng.integers(1, 5, 5),
                                        rng.integers(1, 4, 5), rng.uniform(0, 6, 5), rng.uniform(0, 6, 5)))
    r = 0.35 + bump
    verts = np.stack([(1 + r * np.cos(v)) * np.cos(u), (1 + r * np.cos(v)) * np.sin(u), r * np.sin(v)], -1)
    idx = np.arange(nu * nv).reshape(nu, nv)
    a, b = idx, np.roll(idx, -1, axis=0)
    c, d = np.roll(idx, -1, axis=1), np.roll(np.roll(idx, -1, axis=0), -1, axis=1)
    faces = np.concatenate([np.stack([a, b, d], -1).reshape(-1, 3), np.stack([a, d, c], -1).reshape(-1, 3)])
    return TriangleMesh(torch.from_numpy(verts.reshape(-1, 3)), torch.from_numpy(faces), name=f"torus{nu * nv}")


def peak_rss_mb() -> float:
    """Peak resident memory of this process so far, in MB.

    On Linux the high-water mark of this process's own memory (``VmHWM``). Not ``ru_maxrss``:
    Linux carries that across ``fork`` and ``exec``, so a worker started by a large parent
    (:func:`run_worker` from a benchmark holding geodesics of 52k-vertex meshes) reported the
    parent's 1.5 GB for a match that peaked lower. ``ru_maxrss`` where there is no ``/proc``.
    """
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024.0  # kB
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def best_time(fn: Callable[[], object], repeats: int = 3) -> tuple[float, object]:
    """Minimum wall time over ``repeats`` calls (the least noisy estimate) and the last result."""
    best, out = float("inf"), None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def run_worker(script: str, args: Sequence[str]) -> dict:
    """Run ``script --worker args`` in a fresh process (clean peak-memory counter); parse its JSON."""
    proc = subprocess.run([sys.executable, script, "--worker", *args], capture_output=True, text=True)
    if proc.returncode != 0:
        return {"error": proc.stderr.strip().splitlines()[-1] if proc.stderr.strip() else "failed"}
    return json.loads(proc.stdout.strip().splitlines()[-1])


def shard(items: Sequence, spec: str) -> list:
    """Part ``i`` of ``n`` (``spec = "i/n"``, ``i`` from 0) of ``items``: every n-th from i, so that
    ``n`` processes with ``--shard 0/n`` ... ``n-1/n`` cover every item once."""
    i, n = (int(v) for v in spec.split("/"))
    if not 0 <= i < n:
        raise SystemExit(f"--shard {spec}: need 0 <= i < n")
    return list(items)[i::n]


def print_table(headers: Sequence[str], rows: Sequence[Sequence[object]]) -> None:
    """Markdown table to stdout."""
    def fmt(x: object) -> str:
        if isinstance(x, float):
            return f"{x:.3g}" if abs(x) < 1e4 else f"{x:.3e}"
        return str(x)

    cells = [[fmt(x) for x in r] for r in rows]
    widths = [max(len(h), *(len(r[i]) for r in cells)) if cells else len(h) for i, h in enumerate(headers)]
    print("| " + " | ".join(h.ljust(w) for h, w in zip(headers, widths)) + " |")
    print("|" + "|".join("-" * (w + 2) for w in widths) + "|")
    for r in cells:
        print("| " + " | ".join(c.ljust(w) for c, w in zip(r, widths)) + " |")
