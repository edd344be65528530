"""The one on-disk cache: keys that tell inputs apart, entries trusted only when key and check pass."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import torch

from torch_fmaps.cache import cache_root, content_key, read_entry, require, write_entry

from conftest import bumpy_sphere


def _finite(z):
    require(bool(np.all(np.isfinite(z["a"]))), "non-finite values")


def test_content_key_tells_inputs_apart():
    a = np.arange(6, dtype=np.float64)
    key = content_key("kind", 1, "k=3", a)
    assert key == content_key("kind", 1, "k=3", a.copy()) and len(key) == 32
    others = [content_key("other", 1, "k=3", a), content_key("kind", 2, "k=3", a), content_key("kind", 1, "k=4", a),
              content_key("kind", 1, "k=3", a.reshape(2, 3)), content_key("kind", 1, "k=3", a.astype(np.float32)),
              content_key("kind", 1, "k=3", a, None), content_key("kind", 1, "k=3", a + 1e-12)]
    assert len({key, *others}) == len(others) + 1


def test_cache_root_falls_back_to_the_environment(tmp_path, monkeypatch):
    monkeypatch.delenv("TORCH_FMAPS_CACHE", raising=False)
    assert cache_root(None) is None and cache_root(tmp_path) == tmp_path
    monkeypatch.setenv("TORCH_FMAPS_CACHE", str(tmp_path / "env"))
    assert cache_root(None) == tmp_path / "env"


def test_entries_round_trip_and_bad_ones_are_refused(tmp_path):
    path = tmp_path / "e.npz"
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert read_entry(path, "k1", _finite, "test") is None  # absent: no warning
        write_entry(path, "k1", {"a": np.arange(3.0)})
        np.testing.assert_array_equal(read_entry(path, "k1", _finite, "test")["a"], np.arange(3.0))
    with pytest.warns(UserWarning, match="test cache entry .* key does not match"):
        assert read_entry(path, "k2", _finite, "test") is None
    write_entry(path, "k1", {"a": np.array([1.0, np.nan])})
    with pytest.warns(UserWarning, match=r"non-finite values\); recomputing"):
        assert read_entry(path, "k1", _finite, "test") is None
    path.write_bytes(path.read_bytes()[:40])  # truncated
    with pytest.warns(UserWarning, match="corrupt"):
        assert read_entry(path, "k1", _finite, "test") is None


def test_gradient_entry_with_nan_is_recomputed(tmp_path):
    """The gradient cache used to check nothing but that the file opened."""
    from torch_fmaps.spectral import prepare_operators

    mesh = bumpy_sphere(2)
    ops = prepare_operators(mesh, 20, cache_dir=tmp_path)
    (entry,) = tmp_path.glob("gradients-*.npz")
    with np.load(entry) as z:
        arrays = {name: z[name] for name in z.files}
    key = str(arrays.pop("key"))
    arrays["vx"][0] = np.nan
    write_entry(entry, key, arrays)
    with pytest.warns(UserWarning, match=r"gradient cache entry .* \(non-finite values\)"):
        again = prepare_operators(mesh, 20, cache_dir=tmp_path)
    assert torch.equal(again.grad_x.to_dense(), ops.grad_x.to_dense())
