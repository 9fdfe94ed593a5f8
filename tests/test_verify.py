"""Sampling-based verification (ccmpc.verify) against direct computation and known answers."""

import math
from types import SimpleNamespace

import casadi as ca
import numpy as np
import pytest
from broken_metric import broken_metric
from constant_metric import ConstantMetric

from ccmpc import codegen, verify
from ccmpc.geodesic import MultiStartDistance
from ccmpc.processes import CSTR, CoupledTanks
from ccmpc.verify.feasibility import NextDistance
from ccmpc.verify.input_search import (
    admissible_polytope,
    minimise_over_box,
    minimise_over_polytope,
)

REGION = [[0.5, 10.0], [0.5, 10.0]]
X_BOUNDS = [[0.0, 10.0], [0.0, 10.0]]
U_BOUNDS = [[0.0, 10.0]]

# A constant (W, L) for tau = 1, beta = 0.3 with Omega >= 1e-3 I at the four corners of the
# region, found offline with cvxpy (and re-checked in the test below). For the Euler tanks,
# A(x) = I + tau J(p, q) is affine in (p, q) = (1/sqrt(x1), 1/sqrt(x2)), and each corner of the
# region is a corner of the (p, q) box, so with constant W and L Omega is affine on that box and
# positive at its corners: positive definite on the whole region, for every u. A certified
# metric with a known answer.
W_CERT = [[6.09841965, -2.20209943], [-2.20209943, 1.95112898]]
L_CERT = [[-56.17247307, 4.68773337]]


class PolyMetric(ConstantMetric):
    """State-dependent stand-in: W = W0 + x2 W1 + x2^2 W2, L = L0 + x1 L1 (not certified)."""

    W1 = np.array([[0.2, 0.05], [0.05, 0.1]])
    W2 = np.array([[0.01, 0.0], [0.0, 0.02]])
    L1 = np.array([[0.5, -0.3]])

    def W(self, x):
        return self.W0 + x[1] * self.W1 + x[1] ** 2 * self.W2

    def L(self, x):
        return self.L0 + x[0] * self.L1

    def M(self, x):
        return np.linalg.inv(self.W(x))

    def K(self, x):
        return self.L(x) @ self.M(x)

    def W_casadi(self, x):
        return ca.DM(self.W0) + x[1] * ca.DM(self.W1) + x[1] ** 2 * ca.DM(self.W2)

    def M_casadi(self, x):
        return ca.inv(self.W_casadi(x))

    def K_casadi(self, x):
        return ca.mtimes(ca.DM(self.L0) + x[0] * ca.DM(self.L1), self.M_casadi(x))


class LinearController:
    """u = clip(u* + K (x - x*)): (ctl int taus) for a constant metric and gain."""

    def __init__(self, K, u_star, u_bounds):
        self.K, self.u_star, self.ub = np.asarray(K, float), u_star, np.asarray(u_bounds, float)

    def control(self, x, x_star):
        uu = self.u_star(x_star) + self.K @ (np.asarray(x) - x_star)
        u = np.clip(uu, self.ub[:, 0], self.ub[:, 1])
        return SimpleNamespace(u=u, u_unsat=uu, saturated=bool(np.any(u != uu)),
                               distance=float(np.linalg.norm(np.asarray(x) - x_star)))


SMALL = verify.Settings(grid=12, random=150, pairs=40, u_grid=41, seed=3, check_pairs=2)


@pytest.fixture(scope="module")
def tanks():
    return CoupledTanks()


def test_batch_jacobians_equal_process_jacobians(tanks):
    rng = np.random.default_rng(0)
    X = rng.uniform(0.5, 10.0, size=(4, 2))
    U = rng.uniform(0.0, 10.0, size=(4, 1))
    for disc, taus in (("euler", (1.0, 10.0)), ("exact", (1.0, 3.0))):
        p = CoupledTanks(discretisation=disc)
        for tau in taus:
            for method in ("closed_form", "casadi"):
                xn, A, B = verify.batch_dynamics(p, X, U, tau, method=method)
                for k in range(4):
                    np.testing.assert_allclose(xn[k], p.step(X[k], U[k], tau), rtol=1e-12)
                    np.testing.assert_allclose(A[k], p.A(X[k], tau, U[k]), rtol=1e-10,
                                               atol=1e-13)
                    np.testing.assert_allclose(B[k], p.B_jac(X[k], tau, U[k]), rtol=1e-10,
                                               atol=1e-13)
                    if disc == "euler":
                        np.testing.assert_allclose(A[k], p.A_euler(X[k], tau), rtol=1e-13)


