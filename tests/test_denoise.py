"""Taubin smoothing before the spectral solve (torch_fmaps.denoise)."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import torch

from torch_fmaps.denoise import (FLAT_EDGES_FRACTION, ROUGHNESS_THRESHOLD, NoiseWarning, denoised,
                                 flat_edge_fraction, roughness, taubin_smooth)
from torch_fmaps.errors import ShapeError
from torch_fmaps.mesh import TriangleMesh
from torch_fmaps.geometry import midpoint_refine, unique_edges
from torch_fmaps.synthetic.damage import add_noise

from conftest import icosphere, random_rotation


def lattice(n: int = 8) -> tuple[np.ndarray, np.ndarray]:
    """A regular triangulated square in z = 0: every inner vertex is the mean of its 6 neighbours."""
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    verts = np.stack([i + 0.5 * j, j * np.sqrt(3) / 2, 0 * i], axis=-1).reshape(-1, 3).astype(float)
    v = (i * n + j)[:-1, :-1].ravel()
    faces = np.concatenate([np.stack([v, v + n, v + 1], 1), np.stack([v + 1, v + n, v + n + 1], 1)])
    return verts, faces


def test_a_regular_plane_is_a_fixed_point_and_its_rim_is_held():
    verts, faces = lattice()
    lifted = verts.copy()
    lifted[:, 2] = 0.3 * np.random.default_rng(0).standard_normal(len(verts))  # height noise
    edges, counts = unique_edges(faces)
    rim = np.zeros(len(verts), dtype=bool)
    rim[edges[counts == 1].ravel()] = True
    lifted[rim, 2] = 0.0
    out = taubin_smooth(lifted, faces, 3)
    assert np.allclose(taubin_smooth(verts, faces, 5), verts, atol=1e-12)  # nothing to remove
    assert np.array_equal(out[rim], lifted[rim])  # the boundary does not move
    assert np.abs(out[~rim, 2]).mean() < 0.6 * np.abs(lifted[~rim, 2]).mean()
    assert np.allclose(out[:, :2], lifted[:, :2], atol=1e-12)  # a flat lattice moves only in z


def test_noise_is_damped_and_the_shape_kept():
    sphere = icosphere(4)
    noisy = add_noise(sphere, 0.2, seed=0)
    out = taubin_smooth(noisy.verts.numpy(), noisy.faces.numpy(), 3)
    radius_in, radius_out = (np.linalg.norm(v, axis=1) for v in (noisy.verts.numpy(), out))
    assert radius_out.std() < 0.6 * radius_in.std()
    assert abs(radius_out.mean() - 1.0) < 0.01  # Taubin's μ step undoes the shrinking


def test_smoothing_commutes_with_rigid_motion_scale_and_vertex_order():
    mesh = add_noise(icosphere(3), 0.2, seed=1)
    v, f = mesh.verts.numpy(), mesh.faces.numpy()
    R = random_rotation(2).numpy()
    out = taubin_smooth(v, f, 3)
    assert np.allclose(taubin_smooth(2.5 * v @ R.T + 1.0, f, 3), 2.5 * out @ R.T + 1.0, atol=1e-10)
    perm = np.random.default_rng(3).permutation(len(v))
    inverse = np.argsort(perm)
    assert np.allclose(taubin_smooth(v[perm], inverse[f], 3), out[perm], atol=1e-12)


def test_zero_steps_is_a_copy_and_bad_settings_are_refused():
    mesh = icosphere(2)
    v, f = mesh.verts.numpy(), mesh.faces.numpy()
    out = taubin_smooth(v, f, 0)
    assert np.array_equal(out, v) and out is not v
    for steps in (-1, 1.5, True):
        with pytest.raises(ShapeError, match="non-negative integer"):
            taubin_smooth(v, f, steps)
    with pytest.raises(ShapeError, match="0 < lam < -mu"):
        taubin_smooth(v, f, 1, lam=0.5, mu=-0.4)


def test_roughness_tells_noise_from_curvature_and_is_invariant():
    fine, coarse = icosphere(4), icosphere(2)
    for clean in (fine, coarse, fine.scaled(40.0)):
        assert roughness(clean.verts.numpy(), clean.faces.numpy()) < ROUGHNESS_THRESHOLD
    noisy = add_noise(fine, 0.2, seed=5)
    v, f = noisy.verts.numpy(), noisy.faces.numpy()
    rough = roughness(v, f)
    assert rough > ROUGHNESS_THRESHOLD
    R = random_rotation(6).numpy()
    perm = np.random.default_rng(7).permutation(len(v))
    assert roughness(3.0 * v @ R.T - 2.0, f) == pytest.approx(rough, rel=1e-9)
    assert roughness(v[perm], np.argsort(perm)[f]) == pytest.approx(rough, rel=1e-9)


def test_denoised_smooths_rough_meshes_only_and_says_so():
    clean, noisy = icosphere(3), add_noise(icosphere(3), 0.2, seed=8)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert denoised(clean) is clean and denoised(noisy, "off") is noisy
    with pytest.warns(NoiseWarning, match=r"roughness 1\.\d{3} > 0\.85.*denoise='off'"):
        out = denoised(noisy)
    assert torch.equal(out.faces, noisy.faces)
    assert np.allclose(out.verts.numpy(), taubin_smooth(noisy.verts.numpy(), noisy.faces.numpy()))
    with pytest.warns(NoiseWarning, match="denoise='always'"):
        assert not torch.equal(denoised(clean, "always").verts, clean.verts)
    with pytest.raises(ShapeError, match="'auto', 'always' or 'off'"):
        denoised(clean, "yes")


def irregular_bumpy_sphere(n: int = 800, seed: int = 0) -> TriangleMesh:
    """The convex hull of random points on the unit sphere, moved radially by smooth bumps: an
    irregular triangulation (an icosphere's regular one reads smooth even when subdivided)."""
    from scipy.spatial import ConvexHull

    p = np.random.default_rng(seed).normal(size=(n, 3))
    p /= np.linalg.norm(p, axis=1, keepdims=True)
    faces = ConvexHull(p).simplices
    tri = p[faces]
    inward = (np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]) * tri.mean(1)).sum(1) < 0
    faces[inward] = faces[inward][:, ::-1]
    verts = p * (1 + 0.2 * np.sin(3 * p[:, 0]) * np.cos(2 * p[:, 1]) + 0.1 * p[:, 2] ** 3)[:, None]
    return TriangleMesh(torch.from_numpy(verts), torch.from_numpy(faces.astype(np.int64)), name="bumpy")


