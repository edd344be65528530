"""Unsupervised training of the descriptor network on synthetic near-isometric pairs.

    python -m train.unsupervised --config train/configs/default.yaml --out runs/default
    python -m train.unsupervised --config train/configs/default.yaml --out runs/default --resume
    torchrun --nproc_per_node 2 -m train.unsupervised --config ... --out ...   # DDP, gloo on CPU

By default no ground truth enters the loss: orthogonality and bijectivity of the two maps of a
bidirectional CommutativeFMapLayer, Laplacian commutativity, and the coupling of the maps with the
soft point map of the features. With ``loss.fmap_supervision`` and/or ``loss.soft_correspondence``
above 0 the generator's own ground truth is used too (losses.SupervisedObjective: the map against
the ground truth's functional map, the features' soft map against the true vertices), which tells
left from right. Ground truth of held-out synthetic pairs gives the validation (mean geodesic
error, and the limb-swap rate of families with side labels). Checkpoints (model, optimiser, RNG states, history) are written atomically every
``checkpoint_every`` steps and when the wall-clock budget runs out; ``--resume`` continues exactly.
Real meshes are never read.
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import os
import random
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.distributed as dist
from torch.utils.data import ConcatDataset, Dataset

try:
    import yaml
except ImportError as exc:  # the package does not need it; training does
    raise SystemExit('train/: the training configs are YAML; install the extra: pip install -e ".[train]"') from exc

from torch_fmaps._io import atomic_write
from torch_fmaps.errors import CheckpointError
from torch_fmaps.fmap import CommutativeFMapLayer
from torch_fmaps.losses import SUPERVISED_KEYS, SupervisedObjective, UnsupervisedObjective
from torch_fmaps.metrics import geodesic_errors, side_swap_rate
from torch_fmaps.nn.model import DescriptorModel, ModelConfig, TrainedWith
from torch_fmaps.pointwise import fmap_to_p2p
from torch_fmaps.synthetic import PairConfig
from torch_fmaps.synthetic.augment import DamageAugment
from torch_fmaps.synthetic.dataset import SyntheticPairDataset

TRAIN_STATE_FORMAT = "torch_fmaps.train_state"


# ------------------------------------------------------------------ config
def load_config(path: str | os.PathLike, overrides: dict[str, Any] | None = None) -> dict[str, Any]:
    """Read a YAML config; ``overrides`` are ``section.key`` → value."""
    with open(path) as fh:
        cfg = yaml.safe_load(fh)
    for dotted, value in (overrides or {}).items():
        section, key = dotted.split(".")
        cfg[section][key] = value
    return cfg


def _seeds(spec: list[int]) -> range:
    lo, hi = spec
    return range(lo, hi)


def pair_config(dc: dict[str, Any]) -> PairConfig:
    """The synthetic-pair settings of a ``data`` section: ``n_verts`` and, optionally, the
    vertex-count ``n_verts_jitter``, the family cycle ``kinds`` (a family listed twice is drawn
    twice as often), the ``[lo, hi]`` vertex counts ``human_n_verts`` of the human family and its
    phenotype noise ``human_noise`` (two people of related build in a pair)."""
    pc = replace(PairConfig(), n_verts=int(dc["n_verts"]))
    if "n_verts_jitter" in dc:
        pc = replace(pc, n_verts_jitter=float(dc["n_verts_jitter"]))
    if "kinds" in dc:
        pc = replace(pc, kinds=tuple(dc["kinds"]))
    if "human_n_verts" in dc:
        lo, hi = dc["human_n_verts"]
        pc = replace(pc, human_n_verts=(int(lo), int(hi)))
    if "human_noise" in dc:
        pc = replace(pc, human_noise=float(dc["human_noise"]))
    return pc


def damage_config(dc: dict[str, Any]) -> DamageAugment | None:
    """The damage augmentation of a ``data`` section's optional ``damage`` mapping (``p``, the
    probability per side, and ``kinds``; :class:`~torch_fmaps.synthetic.augment.DamageAugment`),
    or ``None`` (clean pairs)."""
    spec = dc.get("damage")
    if not spec:
        return None
    return DamageAugment(p=float(spec.get("p", 0.5)), kinds=tuple(spec.get("kinds", DamageAugment.kinds)))


class Labelled(Dataset):
    """A pair set whose items' family reads ``<family>_<label>`` in the validation tables, so that
    the sets of ``data.also`` are told apart (one person against two people, say)."""

    def __init__(self, dataset: Dataset, label: str):
        self.dataset, self.label = dataset, label

    def __len__(self) -> int:
        return len(self.dataset)

    def __getitem__(self, i: int) -> dict[str, Any]:
        item = dict(self.dataset[i])
        item["kind"] = f"{item['kind']}_{self.label}"
        return item


def _pair_sets(dc: dict[str, Any], k_basis: int) -> tuple[Dataset, Dataset]:
    """The training and validation pairs of one data mapping (see :func:`datasets`)."""
    cache_dir = Path(dc["cache_dir"]).expanduser()
    pair_cfg, damage = pair_config(dc), damage_config(dc)
    train_set: Dataset = SyntheticPairDataset(_seeds(dc["train_seeds"]), pair_cfg, k=k_basis,
                                              cache_dir=cache_dir, damage=damage)
    val_set: Dataset = SyntheticPairDataset(_seeds(dc["val_seeds"]), pair_cfg, k=k_basis, cache_dir=cache_dir)
    if dc.get("val_damage"):
        if damage is None:
            raise ValueError("data.val_damage needs data.damage (the kinds to damage the validation pairs with).")
        val_set = ConcatDataset([val_set, SyntheticPairDataset(
            _seeds(dc["val_seeds"]), pair_cfg, k=k_basis, cache_dir=cache_dir, damage=replace(damage, p=1.0))])
    if dc.get("label"):
        train_set, val_set = Labelled(train_set, str(dc["label"])), Labelled(val_set, str(dc["label"]))
    return train_set, val_set


def data_sections(cfg: dict[str, Any]) -> list[dict[str, Any]]:
    """The ``data`` section and one mapping per entry of its optional ``data.also`` list: each
    entry overrides keys of ``data`` (its own ``train_seeds``, ``val_seeds``, ``human_noise``,
    ``kinds``, ``label`` ...) to add another set of pairs to the same run."""
    dc = {k: v for k, v in cfg["data"].items() if k != "also"}
    extra = cfg["data"].get("also") or []
    if not isinstance(extra, list) or not all(isinstance(e, dict) for e in extra):
        raise ValueError("data.also must be a list of mappings, each overriding keys of data "
                         "(e.g. [{human_noise: 0.0, train_seeds: [300000, 300100], label: one}]).")
    return [dc] + [{**dc, "label": None, **e} for e in extra]


def datasets(cfg: dict[str, Any]) -> tuple[Dataset, Dataset]:
    """The training and validation pairs of a run. With ``data.damage``, training pairs are
    augmented; with ``data.val_damage: true`` too, the validation set is the clean pairs followed
    by the same seeds with both sides damaged (``p = 1``), so a model is chosen by both. With
    ``data.also`` (:func:`data_sections`), the sets of every mapping are concatenated."""
    k_basis = max(int(cfg["model"]["k_diffusion"]), int(cfg["layer"]["k"]))
    sets = [_pair_sets(dc, k_basis) for dc in data_sections(cfg)]
    if len(sets) == 1:
        return sets[0]
    return ConcatDataset([t for t, _ in sets]), ConcatDataset([v for _, v in sets])


def learning_rate(tc: dict[str, Any], step: int) -> float:
    """Learning rate for optimiser step ``step`` (0-based): constant ``lr``, or with
    ``lr_schedule: cosine`` a linear warm-up over ``warmup`` steps then a cosine decay to
    ``lr_min_factor · lr`` at ``steps``. A function of the step alone, so resume stays exact."""
    lr = float(tc["lr"])
    if tc.get("lr_schedule", "constant") != "cosine":
        return lr
    warmup, total = int(tc.get("warmup", 0)), int(tc["steps"])
    if step < warmup:
        return lr * (step + 1) / warmup
    t = min(1.0, (step - warmup) / max(1, total - warmup))
    floor = float(tc.get("lr_min_factor", 0.05))
    return lr * (floor + (1 - floor) * 0.5 * (1 + np.cos(np.pi * t)))


# ------------------------------------------------------------------ the model in training
class PairModel(torch.nn.Module):
    """Descriptors of both shapes in one forward (one DDP forward per backward)."""

    def __init__(self, model: DescriptorModel):
        super().__init__()
        self.model = model

    def forward(self, ops_x, ops_y) -> tuple[torch.Tensor, torch.Tensor]:
        return self.model(ops_x), self.model(ops_y)


def Objective(cfg: dict[str, Any]) -> UnsupervisedObjective | SupervisedObjective:
    """The loss of the ``loss`` section of a config: unsupervised unless a ground-truth weight
    (``fmap_supervision``, ``soft_correspondence``) is above 0."""
    lc = dict(cfg["loss"])
    if any(float(lc.get(key, 0.0)) > 0 for key in SUPERVISED_KEYS[:2]):
        return SupervisedObjective(**lc)
    return UnsupervisedObjective(**{k: v for k, v in lc.items() if k not in SUPERVISED_KEYS})


def make_layer(cfg: dict[str, Any]) -> CommutativeFMapLayer:
    """The bidirectional layer of the config's ``layer`` section (``k``, ``solver`` and EnergyConfig
    fields; the missing ones are the matching pipeline's, torch_fmaps.fmap.MATCHING_ENERGY)."""
    return TrainedWith.from_training_config(cfg).layer()


