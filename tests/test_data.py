"""``.vts`` ground truth and dataset folders in the TOSCA_r layout."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from torch_fmaps.data import DatasetError, PairDataset, ShapeDataset, read_vts, shape_class, write_vts

from conftest import bumpy_sphere


# ------------------------------------------------------------------ .vts
def test_vts_round_trip_is_one_based_on_disk(tmp_path):
    idx = torch.tensor([0, 5, 5, 2, 9])  # repeats are legal (TOSCA_r wolves)
    path = write_vts(tmp_path / "a.vts", idx)
    assert path.read_text().split() == ["1", "6", "6", "3", "10"]
    assert torch.equal(read_vts(path, n_verts=10), idx)
    assert read_vts(path).dtype == torch.int64


def test_vts_tolerates_blank_lines_and_whitespace(tmp_path):
    path = tmp_path / "b.vts"
    path.write_text(" 3\n\n1 \r\n2\n\n")
    assert torch.equal(read_vts(path, n_verts=3), torch.tensor([2, 0, 1]))


@pytest.mark.parametrize(
    ("text", "n_verts", "message"),
    [
        ("1\n0\n2\n", None, r"1-based.*shifted"),
        ("1\n4\n", 3, "exceeds the mesh's 3 vertices"),
        ("1\n2.5\n", None, r"bad.vts:2: .2.5. is not a vertex index"),
        ("1 2\n", None, "one integer per line"),
        ("\n\n", None, "empty"),
    ],
)
def test_bad_vts_files_name_the_problem(tmp_path, text, n_verts, message):
    path = tmp_path / "bad.vts"
    path.write_text(text)
    with pytest.raises(DatasetError, match=message) as info:
        read_vts(path, n_verts=n_verts)
    assert "bad.vts" in str(info.value)


def test_missing_vts_file(tmp_path):
    with pytest.raises(DatasetError, match="no such"):
        read_vts(tmp_path / "nope.vts")


def test_write_vts_refuses_negative_or_float(tmp_path):
    with pytest.raises(DatasetError):
        write_vts(tmp_path / "x.vts", torch.tensor([-1, 2]))
    with pytest.raises(DatasetError):
        write_vts(tmp_path / "x.vts", torch.tensor([1.0]))


def test_shape_class():
    assert shape_class("cat10") == "cat"
    assert shape_class("victoria0") == "victoria"
    assert shape_class("42") == "42"


# ------------------------------------------------------------------ dataset folders
@pytest.fixture
def tiny_dataset(tmp_path) -> Path:
    """Three procedural shapes (two classes) in the TOSCA_r layout."""
    root = tmp_path / "tiny"
    (root / "corres").mkdir(parents=True)
    for name, seed in [("blob0", 0), ("blob1", 1), ("rock0", 2)]:
        mesh = bumpy_sphere(1, seed=seed)
        mesh.save(root / "off" / f"{name}.off")
        gt = torch.arange(0, mesh.n_verts, 3)
        write_vts(root / "corres" / f"{name}.vts", gt)
        if name.startswith("blob"):
            write_vts(root / "corres" / f"{name}.sym.vts", gt.flip(0))
    (root / "test_pairs.txt").write_text("blob0\tblob1\nblob1\tblob0\n")
    return root


def test_dataset_lists_shapes_pairs_and_classes(tiny_dataset):
    ds = ShapeDataset(tiny_dataset)
    assert ds.shapes == ["blob0", "blob1", "rock0"]
    assert ds.pairs == [("blob0", "blob1"), ("blob1", "blob0")]
    assert ds.classes() == {"blob": ["blob0", "blob1"], "rock": ["rock0"]}
    assert ds.intra_class_pairs() == [("blob0", "blob1"), ("blob1", "blob0")]
    assert "3 shapes" in repr(ds)


def test_dataset_loads_lazily_and_caches(tiny_dataset):
    ds = ShapeDataset(tiny_dataset)
    assert ds._meshes == {}
    mesh = ds.mesh("blob0")
    assert ds.mesh("blob0") is mesh
    assert torch.equal(ds.gt("blob0"), torch.arange(0, mesh.n_verts, 3))
    assert ds.sym_gt("rock0") is None


def test_pair_dataset_items(tiny_dataset):
    pairs = PairDataset(tiny_dataset)
    assert len(pairs) == 2
    item = pairs[1]
    assert (item.name_x, item.name_y) == ("blob1", "blob0")
    assert item.gt_x.shape == item.gt_y.shape
    assert torch.equal(item.sym_gt_x, item.gt_x.flip(0))
    assert item.mesh_x.n_verts == bumpy_sphere(1).n_verts


def test_dataset_errors(tiny_dataset, tmp_path):
    with pytest.raises(DatasetError, match="off/"):
        ShapeDataset(tmp_path / "nowhere")
    ds = ShapeDataset(tiny_dataset)
    with pytest.raises(DatasetError, match="unknown shape 'cat0'"):
        ds.mesh("cat0")
    (tiny_dataset / "test_pairs.txt").write_text("blob0\tblob1\nblob0 blob9\n")
    with pytest.raises(DatasetError, match=r"test_pairs.txt:2.*blob9"):
        ShapeDataset(tiny_dataset).pairs
    (tiny_dataset / "test_pairs.txt").write_text("blob0\n")
    with pytest.raises(DatasetError, match="two shape names"):
        ShapeDataset(tiny_dataset).pairs
    (tiny_dataset / "test_pairs.txt").unlink()
    with pytest.raises(DatasetError, match="no pairs"):
        PairDataset(tiny_dataset)
    write_vts(tiny_dataset / "corres" / "rock0.vts", torch.tensor([0, 1]))
    with pytest.raises(DatasetError, match="share a ground truth"):
        ShapeDataset(tiny_dataset).pair("blob0", "rock0")


def test_ground_truth_checked_against_its_mesh(tiny_dataset):
    n = bumpy_sphere(1).n_verts
    write_vts(tiny_dataset / "corres" / "blob0.vts", torch.tensor([0, n]))
    with pytest.raises(DatasetError, match=f"exceeds the mesh's {n} vertices"):
        ShapeDataset(tiny_dataset).gt("blob0")
    (tiny_dataset / "corres" / "blob1.vts").unlink()
    with pytest.raises(DatasetError, match="no ground truth"):
        ShapeDataset(tiny_dataset).gt("blob1")


# ------------------------------------------------------------------ real data
def test_tosca_r_layout(data_dir):
    ds = ShapeDataset(data_dir / "TOSCA_r")
    assert len(ds.shapes) == 76
    assert len(ds.pairs) == 284
    assert set(ds.classes()) == {"cat", "centaur", "david", "dog", "horse", "michael", "victoria", "wolf"}
    assert all(shape_class(x) == shape_class(y) for x, y in ds.pairs)
    wolf = ds.gt("wolf0")
    assert wolf.numel() == 5000 and wolf.unique().numel() < 5000  # repeated indices kept
    assert int(wolf.max()) < ds.mesh("wolf0").n_verts
    assert ds.sym_gt("wolf0").shape == wolf.shape
