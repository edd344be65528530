"""Damage augmentation of synthetic pairs: ground truth carried through the damage and repairs."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from torch_fmaps.synthetic import PairConfig, make_pair
from torch_fmaps.synthetic.augment import DamageAugment, damage_pair, damage_shape


@pytest.fixture(scope="module")
def pair():
    return make_pair(1, PairConfig(n_verts=2000, kinds=("quadruped",)))


def _input_index(prepared_verts: torch.Tensor, input_verts: torch.Tensor) -> np.ndarray:
    """For each prepared vertex, the input vertex at exactly its position (-1: added by a fill)."""
    lookup = {tuple(v): i for i, v in enumerate(input_verts.numpy().tolist())}
    return np.array([lookup.get(tuple(v), -1) for v in prepared_verts.numpy().tolist()])


@pytest.mark.parametrize("kind", ["hole", "scan_holes"])
def test_holes_are_filled_and_kept_vertices_keep_their_partner(pair, kind):
    damaged, kinds = damage_pair(pair, DamageAugment(p=1.0, kinds=(kind,)), seed=3)
    assert kinds == (kind, kind)
    for mesh in (damaged.x, damaged.y):  # filled: a closed surface again, as match prepares it
        edges = torch.cat([mesh.faces[:, [0, 1]], mesh.faces[:, [1, 2]], mesh.faces[:, [2, 0]]]).sort(1).values
        assert torch.unique(edges, dim=0, return_counts=True)[1].eq(2).all()
    in_x = _input_index(damaged.x.verts, pair.x.verts)
    in_y = _input_index(damaged.y.verts, pair.y.verts)
    assert (in_y == -1).any() and (in_y >= 0).mean() > 0.9  # lids were added, most vertices kept
    kept_y = np.flatnonzero(in_y >= 0)
    partner = pair.p2p_yx.numpy()[in_y[kept_y]]
    partner_kept = np.isin(partner, in_x[in_x >= 0])
    assert partner_kept.mean() > 0.9
    got = in_x[damaged.p2p_yx.numpy()[kept_y]]
    assert np.array_equal(got[partner_kept], partner[partner_kept])
    assert damaged.p2p_yx.shape == (damaged.y.n_verts,) and int(damaged.p2p_yx.max()) < damaged.x.n_verts
    points = damaged.points_yx()  # the one-hot ground-truth points are the matched vertices
    assert torch.allclose(points, damaged.x.verts[damaged.p2p_yx])


def test_noise_moves_vertices_and_keeps_the_connectivity(pair):
    damaged, kinds = damage_pair(pair, DamageAugment(p=1.0, kinds=("noise",)), seed=4)
    assert kinds == ("noise", "noise")
    assert torch.equal(damaged.y.faces, pair.y.faces) and torch.equal(damaged.p2p_yx, pair.p2p_yx)
    f = pair.y.faces
    edge = (pair.y.verts[f] - pair.y.verts[f[:, [1, 2, 0]]]).norm(dim=2).mean()
    moved = (damaged.y.verts - pair.y.verts).norm(dim=1).mean() / edge  # E|N(0, s² I₃)| = 1.6 s
    assert 0.05 < float(moved) < 0.5


def test_draw_is_fixed_by_the_seed_and_p_zero_is_clean(pair):
    aug = DamageAugment(p=0.5)
    draws = [damage_pair(pair, aug, seed=s)[1] for s in range(40)]
    assert draws == [damage_pair(pair, aug, seed=s)[1] for s in range(40)]
    sides = np.array([[bool(k) for k in d] for d in draws])
    assert 0.25 < sides.mean() < 0.75 and len({k for d in draws for k in d if k}) == 4
    a, b = damage_pair(pair, DamageAugment(p=1.0), seed=5)[0], damage_pair(pair, DamageAugment(p=1.0), seed=5)[0]
    assert torch.equal(a.y.verts, b.y.verts) and torch.equal(a.p2p_yx, b.p2p_yx)
    clean, kinds = damage_pair(pair, DamageAugment(p=0.0), seed=5)
    assert clean is pair and kinds == ("", "")


def test_bad_settings_are_refused(pair):
    with pytest.raises(ValueError, match="kinds among"):
        DamageAugment(kinds=("holes",))
    with pytest.raises(ValueError, match="0 <= p <= 1"):
        DamageAugment(p=1.5)
    with pytest.raises(ValueError, match="damage kind must be one of"):
        damage_shape(pair.x, "fins", np.random.default_rng(0))
