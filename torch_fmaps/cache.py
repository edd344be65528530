"""One on-disk cache for what is computed from meshes: bases, gradient operators, geodesics, synthetic pairs.

Every kind of entry goes through the same three steps, so none checks less than another:

- **where**: :func:`cache_root` (the ``cache_dir`` given, else ``$TORCH_FMAPS_CACHE``, else no disk
  cache), one ``.npz`` file per entry;
- **which**: :func:`content_key`, a hash of the kind, its format version, its settings and the
  arrays it is computed from; the key is stored inside the entry too;
- **trust**: :func:`read_entry` returns an entry only when it opens, holds the expected key and
  passes the kind's own check (shapes, finiteness, index ranges); anything else is reported once
  as a warning and recomputed, never used. :func:`write_entry` writes atomically (a temporary
  file renamed into place), so a crash never leaves half an entry.
"""

from __future__ import annotations

import hashlib
import os
import warnings
from collections.abc import Callable, Mapping
from pathlib import Path

import numpy as np

from ._io import atomic_write

#: Environment variable naming the default cache folder (opt-in: unset means no disk cache).
CACHE_ENV = "TORCH_FMAPS_CACHE"

#: A kind's own check of an entry's arrays; it raises (any exception) when they are unusable.
EntryCheck = Callable[[Mapping[str, np.ndarray]], None]


def cache_root(cache_dir: str | os.PathLike | None) -> Path | None:
    """The cache folder: ``cache_dir``, else ``$TORCH_FMAPS_CACHE``, else ``None`` (no disk cache)."""
    if cache_dir is None:
        cache_dir = os.environ.get(CACHE_ENV) or None
    return None if cache_dir is None else Path(cache_dir)


def content_key(kind: str, version: int, *parts: np.ndarray | str | int | float | None) -> str:
    """32 hex digits identifying an entry: its kind, format version, settings and input arrays.

    Arrays are hashed by dtype, shape and bytes (so ``(n, 3)`` and ``(3, n)`` differ); other parts
    by their text; ``None`` is a part of its own.
    """
    h = hashlib.sha256(f"{kind}|v{version}".encode())
    for part in parts:
        if isinstance(part, np.ndarray):
            array = np.ascontiguousarray(part)
            h.update(f"|{array.dtype.str}{array.shape}|".encode())
            h.update(array.tobytes())
        else:
            h.update(f"|{part!r}".encode())
    return h.hexdigest()[:32]


def read_entry(path: Path | None, key: str, check: EntryCheck, what: str) -> dict[str, np.ndarray] | None:
    """The arrays of the entry at ``path``, or ``None`` when it is absent or cannot be trusted.

    Args:
        path: the entry's file (``None``: no disk cache).
        key: the :func:`content_key` it must hold.
        check: the kind's own check of the arrays (raises when they are unusable).
        what: the kind's name for the warning ("spectral", "geodesic", ...).
    """
    if path is None or not path.is_file():
        return None
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {name: z[name] for name in z.files}
        if str(arrays.pop("key", "")) != key:
            raise ValueError("its key does not match the input")
        check(arrays)
        return arrays
    except Exception as exc:  # any unreadable entry is recomputed, never trusted
        warnings.warn(f"{what} cache entry {path} is corrupt ({exc}); recomputing it.", stacklevel=3)
        return None


def write_entry(path: Path | None, key: str, arrays: Mapping[str, np.ndarray]) -> None:
    """Write an entry (its ``key`` and ``arrays``) atomically; nothing when ``path`` is ``None``."""
    if path is None:
        return
    atomic_write(path, lambda fh: np.savez(fh, key=np.array(key), **arrays))


def require(condition: bool, problem: str) -> None:
    """For entry checks: raise ``ValueError(problem)`` unless ``condition``."""
    if not condition:
        raise ValueError(problem)
