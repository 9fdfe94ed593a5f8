"""The contraction controller (ccmpc.control.contraction) against closed forms and quadrature."""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest
from scipy.integrate import quad
from shear_metric import jac_phi, metric_shear, phi, phi_inv

from ccmpc.control.contraction import ContractionController, ControlResult

P = np.array([[2.0, 0.6], [0.6, 1.0]])
K_CONST = np.array([[-0.8, -0.3]])
U_BOUNDS = np.array([[0.0, 10.0]])


def metric_const(x):
    return ca.DM(P)


def u_star_tank(x_star: np.ndarray) -> np.ndarray:
    """Some smooth equilibrium-input map (the tank one is ~ sqrt(x1*))."""
    return np.array([1.5 * np.sqrt(x_star[0])])


def K_state(x: np.ndarray) -> np.ndarray:
    """A state-dependent (non-gradient) 2 x 2 gain."""
    return np.array(
        [[-1.0 - 0.1 * x[0] * x[1], np.sin(x[1])], [0.2 * x[0] ** 2, -np.exp(-0.1 * x[1])]]
    )


# Curved metric with a closed-form geodesic: tests/shear_metric.py.


def quad_vec(f, m: int) -> np.ndarray:
    """Component-wise scipy quad of a vector function on [0, 1]."""
    return np.array(
        [quad(lambda s, i=i: f(s)[i], 0.0, 1.0, epsabs=1e-13, epsrel=1e-13)[0] for i in range(m)]
    )


# --------------------------------------------------------------------------------------------
def test_constant_metric_constant_gain_closed_form() -> None:
    ctrl = ContractionController(
        M=metric_const, K=lambda x: K_CONST, u_star=u_star_tank, u_bounds=[[-100, 100]], n=2
    )
    rng = np.random.default_rng(0)
    for _ in range(10):
        x, x_star = rng.uniform(0.5, 10.0, size=(2, 2))
        res = ctrl.control(x, x_star)
        assert isinstance(res, ControlResult)
        expected = u_star_tank(x_star) + K_CONST @ (x - x_star)  # sign: K (x - x*)
        # gamma' = PD @ (path - x*): 9-term dot products, rows of |PD| summing to 2 D^2 = 128,
        # |x - x*| <= 9.5: rounding bound |K| 9 eps/2 128 |x - x*| ~ 1.3e-12 (was 1e-13)
        np.testing.assert_allclose(res.u_unsat, expected, rtol=1e-12, atol=2e-12)
        np.testing.assert_array_equal(res.u, res.u_unsat)
        assert not res.saturated
        assert res.distance == pytest.approx(np.sqrt((x - x_star) @ P @ (x - x_star)), rel=1e-12)


def test_constant_gain_exact_on_curved_geodesic() -> None:
    """For constant K the integral is K (x - x*) whatever the (curved) path."""
    K = np.array([[0.4, -1.3], [2.0, 0.1], [-0.5, 0.7]])
    ctrl = ContractionController(
        M=metric_shear,
        K=lambda x: K,
        u_star=np.zeros(3),
        u_bounds=np.full((3, 2), [-1e3, 1e3]),
        n=2,
    )
    x, x_star = np.array([9.0, 0.8]), np.array([1.0, 9.0])
    res = ctrl.control(x, x_star)
    assert res.geodesic.converged
    assert np.abs(res.geodesic.path[1:-1] - np.linspace(x_star, x, 9)[1:-1]).max() > 0.1  # curved
    np.testing.assert_allclose(res.u, K @ (x - x_star), rtol=1e-12, atol=1e-12)


def test_state_dependent_gain_straight_geodesic_vs_quad() -> None:
    """Constant metric: gamma(s) = x* + s (x - x*); compare with scipy quad of K(c) c'."""
    ctrl = ContractionController(
        M=metric_const,
        K=K_state,
        u_star=lambda xs: np.array([0.5, -0.5]),
        u_bounds=np.full((2, 2), [-1e3, 1e3]),
        n=2,
    )
    rng = np.random.default_rng(1)
    for _ in range(5):
        x, x_star = rng.uniform(0.5, 10.0, size=(2, 2))
        dx = x - x_star
        reference = quad_vec(lambda s, dx=dx, xs=x_star: K_state(xs + s * dx) @ dx, 2)
        res = ctrl.control(x, x_star)
        np.testing.assert_allclose(
            res.u_unsat, np.array([0.5, -0.5]) + reference, rtol=1e-8, atol=1e-8
        )
        # The reversed direction integrates the same gain along the reversed path.
        assert not np.allclose(ctrl.control(x_star, x).u_unsat, res.u_unsat)


