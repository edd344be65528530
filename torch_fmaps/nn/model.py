"""A learned descriptor model: WKS (or xyz) in, DiffusionNet, descriptors out; saved with its settings.

:class:`DescriptorModel` is what training produces and what ``torch-fmaps match`` loads. A
checkpoint is a dict ``{"format", "version", "config", "state_dict", "meta"}``; loading checks all
of them and raises :class:`~torch_fmaps.errors.CheckpointError` naming the problem.
"""

from __future__ import annotations

import io
import os
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from .._io import atomic_write
from ..descriptors import wks
from ..errors import CheckpointError, MeshError
from ..geometry import random_rotation as draw_rotation
from ..mesh import TriangleMesh
from ..spectral import DiffusionOperators, SpectralBasis, prepare_operators
from .diffusion_net import DiffusionNet

CHECKPOINT_FORMAT = "torch_fmaps.descriptor_model"
CHECKPOINT_VERSION = 1


@dataclass(frozen=True)
class ModelConfig:
    """Architecture of a :class:`DescriptorModel`.

    Attributes:
        inputs: ``"wks"`` (intrinsic: the model is invariant to rigid motion, the default) or
            ``"xyz"`` (vertex positions, centred on the area centroid and divided by
            sqrt(area): invariant to translation and scale, not to rotation).
        n_wks: WKS energies fed to the network (computed on the first ``k_diffusion`` pairs).
        k_diffusion: eigenpairs used for WKS and the learned diffusion.
        out_channels: descriptor channels ``P`` given to the functional-map layer.
        width, n_blocks, dropout: :class:`DiffusionNet` settings.
        augment_rotation: for ``inputs="xyz"``, the random rotation applied to each shape in
            training mode: ``"so3"`` (uniform over all rotations), ``"x"``/``"y"``/``"z"`` (a
            uniform angle about that axis, for data with a known up axis) or ``"none"``. Never
            applied in eval mode.
    """

    inputs: str = "wks"
    n_wks: int = 64
    k_diffusion: int = 96
    out_channels: int = 64
    width: int = 96
    n_blocks: int = 4
    dropout: float = 0.0
    augment_rotation: str = "so3"

    def __post_init__(self) -> None:
        if self.inputs not in INPUTS:
            raise ValueError(f"ModelConfig.inputs={self.inputs!r}: use one of {INPUTS}.")
        if self.augment_rotation not in AUGMENTATIONS:
            raise ValueError(f"ModelConfig.augment_rotation={self.augment_rotation!r}: use one of {AUGMENTATIONS}.")

    @property
    def in_channels(self) -> int:
        return self.n_wks if self.inputs == "wks" else 3


INPUTS = ("wks", "xyz")
AUGMENTATIONS = ("so3", "x", "y", "z", "none")


def random_rotation(kind: str, dtype: torch.dtype = torch.float64) -> torch.Tensor:
    """``(3, 3)`` random proper rotation (:func:`torch_fmaps.geometry.random_rotation`), drawn from
    torch's global generator so that seeded and resumed training runs see the same rotations.

    Args:
        kind: ``"so3"`` (uniform over all rotations) or ``"x"``, ``"y"``, ``"z"`` (uniform angle
            about that axis).
    """
    rng = np.random.default_rng(int(torch.randint(0, 2**62, ())))
    rot = draw_rotation(rng, None if kind == "so3" else "xyz".index(kind))
    return torch.from_numpy(rot).to(dtype)


