"""CommutativeFMapLayer: gradients, solver agreement, optimality, ground truth, paper facts, batching."""

from __future__ import annotations

import warnings

import pytest
import torch

from torch_fmaps import SpectralBasis, wks
from torch_fmaps.errors import ShapeError, TorchFmapsError
from torch_fmaps.fmap.dense import IndefiniteSystemWarning
from torch_fmaps.fmap import BasisBatch, CommutativeFMapLayer, ConvergenceWarning, choose_solver, pad_features
from torch_fmaps.fmap.operators import multiplicative_operators

from layer_helpers import bumpy_sphere, fmap_layer, permuted_pair, random_features, rel

K, P = 12, 8


@pytest.fixture(scope="module")
def pair():
    """A bumpy sphere and a vertex-permuted, rotated copy (an exact isometry), k = 12."""
    mesh = bumpy_sphere(2)
    bx, by, perm, C_gt, mesh_y = permuted_pair(mesh, K, seed=1, rigid=True)
    return dict(mesh_x=mesh, mesh_y=mesh_y, bx=bx, by=by, perm=perm, C_gt=C_gt,
                fx=wks(bx, P), fy=wks(by, P))


@pytest.fixture(scope="module")
def other_pair():
    """A non-isometric pair (two different bumpy spheres) with random features, k = 10."""
    bx = SpectralBasis.from_mesh(bumpy_sphere(2), 10)
    mesh_y = bumpy_sphere(2, mirror_symmetric=True)
    by = SpectralBasis.from_mesh(mesh_y, 10)
    return dict(bx=bx, by=by, fx=random_features(bx.n, 6, 0), fy=random_features(by.n, 6, 1))


def tiny_problem():
    mesh = bumpy_sphere(1)  # 42 vertices
    bx, by, _, _, _ = permuted_pair(mesh, 5, seed=2)
    fx = random_features(bx.n, 3, 5).requires_grad_()
    fy = random_features(by.n, 3, 6).requires_grad_()
    return bx, by, fx, fy


# ---------------------------------------------------------------- gradients
@pytest.mark.parametrize("solver", ["dense", "cg"])
@pytest.mark.parametrize("fix_constant", [False, True])
def test_gradcheck_both_feature_tensors(solver, fix_constant):
    bx, by, fx, fy = tiny_problem()
    layer = fmap_layer(solver=solver, fix_constant=fix_constant, w_lap=1e-2, tol=1e-13)
    # the full Jacobian once per solver, random projections of it otherwise
    assert torch.autograd.gradcheck(lambda a, b: layer(a, b, bx, by).C_xy, (fx, fy), fast_mode=fix_constant)


@pytest.mark.parametrize("solver", ["dense", "cg"])
def test_gradcheck_with_orientation_and_resolvent(solver):
    mesh = bumpy_sphere(1)
    bx, by, _, _, mesh_y = permuted_pair(mesh, 5, seed=3)
    fx = random_features(bx.n, 2, 7).requires_grad_()
    fy = random_features(by.n, 2, 8).requires_grad_()
    layer = fmap_layer(solver=solver, w_orient=0.5, laplacian_term="resolvent", tol=1e-13)
    assert torch.autograd.gradcheck(lambda a, b: layer(a, b, bx, by, mesh, mesh_y).C_xy, (fx, fy), fast_mode=True)


def test_cg_backward_is_implicit_not_through_iterations():
    bx, by, fx, fy = tiny_problem()
    layer = fmap_layer(solver="cg", tol=1e-12)
    C, _, info = layer(fx, fy, bx, by)
    # the graph holds one solver node, not a chain of CG iterations
    assert type(C.grad_fn.next_functions[0][0]).__name__ == "CGSolveBackward"
    C.square().sum().backward()
    assert info["xy"]["iterations"] > 1 and info["xy"]["adjoint_iterations"] > 1


# ---------------------------------------------------------------- solvers
@pytest.mark.parametrize("options", [dict(), dict(fix_constant=True), dict(laplacian_term="resolvent"),
                                     dict(w_lap=0.0, w_desc=1.0), dict(normalise_weights=False)])