# ------------------------------------------------------------------ state
def _rng_state() -> dict[str, Any]:
    return {"python": random.getstate(), "numpy": np.random.get_state(), "torch": torch.get_rng_state()}


def _set_rng_state(state: dict[str, Any]) -> None:
    random.setstate(state["python"])
    np.random.set_state(state["numpy"])
    torch.set_rng_state(state["torch"])


def save_state(path: Path, model: DescriptorModel, optimiser, step: int, history: list[dict], cfg: dict) -> None:
    payload = {"format": TRAIN_STATE_FORMAT, "step": step, "model": model.checkpoint(),
               "optimiser": optimiser.state_dict(), "rng": _rng_state(), "history": history, "config": cfg}

    def write(fh):
        buf = io.BytesIO()
        torch.save(payload, buf)
        fh.write(buf.getvalue())

    atomic_write(path, write)


def load_state(path: Path) -> dict[str, Any]:
    try:
        payload = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as exc:
        raise CheckpointError(f"{path}: unreadable training state ({type(exc).__name__}); the file is "
                              "corrupt -- delete it to start over.") from None
    if not isinstance(payload, dict) or payload.get("format") != TRAIN_STATE_FORMAT:
        raise CheckpointError(f"{path}: not a torch_fmaps training state; delete it or pick another --out.")
    return payload


