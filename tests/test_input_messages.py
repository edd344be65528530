"""Bad input files get one clear error naming the problem and the fix (issue 13).

Truncated OFF files, garbage bytes, unknown suffixes, point clouds, meshes too small for the
learned descriptor and corrupt model files; each through the library and, for a few, the CLI
(exit 2 and one line on stderr). The fixtures are small files written into ``tmp_path``.
"""

from __future__ import annotations

import shutil
import sys

import numpy as np
import pytest
import torch
import trimesh

from torch_fmaps.errors import CheckpointError, MeshError, ShapeError
from torch_fmaps.mesh import TriangleMesh
from torch_fmaps.nn.model import SHIPPED_MODEL, DescriptorModel, ModelConfig

FORMATS = "OFF, OBJ, PLY or STL"


@pytest.fixture(scope="module")
def sphere() -> trimesh.Trimesh:
    """A 162-vertex, 320-face icosphere."""
    return trimesh.creation.icosphere(subdivisions=2)


def off_lines(mesh: trimesh.Trimesh, keyword: str = "OFF", colour: str = "") -> list[str]:
    """The lines of an ASCII OFF file of ``mesh`` (``colour`` appended to each vertex line)."""
    verts = [f"{x:.9g} {y:.9g} {z:.9g}{colour}" for x, y, z in mesh.vertices]
    faces = [f"3 {i} {j} {k}" for i, j, k in mesh.faces]
    return [keyword, f"{len(verts)} {len(faces)} 0", *verts, *faces]


def write(path, lines: list[str]):
    path.write_text("\n".join(lines) + "\n")
    return path


# ------------------------------------------------------------ truncated OFF
@pytest.mark.parametrize("edit, expected", [
    (lambda ls: ls[:-2], "truncated OFF file: header declares 320 faces, file has 318; re-export the mesh"),
    (lambda ls: [ls[0], "162 330 0", *ls[2:]], "truncated OFF file: header declares 330 faces, file has 320"),
    (lambda ls: [ls[0], "212 320 0", *ls[2:]], "truncated OFF file: header declares 212 vertices, file has 162"),
    (lambda ls: ls[:100], "truncated OFF file: header declares 162 vertices, file has 98; "
                          "header declares 320 faces, file has 0"),
    (lambda ls: [ls[0], "162 318 0", *ls[2:]],
     "OFF file longer than its header says: header declares 318 faces, file has 320; fix the header counts"),
    (lambda ls: [ls[0], "150 320 0", *ls[2:]],
     "OFF file longer than its header says: header declares 150 vertices, file has 162"),
], ids=["last-2-faces-cut", "10-faces-too-many", "50-vertices-too-many", "cut-in-vertices",
        "2-faces-too-few", "12-vertices-too-few"])
def test_off_counts_must_match_the_header(tmp_path, sphere, edit, expected):
    path = write(tmp_path / "cut.off", edit(off_lines(sphere)))
    with pytest.raises(MeshError) as err:
        TriangleMesh.load(path)
    assert str(err.value).startswith(f"{path}: {expected}")


def test_count_check_covers_files_read_by_trimesh(tmp_path, sphere):
    """COFF (colour columns) and polygon faces go through trimesh, after the same count check."""
    coff = off_lines(sphere, "COFF", " 0.5 0.5 0.5 1")
    quads = ["OFF", "4 1 0", "0 0 0", "1 0 0", "1 1 0", "0 1 0", "4 0 1 2 3"]
    # well-formed, they load with trimesh's arrays
    full = TriangleMesh.load(write(tmp_path / "c.off", coff))
    assert torch.allclose(full.verts, torch.from_numpy(sphere.vertices), atol=1e-8)
    assert np.array_equal(full.faces.numpy(), sphere.faces)
    assert TriangleMesh.load(write(tmp_path / "q.off", quads), validate=False).n_faces == 2
    with pytest.raises(MeshError, match=r"truncated OFF file: header declares 320 faces, file has 317"):
        TriangleMesh.load(write(tmp_path / "c_cut.off", coff[:-3]))
    with pytest.raises(MeshError, match=r"truncated OFF file: header declares 2 faces, file has 1"):
        TriangleMesh.load(write(tmp_path / "q_cut.off", [quads[0], "4 2 0", *quads[2:]]))
    homogeneous = off_lines(sphere, "4OFF", " 1")
    with pytest.raises(MeshError, match=r"truncated OFF file: header declares 320 faces, file has 319"):
        TriangleMesh.load(write(tmp_path / "h_cut.off", homogeneous[:-1]))


