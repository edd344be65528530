"""torch_fmaps: differentiable functional maps with descriptor commutativity, in PyTorch.

The public names are imported on first use (PEP 562), so that ``import torch_fmaps`` and the
command line's ``--help`` do not pay for torch's import (seconds) before they need it;
``tf.match``, ``from torch_fmaps import match`` and ``dir(torch_fmaps)`` behave as usual.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

__version__ = "0.1.0"

#: Public name -> submodule that defines it.
_EXPORTS = {
    "TriangleMesh": ".mesh",
    "SpectralBasis": ".spectral", "cotangent_laplacian": ".spectral", "eigenbasis": ".spectral",
    "hks": ".descriptors", "wks": ".descriptors", "l2_normalise": ".descriptors",
    "multiplicative_operators": ".fmap.operators", "orientation_operators": ".fmap.operators",
    "CommutativeFMapLayer": ".fmap", "BasisBatch": ".fmap", "pad_features": ".fmap",
    "ConvergenceWarning": ".fmap", "commutative_fmap": ".fmap", "FMapSolution": ".fmap",
    "EnergyConfig": ".fmap.config", "SolverConfig": ".fmap.config", "MATCHING_ENERGY": ".fmap.config",
    "fmap_to_p2p": ".pointwise", "p2p_to_fmap": ".pointwise", "icp_refine": ".pointwise",
    "zoomout": ".pointwise",
    "match": ".pipeline", "MatchResult": ".pipeline", "Candidates": ".pipeline", "MatchConfig": ".config",
    "DescriptorModel": ".nn.model", "load_default_model": ".nn.model", "load_reserve_model": ".nn.model",
    "prepare_mesh": ".prepare", "PreparedMesh": ".prepare", "MeshRepairWarning": ".errors",
    "TorchFmapsError": ".errors", "MeshError": ".errors", "BasisError": ".errors",
    "ShapeError": ".errors", "CheckpointError": ".errors",
}

__all__ = list(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name not in _EXPORTS:
        raise AttributeError(f"module 'torch_fmaps' has no attribute {name!r}")
    value = getattr(importlib.import_module(_EXPORTS[name], __name__), name)
    globals()[name] = value  # later lookups skip this function
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))


if TYPE_CHECKING:  # static type checkers and IDEs see the real names
    from .config import MatchConfig
    from .descriptors import hks, l2_normalise, wks
    from .errors import BasisError, CheckpointError, MeshError, MeshRepairWarning, ShapeError, TorchFmapsError
    from .fmap import BasisBatch, CommutativeFMapLayer, ConvergenceWarning, FMapSolution, commutative_fmap, pad_features
    from .fmap.config import MATCHING_ENERGY, EnergyConfig, SolverConfig
    from .mesh import TriangleMesh
    from .nn.model import DescriptorModel, load_default_model, load_reserve_model
    from .fmap.operators import multiplicative_operators, orientation_operators
    from .pipeline import Candidates, MatchResult, match
    from .pointwise import fmap_to_p2p, icp_refine, p2p_to_fmap, zoomout
    from .prepare import PreparedMesh, prepare_mesh
    from .spectral import SpectralBasis, cotangent_laplacian, eigenbasis