# ------------------------------------------------------------------ steps
def pair_step(item: dict[str, Any], pair_model: torch.nn.Module, layer: CommutativeFMapLayer,
              objective: Objective, model: DescriptorModel, k_fmap: int, cache_dir) -> tuple[torch.Tensor, dict, torch.Tensor]:
    """Loss of one pair and its map ``C_xy``."""
    ops_x = model.operators(item["x"], item["basis_x"], cache_dir)
    ops_y = model.operators(item["y"], item["basis_y"], cache_dir)
    feat_x, feat_y = pair_model(ops_x, ops_y)
    bx = item["basis_x"].truncate(k_fmap).to(dtype=feat_x.dtype)
    by = item["basis_y"].truncate(k_fmap).to(dtype=feat_x.dtype)
    C_xy, C_yx, _ = layer(feat_x, feat_y, bx, by, mesh_x=item["x"], mesh_y=item["y"])
    supervised = {"p2p_yx": item["p2p_yx"]} if isinstance(objective, SupervisedObjective) else {}
    loss, terms = objective(C_xy, C_yx, feat_x, feat_y, bx, by, item["x"].faces, item["y"].faces, **supervised)
    return loss, terms, C_xy.detach()


def validation_points(n_y: int, n_points: int, seed: int) -> torch.Tensor:
    """``(g,)`` the vertices of y whose geodesic errors are measured: all (``n_points`` 0 or at
    least ``n_y``) or ``n_points`` drawn without replacement, fixed by the pair's ``seed``."""
    if n_points <= 0 or n_points >= n_y:
        return torch.arange(n_y)
    return torch.randperm(n_y, generator=torch.Generator().manual_seed(seed))[:n_points].sort().values


