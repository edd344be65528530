"""Training: a step lowers the loss, checkpoints round-trip, resume is exact, DDP runs."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from torch_fmaps.errors import CheckpointError
from torch_fmaps.nn.model import DescriptorModel, ModelConfig

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from train.unsupervised import (Objective, plot_history, PairModel, datasets, learning_rate, load_config,  # noqa: E402
                                make_layer, pair_config, pair_step, train, validate, validation_points)

TINY = ROOT / "train" / "configs" / "tiny.yaml"


@pytest.fixture(scope="module")
def cfg(tmp_path_factory):
    cache = tmp_path_factory.mktemp("synthetic_cache")
    return load_config(TINY, {"data.cache_dir": str(cache)})


@pytest.fixture(scope="module")
def item(cfg):
    from dataclasses import replace

    from torch_fmaps.synthetic import PairConfig
    from torch_fmaps.synthetic.dataset import SyntheticPairDataset

    dc = cfg["data"]
    ds = SyntheticPairDataset(range(*dc["train_seeds"]), replace(PairConfig(), n_verts=dc["n_verts"]),
                              k=max(cfg["model"]["k_diffusion"], cfg["layer"]["k"]), cache_dir=dc["cache_dir"])
    return ds[0]


@pytest.mark.parametrize("inputs", ["wks", "xyz"])
def test_one_step_lowers_the_loss_and_reaches_every_parameter(cfg, item, inputs):
    torch.manual_seed(0)
    model = DescriptorModel(ModelConfig(**{**cfg["model"], "inputs": inputs}))
    pair_model, layer, objective = PairModel(model), make_layer(cfg), Objective(cfg)
    opt = torch.optim.SGD(model.parameters(), lr=1e-3)
    torch.manual_seed(1)  # the same random rotations (xyz augmentation) in both steps
    loss0, _, _ = pair_step(item, pair_model, layer, objective, model, cfg["layer"]["k"], None)
    opt.zero_grad()
    loss0.backward()
    for name, p in model.named_parameters():
        assert p.grad is not None and p.grad.abs().sum() > 0, f"no gradient reaches {name} through the layer"
    opt.step()
    torch.manual_seed(1)
    loss1, _, _ = pair_step(item, pair_model, layer, objective, model, cfg["layer"]["k"], None)
    assert float(loss1.detach()) < float(loss0.detach())


@pytest.mark.parametrize("inputs", ["wks", "xyz"])
def test_save_load_identical_outputs(tmp_path, cfg, item, inputs):
    torch.manual_seed(1)
    model = DescriptorModel(ModelConfig(**{**cfg["model"], "inputs": inputs})).eval()
    ops = model.operators(item["x"], item["basis_x"])
    path = model.save(tmp_path / "m.pt", meta={"note": "test"})
    back = DescriptorModel.load(path).eval()
    assert back.config == model.config and back.meta == {"note": "test"}
    assert torch.equal(model(ops), back(ops))


def test_corrupt_or_foreign_checkpoints_give_clear_errors(tmp_path, cfg):
    model = DescriptorModel(ModelConfig(**cfg["model"]))
    path = model.save(tmp_path / "m.pt")
    data = path.read_bytes()
    (tmp_path / "trunc.pt").write_bytes(data[: len(data) // 2])
    with pytest.raises(CheckpointError, match="trunc.pt: unreadable checkpoint.*truncated or corrupt"):
        DescriptorModel.load(tmp_path / "trunc.pt")
    torch.save({"weights": 1}, tmp_path / "other.pt")
    with pytest.raises(CheckpointError, match="not a torch_fmaps descriptor model"):
        DescriptorModel.load(tmp_path / "other.pt")
    payload = model.checkpoint()
    payload["version"] = 99
    torch.save(payload, tmp_path / "future.pt")
    with pytest.raises(CheckpointError, match="version 99"):
        DescriptorModel.load(tmp_path / "future.pt")
    payload = model.checkpoint()
    payload["config"]["width"] += 1
    torch.save(payload, tmp_path / "mismatch.pt")
    with pytest.raises(CheckpointError, match="do not fit"):
        DescriptorModel.load(tmp_path / "mismatch.pt")
    payload = model.checkpoint()
    payload["config"]["inputs"] = "normals"
    torch.save(payload, tmp_path / "inputs.pt")
    with pytest.raises(CheckpointError, match="do not fit.*inputs='normals'"):
        DescriptorModel.load(tmp_path / "inputs.pt")
    with pytest.raises(CheckpointError, match="no such checkpoint"):
        DescriptorModel.load(tmp_path / "absent.pt")


def _losses(out: Path) -> list[float]:
    import json

    return [h["loss"] for h in json.loads((out / "history.json").read_text()) if "loss" in h]


def test_resume_reproduces_the_uninterrupted_run(tmp_path, cfg):
    full = tmp_path / "full"
    train(cfg, full, progress=False, threads=1)
    part = tmp_path / "part"
    short = {**cfg, "train": {**cfg["train"], "steps": 3}}
    train(short, part, progress=False, threads=1)  # "interrupted" after 3 steps
    train(cfg, part, resume=True, progress=False, threads=1)
    assert len(_losses(full)) == cfg["train"]["steps"]
    assert _losses(part) == _losses(full)
    for name in ("model.pt", "state.pt", "train_log.csv", "curves.png", "summary.json"):
        assert (part / name).stat().st_size > 0
    # the final models agree too
    a, b = DescriptorModel.load(full / "model.pt"), DescriptorModel.load(part / "model.pt")
    for (na, pa), (_, pb) in zip(a.state_dict().items(), b.state_dict().items()):
        assert torch.equal(pa, pb), na


def test_corrupt_training_state_refuses_to_resume(tmp_path, cfg):
    out = tmp_path / "run"
    out.mkdir()
    (out / "state.pt").write_bytes(b"garbage")
    with pytest.raises(CheckpointError, match="state.pt: unreadable training state"):
        train(cfg, out, resume=True, progress=False, threads=1)


def test_two_process_ddp_run(tmp_path, cfg):
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(ROOT)}
    cmd = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", "2", "--master_port", "29617",
           "-m", "train.unsupervised", "--config", str(TINY), "--out", str(tmp_path / "ddp"),
           "--threads", "1", "--set", f"data.cache_dir={cfg['data']['cache_dir']}", "train.steps=4",
           "train.val_every=4"]
    proc = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, env=env, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert '"world_size": 2' in proc.stdout
    assert len(_losses(tmp_path / "ddp")) == 4


def test_cosine_schedule_warms_up_then_decays_to_the_floor():
    tc = {"lr": 1e-3, "lr_schedule": "cosine", "warmup": 10, "lr_min_factor": 0.05, "steps": 110}
    lrs = [learning_rate(tc, s) for s in range(110)]
    assert lrs[0] == pytest.approx(1e-4) and lrs[9] == pytest.approx(1e-3)
    assert all(a >= b for a, b in zip(lrs[9:], lrs[10:]))
    assert learning_rate(tc, 110) == pytest.approx(5e-5)
    assert learning_rate({"lr": 1e-3, "steps": 5}, 3) == 1e-3  # constant by default


def test_data_section_sets_the_pair_config():
    pc = pair_config({"n_verts": 4000, "n_verts_jitter": 0.25, "kinds": ["humanoid", "quadruped", "humanoid"]})
    assert (pc.n_verts, pc.n_verts_jitter, pc.kinds) == (4000, 0.25, ("humanoid", "quadruped", "humanoid"))
    assert pair_config({"n_verts": 800}).kinds == ("humanoid", "quadruped", "freeform")
    assert pair_config({"n_verts": 800, "human_n_verts": [3000, 6000]}).human_n_verts == (3000, 6000)


def test_init_from_fine_tunes_a_trained_model(tmp_path, cfg):
    """train.init_from starts from the given model's weights; a foreign architecture is refused."""
    base = tmp_path / "base"
    train({**cfg, "train": {**cfg["train"], "steps": 2}}, base, progress=False, threads=1)
    tuned = tmp_path / "tuned"
    zero = {**cfg, "train": {**cfg["train"], "steps": 0, "init_from": str(base / "model.pt")}}
    train(zero, tuned, progress=False, threads=1)  # no step: the saved model is the initial one
    a, b = DescriptorModel.load(base / "model.pt"), DescriptorModel.load(tuned / "model.pt")
    for (name, pa), (_, pb) in zip(a.state_dict().items(), b.state_dict().items()):
        assert torch.equal(pa, pb), name
    other = {**zero, "model": {**cfg["model"], "width": cfg["model"]["width"] + 8}}
    with pytest.raises(ValueError, match="init_from.*model config"):
        train(other, tmp_path / "other", progress=False, threads=1)