def test_dense_and_cg_agree(other_pair, options):
    p = other_pair
    args = (p["fx"], p["fy"], p["bx"], p["by"])
    C_dense = fmap_layer(solver="dense", **options)(*args).C_xy
    C_cg = fmap_layer(solver="cg", tol=1e-13, **options)(*args).C_xy
    assert rel(C_cg, C_dense) < 1e-8


@pytest.mark.parametrize("laplacian", ["squared", "resolvent"])
@pytest.mark.parametrize("fix_constant", [False, True])
def test_value_preservation_takes_the_exact_row_solver(other_pair, laplacian, fix_constant):
    """No commutativity terms: "auto" solves row by row, equal to dense Cholesky, with gradients."""
    p = other_pair
    opts = dict(w_comm=0.0, laplacian_term=laplacian, fix_constant=fix_constant)
    args = (p["fx"][:, :1], p["fy"][:, :1], p["bx"], p["by"])  # one descriptor: under-determined
    auto = fmap_layer(**opts)
    C, _, info = auto(*args)
    assert info["xy"]["solver"] == "rows"
    assert rel(C, fmap_layer(solver="dense", **opts)(*args).C_xy) < 1e-9
    bx, by, fx, fy = tiny_problem()
    assert torch.autograd.gradcheck(lambda a, b: auto(a, b, bx, by).C_xy, (fx, fy))


@pytest.mark.parametrize("fix_constant", [False, True])
def test_minimiser_has_zero_energy_gradient(other_pair, fix_constant):
    p = other_pair
    args = (p["fx"], p["fy"], p["bx"], p["by"])
    layer = fmap_layer(fix_constant=fix_constant, solver="dense")
    C = layer(*args).C_xy.detach().requires_grad_()
    (grad,) = torch.autograd.grad(layer.energy(C, *args), C)
    free = grad[:, 1:] if fix_constant else grad
    step = 0.01 * torch.randn_like(C)
    if fix_constant:
        step[:, 0] = 0.0  # stay in the feasible set
    C_off = (C.detach() + step).requires_grad_()
    (grad_off,) = torch.autograd.grad(layer.energy(C_off, *args), C_off)
    assert float(free.norm()) < 1e-9 * float(grad_off.norm())
    # and it is a minimum: any perturbation raises the energy
    assert float(layer.energy(C_off.detach(), *args)) > float(layer.energy(C.detach(), *args))


@pytest.mark.parametrize("options", [dict(), dict(fix_constant=True, laplacian_term="resolvent")])
def test_mixed_precision_cg_matches_float64_dense(other_pair, options):
    """float32 inner iterations, float64 refinement: the float64 tolerance is still met."""
    p = other_pair
    args = (p["fx"], p["fy"], p["bx"], p["by"])
    C_dense = fmap_layer(solver="dense", **options)(*args).C_xy
    layer = fmap_layer(solver="cg", tol=1e-13, mixed_precision=True, **options)
    C_mixed, _, info = layer(*args)
    assert C_mixed.dtype == torch.float64
    assert rel(C_mixed, C_dense) < 1e-8
    assert float(info["xy"]["residual"].max()) <= 1e-13


def test_mixed_precision_refines_a_batch_and_an_ill_conditioned_system():
    """Pairs converge independently; a system float32 cannot resolve falls back to float64 CG."""
    from torch_fmaps.fmap.cg import SeparablePreconditioner, pcg, pcg_mixed

    g = torch.Generator().manual_seed(0)
    B, k, P = 2, 12, 4

    def spd(scale):
        A = torch.randn(B, k, k, generator=g, dtype=torch.float64)
        return A @ A.transpose(1, 2) + scale * torch.eye(k, dtype=torch.float64)

    for ridge in (1.0, 1e-9):  # cond ~1e2 and ~1e12
        S_x, S_y = spd(ridge), spd(ridge)
        left = 0.1 * torch.randn(B, P, k, k, generator=g, dtype=torch.float64)
        left = left @ left.transpose(-1, -2)
        right = 0.1 * torch.randn(B, P, k, k, generator=g, dtype=torch.float64)
        right = right @ right.transpose(-1, -2)
        T = (S_x, S_y, torch.zeros(B, k, k, dtype=torch.float64), left, -right,
             torch.randn(B, k, k, generator=g, dtype=torch.float64))
        rhs = T[-1]
        pre = SeparablePreconditioner(T)
        X_ref, _, _ = pcg(T, rhs, pre, tol=1e-14, max_iter=5000)
        X, _, res = pcg_mixed(T, rhs, pre, tol=1e-12, max_iter=5000)
        assert float(res.max()) <= 1e-12
        assert rel(X, X_ref) < 1e-6 if ridge < 1 else rel(X, X_ref) < 1e-10