def validation_map(item: dict[str, Any], model: DescriptorModel, layer: CommutativeFMapLayer, k_fmap: int,
                   cache_dir, mode: str) -> torch.Tensor:
    """``(n_y,)`` the point map of a validation pair: ``"layer"``, the training layer's map at
    ``k_fmap`` (no refinement), or ``"match"``, the inference pipeline (``torch_fmaps.match`` with
    the model and the default MatchConfig: k = 100, orientation term, ZoomOut)."""
    if mode == "match":
        from torch_fmaps.pipeline import match

        return match(item["x"], item["y"], descriptor=model, cache_dir=str(cache_dir)).p2p_yx
    if mode != "layer":
        raise ValueError(f"train.val_mode={mode!r}: use 'layer' (the training layer) or 'match' (the pipeline).")
    ops_x = model.operators(item["x"], item["basis_x"], cache_dir)
    ops_y = model.operators(item["y"], item["basis_y"], cache_dir)
    feat_x, feat_y = model(ops_x), model(ops_y)
    bx, by = item["basis_x"].truncate(k_fmap), item["basis_y"].truncate(k_fmap)
    C_xy = layer(feat_x.double(), feat_y.double(), bx, by, mesh_x=item["x"], mesh_y=item["y"]).C_xy
    return fmap_to_p2p(C_xy, bx, by)


@torch.no_grad()
def validate(dataset: Dataset, model: DescriptorModel, layer: CommutativeFMapLayer, k_fmap: int,
             cache_dir, per_kind: dict[str, list[float]] | None = None, *, mode: str = "layer",
             n_points: int = 0, swaps: dict[str, list[float]] | None = None) -> float:
    """Mean geodesic error ×100 of the point maps (:func:`validation_map`) on held-out synthetic pairs.

    With ``per_kind`` (a dict), each pair's error ×100 is also appended under its family
    (``<family>_damaged`` for a pair with damage); with ``swaps``, each pair whose family has
    per-vertex side labels (``side_x``, ``side_y``: +1 / -1 on lateral body parts, 0 elsewhere)
    appends its limb-swap rate ×100
    (:func:`~torch_fmaps.metrics.side_swap_rate`). ``n_points`` > 0 measures the error on that many
    fixed random vertices of y instead of all (the geodesics cost ~0.5 ms per vertex).
    """
    model.eval()
    errors = []
    for i in range(len(dataset)):
        item = dataset[i]
        p2p = validation_map(item, model, layer, k_fmap, cache_dir, mode)
        gt_y = validation_points(item["y"].n_verts, n_points, int(item["seed"]))
        errors.append(geodesic_errors(p2p, item["x"], item["p2p_yx"][gt_y], gt_y).mean())
        kind = item["kind"] + ("_damaged" if any(item.get("damage", ())) else "")
        if per_kind is not None:
            per_kind.setdefault(kind, []).append(100.0 * float(errors[-1]))
        if swaps is not None and item.get("side_x") is not None:
            swaps.setdefault(kind, []).append(100.0 * side_swap_rate(p2p, item["side_x"], item["side_y"]))
    model.train()
    return 100.0 * float(torch.stack(errors).mean())


