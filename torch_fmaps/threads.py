"""The process's thread budget, shared between stages that run side by side.

:func:`~torch_fmaps.match` runs independent stages (the two eigenbases, the safeguard's candidate
maps) in Python threads when the process may use several cores. torch's and the BLAS libraries'
thread counts are process-wide: two stages that each used every core would oversubscribe them
(on a 2-core machine two 5k-vertex bases took 1.6 s side by side with 2 threads each, 0.6 s with
1 each). :func:`split_threads` divides the budget among the stages for as long as they run, and a
stage that runs alone keeps the whole budget (one candidate's solve and ZoomOut: 2.9 s with one
thread, 1.7 s with two).

Importing this module does not import torch (the CLI's parser uses :func:`available_cores`).
"""

from __future__ import annotations

import contextlib
import os
from typing import Callable, Iterator, Sequence, TypeVar

T = TypeVar("T")
R = TypeVar("R")


def available_cores() -> int:
    """CPU cores this process may run on (its affinity mask, not the machine's count)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def thread_budget() -> int:
    """Threads this process's stages may use: torch's intra-op count (``torch.set_num_threads``,
    by default one per core), never more than the cores it may run on."""
    import torch

    return max(1, min(torch.get_num_threads(), available_cores()))


def limit_threads(threads: int):
    """Limit this process's torch and BLAS threads (the libraries loaded so far) to ``threads``.

    Returns:
        threadpoolctl's limits; ``.restore_original_limits()`` undoes the BLAS part.
    """
    import torch
    from threadpoolctl import threadpool_limits

    torch.set_num_threads(threads)
    # unlimited, numpy/scipy's BLAS threads fight the eigen-solver's small GEMMs (a 5k-vertex
    # basis took 20 s instead of 0.5 s on a busy 2-core machine)
    return threadpool_limits(limits=threads)


@contextlib.contextmanager
def split_threads(parts: int) -> Iterator[int]:
    """Give each of ``parts`` stages run side by side an equal share of :func:`thread_budget`.

    torch's and the BLAS libraries' thread counts are set to ``max(1, budget // parts)`` for the
    block (:func:`limit_threads`) and restored after it. Yields that share.
    """
    import torch

    before = torch.get_num_threads()
    share = max(1, thread_budget() // max(1, parts))
    limits = limit_threads(share)
    try:
        yield share
    finally:
        limits.restore_original_limits()
        torch.set_num_threads(before)


def each(fn: Callable[[T], R], items: Sequence[T], *, threads: bool = True) -> list[R]:
    """``[fn(item) for item in items]``, in one thread per item sharing the budget
    (:func:`split_threads`) when there are several, ``threads`` and this process may use more than
    one; else one after the other. For stages that spend their time in numpy, scipy and BLAS,
    which release the GIL. An exception of an earlier item's call is raised first, as run in turn.
    """
    if len(items) < 2 or not (threads and thread_budget() > 1):
        return [fn(item) for item in items]
    from concurrent.futures import ThreadPoolExecutor

    with split_threads(len(items)), ThreadPoolExecutor(max_workers=len(items)) as pool:
        futures = [pool.submit(fn, item) for item in items]
        return [future.result() for future in futures]


def both(fn: Callable[[T], R], x: T, y: T, *, threads: bool = True) -> tuple[R, R]:
    """``(fn(x), fn(y))`` by :func:`each`: the two shapes' stages side by side."""
    fx, fy = each(fn, (x, y), threads=threads)
    return fx, fy
