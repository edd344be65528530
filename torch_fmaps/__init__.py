"""torch_fmaps: differentiable functional maps with descriptor commutativity, in PyTorch."""

from .descriptors import hks, l2_normalise, wks
from .errors import BasisError, CheckpointError, MeshError, TorchFmapsError
from .mesh import TriangleMesh
from .spectral import SpectralBasis, cotangent_laplacian, eigenbasis

__version__ = "0.1.0"

__all__ = [
    "TriangleMesh", "SpectralBasis", "cotangent_laplacian", "eigenbasis",
    "hks", "wks", "l2_normalise",
    "TorchFmapsError", "MeshError", "BasisError", "CheckpointError",
]
