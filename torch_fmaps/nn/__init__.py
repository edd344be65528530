"""Learnable descriptor networks (DiffusionNet-style) and their geometric operators."""

from .diffusion_net import DiffusionBlock, DiffusionNet, GradientFeatures, LearnedDiffusion
from .geometry import DiffusionOperators, gradient_matrices, prepare_operators, tangent_frames

__all__ = ["DiffusionNet", "DiffusionBlock", "LearnedDiffusion", "GradientFeatures",
           "DiffusionOperators", "prepare_operators", "tangent_frames", "gradient_matrices"]
