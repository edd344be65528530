"""The matching pipeline and the command line, end to end on small meshes made here."""

from __future__ import annotations

import subprocess
import sys
from dataclasses import replace

import pytest
import torch

import torch_fmaps as tf
from torch_fmaps.cli import main as cli_main
from torch_fmaps.pipeline import MatchConfig, match

from conftest import bumpy_sphere, random_rotation

SMALL = MatchConfig(k=20, k_final=40, n_descriptors=30, zoomout_samples=0)


@pytest.fixture(scope="module")
def permuted_pair():
    mesh_x = bumpy_sphere(3)
    perm = torch.randperm(mesh_x.n_verts, generator=torch.Generator().manual_seed(0))
    R = random_rotation(1)
    mesh_y = tf.TriangleMesh(mesh_x.verts @ R.T + 0.3, mesh_x.faces).permuted(perm)
    return mesh_x, mesh_y, perm


def test_pipeline_recovers_exact_permutation(permuted_pair):
    mesh_x, mesh_y, perm = permuted_pair
    result = match(mesh_x, mesh_y, config=SMALL, descriptor="wks", gt=(perm, torch.arange(mesh_y.n_verts)))
    # vertex j of y is vertex perm[j] of x
    assert torch.equal(result.p2p_yx, perm)
    assert result.errors.strict_x100 == 0.0
    assert set(result.timings) >= {"prepare", "basis", "descriptors", "solve", "refine", "total"}


def test_initial_point_map_is_converted_when_first_read(permuted_pair):
    mesh_x, mesh_y, _ = permuted_pair
    result = match(mesh_x, mesh_y, config=SMALL, descriptor="wks")
    assert result._p2p_yx_init is None  # a match without ground truth skips the conversion
    basis_x = tf.SpectralBasis.from_mesh(mesh_x.normalised(), k=20)
    basis_y = tf.SpectralBasis.from_mesh(mesh_y.normalised(), k=20)
    expected = tf.fmap_to_p2p(result.C_xy_init, basis_x, basis_y)
    assert torch.equal(result.p2p_yx_init, expected) and result.p2p_yx_init is result.p2p_yx_init


def test_pipeline_without_zoomout_and_orientation(permuted_pair):
    mesh_x, mesh_y, perm = permuted_pair
    cfg = replace(SMALL, zoomout=False, energy=replace(SMALL.energy, w_orient=0.0))
    result = match(mesh_x, mesh_y, config=cfg, descriptor="wks")
    assert result.C_xy.shape == (20, 20)
    assert (result.p2p_yx == perm).float().mean() > 0.95


