"""Many pairs on every core: worker processes on one machine, shards across ``torchrun`` processes.

Work comes in *groups* (the pairs that share a source shape, so a worker computes that shape's
geodesics and basis once) and results go back in the groups' order, whoever computed them: the
merged results are those of one process, bit for bit, because every process runs each pair with
the same thread settings.

- One machine: :func:`run_groups` with ``workers > 1`` starts that many spawned processes (torch,
  BLAS and OpenMP limited to ``threads`` each), which ignore Ctrl-C: the parent gets it, stops them
  and exits with one line.
- ``torchrun --nproc-per-node N ...`` (any number of machines): :func:`sharded` gives rank ``r``
  the groups ``r, r + world, ...`` and gathers every rank's results on all ranks with
  ``torch.distributed`` (gloo), as training does; rank 0 prints and writes the shared outputs.
"""

from __future__ import annotations

import contextlib
import os
import signal
from collections.abc import Callable, Iterator, Sequence
from datetime import timedelta
from typing import Any, TypeVar

from ..threads import limit_threads

T = TypeVar("T")
R = TypeVar("R")

#: How long a rank waits for the slowest one before giving up (the gloo default, 30 min, is
#: shorter than a large evaluation).
GATHER_TIMEOUT = timedelta(hours=24)


#: Environment variables that set the thread pools of OpenMP and the BLAS libraries when they load.
THREAD_ENV = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


def _set_thread_env(threads: int) -> None:
    os.environ.update({name: str(threads) for name in THREAD_ENV})


@contextlib.contextmanager
def thread_env(threads: int) -> Iterator[None]:
    """Set :data:`THREAD_ENV` to ``threads`` while the block runs (restored after).

    threadpoolctl limits only the libraries already loaded; scipy's own OpenBLAS loads later, with
    as many threads as cores, and in one process per core that doubled the time of every sparse
    solve. Worker processes spawned inside the block, and libraries loaded in it, start limited.
    """
    saved = {name: os.environ.get(name) for name in THREAD_ENV}
    _set_thread_env(threads)
    try:
        yield
    finally:
        for name, value in saved.items():
            if value is None:
                os.environ.pop(name, None)
            else:
                os.environ[name] = value


def _init_worker(threads: int, setup: Callable[..., None] | None, setup_args: tuple) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent handles Ctrl-C and stops the pool
    os.environ["TQDM_DISABLE"] = "1"  # the parent's bar counts the pairs; workers' own bars would interleave
    _set_thread_env(threads)  # libraries this worker loads later
    limit_threads(threads)  # those loaded already
    if setup is not None:
        setup(*setup_args)


def run_groups(work: Callable[[T], R], groups: Sequence[T], *, workers: int, threads: int,
               setup: Callable[..., None] | None = None, setup_args: tuple = (),
               sizes: Sequence[int] | None = None, desc: str = "pairs", progress: bool = True) -> list[R]:
    """``[work(g) for g in groups]``, in ``workers`` processes when ``workers > 1``.

    Args:
        work: a module-level function (it is pickled by name); it runs after ``setup``.
        groups: the work items; results come back in this order.
        workers: processes; ``<= 1`` runs here, in this process (``setup`` called here too).
        threads: torch/BLAS threads of each worker process.
        setup: called once per process with ``setup_args`` before any work (load a model, ...).
        sizes: pairs per group, for the progress bar (default 1 each).
        desc: progress bar label.
    """
    from tqdm.auto import tqdm

    sizes = list(sizes) if sizes is not None else [1] * len(groups)
    bar = tqdm(total=sum(sizes), desc=desc, unit="pair", disable=not progress)
    results: list[Any] = [None] * len(groups)
    try:
        if workers <= 1 or len(groups) <= 1:
            if setup is not None:
                setup(*setup_args)
            for i, group in enumerate(groups):
                results[i] = work(group)
                bar.update(sizes[i])
            return results
        import multiprocessing as mp

        pool = mp.get_context("spawn").Pool(min(workers, len(groups)), initializer=_init_worker,
                                            initargs=(threads, setup, setup_args))
        try:
            for i, result in pool.imap_unordered(_indexed, [(work, i, g) for i, g in enumerate(groups)]):
                results[i] = result
                bar.update(sizes[i])
        except BaseException:
            pool.terminate()  # on Ctrl-C or an error: no orphaned workers
            raise
        else:
            pool.close()  # let the workers exit on their own (terminating them leaks their semaphores)
        finally:
            pool.join()
        return results
    finally:
        bar.close()


def _indexed(job: tuple[Callable[[Any], Any], int, Any]) -> tuple[int, Any]:
    work, i, group = job
    return i, work(group)


def world() -> tuple[int, int]:
    """``(rank, world size)`` of this process under ``torchrun`` (``(0, 1)`` otherwise)."""
    return int(os.environ.get("RANK", "0")), int(os.environ.get("WORLD_SIZE", "1"))


def sharded(run: Callable[[list[T]], list[R]], groups: Sequence[T]) -> list[R]:
    """``run(groups)``, split across the ``torchrun`` processes and merged in ``groups``' order.

    Each rank runs its share (groups ``rank, rank + world, ...``); every rank returns the merged
    list of all results. Without ``torchrun`` (world size 1) this is ``run(list(groups))``.
    """
    rank, size = world()
    if size <= 1:
        return run(list(groups))
    import torch.distributed as dist

    ready = dist.is_initialized()
    if not ready:
        dist.init_process_group("gloo", timeout=GATHER_TIMEOUT)
    try:
        mine = list(range(rank, len(groups), size))
        local = run([groups[i] for i in mine])
        gathered: list[Any] = [None] * size
        dist.all_gather_object(gathered, (mine, local))
    finally:
        if not ready:
            dist.destroy_process_group()
    merged: list[Any] = [None] * len(groups)
    for indices, results in gathered:
        for i, result in zip(indices, results):
            merged[i] = result
    return merged
