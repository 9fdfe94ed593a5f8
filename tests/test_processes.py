"""The plant interface on the CSTR: closed forms, equilibria, batched Jacobians, the SOS route."""

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from ccmpc.polynomial import BoxScaling
from ccmpc.processes import CSTR, MODELS, CoupledTanks, make_process, params_with_defaults

REGION = np.array([[0.2, 0.8], [330.0, 370.0]])


def test_nominal_unstable_steady_state_of_henson_seborg():
    # The textbook point: c_A = 0.5 mol/L, T = 350 K with T_c = 300 K (k(350) = 7.2e10 e^-25).
    p = make_process("cstr", {})
    assert math.isclose(p.k(350.0), 7.2e10 * math.exp(-25.0), rel_tol=1e-14)
    x = p.complete_target([0.5, None])
    assert x[1] == pytest.approx(350.0, abs=2e-3)
    assert p.equilibrium_input(x)[0] == pytest.approx(300.0, abs=2e-3)
    assert p.equilibrium_residual(x) < 1e-10
    _, J = p.rhs_batch(x[None])
    assert np.max(np.linalg.eigvals(J[0]).real) > 0  # open-loop unstable
    # and back: the concentration of that temperature
    np.testing.assert_allclose(p.complete_target([None, x[1]]), x, rtol=1e-12)


def test_closed_form_jacobian_against_finite_differences_and_casadi():
    p = make_process("cstr", {})
    rng = np.random.default_rng(3)
    X = rng.uniform(REGION[:, 0], REGION[:, 1], size=(6, 2))
    f, J = p.rhs_batch(X)
    h = np.array([1e-7, 1e-5])
    for k, x in enumerate(X):
        np.testing.assert_allclose(f[k], p.rhs_drift(x), rtol=1e-13)
        fd = np.column_stack([(p.rhs_drift(x + h[i] * e) - p.rhs_drift(x - h[i] * e)) / (2 * h[i])
                              for i, e in enumerate(np.eye(2))])
        np.testing.assert_allclose(J[k], fd, rtol=1e-6, atol=1e-6)
    for disc in ("euler", "exact"):
        q = make_process("cstr", {}, disc)
        U = rng.uniform(280, 320, size=(6, 1))
        xn, A, B = q.batch_step(X, U, 0.25)
        for k in range(6):
            xc, Ac, Bc = (np.array(v) for v in q.casadi_jacobians(0.25)(X[k], U[k]))
            np.testing.assert_allclose(xn[k], xc.ravel(), rtol=1e-12)
            np.testing.assert_allclose(A[k], Ac, rtol=1e-9, atol=1e-12)
            np.testing.assert_allclose(B[k], Bc, rtol=1e-9, atol=1e-12)


def test_exact_discretisation_converges_to_the_ode():
    p = make_process("cstr", {}, "exact")
    x0, u = np.array([0.6, 345.0]), np.array([295.0])
    ref = solve_ivp(lambda t, x: p.rhs(x, u), (0, 0.25), x0, method="DOP853", rtol=1e-12,
                    atol=1e-12).y[:, -1]
    np.testing.assert_allclose(p.step(x0, u, 0.25), ref, rtol=1e-9)


def test_equilibria_sampling_and_u_free_state():
    p = make_process("cstr", {})
    assert p.u_free_states == (0,)  # the coolant moves only T
    X = p.sample_equilibria(REGION, 200, np.random.default_rng(0))
    assert np.all((X >= REGION[:, 0]) & (X <= REGION[:, 1]))
    assert max(p.equilibrium_residual(x) for x in X) < 1e-9
    with pytest.raises(ValueError, match="no equilibrium"):
        p.sample_equilibria(np.array([[0.2, 0.3], [330.0, 340.0]]), 5, np.random.default_rng(0))


@pytest.mark.parametrize("degree", [3, 5])
def test_sos_route_is_the_euler_model_up_to_the_stated_error(degree):
    # The route's polynomials evaluated at random points against the true Euler model: the
    # difference is bounded by the recorded Arrhenius error (times the factors it enters with).
    p = make_process("cstr", {"arrhenius_degree": degree})
    tau = 0.25
    route = p.sos_route(tau, REGION)
    err = route.approximation["max_abs_error"]
    zs = BoxScaling(tuple(route.z_lo), tuple(route.z_hi))
    pieces = route.build(zs.z_of_s())
    rng = np.random.default_rng(1)
    S = rng.uniform(-1, 1, size=(50, 2))
    X = np.column_stack([[c["center"] + c["scale"] * s for s in S[:, i]]
                         for i, c in enumerate(route.coordinates)])
    xn, A, _ = p.batch_step(X, np.zeros((50, 1)), tau)
    cA_next = pieces.w_next[0](S)
    assert np.max(np.abs(cA_next - xn[:, 0])) <= tau * err * 0.8 * (1 + 1e-9)
    assert np.max(np.abs(pieces.w_now[0](S) - X[:, 0])) < 1e-12
    A_poly = np.array([[pieces.abA[i, j](S) for j in range(2)] for i in range(2)])
    A_poly = A_poly.transpose(2, 0, 1)
    assert np.max(np.abs(A_poly[:, 0, 0] - A[:, 0, 0])) <= tau * err * (1 + 1e-9)
    lo, hi = route.w_next_range[0]
    assert lo <= xn[:, 0].min() and xn[:, 0].max() <= hi