def test_zoomout_samples_of_y_are_matched_to_every_vertex_of_x_up_to_the_target_count(permuted_pair):
    """The ZoomOut draw: farthest-point samples of y, all of x while x has at most
    ``zoomout_targets`` vertices, 1 % more allowed (else that many samples of x), nothing when
    both are small; the pipeline still recovers the permutation with samples; bad counts are refused."""
    from torch_fmaps.pipeline import _zoomout_samples

    mesh_x, mesh_y, perm = permuted_pair
    n = mesh_x.n_verts
    cfg = replace(SMALL, zoomout_samples=100)
    sub_x, sub_y = _zoomout_samples(cfg, (mesh_x, mesh_y))
    assert sub_x is None and sub_y.shape == (100,) and sub_y.unique().numel() == 100
    sub_x, _ = _zoomout_samples(replace(cfg, zoomout_targets=n - 3), (mesh_x, mesh_y))
    assert sub_x is None  # a few above the target (as a proxy of that budget comes out): all of x
    sub_x, _ = _zoomout_samples(replace(cfg, zoomout_targets=n // 2), (mesh_x, mesh_y))
    assert sub_x.shape == (n // 2,)
    assert _zoomout_samples(replace(cfg, zoomout_targets=0), (mesh_x, mesh_y))[0] is None
    assert _zoomout_samples(replace(cfg, zoomout_samples=n), (mesh_x, mesh_y)) is None
    sub_x, sub_y = _zoomout_samples(replace(cfg, zoomout_samples=n, zoomout_targets=n // 2), (mesh_x, mesh_y))
    assert sub_x.shape == (n // 2,) and sub_y is None  # every vertex of y, samples of x
    assert torch.equal(match(mesh_x, mesh_y, config=cfg, descriptor="wks").p2p_yx, perm)
    for bad in ({"zoomout_targets": -1}, {"zoomout_samples": 1.5}):
        with pytest.raises(tf.ShapeError, match="must be a non-negative integer"):
            replace(cfg, **bad)


def test_float32_solve_agrees_with_float64(permuted_pair):
    """``solve_dtype`` (float32 by default, for WKS as for a model) moves the initial map only by
    round-off: same C to 1e-3 of its norm, same point map; an unknown dtype is refused."""
    mesh_x, mesh_y, _ = permuted_pair
    cfg = replace(SMALL, zoomout=False)
    r64 = match(mesh_x, mesh_y, config=replace(cfg, solve_dtype="float64"), descriptor="wks")
    r32 = match(mesh_x, mesh_y, config=replace(cfg, solve_dtype="float32"), descriptor="wks")
    assert torch.equal(match(mesh_x, mesh_y, config=cfg, descriptor="wks").C_xy, r32.C_xy)  # "auto"
    assert r32.C_xy.dtype == torch.float64
    assert not torch.equal(r32.C_xy, r64.C_xy)  # the two dtypes are two solves
    assert torch.linalg.norm(r32.C_xy - r64.C_xy) < 1e-3 * torch.linalg.norm(r64.C_xy)
    assert (r32.p2p_yx == r64.p2p_yx).float().mean() > 0.99
    with pytest.raises(tf.ShapeError, match="solve_dtype must be"):
        match(mesh_x, mesh_y, config=replace(cfg, solve_dtype="float16"), descriptor="wks")
    with pytest.raises(tf.ShapeError, match="zoomout_dtype must be 'float32' or 'float64'"):
        match(mesh_x, mesh_y, config=replace(cfg, zoomout_dtype="f32"), descriptor="wks")


def _write_pair(tmp_path, permuted_pair):
    mesh_x, mesh_y, perm = permuted_pair
    mesh_x.save(tmp_path / "x.off")
    mesh_y.save(tmp_path / "y.off")
    # ground truth files: row i of both is the same point (1-based)
    gx = perm + 1
    gy = torch.arange(mesh_y.n_verts) + 1
    (tmp_path / "x.vts").write_text("\n".join(map(str, gx.tolist())) + "\n")
    (tmp_path / "y.vts").write_text("\n".join(map(str, gy.tolist())) + "\n")
    return perm


def test_cli_match_end_to_end(tmp_path, permuted_pair, capsys):
    perm = _write_pair(tmp_path, permuted_pair)
    out = tmp_path / "map.txt"
    png = tmp_path / "pic.png"
    rc = cli_main(["match", str(tmp_path / "x.off"), str(tmp_path / "y.off"), "--out", str(out),
                   "--png", str(png), "--gt-x", str(tmp_path / "x.vts"), "--gt-y", str(tmp_path / "y.vts"),
                   "--k", "20", "--k-final", "40"])
    assert rc == 0
    lines = out.read_text().splitlines()
    assert [int(s) for s in lines] == perm.tolist()
    printed = capsys.readouterr().out
    assert "mean geodesic error x100: 0.00" in printed and "timings: prepare " in printed and ", subdivide " in printed  # 642 vertices: refined
    assert "safeguard: picked " in printed  # the default runs both candidates and says which it kept
    assert png.stat().st_size > 10_000


def test_cli_bad_arguments_give_clear_messages(tmp_path, permuted_pair, capsys):
    _write_pair(tmp_path, permuted_pair)
    rc = cli_main(["match", str(tmp_path / "missing.off"), str(tmp_path / "y.off"), "--out", str(tmp_path / "m.txt")])
    assert rc == 2 and "missing.off: no such file" in capsys.readouterr().err
    rc = cli_main(["match", str(tmp_path / "x.off"), str(tmp_path / "y.off"), "--out", str(tmp_path / "m.txt"),
                   "--gt-x", str(tmp_path / "x.vts")])
    assert rc == 2 and "give both --gt-x and --gt-y" in capsys.readouterr().err
    rc = cli_main(["match", str(tmp_path / "x.off"), str(tmp_path / "y.off"), "--out", str(tmp_path / "m.txt"),
                   "--k", "60", "--k-final", "40"])
    assert rc == 2 and "need 2 <= --k <= --k-final" in capsys.readouterr().err
    assert not (tmp_path / "m.txt").exists()  # nothing half-written
    assert cli_main(["match", str(tmp_path / "x.off")]) == 2  # missing Y and --out, named
    assert "missing Y, --out" in capsys.readouterr().err


def test_console_script_help():
    proc = subprocess.run([sys.executable, "-m", "torch_fmaps.cli", "--help"], capture_output=True, text=True)
    assert proc.returncode == 0
    for command in ("match", "demo", "eval", "synth", "info"):
        assert command in proc.stdout


def test_pipeline_with_a_descriptor_model_and_adaptation(permuted_pair):
    from torch_fmaps.nn.model import DescriptorModel, ModelConfig

    mesh_x, mesh_y, perm = permuted_pair
    torch.manual_seed(0)
    model = DescriptorModel(ModelConfig(n_wks=16, k_diffusion=30, out_channels=12, width=16, n_blocks=1))
    before = [p.detach().clone() for p in model.parameters()]
    cfg = replace(SMALL, adapt_steps=2)
    result = match(mesh_x, mesh_y, config=cfg, descriptor=model, gt=(perm, torch.arange(mesh_y.n_verts)))
    assert "adapt" in result.timings and result.p2p_yx.shape == (mesh_y.n_verts,)
    # the model is intrinsic, so on an isometric copy even random weights give an exact map
    assert result.errors.strict_x100 < 1.0
    assert all(torch.equal(a, b) for a, b in zip(before, model.parameters()))  # adaptation works on a copy


def test_cli_model_option_and_missing_model(tmp_path, permuted_pair, capsys):
    from torch_fmaps.nn.model import DescriptorModel, ModelConfig

    _write_pair(tmp_path, permuted_pair)
    model_path = DescriptorModel(ModelConfig(n_wks=16, k_diffusion=30, out_channels=12, width=16,
                                             n_blocks=1)).save(tmp_path / "model.pt")
    args = ["match", str(tmp_path / "x.off"), str(tmp_path / "y.off"), "--out", str(tmp_path / "m.txt"),
            "--k", "20", "--k-final", "30"]
    assert cli_main(args + ["--model", str(model_path)]) == 0
    (tmp_path / "broken.pt").write_bytes(b"xx")
    assert cli_main(args + ["--model", str(tmp_path / "broken.pt")]) == 2
    assert "broken.pt: unreadable checkpoint" in capsys.readouterr().err
    assert cli_main(args + ["--descriptor", "wks", "--adapt", "3"]) == 2
    assert "--adapt needs a learned descriptor" in capsys.readouterr().err


def test_cli_synth_then_eval_and_demo(tmp_path, capsys):
    data = tmp_path / "synth"
    assert cli_main(["synth", str(data), "--n", "1", "--n-verts", "900", "--no-sheet"]) == 0
    rc = cli_main(["eval", str(data), "--k", "20", "--k-final", "30", "--out", str(tmp_path / "ev")])
    assert rc == 0
    out = capsys.readouterr().out
    assert "1 pairs of" in out and "mean geodesic error x100:" in out
    assert (tmp_path / "ev" / "pck.png").stat().st_size > 5_000
    rc = cli_main(["demo", "--n-verts", "900", "--k", "20", "--k-final", "30", "--out", str(tmp_path / "demo")])
    assert rc == 0
    lines = (tmp_path / "demo" / "map.txt").read_text().split()
    assert all(s.isdigit() for s in lines)
    assert (tmp_path / "demo" / "demo_match.png").stat().st_size > 5_000


def test_shipped_model_loads_and_is_the_cli_default(permuted_pair, tmp_path):
    """The package carries its trained model (small, versioned, with its training recipe), and
    ``torch-fmaps match`` runs it beside WKS (``auto``, the safeguard) unless told otherwise."""
    from torch_fmaps import cli
    from torch_fmaps.nn.model import RESERVE_MODEL, SHIPPED_MODEL, load_default_model, load_reserve_model

    # both shipped models together stay under 5 MB; the reserve is another run's (same architecture)
    assert SHIPPED_MODEL.stat().st_size + RESERVE_MODEL.stat().st_size < 5_000_000
    reserve = load_reserve_model()
    assert not reserve.training and reserve.config == load_default_model().config
    assert reserve.meta["step"] != load_default_model().meta["step"]
    assert RESERVE_MODEL.read_bytes() != SHIPPED_MODEL.read_bytes()
    model = load_default_model()
    assert not model.training
    meta = model.meta  # the recipe travels with the weights: train/configs/humans_more_gt.yaml, best step
    assert meta["config"]["data"]["train_seeds"] == [0, 204] and meta["step"] == meta["val"]["step"]
    assert "human" in meta["config"]["data"]["kinds"] and meta["config"]["loss"]["soft_correspondence"] > 0
    also = meta["config"]["data"]["also"]  # the eleventh run's two sets, then the twelfth's three at 3k-10k vertices
    assert [extra.get("label") for extra in also] == ["one", "far", "one", None, "far"]
    assert [extra.get("human_n_verts") for extra in also[2:]] == [[3000, 10000]] * 3
    assert model.trained_with is not None and model.trained_with.k == meta["config"]["layer"]["k"]
    assert cli.DEFAULT_DESCRIPTOR == "auto"
    mesh_x, mesh_y, perm = permuted_pair
    result = match(mesh_x, mesh_y, config=SMALL, descriptor=model, gt=(perm, torch.arange(mesh_y.n_verts)))
    assert result.errors.strict_x100 < 1.0  # intrinsic: an isometric copy is matched exactly


def test_pipeline_with_an_xyz_model_on_a_moved_copy(permuted_pair):
    from torch_fmaps.nn.model import DescriptorModel, ModelConfig

    mesh_x, _, perm = permuted_pair
    mesh_y = tf.TriangleMesh(mesh_x.verts * 2.0 + 0.3, mesh_x.faces).permuted(perm)  # moved and scaled, not turned
    torch.manual_seed(0)
    model = DescriptorModel(ModelConfig(inputs="xyz", k_diffusion=30, out_channels=12, width=16, n_blocks=1))
    assert model.training  # match() infers in eval mode: no random rotation of either shape
    result = match(mesh_x, mesh_y, config=replace(SMALL, adapt_steps=2), descriptor=model,
                   gt=(perm, torch.arange(mesh_y.n_verts)))
    assert result.errors.strict_x100 < 1.0
    assert model.training  # and leaves the caller's mode as it was


@pytest.mark.parametrize("scale", [1e-3, 2.0, 150.0])
def test_pipeline_is_invariant_to_the_shapes_scale(permuted_pair, scale):
    # units differ (mm vs m): the map must not change (before unit-area matching, 2.0 gave 49 error x100)
    mesh_x, mesh_y, perm = permuted_pair
    big_y = mesh_y.scaled(scale)
    assert torch.equal(match(mesh_x, big_y, config=SMALL, descriptor="wks").p2p_yx, perm)
    given = tf.SpectralBasis.from_mesh(big_y, SMALL.k_final)  # a basis of the mesh as given
    assert torch.equal(match(mesh_x, big_y, config=SMALL, descriptor="wks", basis_y=given).p2p_yx, perm)
    # keeping the relative size is invariant to a common scale of both shapes
    keep = replace(SMALL, unit_area=False)
    assert torch.equal(match(mesh_x.scaled(scale), big_y, config=keep, descriptor="wks").p2p_yx, perm)


def test_basis_scaled_is_the_basis_of_the_scaled_mesh(permuted_pair):
    mesh = permuted_pair[0]
    basis = tf.SpectralBasis.from_mesh(mesh, 8)
    direct = tf.SpectralBasis.from_mesh(mesh.scaled(3.0), 8)
    scaled = basis.scaled(3.0)
    assert torch.allclose(scaled.evals, direct.evals, rtol=1e-8, atol=1e-10)
    assert torch.allclose(scaled.mass, direct.mass, rtol=1e-10)
    gram = scaled.evecs.T @ (scaled.mass[:, None] * scaled.evecs)  # orthonormal in the scaled mass
    assert torch.allclose(gram, torch.eye(8, dtype=gram.dtype), atol=1e-10)
