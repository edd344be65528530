"""HKS / WKS: closed forms, invariances, normalisation, landmark maps."""

from __future__ import annotations

import math

import pytest
import torch

from torch_fmaps import BasisError, SpectralBasis, TriangleMesh, hks, l2_normalise, wks
from torch_fmaps.descriptors import hks_times, wks_energies

from conftest import random_rotation


@pytest.fixture(scope="module")
def basis(bumpy):
    return SpectralBasis.from_mesh(bumpy, k=60)


def reference_wks(basis: SpectralBasis, n_energies: int) -> torch.Tensor:
    """Straight transcription of the formula, one energy and one eigenpair at a time."""
    evals, evecs = basis.evals[1:], basis.evecs[:, 1:]
    energies, sigma = wks_energies(evals, n_energies)
    cols = []
    for e in energies:
        c = torch.stack([torch.exp(-(e - torch.log(lam)) ** 2 / (2 * sigma**2)) for lam in evals])
        cols.append((evecs**2 * c).sum(1) / c.sum())
    return torch.stack(cols, 1)


def test_wks_matches_formula(basis):
    assert torch.allclose(wks(basis, 12, normalise=False), reference_wks(basis, 12), rtol=1e-10)


def test_wks_energy_range_follows_aubry(basis):
    evals = basis.evals[1:]
    energies, sigma = wks_energies(evals, 100)
    span = math.log(evals.max()) - math.log(evals.min())
    assert sigma == pytest.approx(7 * span / 100)
    assert float(energies[0]) == pytest.approx(math.log(evals.min()) + 2 * sigma)
    assert float(energies[-1]) == pytest.approx(math.log(evals.max()) - 2 * sigma)
    few, sigma_few = wks_energies(evals, 4)  # capped so the interval is not empty
    assert sigma_few == pytest.approx(span / 8) and bool((few[1:] > few[:-1]).all())


def test_hks_matches_formula(basis):
    evals, evecs = basis.evals[1:], basis.evecs[:, 1:]
    t = hks_times(evals, 5)
    assert float(t[0]) == pytest.approx(4 * math.log(10) / float(evals.max()))
    heat = torch.exp(-t[None, :] * evals[:, None])  # (k, T)
    expected = (evecs**2) @ heat / heat.sum(0)
    assert torch.allclose(hks(basis, 5, normalise=False), expected, rtol=1e-10)


def test_unit_l2_area_norm(basis):
    for desc in (wks(basis, 20), hks(basis, 8), wks(basis, 5, landmarks=[0, 10])):
        norms = (basis.mass[:, None] * desc**2).sum(0)
        assert torch.allclose(norms, torch.ones_like(norms), rtol=1e-10)


def test_l2_normalise_batched_and_zero_columns():
    mass = torch.rand(2, 7, dtype=torch.float64) + 0.1
    desc = torch.randn(2, 7, 3, dtype=torch.float64)
    desc[1, :, 2] = 0
    out = l2_normalise(desc, mass)
    assert torch.allclose((mass[0, :, None] * out[0] ** 2).sum(0), torch.ones(3, dtype=torch.float64))
    assert torch.equal(out[1, :, 2], torch.zeros(7, dtype=torch.float64))


def test_descriptors_invariant_to_rigid_motion_and_permutation(bumpy, basis):
    R = random_rotation(7)
    perm = torch.randperm(bumpy.n_verts, generator=torch.Generator().manual_seed(2))
    moved = TriangleMesh(bumpy.verts @ R.T + 3.0, bumpy.faces).permuted(perm)
    other = SpectralBasis.from_mesh(moved, k=60)
    assert torch.allclose(wks(other, 50), wks(basis, 50)[perm], rtol=1e-6, atol=1e-9)
    assert torch.allclose(hks(other, 16), hks(basis, 16)[perm], rtol=1e-6, atol=1e-9)


def test_descriptors_scale_invariant_after_normalisation(bumpy, basis):
    big = SpectralBasis.from_mesh(bumpy.scaled(4.0), k=60)
    # WKS sees log-eigenvalues: a scale shifts the energies, the signature (after L2) is the same
    assert torch.allclose(wks(big, 30) * 4.0, wks(basis, 30), rtol=1e-6)


def test_landmark_wave_kernel_map(basis):
    landmarks = torch.tensor([3, 100, 200])
    maps = wks(basis, 6, landmarks=landmarks, normalise=False)
    assert maps.shape == (basis.n, 3 * 6)
    evals, evecs = basis.evals[1:], basis.evecs[:, 1:]
    energies, sigma = wks_energies(evals, 6)
    c = torch.exp(-(energies[:, None] - torch.log(evals)[None]) ** 2 / (2 * sigma**2))
    c = c / c.sum(1, keepdim=True)
    expected = (evecs * evecs[100]) @ c[4]  # landmark 1, energy 4 -> column 1 * 6 + 4
    assert torch.allclose(maps[:, 10], expected, rtol=1e-10)
    # the kernel is symmetric: k(x, l) = k(l, x); at x = l it equals the plain WKS value
    plain = wks(basis, 6, normalise=False)
    assert torch.allclose(maps[100, 6:12], plain[100], rtol=1e-10)
    with pytest.raises(BasisError, match="landmarks must be vertex indices"):
        wks(basis, 6, landmarks=[basis.n])


def test_float32_basis_gives_float32_descriptors(basis):
    out = wks(basis.to(dtype=torch.float32), 10)
    assert out.dtype == torch.float32 and torch.isfinite(out).all()