def test_valid_off_reads_as_before(tmp_path, sphere):
    """The count check leaves a well-formed file's arrays alone (counts on the keyword line too)."""
    lines = off_lines(sphere)
    for name, text in (("a.off", lines), ("b.off", [f"OFF {lines[1]}", "# comment", *lines[2:], ""])):
        mesh = TriangleMesh.load(write(tmp_path / name, text))
        assert mesh.n_verts == 162 and np.array_equal(mesh.faces.numpy(), sphere.faces)
        assert torch.allclose(mesh.verts, torch.from_numpy(sphere.vertices), atol=1e-8)


def test_malformed_off_header(tmp_path):
    with pytest.raises(MeshError, match=r"bad.off: malformed OFF header: expected the counts"):
        TriangleMesh.load(write(tmp_path / "bad.off", ["OFF", "three 1 0", "0 0 0"]))


# ------------------------------------------------------------ garbage and unknown files
@pytest.mark.parametrize("suffix", [".off", ".ply", ".obj", ".stl", ".OFF"])
def test_random_bytes_are_not_a_mesh(tmp_path, suffix):
    path = tmp_path / f"noise{suffix}"
    path.write_bytes(np.random.default_rng(0).bytes(4000))
    with pytest.raises(MeshError) as err:
        TriangleMesh.load(path)
    message = str(err.value)
    assert message.startswith(f"{path}: could not be read as a mesh (")
    assert f"torch_fmaps reads triangle meshes in {FORMATS}" in message
    assert "module" not in message.lower()


def test_non_utf8_text_without_the_optional_decoder(tmp_path, monkeypatch):
    """trimesh decodes non-UTF-8 text with charset_normalizer, which a fresh install may lack:
    the error must not read like a missing dependency."""
    monkeypatch.setitem(sys.modules, "charset_normalizer", None)  # import raises ImportError
    path = tmp_path / "latin.obj"
    path.write_bytes(bytes(range(128, 256)) * 8)
    with pytest.raises(MeshError) as err:
        TriangleMesh.load(path)
    message = str(err.value)
    assert "could not be read as a mesh" in message and FORMATS in message
    assert "module" not in message.lower() and "charset" not in message


@pytest.mark.parametrize("name, shown", [("cloud.xyz", "'.xyz'"), ("notes.txt", "'.txt'"),
                                         ("mesh", "(no file suffix)")])
def test_unknown_suffix(tmp_path, name, shown):
    path = tmp_path / name
    path.write_text("0 0 0\n1 0 0\n")
    with pytest.raises(MeshError) as err:
        TriangleMesh.load(path)
    assert str(err.value).startswith(f"{path}: unsupported mesh format {shown}: use {FORMATS}")


# ------------------------------------------------------------ point clouds
def test_vertices_only_files_are_point_clouds(tmp_path, sphere):
    verts = sphere.vertices
    trimesh.PointCloud(verts).export(tmp_path / "cloud.ply")
    write(tmp_path / "cloud.obj", [f"v {x} {y} {z}" for x, y, z in verts])
    write(tmp_path / "cloud.off", ["OFF", f"{len(verts)} 0 0", *(f"{x} {y} {z}" for x, y, z in verts)])
    for name in ("cloud.ply", "cloud.obj", "cloud.off"):
        path = tmp_path / name
        with pytest.raises(MeshError) as err:
            TriangleMesh.load(path)
        assert str(err.value).startswith(
            f"{path} holds 162 vertices and no faces (a point cloud); torch_fmaps matches triangle "
            "meshes: reconstruct a surface first")
        assert TriangleMesh.load(path, validate=False).n_verts == 162  # unchecked: the vertices


# ------------------------------------------------------------ basis sizes
def tetrahedron(tmp_path):
    return write(tmp_path / "tetra.off", ["OFF", "4 4 0", "0 0 0", "1 0 0", "0 1 0", "0 0 1",
                                          "3 0 2 1", "3 0 1 3", "3 0 3 2", "3 1 2 3"])


def test_learned_descriptor_names_its_own_basis(tmp_path):
    """The network's k_diffusion eigenpairs, not the matching k, need the vertices."""
    model = DescriptorModel(ModelConfig(n_wks=8, k_diffusion=30, out_channels=4, width=8, n_blocks=1))
    mesh = TriangleMesh.load(tetrahedron(tmp_path))
    with pytest.raises(MeshError) as err:
        model.operators(mesh)
    message = str(err.value)
    assert message.startswith("tetra.off: 4 vertices, too few for the learned descriptor")
    assert "k = 30 eigenpairs" in message and "descriptor='wks'" in message