def test_supervised_loss_section_trains_with_the_ground_truth(cfg, item):
    """fmap_supervision / soft_correspondence > 0 switch the objective to the supervised one; its
    terms reach every parameter and one step lowers the loss. The default section stays unsupervised."""
    from torch_fmaps.losses import SupervisedObjective, UnsupervisedObjective

    assert type(Objective(cfg)) is UnsupervisedObjective
    sup = {**cfg, "loss": {**cfg["loss"], "fmap_supervision": 0.5, "soft_correspondence": 0.2}}
    objective = Objective(sup)
    assert isinstance(objective, SupervisedObjective)
    torch.manual_seed(0)
    model = DescriptorModel(ModelConfig(**cfg["model"]))
    pair_model, layer = PairModel(model), make_layer(cfg)
    opt = torch.optim.SGD(model.parameters(), lr=1e-3)
    loss0, terms, _ = pair_step(item, pair_model, layer, objective, model, cfg["layer"]["k"], None)
    assert terms["fmap_supervision"] > 0 and terms["soft_correspondence"] > 0
    opt.zero_grad()
    loss0.backward()
    for name, p in model.named_parameters():
        assert p.grad is not None and p.grad.abs().sum() > 0, f"no gradient reaches {name}"
    opt.step()
    loss1, _, _ = pair_step(item, pair_model, layer, objective, model, cfg["layer"]["k"], None)
    assert float(loss1.detach()) < float(loss0.detach())