def test_lmi_eigenvalues_agree_with_direct_per_point_computation(tanks):
    metric = PolyMetric(W_CERT, L_CERT)
    rng = np.random.default_rng(1)
    X = rng.uniform(0.5, 10.0, size=(6, 2))
    U = rng.uniform(0.0, 10.0, size=(6, 1))
    for tau in (1.0, 10.0):
        eig, Xn, _, _ = verify.lmi_min_eigenvalues(metric, tanks, X, U, tau, 0.3)
        for k in range(6):
            x, u = X[k], U[k]
            xp = tanks.step(x, u, tau)
            A, B = tanks.A(x, tau, u), tanks.B_jac(x, tau, u)
            W, L = metric.W(x), metric.L(x)
            G = A @ W + B @ L
            Om = np.block([[metric.W(xp), G], [G.T, 0.7 * W]])
            np.testing.assert_allclose(Xn[k], xp, rtol=1e-13)
            assert eig[k] == pytest.approx(np.linalg.eigvalsh(Om)[0], rel=1e-9, abs=1e-9)
    # the reported worst point is a real point whose direct Omega has that eigenvalue
    res = verify.check_lmi(metric, tanks, REGION, U_BOUNDS, SMALL)
    w = res.worst
    G = tanks.A(w["x"], 1.0, w["u"]) @ metric.W(w["x"]) + tanks.B_jac(w["x"], 1.0) @ metric.L(
        w["x"])
    Om = np.block([[metric.W(tanks.step(w["x"], w["u"], 1.0)), G], [G.T, 0.7 * metric.W(w["x"])]])
    assert w["min_eig"] == pytest.approx(np.linalg.eigvalsh(Om)[0], rel=1e-9)
    assert res.min_eig == pytest.approx(res.eig.min())
    assert res.numpy_casadi_max_diff < 1e-10
    assert res.n_points == 12 * 12 * 5 + 150


def test_certified_constant_metric_passes_on_true_model(tanks):
    metric = ConstantMetric(W_CERT, L_CERT)
    # the certificate itself: Omega >= ~1e-3 I at the corners of the (p, q) box
    for x1 in (0.5, 10.0):
        for x2 in (0.5, 10.0):
            G = tanks.A_euler(np.array([x1, x2]), 1.0) @ metric.W0 + tanks.B(1.0) @ metric.L0
            Om = np.block([[metric.W0, G], [G.T, 0.7 * metric.W0]])
            assert np.linalg.eigvalsh(Om)[0] > 9.9e-4
    res = verify.check_lmi(metric, tanks, REGION, U_BOUNDS, SMALL)
    assert res.fraction_pd == 1.0
    assert res.min_eig > 9.9e-4
    assert res.bounds["fraction_ok"] == 1.0
    assert res.bounds["min_eig_M"] == pytest.approx(metric.m_lo)


def test_broken_metric_is_flagged(tanks):
    metric = ConstantMetric(W_CERT, L_CERT)
    broken = broken_metric(metric, factor=5.0, axis=1)
    np.testing.assert_allclose(broken.W(np.ones(2)), np.diag([1, 5]) @ metric.W0 @ np.diag([1, 5]))
    np.testing.assert_allclose(broken.M(np.ones(2)) @ broken.W(np.ones(2)), np.eye(2), atol=1e-12)
    res = verify.check_lmi(broken, tanks, REGION, U_BOUNDS, SMALL)
    assert res.fraction_pd < 1.0 and res.min_eig < 0.0
    assert res.bounds["fraction_ok"] < 1.0  # its eigenvalues break the original's m_lo claim


def test_energy_derivative_in_u_matches_finite_difference(tanks):
    metric = PolyMetric(W_CERT, L_CERT)
    phi = NextDistance(metric, tanks, 10.0, 8)
    x, xs = np.array([3.0, 6.0]), np.array([5.0, 5.0])
    for u in (1.0, 4.5):
        _, g, _ = phi(x, u, xs)
        h = 1e-5
        fd = (phi(x, u + h, xs)[0] - phi(x, u - h, xs)[0]) / (2 * h)
        assert g == pytest.approx(fd, rel=1e-5)


