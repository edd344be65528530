"""Synthetic pairs: closed manifold meshes, determinism, near-isometry, independent remeshing."""

from __future__ import annotations

import argparse
import subprocess
import sys
import textwrap
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from torch_fmaps import TriangleMesh
from torch_fmaps.synthetic import PairConfig, make_pair, make_shapes
from torch_fmaps.synthetic.dataset import SyntheticPairDataset, collate_pairs
from torch_fmaps.synthetic.deform import dual_quaternion_skinning
from torch_fmaps.cli.parser import add_synth_parser
from torch_fmaps.synthetic.export import class_name, export_dataset
from torch_fmaps.synthetic.groundtruth import closest_points_on_mesh
from torch_fmaps.synthetic.isosurface import marching_tetrahedra
from torch_fmaps.viz import contact_sheet, correspondence_figure

SMALL = PairConfig(n_verts=2000)
PACKAGE_DIR = Path(__file__).resolve().parents[1] / "torch_fmaps" / "synthetic"


def _geodesic(pair, n_samples: int = 40):
    return pair.geodesic_distortion(n_samples=n_samples)


@pytest.fixture(scope="module", params=["humanoid", "quadruped", "freeform"])
def family_pair(request):
    return make_pair(11, replace(SMALL, kinds=(request.param,)))