def test_the_flat_facets_of_a_refined_mesh_are_not_noise():
    mesh = irregular_bumpy_sphere()
    v, f, _ = midpoint_refine(mesh.verts.numpy(), mesh.faces.numpy())  # new vertices on the old triangles
    faceted = TriangleMesh(torch.from_numpy(v), torch.from_numpy(f), name="faceted")
    # the three inner edges of each split triangle are flat, its six outer halves are not
    assert flat_edge_fraction(v, f) == pytest.approx(0.5, abs=1e-3)
    assert flat_edge_fraction(mesh.verts.numpy(), mesh.faces.numpy()) < 0.01
    noisy = add_noise(faceted, 0.2, seed=2)
    assert flat_edge_fraction(noisy.verts.numpy(), noisy.faces.numpy()) < 1e-3 < FLAT_EDGES_FRACTION
    R = random_rotation(4).numpy()
    perm = np.random.default_rng(5).permutation(len(v))
    assert flat_edge_fraction(2.0 * v[perm] @ R.T + 1.0, np.argsort(perm)[f]) == flat_edge_fraction(v, f)
    # the roughness test reads the facets as rough; the flat edges say they are not noise
    assert roughness(v, f) > ROUGHNESS_THRESHOLD
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert denoised(faceted) is faceted
    with pytest.warns(NoiseWarning, match="roughness"):
        assert denoised(noisy) is not noisy
    with pytest.warns(NoiseWarning, match="denoise='always'"):
        assert not torch.equal(denoised(faceted, "always").verts, faceted.verts)


def test_match_solves_on_the_filtered_mesh_and_evaluates_on_the_input():
    from dataclasses import replace

    from torch_fmaps.metrics import evaluate_map
    from torch_fmaps.pipeline import MatchConfig, match

    mesh = add_noise(icosphere(3), 0.2, seed=4)
    cfg = MatchConfig(k=20, k_final=30, n_descriptors=30, zoomout_samples=0)
    gt = (torch.arange(mesh.n_verts), torch.arange(mesh.n_verts))
    with pytest.warns(NoiseWarning):
        result = match(mesh, mesh, config=cfg, descriptor="wks", gt=gt)
    assert torch.equal(result.errors.strict, evaluate_map(result.p2p_yx, mesh, *gt).strict)
    off = match(mesh, mesh, config=replace(cfg, denoise="off"), descriptor="wks")
    assert not torch.equal(result.C_xy, off.C_xy)  # the solve saw other positions
    with pytest.raises(ShapeError, match="denoise"):
        MatchConfig(denoise="on")


def test_cli_prints_one_warning_line_per_noisy_mesh_naming_the_flag(tmp_path, capsys):
    from torch_fmaps.cli import main as cli_main

    mesh = add_noise(icosphere(3), 0.2, seed=9)
    for name in ("x", "y"):
        mesh.save(tmp_path / f"{name}.off")
    out = tmp_path / "map.txt"
    rc = cli_main(["match", str(tmp_path / "x.off"), str(tmp_path / "y.off"), "--out", str(out),
                   "--k", "20", "--k-final", "30", "--descriptor", "wks"])
    assert rc == 0 and len(out.read_text().splitlines()) == mesh.n_verts
    lines = [line for line in capsys.readouterr().err.splitlines() if "warning" in line]
    assert len(lines) == 2 and all("smoothed copy" in line and "--denoise off keeps it" in line for line in lines)
    assert cli_main(["info", str(tmp_path / "x.off"), "--k", "10"]) == 0
    assert "match smooths its positions for the solve by default" in capsys.readouterr().out
