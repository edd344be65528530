"""Damaged meshes are matched by default: one warning per repaired mesh, a match for every input vertex.

Synthetic meshes first (no data needed), then damaged TOSCA_r pairs (``synthetic.damage``: a
detached sphere, duplicate faces, fins, a hole, a scan's small holes) whose error must stay within
10 % of the clean pair's.
"""

from __future__ import annotations

import warnings
from dataclasses import replace

import numpy as np
import pytest
import torch

import torch_fmaps as tf
from torch_fmaps.cli import main
from torch_fmaps.pipeline import MatchConfig
from torch_fmaps.prepare import MeshRepairWarning
from torch_fmaps.synthetic.damage import (CONTACT_FAR, add_contact, add_detached_sphere, add_fins, add_noise, damage,
                                          duplicate_faces, remove_patches, split_vertices)

from conftest import bent_tube, bumpy_sphere, torus

#: Small bases: the synthetic meshes have 642 vertices.
SMALL = MatchConfig(k=20, k_final=30, zoomout_samples=0)


def match_quietly(mesh_x, mesh_y, **kwargs) -> tuple[tf.MatchResult, list[str]]:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", MeshRepairWarning)
        result = tf.match(mesh_x, mesh_y, **kwargs)
    return result, [str(w.message) for w in caught if issubclass(w.category, MeshRepairWarning)]


def test_repaired_pair_gives_the_clean_map_on_every_input_vertex():
    """Damage that the repair undoes exactly changes nothing: same map and errors as the clean pair,
    and the extra vertices get their stand-in's match."""
    x, y = bumpy_sphere(3, seed=0), bumpy_sphere(3, seed=1)
    n = x.n_verts
    damaged_x = add_detached_sphere(split_vertices(x))
    damaged_y = add_fins(duplicate_faces(y, 4), 3)
    gt = (torch.arange(0, n, 3), torch.arange(0, n, 3))
    clean, notes = match_quietly(x, y, config=SMALL, descriptor=None, gt=gt)
    assert notes == []
    result, notes = match_quietly(damaged_x, damaged_y, config=SMALL, descriptor=None, gt=gt)
    assert len(notes) == 2 and notes[0].startswith("bumpy0+split+sphere: merged 10 duplicate vertices")
    assert result.p2p_yx.shape == (damaged_y.n_verts,)
    assert torch.equal(result.p2p_yx[:n], clean.p2p_yx) and torch.equal(result.p2p_yx_init[:n], clean.p2p_yx_init)
    prep_x, prep_y = result.prepared
    assert set(result.p2p_yx.tolist()) <= set(prep_x.kept.tolist())  # input vertices of x's kept surface
    apex = torch.arange(n, damaged_y.n_verts)
    assert torch.equal(result.p2p_yx[apex], result.p2p_yx[prep_y.kept[prep_y.lift[apex]]])
    assert torch.equal(result.errors.strict, clean.errors.strict)
    # ground truth on x's extra parts is evaluated at its stand-in: a duplicate is its original
    copies = torch.arange(n, n + 10)
    originals = torch.cdist(damaged_x.verts[copies], x.verts).argmin(1)
    moved, _ = match_quietly(damaged_x, damaged_y, config=SMALL, descriptor=None, gt=(copies, originals))
    same, _ = match_quietly(damaged_x, damaged_y, config=SMALL, descriptor=None, gt=(originals, originals))
    assert torch.equal(moved.errors.strict, same.errors.strict)


def test_scan_holes_keep_the_vertices_and_the_one_piece():
    """Twelve small patches: the vertex array is unchanged (ground truth still applies), the faces
    of the removed vertices are gone, the surface stays one piece, with a boundary loop per hole."""
    from torch_fmaps.holes import boundary_loops
    from torch_fmaps.geometry import face_components

    mesh = bumpy_sphere(4, seed=2)
    holed = remove_patches(mesh, 12, (0.002, 0.004), seed=5)
    assert torch.equal(holed.verts, mesh.verts)
    faces = holed.faces.numpy()
    assert 0.02 < 1 - np.unique(faces).size / mesh.n_verts < 0.05  # 12 patches of 0.2-0.4 %, some meeting
    assert np.unique(face_components(faces)).size == 1
    assert 4 <= len(boundary_loops(faces)) <= 14  # a pinch can cut one hole's boundary in two
    assert torch.equal(remove_patches(mesh, 12, (0.002, 0.004), seed=5).faces, holed.faces)


