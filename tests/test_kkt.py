"""ccmpc.control.kkt: the verified active-set Newton step, against closed forms and IPOPT."""

import casadi as ca
import numpy as np
import pytest

from ccmpc.control.kkt import ActiveSetNewton


def _qp(n=4, m=2, seed=0):
    rng = np.random.default_rng(seed)
    G = rng.normal(size=(n, n))
    Q = G @ G.T + n * np.eye(n)
    c, A, bvec = rng.normal(size=n), rng.normal(size=(m, n)), rng.normal(size=m)
    x, p = ca.SX.sym("x", n), ca.SX.sym("p", n)
    nlp = {"x": x, "p": p, "f": 0.5 * ca.bilin(ca.DM(Q), x, x) + ca.dot(ca.DM(c) + p, x),
           "g": ca.mtimes(ca.DM(A), x) - ca.DM(bvec)}
    return nlp, Q, c, A, bvec


def test_equality_qp_matches_the_closed_form_in_one_step():
    nlp, Q, c, A, bvec = _qp()
    n, m = Q.shape[0], A.shape[0]
    newton = ActiveSetNewton(nlp, -np.inf * np.ones(n), np.inf * np.ones(n), np.zeros(m),
                             np.zeros(m))
    p = np.array([0.1, -0.2, 0.3, 0.0])
    K = np.block([[Q, A.T], [A, np.zeros((m, m))]])
    sol = np.linalg.solve(K, np.concatenate([-(c + p), bvec]))
    res = newton.solve(np.zeros(n), np.zeros(n), np.zeros(m), p)
    assert res.success, res.reason
    assert res.iterations == 1  # Newton is exact on a quadratic
    np.testing.assert_allclose(res.w, sol[:n], atol=1e-10)
    np.testing.assert_allclose(res.lam_g, sol[n:], atol=1e-9)  # CasADi sign convention


def _box_problem():
    """min (x - a)^2 + (y - 1)^2 s.t. x + y <= 2, 0 <= x <= 5, y free; a = p."""
    w, a = ca.SX.sym("w", 2), ca.SX.sym("a")
    nlp = {"x": w, "p": a, "f": (w[0] - a) ** 2 + (w[1] - 1) ** 2, "g": w[0] + w[1]}
    return nlp, np.array([0.0, -np.inf]), np.array([5.0, np.inf]), [-np.inf], [2.0]