@pytest.mark.parametrize("tau", [1.0, 10.0])
def test_feasibility_matches_closed_form_for_euclidean_metric(tanks, tau):
    # M = I: d is Euclidean and x+ = f(x) + B u is affine in u, so
    # argmin_u |x+ - x*| over [lo, hi] is clip(B^T (x* - f) / |B|^2, lo, hi), exactly.
    K = np.array([[-0.4, 0.1]])
    metric = ConstantMetric(np.eye(2), K, tau=tau, beta=0.3)
    ctrl = LinearController(K, tanks.equilibrium_input, U_BOUNDS)
    res = verify.check_feasibility(metric, tanks, REGION, U_BOUNDS, SMALL, x_bounds=X_BOUNDS,
                                   controller=ctrl)
    P = res.pairs
    X = np.c_[P["x1"], P["x2"]]
    Xs = np.c_[P["xs1"], P["xs2"]]
    B = tanks.B(tau)[:, 0]
    rate = math.sqrt(0.7)
    for k in range(X.shape[0]):
        f = tanks.f(X[k], tau)
        u_opt = float(np.clip(B @ (Xs[k] - f) / (B @ B), 0.0, 10.0))
        d_opt = float(np.linalg.norm(f + B * u_opt - Xs[k]))
        d0 = float(np.linalg.norm(X[k] - Xs[k]))
        assert P["d"][k] == pytest.approx(d0, rel=1e-9)
        assert P["u_min"][k] == pytest.approx(u_opt, abs=1e-5)
        assert P["d_next_min"][k] == pytest.approx(d_opt, rel=1e-8, abs=1e-10)
        assert bool(P["feasible"][k]) == (d_opt <= rate * d0)
        u_c = float(np.clip(tanks.equilibrium_input(Xs[k]) + K @ (X[k] - Xs[k]), 0.0, 10.0)[0])
        d_c = float(np.linalg.norm(f + B * u_c - Xs[k]))
        assert P["d_next_ctrl"][k] == pytest.approx(d_c, rel=1e-8, abs=1e-10)
    feasible = P["feasible"] == 1
    assert res.fraction_feasible == pytest.approx(feasible.mean())
    assert res.worst_margin == pytest.approx(np.min(rate * P["d"] - P["d_next_min"]))
    # the brute-force grid never beats the continuous search (it can only tie or lose)
    assert res.grid_check["n_pairs"] == 4
    assert res.grid_check["max_improvement"] <= 1e-9


def test_settings_from_config():
    s = verify.Settings.from_config({"grid": 20, "random": 200, "pairs": 100, "u_grid": 101,
                                     "seed": 4})
    assert (s.grid, s.random, s.pairs, s.u_grid, s.seed) == (20, 200, 100, 101, 4)
    assert verify.Settings.from_config(None) == verify.Settings()


@pytest.fixture(scope="module")
def real_metric(tanks):
    metrics = pytest.importorskip("ccmpc.synthesis.dccm")
    doc = metrics.synthesise(tanks, 1.0, 0.3, {"x": REGION},
                             {"W_degree": 2, "L_degree": 4, "margin": 1e-3})
    return metrics.Metric.from_dict(doc)


def test_real_metric_passes_on_true_model_and_its_mutation_fails(tanks, real_metric):
    assert real_metric.certified
    res = verify.check_lmi(real_metric, tanks, REGION, U_BOUNDS, SMALL)
    assert res.fraction_pd == 1.0 and res.min_eig > 0
    # the imposed Omega >= r I holds on the true model too, up to the certificate's accuracy
    assert res.min_eig >= 0.999 * real_metric.margin
    assert res.bounds["fraction_ok"] == 1.0
    assert res.numpy_casadi_max_diff < 1e-9
    bad = verify.check_lmi(broken_metric(real_metric), tanks, REGION, U_BOUNDS, SMALL)
    assert bad.fraction_pd < 1.0 and bad.min_eig < 0


def test_unsaturated_contraction_controller_contracts_for_certified_metric(tanks):
    # With the LMI true on the whole region for every u (constant certified metric: straight
    # geodesics stay in the convex region), the unsaturated law (ctl int taus) satisfies
    # (shrinking_Rdist) at every pair; only saturation can break it.
    pytest.importorskip("ccmpc.control.contraction")
    metric = ConstantMetric(W_CERT, L_CERT)
    res = verify.check_feasibility(metric, tanks, REGION, U_BOUNDS, SMALL, x_bounds=X_BOUNDS)
    ctrl = res.controller
    assert ctrl["available"]
    assert ctrl["fraction_unsaturated_law_feasible"] == 1.0
    assert ctrl["fraction_feasible_when_unsaturated"] in (None, 1.0)
    # feasibility of the constraint is at least that of the controller's input
    assert res.fraction_feasible >= ctrl["fraction_feasible"]
    assert np.all(res.pairs["d_next_min"] <= res.pairs["d_next_ctrl"] + 1e-9)


