"""Handles where parts grew together are found by their shortest loop and cut (torch_fmaps.handles)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from torch_fmaps import TriangleMesh
from torch_fmaps.errors import MeshError
from torch_fmaps.geometry import consistently_wound, face_components, genus, unique_edges
from torch_fmaps.handles import HANDLE_CUT_MAX_LOOP, _Surface, cut_handles, cut_loop, handle_loops, shortest_handle_loop
from torch_fmaps.holes import boundary_loops
from torch_fmaps.prepare import prepare_mesh
from torch_fmaps.synthetic.damage import add_contact

from conftest import bent_tube, bumpy_sphere, random_rotation, torus


def _arrays(mesh: TriangleMesh) -> tuple[np.ndarray, np.ndarray]:
    return mesh.verts.numpy(), mesh.faces.numpy()


def _is_edge_cycle(cycle: np.ndarray, faces: np.ndarray) -> bool:
    """Distinct vertices, each joined to the next (the last to the first) by a mesh edge."""
    edges, _ = unique_edges(faces)
    keys = set(map(tuple, edges.tolist()))
    steps = zip(cycle.tolist(), np.roll(cycle, -1).tolist())
    return len(set(cycle.tolist())) == cycle.size >= 3 and all((min(a, b), max(a, b)) in keys for a, b in steps)


def _brute_force_shortest(verts: np.ndarray, faces: np.ndarray) -> float:
    """The shortest loop of the greedy bases rooted at every vertex: the shortest non-separating
    cycle (Erickson & Whittlesey)."""
    surface = _Surface(verts, faces)
    return min(length for root in np.unique(faces) for _, length in surface.loops(int(root)))


def test_torus_basis_has_two_non_separating_cycles_and_the_meridian_is_shortest():
    """Genus 1: two basis loops, each a simple edge cycle; the shortest cycle is a ring about the
    tube, ``n_v`` chords of a circle of radius ``r``; a sphere has none."""
    mesh = torus(48, 16, R=1.0, r=0.3)
    verts, faces = _arrays(mesh)
    loops = handle_loops(verts, faces, 0)
    assert len(loops) == 2
    for cycle, length in loops:
        assert _is_edge_cycle(cycle, faces)
        assert length == pytest.approx(np.linalg.norm(verts[cycle] - verts[np.roll(cycle, 1)], axis=1).sum())
    cycle, length = shortest_handle_loop(verts, faces)
    assert length == pytest.approx(16 * 2 * 0.3 * np.sin(np.pi / 16), rel=1e-12)
    assert length == pytest.approx(_brute_force_shortest(verts, faces), rel=1e-12)
    assert handle_loops(*_arrays(bumpy_sphere(2)), 0) == []
    assert shortest_handle_loop(*_arrays(bumpy_sphere(2))) is None


def test_cut_along_a_loop_leaves_one_piece_with_two_boundary_loops_and_genus_0():
    verts, faces = _arrays(torus())
    cycle, _ = shortest_handle_loop(verts, faces)
    cut_v, cut_f = cut_loop(verts, faces, cycle)
    assert cut_v.shape[0] == verts.shape[0] + cycle.size
    np.testing.assert_array_equal(cut_v[verts.shape[0]:], verts[cycle])  # copies at their positions
    loops = boundary_loops(cut_f)
    assert len(loops) == 2 and sorted(len(lp) for lp in loops) == [cycle.size] * 2
    assert genus(cut_f, len(loops)) == 0
    assert np.unique(face_components(cut_f)).size == 1  # non-separating
    assert consistently_wound(cut_f, cut_v.shape[0])
    with pytest.raises(ValueError, match="not an inner edge"):  # a cycle along the new boundary
        cut_loop(cut_v, cut_f, loops[0])


def test_contact_handle_is_cut_at_its_shortest_loop():
    """On a thin bent tube whose ends grew together the search finds the shortest non-separating cycle
    of all roots' bases, and cutting it restores genus 0."""
    grown = add_contact(bent_tube(r=0.1), seed=3)
    verts, faces = _arrays(grown)
    cycle, length = shortest_handle_loop(verts, faces)
    assert _is_edge_cycle(cycle, faces)
    assert length == pytest.approx(_brute_force_shortest(verts, faces), rel=1e-12)
    assert length < HANDLE_CUT_MAX_LOOP * grown.area ** 0.5
    cut_v, cut_f, cut = cut_handles(verts, faces, HANDLE_CUT_MAX_LOOP * grown.area ** 0.5)
    assert cut == [length] and genus(cut_f, len(boundary_loops(cut_f))) == 0