def test_validation_on_sampled_points_and_modes(cfg):
    from torch_fmaps.synthetic.dataset import SyntheticPairDataset

    pts = validation_points(1000, 100, seed=7)
    assert len(pts) == 100 == len(set(pts.tolist())) and torch.equal(pts, validation_points(1000, 100, seed=7))
    assert torch.equal(validation_points(50, 100, seed=7), torch.arange(50))
    dc = cfg["data"]
    ds = SyntheticPairDataset(range(*dc["val_seeds"]), pair_config(dc), k=max(cfg["model"]["k_diffusion"],
                              cfg["layer"]["k"]), cache_dir=dc["cache_dir"])
    model, layer, k = DescriptorModel(ModelConfig(**cfg["model"])), make_layer(cfg), cfg["layer"]["k"]
    per_kind: dict = {}
    full = validate(ds, model, layer, k, None, per_kind)
    sampled = validate(ds, model, layer, k, None, n_points=200)
    assert 0 < full < 100 and list(per_kind) == [ds.pair(0).kind]
    assert abs(sampled - full) < 0.25 * full + 1.0  # 200 of ~800 vertices estimate the same mean
    with pytest.raises(ValueError, match="val_mode='zoom'"):
        validate(ds, model, layer, k, None, mode="zoom")


def test_damage_section_augments_training_and_doubles_the_validation(cfg):
    """data.damage damages training pairs (drawn per seed); data.val_damage validates on the clean
    pairs and on the same seeds damaged on both sides, reported as <family>_damaged."""
    damaged_cfg = {**cfg, "data": {**cfg["data"], "damage": {"p": 1.0, "kinds": ["scan_holes"]},
                                   "val_damage": True}}
    train_set, val_set = datasets(damaged_cfg)
    assert train_set[0]["damage"] == ("scan_holes", "scan_holes")
    n_val = len(range(*cfg["data"]["val_seeds"]))
    assert len(val_set) == 2 * n_val
    assert [val_set[i]["damage"] for i in range(len(val_set))] == [("", "")] * n_val + [("scan_holes",) * 2] * n_val
    model, layer, k = DescriptorModel(ModelConfig(**cfg["model"])), make_layer(cfg), cfg["layer"]["k"]
    per_kind: dict = {}
    validate(val_set, model, layer, k, None, per_kind)
    families = {val_set[i]["kind"] for i in range(n_val)}
    assert sorted(per_kind) == sorted(families | {f + "_damaged" for f in families})
    with pytest.raises(ValueError, match="val_damage needs data.damage"):
        datasets({**cfg, "data": {**cfg["data"], "val_damage": True}})