def test_state_dependent_gain_curved_geodesic_vs_quad() -> None:
    """Curved metric with known geodesic gamma = phi^{-1}(line): scipy quad of K(gamma) gamma'."""
    ctrl = ContractionController(
        M=metric_shear, K=K_state, u_star=np.zeros(2), u_bounds=np.full((2, 2), [-1e4, 1e4]), n=2
    )
    x_star, x = np.array([2.0, 8.5]), np.array([8.0, 1.5])
    dp = phi(x) - phi(x_star)

    def integrand(s: float) -> np.ndarray:
        g = phi_inv(phi(x_star) + s * dp)
        return K_state(g) @ np.linalg.solve(jac_phi(g), dp)  # gamma' = J(gamma)^{-1} dp

    reference = quad_vec(integrand, 2)
    res = ctrl.control(x, x_star)
    np.testing.assert_allclose(res.u_unsat, reference, rtol=1e-6, atol=1e-6)
    assert res.distance == pytest.approx(np.linalg.norm(dp), rel=1e-6)


def test_gradient_gain_closed_form_on_curved_geodesic() -> None:
    """K = G J_phi is the Jacobian of G phi: the integral is G (phi(x) - phi(x*)) exactly."""
    G = np.array([[0.3, -0.7]])
    ctrl = ContractionController(
        M=metric_shear, K=lambda x: G @ jac_phi(x), u_star=[1.0], u_bounds=[[-50, 50]], n=2
    )
    x_star, x = np.array([5.0, 5.0]), np.array([7.5, 2.5])
    res = ctrl.control(x, x_star)
    np.testing.assert_allclose(res.u, 1.0 + G @ (phi(x) - phi(x_star)), rtol=1e-9, atol=1e-9)


def test_saturation_projects_and_flags() -> None:
    ctrl = ContractionController(
        M=metric_const,
        K=lambda x: np.array([[-3.0, -1.0]]),
        u_star=u_star_tank,
        u_bounds=U_BOUNDS,
        n=2,
    )
    x_star = np.array([5.0, 5.0])
    low = ctrl.control(np.array([9.5, 9.0]), x_star)  # far above target: u_unsat < 0
    assert low.saturated and low.u_unsat[0] < 0.0 and low.u[0] == 0.0
    high = ctrl.control(np.array([0.5, 0.6]), x_star)  # far below: u_unsat > 10
    assert high.saturated and high.u_unsat[0] > 10.0 and high.u[0] == 10.0
    inside = ctrl.control(np.array([5.2, 5.1]), x_star)
    assert not inside.saturated
    np.testing.assert_array_equal(inside.u, inside.u_unsat)
    for res in (low, high, inside):
        assert U_BOUNDS[0, 0] <= res.u[0] <= U_BOUNDS[0, 1]
    # Component-wise projection for m = 2.
    ctrl2 = ContractionController(
        M=metric_const,
        K=lambda x: np.array([[-3.0, 0.0], [0.0, 3.0]]),
        u_star=np.zeros(2),
        u_bounds=[[-1.0, 1.0], [-1.0, 1.0]],
        n=2,
    )
    res2 = ctrl2.control(np.array([1.0, 0.1]), np.zeros(2))
    np.testing.assert_allclose(res2.u_unsat, [-3.0, 0.3], atol=1e-12)
    np.testing.assert_allclose(res2.u, [-1.0, 0.3], atol=1e-12)
    assert res2.saturated


def test_at_target_gives_equilibrium_input() -> None:
    ctrl = ContractionController(
        M=metric_shear,
        K=K_state,
        u_star=lambda xs: np.array([xs[0], xs[1] ** 2]),
        u_bounds=np.full((2, 2), [-1e3, 1e3]),
        n=2,
    )
    x_star = np.array([3.0, 4.0])
    res = ctrl.control(x_star.copy(), x_star)
    np.testing.assert_array_equal(res.u, [3.0, 16.0])
    assert res.distance == 0.0 and not res.saturated


class _Metric:
    """Duck-typed metric object as produced by the metric-synthesis stage."""

    n = 2

    def M_casadi(self, x):
        return metric_shear(x)

    def K(self, x: np.ndarray) -> np.ndarray:
        return K_state(x)[:1]


