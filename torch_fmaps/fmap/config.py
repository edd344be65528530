"""What the functional-map layer minimises and how: :class:`EnergyConfig`, :class:`SolverConfig`.

Defined once, here, and used by everything that builds a layer: :class:`CommutativeFMapLayer`
and :func:`~torch_fmaps.fmap.functional.commutative_fmap` take them,
:class:`~torch_fmaps.config.MatchConfig` holds them, training writes the energy into the model's
checkpoint and test-time adaptation reads it back. Importable without torch (the command line
builds its options from these defaults before it imports torch).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields
from typing import Any, Literal

from ..errors import ShapeError

#: The Laplacian-commutativity term: ``‖Δ_y C − C Δ_x‖²`` (the paper's) or the resolvent mask of
#: Ren et al. 2019. (The Laplacian *discretisation* of the bases is another setting:
#: :data:`torch_fmaps.spectral.LaplacianKind`, cotan or robust.)
LaplacianTerm = Literal["squared", "resolvent"]
#: Orientation operators of y: preserving (the default) or reversing (for mirror-image maps).
Orientation = Literal["preserving", "reversing"]
SolverKind = Literal["auto", "dense", "cg"]
#: The weights' names, in the order of :meth:`EnergyConfig.weights`.
WEIGHT_NAMES = ("w_desc", "w_lap", "w_comm", "w_orient")


@dataclass(frozen=True)
class EnergyConfig:
    """The energy ``C_xy`` minimises (Nogneng & Ovsjanikov 2017, with Ren et al. 2018's orientation term)::

        w_desc ‖C A_x − B_y‖² + w_lap ‖Δ_y C − C Δ_x‖² + w_comm Σ_p ‖C X_p − Y_p C‖²
          + w_orient Σ_p ‖C O^x_p − O^y_p C‖² + ε ‖C‖²

    The defaults are the paper's energy (no orientation term, which needs the meshes' faces);
    :data:`MATCHING_ENERGY` adds it, as :func:`~torch_fmaps.match` and training use it.

    Attributes:
        w_desc: descriptor preservation.
        w_lap: Laplacian commutativity.
        w_comm: descriptor commutativity (multiplicative operators ``X_p = Φ⁺ Diag(f_p) Φ``).
        w_orient: orientation-preserving operators (0 = off; > 0 needs the meshes' faces).
        orientation: ``"preserving"`` or ``"reversing"`` operators on y.
        laplacian_term: ``"squared"`` (the paper's) or ``"resolvent"`` (bounded in ``k``).
        resolvent_gamma: the resolvent's exponent ``γ`` in ``(0, 1]``.
        eps: ridge ``ε`` relative to the mean diagonal of the system (``None``: ``1e-12`` in
            float64, ``1e-7`` in float32; it moves a well-posed minimiser by about
            ``eps · cond(H)`` relatively).
        normalise_desc: L²(area)-normalise each channel first, so the weights mean the same on
            any mesh.
        normalise_weights: divide the weights by their sum and each by its term's scale
            (:func:`~torch_fmaps.fmap.energy.normalised_weights`): only their ratios matter.
        fix_constant: fix the first column, ``C e₁ = ±sqrt(area_y / area_x) e₁`` (constants map
            to constants); the other columns are solved for.
    """

    w_desc: float = 0.1
    w_lap: float = 1e-3
    w_comm: float = 1.0
    w_orient: float = 0.0
    orientation: Orientation = "preserving"
    laplacian_term: LaplacianTerm = "squared"
    resolvent_gamma: float = 0.5
    eps: float | None = None
    normalise_desc: bool = True
    normalise_weights: bool = True
    fix_constant: bool = False

    def __post_init__(self) -> None:
        if self.laplacian_term not in ("squared", "resolvent"):
            raise ShapeError(f"laplacian_term must be 'squared' or 'resolvent', got {self.laplacian_term!r}.")
        if self.orientation not in ("preserving", "reversing"):
            raise ShapeError(f"orientation must be 'preserving' or 'reversing', got {self.orientation!r}.")
        w = self.weights
        if min(w) < 0 or sum(w) <= 0:
            raise ShapeError("energy weights must be non-negative with at least one positive, got "
                             + ", ".join(f"{n}={v}" for n, v in zip(WEIGHT_NAMES, w)) + ".")
        if not 0 < self.resolvent_gamma <= 1:
            raise ShapeError(f"resolvent_gamma must be in (0, 1], got {self.resolvent_gamma}.")
        if self.eps is not None and self.eps < 0:
            raise ShapeError(f"eps must be non-negative (or None for the dtype's default), got {self.eps}.")

    @property
    def weights(self) -> tuple[float, float, float, float]:
        """``(w_desc, w_lap, w_comm, w_orient)``."""
        return (self.w_desc, self.w_lap, self.w_comm, self.w_orient)

    def as_dict(self) -> dict[str, Any]:
        """Plain values (for checkpoints and JSON)."""
        return asdict(self)

    @classmethod
    def from_dict(cls, values: dict[str, Any], source: str = "energy") -> "EnergyConfig":
        """The inverse of :meth:`as_dict`; an unknown field is an error that names it."""
        return cls(**_known_fields(cls, values, source))


@dataclass(frozen=True)
class SolverConfig:
    """How the layer solves its linear system (DESIGN.md §2); none of it changes the minimiser
    beyond the tolerance.

    Attributes:
        solver: ``"dense"`` (Cholesky), ``"cg"`` (matrix-free PCG) or ``"auto"`` (dense up to
            ``k_x k_y = 900``, :func:`~torch_fmaps.fmap.solve.choose_solver`).
        tol: CG relative-residual tolerance (``None``: ``1e-8`` in float64, ``1e-5`` in float32).
        cross_rtol: relative singular-value threshold below which CG drops combinations of the
            cross terms (:func:`~torch_fmaps.fmap.system.compress_cross_terms`; ``None``:
            ``1e-13`` in float64, ``1e-7`` in float32, i.e. only what round-off cannot tell from zero).
        max_iter: CG iteration cap (a ``ConvergenceWarning`` says when it was hit).
        mixed_precision: CG iterations in float32 with float64 iterative refinement of the true
            residual (:func:`~torch_fmaps.fmap.cg.pcg_mixed`, ~1.5x faster at k = 100);
            ``"auto"``: float64 systems of at least 2000 unknowns.
        compress_channels: replace the ``P`` channel pairs by the ``r`` orthonormal combinations
            that span them (:func:`~torch_fmaps.fmap.functional.compress_channel_pairs`; every
            term moves by < 1e-14 relatively).
        dtype: build and solve the system in ``"float32"`` or ``"float64"`` (``None``: the
            features' dtype); ``C`` is returned in the features' dtype and gradients flow
            through the casts.
    """

    solver: SolverKind = "auto"
    tol: float | None = None
    cross_rtol: float | None = None
    max_iter: int = 1000
    mixed_precision: bool | Literal["auto"] = "auto"
    compress_channels: bool = True
    dtype: Literal["float32", "float64"] | None = None

    def __post_init__(self) -> None:
        if self.solver not in ("auto", "dense", "cg"):
            raise ShapeError(f"solver must be 'auto', 'dense' or 'cg', got {self.solver!r}.")
        if self.dtype not in (None, "float32", "float64"):
            raise ShapeError(f"dtype must be 'float32', 'float64' or None (the features'), got {self.dtype!r}.")
        if self.mixed_precision not in (True, False, "auto"):
            raise ShapeError(f"mixed_precision must be True, False or 'auto', got {self.mixed_precision!r}.")
        if self.max_iter < 1 or (self.tol is not None and self.tol <= 0):
            raise ShapeError(f"max_iter must be >= 1 and tol > 0, got max_iter={self.max_iter}, tol={self.tol}.")
        if self.cross_rtol is not None and not 0 <= self.cross_rtol < 1:
            raise ShapeError(f"cross_rtol must be in [0, 1) or None, got {self.cross_rtol}.")


def _known_fields(cls: type, values: dict[str, Any], source: str) -> dict[str, Any]:
    known = {f.name for f in fields(cls)}
    unknown = sorted(set(values) - known)
    if unknown:
        raise ShapeError(f"{source}: unknown {cls.__name__} fields {unknown} (known: {sorted(known)}).")
    return dict(values)


#: The energy of :func:`~torch_fmaps.match`, of training (train/configs) and hence of adapting a
#: model without a recorded energy: the paper's terms plus orientation-preserving operators at
#: weight 1 (dropping them more than doubles the strict error on TOSCA_r: they tell left from right).
MATCHING_ENERGY = EnergyConfig(w_orient=1.0)


#: The solver of :func:`~torch_fmaps.match`: the layer's ``C`` only starts ZoomOut, which refits
#: it from point maps, so the cross terms are compressed at 1e-5 instead of the layer's 1e-7 in
#: float32 (kept for training and gradients). The shipped model's system on TOSCA_r cat0 -> cat1
#: then keeps 65 of its 192 pairs instead of 128 and its solve, the longer of the two candidates,
#: takes 1.06 s instead of 1.30 s (one thread, median of 12 solves on three TOSCA_r pairs); ``C``
#: moves by 0.3 %, WKS's (21 pairs instead of 27) by 0.05 %. Refined maps differ in 4-7 % of the
#: rows and are as good: strict error ×100 2.470 -> 2.469 on 24 evenly spaced TOSCA_r pairs, 1.015
#: -> 1.012 on 12 held-out synthetic humans (docs/results.md, stop 40). CG's tolerance stays:
#: 1e-3 as well saved 0.07 s more but moved WKS's ``C`` by 1.4-2.4 % and flipped the safeguard's
#: pick on TOSCA_r centaur0 -> centaur5 to a mirrored map (1.29 -> 5.27).
MATCHING_SOLVER = SolverConfig(cross_rtol=1e-5)
