"""A ``torch.utils.data.Dataset`` of synthetic pairs made on the fly, with an on-disk cache.

Item ``i`` is the pair of seed ``seeds[i]``. With a ``cache_dir``, each pair is stored once as
``<cache_dir>/synthetic-v<version>-<config key>/<seed>.npz`` (written atomically, so ``DataLoader``
workers and parallel jobs can fill one cache concurrently) and spectral bases go through the
content-keyed cache of :class:`~torch_fmaps.spectral.SpectralBasis`.
"""

from __future__ import annotations

import os
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import torch
from torch.utils.data import Dataset

from ..cache import content_key, read_entry, require, write_entry
from ..mesh import TriangleMesh
from ..spectral import SpectralBasis
from .augment import DamageAugment, damage_pair
from .pairs import PairConfig, SyntheticPair, make_pair

#: Bumped whenever a cached pair would change for the same seed and configuration.
CACHE_VERSION = 4
#: Optional per-pair arrays (``None`` for the creatures), stored only when present.
_OPTIONAL = ("side_x", "side_y", "p2p_sym_yx")


def _pair_key(seed: int, config: PairConfig) -> str:
    return content_key("synthetic", CACHE_VERSION, config.key(), seed)


def _save_pair(path: Path, key: str, pair: SyntheticPair) -> None:
    optional = {name: getattr(pair, name).numpy() for name in _OPTIONAL if getattr(pair, name) is not None}
    write_entry(path, key, dict(
        verts_x=pair.x.verts.numpy(), faces_x=pair.x.faces.numpy(), verts_y=pair.y.verts.numpy(),
        faces_y=pair.y.faces.numpy(), p2p_yx=pair.p2p_yx.numpy(), face_yx=pair.face_yx.numpy(),
        bary_yx=pair.bary_yx.numpy(), seed=np.array(pair.seed), kind=np.array(pair.kind),
        edge_change=np.array([pair.edge_change_x, pair.edge_change_y]), **optional))


def _check_pair(z) -> None:
    n_x, n_y = z["verts_x"].shape[0], z["verts_y"].shape[0]
    require(z["verts_x"].shape == (n_x, 3) and z["verts_y"].shape == (n_y, 3), "vertex arrays of the wrong shape")
    require(bool(np.all(np.isfinite(z["verts_x"])) and np.all(np.isfinite(z["verts_y"]))), "non-finite vertices")
    for faces, n in ((z["faces_x"], n_x), (z["faces_y"], n_y)):
        require(faces.ndim == 2 and faces.shape[1] == 3 and faces.min() >= 0 and faces.max() < n,
                "faces outside their mesh")
    require(z["p2p_yx"].shape == (n_y,) and z["p2p_yx"].min() >= 0 and z["p2p_yx"].max() < n_x,
            "ground truth outside the meshes")


def _load_pair(path: Path, key: str) -> SyntheticPair | None:
    """The cached pair, or ``None`` (with a warning when the file exists but is unusable)."""
    z = read_entry(path, key, _check_pair, "synthetic")
    if z is None:
        return None
    seed = int(z["seed"])
    return SyntheticPair(
        x=TriangleMesh(torch.from_numpy(z["verts_x"]), torch.from_numpy(z["faces_x"]), name=f"synth{seed}_x"),
        y=TriangleMesh(torch.from_numpy(z["verts_y"]), torch.from_numpy(z["faces_y"]), name=f"synth{seed}_y"),
        p2p_yx=torch.from_numpy(z["p2p_yx"]), face_yx=torch.from_numpy(z["face_yx"]),
        bary_yx=torch.from_numpy(z["bary_yx"]), seed=seed, kind=str(z["kind"]),
        edge_change_x=float(z["edge_change"][0]), edge_change_y=float(z["edge_change"][1]),
        **{name: torch.from_numpy(z[name]) for name in _OPTIONAL if name in z})


def cached_pair(seed: int, config: PairConfig, cache_dir: str | os.PathLike | None) -> SyntheticPair:
    """:func:`make_pair` through the disk cache (no cache when ``cache_dir`` is ``None``)."""
    if cache_dir is None:
        return make_pair(seed, config)
    path = Path(cache_dir) / f"synthetic-v{CACHE_VERSION}-{config.key()}" / f"{seed}.npz"
    key = _pair_key(seed, config)
    pair = _load_pair(path, key)
    if pair is None:
        pair = make_pair(seed, config)
        _save_pair(path, key, pair)
    return pair