def test_params_schema_and_registry():
    assert set(MODELS) >= {"coupled_tanks", "cstr"}
    full = params_with_defaults("cstr", {"UA": 4.0e4})
    assert full["UA"] == 4.0e4 and full["k0"] == 7.2e10
    with pytest.raises(ValueError, match=r"plant.params.dH"):
        make_process("cstr", {"dH": 5.0e4})
    with pytest.raises(ValueError, match=r"plant.params: unknown key"):
        make_process("cstr", {"alpha1": 1.0})
    with pytest.raises(ValueError, match=r"plant.params: .*'alpha1' is a required property"):
        make_process("coupled_tanks", {})
    assert isinstance(make_process("cstr", {}), CSTR)
    t = make_process("coupled_tanks", dict(alpha1=155.0, alpha2=15.5, sigma1=0.178,
                                           sigma2=0.178, kp=13.2, g=980.0))
    assert isinstance(t, CoupledTanks) and t.u_free_states == (1,)
    np.testing.assert_array_equal(t.complete_target([None, 4.0]), [4.0, 4.0])


@pytest.mark.parametrize("study, tau", [("config.yaml", 10.0), ("cstr.yaml", 0.25),
                                        ("quadtank.yaml", 20.0)])
@pytest.mark.parametrize("disc", ["euler", "exact"])
def test_mapped_jacobians_equal_the_vectorised_closed_form(study, tau, disc):
    """``Process.mapped_jacobians`` (the CasADi step's symbolic Jacobians, mapped; what the
    model-error bound's path form evaluates) against ``batch_step`` (RK4 with its variational
    equations in NumPy, a second method) at random points of each study's region and inputs
    in its ``U``, twice with the same number of points (the second from the cached map)."""
    from pathlib import Path

    from ccmpc.processes import make_process
    from ccmpc.study import config as cc

    cfg = cc.load(Path(__file__).resolve().parent.parent / "config" / study)
    p = make_process(cfg["plant"]["model"], cfg["plant"]["params"], disc)
    region, ub = np.asarray(cfg["region"]["x"], float), np.asarray(cfg["bounds"]["u"], float)
    rng = np.random.default_rng(5)
    for _ in range(2):
        X = rng.uniform(region[:, 0], region[:, 1], size=(37, p.n))
        U = rng.uniform(ub[:, 0], ub[:, 1], size=(37, p.m))
        got, want = p.mapped_jacobians(X, U, tau), p.batch_step(X, U, tau)
        for g, w in zip(got, want, strict=True):
            # normwise per point; the exact step's derivative at a stiff point (the CSTR's
            # runaway corner: entries to 2.5e6 after 100 RK4 substeps) differs by up to 2e-7
            # between the two orders of evaluation, elsewhere by 1e-12 or less
            assert g.shape == w.shape
            scale = np.maximum(np.abs(w).reshape(len(w), -1).max(axis=1), 1.0)
            err = np.abs(g - w).reshape(len(w), -1).max(axis=1) / scale
            assert np.all(err <= (1e-11 if disc == "euler" else 1e-6)), err.max()
            assert np.median(err) <= 1e-13


@pytest.mark.parametrize("study, tau", [("config.yaml", 10.0), ("cstr.yaml", 0.25),
                                        ("quadtank.yaml", 20.0)])
@pytest.mark.parametrize("compile", [True, False])
def test_path_jacobians_equal_the_unrolled_jacobians_and_the_closed_form(study, tau, compile):
    """``Process.path_jacobians`` (one RK4 substep with its variational equations, folded over
    the substeps in CasADi, compiled or not; the margin's path form) against two other
    derivations of the exact step's derivative: ``mapped_jacobians`` (the unrolled step
    differentiated symbolically) and ``batch_step`` (the variational equations in NumPy from
    the process's closed-form Jacobian). Normwise per point, as above: the same operations in
    another order, so agreement to rounding except at the CSTR's stiff runaway corner."""
    from pathlib import Path

    from ccmpc.study import config as cc

    cfg = cc.load(Path(__file__).resolve().parent.parent / "config" / study)
    p = make_process(cfg["plant"]["model"], cfg["plant"]["params"], "exact")
    region, ub = np.asarray(cfg["region"]["x"], float), np.asarray(cfg["bounds"]["u"], float)
    rng = np.random.default_rng(6)
    X = rng.uniform(region[:, 0], region[:, 1], size=(29, p.n))
    U = rng.uniform(ub[:, 0], ub[:, 1], size=(29, p.m))
    got = p.path_jacobians(X, U, tau, compile=compile)
    for want in (p.mapped_jacobians(X, U, tau), p.batch_step(X, U, tau)):
        for g, w in zip(got, want, strict=True):
            assert g.shape == w.shape
            scale = np.maximum(np.abs(w).reshape(len(w), -1).max(axis=1), 1.0)
            err = np.abs(g - w).reshape(len(w), -1).max(axis=1) / scale
            assert np.all(err <= 1e-6) and np.median(err) <= 1e-13, err.max()
    euler = make_process(cfg["plant"]["model"], cfg["plant"]["params"], "euler")
    for g, w in zip(euler.path_jacobians(X, U, tau), euler.batch_step(X, U, tau), strict=True):
        np.testing.assert_array_equal(g, w)  # the Euler step: batch_step itself