def test_metric_object_matches_explicit_callables() -> None:
    obj = ContractionController(_Metric(), u_star_tank, U_BOUNDS)
    explicit = ContractionController(
        M=metric_shear, K=lambda x: K_state(x)[:1], u_star=u_star_tank, u_bounds=U_BOUNDS, n=2
    )
    x, x_star = np.array([4.0, 6.0]), np.array([5.0, 5.0])
    a, b = obj.control(x, x_star), explicit.control(x, x_star)
    np.testing.assert_allclose(a.u_unsat, b.u_unsat, rtol=1e-12)
    assert a.distance == pytest.approx(b.distance, rel=1e-12)


def test_invalid_configuration_and_input() -> None:
    with pytest.raises(ValueError, match="metric"):
        ContractionController(u_star=u_star_tank, u_bounds=U_BOUNDS, K=lambda x: K_CONST, n=2)
    with pytest.raises(ValueError, match="state dimension"):
        ContractionController(M=metric_const, K=lambda x: K_CONST, u_star=[0.0], u_bounds=U_BOUNDS)
    with pytest.raises(ValueError, match="u_bounds"):
        ContractionController(
            M=metric_const, K=lambda x: K_CONST, u_star=[0.0], u_bounds=[0.0, 10.0], n=2
        )
    with pytest.raises(ValueError, match="lower <= upper"):
        ContractionController(
            M=metric_const, K=lambda x: K_CONST, u_star=[0.0], u_bounds=[[10.0, 0.0]], n=2
        )
    ctrl = ContractionController(
        M=metric_const, K=lambda x: np.ones((2, 2)), u_star=[0.0], u_bounds=U_BOUNDS, n=2
    )
    with pytest.raises(ValueError, match="K"):
        ctrl.control(np.array([1.0, 2.0]), np.array([2.0, 1.0]))
    ctrl = ContractionController(
        M=metric_const, K=lambda x: K_CONST, u_star=[0.0, 1.0], u_bounds=U_BOUNDS, n=2
    )
    with pytest.raises(ValueError, match="u_star"):
        ctrl.control(np.array([1.0, 2.0]), np.array([2.0, 1.0]))
    with pytest.raises(ValueError, match="finite"):
        ctrl.control(np.array([np.nan, 2.0]), np.array([2.0, 1.0]))


class _Euclid:
    """A stand-in distance with a closed form (|x - y|), so the audit's counting is checked
    by hand."""

    degree = 0

    def reset(self):
        pass

    def distance(self, a, b):
        return float(np.linalg.norm(np.asarray(a) - np.asarray(b)))


def test_audit_counts_unsaturated_steps_of_an_unconstrained_controller():
    import pandas as pd

    from ccmpc.simulation.audit import audit

    # x2 = 0 throughout; distance to the target (0, 0) is |x1|; the input is 0..10
    x1 = [1.0, 0.8, 0.7, 0.6, 0.3, 0.2, 0.1]
    u = [5.0, 10.0, 5.0, 0.0, 5.0, 5.0, np.nan]  # saturated at k = 1 and k = 3
    target = [0, 0, 0, 0, 0, 1, 1]  # the target changes between k = 4 and 5
    n = len(x1)
    traj = pd.DataFrame({"t": np.arange(n, dtype=float), "x1": x1, "x2": 0.0, "ref_x1": 0.0,
                         "ref_x2": 0.0, "u": u, "status": "n/a", "slack": 0.0,
                         "relaxed": False, "fallback": False, "target_index": target})
    rate = math.sqrt(1 - 0.3)  # 0.8367
    aud = audit(traj, _Euclid(), 0.3, u_bounds=[[0.0, 10.0]])
    # eligible: k = 0 (0.8/1.0 held), 2 (0.6/0.7 = 0.857 fails), 5 (0.1/0.2 held); k = 4 is a
    # target change; k = 1 and 3 are saturated
    assert aud["basis"] == "unsaturated steps"
    assert (aud["eligible_steps"], aud["held_steps"], aud["saturated_steps"]) == (3, 2, 2)
    assert aud["audit_fraction"] == pytest.approx(2 / 3)
    assert aud["worst_ratio"] == pytest.approx(0.6 / 0.7) and aud["required_ratio"] == rate
    # an MPC's steps: the hard-constraint rule, whatever the input
    mpc = traj.assign(status="solved")
    aud = audit(mpc, _Euclid(), 0.3, u_bounds=[[0.0, 10.0]])
    assert aud["basis"] == "hard constraint" and aud["saturated_steps"] == 0
    assert (aud["eligible_steps"], aud["held_steps"]) == (5, 3)  # k = 0..3 and 5; 1 and 2 fail