def _fill_one(args: tuple[int, PairConfig, str]) -> int:
    seed, config, cache_dir = args
    cached_pair(seed, config, cache_dir)
    return seed


class SyntheticPairDataset(Dataset):
    """Synthetic near-isometric pairs from a range of seeds.

    Each item is a dict:

    - ``"x"``, ``"y"``: :class:`~torch_fmaps.mesh.TriangleMesh` (``n_x`` and ``n_y`` vertices);
    - ``"p2p_yx"``: ``(n_y,)`` int64 ground-truth vertex of x for each vertex of y;
    - ``"face_yx"`` ``(n_y,)`` and ``"bary_yx"`` ``(n_y, 3)``: the ground-truth point on x;
    - ``"basis_x"``, ``"basis_y"``: :class:`~torch_fmaps.spectral.SpectralBasis` with ``k``
      eigenpairs (only when ``k`` is given);
    - ``"seed"``, ``"kind"``;
    - for the ``"human"`` family also ``"side_x"`` ``(n_x,)``, ``"side_y"`` ``(n_y,)`` (int8 body
      side: -1 left, 0 midline, +1 right) and ``"p2p_sym_yx"`` ``(n_y,)`` (the mirror ground
      truth, left and right swapped);
    - ``"damage"``: the augmentation kinds applied to x and y (``""``: none; always ``("", "")``
      without ``damage``).

    Use ``DataLoader(..., collate_fn=collate_pairs)``: meshes of different sizes do not stack.

    Args:
        seeds: the seeds, e.g. ``range(1000)``.
        config: how pairs are made.
        k: spectral basis size, or ``None`` for no bases.
        cache_dir: cache directory, or ``None`` to recompute every time.
        damage: damage augmentation (:func:`~torch_fmaps.synthetic.augment.damage_pair`, drawn
            once per seed, applied to the cached clean pair), or ``None`` for clean pairs.
    """

    def __init__(self, seeds: Sequence[int], config: PairConfig = PairConfig(), *, k: int | None = None,
                 cache_dir: str | os.PathLike | None = None, damage: DamageAugment | None = None) -> None:
        self.seeds = list(seeds)
        self.config = config
        self.k = k
        self.cache_dir = None if cache_dir is None else Path(cache_dir)
        self.damage = damage

    def __len__(self) -> int:
        return len(self.seeds)

    def pair(self, index: int) -> SyntheticPair:
        """The clean :class:`SyntheticPair` of item ``index`` (before any damage)."""
        return cached_pair(self.seeds[index], self.config, self.cache_dir)

    def __getitem__(self, index: int) -> dict[str, Any]:
        pair, damage = self.pair(index), ("", "")
        if self.damage is not None:
            pair, damage = damage_pair(pair, self.damage, self.seeds[index])
        item: dict[str, Any] = {"x": pair.x, "y": pair.y, "p2p_yx": pair.p2p_yx, "face_yx": pair.face_yx,
                                "bary_yx": pair.bary_yx, "seed": pair.seed, "kind": pair.kind, "damage": damage}
        item.update({name: getattr(pair, name) for name in _OPTIONAL if getattr(pair, name) is not None})
        if self.k is not None:
            spectral_dir = None if self.cache_dir is None else self.cache_dir / "spectral"
            item["basis_x"] = SpectralBasis.from_mesh(pair.x, self.k, cache_dir=spectral_dir)
            item["basis_y"] = SpectralBasis.from_mesh(pair.y, self.k, cache_dir=spectral_dir)
        return item

    def fill_cache(self, workers: int = 1) -> None:
        """Make every missing pair now, in ``workers`` processes (needs a ``cache_dir``)."""
        if self.cache_dir is None:
            raise ValueError("fill_cache needs a cache_dir; pass cache_dir= to the dataset.")
        jobs = [(s, self.config, str(self.cache_dir)) for s in self.seeds]
        if workers <= 1:
            for job in jobs:
                _fill_one(job)
            return
        with ProcessPoolExecutor(max_workers=workers) as pool:
            list(pool.map(_fill_one, jobs))


def collate_pairs(batch: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """``collate_fn`` for :class:`SyntheticPairDataset`: keep the items as a list."""
    return batch