def _random_system(B=2, kx=9, ky=11, P=5, separable=False, seed=0):
    g = torch.Generator().manual_seed(seed)

    def spd(k, shift):
        A = torch.randn(B, k, k, generator=g, dtype=torch.float64)
        return A @ A.transpose(1, 2) / k + shift * torch.eye(k, dtype=torch.float64)

    S_x, S_y = spd(kx, 0.1), spd(ky, 0.1)
    if separable:
        Q = torch.zeros(B, ky, kx, dtype=torch.float64)
        left = torch.zeros(B, 0, ky, ky, dtype=torch.float64)
        right = torch.zeros(B, 0, kx, kx, dtype=torch.float64)
    else:
        Q = torch.rand(B, ky, kx, generator=g, dtype=torch.float64)
        left = 0.3 * torch.randn(B, P, ky, ky, generator=g, dtype=torch.float64)
        right = 0.3 * torch.randn(B, P, kx, kx, generator=g, dtype=torch.float64)
        left, right = left + left.transpose(-1, -2), right + right.transpose(-1, -2)
        # keep H positive definite: shift the separable part by the cross terms' size
        lam = float((torch.linalg.matrix_norm(left, 2) * torch.linalg.matrix_norm(right, 2)).sum(1).max())
        S_x = S_x + lam * torch.eye(kx, dtype=torch.float64)
    rhs = torch.randn(B, ky, kx, generator=g, dtype=torch.float64)
    return (S_x, S_y, Q, left, right, rhs)


def test_kronecker_preconditioner_is_exact_on_a_kronecker_sum():
    """A separable system is its own nearest Kronecker sum: the preconditioner inverts it."""
    from torch_fmaps.fmap.cg import SeparablePreconditioner, nearest_kronecker_sum, pcg
    from torch_fmaps.fmap.system import apply_operator

    T = _random_system(separable=True)
    A, B = nearest_kronecker_sum(T)
    C = torch.randn_like(T[-1])
    H2 = torch.einsum("brij,bjk,brkl->bil", B, C, A)
    assert rel(H2, apply_operator(T, C)) < 1e-12
    pre = SeparablePreconditioner(T)
    assert pre.basis == "kronecker"
    assert rel(apply_operator(T, pre(T[-1])), T[-1]) < 1e-11
    _, its, res = pcg(T, T[-1], pre, tol=1e-10, max_iter=50)
    assert its == 1 and float(res.max()) < 1e-10


def test_kronecker_preconditioner_needs_fewer_iterations_and_same_solution(pair, monkeypatch):
    """On a real layer system (bumpy sphere pair, WKS operators) against the separable basis."""
    import torch_fmaps.fmap.functional as layer_module
    from torch_fmaps.fmap.cg import SeparablePreconditioner, jacobi_in_basis, pcg
    from torch_fmaps.fmap.system import compress_cross_terms

    systems = []
    solve = layer_module.solve_system
    monkeypatch.setattr(layer_module, "solve_system", lambda system, *a, **kw: systems.append(system)
                        or solve(system, *a, **kw))
    fmap_layer(solver="cg", laplacian_term="resolvent", fix_constant=True)(
        pair["fx"], pair["fy"], pair["bx"], pair["by"]).C_xy
    S_x, S_y, Q, left, right, rhs = systems[0].tensors
    T = (S_x, S_y, Q, *compress_cross_terms(left, right, 1e-13), rhs)
    kron = SeparablePreconditioner(T)
    sep = SeparablePreconditioner(T, basis="separable")
    assert kron.basis == "kronecker" and sep.basis == "separable"
    # both are SPD preconditioners: positive diagonals of H in their bases
    assert float(jacobi_in_basis(T, kron.U_x, kron.U_y).min()) > 0
    X_k, it_k, _ = pcg(T, T[-1], kron, tol=1e-12, max_iter=2000)
    X_s, it_s, _ = pcg(T, T[-1], sep, tol=1e-12, max_iter=2000)
    assert rel(X_k, X_s) < 1e-9
    assert it_k < 0.6 * it_s  # measured 44 vs 125 at 1e-12