class DescriptorModel(nn.Module):
    """``(mesh, ops) -> (n, P)`` learned descriptors; intrinsic (rigid-motion invariant) with WKS input."""

    def __init__(self, config: ModelConfig = ModelConfig()):
        super().__init__()
        self.config = config
        self.net = DiffusionNet(config.in_channels, config.out_channels, width=config.width,
                                n_blocks=config.n_blocks, dropout=config.dropout)

    def operators(self, mesh: TriangleMesh, basis: SpectralBasis | None = None,
                  cache_dir: str | os.PathLike | None = None) -> DiffusionOperators:
        """The network's operators for ``mesh`` (reusing ``basis`` when it is large enough)."""
        k = self.config.k_diffusion
        if mesh.n_verts <= k:
            raise MeshError(f"{mesh.name}: {mesh.n_verts} vertices, too few for the learned descriptor, whose "
                            f"network runs on k = {k} eigenpairs of each shape (k_diffusion of the model, not "
                            f"the matching k); use descriptor='wks', or a mesh with more than {k} vertices.")
        if basis is not None and basis.k >= k:
            return prepare_operators(mesh, basis=basis.truncate(k), cache_dir=cache_dir)
        return prepare_operators(mesh, k, cache_dir=cache_dir)

    def forward(self, ops: DiffusionOperators) -> torch.Tensor:
        """``(n, P)`` descriptors of the shape whose operators are ``ops``."""
        dtype = next(self.parameters()).dtype
        ops = ops.to(dtype=dtype)
        return self.net(self.input_features(ops), ops)

    def input_features(self, ops: DiffusionOperators) -> torch.Tensor:
        """``(n, C)`` the network's input: scale-free WKS, or normalised (augmented) positions."""
        mass = ops.basis.mass
        if self.config.inputs == "wks":
            # unit-L²(area) WKS columns scale as 1/sqrt(area): rescale so the input is scale-free
            return wks(ops.basis, self.config.n_wks) * mass.sum().sqrt()
        if ops.verts is None:
            raise ValueError("an inputs='xyz' model needs the vertex positions in its operators; "
                             "build them with DescriptorModel.operators or prepare_operators.")
        centre = (mass[:, None] * ops.verts).sum(0) / mass.sum()
        xyz = (ops.verts - centre) / mass.sum().sqrt()
        if self.training and self.config.augment_rotation != "none":
            xyz = xyz @ random_rotation(self.config.augment_rotation, xyz.dtype).T
        return xyz

    # ------------------------------------------------------------ checkpoints
    def checkpoint(self, meta: dict[str, Any] | None = None) -> dict[str, Any]:
        return {"format": CHECKPOINT_FORMAT, "version": CHECKPOINT_VERSION,
                "config": asdict(self.config), "state_dict": self.state_dict(), "meta": dict(meta or {})}

    def save(self, path: str | os.PathLike, meta: dict[str, Any] | None = None) -> Path:
        """Write the model atomically (a crash leaves the previous file intact)."""
        payload = self.checkpoint(meta)

        def write(fh):
            buf = io.BytesIO()
            torch.save(payload, buf)
            fh.write(buf.getvalue())

        return atomic_write(path, write)

    @classmethod
    def from_checkpoint(cls, payload: Any, source: str = "checkpoint") -> "DescriptorModel":
        """Build a model from a checkpoint dict, validating format, version and weights."""
        if not isinstance(payload, dict) or payload.get("format") != CHECKPOINT_FORMAT:
            raise CheckpointError(f"{source}: not a torch_fmaps descriptor model (format "
                                  f"{payload.get('format') if isinstance(payload, dict) else type(payload).__name__!r}); "
                                  "save models with DescriptorModel.save.")
        if payload.get("version") != CHECKPOINT_VERSION:
            raise CheckpointError(f"{source}: checkpoint version {payload.get('version')} but this "
                                  f"torch_fmaps reads version {CHECKPOINT_VERSION}; retrain or use the "
                                  "torch_fmaps release that wrote it.")
        try:
            model = cls(ModelConfig(**payload["config"]))
            model.load_state_dict(payload["state_dict"])
        except (TypeError, KeyError, ValueError, RuntimeError) as exc:
            raise CheckpointError(f"{source}: the checkpoint's configuration or weights do not fit "
                                  f"({type(exc).__name__}: {str(exc)[:200]}); the file is corrupt or "
                                  "from another model.") from None
        model.meta = payload.get("meta", {})
        return model

    @classmethod
    def load(cls, path: str | os.PathLike) -> "DescriptorModel":
        """Read a model written by :meth:`save`.

        Raises:
            CheckpointError: missing, truncated or corrupt file, wrong format or version.
        """
        path = Path(path)
        if not path.is_file():
            raise CheckpointError(f"{path}: no such checkpoint file; check the path.")
        try:
            payload = torch.load(path, map_location="cpu", weights_only=True)
        except Exception:
            # torch's own message advises weights_only=False, which would run any code in the file
            raise CheckpointError(f"{path}: unreadable checkpoint: not a readable torch_fmaps model file "
                                  "(truncated or corrupt); re-download it, retrain it (python -m "
                                  "train.unsupervised), or point --model at a file written by train/ "
                                  "(DescriptorModel.save).") from None
        return cls.from_checkpoint(payload, str(path))


#: Where the shipped model lives inside the package.
SHIPPED_MODEL = Path(__file__).resolve().parents[1] / "models" / "default.pt"


def load_default_model() -> DescriptorModel:
    """The model shipped with the package (trained on procedural shapes only)."""
    if not SHIPPED_MODEL.is_file():
        raise CheckpointError(f"{SHIPPED_MODEL}: the shipped model is missing from this install; "
                              "use descriptor='wks' or train one with python -m train.unsupervised.")
    model = DescriptorModel.load(SHIPPED_MODEL)
    model.eval()
    return model