def test_admissible_inputs_keep_the_next_state_in_X(tanks):
    xb = np.array(X_BOUNDS)
    # tau = 10 from a low upper tank and a high lower tank: the Euler step drives x2 below 0
    x = np.array([0.6, 4.7])
    assert tanks.step(x, np.array([0.0]), 10.0)[1] < 0
    a, b = verify.admissible_inputs(tanks, x, 10.0, 0.0, 10.0, xb)
    assert a > b  # empty: no u keeps x+ in X
    # near a full upper tank the large inputs overflow it: the interval is cut at x1+ = 10
    x = np.array([9.5, 9.5])
    a, b = verify.admissible_inputs(tanks, x, 1.0, 0.0, 10.0, xb)
    assert a == 0.0 and b < 10.0
    assert tanks.step(x, np.array([b]), 1.0)[0] == pytest.approx(10.0)
    assert verify.admissible_inputs(CoupledTanks(discretisation="exact"), x, 1.0, 0.0, 10.0,
                                    xb) is None



class AsVector:
    """The scalar :class:`NextDistance` as the ``m >= 2`` searches take it: ``u``, the gradient
    and ``B`` as ``(1,)``, ``(1,)`` and ``(n, 1)`` arrays, the curvature as ``(1, 1)``."""

    def __init__(self, phi):
        self.phi = phi

    def __call__(self, x, u, x_star, fresh=False, hint=None):
        E, g, info = self.phi(x, float(np.asarray(u).ravel()[0]), x_star, fresh=fresh, hint=hint)
        return E, np.array([g]), {**info, "B": np.asarray(info["B"]).reshape(-1, 1)}

    def curvature(self, x_next, B):
        return np.atleast_2d(self.phi.curvature(x_next, B[:, 0]))


def test_scalar_search_agrees_with_the_box_search_on_the_same_pairs(tanks):
    """m = 1: the scalar search's table against the m >= 2 searches of
    ccmpc.verify.input_search run on the same pairs (a second code path), with a state-dependent
    metric, the contraction controller and state bounds cutting into U."""
    x_box = np.array([[0.0, 8.0], [0.0, 10.0]])
    metric = PolyMetric(W_CERT, L_CERT)
    res = verify.check_feasibility(metric, tanks, REGION, U_BOUNDS, SMALL, x_bounds=x_box)
    P = res.pairs
    assert list(P) == verify.PAIR_COLUMNS
    box = np.array(REGION)
    dist = MultiStartDistance(metric, 2, SMALL.geodesic_degree, box)
    phi = NextDistance(metric, tanks, 1.0, SMALL.geodesic_degree, box)
    lo, hi = np.array([0.0]), np.array([10.0])
    u_tol = 1e-4 * 10.0 / (SMALL.u_grid - 1)  # check_feasibility's stopping rule on u
    n_cut = 0
    for i in range(SMALL.pairs):
        x, xs = np.array([P["x1"][i], P["x2"][i]]), np.array([P["xs1"][i], P["xs2"][i]])
        r0 = dist.fresh(x, xs)
        # a converged geodesic's energy is stationary in the path: d to ~1e-10 relative
        assert P["d"][i] == pytest.approx(r0.distance, rel=1e-9)
        u0 = np.clip([P["u_ctrl"][i]], lo, hi)
        b = minimise_over_box(AsVector(phi), x, xs, lo, hi, u0, u_tol, SMALL.max_iter, hint=r0)
        # the minimum is stationary in u (or on the same bound): each search stops within
        # u_tol = 2.5e-5 of it, so d+ moves by O(u_tol^2) ~ 1e-10 relative; 1e-7 is loose
        assert P["d_next_min"][i] == pytest.approx(b["distance"], rel=1e-7), i
        # an argmin of a flat minimum is fixed only to the searches' stopping rules (u_tol
        # each), not to digits: 4 u_tol, 1e-5 of U's width
        assert P["u_min"][i] == pytest.approx(b["u"][0], abs=4 * u_tol), i
        # the state-bounded search: the interval of admissible_inputs against the LP/QP polytope
        poly = admissible_polytope(tanks, x, 1.0, lo, hi, x_box)
        assert bool(P["admissible"][i]) == poly.nonempty(), i
        if poly.nonempty() and not poly.contains(np.array([P["u_min"][i]])):
            n_cut += 1
            bx = minimise_over_polytope(AsVector(phi), x, xs, poly, np.array([P["u_min"][i]]),
                                        u_tol, SMALL.max_iter, hint=r0)
            assert P["d_next_min_in_X"][i] == pytest.approx(bx["distance"], rel=1e-7), i
        elif poly.nonempty():
            assert P["d_next_min_in_X"][i] == P["d_next_min"][i]
        else:
            assert P["d_next_min_in_X"][i] == np.inf
        # the controller's input, evaluated afresh (same stationarity argument as d)
        assert P["d_next_ctrl"][i] == pytest.approx(
            math.sqrt(phi(x, float(u0[0]), xs, fresh=True, hint=r0)[0]), rel=1e-9), i
    assert n_cut >= 1  # the interval-restricted search ran
    # the summaries are the table's own reductions (a few flops: to rounding)
    rate = math.sqrt(0.7)
    margin = rate * P["d"] - P["d_next_min"]
    tol = SMALL.feasibility_tol * np.maximum(1.0, P["d"])
    np.testing.assert_array_equal(P["feasible"], (margin >= -tol).astype(float))
    assert 0.0 < res.fraction_feasible < 1.0  # both outcomes occur on these pairs
    assert res.fraction_feasible == np.mean(P["feasible"])
    assert res.worst_margin == pytest.approx(margin.min(), rel=1e-12)
    adm = P["admissible"] == 1
    assert 0.0 < res.state_bounds["fraction_admissible"] == adm.mean() < 1.0
    assert res.state_bounds["worst_margin_in_X_admissible"] == pytest.approx(
        np.min(rate * P["d"][adm] - P["d_next_min_in_X"][adm]), rel=1e-12)
    # the grid never beats the continuous search beyond its stopping rule's O(u_tol^2)
    assert res.grid_check["max_improvement"] <= 1e-7 * np.nanmax(P["d_next_grid"])
    assert res.search["mean_solves_per_pair"] == np.mean(P["n_solves"])
    assert "u_grid_per_axis" not in res.grid_check and "pairs_not_at_kkt" not in res.search
    assert "method" not in res.state_bounds