def test_gradcheck_mixed_precision_cg():
    bx, by, fx, fy = tiny_problem()
    layer = fmap_layer(solver="cg", w_lap=1e-2, tol=1e-13, mixed_precision=True)
    assert torch.autograd.gradcheck(lambda a, b: layer(a, b, bx, by).C_xy, (fx, fy), fast_mode=True)


@pytest.mark.parametrize("solver", ["dense", "cg"])
def test_channel_pair_compression_is_exact_with_gradients(other_pair, solver):
    """12 channels spanned by 4 pairs: C and both feature gradients match the uncompressed layer."""
    from torch_fmaps.fmap.functional import _Shape, compress_channel_pairs

    p = other_pair
    g = torch.Generator().manual_seed(3)
    mix = torch.randn(4, 12, generator=g, dtype=torch.float64)
    fx = (p["fx"][:, :4] @ mix).requires_grad_()
    fy = (p["fy"][:, :4] @ mix).requires_grad_()
    sx, sy = compress_channel_pairs(_Shape(fx[None], BasisBatch.from_bases([p["bx"]], p["bx"].n), None),
                                    _Shape(fy[None], BasisBatch.from_bases([p["by"]], p["by"].n), None))
    assert sx.feat.shape[-1] == 4 and sy.feat.shape[-1] == 4
    out = []
    for compress in (True, False):
        layer = fmap_layer(solver=solver, tol=1e-13, fix_constant=True, laplacian_term="resolvent",
                                     compress_channels=compress)
        C = layer(fx, fy, p["bx"], p["by"]).C_xy
        w = torch.randn(C.shape, generator=torch.Generator().manual_seed(4), dtype=C.dtype)
        out.append((C.detach(), *torch.autograd.grad((C * w).sum(), (fx, fy))))
    for a, b in zip(*out):
        assert rel(a, b) < 1e-8


def test_auto_picks_by_size():
    assert choose_solver(20 * 20, 100) == "dense"
    assert choose_solver(50 * 50, 100) == "cg"
    assert choose_solver(200 * 200, 64) == "cg"


def test_cg_warns_when_the_iteration_cap_is_hit(other_pair):
    p = other_pair
    layer = fmap_layer(solver="cg", tol=1e-14, max_iter=3)
    with pytest.warns(ConvergenceWarning, match="max_iter"):
        layer(p["fx"], p["fy"], p["bx"], p["by"]).C_xy


def test_cross_rtol_trades_cross_term_pairs_for_a_bounded_change(other_pair):
    """A looser ``cross_rtol`` keeps fewer cross-term pairs in CG (WKS channels are redundant) and
    moves ``C`` further from the exact solve; 0 keeps every pair, the default drops only round-off."""
    p = other_pair
    args = (wks(p["bx"], 16), wks(p["by"], 16), p["bx"], p["by"])
    C_dense = fmap_layer(solver="dense")(*args).C_xy
    pairs, change = {}, {}
    for rtol in (0.0, None, 1e-5, 1e-1):
        sol = fmap_layer(solver="cg", tol=1e-12, cross_rtol=rtol)(*args)
        pairs[rtol], change[rtol] = sol.info["xy"]["compressed_pairs"], rel(sol.C_xy, C_dense)
    assert pairs[0.0] == sol.info["xy"]["pairs"] > pairs[None] > pairs[1e-5] > pairs[1e-1]
    assert change[0.0] < 1e-9 and change[None] < 1e-9
    assert 1e-6 < change[1e-5] < 1e-2 < change[1e-1]
    with pytest.raises(ShapeError, match="cross_rtol"):
        fmap_layer(cross_rtol=1.5)