def validation_entry(val_set: Dataset, model: DescriptorModel, layer: CommutativeFMapLayer,
                     k_fmap: int, cache_dir: Path, tc: dict[str, Any], step: int, history: list[dict],
                     out: Path, cfg: dict[str, Any], write=print) -> dict[str, Any]:
    """Validate at ``step``, append the entry to ``history`` and keep ``model_best.pt`` (lowest
    mean validation error so far; limb swaps count through the error they cause)."""
    per_kind: dict[str, list[float]] = {}
    swaps: dict[str, list[float]] = {}
    error = validate(val_set, model, layer, k_fmap, cache_dir / "ops", per_kind, swaps=swaps,
                     mode=tc.get("val_mode", "layer"), n_points=int(tc.get("val_points", 0)))
    entry = {"step": step, "val_error": error}
    entry.update({f"val_error_{k}": float(np.mean(v)) for k, v in sorted(per_kind.items())})
    entry.update({f"val_swap_{k}": float(np.mean(v)) for k, v in sorted(swaps.items())})
    previous = [h["val_error"] for h in history if "val_error" in h]
    history.append(entry)
    write(f"step {step}: validation error x100 {error:.2f} ("
          + ", ".join(f"{k} {np.mean(v):.2f}" for k, v in sorted(per_kind.items())) + ")"
          + "".join(f"; {k} limb swaps {np.mean(v):.1f} %" for k, v in sorted(swaps.items())))
    if not previous or error < min(previous):  # best synthetic validation so far
        model.save(out / "model_best.pt", meta={"config": cfg, "step": step, "val": entry})
    return entry


def fill_caches(cfg: dict[str, Any], progress: bool = True) -> None:
    """Make the pairs, bases and network operators of a run, the first epoch's in the reverse of the
    order the training reads them (then the validation pairs): run beside the training process,
    the two meet halfway instead of making the same pairs one after the other."""
    from tqdm.auto import tqdm

    cache_dir = Path(cfg["data"]["cache_dir"]).expanduser()
    model = DescriptorModel(ModelConfig(**cfg["model"]))
    train_set, val_set = datasets(cfg)
    order = np.random.default_rng(int(cfg["train"]["seed"])).permutation(len(train_set))  # epoch 0
    jobs = [(train_set, int(i)) for i in order[::-1]] + [(val_set, i) for i in range(len(val_set))]
    for dataset, i in tqdm(jobs, desc="fill", unit="pair", disable=not progress):
        item = dataset[i]
        model.operators(item["x"], item["basis_x"], cache_dir / "ops")
        model.operators(item["y"], item["basis_y"], cache_dir / "ops")


