"""prepare_mesh: repairs for the spectral solve, and the lift of every input vertex back."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import torch

from torch_fmaps import MeshError, TriangleMesh
from torch_fmaps.prepare import MeshRepairWarning, input_map, prepare_mesh, prepare_pair
from torch_fmaps.synthetic.damage import add_detached_sphere, add_fins, duplicate_faces, remove_patch, split_vertices

from conftest import DATA_DIR, bumpy_sphere, icosphere


def with_small_sphere(mesh: TriangleMesh) -> TriangleMesh:
    """``mesh`` plus a 42-vertex sphere of radius 0.2 beside it (its vertices last)."""
    small = icosphere(1, radius=0.2)
    offset = torch.tensor([3.0, 0.0, 0.0], dtype=torch.float64)
    return TriangleMesh(torch.cat([mesh.verts, small.verts + offset]),
                        torch.cat([mesh.faces, small.faces + mesh.n_verts]), name="two")


def is_nearest(idx: torch.Tensor, points: torch.Tensor, verts: torch.Tensor) -> bool:
    """``verts[idx]`` is a nearest vertex of each point (ties allowed: a fin's apex is equidistant)."""
    dist = torch.cdist(points, verts)
    return bool(torch.allclose(dist.gather(1, idx[:, None]).squeeze(1), dist.min(1).values, rtol=0, atol=1e-12))


def test_clean_mesh_is_identity():
    mesh = bumpy_sphere(2)
    prepared = prepare_mesh(mesh)
    assert prepared.identity and prepared.mesh is mesh
    assert torch.equal(prepared.kept, torch.arange(mesh.n_verts)) and torch.equal(prepared.lift, prepared.kept)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        prepare_pair(mesh, mesh)


def test_extra_component_keeps_the_largest_and_lifts_by_nearest_vertex():
    big = bumpy_sphere(2)
    mesh = with_small_sphere(big)
    prepared = prepare_mesh(mesh)
    assert torch.equal(prepared.mesh.verts, big.verts) and torch.equal(prepared.mesh.faces, big.faces)
    assert torch.equal(prepared.kept, torch.arange(big.n_verts))
    small = torch.arange(big.n_verts, mesh.n_verts)
    assert torch.equal(prepared.lift[: big.n_verts], torch.arange(big.n_verts))
    assert is_nearest(prepared.lift[small], mesh.verts[small], big.verts)
    assert prepared.notes == ("2 components (162 + 42 vertices): matched the largest",
                              "42 vertices lifted by nearest vertex")


def test_pieces_touching_at_one_vertex_are_separate_components():
    """A small sphere sharing one vertex with a big one (a bowtie vertex, as a hole cut around a
    limb leaves it): two components by shared edges; the big one is kept, pinch vertex included."""
    big, small = bumpy_sphere(2), icosphere(1, radius=0.2)
    top = int(torch.argmax(big.verts[:, 2]))
    bottom = int(torch.argmin(small.verts[:, 2]))
    moved = small.verts + (big.verts[top] - small.verts[bottom])
    moved[bottom] = big.verts[top]  # exactly: merged into one vertex
    mesh = TriangleMesh(torch.cat([big.verts, moved]),
                        torch.cat([big.faces, small.faces + big.n_verts]), name="pinched")
    prepared = prepare_mesh(mesh)  # the touching vertex is first merged, then the pieces split
    assert torch.equal(prepared.mesh.verts, big.verts) and torch.equal(prepared.mesh.faces, big.faces)
    assert prepared.notes[:2] == ("merged 1 duplicate vertex (same position)",
                                  "2 components (162 + 42 vertices): matched the largest")
    small_ids = torch.arange(big.n_verts, mesh.n_verts)
    assert is_nearest(prepared.lift[small_ids], mesh.verts[small_ids], big.verts)


def test_largest_component_is_by_area_not_vertex_count():
    coarse, fine = icosphere(1, radius=2.0), icosphere(3, radius=0.5)  # 42 vertices, 4x the area of 642
    mesh = TriangleMesh(torch.cat([fine.verts, coarse.verts + 5.0]), torch.cat([fine.faces, coarse.faces + 642]))
    prepared = prepare_mesh(mesh)
    assert torch.equal(prepared.kept, torch.arange(642, 684))
    assert "(42 + 642 vertices)" in prepared.notes[0]


def test_duplicate_vertices_are_merged_into_the_first():
    mesh = bumpy_sphere(2)
    split = split_vertices(mesh)
    prepared = prepare_mesh(split)
    assert torch.equal(prepared.mesh.verts, mesh.verts) and torch.equal(prepared.mesh.faces, mesh.faces)
    copies = torch.arange(mesh.n_verts, split.n_verts)
    assert bool((prepared.lift[copies] < mesh.n_verts).all())
    assert torch.equal(mesh.verts[prepared.lift[copies]], split.verts[copies])
    assert prepared.notes == ("merged 10 duplicate vertices (same position)",)


def _needle_split(mesh: TriangleMesh, face: int, t: float) -> TriangleMesh:
    """``mesh`` with the edge (a, b) of ``face`` split at ``a + t (b - a)``: the new vertex (last)
    in place of a in the two faces of the edge, and two needle triangles (last) along it."""
    faces = mesh.faces.clone()
    a, b, c = (int(i) for i in faces[face])
    other = next(i for i, f in enumerate(faces.tolist()) if i != face and a in f and b in f)
    d = next(int(i) for i in faces[other] if int(i) not in (a, b))
    m = mesh.n_verts
    faces[face] = torch.where(faces[face] == a, m, faces[face])
    faces[other] = torch.where(faces[other] == a, m, faces[other])
    rows = [faces[face].tolist(), faces[other].tolist()]
    needles = [[a if i == m else (m if i == b else i) for i in row] for row in rows]  # (a, m, c), (m, a, d)
    verts = torch.cat([mesh.verts, (mesh.verts[a] + t * (mesh.verts[b] - mesh.verts[a]))[None]])
    return TriangleMesh(verts, torch.cat([faces, torch.tensor(needles)]), name="needles")


def test_the_ends_of_a_near_zero_edge_are_merged():
    """An edge split a millionth of the way along leaves two needle triangles with cotangent
    weights of about 1e6 times the median: the new vertex is merged into its near twin, which
    gives back the mesh before the split; a split at a tenth of the edge is a real vertex and stays."""
    mesh = bumpy_sphere(2)
    needles = _needle_split(mesh, 7, 1e-6)
    prepared = prepare_mesh(needles)
    assert torch.equal(prepared.mesh.verts, mesh.verts) and torch.equal(prepared.mesh.faces, mesh.faces)
    assert int(prepared.lift[-1]) == int(mesh.faces[7, 0])  # lifted to the vertex it was merged into
    assert prepared.notes == ("merged 1 vertex into a neighbour closer than 0.0001 of the median edge (needle triangles)",
                              "dropped 2 zero-area faces")
    assert prepare_mesh(_needle_split(mesh, 7, 0.1)).identity


def test_duplicate_faces_are_dropped():
    mesh = bumpy_sphere(2)
    damaged = duplicate_faces(mesh, 3)
    assert (damaged.edges_unique()[1] > 2).sum() == 9
    prepared = prepare_mesh(damaged)
    assert torch.equal(prepared.mesh.faces, mesh.faces) and torch.equal(prepared.lift, torch.arange(mesh.n_verts))
    assert prepared.notes == ("9 non-manifold edges: dropped 3 duplicate faces",)


def test_fins_are_dropped_and_their_apex_lifted():
    mesh = bumpy_sphere(2)
    damaged = add_fins(mesh, 4)
    prepared = prepare_mesh(damaged)
    assert torch.equal(prepared.mesh.faces, mesh.faces)
    apex = torch.arange(mesh.n_verts, damaged.n_verts)
    assert is_nearest(prepared.lift[apex], damaged.verts[apex], mesh.verts)
    assert prepared.notes == ("4 non-manifold edges: dropped 4 faces", "4 vertices lifted by nearest vertex")
    assert prepare_mesh(damaged, nonmanifold="keep").mesh is damaged  # kept as given


def test_repair_leaves_an_edge_manifold_mesh():
    """Three sheets on one edge (a book of 3 pages) plus a duplicate: every edge ends with <= 2 faces."""
    mesh = bumpy_sphere(2)
    a, b, c = mesh.faces[0].tolist()
    far = int(torch.argmax((mesh.verts - mesh.verts[c]).norm(dim=1)))
    faces = torch.cat([mesh.faces, torch.tensor([[a, b, far], [a, b, far], [b, a, c]])])
    prepared = prepare_mesh(TriangleMesh(mesh.verts, faces))
    assert prepared.mesh.edges_unique()[1].max() <= 2
    assert prepared.mesh.n_faces >= mesh.n_faces - 1


def test_zero_area_face_is_dropped():
    mesh = icosphere(2)
    v = mesh.verts.clone()
    a, b, c = mesh.faces[5].tolist()
    v[c] = 0.5 * (v[a] + v[b])
    prepared = prepare_mesh(TriangleMesh(v, mesh.faces))
    assert prepared.mesh.n_faces == mesh.n_faces - 1 and prepared.mesh.n_verts == mesh.n_verts
    assert prepared.notes == ("dropped 1 zero-area face",)


def half_edges_unique(faces: torch.Tensor) -> bool:
    """Consistent orientation: no directed edge is used twice."""
    half = torch.cat([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    return torch.unique(half, dim=0).shape[0] == half.shape[0]


def test_hole_is_filled_and_its_unreferenced_vertices_lifted():
    mesh = bumpy_sphere(3)
    holed = remove_patch(mesh, 0.02)
    prepared = prepare_mesh(holed)
    used = torch.unique(holed.faces)
    n_used = used.numel()
    added = prepared.mesh.n_verts - n_used
    assert added > 0  # the lid was refined to the size of its neighbours
    assert torch.equal(prepared.kept[:n_used], used)  # the input's kept vertices first, in order
    assert torch.equal(prepared.mesh.verts[:n_used], mesh.verts[used])
    # a new vertex stands for its nearest kept input vertex (what input_map returns for it)
    assert is_nearest(torch.searchsorted(used, prepared.kept[n_used:]), prepared.mesh.verts[n_used:], mesh.verts[used])
    lost = torch.from_numpy(np.setdiff1d(np.arange(mesh.n_verts), used.numpy()))
    assert is_nearest(prepared.lift[lost], mesh.verts[lost], prepared.mesh.verts)
    counts = prepared.mesh.edges_unique()[1]
    assert counts.min() == 2 and counts.max() == 2  # closed and edge-manifold again
    assert half_edges_unique(prepared.mesh.faces)  # the patch is oriented like its surroundings
    assert abs(prepared.mesh.area - mesh.area) < 0.1 * (mesh.area - holed.area)  # measured 0.02
    # the faired lid follows the surface's bulge: its new vertices lie near the removed surface
    # (measured 0.12 of an edge at most; the same vertices before fairing, in the flat lid, 0.38)
    from torch_fmaps.multires import project_to_surface

    edge = float((mesh.verts[mesh.faces[:, 0]] - mesh.verts[mesh.faces[:, 1]]).norm(dim=1).mean())
    assert float(project_to_surface(prepared.mesh.verts[n_used:], mesh).dist.max()) < 0.2 * edge
    loop = int((holed.edges_unique()[1] == 1).sum())
    assert prepared.notes == (f"{lost.numel()} unreferenced vertices",
                              f"filled 1 hole ({loop} boundary vertices; {added} vertices added)",
                              f"{lost.numel()} vertices lifted by nearest vertex")
    kept = prepare_mesh(holed, holes="keep")
    assert torch.equal(kept.mesh.faces, prepared.mesh.faces[: holed.n_faces])
    assert kept.mesh.n_verts == n_used


def test_a_large_boundary_is_not_filled():
    """An open hemisphere (boundary 2.5 sqrt(area)) is a partial shape, not a hole."""
    sphere = icosphere(3)
    upper = sphere.verts[sphere.faces].mean(1)[:, 2] > 0
    hemisphere = TriangleMesh(sphere.verts, sphere.faces[upper])
    prepared = prepare_mesh(hemisphere)
    assert not any("filled" in note for note in prepared.notes)
    assert (prepared.mesh.edges_unique()[1] == 1).any()


@pytest.mark.parametrize("seed", [0, 1])
def test_every_input_vertex_is_lifted_to_a_vertex_in_place(seed):
    """Kept vertices keep their positions; lift is a valid index for every input vertex; kept then lift is identity."""
    mesh = add_fins(duplicate_faces(split_vertices(with_small_sphere(bumpy_sphere(2))), seed=seed), 3, seed=seed)
    prepared = prepare_mesh(mesh)
    assert prepared.lift.shape == (mesh.n_verts,) and prepared.lift.dtype == torch.int64
    assert int(prepared.lift.min()) >= 0 and int(prepared.lift.max()) < prepared.mesh.n_verts
    assert torch.equal(prepared.mesh.verts, mesh.verts[prepared.kept])
    assert torch.equal(prepared.lift[prepared.kept], torch.arange(prepared.mesh.n_verts))
    assert bool((prepared.kept[1:] > prepared.kept[:-1]).all())
    assert prepared.mesh.edges_unique()[1].max() <= 2
    assert len(prepared.notes) == 4  # merged, non-manifold, components, lifted


def test_vertex_permutation_equivariance():
    """Permuting the input vertices permutes the prepared mesh: same stand-in position for every vertex."""
    mesh = split_vertices(with_small_sphere(bumpy_sphere(2)))
    perm = torch.randperm(mesh.n_verts, generator=torch.Generator().manual_seed(3))
    plain, permuted = prepare_mesh(mesh), prepare_mesh(mesh.permuted(perm))
    assert plain.notes == permuted.notes
    assert torch.equal(permuted.mesh.verts[permuted.lift], plain.mesh.verts[plain.lift[perm]])
    tri = lambda p: sorted(map(tuple, p.mesh.verts[p.mesh.faces].reshape(-1, 9).tolist()))  # noqa: E731
    assert tri(plain) == tri(permuted)


def test_input_map_of_a_mesh_to_itself_with_an_extra_component():
    """The identity map between prepared meshes sends each extra vertex to its nearest main vertex."""
    big = bumpy_sphere(2)
    x, y = prepare_mesh(big), prepare_mesh(with_small_sphere(big))
    p2p = input_map(torch.arange(big.n_verts), x, y)
    assert p2p.shape == (big.n_verts + 42,)
    assert torch.equal(p2p[: big.n_verts], torch.arange(big.n_verts))
    assert is_nearest(p2p[big.n_verts:], with_small_sphere(big).verts[big.n_verts:], big.verts)
    back = input_map(torch.arange(big.n_verts), y, x)  # y's prepared vertices are input vertices of y
    assert torch.equal(back, torch.arange(big.n_verts))


def test_prepare_pair_warns_once_per_repaired_mesh():
    clean, damaged = bumpy_sphere(2), with_small_sphere(bumpy_sphere(2))
    with pytest.warns(MeshRepairWarning) as record:
        prepare_pair(damaged, clean)
    assert len(record) == 1
    assert str(record[0].message) == ("two: 2 components (162 + 42 vertices): matched the largest; "
                                      "42 vertices lifted by nearest vertex")
    assert issubclass(MeshRepairWarning, UserWarning)


# ------------------------------------------------------------ refusals
def test_policies_error_name_the_fix():
    with pytest.raises(MeshError, match=r"two: 2 connected components \(vertex counts \[162, 42\]\).*components='largest'"):
        prepare_mesh(with_small_sphere(bumpy_sphere(2)), components="error")
    with pytest.raises(MeshError, match="15 non-manifold edges.*nonmanifold='repair'.*laplacian='robust'"):
        prepare_mesh(duplicate_faces(bumpy_sphere(2)), nonmanifold="error")
    with pytest.raises(MeshError, match="components must be"):
        prepare_mesh(bumpy_sphere(2), components="warn")
    with pytest.raises(MeshError, match="nonmanifold must be"):
        prepare_mesh(bumpy_sphere(2), nonmanifold="robust")
    with pytest.raises(MeshError, match="holes must be"):
        prepare_mesh(bumpy_sphere(2), holes="close")


def test_what_cannot_be_matched_is_refused():
    mesh = icosphere(1)
    v = mesh.verts.clone()
    v[3, 0] = float("nan")
    with pytest.raises(MeshError, match="NaN/inf"):
        prepare_mesh(TriangleMesh(v, mesh.faces))
    with pytest.raises(MeshError, match="no faces"):
        prepare_mesh(TriangleMesh(mesh.verts, torch.zeros(0, 3, dtype=torch.long)))
    with pytest.raises(MeshError, match="face indices"):
        prepare_mesh(TriangleMesh(mesh.verts, mesh.faces + 1))
    tri = TriangleMesh(torch.eye(3, dtype=torch.float64), torch.tensor([[0, 1, 2]]), name="tri")
    with pytest.raises(MeshError, match="tri: only 3 usable vertices"):
        prepare_mesh(tri)
    flat = TriangleMesh(torch.zeros(4, 3, dtype=torch.float64), torch.tensor([[0, 1, 2], [1, 2, 3]]), name="flat")
    with pytest.raises(MeshError, match="flat: every face has zero area"):
        prepare_mesh(flat)


def test_lifted_checks_indices():
    prepared = prepare_mesh(with_small_sphere(bumpy_sphere(2)))
    assert torch.equal(prepared.lifted(torch.tensor([0, 170])), prepared.lift[[0, 170]])
    with pytest.raises(MeshError, match="span \\[0, 204\\] but the mesh has 204 vertices"):
        prepared.lifted(torch.tensor([0, 204]))


def test_detached_sphere_damage_keeps_input_indices():
    mesh = bumpy_sphere(2)
    damaged = add_detached_sphere(mesh)
    assert torch.equal(damaged.verts[: mesh.n_verts], mesh.verts) and damaged.n_verts == mesh.n_verts + 162
    assert np.unique(damaged.connected_components()).size == 2


def signed_volume(mesh: TriangleMesh) -> float:
    v, f = mesh.verts, mesh.faces
    return float(torch.linalg.det(torch.stack([v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]], dim=1)).sum()) / 6.0


def test_inward_winding_is_reversed_outward():
    mesh = bumpy_sphere(2)
    assert signed_volume(mesh) > 0
    inward = TriangleMesh(mesh.verts, mesh.faces[:, [0, 2, 1]], name="inward")
    prepared = prepare_mesh(inward)
    assert any("inward" in note for note in prepared.notes)
    assert torch.equal(prepared.kept, torch.arange(mesh.n_verts))
    assert torch.equal(prepared.mesh.faces, mesh.faces)  # exactly the outward faces back


@pytest.mark.parametrize("seed", [0, 1])
def test_inconsistent_winding_is_made_consistent_and_outward(seed):
    mesh = bumpy_sphere(2)
    rng = np.random.default_rng(seed)
    faces = mesh.faces.clone()
    flip = torch.from_numpy(rng.random(mesh.n_faces) < 0.4)
    faces[flip] = faces[flip][:, [0, 2, 1]]
    prepared = prepare_mesh(TriangleMesh(mesh.verts, faces, name="mixed"))
    assert half_edges_unique(prepared.mesh.faces)  # every edge traversed once each way
    assert signed_volume(prepared.mesh) > 0
    assert torch.equal(prepared.mesh.faces, mesh.faces)


def test_match_does_not_depend_on_the_winding():
    x, y = bumpy_sphere(3), bumpy_sphere(3, seed=1)
    from torch_fmaps.pipeline import MatchConfig, match

    cfg = MatchConfig(k=20, k_final=30, zoomout_samples=0)
    inward = TriangleMesh(y.verts, y.faces[:, [0, 2, 1]], name="inward")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MeshRepairWarning)
        direct = match(x, y, config=cfg, descriptor="wks")
        flipped = match(x, inward, config=cfg, descriptor="wks")
    assert torch.equal(direct.p2p_yx, flipped.p2p_yx)


def _area(verts: np.ndarray, faces: np.ndarray) -> float:
    from torch_fmaps.geometry import face_cross

    return 0.5 * float(np.linalg.norm(face_cross(verts, faces), axis=1).sum())


def test_a_flat_hole_gets_a_flat_lid_of_its_area_and_edge_length():
    """A hole in a plane is covered once, in the plane, by triangles of the size around it."""
    from torch_fmaps.holes import fill_holes

    n = 21
    xy = np.stack(np.meshgrid(np.arange(n), np.arange(n), indexing="ij"), -1).reshape(-1, 2) / (n - 1)
    verts = np.c_[xy, np.zeros(n * n)]
    i = np.arange(n * n).reshape(n, n)[:-1, :-1].ravel()
    faces = np.concatenate([np.stack([i, i + n, i + n + 1], 1), np.stack([i, i + n + 1, i + 1], 1)])
    hole = np.linalg.norm(xy - 0.5, axis=1) < 0.3
    kept = faces[~hole[faces].any(1)]
    filled_verts, filled_faces, loops = fill_holes(verts, kept, max_perimeter=3.0)  # the square's edge is 4
    assert len(loops) == 1
    new = filled_verts.shape[0] - n * n
    lid = filled_faces[kept.shape[0]:]
    assert lid.shape[0] == loops[0] - 2 + 2 * new  # a disc: Euler
    assert np.abs(filled_verts[:, 2]).max() < 1e-12
    assert _area(filled_verts, filled_faces) == pytest.approx(1.0, rel=1e-9)  # the square, covered once
    edges = np.linalg.norm(filled_verts[lid] - filled_verts[lid[:, [1, 2, 0]]], axis=2)
    assert edges.max() < 2.5 / (n - 1)  # a flat lid over the boundary alone has chords up to 12 edges
    assert 0.7 < new / hole.sum() < 1.5  # about as many vertices as were cut out


def test_a_curved_hole_is_refilled_like_the_surface_around_it():
    """A 40-degree cap cut from a sphere: faired between refinements, the lid bulges like the cap.

    Refining the flat lid first and fairing once (Liepa's order) gave 208 vertices for the 301
    removed and 95 % of the cap's area, the new vertices down to radius 0.91.
    """
    import trimesh

    from torch_fmaps.holes import fill_holes

    sphere = trimesh.creation.icosphere(4)
    verts, faces = np.asarray(sphere.vertices), np.asarray(sphere.faces)
    cap = verts[:, 2] >= np.cos(np.radians(40.0))
    kept = faces[~cap[faces].any(1)]
    filled_verts, filled_faces, loops = fill_holes(verts, kept, max_perimeter=10.0)
    assert len(loops) == 1
    lid = filled_faces[kept.shape[0]:]
    assert _area(filled_verts, lid) == pytest.approx(_area(verts, faces[cap[faces].any(1)]), rel=0.02)
    radius = np.linalg.norm(filled_verts[verts.shape[0]:], axis=1)
    assert radius.min() > 0.97 and radius.max() < 1.02
    assert 0.8 < radius.size / cap.sum() < 1.3


def test_real_openings_get_lids_that_stay_in_them():
    """TOSCA_fullres david0's mouth and eyes: every new vertex stays within its opening's radius.

    Faired with the uniform Laplacian between refinements, these lids ballooned (1588 new
    vertices, up to 340 units away, where the shape is 180 tall): the umbrella's thin plate grows
    with its vertex count, the cotangent one does not.
    """
    from torch_fmaps.holes import boundary_loops, fill_holes

    path = DATA_DIR / "TOSCA_fullres" / "off" / "david0.off"
    if not path.is_file():
        pytest.skip("benchmark data ../shared/data/TOSCA_fullres not present")
    mesh = TriangleMesh.load(path, validate=False)
    verts, faces = mesh.verts.numpy().astype(np.float64), mesh.faces.numpy()
    loops = boundary_loops(faces)
    filled_verts, _, sizes = fill_holes(verts, faces, max_perimeter=np.inf)
    assert sorted(sizes) == [32, 34, 34]
    new = filled_verts[verts.shape[0]:]
    centres = np.array([verts[lp].mean(axis=0) for lp in loops])
    radii = np.array([np.linalg.norm(verts[lp] - verts[lp].mean(axis=0), axis=1).max() for lp in loops])
    nearest = (np.linalg.norm(new[:, None] - centres[None], axis=2) / radii).min(axis=1)
    assert nearest.max() < 1.2
    assert 60 < new.shape[0] < 200  # the three openings' ~100 boundary vertices, refined


def test_two_holes_touching_at_a_vertex_are_both_filled():
    """Two faces of one vertex's fan removed: the boundary passes that vertex twice (a pinch).

    The walk turns about each vertex through its faces, so it cuts the pinched boundary into two
    triangles and fills both, which gives back the sphere; loops through such a vertex were left
    open before.
    """
    from torch_fmaps.holes import boundary_loops

    mesh = icosphere(2)
    faces = mesh.faces.numpy()
    fan = np.flatnonzero((faces == 0).any(axis=1))  # vertex 0 has 5 faces
    apart = next(j for j in fan[1:] if np.intersect1d(faces[fan[0]], faces[j]).size == 1)  # only vertex 0 shared
    holed = np.delete(faces, [fan[0], apart], axis=0)
    loops = boundary_loops(holed)
    assert sorted(map(sorted, (lp.tolist() for lp in loops))) == sorted(sorted(faces[i].tolist()) for i in (fan[0], apart))
    prepared = prepare_mesh(TriangleMesh(mesh.verts, torch.from_numpy(holed)))
    assert prepared.notes == ("filled 2 holes (3 + 3 boundary vertices)",)
    assert {tuple(sorted(f)) for f in prepared.mesh.faces.tolist()} == {tuple(sorted(f)) for f in faces.tolist()}
    assert half_edges_unique(prepared.mesh.faces)  # and wound like the rest


@pytest.mark.parametrize("seed", range(6))
def test_filled_holes_close_a_sphere_into_a_sphere(seed):
    """Random patches (0.5-8 % of the vertices, one to three at once) cut from a closed sphere and
    filled: every edge has two faces again and the Euler characteristic is 2 (genus 0), with
    finite positions and no zero-area face."""
    rng = np.random.default_rng(seed)
    holed = bumpy_sphere(3, seed=seed)
    for _ in range(int(rng.integers(1, 4))):
        holed = remove_patch(holed, float(rng.uniform(0.005, 0.08)), seed=int(rng.integers(1 << 30)))
    _assert_filled_into_a_sphere(holed)


def test_many_small_holes_close_a_sphere_into_a_sphere():
    """A scan's dozens of small holes (40 patches of 0.2 % of the vertices, 24 holes where they touch),
    filled in one pass."""
    holed = bumpy_sphere(4, seed=3)
    for seed in range(40):
        holed = remove_patch(holed, 0.002, seed=seed)
    assert len(_assert_filled_into_a_sphere(holed)) >= 20


def _assert_filled_into_a_sphere(holed: TriangleMesh) -> list[int]:
    """Fill every hole of a holed sphere and check that a closed genus-0 surface comes out (every
    edge two faces, Euler characteristic 2) with finite positions and no zero-area face; returns
    the filled loops' sizes."""
    from torch_fmaps.geometry import face_cross, unique_edges
    from torch_fmaps.holes import fill_holes

    verts, faces = holed.verts.numpy(), holed.faces.numpy()
    used = np.unique(faces)
    filled_verts, filled_faces, loops = fill_holes(verts, faces, max_perimeter=np.inf)
    assert loops
    _, counts = unique_edges(filled_faces)
    assert (counts == 2).all()
    n_used = used.size + filled_verts.shape[0] - verts.shape[0]
    assert n_used - counts.size + filled_faces.shape[0] == 2
    assert np.isfinite(filled_verts).all()
    assert np.linalg.norm(face_cross(filled_verts, filled_faces), axis=1).min() > 0
    return loops


def test_cotangent_fairing_of_a_degenerate_lid_falls_back_to_the_uniform_one():
    """A lid vertex on its boundary's line has zero-area triangles: the cotangent weights are
    undefined there, and the faired positions come from the uniform thin plate, finite."""
    from torch_fmaps.holes import fair

    t = np.linspace(0, 2 * np.pi, 8, endpoint=False)
    verts = np.r_[np.stack([np.cos(t), np.sin(t), np.zeros(8)], 1), [[1.0, 0.0, 0.0]]]  # centre on corner 0
    faces = np.stack([np.roll(np.arange(8), -1), np.arange(8), np.full(8, 8)], 1)
    faired = fair(verts, faces, np.array([8]), cotan=True)
    assert np.isfinite(faired).all()
    np.testing.assert_allclose(faired, fair(verts, faces, np.array([8])))


def test_a_lid_does_not_depend_on_the_other_holes():
    """Two holes far apart on a sphere: each gets the lid it gets alone (the same new vertices, in
    the same order, and triangles), however many rounds the other one needs; a lid used to be
    refined until every lid stopped growing."""
    import trimesh

    from torch_fmaps.holes import fill_holes

    sphere = trimesh.creation.icosphere(4)
    verts, faces = np.asarray(sphere.vertices), np.asarray(sphere.faces)
    small = verts[:, 2] >= np.cos(np.radians(15.0))  # fewer rounds than the large one
    large = verts[:, 2] <= -np.cos(np.radians(45.0))

    def lid(holes: np.ndarray, where: np.ndarray) -> tuple[np.ndarray, set]:
        """The new vertices near the hole ``where`` and the lid's triangles there, by position."""
        kept = faces[~holes[faces].any(1)]
        filled_verts, filled_faces, loops = fill_holes(verts, kept, max_perimeter=np.inf)
        assert len(loops) == int(holes.sum() > where.sum()) + 1
        near = np.zeros(filled_verts.shape[0], dtype=bool)
        near[verts.shape[0]:] = np.sign(filled_verts[verts.shape[0]:, 2]) == np.sign(verts[where, 2].mean())
        tris = filled_faces[kept.shape[0]:]
        tris = tris[near[tris].any(1)]
        key = {tuple(sorted(map(tuple, np.round(filled_verts[t], 9).tolist()))) for t in tris}
        return filled_verts[near], key  # in the order of their indices

    for hole in (small, large):
        alone_verts, alone_tris = lid(hole, hole)
        both_verts, both_tris = lid(small | large, hole)
        assert alone_verts.shape[0] > 1
        np.testing.assert_allclose(both_verts, alone_verts, atol=1e-9)
        assert both_tris == alone_tris


def test_the_note_of_many_filled_holes_names_the_four_largest():
    """A scan's dozens of holes stay one short warning line: the four largest boundaries, then '...'."""
    import re

    from torch_fmaps.holes import boundary_loops

    holed = bumpy_sphere(4, seed=3)
    for seed in range(40):
        holed = remove_patch(holed, 0.002, seed=seed)
    sizes = sorted((lp.size for lp in boundary_loops(holed.faces.numpy())), reverse=True)
    note = next(n for n in prepare_mesh(holed).notes if n.startswith("filled"))
    largest = re.escape(" + ".join(map(str, sizes[:4])))
    assert re.fullmatch(rf"filled {len(sizes)} holes \({largest} \+ \.\.\. boundary vertices; \d+ vertices added\)",
                        note), note


def test_edge_sides_name_the_faces_of_each_edge():
    """geometry.edge_sides: the flat sides ``3 * face + i`` listed for an edge are the face sides
    (opposite corner ``i``) that run along it, every side once, in face order."""
    from torch_fmaps.geometry import EDGE_KEY, edge_keys, edge_sides, face_edges

    faces = icosphere(2).faces.numpy()
    edges, edge_id, counts = face_edges(faces)
    sides, first = edge_sides(edge_id, counts)
    assert np.array_equal(np.sort(sides), np.arange(faces.size))
    for e in range(0, len(edges), 17):
        listed = sides[first[e]:first[e] + counts[e]]
        face, i = listed // 3, listed % 3
        assert np.all(np.diff(face) > 0)
        ends = np.sort(np.stack([faces[face, (i + 1) % 3], faces[face, (i + 2) % 3]], 1), axis=1)
        assert (ends == edges[e]).all()
    assert edge_keys(np.array([7]), np.array([3]))[0] == 3 * EDGE_KEY + 7 == edge_keys(np.array([3]), np.array([7]))[0]
