"""Geodesic distortion of point maps, and the ZoomOut guard that uses it."""

from __future__ import annotations

from dataclasses import replace

import pytest
import torch

import torch_fmaps as tf
from torch_fmaps.cli.options import match_config
from torch_fmaps.cli.parser import build_parser
from torch_fmaps.distortion import DistortionScorer
from torch_fmaps.errors import MapError, ShapeError
from torch_fmaps.pipeline import _CandidateMap, _guarded, _Timer
from torch_fmaps.pointwise import p2p_to_fmap

from layer_helpers import bumpy_sphere, rotation

K = 20


@pytest.fixture(scope="module")
def pair():
    """A bumpy sphere, a rotated, moved and vertex-permuted copy, and the true map ``perm``."""
    mesh_x = bumpy_sphere(3)
    perm = torch.randperm(mesh_x.n_verts, generator=torch.Generator().manual_seed(5))
    mesh_y = tf.TriangleMesh(mesh_x.verts @ rotation(2).T + 0.3, mesh_x.faces).permuted(perm)
    return mesh_x, mesh_y, perm


def _scrambled(n_x: int, size: int, seed: int = 0) -> torch.Tensor:
    return torch.randint(0, n_x, (size,), generator=torch.Generator().manual_seed(seed))


def test_an_isometry_has_no_distortion_and_a_scrambled_map_has_much(pair):
    mesh_x, mesh_y, perm = pair
    scorer = DistortionScorer(mesh_x, mesh_y, n_samples=50)
    assert scorer.distortion(perm[scorer.samples]) < 1e-12  # rigid motion and vertex order
    assert scorer.distortion(_scrambled(mesh_x.n_verts, 50)) > 0.3


def test_distortion_does_not_depend_on_a_common_scale(pair):
    """(``match`` compares shapes at unit area each.)"""
    mesh_x, mesh_y, perm = pair
    images = perm[DistortionScorer(mesh_x, mesh_y, 40).samples]
    images[::3] = _scrambled(mesh_x.n_verts, images[::3].numel())
    d = DistortionScorer(mesh_x, mesh_y, 40).distortion(images)
    d_scaled = DistortionScorer(mesh_x.scaled(3.0), mesh_y.scaled(3.0), 40).distortion(images)
    assert d > 0.05 and d_scaled == pytest.approx(d, rel=1e-9)


def test_bad_images_are_refused(pair):
    mesh_x, mesh_y, perm = pair
    scorer = DistortionScorer(mesh_x, mesh_y, n_samples=30)
    with pytest.raises(MapError, match="for each of the 30 samples"):
        scorer.distortion(perm[:29])
    with pytest.raises(MapError, match="a vertex of x"):
        scorer.distortion(torch.full((30,), mesh_x.n_verts))


def _candidate(pair, init_true: bool) -> tuple[_CandidateMap, tuple]:
    """A candidate whose map before ZoomOut is the true one and whose ZoomOut map is scrambled,
    or the other way round."""
    mesh_x, mesh_y, perm = pair
    bases = tf.SpectralBasis.from_mesh(mesh_x, K), tf.SpectralBasis.from_mesh(mesh_y, K)
    scrambled = _scrambled(mesh_x.n_verts, mesh_y.n_verts, seed=1)
    C_init = p2p_to_fmap(perm if init_true else scrambled, *bases).double()
    refined = scrambled if init_true else perm
    return _CandidateMap(C_init, None, p2p_to_fmap(refined, *bases), refined), bases


@pytest.mark.parametrize("init_true", [True, False])
def test_the_guard_keeps_the_less_distorted_map(pair, init_true):
    mesh_x, mesh_y, perm = pair
    candidate, bases = _candidate(pair, init_true)
    kept, distortion = _guarded(candidate, tf.MatchConfig(k=K, k_final=K + 5), DistortionScorer(mesh_x, mesh_y), bases, _Timer())
    worse, better = ("zoomout", "initial") if init_true else ("initial", "zoomout")
    assert distortion[better] < 0.05 < 0.3 < distortion[worse]
    if init_true:  # the map before ZoomOut, on every vertex, and its functional map
        assert kept.C_xy is candidate.C_xy_init and torch.equal(kept.p2p_yx, kept.p2p_yx_init)
        assert float((kept.p2p_yx == perm).double().mean()) > 0.95
    else:
        assert kept is candidate


def test_match_reports_the_guard(pair):
    mesh_x, mesh_y, perm = pair
    config = tf.MatchConfig(k=K, k_final=30, n_descriptors=K)
    on = tf.match(mesh_x, mesh_y, config=config, descriptor="wks")
    assert set(on.distortion) == {"initial", "zoomout"} and on.zoomout_kept  # an isometry: ZoomOut kept
    off = tf.match(mesh_x, mesh_y, config=replace(config, zoomout_guard=None), descriptor="wks")
    assert off.distortion == {} and off.zoomout_kept and torch.equal(off.p2p_yx, on.p2p_yx)
    plain = tf.match(mesh_x, mesh_y, config=replace(config, zoomout=False), descriptor="wks")
    assert plain.distortion == {} and not plain.zoomout_kept


def test_guard_settings():
    with pytest.raises(ShapeError, match="zoomout_guard must be >= 0 or None"):
        tf.MatchConfig(zoomout_guard=-0.01)
    parse = build_parser().parse_args
    assert match_config(parse(["match", "x", "y", "--zoomout-guard", "off"])).zoomout_guard is None
    assert match_config(parse(["match", "x", "y", "--zoomout-guard", "0.05"])).zoomout_guard == 0.05
    assert match_config(parse(["match", "x", "y"])).zoomout_guard == tf.MatchConfig().zoomout_guard


def test_a_guarded_map_is_lifted_to_every_vertex_of_a_simplified_mesh(monkeypatch):
    """Above ``max_verts`` the guard compares the proxies' maps; the kept map from before ZoomOut
    (forced here: the scorer reports it undistorted) is lifted and polished like ZoomOut's."""
    import torch_fmaps.pipeline as pipeline

    class InitialWins(DistortionScorer):
        calls = 0

        def distortion(self, images):
            InitialWins.calls += 1
            return 0.0 if InitialWins.calls % 2 else 1.0  # the map before ZoomOut is scored first

    monkeypatch.setattr(pipeline, "DistortionScorer", InitialWins)
    mesh_x = bumpy_sphere(4)  # 2562 vertices, simplified to 1500
    mesh_y = tf.TriangleMesh(mesh_x.verts @ rotation(1).T, mesh_x.faces)
    config = tf.MatchConfig(k=K, k_final=30, n_descriptors=K, max_verts=1500, min_verts=0)
    result = tf.match(mesh_x, mesh_y, config=config, descriptor="wks",
                      gt=(torch.arange(mesh_x.n_verts), torch.arange(mesh_y.n_verts)))
    assert not result.zoomout_kept and result.distortion == {"initial": 0.0, "zoomout": 1.0}
    assert result.C_xy.shape == (K, K) and result.p2p_yx.shape == (mesh_y.n_verts,)
    assert result.errors.strict_x100 < 5  # the same surface: the initial map is a good one
