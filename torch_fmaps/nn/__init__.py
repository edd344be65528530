"""Learnable descriptor networks (DiffusionNet-style); their operators live in :mod:`torch_fmaps.spectral`."""

from ..spectral import DiffusionOperators, gradient_matrices, prepare_operators, tangent_frames
from .diffusion_net import DiffusionBlock, DiffusionNet, GradientFeatures, LearnedDiffusion

__all__ = ["DiffusionNet", "DiffusionBlock", "LearnedDiffusion", "GradientFeatures",
           "DiffusionOperators", "prepare_operators", "tangent_frames", "gradient_matrices"]
