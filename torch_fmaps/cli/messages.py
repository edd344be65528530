"""How the command line words the library's messages: flags for keywords, one line per warning."""

from __future__ import annotations

import re
import sys
import warnings

from ..errors import MeshRepairWarning

#: Python keywords that library messages name, and the flags that set them here.
FLAGS = {"components": "--components", "nonmanifold": "--nonmanifold", "holes": "--holes", "handles": "--handles",
         "laplacian": "--laplacian", "max_verts": "--max-verts", "min_verts": "--min-verts", "k_final": "--k-final", "k": "--k",
         "descriptor": "--descriptor", "denoise": "--denoise"}


def cli_wording(message: str) -> str:
    """A library message with its ``keyword='value'`` fixes spelt as this command's flags."""
    pattern = r"\b(" + "|".join(FLAGS) + r")=(['\"]?)([\w.-]+)\2"
    return re.sub(pattern, lambda m: f"{FLAGS[m.group(1)]} {m.group(3)}", message)


def one_line_repair_warnings(command: str) -> None:
    """From now on, print each :class:`~torch_fmaps.errors.MeshRepairWarning` as one line on stderr.

    Other warnings keep Python's format. Call it inside ``warnings.catch_warnings()`` to undo it.
    """
    warnings.simplefilter("always", MeshRepairWarning)
    show = warnings.showwarning

    def show_line(message, category, filename, lineno, file=None, line=None):
        if issubclass(category, MeshRepairWarning):
            print(f"torch-fmaps {command}: warning: {cli_wording(str(message))}", file=sys.stderr)
        else:
            show(message, category, filename, lineno, file, line)

    warnings.showwarning = show_line