def test_active_set_update_adds_a_violated_constraint_and_frees_a_bound():
    nlp, lbw, ubw, lbg, ubg = _box_problem()
    newton = ActiveSetNewton(nlp, lbw, ubw, lbg, ubg)
    # previous solution for a = -1: x at its lower bound 0 (lam_x = -2), constraint inactive
    res = newton.solve([0.0, 1.0], [-2.0, 0.0], [0.0], [3.0])
    # for a = 3: x + y <= 2 is active, x = 2, y = 0, multiplier 2 (closed form)
    assert res.success, res.reason
    np.testing.assert_allclose(res.w, [2.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(res.lam_g, [2.0], atol=1e-8)
    np.testing.assert_allclose(res.lam_x, [0.0, 0.0], atol=1e-12)
    ip = ca.nlpsol("ip", "ipopt", nlp, {"ipopt.print_level": 0, "print_time": False,
                                        "ipopt.sb": "yes", "ipopt.tol": 1e-10})
    sol = ip(x0=[0, 0], lbx=lbw, ubx=ubw, lbg=lbg, ubg=ubg, p=3.0)
    np.testing.assert_allclose(res.w, np.array(sol["x"]).ravel(), atol=1e-7)
    np.testing.assert_allclose(res.f, float(sol["f"]), atol=1e-8)


@pytest.mark.parametrize("a, w, lam", [(3.0, [2.0, 0.0], 2.0), (0.5, [0.5, 1.0], 0.0)])
def test_a_row_named_active_starts_active_and_is_dropped_when_it_is_not(a, w, lam):
    """``active=[0]`` starts ``x + y <= 2`` active from a point whose multiplier says it is
    not (an MPC step after a relaxed one). Closed forms of ``min (x - a)^2 + (y - 1)^2``: for
    ``a = 3`` the row is active, ``(2, 0)`` with multiplier 2, found without an active-set
    update; for ``a = 0.5`` it is not, ``(0.5, 1)``: its multiplier on the row, -0.5, has the
    wrong sign and the update drops it."""
    nlp, lbw, ubw, lbg, ubg = _box_problem()
    newton = ActiveSetNewton(nlp, lbw, ubw, lbg, ubg)
    res = newton.solve([1.0, 0.5], [0.0, 0.0], [0.0], [a], active=[0])
    assert res.success, res.reason
    np.testing.assert_allclose(res.w, w, atol=1e-9)
    np.testing.assert_allclose(res.lam_g, [lam], atol=1e-8)
    if lam > 0:  # one Newton step on a quadratic with the right active set
        assert res.iterations == 1
        plain = newton.solve([1.0, 0.5], [0.0, 0.0], [0.0], [a])
        assert plain.success and plain.iterations == 2  # one more after the update


@pytest.mark.parametrize("a", [3.0, -3.0])
def test_a_variable_held_by_equal_bounds_takes_a_multiplier_of_either_sign(a):
    """``x`` held at 1 by ``lbw = ubw = 1`` (an input fixed, as on a relaxed MPC step): the
    multiplier of that bound is an equality's and may have either sign. Closed form of
    ``min (x - a)^2 + (y - x)^2``, ``x = 1``: ``y = 1``, ``lam_x = -2 (1 - a)``. Before, a negative
    multiplier was taken for a wrong-signed active bound and the solve was rejected."""
    w, p = ca.SX.sym("w", 2), ca.SX.sym("a")
    nlp = {"x": w, "p": p, "f": (w[0] - p) ** 2 + (w[1] - w[0]) ** 2, "g": w[1]}
    newton = ActiveSetNewton(nlp, [1.0, -np.inf], [1.0, np.inf], [-10.0], [10.0])
    res = newton.solve([1.0, 0.5], [0.0, 0.0], [0.0], [a])
    assert res.success, res.reason
    np.testing.assert_allclose(res.w, [1.0, 1.0], atol=1e-10)
    np.testing.assert_allclose(res.lam_x, [-2.0 * (1.0 - a), 0.0], atol=1e-9)


def test_a_saddle_point_is_rejected():
    """min -x^2 on [-1, 1] from x = 0.1 interior: Newton finds the stationary point x = 0, a
    maximum; second-order sufficiency fails, so the caller must use a general solver."""
    x, p = ca.SX.sym("x"), ca.SX.sym("p")
    newton = ActiveSetNewton({"x": x, "p": p, "f": -(x**2) + p * x, "g": ca.SX(0, 1)},
                             [-1.0], [1.0], np.zeros(0), np.zeros(0))
    res = newton.solve([0.1], [0.0], np.zeros(0), [0.0])
    assert not res.success
    assert "Hessian" in res.reason


@pytest.mark.parametrize("seed", range(5))
def test_random_nonlinear_problems_agree_with_ipopt(seed):
    """Smooth nonconvex objective, nonlinear constraints; Newton from IPOPT's solution for a
    perturbed parameter agrees with IPOPT warm-started there, when it accepts."""
    rng = np.random.default_rng(seed)
    n = 6
    w, p = ca.SX.sym("w", n), ca.SX.sym("p", n)
    Q = np.diag(rng.uniform(1, 3, n))
    f = 0.5 * ca.bilin(ca.DM(Q), w - p, w - p) + 0.1 * ca.sum1(ca.sin(w))
    g = ca.vertcat(ca.sumsqr(w) - 2.0, w[0] * w[1] + w[2], ca.sum1(w))
    nlp = {"x": w, "p": p, "f": f, "g": g}
    lbw, ubw = -np.ones(n), np.ones(n)
    lbg, ubg = np.array([-np.inf, 0.0, -0.5]), np.array([0.0, 0.0, 0.5])
    ip = ca.nlpsol("ip", "ipopt", nlp, {"ipopt.print_level": 0, "print_time": False,
                                        "ipopt.sb": "yes", "ipopt.tol": 1e-12,
                                        "ipopt.bound_relax_factor": 0.0})
    newton = ActiveSetNewton(nlp, lbw, ubw, lbg, ubg)
    p0 = rng.normal(size=n)
    s0 = ip(x0=np.zeros(n), lbx=lbw, ubx=ubw, lbg=lbg, ubg=ubg, p=p0)
    accepted = 0
    for _ in range(4):
        p1 = p0 + 0.05 * rng.normal(size=n)
        res = newton.solve(s0["x"], s0["lam_x"], s0["lam_g"], p1)
        s1 = ip(x0=s0["x"], lam_x0=s0["lam_x"], lam_g0=s0["lam_g"], lbx=lbw, ubx=ubw,
                lbg=lbg, ubg=ubg, p=p1)
        if res.success:
            accepted += 1
            np.testing.assert_allclose(res.w, np.array(s1["x"]).ravel(), atol=1e-6)
            np.testing.assert_allclose(res.lam_g, np.array(s1["lam_g"]).ravel(), atol=1e-5)
            gv = np.array(ca.Function("g", [w, p], [g])(res.w, p1)).ravel()
            assert np.all(gv <= ubg + 1e-8) and np.all(gv >= lbg - 1e-8)
        s0, p0 = s1, p1
    assert accepted >= 2


def test_large_problems_use_sparse_linear_algebra():
    n = 200
    w, p = ca.SX.sym("w", n), ca.SX.sym("p")
    nlp = {"x": w, "p": p, "f": ca.sumsqr(w - p), "g": w[1:] - w[:-1] - 0.01}
    newton = ActiveSetNewton(nlp, -np.inf * np.ones(n), np.inf * np.ones(n),
                             np.zeros(n - 1), np.zeros(n - 1))
    assert not newton.dense
    res = newton.solve(np.zeros(n), np.zeros(n), np.zeros(n - 1), [1.0])
    assert res.success, res.reason
    # closed form: w_i = c + 0.01 i with the mean equal to p
    i = np.arange(n)
    np.testing.assert_allclose(res.w, 1.0 + 0.01 * (i - i.mean()), atol=1e-10)