def plot_history(history: list[dict], path: Path) -> None:
    from matplotlib.figure import Figure

    from torch_fmaps.viz import save_png

    steps = [h["step"] for h in history if "loss" in h]
    swap_kinds = sorted({k[len("val_swap_"):] for h in history for k in h if k.startswith("val_swap_")})
    fig = Figure(figsize=(15 if swap_kinds else 10, 3.6))
    axes = fig.subplots(1, 3 if swap_kinds else 2)
    axes[0].plot(steps, [h["loss"] for h in history if "loss" in h], lw=0.6, alpha=0.5, label="loss")
    if len(steps) > 20:
        w = max(5, len(steps) // 50)
        sm = np.convolve([h["loss"] for h in history if "loss" in h], np.ones(w) / w, mode="valid")
        axes[0].plot(steps[w - 1:], sm, lw=1.5, label=f"running mean ({w})")
    axes[0].set_yscale("log")
    axes[0].set_xlabel("step")
    axes[0].set_title("training loss")
    axes[0].legend()
    val = [(h["step"], h["val_error"]) for h in history if "val_error" in h]
    if val:
        axes[1].plot(*zip(*val), marker="o", label="all")
        kinds = sorted({k[len("val_error_"):] for h in history for k in h if k.startswith("val_error_")})
        for kind in kinds:
            pts = [(h["step"], h[f"val_error_{kind}"]) for h in history if f"val_error_{kind}" in h]
            axes[1].plot(*zip(*pts), marker=".", lw=0.8, label=kind)
        if kinds:
            axes[1].legend()
    axes[1].set_xlabel("step")
    axes[1].set_title("validation: mean geodesic error x100")
    for kind in swap_kinds:
        pts = [(h["step"], h[f"val_swap_{kind}"]) for h in history if f"val_swap_{kind}" in h]
        axes[2].plot(*zip(*pts), marker="o", label=kind)
    if swap_kinds:
        axes[2].set_xlabel("step")
        axes[2].set_title("validation: limb-swap rate (% of lateral vertices of y)")
        axes[2].legend()
    fig.tight_layout()
    save_png(fig, path, 110)


# ------------------------------------------------------------------ main loop
def train(cfg: dict[str, Any], out: Path, *, resume: bool = False, budget_minutes: float | None = None,
          progress: bool = True, threads: int | None = None) -> dict[str, Any]:
    """Train (or continue) a run in ``out``; returns the final summary."""
    distributed = int(os.environ.get("WORLD_SIZE", "1")) > 1
    if distributed and not dist.is_initialized():
        dist.init_process_group("gloo")
    rank = dist.get_rank() if distributed else 0
    world = dist.get_world_size() if distributed else 1
    main_rank = rank == 0
    # one process per core by default: torch's thread pool degrades badly on a busy machine
    torch.set_num_threads(threads or max(1, (os.cpu_count() or 1) // world))

    tc, dc = cfg["train"], cfg["data"]
    seed = int(tc["seed"])
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)
    out.mkdir(parents=True, exist_ok=True)
    cache_dir = Path(dc["cache_dir"]).expanduser()
    train_set, val_set = datasets(cfg)

    model = DescriptorModel(ModelConfig(**cfg["model"]))
    model.trained_with = TrainedWith.from_training_config(cfg)  # saved with every checkpoint, read by adapt
    optimiser = torch.optim.Adam(model.parameters(), lr=float(tc["lr"]))
    history: list[dict] = []
    start = 0
    state_path = out / "state.pt"
    if resume and state_path.exists():
        state = load_state(state_path)
        model.load_state_dict(DescriptorModel.from_checkpoint(state["model"], str(state_path)).state_dict())
        optimiser.load_state_dict(state["optimiser"])
        _set_rng_state(state["rng"])
        history, start = state["history"], int(state["step"])
        if main_rank:
            print(f"resumed {state_path} at step {start}")
    elif tc.get("init_from"):
        # fine-tuning: start from a trained model's weights (same architecture), fresh optimiser
        init = DescriptorModel.load(Path(tc["init_from"]).expanduser())
        if init.config != model.config:
            raise ValueError(f"train.init_from {tc['init_from']}: its model config {init.config} differs "
                             f"from this run's {model.config}; use the same model section.")
        model.load_state_dict(init.state_dict())
    pair_model: torch.nn.Module = PairModel(model)
    if distributed:
        pair_model = torch.nn.parallel.DistributedDataParallel(pair_model)
    layer = model.trained_with.layer()  # the record's layer: what adapt rebuilds from the checkpoint
    objective = Objective(cfg)
    k_fmap = model.trained_with.k
    steps = int(tc["steps"])
    t_start = time.perf_counter()
    from tqdm.auto import tqdm

    bar = tqdm(total=steps, initial=start, desc="train", unit="step", disable=not (progress and main_rank))
    step = start
    if main_rank and start == 0 and tc.get("val_at_start", False):  # the initial (e.g. init_from) model
        validation_entry(val_set, model, layer, k_fmap, cache_dir, tc, 0, history, out, cfg, bar.write)
    stopped_early = False
    while step < steps:
        epoch, pos = divmod(step * world + rank, len(train_set))
        order = np.random.default_rng(seed + epoch).permutation(len(train_set))
        item = train_set[int(order[pos])]
        t0 = time.perf_counter()
        for group in optimiser.param_groups:
            group["lr"] = learning_rate(tc, step)
        loss, terms, _ = pair_step(item, pair_model, layer, objective, model, k_fmap, cache_dir / "ops")
        optimiser.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), float(tc.get("clip", 1.0)))
        optimiser.step()
        step += 1
        if main_rank:
            history.append({"step": step, "loss": float(loss.detach()), **terms, "seconds": time.perf_counter() - t0})
            bar.update(1)
            bar.set_postfix(loss=f"{float(loss.detach()):.4g}")
        over_budget = budget_minutes is not None and (time.perf_counter() - t_start) > 60 * budget_minutes
        val_now = step % int(tc["val_every"]) == 0 or step == steps or over_budget  # the last model too
        if main_rank and val_now:
            validation_entry(val_set, model, layer, k_fmap, cache_dir, tc, step, history, out, cfg, bar.write)
        if main_rank and (step % int(tc["checkpoint_every"]) == 0 or val_now or over_budget or step == steps):
            save_state(state_path, model, optimiser, step, history, cfg)
            _write_logs(out, history)
        if distributed:
            flag = torch.tensor([float(over_budget)])
            dist.all_reduce(flag)
            over_budget = bool(flag.item())
        if over_budget and step < steps:
            stopped_early = True
            break
    bar.close()
    summary = {"step": step, "finished": step >= steps, "stopped_on_budget": stopped_early,
               "seconds_this_run": time.perf_counter() - t_start, "world_size": world}
    if main_rank:
        train_steps = [h for h in history if "loss" in h]
        summary["pairs_per_second"] = world * len(train_steps) / max(1e-9, sum(h["seconds"] for h in train_steps))
        vals = [h["val_error"] for h in history if "val_error" in h]
        summary["last_val_error"] = vals[-1] if vals else None
        model.save(out / "model.pt", meta={"config": cfg, "step": step})
        _write_logs(out, history)
        atomic_write(out / "summary.json", lambda fh: fh.write(json.dumps(summary, indent=1).encode()))
    if distributed:
        dist.barrier()
    return summary


