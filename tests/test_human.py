"""The ``human`` synthetic family (Anny bodies): poses, the mesh remesher, ground truth, sides.

Tests marked ``anny`` need the optional package and its data cache (the first ``anny.Anny()`` on a
machine builds it in minutes); they are deselected by default and run with ``-m anny``
(``.ci/run`` has a step for them). The others run everywhere.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace

import numpy as np
import pytest
import torch

from torch_fmaps import TriangleMesh
from torch_fmaps.geometry import surface_area, unique_edges
from torch_fmaps.synthetic import PairConfig, make_pair
from torch_fmaps.cli.parser import add_synth_parser
from torch_fmaps.synthetic.groundtruth import closest_points_on_mesh
from torch_fmaps.synthetic.human_pose import DOFS, mirror_rotvecs, pose_rotvecs, random_pose_angles
from torch_fmaps.synthetic.mesh_remesh import midpoint_subdivision, remesh_mesh

HUMAN = PairConfig(kinds=("human",), human_n_verts=(3000, 8000))


def _closed_genus0(faces: np.ndarray, n_verts: int) -> bool:
    _, counts = unique_edges(faces)
    return bool(np.all(counts == 2)) and n_verts - counts.size + faces.shape[0] == 2


def _icosphere(subdivisions: int) -> tuple[np.ndarray, np.ndarray]:
    t = (1 + 5 ** 0.5) / 2
    verts = np.array([[-1, t, 0], [1, t, 0], [-1, -t, 0], [1, -t, 0], [0, -1, t], [0, 1, t],
                      [0, -1, -t], [0, 1, -t], [t, 0, -1], [t, 0, 1], [-t, 0, -1], [-t, 0, 1]], float)
    faces = np.array([[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9], [5, 11, 4],
                      [11, 10, 2], [10, 7, 6], [7, 1, 8], [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8],
                      [3, 8, 9], [4, 9, 5], [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1]])
    for _ in range(subdivisions):
        verts, faces = midpoint_subdivision(verts, faces)
    return verts / np.linalg.norm(verts, axis=1, keepdims=True), faces


# ------------------------------------------------------------------ without anny
def test_missing_anny_says_how_to_install(monkeypatch):
    from torch_fmaps.synthetic import human_body

    monkeypatch.setitem(sys.modules, "anny", None)  # import anny now raises ImportError
    monkeypatch.setattr(human_body, "_BODY", [])
    with pytest.raises(ImportError, match=r'pip install -e "\.\[humans\]"'):
        make_pair(0, HUMAN)


def test_first_build_of_the_anny_cache_is_announced(monkeypatch, capsys):
    from torch_fmaps.synthetic import human_body

    class SlowAnny:  # stands in for the anny module while it builds its cache
        @staticmethod
        def Anny(skinning_method: str):
            time.sleep(1.5)
            return f"model ({skinning_method})"

    class BrokenAnny:
        @staticmethod
        def Anny(skinning_method: str):
            raise OSError("disk full")

    monkeypatch.setattr(human_body, "_anny_cache_is_empty", lambda: True)
    assert human_body._build_model(SlowAnny) == "model (lbs)"
    err = capsys.readouterr().err
    assert "once per machine" in err and "anny cache" in err and "elapsed" in err
    with pytest.raises(OSError, match="disk full"):  # an error in the build reaches the caller
        human_body._build_model(BrokenAnny)


def test_unknown_family_is_refused():
    with pytest.raises(ValueError, match="human"):
        PairConfig(kinds=("humans",))
    with pytest.raises(ValueError, match="human_n_verts"):
        PairConfig(human_n_verts=(5000, 3000))
    with pytest.raises(ValueError, match="human_noise"):
        PairConfig(human_noise=-0.1)


def test_config_key_of_creature_configurations_is_unchanged():
    """Caches written before the human family keep their directory: ``human_n_verts`` stays out
    of the key at its default (this is the key of ``PairConfig()`` since cache v3)."""
    assert PairConfig().key() == "b54d5d033a3a"
    assert PairConfig(human_n_verts=(3000, 6000)).key() != PairConfig().key()
    assert PairConfig(human_noise=0.0).key() == PairConfig().key()
    assert PairConfig(human_noise=0.2).key() != PairConfig().key()


def test_human_generator_version_keys_only_configurations_with_humans(monkeypatch):
    from torch_fmaps.synthetic import pairs

    before = PairConfig().key(), HUMAN.key()
    monkeypatch.setattr(pairs, "HUMAN_GENERATOR_VERSION", pairs.HUMAN_GENERATOR_VERSION + 1)
    assert PairConfig().key() == before[0] and HUMAN.key() != before[1]


def test_synth_parser_takes_families():
    parser = argparse.ArgumentParser()
    add_synth_parser(parser.add_subparsers())
    assert parser.parse_args(["synth", "--family", "human", "out"]).kinds == "human"
    assert parser.parse_args(["synth", "--kinds", "human,quadruped", "out"]).kinds == "human,quadruped"
    assert parser.parse_args(["synth", "--family", "human", "--shared-mesh", "out"]).shared_mesh
    assert not parser.parse_args(["synth", "out"]).shared_mesh


def test_export_records_the_shared_mesh_option(tmp_path):
    from torch_fmaps.synthetic.export import export_dataset

    out = export_dataset(tmp_path / "ff", 1, seed=3, n_verts=600, kinds=("freeform",), shared_mesh=True,
                         sheet=False, progress=False)
    assert json.loads((out / "synthetic.json").read_text())["config"]["human_shared_mesh"] is True


def test_midpoint_subdivision_keeps_the_surface_closed():
    verts, faces = _icosphere(1)
    fine_v, fine_f = midpoint_subdivision(verts, faces)
    assert fine_f.shape[0] == 4 * faces.shape[0] and _closed_genus0(fine_f, len(fine_v))
    assert surface_area(fine_v, fine_f) == pytest.approx(surface_area(verts, faces), rel=1e-12)
    np.testing.assert_array_equal(fine_v[: len(verts)], verts)


def test_mesh_remesher_gives_new_closed_meshes_on_the_surface():
    verts, faces = _icosphere(4)  # 2562 vertices
    meshes = []
    for seed in (0, 1):
        new_faces, face, bary = remesh_mesh(verts, faces, 700, np.random.default_rng(seed))
        assert face.shape == (700,) and new_faces.shape == (2 * 700 - 4, 3)
        assert _closed_genus0(new_faces, 700)
        assert np.all(bary >= -1e-12) and np.allclose(bary.sum(1), 1)
        points = np.einsum("qc,qcd->qd", bary, verts[faces[face]])
        _, _, dist = closest_points_on_mesh(points, verts, faces)
        assert dist.max() < 1e-12  # every vertex is a point of the input mesh
        tri = points[new_faces]
        volume = np.einsum("md,md->m", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum() / 6
        assert volume > 0.9 * 4 / 3 * np.pi  # outward and not collapsed
        meshes.append(points)
    assert not np.allclose(meshes[0], meshes[1])  # another draw, other vertices


def test_pose_angles_stay_within_the_limits_and_cover_them():
    rng = np.random.default_rng(0)
    lo = np.array([d.lo for d in DOFS])
    hi = np.array([d.hi for d in DOFS])
    draws = np.array([np.concatenate(random_pose_angles(rng)) for _ in range(400)])
    assert np.all(draws >= np.tile(lo, 2) - 1e-9) and np.all(draws <= np.tile(hi, 2) + 1e-9)
    span = (draws.max(0) - draws.min(0)) / np.tile(hi - lo, 2)
    assert np.all(span > 0.5), [d.name for d, s in zip(DOFS * 2, span) if s <= 0.5]


def test_equal_angles_give_a_mirror_symmetric_pose():
    labels = sorted({b for d in DOFS for b in d.bones} | {b[:-2] + ".R" for d in DOFS for b in d.bones
                                                         if b.endswith(".L")})
    axes = {name: np.array([0.6, -0.48, 0.64]) for name in
            ("upper_arm", "forearm", "elbow", "palm", "finger", "thumb")}
    left, _ = random_pose_angles(np.random.default_rng(3))
    rotvecs = pose_rotvecs(left, left, labels, axes)
    index = {b: i for i, b in enumerate(labels)}
    sided = [b for b in labels if b.endswith(".L")]
    assert len(sided) > 10
    for b in sided:
        np.testing.assert_allclose(rotvecs[index[b[:-2] + ".R"]], mirror_rotvecs(rotvecs[index[b]]))
    assert np.abs(rotvecs[[index[b] for b in sided]]).max() > 0.1  # a pose, not the rest


# ------------------------------------------------------------------ with anny
@pytest.fixture(scope="module")
def human_pair():
    pytest.importorskip("anny")
    return make_pair(4, HUMAN)


@pytest.fixture(scope="module")
def human_shapes():
    pytest.importorskip("anny")
    from torch_fmaps.synthetic.human import make_human_shapes

    return make_human_shapes(4, 2, HUMAN)


@pytest.mark.anny
def test_anny_body_is_one_closed_symmetric_component():
    pytest.importorskip("anny")
    from torch_fmaps.synthetic.human_body import anny_body

    body = anny_body()
    assert _closed_genus0(body.faces, len(body.vertices))
    assert np.array_equal(np.unique(body.faces), np.arange(len(body.vertices)))  # eyes etc. dropped
    assert np.mean(body.mirror[body.mirror] == np.arange(len(body.mirror))) > 0.99  # an involution
    # the mirror map swaps the sides (and keeps the midline)
    assert np.corrcoef(body.side, body.side[body.mirror])[0, 1] < -0.99


@pytest.mark.anny
def test_human_pair_meshes_are_closed_and_independent(human_pair):
    pair = human_pair
    lo, hi = HUMAN.human_n_verts
    for mesh in (pair.x, pair.y):
        mesh.validate()
        assert _closed_genus0(mesh.faces.numpy(), mesh.n_verts)
        assert lo - 1 <= mesh.n_verts <= hi + 1
    assert pair.kind == "human"
    faces_x = {tuple(f) for f in np.sort(pair.x.faces.numpy(), axis=1)}
    mapped = np.sort(pair.p2p_yx.numpy()[pair.y.faces.numpy()], axis=1)
    assert np.mean([tuple(f) in faces_x for f in mapped]) < 0.5  # unrelated triangles
    assert abs(pair.x.n_verts - pair.y.n_verts) > 0 or not torch.equal(pair.x.faces, pair.y.faces)


@pytest.mark.anny
def test_human_pairs_are_deterministic(human_pair):
    again = make_pair(4, HUMAN)
    for name in ("x", "y"):
        assert torch.equal(getattr(again, name).verts, getattr(human_pair, name).verts)
        assert torch.equal(getattr(again, name).faces, getattr(human_pair, name).faces)
    assert torch.equal(again.p2p_yx, human_pair.p2p_yx) and torch.equal(again.side_y, human_pair.side_y)


@pytest.mark.anny
def test_ground_truth_round_trip_is_near_identity(human_shapes):
    from torch_fmaps.synthetic.human import human_ground_truth

    _, (x, y) = human_shapes
    p2p_yx = human_ground_truth(x, y)[0]
    p2p_xy = human_ground_truth(y, x)[0]
    edges, _ = unique_edges(x.faces)
    edge = np.linalg.norm(x.rest_verts[edges[:, 0]] - x.rest_verts[edges[:, 1]], axis=1).mean()
    back = np.linalg.norm(x.rest_verts[p2p_yx[p2p_xy]] - x.rest_verts, axis=1)
    assert np.median(back) < 0.5 * edge and np.quantile(back, 0.99) < 2.0 * edge


@pytest.mark.anny
def test_ground_truth_is_near_isometric_in_the_poses(human_pair):
    g = human_pair.geodesic_distortion(n_samples=40)
    assert g.correlation > 0.98, g


@pytest.mark.anny
def test_side_labels_follow_the_map_and_flip_under_the_mirror(human_pair, human_shapes):
    pair = human_pair
    side_x, side_y = pair.side_x.numpy(), pair.side_y.numpy()
    sided = side_y != 0
    assert 0.3 < sided.mean() < 0.9
    assert np.mean(side_x[pair.p2p_yx.numpy()][sided] == side_y[sided]) > 0.97
    assert np.mean(side_x[pair.p2p_sym_yx.numpy()][sided] == -side_y[sided]) > 0.97
    from torch_fmaps.metrics import side_swap_rate

    assert side_swap_rate(pair.p2p_yx, pair.side_x, pair.side_y) < 0.01
    assert side_swap_rate(pair.p2p_sym_yx, pair.side_x, pair.side_y) > 0.97
    # the body's left is at +x in the canonical pose
    _, (x, _) = human_shapes
    assert x.rest_verts[x.side == -1, 0].min() > -0.02 and x.rest_verts[x.side == 1, 0].max() < 0.02


@pytest.mark.anny
def test_ground_truth_keeps_and_mirror_reverses_the_orientation(human_pair):
    """Both meshes are outward oriented, so the true map carries y's triangles to consistently
    oriented ones of x, and the mirrored ground truth (a reflection) reverses them."""
    from torch_fmaps.metrics import orientation_agreement

    pair = human_pair
    assert orientation_agreement(pair.p2p_yx, pair.x, pair.y) > 0.9
    assert orientation_agreement(pair.p2p_sym_yx, pair.x, pair.y) < 0.1


@pytest.mark.anny
def test_human_pairs_are_cached_with_sides(tmp_path, human_pair):
    from torch_fmaps.synthetic.dataset import SyntheticPairDataset

    ds = SyntheticPairDataset([4], HUMAN, cache_dir=tmp_path)
    item = ds[0]
    again = SyntheticPairDataset([4], HUMAN, cache_dir=tmp_path)[0]
    for name in ("p2p_yx", "side_x", "side_y", "p2p_sym_yx"):
        assert torch.equal(item[name], getattr(human_pair, name)) and torch.equal(again[name], item[name])
    assert len(list(tmp_path.glob(f"synthetic-v*-{HUMAN.key()}/*.npz"))) == 1
    assert isinstance(item["x"], TriangleMesh) and item["kind"] == "human"


@pytest.mark.anny
def test_phenotype_noise_changes_the_body_not_the_mapping_quality():
    pytest.importorskip("anny")
    noisy = make_pair(5, replace(HUMAN, noise=0.15))
    clean = make_pair(5, HUMAN)
    assert not torch.allclose(noisy.y.verts, clean.y.verts)
    g = noisy.geodesic_distortion(n_samples=30)
    assert g.correlation > 0.9
    # human_noise adds to noise for the human family only: the same two people
    two_people = make_pair(5, replace(HUMAN, human_noise=0.15))
    assert torch.equal(two_people.x.verts, noisy.x.verts) and torch.equal(two_people.y.verts, noisy.y.verts)


@pytest.mark.anny
def test_shared_mesh_gives_one_connectivity_and_identity_ground_truth(human_pair):
    pytest.importorskip("anny")
    shared = make_pair(4, replace(HUMAN, human_shared_mesh=True))
    assert torch.equal(shared.x.faces, shared.y.faces)
    assert shared.x.n_verts != human_pair.x.n_verts or not torch.equal(shared.x.faces, human_pair.x.faces)
    # one person in two poses: every vertex of y is the same body point as x's vertex of that index
    assert torch.mean((shared.p2p_yx == torch.arange(shared.y.n_verts)).double()) > 0.99
    assert not torch.allclose(shared.x.verts, shared.y.verts)  # two poses
    assert HUMAN.key() != replace(HUMAN, human_shared_mesh=True).key()


def test_human_noise_leaves_the_creatures_as_they_were():
    config = PairConfig(kinds=("freeform",), n_verts=800)
    plain, with_noise = make_pair(3, config), make_pair(3, replace(config, human_noise=0.3))
    assert torch.equal(plain.x.verts, with_noise.x.verts) and torch.equal(plain.y.verts, with_noise.y.verts)


@pytest.mark.anny
def test_export_writes_human_classes_with_mirrored_ground_truth(tmp_path):
    pytest.importorskip("anny")
    from torch_fmaps.data import ShapeDataset, shape_class
    from torch_fmaps.synthetic.export import export_dataset

    out = export_dataset(tmp_path / "humans", 1, seed=3, config=HUMAN, sheet=False, progress=False)
    ds = ShapeDataset(out)
    (a, b), = ds.pairs
    assert a.startswith("human_") and shape_class(a) == shape_class(b)
    pair = ds.pair(a, b)
    assert pair.sym_gt_x is not None and pair.sym_gt_x.shape == pair.gt_x.shape
    meta = json.loads((out / "synthetic.json").read_text())["creatures"][0]
    assert meta["kind"] == "human" and set(meta["phenotype"]) == {"gender", "age", "muscle", "weight",
                                                                  "height", "proportions"}
    np.testing.assert_array_equal(pair.gt_x.numpy(), np.arange(pair.mesh_x.n_verts))  # x is shape 0
    shared = ShapeDataset(export_dataset(tmp_path / "shared", 1, seed=3, config=replace(HUMAN, human_shared_mesh=True),
                                         sheet=False, progress=False))
    pair_shared = shared.pair(*shared.pairs[0])
    assert torch.equal(pair_shared.mesh_x.faces, pair_shared.mesh_y.faces)
    assert torch.mean((pair_shared.gt_x == pair_shared.gt_y).double()) > 0.99  # one connectivity, one body
    # on shape 0 the mirrored ground truth is a map of x to itself that swaps the sides: moved
    # almost everywhere, and an involution up to the rounding of two nearest-vertex steps
    sym = pair.sym_gt_x.numpy()
    verts = pair.mesh_x.verts.numpy()
    edges, _ = unique_edges(pair.mesh_x.faces.numpy())
    edge = np.linalg.norm(verts[edges[:, 0]] - verts[edges[:, 1]], axis=1).mean()
    assert np.mean(np.linalg.norm(verts[sym] - verts, axis=1) > 2 * edge) > 0.8
    back = np.linalg.norm(verts[sym[sym]] - verts, axis=1)
    assert np.median(back) < 0.5 * edge and np.quantile(back, 0.99) < 3 * edge
