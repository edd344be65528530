"""``python -m torch_fmaps.cli``: the ``torch-fmaps`` command."""

import sys

from . import run

sys.exit(run())
