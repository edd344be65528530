"""The command line as users meet it: instant help, outputs checked first, clear one-line errors,
Ctrl-C, conflicting flags, and many pairs on several processes merged to one process's result."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from torch_fmaps import TriangleMesh
from torch_fmaps.cli import main
from torch_fmaps.synthetic.export import export_dataset

from conftest import bumpy_sphere

FAST = ["--k", "16", "--k-final", "24", "--descriptor", "wks"]


@pytest.fixture(scope="module")
def pair_files(tmp_path_factory) -> tuple[Path, Path]:
    folder = tmp_path_factory.mktemp("pair")
    mesh = bumpy_sphere(2)
    mesh.save(folder / "x.off")
    mesh.permuted(torch.randperm(mesh.n_verts, generator=torch.Generator().manual_seed(0))).save(folder / "y.off")
    return folder / "x.off", folder / "y.off"


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    """Two synthetic creatures, three poses each: six pairs in four source groups."""
    return export_dataset(tmp_path_factory.mktemp("data") / "synth", 2, n_verts=600, poses=3, sheet=False,
                          progress=False)


def _refuse_work(monkeypatch):
    """Make any matching fail the test: an output check must come first."""
    import torch_fmaps.pipeline as pipeline

    def no(*args, **kwargs):
        raise AssertionError("matching ran before the output check")

    monkeypatch.setattr(pipeline, "match", no)


# ------------------------------------------------------------------ help
@pytest.mark.parametrize("command", [[], ["match"], ["eval"], ["demo"], ["info"], ["synth"]])
def test_help_does_not_import_torch(command):
    code = ("import sys\nfrom torch_fmaps.cli import main\ntry:\n    main(sys.argv[1:] + ['--help'])\n"
            "except SystemExit as e:\n    assert e.code == 0\nassert 'torch' not in sys.modules, 'torch imported'\n")
    proc = subprocess.run([sys.executable, "-c", code, *command], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert "usage: torch-fmaps" in proc.stdout


@pytest.mark.parametrize("problem", ["missing", "suffix", "empty"])
@pytest.mark.parametrize("command", ["match", "info"])
def test_a_bad_mesh_path_is_refused_before_torch_is_imported(problem, command, pair_files, tmp_path):
    """A mistyped path costs no 1.5 s of imports: the file checks of ``TriangleMesh.load`` run first."""
    x, _ = pair_files
    bad = {"missing": tmp_path / "nofile.off", "suffix": tmp_path / "notes.txt", "empty": tmp_path / "empty.off"}[problem]
    if problem != "missing":
        bad.write_text("" if problem == "empty" else "not a mesh\n")
    argv = ["match", str(x), str(bad), "--out", str(tmp_path / "map.txt")] if command == "match" else ["info", str(bad)]
    code = ("import sys\nfrom torch_fmaps.cli import main\nrc = main(sys.argv[1:])\n"
            "assert rc == 2, rc\nassert 'torch' not in sys.modules, 'torch imported'\n")
    proc = subprocess.run([sys.executable, "-c", code, *argv], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    reason = {"missing": "no such file", "suffix": "unsupported mesh format '.txt'", "empty": "the file is empty"}[problem]
    assert proc.stderr.startswith(f"torch-fmaps {command}: error: {bad}: {reason}") and proc.stderr.count("\n") == 1
    assert not (tmp_path / "map.txt").exists()


@pytest.mark.parametrize("problem", ["gt", "dataset", "empty_dataset"])
def test_a_bad_ground_truth_or_dataset_path_is_refused_before_torch_is_imported(problem, pair_files, tmp_path):
    """A mistyped --gt-x or dataset folder is refused as a mistyped mesh path is: before the imports."""
    x, y = pair_files
    (tmp_path / "empty" / "off").mkdir(parents=True)
    argv, reason = {
        "gt": (["match", str(x), str(y), "--out", str(tmp_path / "map.txt"), "--gt-x", str(tmp_path / "x.vts"),
                "--gt-y", str(tmp_path / "y.vts")], f"{tmp_path / 'x.vts'}: no such ground-truth file"),
        "dataset": (["eval", str(tmp_path / "nodata")], f"{tmp_path / 'nodata'}: no 'off/' folder of meshes"),
        "empty_dataset": (["eval", str(tmp_path / "empty")], f"{tmp_path / 'empty' / 'off'}: no '*.off' meshes"),
    }[problem]
    code = ("import sys\nfrom torch_fmaps.cli import main\nrc = main(sys.argv[1:])\n"
            "assert rc == 2, rc\nassert 'torch' not in sys.modules, 'torch imported'\n")
    proc = subprocess.run([sys.executable, "-c", code, *argv], capture_output=True, text=True, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr.startswith(f"torch-fmaps {argv[0]}: error: {reason}") and proc.stderr.count("\n") == 1
    assert not (tmp_path / "map.txt").exists()


def test_package_import_is_lazy_but_complete():
    code = ("import sys, torch_fmaps as tf\nassert 'torch' not in sys.modules\n"
            "missing = [n for n in tf.__all__ if getattr(tf, n, None) is None]\nassert not missing, missing\n"
            "assert 'match' in dir(tf)\n")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr


def test_the_console_script_returns_the_status_of_main(pair_files, tmp_path):
    """``python -m torch_fmaps.cli`` (and the ``torch-fmaps`` script, :func:`torch_fmaps.cli.run`,
    which ends the process without the interpreter's teardown): the map written in full, exit 0; a
    missing file, one line and exit 2."""
    x, y = pair_files
    out = tmp_path / "map.txt"
    proc = subprocess.run([sys.executable, "-m", "torch_fmaps.cli", "match", str(x), str(y), "--out", str(out),
                           *FAST], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert np.loadtxt(out, dtype=np.int64).shape == (TriangleMesh.load(y).n_verts,)
    proc = subprocess.run([sys.executable, "-m", "torch_fmaps.cli", "match", str(tmp_path / "none.off"), str(y),
                           "--out", str(out), *FAST], capture_output=True, text=True)
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and proc.stderr.startswith("torch-fmaps match: error: ")


# ------------------------------------------------------------------ outputs checked first
def test_out_naming_a_folder_is_refused_before_matching(pair_files, tmp_path, capsys, monkeypatch):
    _refuse_work(monkeypatch)
    x, y = pair_files
    assert main(["match", str(x), str(y), "--out", str(tmp_path)] + FAST) == 2
    err = capsys.readouterr().err
    assert f"--out {tmp_path} is a folder; give a file name" in err and err.count("\n") == 1


def test_out_under_a_file_or_unwritable_folder_is_refused(pair_files, tmp_path, capsys, monkeypatch):
    _refuse_work(monkeypatch)
    x, y = pair_files
    (tmp_path / "plain").write_text("a file, not a folder")
    assert main(["match", str(x), str(y), "--out", str(tmp_path / "plain" / "map.txt")] + FAST) == 2
    assert "exists and is not a folder" in capsys.readouterr().err

    import tempfile

    def denied(*args, **kwargs):  # what a read-only mount or an immutable folder answers, even to root
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(tempfile, "mkstemp", denied)
    assert main(["match", str(x), str(y), "--out", str(tmp_path / "map.txt")] + FAST) == 2
    err = capsys.readouterr().err
    assert "cannot write in" in err and "Permission denied" in err and "choose a writable location for --out" in err


@pytest.mark.skipif(not Path("/proc/self").is_dir(), reason="needs Linux's /proc")
def test_out_on_a_read_only_pseudo_filesystem(pair_files, capsys, monkeypatch):
    _refuse_work(monkeypatch)
    x, y = pair_files
    assert main(["match", str(x), str(y), "--out", "/proc/self/map.txt"] + FAST) == 2
    assert "--out /proc/self/map.txt: cannot write in /proc/self" in capsys.readouterr().err


def test_unwritable_png_fails_before_the_map_is_written(pair_files, tmp_path, capsys, monkeypatch):
    _refuse_work(monkeypatch)
    x, y = pair_files
    (tmp_path / "plain").write_text("")
    out = tmp_path / "map.txt"
    assert main(["match", str(x), str(y), "--out", str(out), "--png", str(tmp_path / "plain" / "a.png")] + FAST) == 2
    assert "--png" in capsys.readouterr().err and not out.exists()
    assert main(["match", str(x), str(y), "--out", str(out), "--png", str(out)] + FAST) == 2
    assert "--out and --png both name" in capsys.readouterr().err


def test_an_os_error_mid_run_is_one_line(pair_files, tmp_path, capsys, monkeypatch):
    from torch_fmaps.cli import commands

    def disk_full(path, p2p_yx):
        raise OSError(28, "No space left on device", str(path))

    monkeypatch.setattr(commands, "write_map", disk_full)
    x, y = pair_files
    assert main(["match", str(x), str(y), "--out", str(tmp_path / "m.txt")] + FAST) == 2
    err = capsys.readouterr().err
    assert err.startswith("torch-fmaps match: error: No space left on device") and err.count("\n") == 1


# ------------------------------------------------------------------ flags
@pytest.mark.parametrize("extra, message", [
    (["--no-zoomout", "--k-final", "40"], "--k-final only apply to ZoomOut, which --no-zoomout turns off"),
    (["--no-zoomout", "--zoomout-samples", "0"], "--zoomout-samples only apply to ZoomOut"),
    (["--no-zoomout", "--zoomout-targets", "0"], "--zoomout-targets only apply to ZoomOut"),
    (["--zoomout-targets", "-1"], "--zoomout-targets must be 0 (every vertex) or a vertex count"),
    (["--no-zoomout", "--zoomout-polish", "3"], "--zoomout-polish only apply to ZoomOut"),
    (["--zoomout-polish", "-1"], "--zoomout-polish must be 0 (none) or an iteration count"),
    (["--no-zoomout", "--polish-edges", "1"], "--polish-edges only apply to ZoomOut"),
    (["--polish-edges", "-0.5"], "--polish-edges must be 0 (none) or a positive weight"),
    (["--no-zoomout", "--zoomout-guard", "off"], "--zoomout-guard only apply to ZoomOut"),
    (["--no-zoomout", "--polish-rivals"], "--polish-rivals only apply to ZoomOut"),
    (["--no-zoomout", "--polish-one-way"], "--polish-one-way only apply to ZoomOut"),
    (["--zoomout-guard", "-0.1"], "--zoomout-guard must be a margin >= 0 or off, got --zoomout-guard -0.1"),
    (["--k", "200"], "--k-final 150 (its default); give --k-final 200 or more"),
    (["--descriptor", "wks", "--model", "m.pt"], "--model is a learned descriptor; drop --descriptor wks"),
    (["--descriptor", "wks", "--adapt", "3"], "--adapt needs a learned descriptor"),
    (["--model", "no-such-model.pt"], "--model no-such-model.pt: no such checkpoint file"),
    (["--sym-gt-x", "s.vts"], "--sym-gt-x needs --gt-x and --gt-y"),
    (["--out-dir", "d"], "--out-dir goes with --pairs FILE"),
    (["--pairs", "p.txt"], "--pairs matches the pairs listed in its file; drop X, Y, --out"),
    (["--threads", "0"], "--threads must be at least 1"),
])
def test_conflicting_or_incomplete_flags_are_errors(pair_files, tmp_path, capsys, monkeypatch, extra, message):
    _refuse_work(monkeypatch)
    x, y = pair_files
    assert main(["match", str(x), str(y), "--out", str(tmp_path / "m.txt"), *extra]) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1


def test_pairs_file_errors_name_the_line(tmp_path, pair_files, capsys):
    x, y = pair_files
    (tmp_path / "p.txt").write_text(f"{x} {y}\n{x}\n")
    assert main(["match", "--pairs", str(tmp_path / "p.txt"), "--out-dir", str(tmp_path / "o")]) == 2
    assert "p.txt:2: expected two mesh paths" in capsys.readouterr().err
    (tmp_path / "p.txt").write_text(f"{x} missing.off\n")
    assert main(["match", "--pairs", str(tmp_path / "p.txt"), "--out-dir", str(tmp_path / "o")]) == 2
    assert "missing.off (line 1)" in capsys.readouterr().err
    assert main(["match", "--pairs", str(tmp_path / "p.txt")]) == 2
    assert "--pairs needs --out-dir" in capsys.readouterr().err


# ------------------------------------------------------------------ Ctrl-C
def _default_sigint() -> None:
    """In the child before exec: Ctrl-C as a terminal delivers it. A test run started in the
    background of a non-interactive shell inherits SIGINT ignored, and so would the CLI."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def test_ctrl_c_prints_one_line_and_exits_130(tmp_path):
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen([sys.executable, "-m", "torch_fmaps.cli", "demo", "--out", str(tmp_path), "--n-verts",
                             "3000"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
                            preexec_fn=_default_sigint)
    first = proc.stdout.readline()  # "making synthetic pair ...": the work has started
    assert first.startswith("making synthetic pair")
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "Traceback" not in err and err.strip().splitlines()[-1].startswith("torch-fmaps demo: interrupted")
    assert not (tmp_path / "map.txt").exists()


def test_ctrl_c_stops_the_worker_processes(dataset, tmp_path):
    proc = subprocess.Popen([sys.executable, "-m", "torch_fmaps.cli", "eval", str(dataset), "--workers", "2",
                             "--k", "16", "--k-final", "30", "--out", str(tmp_path)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, preexec_fn=_default_sigint)
    seen = b""
    while b"pairs:" not in seen:  # the progress bar: the pool is starting its workers
        chunk = os.read(proc.stderr.fileno(), 256)
        assert chunk, seen
        seen += chunk
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert b"Traceback" not in err and b"torch-fmaps eval: interrupted" in err
    assert not (tmp_path / "pairs.tsv").exists()


# ------------------------------------------------------------------ adaptation progress
def test_adaptation_shows_progress(capsys):
    from torch_fmaps.adapt import adapt
    from torch_fmaps.nn.model import DescriptorModel, ModelConfig
    from torch_fmaps.spectral import SpectralBasis

    mesh = bumpy_sphere(2)
    basis = SpectralBasis.from_mesh(mesh, 30)
    model = DescriptorModel(ModelConfig(n_wks=8, k_diffusion=20, out_channels=6, width=8, n_blocks=1))
    adapt(model, mesh, mesh, basis, basis, steps=2, progress=True)
    err = capsys.readouterr().err
    assert "adapting" in err and "2/2" in err and "loss=" in err


# ------------------------------------------------------------------ many pairs
def _table(folder: Path) -> list[list[str]]:
    """``pairs.tsv`` without the timing columns (the only ones allowed to differ)."""
    rows = [line.split("\t") for line in (folder / "pairs.tsv").read_text().splitlines()]
    keep = [i for i, name in enumerate(rows[0]) if not name.endswith("_s") and name != "seconds"]
    return [[row[i] for i in keep] for row in rows]


def _summary(out: str) -> list[str]:
    return [line for line in out.splitlines() if line.startswith(("mean geodesic error", "PCK AUC", "6 pairs"))]


def test_eval_on_two_workers_and_two_torchrun_shards_equals_one_process(dataset, tmp_path, capsys):
    args = ["eval", str(dataset), "--k", "16", "--k-final", "30"]
    assert main(args + ["--workers", "1", "--out", str(tmp_path / "one")]) == 0
    one = capsys.readouterr().out
    assert "time per pair: matching" in one and "ground-truth geodesic evaluation" in one
    assert len(_table(tmp_path / "one")) == 7  # header and six pairs
    assert main(args + ["--workers", "2", "--out", str(tmp_path / "two")]) == 0
    two = capsys.readouterr().out
    assert "on 2 processes" in two
    assert _table(tmp_path / "two") == _table(tmp_path / "one") and _summary(two) == _summary(one)

    proc = subprocess.run([sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc-per-node", "2",
                           "-m", "torch_fmaps.cli", *args, "--out", str(tmp_path / "shards")],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert _table(tmp_path / "shards") == _table(tmp_path / "one") and _summary(proc.stdout) == _summary(one)
    assert proc.stdout.count("mean geodesic error") == 1  # rank 0 alone prints


def test_eval_says_how_often_the_reserve_ran_and_writes_every_score(dataset, tmp_path, capsys):
    args = ["eval", str(dataset), "--k", "16", "--k-final", "30", "--max-pairs", "1", "--workers", "1"]
    assert main(args + ["--reserve-below", "2", "--out", str(tmp_path / "on")]) == 0  # scores are at most 1
    assert "reserve: ran on 1 of 1 pairs (pick scored below 2)" in capsys.readouterr().out
    header, row = _table(tmp_path / "on")
    scores = dict(item.split(":") for item in row[header.index("scores")].split())
    assert set(scores) == {"learned", "wks", "reserve"} and all(-2 <= float(v) <= 1 for v in scores.values())
    assert main(args + ["--reserve-below", "off", "--out", str(tmp_path / "off")]) == 0
    assert "reserve:" not in capsys.readouterr().out


def test_match_pairs_writes_each_kept_maps_score_and_counts_the_low_ones(dataset, tmp_path, capsys):
    """With ``auto`` the table has the kept map's safeguard score, to find suspect maps without ground
    truth; the maps scoring below ``--reserve-below`` are counted."""
    off = dataset / "off"
    (tmp_path / "pairs.txt").write_text(f"{off / 'humanoid_a0.off'} {off / 'humanoid_a1.off'}\n")
    args = ["match", "--pairs", str(tmp_path / "pairs.txt"), "--workers", "1", "--k", "16", "--k-final", "30"]
    assert main(args + ["--out-dir", str(tmp_path / "a"), "--reserve-below", "2"]) == 0  # scores are at most 1
    assert "1 of 1 maps score below 2 without ground truth" in capsys.readouterr().out
    header, row = _table(tmp_path / "a")
    assert row[header.index("picked")] in ("learned", "wks", "reserve") and -2 <= float(row[header.index("score")]) <= 1


def test_match_pairs_writes_the_maps_of_single_matches(dataset, tmp_path, capsys):
    off = dataset / "off"
    (tmp_path / "broken.off").write_text("OFF\n3 1 0\n0 0 0\n1 0 0\n")  # truncated: a bad pair among good ones
    lines = ["# x y", f"{off / 'humanoid_a0.off'}\t{off / 'humanoid_a1.off'}",
             f"{off / 'quadruped_b0.off'} {off / 'quadruped_b2.off'}", f"broken.off {off / 'humanoid_a1.off'}"]
    (tmp_path / "pairs.txt").write_text("\n".join(lines) + "\n")
    out = tmp_path / "maps"
    assert main(["match", "--pairs", str(tmp_path / "pairs.txt"), "--out-dir", str(out), "--workers", "2"] + FAST) == 2
    captured = capsys.readouterr()
    assert "matched 2 of 3 pairs" in captured.out and "broken.off" in captured.err
    table = _table(out)
    assert [row[2] for row in table[1:]] == ["humanoid_a0__humanoid_a1.txt", "quadruped_b0__quadruped_b2.txt", ""]
    assert table[3][-1]  # the failed pair's error is in the table
    score = table[0].index("score")  # the kept map's safeguard score: none with one descriptor
    assert all(row[score] == "" for row in table[1:])
    for x, y in (("humanoid_a0", "humanoid_a1"), ("quadruped_b0", "quadruped_b2")):
        single = tmp_path / f"{x}.txt"
        assert main(["match", str(off / f"{x}.off"), str(off / f"{y}.off"), "--out", str(single)] + FAST) == 0
        assert (out / f"{x}__{y}.txt").read_text() == single.read_text()
