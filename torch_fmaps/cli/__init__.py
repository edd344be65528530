"""The ``torch-fmaps`` command line: ``info``, ``match``, ``demo``, ``eval``, ``synth``.

- :mod:`~torch_fmaps.cli.parser`: the options (no torch import: ``--help`` is instant).
- :mod:`~torch_fmaps.cli.commands`: what each command does; :mod:`~torch_fmaps.cli.batch`: many
  pairs (``eval``, ``match --pairs``) on :mod:`~torch_fmaps.cli.pairs`' worker processes or shards.
- :mod:`~torch_fmaps.cli.outputs`: output paths checked before any work.

Exit status: 0 done; 2 bad input or flags (one line on stderr, ``torch-fmaps CMD: error: ...``,
naming the fix); 130 interrupted (Ctrl-C).
"""

from __future__ import annotations

import contextlib
import logging
import os
import sys
import warnings
from typing import NoReturn, Sequence

from ..errors import TorchFmapsError
from .messages import cli_wording, one_line_repair_warnings
from .options import DEFAULT_DESCRIPTOR, DEMO_SEED
from .parser import build_parser

__all__ = ["main", "run", "build_parser", "DEFAULT_DESCRIPTOR", "DEMO_SEED"]

#: Exit status of an interrupted command (128 + SIGINT, as shells report it).
EXIT_INTERRUPTED = 130


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``torch-fmaps`` console script; returns the exit status."""
    args = build_parser().parse_args(argv)
    prefix = f"torch-fmaps {args.command}"
    try:
        with warnings.catch_warnings(), contextlib.ExitStack() as stack:
            one_line_repair_warnings(args.command)
            if getattr(args, "threads", None) is not None:
                if args.threads < 1:
                    raise TorchFmapsError(f"--threads must be at least 1, got {args.threads}.")
                from ..threads import limit_threads
                from .pairs import thread_env

                stack.enter_context(thread_env(args.threads))  # libraries loaded later, worker processes
                stack.callback(limit_threads(args.threads).restore_original_limits)  # those loaded now
            return int(args.func(args) or 0)
    except TorchFmapsError as exc:
        print(f"{prefix}: error: {cli_wording(str(exc))}", file=sys.stderr)
        return 2
    except OSError as exc:  # a disk full, a file vanished or a permission changed mid-run
        where = f" ({exc.filename})" if getattr(exc, "filename", None) else ""
        print(f"{prefix}: error: {exc.strerror or exc}{where}; check the paths and free space, then rerun.",
              file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"{prefix}: interrupted; files already written are complete, nothing is half-written.",
              file=sys.stderr)
        return EXIT_INTERRUPTED


def run() -> NoReturn:
    """The console script: :func:`main`, then the process ends without the interpreter's teardown.

    Once torch, scipy and a match are loaded, Python's exit frees millions of objects one by one
    and unloads the libraries, all of which the operating system does at once: after a cold 5k
    match it took 0.14-0.17 s with the last garbage collection skipped (:func:`gc.freeze`, stop
    32: 0.7-0.8 s before that), 0.05 s by ``os._exit`` (stop 35). Streams are flushed and logging
    shut down first; every file is written and closed, and every worker pool joined, before
    :func:`main` returns. An exception :func:`main` does not handle leaves the normal way, with its
    traceback. Only a process that is about to end calls this, never :func:`main`'s in-process
    callers (tests).
    """
    status = main()
    for stream in (sys.stdout, sys.stderr):
        stream.flush()
    logging.shutdown()
    os._exit(status)
