"""torch_fmaps: differentiable functional maps with descriptor commutativity, in PyTorch."""

from .descriptors import hks, l2_normalise, wks
from .errors import BasisError, CheckpointError, MeshError, ShapeError, TorchFmapsError
from .fmap import BasisBatch, CommutativeFMapLayer, ConvergenceWarning, pad_features
from .mesh import TriangleMesh
from .nn.model import DescriptorModel, load_default_model
from .operators import multiplicative_operators, orientation_operators
from .pipeline import MatchConfig, MatchResult, match
from .prepare import MeshRepairWarning, PreparedMesh, prepare_mesh
from .pointwise import fmap_to_p2p, icp_refine, p2p_to_fmap, zoomout
from .spectral import SpectralBasis, cotangent_laplacian, eigenbasis

__version__ = "0.1.0"

__all__ = [
    "TriangleMesh", "SpectralBasis", "cotangent_laplacian", "eigenbasis",
    "hks", "wks", "l2_normalise",
    "multiplicative_operators", "orientation_operators", "CommutativeFMapLayer",
    "BasisBatch", "pad_features", "ConvergenceWarning",
    "fmap_to_p2p", "p2p_to_fmap", "icp_refine", "zoomout",
    "match", "MatchConfig", "MatchResult", "DescriptorModel", "load_default_model",
    "prepare_mesh", "PreparedMesh", "MeshRepairWarning",
    "TorchFmapsError", "MeshError", "BasisError", "ShapeError", "CheckpointError",
]