def test_also_adds_pair_sets_told_apart_in_the_validation(cfg):
    """data.also concatenates more pair sets, each overriding keys of data; a set's label names
    its families in the validation tables; a malformed entry is refused."""
    also_cfg = {**cfg, "data": {**cfg["data"], "also": [{"train_seeds": [50, 52], "val_seeds": [2000, 2001],
                                                         "n_verts": 600, "label": "small"}]}}
    train_set, val_set = datasets(also_cfg)
    base_train, base_val = datasets(cfg)
    assert len(train_set) == len(base_train) + 2 and len(val_set) == len(base_val) + 1
    assert train_set[len(base_train)]["seed"] == 50 and val_set[len(base_val)]["seed"] == 2000
    assert train_set[0]["kind"] == base_train[0]["kind"]
    assert val_set[len(base_val)]["kind"].endswith("_small")
    assert abs(train_set[len(base_train)]["x"].n_verts - 600) < abs(train_set[0]["x"].n_verts - 600)
    model, layer, k = DescriptorModel(ModelConfig(**cfg["model"])), make_layer(cfg), cfg["layer"]["k"]
    per_kind: dict = {}
    validate(val_set, model, layer, k, None, per_kind)
    assert sorted(per_kind) == sorted({base_val[0]["kind"], val_set[len(base_val)]["kind"]})
    with pytest.raises(ValueError, match="data.also must be a list of mappings"):
        datasets({**cfg, "data": {**cfg["data"], "also": {"train_seeds": [0, 1]}}})


def test_fill_only_then_validation_at_start(tmp_path, cfg):
    """--fill-only makes every pair, basis and operator of a run; with train.val_at_start the
    initial model is validated (step 0) and is model_best.pt until a later one beats it."""
    import json

    from train.unsupervised import fill_caches

    cache = tmp_path / "cache"
    local = {**cfg, "data": {**cfg["data"], "cache_dir": str(cache)}}
    fill_caches(local, progress=False)
    n_pairs = len(range(*cfg["data"]["train_seeds"])) + len(range(*cfg["data"]["val_seeds"]))
    assert len(list(cache.glob("synthetic-*/*.npz"))) == n_pairs
    assert len(list((cache / "ops").glob("gradients-*.npz"))) == 2 * n_pairs
    run = {**local, "train": {**cfg["train"], "steps": 1, "val_every": 5, "val_at_start": True}}
    train(run, tmp_path / "run", progress=False, threads=1)
    vals = [h for h in json.loads((tmp_path / "run" / "history.json").read_text()) if "val_error" in h]
    assert [h["step"] for h in vals] == [0, 1]
    best = DescriptorModel.load(tmp_path / "run" / "model_best.pt").meta["step"]
    assert best == (0 if vals[0]["val_error"] <= vals[1]["val_error"] else 1)


def test_training_curves_are_written_as_png(tmp_path):
    """Loss, validation error and limb-swap panels, written atomically through the package's
    PNG writer (a non-.png name is refused like every picture's)."""
    from torch_fmaps.viz import VizError

    history = [{"step": i, "loss": 1.0 / (i + 1)} for i in range(30)]
    history += [{"step": 10, "val_error": 5.0, "val_swap_human": 3.0}, {"step": 20, "val_error": 4.0, "val_swap_human": 1.0}]
    plot_history(history, tmp_path / "curves.png")
    assert (tmp_path / "curves.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert [p.name for p in tmp_path.iterdir()] == ["curves.png"]  # no temporary left behind
    with pytest.raises(VizError, match="PNG"):
        plot_history(history, tmp_path / "curves.jpg")