# ---------------------------------------------------------------- ground truth and paper facts
@pytest.mark.parametrize("solver", ["dense", "cg"])
def test_recovers_ground_truth_on_an_isometric_copy(pair, solver):
    p = pair
    layer = fmap_layer(solver=solver, fix_constant=True, bidirectional=True)
    C_xy, C_yx, _ = layer(p["fx"], p["fy"], p["bx"], p["by"])
    assert rel(C_xy, p["C_gt"]) < 1e-5
    assert rel(C_yx, p["C_gt"].T) < 1e-5  # the inverse of an isometry's map is its transpose
    # with ground truth every term is ~0 (what is left is the 1e-12 relative ridge)
    e_gt = float(layer.energy(p["C_gt"], p["fx"], p["fy"], p["bx"], p["by"]))
    e_id = float(layer.energy(torch.eye(K, dtype=torch.float64), p["fx"], p["fy"], p["bx"], p["by"]))
    assert rel(torch.eye(K, dtype=torch.float64), p["C_gt"]) > 0.5  # a non-trivial ground truth
    assert e_gt < 1e-9 * e_id


def test_toy_example_commutativity_rules_out_the_non_permutation_solution():
    """§5.3: with the full basis of 5 points, descriptor preservation alone has a blurry
    minimum-norm solution; adding commutativity with Diag(f) forces the permutation."""
    n = 5
    eye = torch.eye(n, dtype=torch.float64)
    basis = SpectralBasis(eye, torch.zeros(n, dtype=torch.float64), torch.ones(n, dtype=torch.float64))
    f = torch.tensor([[0.3], [1.1], [1.9], [2.6], [4.0]], dtype=torch.float64)
    perm = torch.tensor([3, 0, 4, 1, 2])
    g = f[perm]  # point j of y is point perm[j] of x
    Pi = eye[perm]  # C_gt = Π: (C a)[j] = a[perm[j]]
    opts = dict(normalise_desc=False, normalise_weights=False, w_lap=0.0, solver="dense", eps=1e-12)
    C_desc = fmap_layer(w_desc=1.0, w_comm=0.0, **opts)(f, g, basis, basis).C_xy
    C_comm = fmap_layer(w_desc=1.0, w_comm=1.0, **opts)(f, g, basis, basis).C_xy
    assert torch.allclose(C_desc @ f, g, atol=1e-9)  # it does preserve the descriptor ...
    assert rel(C_desc, Pi) > 0.5  # ... but is not a point map (rank one: g fᵀ / ‖f‖²)
    assert rel(C_comm, Pi) < 1e-6


def test_theorem2_commutativity_and_constants_imply_descriptor_preservation(pair):
    """Nogneng & Ovsjanikov, Theorem 2: C X_f = Y_g C and C e₁ = e₁ give C A_f = B_g, so the layer
    with the descriptor term switched off still preserves the descriptors."""
    p = pair
    layer = fmap_layer(w_desc=0.0, w_lap=1e-3, w_comm=1.0, fix_constant=True, solver="dense")
    C = layer(p["fx"], p["fy"], p["bx"], p["by"]).C_xy
    A, B = p["bx"].project(p["fx"]), p["by"].project(p["fy"])
    assert torch.allclose(C[:, 0], torch.eye(K, dtype=torch.float64)[0], atol=1e-12)
    assert rel(C @ A, B) < 1e-6
    # the identity behind it: X_f applied to the constant's coefficients is A_f
    c1 = p["bx"].project(torch.ones(p["bx"].n, dtype=torch.float64))
    X = multiplicative_operators(p["fx"], p["bx"])
    assert torch.allclose(X @ c1, A.T, atol=1e-12)


