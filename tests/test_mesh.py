"""TriangleMesh: order-preserving I/O, geometry helpers, and a clear error for each bad input."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest
import torch

from torch_fmaps import MeshError, TriangleMesh

from conftest import bumpy_sphere, icosphere

TRI = "0 0 0\n1 0 0\n0 1 0\n"


def write(tmp_path: Path, name: str, text: str) -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def test_load_keeps_vertex_order_and_duplicates(tmp_path):
    # two coincident vertices (3 and 0) must survive: merging would break ground truth
    path = write(tmp_path, "quad.off", "OFF\n5 3 0\n0 0 0\n1 0 0\n0 1 0\n0 0 0\n1 1 0\n"
                 "3 0 1 2\n3 1 4 2\n3 3 2 4\n")
    mesh = TriangleMesh.load(path, validate=False)
    assert mesh.n_verts == 5
    assert torch.equal(mesh.verts[3], mesh.verts[0])
    assert mesh.faces.tolist() == [[0, 1, 2], [1, 4, 2], [3, 2, 4]]


@pytest.mark.parametrize("suffix", ["off", "obj", "ply"])
def test_save_load_round_trip(tmp_path, suffix):
    mesh = bumpy_sphere(2)
    perm = torch.randperm(mesh.n_verts, generator=torch.Generator().manual_seed(0))
    mesh = mesh.permuted(perm)
    path = tmp_path / f"m.{suffix}"
    mesh.save(path)
    back = TriangleMesh.load(path)
    assert torch.allclose(back.verts, mesh.verts, atol=1e-6)
    assert torch.equal(back.faces, mesh.faces)
    assert not list(tmp_path.glob(".*tmp"))  # atomic write left no temporary file


def test_atomic_write_gives_the_permissions_of_a_plain_write(tmp_path):
    import os

    from torch_fmaps._io import atomic_write

    old = os.umask(0o022)
    try:
        path = atomic_write(tmp_path / "map.txt", lambda fh: fh.write(b"0\n"))
        plain = tmp_path / "plain.txt"
        plain.write_bytes(b"0\n")
    finally:
        os.umask(old)
    assert path.read_bytes() == b"0\n"
    assert (path.stat().st_mode & 0o777) == (plain.stat().st_mode & 0o777) == 0o644


def test_area_centring_normalisation():
    sphere = icosphere(4, radius=2.0)
    assert abs(sphere.area - 16 * np.pi) / (16 * np.pi) < 2e-3
    moved = TriangleMesh(sphere.verts + torch.tensor([3.0, -1.0, 2.0], dtype=torch.float64), sphere.faces)
    unit = moved.normalised()
    assert abs(unit.area - 1.0) < 1e-12
    centroid = (unit.face_areas()[:, None] * unit.verts[unit.faces].mean(1)).sum(0)
    assert centroid.abs().max() < 1e-12


def test_permuted_is_consistent():
    mesh = bumpy_sphere(2)
    perm = torch.randperm(mesh.n_verts, generator=torch.Generator().manual_seed(1))
    other = mesh.permuted(perm)
    assert torch.equal(other.verts, mesh.verts[perm])
    assert torch.allclose(other.face_areas(), mesh.face_areas())


# ------------------------------------------------------------ bad input
def test_missing_file(tmp_path):
    with pytest.raises(MeshError, match="no such file"):
        TriangleMesh.load(tmp_path / "nope.off")


def test_empty_file(tmp_path):
    with pytest.raises(MeshError, match="empty.*re-export"):
        TriangleMesh.load(write(tmp_path, "empty.off", ""))


def test_garbage_file_names_file(tmp_path):
    path = write(tmp_path, "garbage.off", "hello world\nthis is not a mesh")
    with pytest.raises(MeshError, match="garbage.off.*could not be read"):
        TriangleMesh.load(path)


def test_no_vertices(tmp_path):
    with pytest.raises(MeshError, match="no vertices"):
        TriangleMesh.load(write(tmp_path, "blank.obj", "# nothing here\n"))


def test_no_faces(tmp_path):
    with pytest.raises(MeshError, match="no faces.*from_points"):
        TriangleMesh.load(write(tmp_path, "cloud.off", "OFF\n3 0 0\n" + TRI))


def test_nan_coordinates(tmp_path):
    path = write(tmp_path, "nan.off", "OFF\n3 1 0\n0 0 nan\n1 0 0\n0 1 0\n3 0 1 2\n")
    with pytest.raises(MeshError, match="nan.off: 1 vertices have NaN/inf"):
        TriangleMesh.load(path)


def test_inf_coordinates():
    mesh = icosphere(1)
    v = mesh.verts.clone()
    v[3, 1] = float("inf")
    with pytest.raises(MeshError, match=r"NaN/inf coordinates \(first: \[3\]\)"):
        TriangleMesh(v, mesh.faces, name="bad").validate()


def test_face_index_out_of_range():
    mesh = icosphere(1)
    f = mesh.faces.clone()
    f[0, 0] = mesh.n_verts
    with pytest.raises(MeshError, match="face indices must lie in"):
        TriangleMesh(mesh.verts, f).validate()
    with pytest.raises(MeshError, match="face indices must lie in"):
        TriangleMesh(mesh.verts, f - 1).validate()


def test_face_index_out_of_range_in_file(tmp_path):
    with pytest.raises(MeshError, match="oor.off.*could not be read"):
        TriangleMesh.load(write(tmp_path, "oor.off", "OFF\n3 1 0\n" + TRI + "3 0 1 7\n"))


def test_degenerate_face():
    mesh = icosphere(2)
    v = mesh.verts.clone()
    a, b, c = mesh.faces[5].tolist()
    v[c] = 0.5 * (v[a] + v[b])  # collapse the triangle onto an edge
    with pytest.raises(MeshError, match="degenerate.*laplacian='robust'"):
        TriangleMesh(v, mesh.faces).validate()
    f = mesh.faces.clone()
    f[0, 2] = f[0, 1]  # repeated vertex
    with pytest.raises(MeshError, match="degenerate"):
        TriangleMesh(mesh.verts, f).validate()


def test_non_manifold_edge(tmp_path):
    # three triangles share the edge (0, 1)
    text = "OFF\n5 3 0\n0 0 0\n1 0 0\n0 1 0\n0 -1 0\n0 0 1\n3 0 1 2\n3 1 0 3\n3 0 1 4\n"
    path = write(tmp_path, "fin.off", text)
    mesh = TriangleMesh.load(path)  # accepted: match() repairs it (torch_fmaps.prepare)
    assert mesh.n_faces == 3
    with pytest.raises(MeshError, match="fin.off: 1 non-manifold edges.*allow_nonmanifold"):
        mesh.validate()  # the strict check, for those who ask for it
    with pytest.raises(MeshError, match="fin.off: 1 non-manifold edges"):
        TriangleMesh.load(path, allow_nonmanifold=False)
    assert TriangleMesh.load(path, allow_nonmanifold=True).n_faces == 3


def test_load_accepts_what_match_repairs_and_strict_options_still_refuse(tmp_path):
    """Several components and an isolated vertex load as they are; asking for strictness refuses them."""
    mesh = two_spheres()
    path = tmp_path / "two.off"
    TriangleMesh(torch.cat([mesh.verts, torch.zeros(1, 3, dtype=torch.float64)]), mesh.faces).save(path)
    loaded = TriangleMesh.load(path)
    assert loaded.n_verts == 205 and torch.equal(loaded.faces, mesh.faces)
    with pytest.raises(MeshError, match="1 isolated vertices"):
        TriangleMesh.load(path, components="error")
    with pytest.raises(MeshError, match="2 connected components"):
        loaded.validate(allow_isolated=True)


def test_isolated_vertex():
    mesh = icosphere(1)
    v = torch.cat([mesh.verts, torch.zeros(1, 3, dtype=torch.float64)])
    with pytest.raises(MeshError, match=r"1 isolated vertices.*first: \[42\]"):
        TriangleMesh(v, mesh.faces).validate()


def two_spheres() -> TriangleMesh:
    a = icosphere(2)
    b = icosphere(1)
    verts = torch.cat([a.verts, b.verts + 5.0])
    faces = torch.cat([a.faces, b.faces + a.n_verts])
    return TriangleMesh(verts, faces, name="two")


def test_components_policy():
    mesh = two_spheres()
    with pytest.raises(MeshError, match=r"2 connected components \(vertex counts \[162, 42\]\).*components='largest'"):
        mesh.validate()
    with pytest.warns(UserWarning, match="2 connected components"):
        assert mesh.validate(components="warn") is mesh
    with pytest.warns(UserWarning, match="kept the largest"):
        big = mesh.validate(components="largest")
    assert big.n_verts == 162
    assert torch.equal(big.verts, mesh.verts[:162])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        big.validate()


def test_basis_size_check():
    mesh = icosphere(1)
    with pytest.raises(MeshError, match="k = 42 eigenpairs.*only 42 vertices"):
        mesh.check_basis_size(42)
    mesh.check_basis_size(41)


def test_wrong_array_shapes():
    with pytest.raises(MeshError, match=r"verts must have shape \(n, 3\)"):
        TriangleMesh(torch.zeros(4, 2), torch.zeros(1, 3, dtype=torch.long))
    with pytest.raises(MeshError, match="triangulate"):
        TriangleMesh(torch.zeros(4, 3), torch.zeros(1, 4, dtype=torch.long))


def test_mesh_error_is_value_error():
    assert issubclass(MeshError, ValueError)


def test_fast_off_reader_matches_trimesh(tmp_path):
    """The numpy OFF path gives trimesh's arrays; anything unusual is left to trimesh."""
    import trimesh

    from torch_fmaps.mesh import _read_ascii_off

    mesh = bumpy_sphere(2).permuted(torch.randperm(162, generator=torch.Generator().manual_seed(1)))
    path = tmp_path / "m.off"
    mesh.save(path)
    text = path.read_text().splitlines()
    path.write_text("\n".join([text[0], "# a comment", *text[1:3], "   " + text[3] + "  # trailing"] + text[4:]))
    verts, faces = _read_ascii_off(path)
    ref = trimesh.load(path, process=False, maintain_order=True, force="mesh")
    assert np.array_equal(verts, np.asarray(ref.vertices)) and np.array_equal(faces, np.asarray(ref.faces))
    assert torch.equal(TriangleMesh.load(path).faces, mesh.faces)
    quad = write(tmp_path, "quad.off", "OFF\n4 1 0\n0 0 0\n1 0 0\n1 1 0\n0 1 0\n4 0 1 2 3\n")
    coff = write(tmp_path, "c.off", "COFF\n3 1 0\n0 0 0 1 1 1 1\n1 0 0 1 1 1 1\n0 1 0 1 1 1 1\n3 0 1 2\n")
    four = "OFF\n4 2 0\n0 0 0\n1 0 0\n1 1 0\n0 1 0\n"
    mixed = write(tmp_path, "mixed.off", four + "3 0 1 2\n4 0 1 2 3\n")  # ragged face rows
    coloured = write(tmp_path, "col.off", four + "3 0 1 2 255 0 0\n3 0 2 3 0 255 0\n")
    for p in (quad, coff, mixed, coloured):
        assert _read_ascii_off(p) is None
    one = _read_ascii_off(write(tmp_path, "one.off", "OFF\n3 1 0\n" + TRI + "3 2 0 1\n"))
    assert one[1].tolist() == [[2, 0, 1]]  # a single face is still (1, 3)
    short = write(tmp_path, "short.off", "OFF\n3 2 0\n" + TRI + "3 0 1 2\n")
    with pytest.raises(MeshError, match="truncated OFF file: header declares 2 faces, file has 1"):
        _read_ascii_off(short)  # refused before trimesh, which would read one face
    assert TriangleMesh.load(quad).n_faces == 2  # trimesh triangulates the quad