def test_noise_moves_every_vertex_by_its_share_of_the_edge_length():
    mesh = bumpy_sphere(4, seed=2)
    v, f = mesh.verts.numpy(), mesh.faces.numpy()
    edge = np.linalg.norm(v[f] - v[f[:, [1, 2, 0]]], axis=2).mean()
    noisy = add_noise(mesh, 0.3, seed=4)
    assert torch.equal(noisy.faces, mesh.faces)
    step = (noisy.verts - mesh.verts).numpy()
    assert step.std() == pytest.approx(0.3 * edge, rel=0.05)  # 3 x 2562 draws
    assert abs(step.mean()) < 0.05 * edge
    assert torch.equal(add_noise(mesh, 0.3, seed=4).verts, noisy.verts)


def test_contact_grows_two_far_apart_parts_together_with_one_handle():
    """Two 1-rings far apart along the surface but near in 3D (the ends of a bent tube) are joined
    by a band: the vertices stay (two centres unreferenced), every edge has two faces, consistently
    wound, one handle more (Euler characteristic 2 -> 0); a sphere has no such pair."""
    from scipy.sparse.csgraph import dijkstra

    from torch_fmaps.distortion import edge_graph
    from torch_fmaps.geometry import consistently_wound, genus, unique_edges
    from torch_fmaps.holes import boundary_loops

    mesh = bent_tube()
    assert tf.prepare.prepare_mesh(mesh).notes == ()  # a clean closed surface
    grown = add_contact(mesh, seed=3)
    faces = grown.faces.numpy()
    assert torch.equal(grown.verts, mesh.verts)
    centres = np.setdiff1d(np.arange(mesh.n_verts), np.unique(faces))
    assert centres.size == 2
    along = dijkstra(edge_graph(mesh), indices=centres[:1])[0, centres[1]]
    assert along >= CONTACT_FAR * mesh.area ** 0.5
    edges, counts = unique_edges(faces)
    assert (counts == 2).all()
    assert consistently_wound(faces, mesh.n_verts)  # each edge once each way
    assert (mesh.n_verts - 2) - edges.shape[0] + faces.shape[0] == 0
    assert genus(mesh.faces.numpy(), 0) == 0 and genus(faces, 0) == 1 and not boundary_loops(faces)
    holed = damage(bumpy_sphere(3), "hole", seed=0).faces.numpy()
    assert len(boundary_loops(holed)) == 1 and genus(holed, 1) == 0
    assert not consistently_wound(np.concatenate([faces[1:], faces[:1, ::-1]]), mesh.n_verts)  # one face flipped
    assert torch.equal(damage(mesh, "contact", seed=3).faces, grown.faces)
    with pytest.raises(ValueError, match="nothing to grow together"):
        add_contact(bumpy_sphere(3))
    with pytest.raises(ValueError, match="apply 'contact' first"):
        add_contact(add_detached_sphere(mesh))


def test_refined_region_keeps_the_surface_and_the_input_vertices():
    from torch_fmaps.geometry import consistently_wound, genus, unique_edges
    from torch_fmaps.synthetic.damage import refine_region

    mesh = bumpy_sphere(3)
    for levels, curved in ((1, False), (2, False), (1, True), (2, True)):
        dense = refine_region(mesh, 0.25, levels, curved=curved, seed=2)
        faces = dense.faces.numpy()
        assert torch.equal(dense.verts[: mesh.n_verts], mesh.verts)  # ground truth still applies
        if curved:  # lifted a little off the old triangles, outwards on a convex-ish shape
            assert 1 < dense.area / mesh.area < 1.01
        else:  # new vertices on the old triangles
            assert abs(dense.area / mesh.area - 1) < 1e-12
        _, counts = unique_edges(faces)
        assert (counts == 2).all() and consistently_wound(faces, dense.n_verts) and genus(faces) == 0
        assert np.unique(faces).size == dense.n_verts  # every new vertex used: the mesh is conforming
        # a quarter of the faces split into 4 per level, and the few along the region's rim into 2
        grown = dense.faces.shape[0] / mesh.faces.shape[0]
        assert 1.75 ** levels <= grown < 1.1 * 1.75 ** levels
    assert torch.equal(damage(mesh, "density", seed=2).faces, refine_region(mesh, seed=2).faces)


