"""The held-out synthetic benchmark's pair names: results stores are keyed by them, so a name must
say how its pair was made and stay what it was for the pairs measured before."""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from learned import PEOPLE_NOISE, SYNTHETIC_HUMAN_SEED, synthetic_human_jobs  # noqa: E402


def _names(**meshing) -> list[str]:
    return [name for name, _ in synthetic_human_jobs(2, None, **meshing)]


def test_names_of_earlier_sets_are_unchanged():
    seed = SYNTHETIC_HUMAN_SEED
    assert _names() == [f"human{seed}", f"human{seed + 1}"]
    assert _names(human_noise=PEOPLE_NOISE)[0] == f"human{seed}-people0.3"
    assert [name for name, _ in synthetic_human_jobs(1, None, True)] == [f"human{seed}-damaged"]


def test_names_record_each_meshing_change():
    seed = SYNTHETIC_HUMAN_SEED
    assert _names(relax_iterations=0)[0] == f"human{seed}-relax0"
    assert _names(human_shared_mesh=True, human_n_verts=(6500, 7300))[0] == f"human{seed}-shared-verts6500-7300"
    assert _names(human_noise=PEOPLE_NOISE, human_shared_mesh=True)[0] == f"human{seed}-people0.3-shared"
    assert _names(relax_iterations=3, human_n_verts=(4500, 5500)) == _names()  # the defaults add nothing