# ---------------------------------------------------------------- invariances, batching, dtypes
def test_channel_permutation_leaves_C_unchanged(other_pair):
    p = other_pair
    layer = fmap_layer(solver="dense")
    order = torch.randperm(p["fx"].shape[1], generator=torch.Generator().manual_seed(0))
    C = layer(p["fx"], p["fy"], p["bx"], p["by"]).C_xy
    C_perm = layer(p["fx"][:, order], p["fy"][:, order], p["bx"], p["by"]).C_xy
    assert rel(C_perm, C) < 1e-10


@pytest.mark.parametrize("solver", ["dense", "cg"])
def test_batched_equals_per_pair_and_padding_changes_nothing(pair, other_pair, solver):
    a, b = pair, other_pair
    k = 10
    layer = fmap_layer(solver=solver, k_x=k, k_y=k, tol=1e-12)
    fa_x, fa_y = a["fx"][:, :6], a["fy"][:, :6]
    C_a = layer(fa_x, fa_y, a["bx"], a["by"]).C_xy
    C_b = layer(b["fx"], b["fy"], b["bx"], b["by"]).C_xy
    bases_x = [a["bx"].truncate(k), b["bx"]]
    bases_y = [a["by"].truncate(k), b["by"]]
    n = max(a["bx"].n, b["bx"].n) + 5  # extra padding rows beyond the largest shape
    feat_x, feat_y = pad_features([fa_x, b["fx"]], n), pad_features([fa_y, b["fy"]], n)
    feat_x[0, a["bx"].n:] = 1e3  # garbage in the padding: zero mass makes it irrelevant
    C = layer(feat_x, feat_y, BasisBatch.from_bases(bases_x, n), BasisBatch.from_bases(bases_y, n)).C_xy
    assert C.shape == (2, k, k)
    assert rel(C[0], C_a) < 1e-9 and rel(C[1], C_b) < 1e-9
    # a list of bases is padded by the layer itself
    C_list = layer(feat_x, feat_y, bases_x, bases_y).C_xy
    assert rel(C_list, C) < 1e-12


@pytest.mark.parametrize("solver", ["dense", "cg"])
def test_float32_works(pair, solver):
    p = pair
    f32 = torch.float32
    layer = fmap_layer(solver=solver, fix_constant=True)
    fx = p["fx"].to(f32).requires_grad_()
    C = layer(fx, p["fy"].to(f32), p["bx"].to(dtype=f32), p["by"].to(dtype=f32)).C_xy
    assert C.dtype == f32
    # this system's condition number is ~1e5, so float32 round-off alone allows ~1e-2
    assert rel(C.double(), p["C_gt"]) < 1e-2
    C.square().sum().backward()
    assert fx.grad is not None and bool(torch.isfinite(fx.grad).all())
    # solving in float64 recovers the float64 accuracy, still returning float32 and gradients
    fx64 = p["fx"].to(f32).requires_grad_()
    layer64 = fmap_layer(solver=solver, fix_constant=True, dtype="float64", tol=1e-10)
    C64 = layer64(fx64, p["fy"].to(f32), p["bx"], p["by"]).C_xy
    assert C64.dtype == f32 and rel(C64.double(), p["C_gt"]) < 1e-5
    C64.square().sum().backward()
    assert fx64.grad.dtype == f32


def test_k_truncation_uses_the_first_eigenpairs(pair):
    p = pair
    C = fmap_layer(k_x=4, k_y=9, solver="dense")(p["fx"], p["fy"], p["bx"], p["by"]).C_xy
    assert C.shape == (9, 4)
    C_small = fmap_layer(solver="dense")(p["fx"], p["fy"], p["bx"].truncate(4), p["by"].truncate(9)).C_xy
    assert rel(C, C_small) < 1e-12


