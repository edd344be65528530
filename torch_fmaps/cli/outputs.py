"""Output paths checked before any computation, so a bad ``--out`` fails in a second, not after it.

Every file the command line writes goes through :func:`torch_fmaps._io.atomic_write` (a temporary
file in the same folder, renamed into place), so the checks here are exactly what that needs: the
folder exists (or can be made), it is a folder, and a file can be created in it. Permissions are
probed by creating a file, not by ``os.access``: root passes ``os.access`` on a read-only mount or
an immutable folder, and then fails at the end.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Any

from ..errors import TorchFmapsError


class OutputError(TorchFmapsError):
    """An output path that cannot be written: a folder where a file is wanted, no permission, ..."""


def _probe_writable(folder: Path, flag: str, given: str) -> None:
    try:
        fd, probe = tempfile.mkstemp(prefix=".torch-fmaps-probe.", dir=folder)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise OutputError(f"{flag} {given}: cannot write in {folder} ({exc.strerror or exc}); "
                          f"choose a writable location for {flag}.") from exc


def _make_folder(folder: Path, flag: str, given: str) -> None:
    if folder.exists() and not folder.is_dir():
        raise OutputError(f"{flag} {given}: {folder} exists and is not a folder; choose another {flag}.")
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"{flag} {given}: cannot create the folder {folder} ({exc.strerror or exc}); "
                          f"choose a writable location for {flag}.") from exc


def check_output_file(given: str, flag: str) -> Path:
    """Check that ``given`` can be written as a file (its folder is created if missing).

    Raises:
        OutputError: ``given`` is a folder, or its folder cannot be created or written in.
    """
    path = Path(given)
    if path.is_dir():
        raise OutputError(f"{flag} {given} is a folder; give a file name, e.g. {path / 'map.txt'}.")
    folder = path.parent if str(path.parent) else Path(".")
    _make_folder(folder, flag, given)
    _probe_writable(folder, flag, given)
    return path


def check_output_dir(given: str, flag: str) -> Path:
    """Check that ``given`` is (or can be made) a folder that files can be written in.

    Raises:
        OutputError: ``given`` is a file, or cannot be created or written in.
    """
    folder = Path(given)
    _make_folder(folder, flag, given)
    _probe_writable(folder, flag, given)
    return folder


def check_distinct(paths: dict[str, Path]) -> None:
    """Refuse two outputs that name the same file (the second would overwrite the first).

    Args:
        paths: ``{flag: path}`` of the files a command will write.
    """
    seen: dict[Path, str] = {}
    for flag, path in paths.items():
        key = Path(os.path.abspath(path))
        if key in seen:
            raise OutputError(f"{seen[key]} and {flag} both name {path}; give them different files.")
        seen[key] = flag


def write_map(path: str | Path, p2p_yx) -> None:
    """Write a point map, one 0-based vertex of x per line (line j: vertex j of y), atomically."""
    from .._io import atomic_write

    text = "\n".join(str(int(i)) for i in p2p_yx.tolist()) + "\n"
    atomic_write(path, lambda fh: fh.write(text.encode()))


def write_table(path: Path, header: list[str], rows: list[list[Any]]) -> None:
    """A tab-separated table, written atomically."""
    from .._io import atomic_write

    text = "\n".join("\t".join(str(v) for v in row) for row in [header, *rows]) + "\n"
    atomic_write(path, lambda fh: fh.write(text.encode()))
