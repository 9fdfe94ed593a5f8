"""The coupled-tank model against hand computation, finite differences and an ODE solver."""

import math

import casadi as ca
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from ccmpc.processes import CoupledTanks, make_process

PARAMS = dict(alpha1=155.0, alpha2=15.5, sigma1=0.178, sigma2=0.178, kp=13.2, g=980.0)


def test_euler_step_matches_hand_computation():
    # Paper equation (coupledTanks), evaluated by hand at x = (4, 1), u = 2, tau = 1:
    # sqrt(2 g x1) = sqrt(7840) = 88.5438..., sqrt(2 g x2) = sqrt(1960) = 44.2719...
    p = CoupledTanks(**PARAMS)
    q1, q2 = math.sqrt(2 * 980 * 4.0), math.sqrt(2 * 980 * 1.0)
    x1 = 4.0 - 1.0 * 0.178 / 155.0 * q1 + 1.0 * 13.2 / 155.0 * 2.0
    x2 = 1.0 + 1.0 * 0.178 / 15.5 * q1 - 1.0 * 0.178 / 15.5 * q2
    got = p.step(np.array([4.0, 1.0]), np.array([2.0]), 1.0)
    np.testing.assert_allclose(got, [x1, x2], rtol=1e-14)
    # numbers, to guard the formula itself: x1+ = 4.0686..., x2+ = 1.5084...
    np.testing.assert_allclose(got, [4.068644, 1.508413], atol=5e-6)


def test_f_plus_B_u_equals_step_for_euler():
    p = CoupledTanks(**PARAMS)
    x, u = np.array([3.0, 7.0]), np.array([4.0])
    for tau in (1.0, 10.0):
        np.testing.assert_allclose(p.f(x, tau) + p.B(tau) @ u, p.step(x, u, tau), rtol=1e-14)
        np.testing.assert_allclose(p.B(tau), [[tau * 13.2 / 155.0], [0.0]])


def test_exact_is_not_control_affine():
    p = CoupledTanks(discretisation="exact", **PARAMS)
    with pytest.raises(ValueError, match="euler"):
        p.f(np.ones(2), 1.0)


@pytest.mark.parametrize("disc", ["euler", "exact"])
@pytest.mark.parametrize("tau", [1.0, 10.0])
def test_jacobian_matches_finite_differences(disc, tau):
    p = CoupledTanks(discretisation=disc, **PARAMS)
    rng = np.random.default_rng(1)
    for _ in range(5):
        x = rng.uniform(0.5, 10.0, 2)
        u = rng.uniform(0.0, 10.0, 1)
        A = p.A(x, tau, u)
        h = 1e-6
        A_fd = np.column_stack(
            [(p.step(x + h * e, u, tau) - p.step(x - h * e, u, tau)) / (2 * h) for e in np.eye(2)]
        )
        np.testing.assert_allclose(A, A_fd, rtol=1e-6, atol=1e-8)
        B_fd = (p.step(x, u + h, tau) - p.step(x, u - h, tau)) / (2 * h)
        np.testing.assert_allclose(p.B_jac(x, tau, u)[:, 0], B_fd, rtol=1e-6, atol=1e-8)
    if disc == "euler":
        np.testing.assert_allclose(p.A(x, tau), p.A_euler(x, tau), rtol=1e-12)


@pytest.mark.parametrize("level", [2.5, 5.0, 7.5])
def test_equilibrium_input_holds_the_targets(level):
    x_star = np.array([level, level])
    for disc in ("euler", "exact"):
        p = CoupledTanks(discretisation=disc, **PARAMS)
        u_star = p.equilibrium_input(x_star)
        # closed form: sigma1 sqrt(2 g x1*) = kp u*
        assert u_star[0] == pytest.approx(0.178 * math.sqrt(2 * 980 * level) / 13.2, rel=1e-12)
        x = x_star.copy()
        for _ in range(200):
            x = p.step(x, u_star, 1.0)
        np.testing.assert_allclose(x, x_star, atol=1e-10)
    assert CoupledTanks(**PARAMS).equilibrium_residual([5.0, 4.0]) > 1e-3


def test_exact_discretisation_converges_to_ode_solution():
    x0, u, tau = np.array([1.0, 6.0]), np.array([3.0]), 10.0
    ref = CoupledTanks(**PARAMS)
    sol = solve_ivp(lambda t, x: ref.rhs(x, u), (0, tau), x0, rtol=1e-12, atol=1e-12,
                    method="DOP853")
    truth = sol.y[:, -1]
    errors = []
    for sps in (0.5, 1.0, 2.0, 4.0):
        p = CoupledTanks(discretisation="exact", substeps_per_second=sps, **PARAMS)
        errors.append(np.linalg.norm(p.step(x0, u, tau) - truth))
    # RK4: each halving of the step divides the error by about 2^4
    for coarse, fine in zip(errors, errors[1:], strict=False):
        assert fine < coarse / 10
    default = CoupledTanks(discretisation="exact", **PARAMS)
    assert np.linalg.norm(default.step(x0, u, tau) - truth) < 1e-8
    # while Euler with tau = 10 is far off: the reason the paper's models are tau-specific
    assert np.linalg.norm(ref.step(x0, u, tau) - truth) > 0.1


def test_casadi_and_numpy_agree():
    for disc in ("euler", "exact"):
        p = CoupledTanks(discretisation=disc, **PARAMS)
        F = p.casadi_step(10.0)
        x, u = np.array([2.0, 8.0]), np.array([5.0])
        np.testing.assert_allclose(np.array(F(x, u)).ravel(), p.step(x, u, 10.0), rtol=1e-12)
        xs = ca.SX.sym("x", 2)
        assert isinstance(p.rhs_drift(xs), ca.SX)


def test_registry_and_bad_parameters():
    assert isinstance(make_process("coupled_tanks", PARAMS), CoupledTanks)
    with pytest.raises(ValueError, match="plant.model"):
        make_process("no_such_model", PARAMS)
    with pytest.raises(ValueError, match="plant.params.kp"):
        CoupledTanks(**{**PARAMS, "kp": -1.0})
    with pytest.raises(ValueError, match="discretisation"):
        CoupledTanks(discretisation="rk45", **PARAMS)
