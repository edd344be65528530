"""The thread budget: stages run side by side share it, and running them so changes no result."""

from __future__ import annotations

import threading
import time
from dataclasses import replace

import pytest
import torch

from torch_fmaps.pipeline import MatchConfig, match, wks_descriptor
from torch_fmaps.threads import available_cores, both, each, split_threads, thread_budget

from conftest import bumpy_sphere

SMALL = MatchConfig(k=20, k_final=40, n_descriptors=30, zoomout_samples=200)


@pytest.fixture
def two_threads():
    """torch at 2 intra-op threads for the test (the suite runs at 1), restored after."""
    before = torch.get_num_threads()
    torch.set_num_threads(2)
    yield
    torch.set_num_threads(before)


def test_split_threads_shares_the_budget_and_restores_it(two_threads):
    if available_cores() < 2:
        pytest.skip("needs a process that may run on 2 cores")
    assert thread_budget() == 2
    with split_threads(2) as share:
        assert share == 1 and torch.get_num_threads() == 1
    assert torch.get_num_threads() == 2
    with split_threads(1) as share:  # a stage alone keeps the whole budget
        assert share == 2 and torch.get_num_threads() == 2
    with pytest.raises(RuntimeError), split_threads(2):
        raise RuntimeError("a stage failed")
    assert torch.get_num_threads() == 2  # restored on the way out of an error too


def test_each_keeps_the_order_runs_side_by_side_and_raises_the_first_error(two_threads):
    """``each`` returns the results in the items' order, from one thread per item (each at its
    share of the budget) when the process may use several, and raises an earlier item's error
    first; ``both`` is its two-item case."""
    if available_cores() < 2:
        pytest.skip("needs a process that may run on 2 cores")
    seen = []

    def record(i: int) -> int:
        seen.append((threading.get_ident(), torch.get_num_threads()))
        time.sleep(0.05)  # still busy when the next item is submitted: a worker of its own
        return i * i

    assert each(record, [1, 2, 3]) == [1, 4, 9]
    assert len({ident for ident, _ in seen}) > 1 and all(n == 1 for _, n in seen)
    assert torch.get_num_threads() == 2
    seen.clear()
    assert each(record, [1, 2, 3], threads=False) == [1, 4, 9]
    assert {ident for ident, _ in seen} == {threading.get_ident()} and all(n == 2 for _, n in seen)
    assert both(record, 2, 3) == (4, 9)

    def fail(i: int) -> int:
        raise ValueError(f"item {i}")

    with pytest.raises(ValueError, match="item 0"):
        each(fail, [0, 1])


def test_split_threads_never_goes_below_one_thread():
    before = torch.get_num_threads()
    with split_threads(8) as share:
        assert share == 1 and torch.get_num_threads() == 1
    assert torch.get_num_threads() == before


def test_side_by_side_stages_give_the_same_maps(two_threads):
    """Bases and safeguard candidates in threads (each with its share) or one after the other:
    the same maps, the same pick, and the budget back to 2 afterwards."""
    if available_cores() < 2:
        pytest.skip("needs a process that may run on 2 cores")
    mesh_x, mesh_y = bumpy_sphere(3, seed=1), bumpy_sphere(3, seed=2)
    candidates = {"wks": wks_descriptor(30), "wks16": wks_descriptor(16)}
    results = [match(mesh_x, mesh_y, config=replace(SMALL, concurrent_stages=c), descriptor=candidates)
               for c in (True, False)]
    assert torch.get_num_threads() == 2
    side_by_side, serial = results
    assert side_by_side.picked == serial.picked
    assert torch.equal(side_by_side.p2p_yx, serial.p2p_yx)
    assert torch.equal(side_by_side.p2p_yx_init, serial.p2p_yx_init)
    # 642-vertex meshes are solved on subdivided proxies (min_verts): the fits on the original
    # vertices sum in another order with another thread count, 1.8e-12 apart
    assert torch.allclose(side_by_side.C_xy, serial.C_xy, rtol=0, atol=1e-10)


def test_a_models_deferred_zoomout_gives_the_same_maps(two_threads):
    """Beside WKS, a model's ZoomOut runs after the side-by-side stage with every thread; its map,
    the pick and the scores are those of the candidates run one after the other."""
    if available_cores() < 2:
        pytest.skip("needs a process that may run on 2 cores")
    from torch_fmaps.nn.model import DescriptorModel, ModelConfig
    from torch_fmaps.pipeline import _deferred_refines

    torch.manual_seed(0)
    model = DescriptorModel(ModelConfig(n_wks=8, k_diffusion=20, out_channels=6, width=8, n_blocks=1))
    candidates = {"learned": model, "wks": wks_descriptor(30)}
    assert _deferred_refines(candidates, side_by_side=True) == {"learned"}
    assert _deferred_refines(candidates, side_by_side=False) == set()
    assert _deferred_refines({"a": model, "b": model}, side_by_side=True) == set()
    mesh_x, mesh_y = bumpy_sphere(3, seed=1), bumpy_sphere(3, seed=2)
    side_by_side, serial = (match(mesh_x, mesh_y, config=replace(SMALL, concurrent_stages=c), descriptor=candidates)
                            for c in (True, False))
    assert side_by_side.picked == serial.picked
    for name, scores in serial.candidates.items():
        assert side_by_side.candidates[name].score == pytest.approx(scores.score, rel=1e-9)
    assert torch.equal(side_by_side.p2p_yx, serial.p2p_yx)
    assert torch.equal(side_by_side.p2p_yx_init, serial.p2p_yx_init)