def test_face_geometry_is_cached_until_the_tensors_change():
    import copy
    import pickle

    mesh = TriangleMesh(torch.tensor([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]]),
                        torch.tensor([[0, 1, 2], [0, 3, 1]]))
    first = mesh.face_areas()
    assert mesh._cross_and_norm()[0] is mesh._cross_and_norm()[0]  # computed once
    assert mesh.area == pytest.approx(1.0)
    mesh.verts.mul_(2.0)  # in place: the cache is stale and must not be used
    assert mesh.area == pytest.approx(4.0) and torch.allclose(mesh.face_areas(), 4 * first)
    stale = TriangleMesh(mesh.verts.clone(), mesh.faces)
    stale.face_areas()
    stale.verts.mul_(0.5)
    for copied in (copy.deepcopy(stale), pickle.loads(pickle.dumps(stale))):
        assert copied.area == pytest.approx(1.0)  # recomputed from the copy's own vertices
    assert torch.allclose(mesh.face_normals()[0], torch.tensor([0.0, 0, 1], dtype=torch.float64))
    # vertices being optimised: each call differentiates afresh (a cached graph dies at backward)
    moving = TriangleMesh(mesh.verts.clone().requires_grad_(), mesh.faces)
    for _ in range(2):
        (grad,) = torch.autograd.grad(moving.face_areas().sum(), moving.verts)
        assert bool(torch.isfinite(grad).all()) and float(grad.abs().max()) > 0


def test_vertex_normals_point_out_of_a_sphere():
    from torch_fmaps.geometry import vertex_normals

    sphere = icosphere(2)
    verts, faces = sphere.verts.numpy(), sphere.faces.numpy()
    normals = vertex_normals(verts, faces)
    radial = verts / np.linalg.norm(verts, axis=1, keepdims=True)
    assert float((normals * radial).sum(1).min()) > 0.99  # outward, unit length
    assert np.allclose(np.linalg.norm(normals, axis=1), 1.0)
    raw = vertex_normals(verts, faces, unit=False)  # each face's cross product (twice its area) at its 3 corners
    assert float(np.linalg.norm(raw, axis=1).sum()) == pytest.approx(6 * sphere.area, rel=0.02)  # nearly parallel
    assert np.allclose(raw / np.linalg.norm(raw, axis=1, keepdims=True), normals, atol=1e-12)