def test_bad_inputs_raise_library_errors(pair, other_pair):
    p = pair
    layer = fmap_layer()
    with pytest.raises(ShapeError, match="channels"):
        layer(p["fx"], p["fy"][:, :3], p["bx"], p["by"]).C_xy
    with pytest.raises(ShapeError, match="vertices"):
        layer(p["fx"], p["fy"], SpectralBasis.from_mesh(bumpy_sphere(1), K), p["by"]).C_xy
    with pytest.raises(ShapeError, match="mesh_x"):
        fmap_layer(w_orient=1.0)(p["fx"], p["fy"], p["bx"], p["by"]).C_xy
    with pytest.raises(ShapeError, match="laplacian"):
        fmap_layer(laplacian_term="cubic")
    singular = dict(w_desc=1.0, w_lap=0.0, w_comm=0.0, eps=0.0, normalise_weights=False, solver="dense")
    with pytest.warns(IndefiniteSystemWarning, match="ridge"):  # one channel cannot fix a 12 x 12 map
        fmap_layer(**singular)(p["fx"][:, :1], p["fy"][:, :1], p["bx"], p["by"]).C_xy
    bad = p["fx"].clone()
    bad[3, 2] = float("nan")
    with pytest.raises(TorchFmapsError, match="NaN"):
        fmap_layer(solver="dense")(bad, p["fy"], p["bx"], p["by"]).C_xy


# ---------------------------------------------------------------- against pyFM
@pytest.mark.parametrize("resolvent", [False, True])
def test_energy_matches_pyfm(other_pair, resolvent):
    pytest.importorskip("pyFM")
    import scipy.sparse as sp
    from pyFM.functional import FunctionalMapping
    from pyFM.mesh import TriMesh
    from pyFM.optimize import energy_func_std
    from pyFM.optimize.weights import canonical_taus, resolvent_mask

    p = other_pair
    k = 8
    w = dict(w_descr=0.1, w_lap=1e-3, w_dcomm=1.0)
    meshes = []
    for mesh, basis in ((bumpy_sphere(2), p["bx"]), (bumpy_sphere(2, mirror_symmetric=True), p["by"])):
        tm = TriMesh(mesh.verts.numpy(), mesh.faces.numpy())
        tm.mass = sp.diags(basis.mass.numpy()).tocsc()
        tm.eigenvalues, tm.eigenvectors = basis.evals.numpy(), basis.evecs.numpy()
        meshes.append(tm)
    model = FunctionalMapping(*meshes)
    model.add_descriptors(p["fx"].numpy(), p["fy"].numpy(), normalize=True)
    model._set_k(k)
    d1, d2 = model.mesh1.project(model.descr1, k=k), model.mesh2.project(model.descr2, k=k)
    ops = model._compute_descr_op()
    ev1, ev2 = model.mesh1.eigenvalues[:k], model.mesh2.eigenvalues[:k]
    mask = resolvent_mask(ev1, ev2) if resolvent else (ev1[None, :] - ev2[:, None]) ** 2
    t_d, t_l, t_c, _ = canonical_taus(d1, d2, ops, [], mask)
    total = sum(w.values())

    layer = fmap_layer(w_desc=0.1, w_lap=1e-3, w_comm=1.0, k_x=k, k_y=k, eps=0.0,
                                 laplacian_term="resolvent" if resolvent else "squared")
    args = (p["fx"], p["fy"], p["bx"], p["by"])
    for seed in range(3):
        C = torch.randn(k, k, generator=torch.Generator().manual_seed(seed), dtype=torch.float64)
        e_pyfm = energy_func_std(C.numpy(), w["w_descr"] / total / t_d, w["w_lap"] / total / t_l,
                                 w["w_dcomm"] / total / t_c, 0.0, d1, d2, ops, [], mask)
        assert float(layer.energy(C, *args)) == pytest.approx(2 * e_pyfm, rel=1e-10)  # pyFM halves
    # and the layer's minimiser is at least as good as pyFM's own fit of that energy
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model.fit(K=(k, k), use_resolvent_laplacian=resolvent, **w)
    C_fit = torch.from_numpy(model.FM_12)
    C_ours = fmap_layer(w_desc=0.1, w_lap=1e-3, w_comm=1.0, k_x=k, k_y=k, fix_constant=True,
                                  laplacian_term="resolvent" if resolvent else "squared")(*args).C_xy
    assert float(layer.energy(C_ours, *args)) <= float(layer.energy(C_fit, *args)) * (1 + 1e-9)