def test_policies_reach_match():
    damaged = add_detached_sphere(bumpy_sphere(3))
    with pytest.raises(tf.MeshError, match="components='largest'"):
        tf.match(damaged, bumpy_sphere(3), config=replace(SMALL, components="error"), descriptor=None)


def write_damaged(tmp_path, mesh, kind, seed=0):
    path = tmp_path / f"{mesh.name.removesuffix('.off')}_{kind}.off"
    damage(mesh, kind, seed=seed).save(path)
    return path


def test_cli_matches_damaged_meshes_with_one_warning_line_each(tmp_path, capsys):
    x, y = bumpy_sphere(3, seed=0), bumpy_sphere(3, seed=1)
    path_x, path_y = write_damaged(tmp_path, x, "component"), write_damaged(tmp_path, y, "fins")
    out = tmp_path / "map.txt"
    small = ["--descriptor", "wks", "--k", "20", "--k-final", "30", "--zoomout-samples", "0"]
    assert main(["match", str(path_x), str(path_y), "--out", str(out), *small]) == 0
    lines = capsys.readouterr().err.strip().splitlines()
    assert lines == [
        f"torch-fmaps match: warning: {path_x.name}: 2 components (642 + 162 vertices): matched the largest; "
        "162 vertices lifted by nearest vertex",
        f"torch-fmaps match: warning: {path_y.name}: 5 non-manifold edges: dropped 5 faces; "
        "5 vertices lifted by nearest vertex"]
    p2p = np.loadtxt(out, dtype=np.int64)
    assert p2p.shape == (y.n_verts + 5,) and p2p.max() < x.n_verts
    # the strict options name the CLI flags
    assert main(["match", str(path_x), str(path_y), "--out", str(out), "--components", "error", *small]) == 2
    assert "pass --components largest" in capsys.readouterr().err
    assert main(["match", str(path_y), str(path_y), "--out", str(out), "--nonmanifold", "error", *small]) == 2
    err = capsys.readouterr().err
    assert "pass --nonmanifold repair" in err and "--nonmanifold keep with --laplacian robust" in err


def test_cli_info_says_what_match_would_repair(tmp_path, capsys):
    path = write_damaged(tmp_path, bumpy_sphere(3), "duplicate_faces")
    assert main(["info", str(path), "--k", "5"]) == 0
    out = capsys.readouterr().out
    assert "match repairs: 15 non-manifold edges: dropped 5 duplicate faces" in out
    assert "below 4000 vertices (--min-verts): match solves on a subdivided copy of 2562 vertices" in out


def test_cli_info_prints_the_genus_of_a_handle_kept(tmp_path, capsys):
    """A handle that ``match`` keeps (a torus's: its loop is longer than the cut's bound) shows in
    ``info``; the clean surface has genus 0 (a cut contact: tests/test_handles.py)."""
    for mesh, genus in ((bent_tube(), "genus 0\n"), (torus(), "genus 1; its shortest handle loop is 0.55 sqrt(area), longer than the 0.3")):
        path = tmp_path / "tube.off"
        mesh.save(path)
        assert main(["info", str(path), "--k", "5"]) == 0
        assert f"topology (as match solves it): {genus}" in capsys.readouterr().out


@pytest.mark.parametrize("kind, components", [("component", "components: 2;"),
                                              ("hole", "components: 1 (+")])