def _write_logs(out: Path, history: list[dict]) -> None:
    rows = [h for h in history if "loss" in h]
    if rows:
        buf = io.StringIO()
        writer = csv.DictWriter(buf, fieldnames=list(rows[0].keys()))
        writer.writeheader()
        writer.writerows(rows)
        atomic_write(out / "train_log.csv", lambda fh: fh.write(buf.getvalue().encode()))
    atomic_write(out / "history.json", lambda fh: fh.write(json.dumps(history).encode()))
    plot_history(history, out / "curves.png")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--config", required=True, help="YAML config (see train/configs/default.yaml)")
    parser.add_argument("--out", required=True, help="run directory: state.pt, model.pt, logs, curves.png")
    parser.add_argument("--resume", action="store_true", help="continue from OUT/state.pt if present")
    parser.add_argument("--budget-minutes", type=float, default=None, help="stop (and checkpoint) after this long")
    parser.add_argument("--set", nargs="*", default=[], metavar="SECTION.KEY=VALUE",
                        help="override config entries, e.g. train.steps=100")
    parser.add_argument("--threads", type=int, default=None,
                        help="torch threads per process (default: cores / processes)")
    parser.add_argument("--fill-workers", type=int, default=0,
                        help="make all synthetic pairs first with this many processes")
    parser.add_argument("--fill-only", action="store_true",
                        help="only make the pairs, bases and operators (the first epoch's from its end "
                             "backwards) and exit: run beside the training process so that it finds them made")
    args = parser.parse_args(argv)
    overrides = {}
    for item in args.set:
        key, _, value = item.partition("=")
        overrides[key] = yaml.safe_load(value)
    cfg = load_config(args.config, overrides)
    if args.fill_only:
        torch.set_num_threads(args.threads or 1)
        fill_caches(cfg)
        return 0
    if args.fill_workers:
        for dc in data_sections(cfg):
            pc = pair_config(dc)
            for spec in (dc["train_seeds"], dc["val_seeds"]):
                SyntheticPairDataset(_seeds(spec), pc, cache_dir=Path(dc["cache_dir"]).expanduser()).fill_cache(args.fill_workers)
    summary = train(cfg, Path(args.out), resume=args.resume, budget_minutes=args.budget_minutes,
                    threads=args.threads)
    if summary.get("pairs_per_second") is not None:
        print(json.dumps(summary, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
