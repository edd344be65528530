"""The README's Python snippets run as written (on meshes made here, saved as x.off / y.off)."""

from __future__ import annotations

import re
from pathlib import Path

import torch

from conftest import bumpy_sphere, random_rotation

README = Path(__file__).resolve().parents[1] / "README.md"


def python_blocks() -> list[str]:
    return re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)


def test_readme_opens_with_demo_and_test_commands():
    first_block = re.search(r"```bash\n(.*?)```", README.read_text(), flags=re.S).group(1)
    lines = [ln for ln in first_block.splitlines() if ln and not ln.startswith("#")]
    assert lines[0].endswith("torch-fmaps demo")
    assert lines[1].endswith("python -m pytest -q")
    ci = (README.parent / ".ci" / "run").read_text()
    assert lines[1] in ci  # CI runs exactly the README's test command


def test_readme_python_snippets_run(tmp_path, monkeypatch):
    mesh = bumpy_sphere(3)
    perm = torch.randperm(mesh.n_verts, generator=torch.Generator().manual_seed(0))
    mesh.save(tmp_path / "x.off")
    moved = type(mesh)(mesh.verts @ random_rotation(2).T, mesh.faces).permuted(perm)
    moved.save(tmp_path / "y.off")
    monkeypatch.chdir(tmp_path)
    blocks = python_blocks()
    assert len(blocks) >= 3
    scope: dict = {"gt_x": perm, "gt_y": torch.arange(mesh.n_verts)}
    for block in blocks:
        exec(compile(block, str(README), "exec"), scope)
    # the snippets computed what they claim
    assert scope["p2p_yx"].shape == (mesh.n_verts,)
    assert scope["result"].errors.strict_x100 < 1.0
    assert torch.isfinite(scope["loss"])
