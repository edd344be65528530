"""The command line as a user times it: ``--help``, one cold match, and ``eval`` on one process and on all cores.

Every row is a fresh ``torch-fmaps`` process with a fresh cache folder, all in one run, so the
ratios compare like with like on the same (noisy, shared) machine::

    python benchmarks/cli.py                           # TOSCA_r cat0 -> cat1, eval on 8 pairs
    python benchmarks/cli.py --pairs 8 --repeats 3 --torchrun

Rows: ``--help`` and ``match --help`` (median of ``--repeats``), ``match`` on a 5k pair, and
``eval --max-pairs N`` with ``--workers 1``, with one worker per core, and (``--torchrun``) as two
``torchrun`` shards: wall time of the whole command, pairs per second, and the per-pair matching
and ground-truth evaluation times that ``eval`` prints.
"""

from __future__ import annotations

import argparse
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "TOSCA_r"
CLI = [sys.executable, "-m", "torch_fmaps.cli"]


def timed(cmd: list[str]) -> tuple[float, str]:
    """Wall seconds of ``cmd`` in a fresh process with an empty cache folder, and its stdout."""
    with tempfile.TemporaryDirectory(prefix="fm_cli_") as cache:
        env = {k: v for k, v in os.environ.items() if k != "TORCH_FMAPS_CACHE"}
        env["TORCH_FMAPS_CACHE"] = cache
        t0 = time.perf_counter()
        proc = subprocess.run(cmd, capture_output=True, text=True, env=env)
        wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed:\n{proc.stderr[-2000:]}")
    return wall, proc.stdout


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--data", type=Path, default=DATA, help="TOSCA_r folder")
    parser.add_argument("--pairs", type=int, default=8, help="eval pairs (default 8)")
    parser.add_argument("--repeats", type=int, default=3, help="runs of the help and match rows (default 3)")
    parser.add_argument("--torchrun", action="store_true", help="also eval as 2 torchrun shards")
    args = parser.parse_args()
    if not args.data.is_dir():
        raise SystemExit(f"{args.data}: no TOSCA_r folder; pass --data.")
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
    rows: list[tuple[str, str, str]] = []

    for label, cmd in (("torch-fmaps --help", CLI + ["--help"]), ("torch-fmaps match --help", CLI + ["match", "--help"])):
        times = [timed(cmd)[0] for _ in range(args.repeats)]
        rows.append((label, f"{statistics.median(times):.2f} s (min {min(times):.2f})", ""))
    with tempfile.TemporaryDirectory() as out:
        cmd = CLI + ["match", str(args.data / "off" / "cat0.off"), str(args.data / "off" / "cat1.off"),
                     "--out", f"{out}/map.txt"]
        times = [timed(cmd)[0] for _ in range(args.repeats)]
        rows.append(("torch-fmaps match cat0 cat1 (5k, cold)", f"{statistics.median(times):.2f} s "
                     f"(min {min(times):.2f})", "default descriptor auto"))
        evals = [("eval, --workers 1", CLI + ["eval", str(args.data), "--max-pairs", str(args.pairs),
                                              "--workers", "1", "--out", out]),
                 (f"eval, --workers {cores} (one per core)", CLI + ["eval", str(args.data), "--max-pairs",
                                                                    str(args.pairs), "--out", out])]
        if args.torchrun:
            evals.append(("eval, torchrun --nproc-per-node 2",
                          [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc-per-node", "2",
                           "-m", "torch_fmaps.cli", "eval", str(args.data), "--max-pairs", str(args.pairs),
                           "--out", out]))
        base = None
        for label, cmd in evals:
            wall, stdout = timed(cmd)
            split = re.search(r"matching ([\d.]+) s, ground-truth geodesic evaluation ([\d.]+) s", stdout)
            error = re.search(r"mean geodesic error x100: ([\d.]+)", stdout)
            rate = args.pairs / wall
            base = base or rate
            rows.append((f"{label}, {args.pairs} pairs", f"{wall:.1f} s wall, {rate:.3f} pairs/s ({rate / base:.2f}x)",
                         f"per pair: matching {split[1]} s, evaluation {split[2]} s; error x100 {error[1]}"))
    print(f"\n{cores} cores; every row a fresh process with an empty cache folder\n")
    print("| command | time | notes |\n|---|---|---|")
    for row in rows:
        print("| " + " | ".join(row) + " |")


if __name__ == "__main__":
    main()
