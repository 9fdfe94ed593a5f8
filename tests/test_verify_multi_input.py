"""Stage 2 with m >= 2 inputs and n >= 3 states: the input search against closed forms.

A linear 3-state, 2-input process with a constant metric ``M``: ``d`` is the ``M``-weighted
Euclidean norm (the region-boxed geodesic of a constant metric is the straight line) and
``x+ = f + B u`` is affine in ``u``, so ``min_u d(x+, x*)`` over the box ``U`` (and over the
polytope ``{u in U : x+ in X}``) is a convex QP, solved here independently by enumerating its
active sets. Then the quadruple tank end to end with a synthesised constant-W metric.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from typing import Any, ClassVar

import casadi as ca
import numpy as np
import pytest
from constant_metric import ConstantMetric

from ccmpc import verify
from ccmpc.processes import make_process
from ccmpc.processes.base import Process, Variable, is_casadi
from ccmpc.verify import input_search as search
from ccmpc.verify.feasibility import NextDistance

A_C = np.array([[-0.5, 0.2, 0.0], [0.1, -0.4, 0.2], [0.0, 0.3, -0.6]])
B_C = np.array([[1.0, 0.0], [0.5, 0.5], [0.0, 1.0]])  # the middle state couples both inputs
U_BOX = np.array([[0.0, 1.0], [0.0, 1.0]])
TAU = 1.0
# a constant metric, not diagonal (M = W^-1), with a gain for the stand-in's K
W0 = np.array([[1.0, 0.3, 0.1], [0.3, 0.8, -0.2], [0.1, -0.2, 1.5]])
L0 = np.array([[-0.4, 0.1, 0.0], [0.0, -0.2, -0.5]])


@dataclass
class Linear3(Process):
    """``x' = A_c x + B_c u``; equilibria ``x* = -A_c^-1 B_c u*`` for ``u*`` in ``U_BOX``."""

    name: ClassVar[str] = "test_linear3"
    n: ClassVar[int] = 3
    m: ClassVar[int] = 2
    states: ClassVar[tuple[Variable, ...]] = tuple(Variable(f"x{i + 1}", "state", "m")
                                                  for i in range(3))
    inputs: ClassVar[tuple[Variable, ...]] = (Variable("u1", "input", "N"),
                                              Variable("u2", "input", "N"))

    def rhs_drift(self, x: Any) -> Any:
        return ca.mtimes(ca.DM(A_C), x) if is_casadi(x) else A_C @ np.asarray(x, float)

    @property
    def B_c(self) -> np.ndarray:
        return B_C

    def rhs_batch(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        X = np.atleast_2d(np.asarray(X, float))
        return X @ A_C.T, np.broadcast_to(A_C, (X.shape[0], 3, 3)).copy()

    def sample_equilibria(self, region: np.ndarray, n: int,
                          rng: np.random.Generator) -> np.ndarray:
        U = rng.uniform(U_BOX[:, 0], U_BOX[:, 1], size=(4 * n, 2))
        X = -np.linalg.solve(A_C, B_C @ U.T).T
        ok = np.all((X >= region[:, 0]) & (X <= region[:, 1]), axis=1)
        return X[ok][:n]


# the equilibria's bounding box, widened: the region; state bounds X that cut into it (x+
# leaves X for every u at some pairs, and X cuts off the box optimum at others)
_EQ = -np.linalg.solve(A_C, B_C @ np.array(list(itertools.product(*U_BOX))).T).T
REGION = np.column_stack([_EQ.min(axis=0) - 1.0, _EQ.max(axis=0) + 1.0])
X_TIGHT = np.column_stack([_EQ.min(axis=0) - 0.3, 0.7 * _EQ.max(axis=0)])


def qp_by_active_sets(Q, q, G, h):
    """``min 1/2 u^T Q u + q^T u`` s.t. ``G u <= h`` (``Q`` positive definite) by enumerating
    the active sets of at most ``m`` rows: the one whose equality-constrained optimum is
    feasible with non-negative multipliers (None if the set is empty)."""
    m = Q.shape[0]
    for k in range(m + 1):
        for S in itertools.combinations(range(G.shape[0]), k):
            GS = G[list(S)]
            if k and np.linalg.matrix_rank(GS) < k:
                continue
            kkt = np.block([[Q, GS.T], [GS, np.zeros((k, k))]])
            sol = np.linalg.solve(kkt, np.concatenate([-q, h[list(S)]]))
            u, lam = sol[:m], sol[m:]
            if np.all(G @ u <= h + 1e-9) and np.all(lam >= -1e-9):
                return u
    return None


def closed_form(process, metric, x, xs, x_box=None):
    """``(u, d)`` minimising ``|f + B u - x*|_M`` over ``U`` (and ``f + B u in x_box``)."""
    f, B = process.f(x, TAU), process.B(TAU)
    c = f - xs
    M = metric.M0
    Q, q = 2 * B.T @ M @ B, 2 * B.T @ M @ c
    G = np.vstack([-np.eye(2), np.eye(2)])
    h = np.concatenate([-U_BOX[:, 0], U_BOX[:, 1]])
    if x_box is not None:
        G = np.vstack([G, B, -B])
        h = np.concatenate([h, x_box[:, 1] - f, f - x_box[:, 0]])
    u = qp_by_active_sets(Q, q, G, h)
    if u is None:
        return None, math.inf
    r = c + B @ u
    return u, math.sqrt(r @ M @ r)


@pytest.fixture(scope="module")
def linear():
    return Linear3(), ConstantMetric(W0, L0, TAU, 0.3, margin=0.0)


SETTINGS = verify.Settings(grid=5, random=50, pairs=30, u_grid=41, seed=2, check_pairs=2,
                           check_geodesic_pairs=3)


# --------------------------------------------------------------------------------------------
# pieces: the grid, the QP, the polytope
# --------------------------------------------------------------------------------------------
def test_grid_per_axis_and_snake_order():
    assert [search.grid_per_axis(g, 2) for g in (2, 4, 5, 11, 16, 17, 401)] == [
        2, 2, 3, 4, 4, 5, 21]
    assert search.grid_per_axis(400, 2) == 20 and search.grid_per_axis(27, 3) == 3
    for k, m in ((4, 2), (3, 3), (5, 1)):
        idx = search.snake_order(k, m)
        assert idx.shape == (k**m, m)
        assert len({tuple(r) for r in idx}) == k**m  # every grid point once
        steps = np.abs(np.diff(idx, axis=0))
        assert np.all(steps.sum(axis=1) == 1)  # neighbours: one step along one axis
    grid = search.tensor_grid(np.array([0.0, -1.0]), np.array([10.0, 1.0]), 3)
    np.testing.assert_array_equal(grid[:4], [[0, -1], [0, 0], [0, 1], [5, 1]])


def test_active_set_qp_matches_clarabel():
    cp = pytest.importorskip("cvxpy")
    rng = np.random.default_rng(0)
    for trial in range(20):
        m = 2 + trial % 3
        R = rng.normal(size=(m, m))
        H = R @ R.T + 0.1 * np.eye(m)
        c = rng.normal(size=m) * 3
        A = np.vstack([np.eye(m), -np.eye(m), rng.normal(size=(3, m))])
        b = np.concatenate([np.ones(m), np.ones(m), rng.uniform(0.0, 0.5, 3)])
        x, ok = search.active_set_qp(H, c, A, b, np.zeros(m))
        v = cp.Variable(m)
        prob = cp.Problem(cp.Minimize(0.5 * cp.quad_form(v, H) + c @ v), [A @ v <= b])
        prob.solve(solver=cp.CLARABEL, tol_gap_abs=1e-12, tol_gap_rel=1e-12, tol_feas=1e-12)
        assert ok
        assert np.all(A @ x <= b + 1e-12)
        np.testing.assert_allclose(x, v.value, atol=1e-6)
        assert 0.5 * x @ H @ x + c @ x <= prob.value + 1e-9


def test_admissible_polytope_emptiness_and_projection(linear):
    process, _ = linear
    lo, hi = U_BOX[:, 0], U_BOX[:, 1]
    x = _EQ.mean(axis=0)
    poly = search.admissible_polytope(process, x, TAU, lo, hi, X_TIGHT)
    assert poly.nonempty()
    uc, t = poly.centre()
    assert t > 0 and poly.contains(uc)
    xn = process.f(x, TAU) + process.B(TAU) @ uc
    assert np.all((xn >= X_TIGHT[:, 0]) & (xn <= X_TIGHT[:, 1]))
    # the projection of an outside point: the nearest point (scaled inputs), by enumeration
    v = np.array([1.7, -0.4])
    p = poly.project(v)
    w = hi - lo
    ref = qp_by_active_sets(2 * np.diag(1 / w**2), -2 * v / w**2,
                            *_rows(process, x, X_TIGHT))
    np.testing.assert_allclose(p, ref, atol=1e-9)
    # far below X: x+ leaves it for every u in U (an empty polytope)
    low = X_TIGHT[:, 0] - 5.0
    empty = search.admissible_polytope(process, low, TAU, lo, hi, X_TIGHT)
    assert not empty.nonempty() and not empty.contains(uc)
    assert search.admissible_polytope(Linear3(discretisation="exact"), x, TAU, lo, hi,
                                      X_TIGHT) is None


def _rows(process, x, x_box):
    f, B = process.f(x, TAU), process.B(TAU)
    G = np.vstack([-np.eye(2), np.eye(2), B, -B])
    h = np.concatenate([-U_BOX[:, 0], U_BOX[:, 1], x_box[:, 1] - f, f - x_box[:, 0]])
    return G, h


# --------------------------------------------------------------------------------------------
# (a), (b): the searches against the QP
# --------------------------------------------------------------------------------------------
def test_box_search_matches_the_box_qp_with_an_input_at_a_bound(linear):
    process, metric = linear
    phi = NextDistance(metric, process, TAU, 8, REGION)
    lo, hi = U_BOX[:, 0], U_BOX[:, 1]
    # x* = the equilibrium of u* = (0.5, 0.5); x chosen so that the optimum has u1 at its
    # upper bound and u2 free, both free, and both at bounds
    xs = -np.linalg.solve(A_C, B_C @ np.array([0.5, 0.5]))
    cases = [xs + np.array([-1.5, 0.0, 0.1]), xs + np.array([0.05, -0.02, 0.03]),
             xs + np.array([1.5, 1.5, 1.5])]
    pattern = []
    for x in cases:
        u_ref, d_ref = closed_form(process, metric, x, xs)
        res = search.minimise_over_box(phi, x, xs, lo, hi, [0.5, 0.5], 1e-7)
        np.testing.assert_allclose(res["u"], u_ref, atol=1e-6)
        assert res["distance"] == pytest.approx(d_ref, rel=1e-9, abs=1e-12)
        assert res["kkt"] and res["converged"]
        pattern.append(tuple(bool(np.isclose(v, lo[j]) or np.isclose(v, hi[j]))
                             for j, v in enumerate(u_ref)))
    assert (True, False) in pattern or (False, True) in pattern
    assert (False, False) in pattern and (True, True) in pattern


class StateMetric(ConstantMetric):
    """``W = W0 + 0.08 x1 I``: state dependent, curved geodesics (positive on the region)."""

    def W(self, x):
        return self.W0 + 0.08 * x[0] * np.eye(3)

    def M(self, x):
        return np.linalg.inv(self.W(x))

    def W_casadi(self, x):
        return ca.DM(self.W0) + 0.08 * x[0] * ca.DM.eye(3)

    def M_casadi(self, x):
        return ca.inv(self.W_casadi(x))


def test_gradient_and_search_with_a_state_dependent_metric(linear):
    """The envelope gradient (m-vector) against finite differences, and the quasi-Newton
    minimum against a fine grid, for a metric whose geodesics are not straight."""
    process, _ = linear
    metric = StateMetric(W0, L0, TAU, 0.3, margin=0.0)
    phi = NextDistance(metric, process, TAU, 8, REGION)
    xs = -np.linalg.solve(A_C, B_C @ np.array([0.3, 0.6]))
    x = xs + np.array([1.2, -0.8, 0.5])
    for u in (np.array([0.2, 0.7]), np.array([0.9, 0.1])):
        _, g, _ = phi(x, u, xs, fresh=True)
        h = 1e-6
        fd = [(phi(x, u + h * e, xs)[0] - phi(x, u - h * e, xs)[0]) / (2 * h) for e in np.eye(2)]
        np.testing.assert_allclose(g, fd, rtol=1e-5)
    grid = search.tensor_grid(U_BOX[:, 0], U_BOX[:, 1], 41)
    interior = 0
    for dx in ([1.2, -0.8, 0.5], [0.1, 0.05, -0.1], [-2.0, 1.0, 0.3]):  # bound, interior, bound
        x = xs + np.array(dx)
        res = search.minimise_over_box(phi, x, xs, U_BOX[:, 0], U_BOX[:, 1], [0.5, 0.5], 1e-7)
        assert res["kkt"] and res["n_evaluations"] < 20
        E = [phi(x, u, xs, fresh=k == 0)[0] for k, u in enumerate(grid)]
        assert res["energy"] <= min(E) + 1e-12
        interior += bool(np.all((res["u"] > 0) & (res["u"] < 1)))
    assert interior == 1

def test_check_feasibility_matches_the_qp_on_every_pair(linear):
    """(a) over the box U and (b) over {u in U : x+ in X}, for every sampled pair."""
    process, metric = linear
    res = verify.check_feasibility(metric, process, REGION, U_BOX, SETTINGS, x_bounds=X_TIGHT,
                                   controller=None)
    P = res.pairs
    assert {"u_min1", "u_min2", "u_star1", "u_grid_best2"} <= set(P) and "u_min" not in P
    X = np.column_stack([P[f"x{i + 1}"] for i in range(3)])
    Xs = np.column_stack([P[f"xs{i + 1}"] for i in range(3)])
    U = np.column_stack([P["u_min1"], P["u_min2"]])
    n_bound = n_restricted = n_empty = 0
    for k in range(X.shape[0]):
        dx = X[k] - Xs[k]
        assert P["d"][k] == pytest.approx(math.sqrt(dx @ metric.M0 @ dx), rel=1e-9)
        u_ref, d_ref = closed_form(process, metric, X[k], Xs[k])
        np.testing.assert_allclose(U[k], u_ref, atol=1e-5)
        assert P["d_next_min"][k] == pytest.approx(d_ref, rel=1e-8, abs=1e-10)
        n_bound += int(np.sum(np.isclose(u_ref, U_BOX[:, 0]) | np.isclose(u_ref, U_BOX[:, 1]))
                       == 1)
        u_x, d_x = closed_form(process, metric, X[k], Xs[k], X_TIGHT)
        assert bool(P["admissible"][k]) == (u_x is not None)
        if u_x is None:
            n_empty += 1
            assert P["d_next_min_in_X"][k] == math.inf
            continue
        assert P["d_next_min_in_X"][k] == pytest.approx(d_x, rel=1e-7, abs=1e-9)
        n_restricted += d_x > d_ref * (1 + 1e-6)
    assert n_bound > 0 and n_restricted > 0 and n_empty > 0
    assert res.grid_check["u_grid_per_axis"] == 7 and res.grid_check["n_inputs"] == 49
    assert res.grid_check["max_improvement"] <= 1e-9
    assert res.search["pairs_not_at_kkt"] == 0
    assert res.state_bounds["computed"] and "polytope" in res.state_bounds["method"]
    assert res.fraction_feasible == pytest.approx(np.mean(P["feasible"]))


def test_polytope_search_from_outside_start(linear):
    process, metric = linear
    phi = NextDistance(metric, process, TAU, 8, REGION)
    xs = -np.linalg.solve(A_C, B_C @ np.array([0.2, 0.9]))
    rng = np.random.default_rng(4)
    checked = 0
    for _ in range(40):
        x = rng.uniform(X_TIGHT[:, 0], X_TIGHT[:, 1])
        poly = search.admissible_polytope(process, x, TAU, U_BOX[:, 0], U_BOX[:, 1], X_TIGHT)
        u_x, d_x = closed_form(process, metric, x, xs, X_TIGHT)
        assert poly.nonempty() == (u_x is not None)
        if u_x is None:
            continue
        res = search.minimise_over_polytope(phi, x, xs, poly, [1.0, 0.0], 1e-8)
        assert poly.contains(res["u"])
        assert res["distance"] == pytest.approx(d_x, rel=1e-7, abs=1e-9)
        checked += 1
    assert checked > 10


# --------------------------------------------------------------------------------------------
# n >= 3: the grid limits
# --------------------------------------------------------------------------------------------
def test_lmi_grid_too_large_is_one_line():
    from ccmpc.verify.lmi import sample_lmi_points

    s = verify.Settings(grid=60)
    with pytest.raises(ValueError, match=r"^verification\.grid: 60\^4 states x 5\^2 inputs = "
                                         r"3\.2e8 points; at most 2e6$"):
        sample_lmi_points(np.tile([0.0, 1.0], (4, 1)), U_BOX, s, np.random.default_rng(0))
    assert verify.check_grid_size(80, 2, 5, 1) == 32000
    assert verify.check_grid_size(6, 4, 5, 2) == 32400


# --------------------------------------------------------------------------------------------
# (c): the quadruple tank end to end
# --------------------------------------------------------------------------------------------
QT_REGION = np.array([[5.0, 20.0], [5.0, 20.0], [0.5, 12.0], [0.5, 12.0]])
QT_U = np.array([[0.0, 10.0], [0.0, 10.0]])


@pytest.fixture(scope="module")
def quadtank_metric():
    """A constant-W metric of the minimum-phase quadruple tank, tau = 10 s, beta = 0.1."""
    from ccmpc.synthesis import dccm
    from ccmpc.synthesis.metric import Metric

    p = make_process("quadtank", {}, "euler")
    doc = dccm.synthesise(p, 10.0, 0.1, {"x": QT_REGION.tolist()},
                          {"W_degree": 0, "L_degree": 2, "margin": 1.0e-3, "check_grid": 5,
                           "bounds_grid": 11})
    assert doc["status"] == "optimal", doc["reason"]
    return p, Metric.from_dict(doc)


def test_quadtank_verification_end_to_end(quadtank_metric):
    from ccmpc.report import verification_figure as figure

    p, met = quadtank_metric
    small = verify.Settings(grid=4, random=40, pairs=12, u_grid=11, seed=1, check_pairs=2,
                            check_geodesic_pairs=3)
    out = verify.verify(met, p, QT_REGION, QT_REGION, QT_U, small)  # X = the region: tight
    feas = out["feasibility"]
    P = feas.pairs
    cols = verify.pair_columns(4, 2)
    assert list(P) == cols and set(verify.pairs_frame(feas, 4, 2).columns) == set(cols)
    for prefix in ("u_star", "u_min", "u_ctrl", "u_ctrl_unsat", "u_grid_best"):
        assert prefix not in P and {f"{prefix}1", f"{prefix}2"} <= set(P)
    U = np.column_stack([P["u_min1"], P["u_min2"]])
    assert np.all((U >= QT_U[:, 0]) & (U <= QT_U[:, 1]))
    assert feas.grid_check["u_grid_per_axis"] == 4 and feas.grid_check["n_pairs"] == 4
    assert abs(feas.grid_check["max_improvement"]) <= 1e-9
    assert feas.controller["available"]
    assert np.all(P["d_next_min"] <= P["d_next_ctrl"] + 1e-9)  # the controller is one input
    fractions = [feas.fraction_feasible, feas.state_bounds["fraction_admissible"],
                 feas.state_bounds["fraction_feasible_in_X"], feas.controller["fraction_feasible"],
                 feas.fraction_next_in_bounds]
    assert all(0.0 <= f <= 1.0 for f in fractions)
    # constant M and control-affine: the searches are QPs here too
    M = met.M(QT_REGION.mean(axis=1))
    f_all = [p.f(np.array([P[f"x{i + 1}"][k] for i in range(4)]), 10.0) for k in range(12)]
    B = p.B(10.0)
    for k in range(12):
        xs = np.array([P[f"xs{i + 1}"][k] for i in range(4)])
        c = f_all[k] - xs
        G = np.vstack([-np.eye(2), np.eye(2)])
        h = np.concatenate([-QT_U[:, 0], QT_U[:, 1]])
        u = qp_by_active_sets(2 * B.T @ M @ B, 2 * B.T @ M @ c, G, h)
        r = c + B @ u
        assert P["d_next_min"][k] == pytest.approx(math.sqrt(r @ M @ r), rel=1e-8)
        G = np.vstack([G, B, -B])
        h = np.concatenate([h, QT_REGION[:, 1] - f_all[k], f_all[k] - QT_REGION[:, 0]])
        u = qp_by_active_sets(2 * B.T @ M @ B, 2 * B.T @ M @ c, G, h)
        assert bool(P["admissible"][k]) == (u is not None)
        if u is not None:
            r = c + B @ u
            assert P["d_next_min_in_X"][k] == pytest.approx(math.sqrt(r @ M @ r), rel=1e-7)
    assert out["lmi"].n_points == 4**4 * 5**2 + 40
    fig = figure.verification_figure(out["lmi"], feas, p, 10.0, 0.1)
    labels = [(ax.get_xlabel(), ax.get_ylabel()) for ax in fig.axes if ax.get_xlabel()]
    assert ("$h_{1}$ [cm]", "$h_{2}$ [cm]") in labels and ("$h_{3}$ [cm]", "$h_{4}$ [cm]") in labels
    assert figure.state_pairs(4) == [(0, 1), (2, 3)] and figure.state_pairs(3) == [(0, 1), (1, 2)]
    assert figure.state_pairs(2) == [(0, 1)]