# --- the CSTR: the verification is process-agnostic -----------------------------------------
CSTR_REGION = [[0.2, 0.8], [330.0, 370.0]]
CSTR_X_BOUNDS = [[0.0, 1.0], [300.0, 400.0]]
CSTR_U_BOUNDS = [[280.0, 320.0]]


@pytest.mark.parametrize("disc, taus", [("euler", (0.05, 0.25)), ("exact", (0.05,))])
def test_cstr_casadi_and_closed_form_jacobians_agree(disc, taus):
    p = CSTR(discretisation=disc)
    rng = np.random.default_rng(5)
    X = rng.uniform([0.2, 330.0], [0.8, 370.0], size=(6, 2))
    U = rng.uniform(280.0, 320.0, size=(6, 1))
    for tau in taus:
        cf = verify.batch_dynamics(p, X, U, tau, method="closed_form")
        cs = verify.batch_dynamics(p, X, U, tau, method="casadi")
        for a, b in zip(cf, cs, strict=True):
            np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(cf[0][2], p.step(X[2], U[2], tau), rtol=1e-12)


def test_cstr_sample_pairs_gives_equilibria_in_region_with_u_in_U():
    p = CSTR()
    X, Xs, Us = verify.sample_pairs(p, CSTR_REGION, CSTR_U_BOUNDS, 50,
                                    np.random.default_rng(0))
    assert X.shape == Xs.shape == (50, 2) and Us.shape == (50, 1)
    reg, ub = np.array(CSTR_REGION), np.array(CSTR_U_BOUNDS)
    assert np.all((X >= reg[:, 0]) & (X <= reg[:, 1]))
    assert np.all((Xs >= reg[:, 0] - 1e-12) & (Xs <= reg[:, 1] + 1e-12))
    assert np.all((Us >= ub[:, 0]) & (Us <= ub[:, 1]))
    for xs, us in zip(Xs, Us, strict=True):
        assert np.abs(p.rhs(xs, us)).max() < 1e-9 * max(1.0, np.abs(xs).max())
    # same seed, same pairs
    again = verify.sample_pairs(p, CSTR_REGION, CSTR_U_BOUNDS, 50, np.random.default_rng(0))
    np.testing.assert_array_equal(again[1], Xs)
    # too narrow an input box: no target has u* in U, a one-line error
    with pytest.raises(ValueError, match="u\\* in U"):
        verify.sample_pairs(p, CSTR_REGION, [[0.0, 1.0]], 5, np.random.default_rng(0))


