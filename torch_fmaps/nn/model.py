"""A learned descriptor model: WKS (or xyz) in, DiffusionNet, descriptors out; saved with its settings.

:class:`DescriptorModel` is what training produces and what ``torch-fmaps match`` loads. A
checkpoint is a dict ``{"format", "version", "config", "state_dict", "trained_with", "meta"}``;
loading checks all of them and raises :class:`~torch_fmaps.errors.CheckpointError` naming the
problem. Version 2 added ``trained_with`` (:class:`TrainedWith`: the layer's energy, basis size and
solver, and the objective, as typed fields); version 1 files are read, with ``trained_with``
recovered from their untyped training configuration in ``meta``.
"""

from __future__ import annotations

import io
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
from torch import nn

from .._io import atomic_write
from ..descriptors import wks
from ..errors import CheckpointError, MeshError, ShapeError
from ..fmap.config import MATCHING_ENERGY, EnergyConfig, SolverConfig
from ..geometry import random_rotation as draw_rotation
from ..mesh import TriangleMesh
from ..spectral import DiffusionOperators, SpectralBasis, prepare_operators
from .diffusion_net import DiffusionNet

if TYPE_CHECKING:
    from ..fmap.layer import CommutativeFMapLayer

CHECKPOINT_FORMAT = "torch_fmaps.descriptor_model"
CHECKPOINT_VERSION = 2
#: Versions :meth:`DescriptorModel.from_checkpoint` reads.
READABLE_VERSIONS = (1, 2)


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


@dataclass(frozen=True)
class TrainedWith:
    """What a model was trained with, as test-time adaptation needs it (stored in its checkpoint).

    Attributes:
        energy: the functional-map layer's energy in the training graph.
        k: the layer's basis size in training.
        solver: the layer's solver settings.
        objective: the loss weights (:class:`~torch_fmaps.losses.UnsupervisedObjective`'s and,
            for supervised training, the ground-truth terms' keyword arguments).
    """

    energy: EnergyConfig = MATCHING_ENERGY
    k: int = 30
    solver: SolverConfig = SolverConfig()
    objective: dict[str, float] = field(default_factory=dict)

    def layer(self) -> "CommutativeFMapLayer":
        """The bidirectional layer of training: this energy and solver (``k`` is :attr:`k`)."""
        from ..fmap.layer import CommutativeFMapLayer

        return CommutativeFMapLayer(self.energy, self.solver, bidirectional=True)

    def as_dict(self) -> dict[str, Any]:
        return {"energy": self.energy.as_dict(), "k": self.k, "solver": asdict(self.solver),
                "objective": dict(self.objective)}

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> "TrainedWith":
        """The inverse of :meth:`as_dict` (raises ``ShapeError``/``TypeError``/``KeyError`` on bad fields)."""
        objective = {str(k): float(v) for k, v in dict(values["objective"]).items()}
        return cls(EnergyConfig.from_dict(dict(values["energy"])), int(values["k"]),
                   SolverConfig(**dict(values["solver"])), objective)

    @classmethod
    def from_training_config(cls, config: dict[str, Any]) -> "TrainedWith":
        """From a train/ configuration's ``layer`` and ``loss`` sections (missing keys: defaults).

        The ``layer`` section holds ``k``, ``solver`` and :class:`EnergyConfig` fields.
        """
        layer = dict(config.get("layer") or {})
        k, solver = int(layer.pop("k", 30)), SolverConfig(solver=layer.pop("solver", "auto"))
        energy = EnergyConfig.from_dict({**MATCHING_ENERGY.as_dict(), **layer}, "the training config's layer section")
        return cls(energy, k, solver, {str(n): float(v) for n, v in dict(config.get("loss") or {}).items()})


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
        #: What the model was trained with (written by train/, read by adaptation); None: unknown.
        self.trained_with: TrainedWith | None = None
        self.meta: dict[str, Any] = {}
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
        trained = None if self.trained_with is None else self.trained_with.as_dict()
        return {"format": CHECKPOINT_FORMAT, "version": CHECKPOINT_VERSION, "config": asdict(self.config),
                "state_dict": self.state_dict(), "trained_with": trained, "meta": dict(meta or {})}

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
        version = payload.get("version")
        if version not in READABLE_VERSIONS:
            raise CheckpointError(f"{source}: checkpoint version {version} but this torch_fmaps reads "
                                  f"versions {', '.join(map(str, READABLE_VERSIONS))}; retrain or use the "
                                  "torch_fmaps release that wrote it.")
        try:
            model = cls(ModelConfig(**payload["config"]))
            model.load_state_dict(payload["state_dict"])
        except (TypeError, KeyError, ValueError, RuntimeError) as exc:
            raise CheckpointError(f"{source}: the checkpoint's configuration or weights do not fit "
                                  f"({type(exc).__name__}: {str(exc)[:200]}); the file is corrupt or "
                                  "from another model.") from None
        model.meta = payload.get("meta", {})
        try:
            if version == 1:  # the untyped training configuration, if the file has one
                config = model.meta.get("config") if isinstance(model.meta, dict) else None
                model.trained_with = TrainedWith.from_training_config(config) if isinstance(config, dict) else None
            elif payload.get("trained_with") is not None:
                model.trained_with = TrainedWith.from_dict(payload["trained_with"])
        except (ShapeError, TypeError, KeyError, ValueError, AttributeError) as exc:
            raise CheckpointError(f"{source}: the checkpoint's record of its training layer and objective "
                                  f"does not fit this torch_fmaps ({type(exc).__name__}: {str(exc)[:200]}); "
                                  "update torch_fmaps, or adapt with an explicit objective.") from None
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
#: The reserve model of ``descriptor="auto"`` (:data:`torch_fmaps.config.RESERVE_BELOW`): the
#: sixth training run's, shipped before the eleventh; worse on people, better on other builds.
RESERVE_MODEL = SHIPPED_MODEL.with_name("general.pt")


def _load_shipped(path: Path) -> DescriptorModel:
    if not path.is_file():
        raise CheckpointError(f"{path}: a shipped model is missing from this install; reinstall torch_fmaps, "
                              "use descriptor='wks', or train one with python -m train.unsupervised.")
    model = DescriptorModel.load(path)
    model.eval()
    return model


def load_default_model() -> DescriptorModel:
    """The model shipped with the package (trained on the library's synthetic pairs alone)."""
    return _load_shipped(SHIPPED_MODEL)


def load_reserve_model() -> DescriptorModel:
    """The shipped reserve model: tried by ``match(descriptor="auto")`` when no map scores well."""
    return _load_shipped(RESERVE_MODEL)
