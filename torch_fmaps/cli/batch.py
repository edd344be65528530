"""``torch-fmaps eval`` and ``torch-fmaps match --pairs``: many pairs, on every core or under torchrun.

Pairs are grouped by source shape (one group: one worker, so the source's basis and geodesic rows
are computed once) and run by :mod:`torch_fmaps.cli.pairs`; the merged results are the same as one
process's. The tables are written by one process (rank 0 under ``torchrun``).
"""

from __future__ import annotations

import argparse
import contextlib
import sys
import tempfile
import time
from collections import OrderedDict
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Iterator

from ..config import MatchConfig
from .options import DescriptorChoice, FlagError, match_config
from .messages import cli_wording, one_line_repair_warnings
from .outputs import check_output_dir, write_map, write_table
from ..threads import available_cores
from .pairs import run_groups, sharded, world

#: State of a worker process, set once by :func:`_setup` (the dataset, the loaded models, ...).
_WORKER: dict = {}


def _setup(command: str, config: MatchConfig, descriptor: DescriptorChoice, cache_dir: str | None,
           dataset_root: str | None, extra: dict) -> None:
    """Once per process: one-line repair warnings, the dataset, the descriptor models loaded once."""
    from ..pipeline import resolve_descriptor

    if command:
        one_line_repair_warnings(command)
    dataset = None
    if dataset_root is not None:
        from ..data import ShapeDataset

        dataset = ShapeDataset(dataset_root)
    _WORKER.update(config=config, descriptor=resolve_descriptor(descriptor.spec(), config),
                   cache_dir=cache_dir, dataset=dataset, **extra)


