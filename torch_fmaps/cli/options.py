"""The command line's flags as the library's arguments: a :class:`MatchConfig`, a descriptor.

Flags that contradict each other or miss their partner are refused here, before any work.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING

from ..config import MatchConfig
from ..errors import TorchFmapsError

if TYPE_CHECKING:
    from ..pipeline import DescriptorSpec

#: Descriptor of ``match``/``demo``/``eval`` when none is asked for, the same as ``tf.match``'s:
#: ``auto`` runs the shipped model and WKS and keeps the model's map unless WKS's scores clearly
#: better without ground truth (:mod:`torch_fmaps.safeguard`), since a model can fail on data unlike
#: its training set (the previous one mapped limbs of real human scans onto their mirror twins).
DEFAULT_DESCRIPTOR = "auto"
#: Seed of ``demo``'s pair: a humanoid held out from training (seeds 0-399) and validation
#: (100000-100015) of the shipped model, the one shown in docs/img/synthetic_contact_sheet.png.
DEMO_SEED = 1002


class FlagError(TorchFmapsError):
    """Command-line flags that contradict each other or are missing their partner."""


# ------------------------------------------------------------------ options -> library arguments
def match_config(args: argparse.Namespace) -> MatchConfig:
    """The :class:`MatchConfig` of the pipeline flags; contradicting flags are an error."""
    d = MatchConfig()
    if args.no_zoomout:
        given = [flag for flag, value in (("--k-final", args.k_final), ("--zoomout-step", args.zoomout_step),
                                          ("--zoomout-samples", args.zoomout_samples),
                                          ("--zoomout-targets", args.zoomout_targets),
                                          ("--zoomout-polish", args.zoomout_polish),
                                          ("--polish-edges", args.polish_edges),
                                          ("--zoomout-guard", args.zoomout_guard),
                                          ("--polish-one-way", args.polish_one_way or None),
                                          ("--polish-rivals", args.polish_rivals or None)) if value is not None]
        if given:
            raise FlagError(f"{' and '.join(given)} only apply to ZoomOut, which --no-zoomout turns off; "
                            "drop one or the other.")
    k_final = d.k_final if args.k_final is None else args.k_final
    if args.k < 2:
        raise FlagError(f"--k must be at least 2, got --k {args.k}.")
    for flag, value in (("--zoomout-samples", args.zoomout_samples), ("--zoomout-targets", args.zoomout_targets)):
        if value is not None and value < 0:
            raise FlagError(f"{flag} must be 0 (every vertex) or a vertex count, got {flag} {value}.")
    if args.zoomout_polish is not None and args.zoomout_polish < 0:
        raise FlagError(f"--zoomout-polish must be 0 (none) or an iteration count, got {args.zoomout_polish}.")
    if args.polish_edges is not None and not args.polish_edges >= 0:
        raise FlagError(f"--polish-edges must be 0 (none) or a positive weight, got {args.polish_edges}.")
    if not args.no_zoomout and k_final < args.k:
        default = " (its default)" if args.k_final is None else ""
        raise FlagError(f"need 2 <= --k <= --k-final, got --k {args.k} --k-final {k_final}{default}; "
                        f"give --k-final {args.k} or more, or --no-zoomout.")
    return replace(d, k=args.k, k_final=args.k if args.no_zoomout else k_final, zoomout=not args.no_zoomout,
                   energy=replace(d.energy, w_orient=args.w_orient), adapt_steps=args.adapt,
                   zoomout_samples=d.zoomout_samples if args.zoomout_samples is None else args.zoomout_samples,
                   zoomout_targets=d.zoomout_targets if args.zoomout_targets is None else args.zoomout_targets,
                   zoomout_step=d.zoomout_step if args.zoomout_step is None else args.zoomout_step,
                   zoomout_polish=d.zoomout_polish if args.zoomout_polish is None else args.zoomout_polish,
                   polish_edges=d.polish_edges if args.polish_edges is None else args.polish_edges,
                   polish_rivals=args.polish_rivals, polish_both_ways=not args.polish_one_way,
                   zoomout_guard=_zoomout_guard(args.zoomout_guard, d.zoomout_guard),
                   unit_area=not args.keep_relative_scale, max_verts=args.max_verts, min_verts=args.min_verts, components=args.components,
                   nonmanifold=args.nonmanifold, holes=args.holes, handles=args.handles, laplacian=args.laplacian,
                   denoise=args.denoise,
                   reserve_below=None if args.reserve_below == "off" else args.reserve_below)


def _zoomout_guard(flag: float | str | None, default: float | None) -> float | None:
    """``MatchConfig.zoomout_guard`` of ``--zoomout-guard`` (``None`` when not given, ``"off"``)."""
    if flag is None:
        return default
    if flag == "off":
        return None
    if not flag >= 0:
        raise FlagError(f"--zoomout-guard must be a margin >= 0 or off, got --zoomout-guard {flag}.")
    return float(flag)


@dataclass(frozen=True)
class DescriptorChoice:
    """The descriptor flags, small enough to send to worker processes: ``--descriptor`` and ``--model``."""

    name: str
    model: str | None = None

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> "DescriptorChoice":
        name = args.descriptor or DEFAULT_DESCRIPTOR
        if name == "wks":
            if args.adapt:
                raise FlagError("--adapt needs a learned descriptor; drop --descriptor wks.")
            if args.model is not None:
                raise FlagError("--model is a learned descriptor; drop --descriptor wks to use it.")
        if args.model is not None and not Path(args.model).is_file():
            from ..errors import CheckpointError

            raise CheckpointError(f"--model {args.model}: no such checkpoint file; check the path.")
        return cls(name, args.model)

    def spec(self) -> "DescriptorSpec":
        """What ``match(descriptor=...)`` gets: a name, a model, or candidates."""
        if self.model is None:
            return self.name
        from ..nn.model import DescriptorModel

        model = DescriptorModel.load(self.model).eval()
        return {"learned": model, "wks": None} if self.name == "auto" else model