def test_loop_length_is_invariant_to_vertex_order_and_rigid_motion_and_scales_with_size():
    grown = add_contact(bent_tube(r=0.1), seed=3)
    verts, faces = _arrays(grown)
    _, length = shortest_handle_loop(verts, faces)
    perm = np.random.default_rng(0).permutation(verts.shape[0])
    inverse = np.argsort(perm)
    _, permuted = shortest_handle_loop(verts[perm], inverse[faces])
    assert permuted == pytest.approx(length, rel=1e-12)
    moved = 2.5 * verts @ random_rotation(1).numpy().T + np.array([1.0, -2.0, 0.5])
    _, scaled = shortest_handle_loop(moved, faces)
    assert scaled == pytest.approx(2.5 * length, rel=1e-9)


def test_prepare_cuts_a_contact_fills_both_holes_and_lifts_every_vertex():
    grown = add_contact(bent_tube(r=0.1), seed=3)
    prepared = prepare_mesh(grown)
    assert any(note.startswith("cut 1 handle along its loop") for note in prepared.notes), prepared.notes
    assert any(note.startswith("filled 2 holes") for note in prepared.notes), prepared.notes
    faces = prepared.mesh.faces.numpy()
    assert not boundary_loops(faces) and genus(faces, 0) == 0  # closed, genus 0 again
    assert prepared.lift.shape == (grown.n_verts,)
    # every prepared vertex stands for an input vertex at its position (a cut copy: its original)
    from scipy.spatial import cKDTree

    sources = prepared.kept.numpy()
    assert (sources < grown.n_verts).all()
    dist, nearest = cKDTree(grown.verts.numpy()).query(prepared.mesh.verts.numpy())
    at_input = dist == 0  # kept vertices and the cut's copies (lids' new vertices lie elsewhere)
    assert at_input.sum() > grown.n_verts - 2  # all but the two unreferenced centres, plus copies
    np.testing.assert_array_equal(sources[at_input], nearest[at_input])
    kept = prepare_mesh(grown, handles="keep")
    assert not any("handle" in note for note in kept.notes)
    assert genus(kept.mesh.faces.numpy(), 0) == 1


def test_a_thick_handle_is_the_shapes_own_and_kept():
    """A torus whose tube is a third of its radius: its meridian is 0.55 sqrt(area), above the cut's
    bound, so ``match`` keeps it (and says nothing)."""
    mesh = torus(48, 16, R=1.0, r=0.3)
    assert shortest_handle_loop(*_arrays(mesh))[1] > HANDLE_CUT_MAX_LOOP * mesh.area ** 0.5
    assert prepare_mesh(mesh).notes == ()


def test_bad_handles_policy_is_refused():
    with pytest.raises(MeshError, match="handles must be 'cut' or 'keep'"):
        prepare_mesh(bumpy_sphere(2), handles="open")


def test_cli_reports_the_cut(tmp_path, capsys):
    from torch_fmaps.cli import main

    path = tmp_path / "grown.off"
    add_contact(bent_tube(r=0.1), seed=3).save(path)
    assert main(["info", str(path), "--k", "5"]) == 0
    out = capsys.readouterr().out
    assert "match repairs: 2 unreferenced vertices; cut 1 handle along its loop" in out
    assert "topology (as match solves it): genus 0\n" in out
    from torch_fmaps.cli.options import match_config
    from torch_fmaps.cli.parser import build_parser

    args = build_parser().parse_args(["match", str(path), str(path), "--handles", "keep"])
    assert match_config(args).handles == "keep"
    assert match_config(build_parser().parse_args(["match", str(path), str(path)])).handles == "cut"



def test_a_hole_is_not_a_handle_and_does_not_hide_one():
    """Open boundaries are capped in the dual graph: a torus with a hole still has two basis loops
    and the same meridian, and a holed sphere has none (its boundary loop is not a handle)."""
    from torch_fmaps.synthetic.damage import remove_patch

    mesh = torus(48, 16, R=1.0, r=0.3)
    holed = remove_patch(mesh, 0.02, seed=1)
    verts, faces = _arrays(holed)
    assert len(boundary_loops(faces)) == 1
    assert genus(faces) == genus(faces, 1) == 1  # boundary pieces counted without the walk
    assert len(handle_loops(verts, faces, int(faces[0, 0]))) == 2
    _, length = shortest_handle_loop(verts, faces)
    assert length == pytest.approx(16 * 2 * 0.3 * np.sin(np.pi / 16), rel=1e-12)
    sphere = remove_patch(bumpy_sphere(3), 0.02, seed=1)
    assert genus(sphere.faces.numpy()) == 0
    assert handle_loops(*_arrays(sphere), int(sphere.faces[0, 0])) == []
    assert prepare_mesh(sphere).notes and not any("handle" in n for n in prepare_mesh(sphere).notes)