def _workers(args: argparse.Namespace) -> int:
    """Worker processes of this process: ``--workers``, else one per core (one per rank under torchrun)."""
    if args.workers < 0:
        raise FlagError(f"--workers must be 0 (one per core) or more, got {args.workers}.")
    if args.workers:
        return args.workers
    return 1 if world()[1] > 1 else max(1, available_cores() // max(1, args.threads or 1))


def _threads(args: argparse.Namespace, workers: int) -> int:
    """torch/BLAS threads of each worker process: ``--threads``, else an equal share of the cores
    among the workers (and the torchrun processes)."""
    if args.threads is not None:
        return args.threads
    return max(1, available_cores() // max(1, workers * world()[1]))


@contextlib.contextmanager
def _shared_cache(cache_dir: str | None, workers: int) -> Iterator[str | None]:
    """The cache folder of a run: the given one (or ``$TORCH_FMAPS_CACHE``), else, with several
    workers, a temporary one for the run, so that a shape's basis, operators and geodesic rows are
    computed once and read by every worker that meets the shape again (removed at the end)."""
    from ..cache import cache_root

    if cache_root(cache_dir) is not None or workers <= 1:
        yield cache_dir
        return
    with tempfile.TemporaryDirectory(prefix="torch-fmaps-run-") as tmp:
        yield tmp


def _grouped(pairs: list[tuple[str, str]]) -> list[list[tuple[int, tuple[str, str]]]]:
    """``(index, pair)`` grouped by source shape, in first-appearance order."""
    groups: OrderedDict[str, list] = OrderedDict()
    for i, pair in enumerate(pairs):
        groups.setdefault(pair[0], []).append((i, pair))
    return list(groups.values())


def _run(args: argparse.Namespace, command: str, work, pairs: list[tuple[str, str]], config: MatchConfig,
         descriptor: DescriptorChoice, *,
         dataset_root: str | None = None, extra: dict | None = None) -> tuple[list, int, float]:
    """Run ``work`` on every pair (grouped by source) in every process.

    Returns:
        The per-pair results in ``pairs`` order, the number of processes, the wall time.
    """
    workers = _workers(args)
    if workers > 1 or world()[1] > 1:  # the processes fill the cores; threads inside would fight them
        config = replace(config, concurrent_stages=False)
    groups = _grouped(pairs)
    rank, size = world()
    with _shared_cache(args.cache, workers) as cache_dir:
        setup_args = (command, config, descriptor, cache_dir, dataset_root, extra or {})

        def run_here(mine: list) -> list:
            return run_groups(work, mine, workers=workers, threads=_threads(args, workers), setup=_setup,
                              setup_args=setup_args, sizes=[len(g) for g in mine], progress=rank == 0)

        t0 = time.perf_counter()
        per_group = sharded(run_here, groups)
        wall = time.perf_counter() - t0
    results: list = [None] * len(pairs)
    for group, outcome in zip(groups, per_group):
        for (i, _), result in zip(group, outcome):
            results[i] = result
    return results, workers * size, wall


def _throughput(n: int, processes: int, wall: float) -> str:
    return f"wall {wall:.1f} s for {n} pairs on {processes} process{'es' if processes > 1 else ''}: " \
           f"{n / wall:.3f} pairs/s"


# ------------------------------------------------------------------ eval
def _evaluate_group(group: list[tuple[int, tuple[str, str]]]) -> list:
    from ..pipeline import evaluate_pair

    w = _WORKER
    return [evaluate_pair(w["dataset"], x, y, config=w["config"], descriptor=w["descriptor"],
                          cache_dir=w["cache_dir"]) for _, (x, y) in group]


def evaluate_dataset(args: argparse.Namespace) -> int:
    """``torch-fmaps eval``: every listed pair of a dataset, its errors, PCK curve and per-pair table."""
    out = check_output_dir(args.out, "--out")
    config, descriptor = match_config(args), DescriptorChoice.from_args(args)  # bad flags: before any work
    import numpy as np

    from ..data import ShapeDataset
    from ..metrics import pck_auc, pck_curve
    from ..pipeline import DatasetEvaluation
    from ..viz import plot_pck

    dataset = ShapeDataset(args.dataset)
    pairs = dataset.pairs
    if not pairs:
        raise FlagError(f"{dataset.root}: no test_pairs.txt (or it is empty); list the pairs to evaluate there.")
    if args.max_pairs:
        pairs = pairs[:: max(1, len(pairs) // args.max_pairs)][: args.max_pairs]
    results, processes, wall = _run(args, "eval", _evaluate_group, pairs, config, descriptor,
                                     dataset_root=str(dataset.root))
    if world()[0] != 0:
        return 0
    ev = DatasetEvaluation.merged(results)
    thresholds, fractions = pck_curve(ev.strict)
    thr0, frac0 = pck_curve(ev.strict_init)
    sym = "" if ev.symmetric is None else f", symmetric-allowed {ev.mean_x100('symmetric'):.2f}"
    print(f"{len(pairs)} pairs of {dataset.root}")
    print(f"mean geodesic error x100: {ev.mean_x100():.2f} (before refinement {ev.mean_x100('init'):.2f}){sym}")
    print(f"PCK AUC: {pck_auc(thresholds, fractions):.4f}")
    print(f"time per pair: matching {np.mean(ev.seconds):.2f} s, ground-truth geodesic evaluation "
          f"{np.mean(ev.eval_seconds):.2f} s (in its process); {_throughput(len(pairs), processes, wall)}")
    guarded = sum(not r.zoomout_kept for r in results)
    if config.refines and config.zoomout_guard is not None:
        print(f"zoomout guard: kept the map before ZoomOut on {guarded} of {len(results)} pairs")
    ran = [r for r in results if r.reserves]
    if ran:
        kept = sum(r.picked in r.reserves for r in ran)
        print(f"reserve: ran on {len(ran)} of {len(results)} pairs (pick scored below {config.reserve_below:g}), "
              f"its map kept on {kept}")
    rows = [[x, y, r.picked, int(r.zoomout_kept), f"{100 * float(r.strict.mean()):.6f}",
             f"{100 * float(r.strict_init.mean()):.6f}",
             "" if r.symmetric is None else f"{100 * float(r.symmetric.mean()):.6f}",
             f"{r.match_seconds:.3f}", f"{r.eval_seconds:.3f}",
             " ".join(f"{name}:{score:.4f}" for name, score in r.scores.items())] for (x, y), r in zip(pairs, results)]
    write_table(out / "pairs.tsv", ["x", "y", "picked", "zoomout_kept", "error_x100", "error_init_x100",
                                    "symmetric_x100", "match_s", "eval_s", "scores"], rows)
    plot_pck({"refined": (thresholds, fractions), "layer only": (thr0, frac0)}, out / "pck.png",
             title=f"{Path(args.dataset).name}: {len(pairs)} pairs")
    print(f"wrote {out / 'pck.png'} and {out / 'pairs.tsv'}")
    return 0


# ------------------------------------------------------------------ match --pairs
@dataclass
class MatchedPair:
    """What a worker reports for one pair of ``match --pairs``: the map file, or why it failed."""

    n_y: int = 0
    picked: str = ""
    seconds: float = 0.0
    error: str = ""
    score: float | None = None  # the kept map's safeguard score (None with one descriptor)


def read_pairs_file(path: str) -> list[tuple[str, str]]:
    """``(x, y)`` mesh paths of a pairs file: one pair per line, tab- or space-separated, ``#`` comments.

    Relative paths are relative to the file's folder. Every listed mesh must exist.

    Raises:
        FlagError: missing file, a line without exactly two paths, or missing meshes.
    """
    file = Path(path)
    if not file.is_file():
        raise FlagError(f"--pairs {path}: no such file; give a text file with one 'X Y' pair per line.")
    pairs, missing = [], []
    for lineno, raw in enumerate(file.read_text().splitlines(), start=1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        names = [n.strip() for n in (line.split("\t") if "\t" in line else line.split()) if n.strip()]
        if len(names) != 2:
            raise FlagError(f"--pairs {path}:{lineno}: expected two mesh paths (X Y), got {raw.strip()!r}; "
                            "separate paths that contain spaces with a tab.")
        x, y = ((file.parent / n) if not Path(n).is_absolute() else Path(n) for n in names)
        missing += [f"{p} (line {lineno})" for p in (x, y) if not p.is_file()]
        pairs.append((str(x), str(y)))
    if missing:
        raise FlagError(f"--pairs {path}: {len(missing)} listed mesh(es) not found: {', '.join(missing[:5])}"
                        f"{' ...' if len(missing) > 5 else ''}; fix the paths (relative ones are relative to "
                        "the pairs file).")
    if not pairs:
        raise FlagError(f"--pairs {path}: no pairs listed; write one 'X Y' pair of mesh paths per line.")
    return pairs


def map_name(x: str, y: str) -> str:
    """File name of a pair's map in ``--out-dir``."""
    return f"{Path(x).stem}__{Path(y).stem}.txt"


def _match_group(group: list[tuple[int, tuple[str, str]]]) -> list[MatchedPair]:
    from ..errors import TorchFmapsError
    from ..mesh import TriangleMesh
    from ..pipeline import match

    w, done = _WORKER, []
    for _, (x, y) in group:
        t0 = time.perf_counter()
        try:  # one bad pair is reported in the table; the others still get their maps
            mesh_x, mesh_y = TriangleMesh.load(x), TriangleMesh.load(y)
            result = match(mesh_x, mesh_y, config=w["config"], descriptor=w["descriptor"], cache_dir=w["cache_dir"])
            write_map(w["out_dir"] / map_name(x, y), result.p2p_yx)
            kept = result.candidates.get(result.picked)
            done.append(MatchedPair(mesh_y.n_verts, result.picked, time.perf_counter() - t0,
                                    score=None if kept is None else kept.score))
        except TorchFmapsError as exc:
            done.append(MatchedPair(error=str(exc)))
        except OSError as exc:  # e.g. the disk filled up writing this map: the table says so
            done.append(MatchedPair(error=f"{exc.strerror or exc} ({exc.filename or 'no file name'})"))
    return done


def match_pairs(args: argparse.Namespace) -> int:
    """``torch-fmaps match --pairs FILE --out-dir DIR``: one map per pair, and ``DIR/pairs.tsv``."""
    given = [flag for flag, v in (("X", args.x), ("Y", args.y), ("--out", args.out), ("--png", args.png),
                                  ("--gt-x", args.gt_x), ("--gt-y", args.gt_y), ("--sym-gt-x", args.sym_gt_x))
             if v is not None]
    if given:
        raise FlagError(f"--pairs matches the pairs listed in its file; drop {', '.join(given)} (for one pair "
                        "give X Y --out instead of --pairs).")
    if args.out_dir is None:
        raise FlagError("--pairs needs --out-dir DIR, the folder for the maps and pairs.tsv.")
    config, descriptor = match_config(args), DescriptorChoice.from_args(args)  # bad flags: before any work
    pairs = read_pairs_file(args.pairs)
    names: dict[str, tuple[str, str]] = {}
    for pair in pairs:
        name = map_name(*pair)
        if name in names and names[name] != pair:
            raise FlagError(f"--pairs: {names[name]} and {pair} would both write {name}; give the meshes "
                            "distinct file names.")
        names[name] = pair
    out = check_output_dir(args.out_dir, "--out-dir")
    results, processes, wall = _run(args, "match", _match_group, pairs, config, descriptor,
                                     extra={"out_dir": out})
    if world()[0] != 0:
        return 0
    failed = [(p, r.error) for p, r in zip(pairs, results) if r.error]
    rows = [[x, y, "" if r.error else map_name(x, y), r.n_y, r.picked, "" if r.score is None else f"{r.score:.4f}",
             f"{r.seconds:.3f}", r.error] for (x, y), r in zip(pairs, results)]
    write_table(out / "pairs.tsv", ["x", "y", "map", "n_y", "picked", "score", "seconds", "error"], rows)
    low = [r for r in results if r.score is not None and config.reserve_below is not None
           and r.score < config.reserve_below]
    if low:  # the pairs a user should look at first
        print(f"{len(low)} of {len(pairs)} maps score below {config.reserve_below:g} without ground truth "
              "(the 'score' column of pairs.tsv): look at these first")
    print(f"matched {len(pairs) - len(failed)} of {len(pairs)} pairs into {out}; {_throughput(len(pairs), processes, wall)}")
    print(f"wrote {out / 'pairs.tsv'}")
    for (x, y), error in failed:
        print(f"torch-fmaps match: error: {x} {y}: {cli_wording(error)}", file=sys.stderr)
    return 2 if failed else 0