# ------------------------------------------------------------------ meshes
def test_marching_tetrahedra_sphere_is_closed_and_oriented():
    g = np.linspace(-1.3, 1.3, 27)
    x, y, z = np.meshgrid(g, g, g, indexing="ij")
    verts, faces = marching_tetrahedra(np.sqrt(x**2 + y**2 + z**2) - 1.0, g[1] - g[0], np.full(3, -1.3))
    mesh = TriangleMesh(torch.from_numpy(verts), torch.from_numpy(faces)).validate()
    _, counts = mesh.edges_unique()
    assert np.all(counts == 2)
    tri = verts[faces]
    volume = np.einsum("md,md->m", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum() / 6
    assert volume == pytest.approx(4 / 3 * np.pi, rel=0.03)  # positive: faces point outwards


def test_pair_meshes_watertight_manifold_one_component(family_pair):
    pair = family_pair
    for mesh in (pair.x, pair.y):
        mesh.validate()  # degenerate faces, non-manifold edges, isolated vertices, components
        _, counts = mesh.edges_unique()
        assert np.all(counts == 2), "every edge has exactly two faces: closed surface"
        assert mesh.n_verts - counts.size + mesh.n_faces == 2, "genus 0"
        lo, hi = SMALL.n_verts * (1 - SMALL.n_verts_jitter), SMALL.n_verts * (1 + SMALL.n_verts_jitter)
        assert lo - 1 <= mesh.n_verts <= hi + 1
    assert pair.p2p_yx.shape == (pair.y.n_verts,)
    assert int(pair.p2p_yx.min()) >= 0 and int(pair.p2p_yx.max()) < pair.x.n_verts
    assert torch.allclose(pair.bary_yx.sum(1), torch.ones(pair.y.n_verts, dtype=torch.float64))


def test_family_is_respected(family_pair):
    assert family_pair.kind in ("humanoid", "quadruped", "freeform")


def test_humanoids_have_human_proportions():
    """Arms and legs must differ as in people (a learned descriptor trained on look-alike limbs
    swapped the arms and legs of real humans): the arm (shoulder to finger tips) shorter than the
    leg (hip to ankle), the thigh clearly thicker than the upper arm."""
    from torch_fmaps.synthetic.creatures import random_creature
    from torch_fmaps.synthetic.primitives import RoundCone

    for seed in range(20):
        c = random_creature(np.random.default_rng(seed), ("humanoid",))
        j = c.skeleton.joints
        # joint layout of the builder: 4-6 shoulder, elbow, wrist; 7-9 hip, knee, ankle (left side)
        shoulder, elbow, wrist, hip, knee, ankle = (j[i] for i in range(4, 10))
        arm = (np.linalg.norm(elbow - shoulder) + np.linalg.norm(wrist - elbow)) / 0.8  # + the hand
        leg = np.linalg.norm(knee - hip) + np.linalg.norm(ankle - knee)
        assert 0.7 < arm / leg < 0.95, (seed, arm / leg)
        upper_arm = [p for p in c.primitives if isinstance(p, RoundCone) and p.owner == 4]
        thigh = [p for p in c.primitives if isinstance(p, RoundCone) and p.owner == 7]
        assert len(upper_arm) == len(thigh) == 1
        assert 1.5 < thigh[0].ra / upper_arm[0].ra < 2.2, seed


def test_humanoids_have_a_front_and_a_back():
    """A humanoid must not look the same after a half turn about its vertical axis (+y): that
    turn composes the left-right and the front-back mirror images, so it keeps the orientation and
    no orientation term rejects it. Without a nose, chest, buttocks, thumbs and heels, 5 of 8
    synthetic humanoid pairs were matched turned round (the WKS pipeline's mean error x100 24.6,
    11.3 with them). Measured on the rest body as the fraction of its volume that moves in or out
    under the half turn, against the same under the left-right mirror (which arms laid out a
    little differently on each side also move): the old generator's excess was 0.00-0.11, 0.02
    on most seeds; this one's is 0.12-0.18."""
    from torch_fmaps.synthetic.creatures import random_creature
    from torch_fmaps.synthetic.primitives import body_field

    def moved_fraction(creature, flip: np.ndarray, rng: np.random.Generator) -> float:
        lo, hi = creature.bounds()
        half = 0.5 * float(np.max(hi - lo))
        points = np.array([0.0, 0.5 * (lo[1] + hi[1]), 0.0]) + rng.uniform(-half, half, (20000, 3))
        inside, inside_flipped = (body_field(creature.primitives, q) < 0 for q in (points, points * flip))
        return float(np.sum(inside ^ inside_flipped) / np.sum(inside | inside_flipped))

    for seed in range(6):
        c = random_creature(np.random.default_rng(seed), ("humanoid",))
        rng = np.random.default_rng(0)
        half_turn = moved_fraction(c, np.array([-1.0, 1.0, -1.0]), rng)
        mirror = moved_fraction(c, np.array([-1.0, 1.0, 1.0]), rng)
        assert half_turn > mirror + 0.08, (seed, half_turn, mirror)


def test_same_seed_same_output_and_seeds_differ():
    a, b, c = make_pair(4, SMALL), make_pair(4, SMALL), make_pair(5, SMALL)
    for name in ("x", "y"):
        assert torch.equal(getattr(a, name).verts, getattr(b, name).verts)
        assert torch.equal(getattr(a, name).faces, getattr(b, name).faces)
    assert torch.equal(a.p2p_yx, b.p2p_yx)
    assert (a.x.n_verts, a.y.n_verts) != (c.x.n_verts, c.y.n_verts) or not torch.equal(a.x.verts, c.x.verts)


def test_remeshed_connectivity_differs():
    """Equal vertex counts (no jitter) and still unrelated triangles."""
    pair = make_pair(6, replace(SMALL, n_verts_jitter=0.0))
    assert pair.x.n_verts == pair.y.n_verts
    assert not torch.equal(pair.x.faces, pair.y.faces)
    faces_x = {tuple(f) for f in np.sort(pair.x.faces.numpy(), axis=1)}
    mapped = np.sort(pair.p2p_yx.numpy()[pair.y.faces.numpy()], axis=1)
    shared = np.mean([tuple(f) in faces_x for f in mapped])
    assert shared < 0.5, f"{shared:.0%} of y's triangles map onto triangles of x"
    valence_x = np.bincount(pair.x.faces.numpy().ravel())
    valence_y = np.bincount(pair.y.faces.numpy().ravel())
    assert not np.array_equal(valence_x[pair.p2p_yx.numpy()], valence_y)


def test_ground_truth_points_lie_on_x_near_the_rest_vertices_of_y():
    _, (x, y) = make_shapes(7, 2, SMALL)
    face, bary, dist = closest_points_on_mesh(y.rest_verts, x.rest_verts, x.faces)
    edge = np.linalg.norm(x.rest_verts[x.faces[:, 0]] - x.rest_verts[x.faces[:, 1]], axis=1).mean()
    assert np.quantile(dist, 0.99) < 0.2 * edge
    assert np.all(bary >= -1e-12)


def test_closest_points_on_mesh_recovers_face_points():
    pair = make_pair(3, SMALL)
    v, f = pair.x.verts.numpy(), pair.x.faces.numpy()
    rng = np.random.default_rng(0)
    faces = rng.integers(0, len(f), 200)
    bary = rng.dirichlet(np.ones(3), 200)
    points = np.einsum("qc,qcd->qd", bary, v[f[faces]])
    # k = 8: the flat hands of the humanoids have sliver triangles whose points can have none of
    # the triangle's corners among their 4 nearest vertices (the default k = 4 then lands on a
    # neighbouring face, 2.5e-4 away here: 1 % of an edge, harmless for ground truth)
    _, _, dist = closest_points_on_mesh(points, v, f, k=8)
    assert np.max(dist) < 1e-9
    _, _, dist4 = closest_points_on_mesh(points, v, f)
    assert np.quantile(dist4, 0.99) < 1e-9 and np.max(dist4) < 0.02 * np.median(
        np.linalg.norm(v[f[:, 0]] - v[f[:, 1]], axis=1))


# ------------------------------------------------------------------ deformation
def test_dual_quaternion_skinning_reproduces_a_rigid_motion():
    rng = np.random.default_rng(0)
    q, r = np.linalg.qr(rng.standard_normal((3, 3)))
    q = q * np.sign(np.diag(r))
    q = q if np.linalg.det(q) > 0 else -q
    transform = np.eye(4)
    transform[:3, :3], transform[:3, 3] = q, [0.3, -1.0, 2.0]
    points = rng.standard_normal((50, 3))
    weights = rng.dirichlet(np.ones(3), 50)
    moved = dual_quaternion_skinning(points, weights, np.stack([transform] * 3))
    np.testing.assert_allclose(moved, points @ q.T + transform[:3, 3], atol=1e-10)


def test_default_pairs_are_near_isometric():
    for seed in (0, 1):
        g = _geodesic(make_pair(seed, SMALL))
        assert g.correlation > 0.95, f"seed {seed}: geodesic correlation {g.correlation:.3f}"


def test_distortion_grows_with_the_noise_knob():
    stats = []
    for noise in (0.0, 0.1, 0.3):
        pair = make_pair(2, replace(SMALL, noise=noise))
        stats.append((_geodesic(pair).mean_relative_change, pair.edge_change_y))
    geo, edge = zip(*stats)
    assert geo[0] < geo[1] < geo[2], geo
    assert edge[0] < edge[1] < edge[2], edge


# ------------------------------------------------------------------ no real data
def test_package_never_names_the_real_data():
    for path in PACKAGE_DIR.glob("*.py"):
        text = path.read_text()
        assert "shared/data" not in text and "../shared" not in text, path


def test_generator_runs_without_real_data(tmp_path):
    """In a subprocess whose ``../shared`` does not exist, and no mesh or .vts file is read."""
    cwd = tmp_path / "work"
    cwd.mkdir()
    script = textwrap.dedent("""
        import sys
        opened = []
        def hook(event, args):
            if event == "open" and isinstance(args[0], str):
                name = args[0]
                if ("shared/data" in name or "TOSCA" in name
                        or name.endswith((".off", ".vts", ".obj", ".ply"))):
                    opened.append(name)
        sys.addaudithook(hook)
        from torch_fmaps.synthetic import PairConfig, make_pair
        pair = make_pair(1, PairConfig(n_verts=1000))
        assert pair.y.n_verts > 0
        assert not opened, opened
        print("ok")
    """)
    assert not (cwd / ".." / "shared").exists()
    out = subprocess.run([sys.executable, "-c", script], cwd=cwd, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "ok"


# ------------------------------------------------------------------ dataset and export
def test_dataset_caches_pairs_and_bases(tmp_path):
    config = PairConfig(n_verts=1000)
    ds = SyntheticPairDataset(range(2), config, k=8, cache_dir=tmp_path)
    item = ds[1]
    assert item["basis_x"].evecs.shape == (item["x"].n_verts, 8)
    assert item["p2p_yx"].shape == (item["y"].n_verts,)
    assert len(list(tmp_path.glob(f"synthetic-v*-{config.key()}/*.npz"))) == 1
    again = SyntheticPairDataset(range(2), config, cache_dir=tmp_path)[1]
    assert torch.equal(again["y"].verts, item["y"].verts) and torch.equal(again["p2p_yx"], item["p2p_yx"])
    loader = torch.utils.data.DataLoader(SyntheticPairDataset(range(2), config, cache_dir=tmp_path),
                                         batch_size=2, collate_fn=collate_pairs)
    batch = next(iter(loader))
    assert [b["seed"] for b in batch] == [0, 1]


def test_export_writes_the_tosca_layout(tmp_path):
    out = export_dataset(tmp_path / "synth", 2, seed=26, n_verts=1000, poses=3, progress=False)
    pairs = (out / "test_pairs.txt").read_text().splitlines()
    assert len(pairs) == 2 * 3
    for line in pairs:
        a, b = line.split("\t")
        assert a.rstrip("0123456789") == b.rstrip("0123456789")  # same class
        mesh_a = TriangleMesh.load(out / "off" / f"{a}.off")
        mesh_b = TriangleMesh.load(out / "off" / f"{b}.off")
        vts_a = np.loadtxt(out / "corres" / f"{a}.vts", dtype=np.int64)
        vts_b = np.loadtxt(out / "corres" / f"{b}.vts", dtype=np.int64)
        assert vts_a.shape == vts_b.shape
        assert vts_a.min() >= 1 and vts_a.max() <= mesh_a.n_verts  # 1-based
        assert vts_b.min() >= 1 and vts_b.max() <= mesh_b.n_verts
    assert (out / "contact_sheet.png").stat().st_size > 0
    assert class_name(27, "humanoid") == "humanoid_bb"


def test_synth_subcommand_parses():
    parser = argparse.ArgumentParser()
    add_synth_parser(parser.add_subparsers())
    args = parser.parse_args(["synth", "--n", "7", "--noise", "0.1", "--anisotropic", "out"])
    assert args.n == 7 and args.noise == 0.1 and args.out_dir == Path("out") and callable(args.func)
    assert args.anisotropic and args.poses == 2 and args.n_verts == 5000


def test_pictures_are_written(tmp_path):
    pair = make_pair(0, PairConfig(n_verts=1000))
    x = (pair.x.verts.numpy(), pair.x.faces.numpy())
    contact_sheet([x, x], tmp_path / "sheet.png", columns=2)
    correspondence_figure([(*x, pair.y.verts.numpy(), pair.y.faces.numpy(), pair.p2p_yx.numpy())],
                          tmp_path / "pairs.png")
    assert (tmp_path / "sheet.png").stat().st_size > 0 and (tmp_path / "pairs.png").stat().st_size > 0


def _aspect_p95(mesh: TriangleMesh) -> float:
    tri = mesh.verts.numpy()[mesh.faces.numpy()]
    longest = np.max([np.linalg.norm(tri[:, i] - tri[:, (i + 1) % 3], axis=1) for i in range(3)], axis=0)
    area = mesh.face_areas().numpy()
    return float(np.quantile(longest**2 / (area * 4 / np.sqrt(3)), 0.95))  # 1 for equilateral


def test_anisotropic_variant_has_worse_triangles():
    iso = make_pair(8, SMALL)
    aniso = make_pair(8, replace(SMALL, relax_iterations=0))
    assert _aspect_p95(aniso.y) > 2 * _aspect_p95(iso.y)
    aniso.y.validate()


# ------------------------------------------------------------------ slow
@pytest.mark.slow
def test_a_5k_pair_takes_under_3_seconds():
    import time

    make_pair(100, PairConfig(n_verts=1000))  # warm imports
    seconds = []
    for seed in range(3):
        t0 = time.perf_counter()
        make_pair(seed, PairConfig(n_verts=5000))
        seconds.append(time.perf_counter() - t0)
    assert np.median(seconds) < 3.0, seconds


@pytest.mark.slow
def test_20k_pairs_are_valid_and_near_isometric():
    pair = make_pair(1, PairConfig(n_verts=20000))
    pair.x.validate()
    pair.y.validate()
    assert _geodesic(pair, n_samples=24).correlation > 0.95

