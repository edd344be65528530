"""Library exceptions and warnings. The exceptions all subclass :class:`ValueError`, so ``except ValueError``
catches them. Nothing here imports torch or numpy: the command line words them before the heavy imports."""


class TorchFmapsError(ValueError):
    """Base class: bad input that the library refuses, with a message naming the fix."""


class MeshError(TorchFmapsError):
    """A mesh file or mesh array that cannot be used (unreadable, empty, degenerate, ...)."""


class BasisError(TorchFmapsError):
    """A spectral basis that cannot be computed or does not fit the data it is used with."""


class CheckpointError(TorchFmapsError):
    """A model checkpoint that is corrupt, truncated or of an unknown format version."""


class ShapeError(TorchFmapsError):
    """Tensors whose shapes do not fit together (feature rows vs. basis vertices, batch sizes, ...)."""


class MapError(TorchFmapsError):
    """A functional or point map whose shape, dtype or indices do not fit the shapes it maps."""


class DatasetError(TorchFmapsError):
    """A ground-truth file or dataset folder that cannot be used as it is (:mod:`torch_fmaps.data`)."""


class MeshRepairWarning(UserWarning):
    """A mesh was repaired before matching (one warning per mesh, summarising the repairs;
    :func:`torch_fmaps.prepare.prepare_pair`)."""