def test_cli_info_prints_the_spectrum_match_solves_on(tmp_path, capsys, kind, components):
    """A hole leaves unreferenced vertices, which have no mass: ``info`` used to fail computing the
    input's spectrum. It now prints that of the repaired mesh: one surface, so one zero eigenvalue
    (the input with a detached sphere has two)."""
    path = write_damaged(tmp_path, bumpy_sphere(3), kind)
    assert main(["info", str(path), "--k", "5"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert components in lines[1]
    at = next(i for i, line in enumerate(lines) if "eigenvalues (of the repaired mesh" in line)
    evals = np.array(lines[at + 1].split(), dtype=float)
    assert abs(evals[0]) < 1e-8 < evals[1]


# ------------------------------------------------------------ TOSCA_r
#: A pair the pipeline matches well (clean errors 1.3-1.5 strict x100 for WKS, the model and the
#: default): a flip on either side would swamp the effect of the damage being measured.
PAIR = ("michael14", "michael2")


@pytest.fixture(scope="module")
def tosca_pair():
    from conftest import DATA_DIR

    if not (DATA_DIR / "TOSCA_r" / "off").is_dir():
        pytest.skip("benchmark data ../shared/data/TOSCA_r not present")
    from torch_fmaps.data import ShapeDataset

    return ShapeDataset(DATA_DIR / "TOSCA_r").pair(*PAIR)


_CLEAN: dict[str, float] = {}


def errors_clean_and_damaged(pair, kind: str, name: str) -> tuple[float, float, list[str]]:
    """Strict errors x100 of the clean and the damaged pair (both shapes damaged), and the warnings."""
    descriptor = {"learned": tf.load_default_model(), "auto": "auto", "wks": None}[name]
    gt = (pair.gt_x[::10], pair.gt_y[::10])  # 500 of the 5000 points: a tenth of the geodesics
    if name not in _CLEAN:
        _CLEAN[name] = match_quietly(pair.mesh_x, pair.mesh_y, descriptor=descriptor, gt=gt)[0].errors.strict_x100
    damaged, notes = match_quietly(damage(pair.mesh_x, kind, seed=0), damage(pair.mesh_y, kind, seed=1),
                                   descriptor=descriptor, gt=gt)
    return _CLEAN[name], damaged.errors.strict_x100, notes


def test_a_hole_never_leaves_a_part_hanging_on_by_one_vertex(data_dir):
    """TOSCA_r victoria2's seed-0 patch, 1 %, once removed the faces around a limb but one vertex:
    one piece by vertex links, two by shared edges (``match`` then dropped the 332-vertex limb), so
    the hole damage measured an amputation. Pieces are now counted as ``match`` counts them."""
    from torch_fmaps.geometry import face_components
    from torch_fmaps.mesh import TriangleMesh

    mesh = TriangleMesh.load(data_dir / "TOSCA_r" / "off" / "victoria2.off")
    for seed in range(3):
        holed = damage(mesh, "hole", seed=seed)
        assert np.unique(face_components(holed.faces.numpy())).size == 1
        assert 0 < mesh.n_faces - holed.n_faces  # a patch was removed


#: Most a damage may add to the clean error in the test below: 10 % (issue 12's bound for a hole),
#: 25 % for scan holes, which cost +20-25 % over 48 damaged matches (16 pairs × 3 seeds,
#: benchmarks/damaged.py, stops 39-40). This pair's scan holes were +14 % from the one-way polish
#: (stop 25) to stop 36 and +9.5 % in stop 39; stop 40's solver settings put them between +9.3 %
#: and +12.0 % (the shipped +11.2 %): a single pair moves that much with any change.
ALLOWED = {"scan_holes": 1.25}


@pytest.mark.parametrize("descriptor, kind", [
    ("auto", "hole"),
    ("auto", "scan_holes"),
    pytest.param("wks", "hole", marks=pytest.mark.slow),
    pytest.param("learned", "hole", marks=pytest.mark.slow),
    *[pytest.param(d, k, marks=pytest.mark.slow) for d in ("wks", "learned")
      for k in ("component", "duplicate_faces", "fins")],
])
def test_damaged_tosca_pair_close_to_clean(tosca_pair, descriptor, kind):
    clean, damaged, notes = errors_clean_and_damaged(tosca_pair, kind, descriptor)
    assert len(notes) == 2  # one warning per damaged mesh
    assert damaged <= ALLOWED.get(kind, 1.1) * clean, (clean, damaged, notes)


@pytest.mark.parametrize("kinds", [("component", "hole"), pytest.param(("duplicate_faces", "fins"), marks=pytest.mark.slow)])
def test_cli_matches_damaged_tosca_meshes(tosca_pair, tmp_path, capsys, kinds):
    path_x = write_damaged(tmp_path, tosca_pair.mesh_x, kinds[0])
    path_y = write_damaged(tmp_path, tosca_pair.mesh_y, kinds[1], seed=1)
    out = tmp_path / "map.txt"
    assert main(["match", str(path_x), str(path_y), "--out", str(out), "--descriptor", "wks"]) == 0
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 2
    assert all(line.startswith(f"torch-fmaps match: warning: {path.name}: ") for line, path in zip(lines, (path_x, path_y)))
    p2p = np.loadtxt(out, dtype=np.int64)
    assert p2p.shape == (damage(tosca_pair.mesh_y, kinds[1], seed=1).n_verts,)
    assert p2p.max() < tosca_pair.mesh_x.n_verts  # never a vertex of x's extra parts