def test_match_names_the_part_that_needs_more_vertices(tmp_path):
    """--k 3 on a tetrahedron: ZoomOut's k_final, the safeguard and the learned descriptor's own
    basis need the vertices, not the k the user gave; each is named with its fix."""
    from torch_fmaps.pipeline import MatchConfig, match

    tetra = TriangleMesh.load(tetrahedron(tmp_path))
    with pytest.raises(MeshError) as err:
        match(tetra, tetra, config=MatchConfig(k=3, k_final=150))
    assert str(err.value) == (
        "tetra.off: 4 vertices, too few for ZoomOut's k_final = 150 eigenpairs, the safeguard of "
        "descriptor='auto' (30 eigenfunctions) and the learned descriptor's operator basis (k = 96 "
        "eigenpairs, the model's k_diffusion); use k_final=3 or less and descriptor='wks', or a mesh "
        "with more than 150 vertices.")
    with pytest.raises(MeshError, match=r"too few for the functional map's k = 5 eigenpairs; use k=3 or less"):
        match(tetra, tetra, config=MatchConfig(k=5, zoomout=False), descriptor="wks")


def test_auto_needs_a_basis_for_its_safeguard(sphere):
    """descriptor='auto' with a 10-eigenpair basis failed on any mesh with 'k_smooth must be in [2, 10]'."""
    from torch_fmaps.pipeline import MatchConfig, match

    mesh = TriangleMesh(sphere.vertices, sphere.faces, name="sphere")
    with pytest.raises(ShapeError, match=r"descriptor='auto' scores its candidate maps in 30 eigenfunctions, "
                                         r"but the basis has only 10 .*use k_final=30 or more"):
        match(mesh, mesh, config=MatchConfig(k=10, zoomout=False))


# ------------------------------------------------------------ model files
@pytest.mark.parametrize("content", ["random", "half"])
def test_corrupt_model_file(tmp_path, content):
    path = tmp_path / "model.pt"
    if content == "random":
        path.write_bytes(np.random.default_rng(1).bytes(5000))
    else:
        shutil.copy(SHIPPED_MODEL, path)
        data = path.read_bytes()
        path.write_bytes(data[: len(data) // 2])
    with pytest.raises(CheckpointError) as err:
        DescriptorModel.load(path)
    message = str(err.value)
    assert message.startswith(f"{path}: unreadable checkpoint: not a readable torch_fmaps model file "
                              "(truncated or corrupt)")
    assert "--model" in message and "train/" in message
    assert "weights_only" not in message


# ------------------------------------------------------------ the CLI
FAST = ["--descriptor", "wks", "--k", "10", "--no-zoomout"]


def cli_error(capsys, argv: list[str]) -> str:
    from torch_fmaps.cli import main

    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0, err
    return err


def test_cli_refuses_bad_files_in_one_line(tmp_path, sphere, capsys):
    good = write(tmp_path / "good.off", off_lines(sphere))
    cut = write(tmp_path / "cut.off", off_lines(sphere)[:-2])
    trimesh.PointCloud(sphere.vertices).export(tmp_path / "cloud.ply")
    out = str(tmp_path / "map.txt")
    err = cli_error(capsys, ["match", str(cut), str(good), "--out", out, *FAST])
    assert err == (f"torch-fmaps match: error: {cut}: truncated OFF file: header declares 320 faces, "
                   "file has 318; re-export the mesh.")
    err = cli_error(capsys, ["match", str(good), str(tmp_path / "cloud.ply"), "--out", out, *FAST])
    assert "cloud.ply holds 162 vertices and no faces (a point cloud)" in err
    noise = tmp_path / "noise.obj"
    noise.write_bytes(np.random.default_rng(2).bytes(3000))
    err = cli_error(capsys, ["match", str(noise), str(good), "--out", out, *FAST])
    assert "noise.obj: could not be read as a mesh" in err and FORMATS in err


def test_cli_names_the_flag_for_the_basis_size(tmp_path, capsys):
    tetra = str(tetrahedron(tmp_path))
    err = cli_error(capsys, ["match", tetra, tetra, "--out", str(tmp_path / "m.txt"), "--k", "3"])
    assert err.startswith("torch-fmaps match: error: tetra.off: 4 vertices, too few for ZoomOut's k_final = 150")
    assert "use --k-final 3 or less" in err and "k = 96" in err and "learned descriptor" in err


def test_cli_refuses_a_corrupt_model_file(tmp_path, sphere, capsys):
    good = write(tmp_path / "good.off", off_lines(sphere))
    model = tmp_path / "model.pt"
    model.write_bytes(np.random.default_rng(3).bytes(2000))
    err = cli_error(capsys, ["match", str(good), str(good), "--out", str(tmp_path / "m.txt"),
                             "--model", str(model), "--k", "10", "--no-zoomout"])
    assert f"{model}: unreadable checkpoint: not a readable torch_fmaps model file" in err
    assert "weights_only" not in err


def test_a_header_of_no_vertices(tmp_path):
    with pytest.raises(MeshError, match=r"none.off: the file holds no vertices; re-export the mesh"):
        TriangleMesh.load(write(tmp_path / "none.off", ["OFF", "0 0 0"]))
