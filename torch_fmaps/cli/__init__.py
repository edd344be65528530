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
import gc
import sys
import warnings
from typing import Sequence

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


def run() -> int:
    """The console script: :func:`main`, then the interpreter's exit without its last garbage
    collection. Once torch, scipy and a match are loaded, that collection walks millions of
    objects that the exit frees anyway; frozen (:func:`gc.freeze`), they are skipped (a process
    that only imports the package exits in 0.3 s instead of 0.7-0.8; a cold 5k pair, median of 6
    alternating runs on this project's loaded 2-core machine, 8.30 -> 7.97 s). Files and streams
    are closed and flushed as before; only a process that is about to end calls this, never
    :func:`main`'s in-process callers (tests), whose objects must stay collectable.
    """
    status = main()
    gc.freeze()
    return status