def test_cstr_verify_runs_with_generic_columns_units_and_figure():
    p = CSTR()
    K = np.array([[-20.0, -1.0]])
    metric = ConstantMetric(np.diag([1e-2, 1.0]), K @ np.diag([1e-2, 1.0]), tau=0.05, beta=0.1)
    ctrl = LinearController(K, p.equilibrium_input, CSTR_U_BOUNDS)
    small = verify.Settings(grid=6, random=40, pairs=12, u_grid=21, seed=1, check_pairs=1,
                            check_geodesic_pairs=3)
    out = verify.verify(metric, p, CSTR_REGION, CSTR_X_BOUNDS, CSTR_U_BOUNDS, small,
                        controller=ctrl)
    feas = out["feasibility"]
    assert set(feas.pairs) == set(verify.pair_columns(2))
    assert feas.n_pairs == 12 and out["lmi"].n_points == 6 * 6 * 5 + 40
    assert set(out["verdict"]) >= {"lmi_holds", "constraint_always_feasible",
                                   "paper_claim_holds"}
    assert "true euler model" in out["findings"][0]
    # whether its distances ran compiled is part of the result (the artifact's JSON)
    assert set(out["compiled"]) == {"compiled", "compiled_reason"}
    assert out["compiled"]["compiled"] == (codegen.enabled()
                                           and not out["compiled"]["compiled_reason"])
    if feas.infeasible_nearest["n_infeasible"]:  # mixed units: per state, never "cm"
        assert "mol/L" in out["findings"][2] and "cm" not in out["findings"][2]
    frame = verify.pairs_frame(feas, 2)
    assert list(frame.columns) == verify.pair_columns(2)
    assert str(frame["feasible"].dtype) == "Int64"
    from ccmpc.report import verification_figure as figure

    fig = figure.verification_figure(out["lmi"], feas, p, 0.05, 0.1)
    ax = fig.axes[0]
    assert ax.get_xlabel() == "$c_A$ [mol/L]" and ax.get_ylabel() == "$T$ [K]"
    assert "min" in fig.get_suptitle()


def test_verification_records_distances_run_uncompiled(monkeypatch):
    """With compilation off (``CCMPC_CODEGEN=0``) the verification's result says so, with the
    functions and the reason: its artifact never passes a slow run off as a compiled one."""
    monkeypatch.setenv("CCMPC_CODEGEN", "0")
    p = CSTR()
    K = np.array([[-20.0, -1.0]])
    metric = ConstantMetric(np.diag([1e-2, 1.0]), K @ np.diag([1e-2, 1.0]), tau=0.05, beta=0.1)
    small = verify.Settings(grid=4, random=10, pairs=4, u_grid=11, seed=1, check_pairs=1,
                            check_geodesic_pairs=1)
    out = verify.verify(metric, p, CSTR_REGION, CSTR_X_BOUNDS, CSTR_U_BOUNDS, small)
    assert out["compiled"]["compiled"] is False
    reasons = out["compiled"]["compiled_reason"]
    assert reasons and all("CCMPC_CODEGEN=0" in r["reason"] for r in reasons)


def test_pair_columns_are_generic_in_n_and_m():
    cols = verify.pair_columns(3)
    assert cols[:6] == ["x1", "x2", "x3", "xs1", "xs2", "xs3"]
    assert {"x_next1", "x_next2", "x_next3"} <= set(cols)
    assert verify.pair_columns(2) == verify.PAIR_COLUMNS == verify.pair_columns(2, 1)
    inputs = ("u_star", "u_min", "u_ctrl", "u_ctrl_unsat", "u_grid_best")
    assert set(inputs) <= set(cols)
    # m >= 2: each input column becomes one per input, in place (u_star -> u_star1, u_star2)
    assert verify.pair_columns(3, 2) == [
        c for col in cols for c in ([f"{col}1", f"{col}2"] if col in inputs else [col])]
    with pytest.raises(ValueError, match="metric has n = 3"):
        verify.check_dimensions(SimpleNamespace(n=3, m=1, source="metric"), CSTR())