# ---------------------------------------------------------------- the module: weights, state, purity
@pytest.mark.parametrize("solver", ["dense", "cg"])
def test_gradcheck_energy_weights(solver):
    """The implicit gradient reaches the energy weights (float64, against finite differences)."""
    from torch_fmaps.fmap import EnergyConfig, SolverConfig, commutative_fmap

    bx, by, fx, fy = tiny_problem()
    fx, fy = fx.detach(), fy.detach()
    log_w = torch.tensor([0.1, 1e-2, 1.0], dtype=torch.float64).log().requires_grad_()
    cfgs = dict(energy=EnergyConfig(fix_constant=True), solver=SolverConfig(solver=solver, tol=1e-13))

    def solve(lw):
        w = lw.exp()
        return commutative_fmap(fx, fy, bx, by, weights=(w[0], w[1], w[2], 0.0), **cfgs).C_xy

    assert torch.autograd.gradcheck(solve, (log_w,))


def test_learnable_weights_are_parameters_and_the_rest_buffers(pair):
    p = pair
    args = (p["fx"], p["fy"], p["bx"], p["by"])
    fixed = fmap_layer(w_lap=1e-2, solver="dense")
    learnt = fmap_layer(w_lap=1e-2, w_comm=0.0, solver="dense", learn_weights=True)
    assert set(fixed.state_dict()) == {"w_desc", "w_lap", "w_comm", "w_orient"} and not list(fixed.parameters())
    # positive weights learnt as log w; a weight of 0 (a term switched off) stays a buffer
    assert {n for n, _ in learnt.named_parameters()} == {"log_w_desc", "log_w_lap"}
    assert set(learnt.state_dict()) == {"log_w_desc", "log_w_lap", "w_comm", "w_orient"}
    C = learnt(*args).C_xy
    C.square().sum().backward()
    assert all(q.grad is not None and bool(torch.isfinite(q.grad)) for q in learnt.parameters())
    # the weights travel with the state_dict: a default layer loaded with them solves the same map
    other = fmap_layer(solver="dense")
    other.load_state_dict(fixed.state_dict())
    assert other.energy_config.w_lap == pytest.approx(1e-2)
    assert rel(other(*args).C_xy, fixed(*args).C_xy) < 1e-14


def test_forward_has_no_side_effects_and_equals_the_function(pair):
    from torch_fmaps.fmap import EnergyConfig, SolverConfig, commutative_fmap

    p = pair
    args = (p["fx"], p["fy"], p["bx"], p["by"])
    layer = fmap_layer(solver="cg", tol=1e-12, bidirectional=True, fix_constant=True)
    state = {k: v.clone() for k, v in layer.state_dict().items()}
    attributes = dict(vars(layer))
    first, second = layer(*args), layer(*args)
    assert vars(layer) == attributes and all(torch.equal(v, state[k]) for k, v in layer.state_dict().items())
    assert first.info is not second.info and set(first.info) == {"xy", "yx"}
    pure = commutative_fmap(*args, energy=EnergyConfig(fix_constant=True),
                            solver=SolverConfig(solver="cg", tol=1e-12), bidirectional=True)
    assert torch.equal(first.C_xy, second.C_xy)
    # the module's weights are float64 buffers, the function's floats: the same to CG's tolerance
    assert rel(pure.C_xy, first.C_xy) < 1e-9 and rel(pure.C_yx, first.C_yx) < 1e-9
    assert fmap_layer()(*args).C_yx is None  # one direction unless asked


def test_layer_settings_are_typed():
    from torch_fmaps.fmap import CommutativeFMapLayer, EnergyConfig, SolverConfig

    with pytest.raises(TypeError, match="EnergyConfig"):  # the keyword arguments of earlier versions
        CommutativeFMapLayer(w_desc=0.1)
    with pytest.raises(ShapeError, match="non-negative"):
        EnergyConfig(w_comm=-1.0)
    with pytest.raises(ShapeError, match="solver"):
        SolverConfig(solver="lu")
    with pytest.raises(ShapeError, match="unknown EnergyConfig fields \\['w_curv'\\]"):
        EnergyConfig.from_dict({"w_curv": 1.0})
    assert EnergyConfig.from_dict(EnergyConfig(w_orient=2.0).as_dict()) == EnergyConfig(w_orient=2.0)
