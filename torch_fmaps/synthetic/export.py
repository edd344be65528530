"""Export synthetic shapes in the TOSCA_r layout (what ``torch-fmaps synth`` writes).

Layout (that of the TOSCA_r benchmark, so every reader of it understands)::

    OUT_DIR/off/<class><i>.off     meshes, i = 0 .. poses-1
    OUT_DIR/corres/<class><i>.vts  ground truth: one 1-based vertex index per line; row r of
                                   two shapes of a class is the same point of the creature
    OUT_DIR/corres/<class><i>.sym.vts  humans only: the mirrored ground truth (row r: the vertex
                                   at the mirror image, left and right swapped, of row r's point)
    OUT_DIR/test_pairs.txt         tab-separated pairs of shape names, all pairs of each class
    OUT_DIR/synthetic.json         configuration, seeds, kinds and per-shape distortion
    OUT_DIR/contact_sheet.png      up to 16 shapes (optional)

A class is one creature (one seed); its name is the family and the seed in letters
(``humanoid_bd``: digits would run into the shape index). The rows of every ``.vts`` are the
vertices of shape 0 of the class: shape 0's file is ``1 .. n_0`` and shape ``i``'s holds the
vertex of shape ``i`` at each of those points (closest points in the rest frame).
"""

from __future__ import annotations

import json
import os
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from .._io import atomic_write
from ..mesh import TriangleMesh
from ..viz import contact_sheet
from .pairs import PairConfig, ground_truth, make_shapes


def class_name(seed: int, kind: str) -> str:
    """``"<kind>_<letters>"``: the seed written in base 26 with letters (0 -> ``a``, 27 -> ``bb``)."""
    letters = ""
    n = seed
    while True:
        letters = chr(ord("a") + n % 26) + letters
        n //= 26
        if n == 0:
            break
    return f"{kind}_{letters}"


def _write_text(path: Path, text: str) -> None:
    atomic_write(path, lambda fh: fh.write(text.encode()))


def export_creature(out_dir: str | os.PathLike, seed: int, config: PairConfig,
                    poses: int = 2) -> dict[str, Any]:
    """Write the ``poses`` shapes of one creature (meshes and ``.vts``); return its metadata."""
    out = Path(out_dir)
    creature, shapes = make_shapes(seed, poses, config)
    name = class_name(seed, creature.kind)
    reference = shapes[0]
    names = []
    for i, shape in enumerate(shapes):
        shape_name = f"{name}{i}"
        TriangleMesh(torch.from_numpy(shape.verts), torch.from_numpy(shape.faces),
                     name=shape_name).save(out / "off" / f"{shape_name}.off")
        rows = np.arange(len(reference.verts)) if i == 0 else ground_truth(shape, reference)[0]
        _write_text(out / "corres" / f"{shape_name}.vts", "".join(f"{r + 1}\n" for r in rows))
        if hasattr(shape, "body_rest"):  # a human: Anny's template is left-right symmetric
            from .human import human_mirror_p2p

            mirrored = human_mirror_p2p(shape, reference)
            _write_text(out / "corres" / f"{shape_name}.sym.vts", "".join(f"{r + 1}\n" for r in mirrored))
        names.append(shape_name)
    meta = {"seed": seed, "class": name, "kind": creature.kind, "shapes": names,
            "n_verts": [int(len(s.verts)) for s in shapes],
            "edge_change": [round(s.edge_change, 5) for s in shapes]}
    if hasattr(creature, "phenotype"):  # a human: its Anny phenotype parameters
        meta["phenotype"] = {k: round(v, 4) for k, v in creature.phenotype.items()}
    return meta


def _export_job(args: tuple[str, int, PairConfig, int]) -> dict[str, Any]:
    return export_creature(*args)


def export_dataset(out_dir: str | os.PathLike, n: int, seed: int = 0, n_verts: int = 5000, *,
                   poses: int = 2, pose_strength: float = 1.0, noise: float = 0.0,
                   anisotropic: bool = False, kinds: tuple[str, ...] | None = None,
                   shared_mesh: bool = False, config: PairConfig | None = None, workers: int = 1,
                   sheet: bool = True, progress: bool = True) -> Path:
    """Write ``n`` synthetic creatures (seeds ``seed .. seed + n - 1``) in the TOSCA_r layout.

    Args:
        out_dir: output directory (created).
        n: number of creatures (classes).
        seed: first seed.
        n_verts: nominal vertex count per mesh.
        poses: shapes per creature (>= 2); ``test_pairs.txt`` lists all pairs of each class.
        pose_strength, noise: see :class:`~torch_fmaps.synthetic.PairConfig`.
        anisotropic: keep the anisotropic triangles of decimation (``relax_iterations=0``).
        kinds: families, cycled over the seeds (default: the three creature families; add
            ``"human"`` for Anny bodies, which needs ``pip install -e ".[humans]"``).
        shared_mesh: give the shapes of each Anny class one connectivity
            (``PairConfig.human_shared_mesh``, as registrations to a template have).
        config: a full configuration; overrides ``n_verts``, ``pose_strength``, ``noise``,
            ``anisotropic``, ``kinds`` and ``shared_mesh``.
        workers: processes generating creatures in parallel.
        sheet: also write ``contact_sheet.png`` (the first shape of up to 16 creatures).
        progress: show a tqdm progress bar.

    Returns:
        ``out_dir`` as a :class:`~pathlib.Path`.
    """
    from tqdm.auto import tqdm

    if n < 1 or poses < 2:
        raise ValueError(f"need n >= 1 creatures and poses >= 2 shapes each, got n={n}, poses={poses}")
    if config is None:
        config = replace(PairConfig(), n_verts=n_verts, pose_strength=pose_strength, noise=noise)
        if kinds is not None:
            config = replace(config, kinds=tuple(kinds))
        if anisotropic:
            config = replace(config, relax_iterations=0)
        if shared_mesh:
            config = replace(config, human_shared_mesh=True)
    out = Path(out_dir)
    jobs = [(str(out), s, config, poses) for s in range(seed, seed + n)]
    bar = dict(total=n, desc="synth", unit="creature", disable=not progress)
    if workers <= 1:
        meta = [_export_job(j) for j in tqdm(jobs, **bar)]
    else:
        with ProcessPoolExecutor(max_workers=workers) as pool:
            meta = list(tqdm(pool.map(_export_job, jobs), **bar))
    lines = [f"{c['shapes'][i]}\t{c['shapes'][j]}\n" for c in meta
             for i in range(poses) for j in range(i + 1, poses)]
    _write_text(out / "test_pairs.txt", "".join(lines))
    _write_text(out / "synthetic.json", json.dumps({"config": asdict(config), "poses": poses,
                                                   "creatures": meta}, indent=1))
    if sheet:
        shown = meta[:16]
        meshes = []
        for c in shown:
            mesh = TriangleMesh.load(out / "off" / f"{c['shapes'][0]}.off")
            meshes.append((mesh.verts.numpy(), mesh.faces.numpy()))
        contact_sheet(meshes, out / "contact_sheet.png", titles=[c["class"] for c in shown])
    return out
