"""Edge paths of the model-error margin of the MPC's first constraint and the Newton budget of
the verified KKT step, each against a value computed here independently.

The margin cases use the linear process of ``tests/test_model_error.py`` (Euler model
``x+ = x + tau (A x + B u)``, target ``x* = 0`` with ``u* = 0``) and a constant metric ``P``, so
every distance has the closed form ``d(x, y) = |x - y|_P = sqrt((x - y)^T P (x - y))`` (the
geodesics are straight lines inside the convex region). The model-error bound is written by
hand in the layout of :func:`ccmpc.synthesis.model_error.model_error_bound`, with
``Gamma_x = 0.1`` and ``Gamma_u = 0.3`` in every bounded cell (``kappa = 1`` and an interval
enclosure of ``G`` so wide that the directional bound never undercuts ``h_x``), so the margin
the MPC must use is known exactly.
"""

from __future__ import annotations

import copy
import math

import casadi as ca
import numpy as np
import pytest
from constant_metric import ConstantMetric as WLMetric
from scipy.optimize import brentq
from test_model_error import A_LIN, B_LIN, REGION, Linear
from test_model_error import ConstantMetric as PMetric

import ccmpc.control.kkt as kkt
import ccmpc.control.mpc as mpc_module
from ccmpc.control.kkt import ActiveSetNewton
from ccmpc.control.mpc import ImplicitContractionMPC
from ccmpc.control.result import Segment
from ccmpc.control.settings import MarginSettings, MPCSettings
from ccmpc.synthesis.model_error import ModelErrorBound, model_error_bound

P = np.array([[2.0, 0.3], [0.3, 1.0]])
TAU, BETA = 1.0, 0.3
BETA_C = 0.6  # margin.constraint_beta: the rate demanded of the plant, not the segment's 0.3
RATE_C = math.sqrt(1.0 - BETA_C)
GX, GU = 0.1, 0.3  # the hand bound's Gamma_x, Gamma_u in every bounded cell
U_BOX = np.array([[-0.3, 0.3]])
X_STAR = np.zeros(2)  # an equilibrium with u* = 0
CELLS = 4  # 4 x 4 cells of width 1 on [-2, 2]^2; cell (i, j) is entry 4 i + j (C order)

RELAXED_X = np.array([-1.1, -0.2])  # no u in U meets the tightened constraint
FEASIBLE_X = np.array([0.3, -0.1])  # some u does, u* does not: the tightened row is active
NULL_X = np.array([-1.5, -1.5])  # in cell (0, 0), nulled below
NULL_CELLS = (0, 7)  # cells (0, 0) and (1, 3): x1 in [-1, 0), x2 in [1, 2]


def _dist(e: np.ndarray) -> np.ndarray:
    """The constant metric's distance to ``x*``, closed form: ``sqrt(e^T P e)``."""
    return np.sqrt(np.einsum("...i,ij,...j->...", e, P, e))


def _model_step(x: np.ndarray, u: np.ndarray) -> np.ndarray:
    """The Euler model, by hand: ``x + tau (A x + B u)`` for a batch of scalar inputs ``u``."""
    u = np.atleast_1d(np.asarray(u, float))
    return x + TAU * (A_LIN @ x) + TAU * np.outer(u, B_LIN[:, 0])


def _over_u(x: np.ndarray, k: int = 20001) -> dict:
    """Over a dense grid of ``U``: the least tightened value ``d(F(x, u)) + Gamma_u |u - u*|``
    lowered by its Lipschitz constant (``|P^1/2 B| tau + Gamma_u``) times half the spacing, a
    lower bound over all of ``U`` (the function is convex, the bound holds regardless); the
    least untightened ``d(F(x, u))``; both at ``u = u*``; and ``d_0``."""
    ug = np.linspace(U_BOX[0, 0], U_BOX[0, 1], k)
    d1 = _dist(_model_step(x, ug) - X_STAR)
    tight = d1 + GU * np.abs(ug)
    lip = math.sqrt(B_LIN[:, 0] @ P @ B_LIN[:, 0]) * TAU + GU
    h = (U_BOX[0, 1] - U_BOX[0, 0]) / (k - 1)
    d_star = float(_dist(_model_step(x, 0.0)[0] - X_STAR))
    return {"tight_lower": float(tight.min()) - lip * h / 2, "tight_min": float(tight.min()),
            "plain_min": float(d1.min()), "at_u_star": d_star, "d0": float(_dist(x - X_STAR))}


def _hand_doc(null: tuple[int, ...] = (), path_form: bool = False) -> dict:
    """A stored bound in :func:`model_error_bound`'s layout: ``Gamma_x = 0.1``, ``Gamma_u = 0.3``
    in every cell, each cell in ``null`` written as the synthesis writes a cell without a
    finite bound (every per-cell entry ``null``, counted in ``unbounded_cells``)."""
    C = CELLS * CELLS
    doc = {"tau": TAU, "beta": BETA, "lipschitz_factor": 2.0, "region": REGION.tolist(),
           "cells": [CELLS, CELLS], "gamma_x": [GX] * C, "gamma_u": [[GU]] * C,
           "h_x": [GX] * C, "h_u": [[GU]] * C, "error_abs": [[0.01, 0.01]] * C,
           "G_lo": [[-10.0] * 4] * C, "G_hi": [[10.0] * 4] * C, "kappa": [[1.0]],
           "w_states": [], "disturbance_gain": 1.0, "disturbance_scale": [2.0, 2.0]}
    if path_form:  # G does not move with u (a linear process)
        doc["G_u_lo"], doc["G_u_hi"] = [[[0.0] * 4]] * C, [[[0.0] * 4]] * C
    per_cell = [k for k, v in doc.items() if isinstance(v, list) and len(v) == C]
    doc = copy.deepcopy(doc)
    for k in null:
        for key in per_cell:
            doc[key][k] = None
    doc["unbounded_cells"] = len(null)
    return doc


def _mpc(bound: ModelErrorBound | None, *, margin: bool = True, newton: bool = True,
         nlp_solver: str = "auto", u_box: np.ndarray = U_BOX) -> ImplicitContractionMPC:
    settings = MPCSettings(newton=newton, nlp_solver=nlp_solver,
                           margin=MarginSettings(enabled=margin, constraint_beta=BETA_C))
    met = PMetric(P, TAU, BETA)
    return ImplicitContractionMPC(Linear(discretisation="euler"),
                                  [Segment(TAU, 1, BETA, met), Segment(TAU, 2, BETA, met)],
                                  REGION, u_box, path_bounds=REGION, settings=settings,
                                  model_error=bound)


# ---- 1. the relaxed margin step and the met one ---------------------------------------------
def test_the_cases_are_what_they_claim():
    """The states of the margin tests, checked on a dense grid of ``U`` (20001 points, the
    closed-form distance, a Lipschitz lower bound between points): at ``RELAXED_X`` no ``u``
    meets ``d(F(x, u)) + 0.3 |u| <= (sqrt(1 - 0.6) - 0.1) d_0`` but some ``u`` meets the
    model's own ``d(F(x, u)) <= sqrt(0.4) d_0``, which ``u* = 0`` violates (so the relaxed
    constraint is active); at ``FEASIBLE_X`` some ``u`` meets the tightened one and ``u*`` does
    not (so it is active); at ``NULL_X`` the model's own constraint is met by some ``u``, not
    by ``u*``. The path from ``FEASIBLE_X`` to ``x*`` avoids ``NULL_CELLS``."""
    r = _over_u(RELAXED_X)
    assert r["tight_lower"] > (RATE_C - GX) * r["d0"] * (1 + 1e-3), r
    assert r["plain_min"] < RATE_C * r["d0"] * (1 - 1e-2) < r["at_u_star"] * (1 - 1e-2), r
    f = _over_u(FEASIBLE_X)
    assert f["tight_min"] < (RATE_C - GX) * f["d0"] * (1 - 1e-2), f
    assert f["at_u_star"] > (RATE_C - GX) * f["d0"] * (1 + 1e-2), f
    z = _over_u(NULL_X)
    assert z["plain_min"] < RATE_C * z["d0"] * (1 - 1e-2) < z["at_u_star"], z
    cells = [int(np.floor(p[0] + 2)) * CELLS + int(np.floor(p[1] + 2))
             for p in np.linspace(FEASIBLE_X, X_STAR, 201)]
    assert not set(cells) & set(NULL_CELLS)


def test_no_input_meets_the_tightened_constraint_the_step_is_relaxed_to_the_models_own():
    """``RELAXED_X`` (d_0 = 1.61): the grid shows no ``u`` in ``U`` meets the tightened
    constraint. The MPC marks the step relaxed, drops ``Gamma_u`` and bounds the step by
    ``a = sqrt(1 - beta_c) d_0`` with ``d_0`` the closed-form ``|x - x*|_P``; the applied input's
    model step (by hand) meets ``d(x_1, x*) <= sqrt(0.4) d_0`` with the closed-form distance, and
    meets it with equality (``u* = 0`` violates it, the cost ``u^2`` pushes towards ``u*``), to
    the Newton step's primal tolerance."""
    mpc = _mpc(ModelErrorBound(_hand_doc()))
    res = mpc.solve(RELAXED_X, X_STAR)
    d0 = float(_dist(RELAXED_X - X_STAR))
    assert res.relaxed and res.status == "relaxed"
    assert res.distance0 == pytest.approx(d0, rel=1e-12)
    assert res.margin["gamma_x"] == pytest.approx(GX, rel=1e-12)  # the lookup: the hand value
    assert res.margin["a"] == pytest.approx(RATE_C * d0, rel=1e-12)
    assert res.margin["gamma_u"] == [0.0] and res.margin["du_term"] == 0.0
    assert U_BOX[0, 0] <= res.u[0] <= U_BOX[0, 1]
    d1 = float(_dist(_model_step(RELAXED_X, res.u[0])[0] - X_STAR))
    assert d1 <= RATE_C * d0 * (1 + 1e-9)
    assert d1 == pytest.approx(RATE_C * d0, rel=1e-7)  # active
    assert d1 + GU * abs(res.u[0]) > (RATE_C - GX) * d0  # the tightened one cannot hold
    assert mpc.margin_log == [res.margin]


def test_a_met_tightened_constraint_holds_at_the_solution_and_is_not_relaxed():
    """``FEASIBLE_X`` (d_0 = 0.415): the grid shows an input meeting the tightened constraint.
    The step is not relaxed, its margin is the hand bound's (``Gamma_x = 0.1``,
    ``Gamma_u = 0.3``, ``a = (sqrt(0.4) - 0.1) d_0``) and at the applied input the closed-form
    ``d(x_1, x*) + 0.3 |u - u*| <= a``; active, within the smoothing of ``|u - u*|``
    (``MARGIN_SMOOTHING = 1e-3`` of ``a``)."""
    mpc = _mpc(ModelErrorBound(_hand_doc()))
    res = mpc.solve(FEASIBLE_X, X_STAR)
    d0 = float(_dist(FEASIBLE_X - X_STAR))
    a = (RATE_C - GX) * d0
    assert res.status == "solved" and not res.relaxed
    assert res.margin["gamma_x"] == pytest.approx(GX, rel=1e-12)
    assert res.margin["gamma_u"] == pytest.approx([GU], rel=1e-12)
    assert res.margin["a"] == pytest.approx(a, rel=1e-12)
    u = res.u[0]
    lhs = float(_dist(_model_step(FEASIBLE_X, u)[0] - X_STAR)) + GU * abs(u)
    assert lhs <= a * (1 + 1e-9)
    assert lhs >= a * (1 - 1.5 * mpc_module.MARGIN_SMOOTHING)
    assert res.margin["du_term"] == pytest.approx(GU * abs(u), rel=1e-12)


# ---- 2. a margin without a bound -------------------------------------------------------------
def test_a_margin_without_a_bound_is_one_line_naming_the_field():
    """The MPC's documented requirement (``model_error`` is "needed with
    ``settings.margin.enabled``"): the exact one-line error, and without the margin no bound is
    needed and no margin is reported."""
    with pytest.raises(ValueError) as err:
        _mpc(None)
    assert str(err.value) == ("mpc.margin: the first segment's metric carries no model-error "
                              "bound (model_error) to tighten its constraint with")
    res = _mpc(None, margin=False).solve(FEASIBLE_X, X_STAR)
    assert res.success and res.margin is None


def test_a_study_run_with_a_margin_and_a_metric_without_model_error_names_the_file(
        paper_config):
    """A run's policy (``ccmpc.simulation.case.build_policy``) from a metric whose artifact has
    no ``model_error``: the exact one-line error naming the metric's file; with the margin off
    the same metric builds the MPC."""
    from ccmpc.simulation.case import CaseSettings, build_policy

    cfg = copy.deepcopy(paper_config)
    cfg["mpc"]["margin"] = {"enabled": True}
    metric = WLMetric(np.eye(2), [[0.0, 0.0]], tau=1.0, beta=0.3)
    metric.source, metric.doc = "metrics/m.json", {}
    spec = {"controller": "mpc", "segments": [{"tau": 1.0, "N": 1, "beta": 0.3}]}
    with pytest.raises(ValueError) as err:
        build_policy(spec, CaseSettings.from_config(cfg), [metric])
    assert str(err.value) == ("metrics/m.json: mpc.margin needs the metric's model_error bound "
                              "(synthesise the metric again)")
    cfg["mpc"]["margin"] = {"enabled": False}
    assert build_policy(spec, CaseSettings.from_config(cfg), [metric]).mpc.margin is False


# ---- 3. cells without a finite bound ---------------------------------------------------------
def test_a_null_cell_reads_as_no_finite_bound():
    """The hand bound has the synthesis output's layout (keys and per-cell nesting of a real
    :func:`model_error_bound` document). Its two null cells load as ``inf`` (exactly
    ``unbounded_cells`` of them); the stored bound for a state in a null cell is
    ``(inf, [inf])``, in a bounded one the hand values; a path through a null cell has the
    bound ``inf``, a path avoiding them ``0.1 L + 0.3 |du|``."""
    real = model_error_bound(PMetric(P, TAU, BETA), Linear(discretisation="euler"),
                             Linear(discretisation="exact"), REGION, U_BOX, cells=2)
    doc = _hand_doc(NULL_CELLS, path_form=True)
    assert set(doc) <= set(real)
    for key in doc:
        if isinstance(doc[key], list) and len(doc[key]) == CELLS * CELLS:
            assert np.ndim(real[key]) == np.ndim([v for v in doc[key] if v is not None]), key
    bound = ModelErrorBound(doc, "hand.json")
    assert np.isinf(bound.gamma_x).sum() == doc["unbounded_cells"] == 2
    assert np.isinf(bound.gamma_u).sum() == 2
    gx, gu = bound.gammas(NULL_X[None])
    assert gx == math.inf and gu.tolist() == [math.inf]
    gx, gu = bound.gammas(np.array([[-0.5, 1.5]]))  # cell (1, 3), nulled
    assert gx == math.inf and gu[0] == math.inf
    gx, gu = bound.gammas(FEASIBLE_X[None])
    assert (gx, gu.tolist()) == (GX, [GU])
    through = np.linspace(X_STAR, NULL_X, 65)
    assert bound.bound(through, 1.0, [0.1]) == math.inf
    clear = np.linspace(X_STAR, FEASIBLE_X, 65)
    L = float(_dist(FEASIBLE_X - X_STAR))
    assert bound.bound(clear, L, [0.2]) == pytest.approx(GX * L + GU * 0.2, rel=1e-12)


def test_null_cells_elsewhere_leave_the_margin_alone():
    """With two null cells away from the path (``FEASIBLE_X`` to ``x*``), the margin is the
    bounded cells' exactly, as without null cells: ``Gamma_x = 0.1``, ``a = (sqrt(0.4) - 0.1)
    d_0``, not relaxed, the same input."""
    ref = _mpc(ModelErrorBound(_hand_doc())).solve(FEASIBLE_X, X_STAR)
    res = _mpc(ModelErrorBound(_hand_doc(NULL_CELLS))).solve(FEASIBLE_X, X_STAR)
    d0 = float(_dist(FEASIBLE_X - X_STAR))
    assert res.status == "solved" and not res.relaxed
    assert res.margin["gamma_x"] == pytest.approx(GX, rel=1e-12)
    assert res.margin["a"] == pytest.approx((RATE_C - GX) * d0, rel=1e-12)
    assert res.u[0] == pytest.approx(ref.u[0], abs=1e-12)


def test_the_mpcs_lookup_through_a_null_cell_is_no_finite_bound():
    """The lookup the MPC makes (:meth:`ModelErrorBound.gammas` with the metric and the box of
    next states, as in ``_set_margin``) along a path through a null cell: no finite bound,
    ``Gamma_x = inf`` as the stored bound itself says (not NaN)."""
    bound = ModelErrorBound(_hand_doc(NULL_CELLS))
    model = Linear(discretisation="euler")
    w_box = bound.next_box(NULL_X, model, TAU, U_BOX)
    path = np.linspace(NULL_X, X_STAR, 65)
    gx, gu = bound.gammas(path, PMetric(P, TAU, BETA).M, w_box,
                          length=float(_dist(NULL_X - X_STAR)))
    assert gx == math.inf and gu[0] == math.inf


@pytest.mark.parametrize("form", ["cells", "path"])
def test_a_step_whose_path_crosses_a_null_cell_is_relaxed(form):
    """``NULL_X`` lies in a null cell: no margin can be certified, so by docs/model_error.md
    the step is relaxed and keeps the model's own constraint: ``a = sqrt(0.4) d_0`` and the
    applied step (by hand) meets ``d(x_1, x*) <= sqrt(0.4) d_0`` (closed form; the grid shows
    an input in ``U`` that does)."""
    kw = ({"model": Linear(discretisation="euler"), "plant": Linear(discretisation="exact")}
          if form == "path" else {})
    bound = ModelErrorBound(_hand_doc(NULL_CELLS, path_form=True), **kw)
    assert bound.path_form == (form == "path")
    res = _mpc(bound).solve(NULL_X, X_STAR)
    d0 = float(_dist(NULL_X - X_STAR))
    assert res.status == "relaxed" and res.relaxed, (res.status, res.margin)
    assert res.margin["a"] == pytest.approx(RATE_C * d0, rel=1e-12)
    d1 = float(_dist(_model_step(NULL_X, res.u[0])[0] - X_STAR))
    assert d1 <= RATE_C * d0 * (1 + 1e-9)


# ---- 4. the Newton budget --------------------------------------------------------------------
@pytest.fixture
def linear_solves(monkeypatch) -> list:
    """Every dense KKT linear solve of :mod:`ccmpc.control.kkt` (one per Newton iteration),
    counted by wrapping LAPACK's ``dgesv`` where kkt calls it."""
    calls: list = []
    real = kkt.dgesv

    def counting(*args, **kwargs):
        calls.append(1)
        return real(*args, **kwargs)

    monkeypatch.setattr(kkt, "dgesv", counting)
    return calls


def _cosh_problem():
    """``min cosh(w0) + cosh(w1) - p^T w`` s.t. ``w0 + w1 <= 1``, ``|w| <= 20``, ``p = (3, 1)``.
    From ``w = (9, -8)`` Newton's steps are about 1 long while ``|w|`` is large (``tanh ~ 1``),
    so it needs many iterations. Closed forms: unconstrained ``w = asinh(p)``; with the row
    active ``w0 + w1 = 1``, ``sinh(w0) - sinh(1 - w0) = 2``, ``lam = 3 - sinh(w0)``."""
    w, p = ca.SX.sym("w", 2), ca.SX.sym("p", 2)
    nlp = {"x": w, "p": p, "f": ca.cosh(w[0]) + ca.cosh(w[1]) - ca.dot(p, w),
           "g": w[0] + w[1]}
    w0 = brentq(lambda a: math.sinh(a) - math.sinh(1.0 - a) - 2.0, 0.0, 3.0, xtol=1e-15)
    return nlp, ([-20.0, -20.0], [20.0, 20.0], [-np.inf], [1.0]), np.array([3.0, 1.0]), \
        np.array([w0, 1.0 - w0]), 3.0 - math.sinh(w0)


def _ipopt(nlp, bounds, p):
    lbw, ubw, lbg, ubg = bounds
    ip = ca.nlpsol("ip", "ipopt", nlp, {"ipopt.print_level": 0, "print_time": False,
                                        "ipopt.sb": "yes", "ipopt.tol": 1e-12})
    s = ip(x0=[0.0, 0.0], lbx=lbw, ubx=ubw, lbg=lbg, ubg=ubg, p=p)
    assert ip.stats()["success"]
    return np.array(s["x"]).ravel(), np.array(s["lam_g"]).ravel()


@pytest.mark.parametrize("budget", [1, 4, 10, 11, 30])
def test_newton_stops_at_its_budget_and_with_enough_finds_ipopts_solution(budget,
                                                                          linear_solves):
    """Started with the row active (its multiplier 1): Newton needs 11 iterations (counted as
    LAPACK solves, independently of the reported count). A budget ``k < 11`` stops after exactly
    ``k`` solves and reports failure (the caller's cue to run IPOPT); ``k >= 11`` converges with
    11, at the closed-form solution and IPOPT's (tol 1e-12) to 1e-6 in ``w``: Newton stops at a
    dual residual of 1e-6 and the reduced Hessian, ``(cosh w0 + cosh w1) / 2 >= 1``, turns that
    into at most 1e-6 of ``w``."""
    nlp, bounds, p, w_exact, lam_exact = _cosh_problem()
    newton = ActiveSetNewton(nlp, *bounds, max_iter=budget)
    res = newton.solve([9.0, -8.0], [0.0, 0.0], [1.0], p)
    needed = 11
    assert len(linear_solves) == res.iterations == min(budget, needed)
    if budget < needed:
        assert not res.success and math.isnan(res.f)
        assert res.reason.startswith("KKT residual ")
        assert res.reason.endswith(f"after {budget} iterations")
        return
    assert res.success and res.reason == "converged"
    w_ip, lam_ip = _ipopt(nlp, bounds, p)
    np.testing.assert_allclose(res.w, w_exact, atol=1e-6)
    np.testing.assert_allclose(res.w, w_ip, atol=1e-6)
    np.testing.assert_allclose(res.lam_g, [lam_exact], atol=1e-6)
    np.testing.assert_allclose(res.lam_g, lam_ip, atol=1e-6)
    assert res.f == pytest.approx(math.cosh(res.w[0]) + math.cosh(res.w[1]) - p @ res.w,
                                  rel=1e-14)


@pytest.mark.parametrize("budget", [11, 13, 14])
def test_the_budget_counts_the_iterations_of_every_active_set_round(budget, linear_solves):
    """Started with the row inactive (multiplier 0): the first round converges in 11 iterations
    to the unconstrained ``asinh(p)`` (closed form), which violates ``w0 + w1 <= 1``; the
    active-set update adds the row and the second round needs 3 more, 14 in all. A budget of 11
    or 13 (enough for either round alone) stops after that many solves in all, at the first
    round's point for 11; 14 converges to the constrained closed form."""
    nlp, bounds, p, w_exact, _ = _cosh_problem()
    res = ActiveSetNewton(nlp, *bounds, max_iter=budget).solve([9.0, -8.0], [0.0, 0.0],
                                                               [0.0], p)
    assert len(linear_solves) == res.iterations == budget
    if budget < 14:
        assert not res.success and res.reason.endswith(f"after {budget} iterations")
        if budget == 11:  # the first round's result, the update found the row violated
            np.testing.assert_allclose(res.w, np.arcsinh(p), atol=1e-6)
        return
    assert res.success
    np.testing.assert_allclose(res.w, w_exact, atol=1e-6)


class _Counting:
    """A CasADi solver with its calls counted (the MPC calls it and reads ``stats()``)."""

    def __init__(self, solver) -> None:
        self.solver, self.calls = solver, 0

    def __call__(self, **kwargs):
        self.calls += 1
        return self.solver(**kwargs)

    def stats(self):
        return self.solver.stats()


def test_the_mpc_hands_a_step_over_its_newton_budget_to_ipopt(monkeypatch, linear_solves):
    """The MPC (no margin, ``nlp_solver: ipopt``) along four steps of its model: with the
    default budget (``NEWTON_MAX_ITER`` = 20) the warm steps are Newton's, no IPOPT call; with a
    budget of 1 every Newton solve stops after at most one LAPACK solve, the warm steps fail
    verification and go to IPOPT (counted calls), and end solved; the inputs of both agree with
    IPOPT alone (``newton: false``) to 1e-6 (IPOPT's tol 1e-8, Newton's dual tol 1e-6)."""
    u_box = np.array([[-3.0, 3.0]])
    x_star = np.array([1.0, 0.5])  # u* = 0.8
    ref = _mpc(None, margin=False, newton=False, nlp_solver="ipopt", u_box=u_box)
    xs, u_ref = [np.array([-1.5, -0.75])], []
    for _ in range(4):
        r = ref.solve(xs[-1], x_star)
        assert r.status == "solved" and not r.newton
        u_ref.append(r.u[0])
        xs.append(_model_step(xs[-1], r.u[0])[0])
    runs, default = {}, mpc_module.NEWTON_MAX_ITER
    for budget in (default, 1):
        monkeypatch.setattr(mpc_module, "NEWTON_MAX_ITER", budget)
        mpc = _mpc(None, margin=False, nlp_solver="ipopt", u_box=u_box)
        assert mpc._newton.max_iter == budget
        mpc.solver, mpc.solver_cold = _Counting(mpc.solver), _Counting(mpc.solver_cold)
        real_solve, log = mpc._newton.solve, []

        def solve(*args, real_solve=real_solve, log=log, **kwargs):
            before = len(linear_solves)
            out = real_solve(*args, **kwargs)
            log.append((out.success, out.iterations, len(linear_solves) - before, out.reason))
            return out

        mpc._newton.solve = solve
        steps = []
        for x in xs[:4]:
            log.clear()
            calls0 = mpc.solver.calls + mpc.solver_cold.calls
            r = mpc.solve(x, x_star)
            steps.append((r, list(log), mpc.solver.calls + mpc.solver_cold.calls - calls0))
        runs[budget] = steps
    for budget, steps in runs.items():
        for (r, log, _), u in zip(steps, u_ref, strict=True):
            assert r.status == "solved"
            assert r.u[0] == pytest.approx(u, abs=1e-6)
            assert all(it == solves <= budget for _, it, solves, _ in log), log
    full, short = runs[default], runs[1]
    for r, log, ipopt_calls in full[1:]:  # warm steps: Newton alone
        assert r.newton and ipopt_calls == 0 and log[0][0]
    assert max(it for _, log, _ in full[1:] for _, it, _, _ in log) > 1  # 1 would not do
    for r, log, ipopt_calls in short[1:]:  # warm steps: over the budget, handed to IPOPT
        assert not r.newton and ipopt_calls >= 1
        assert any(not ok and why.endswith("after 1 iterations") for ok, _, _, why in log), log


@pytest.mark.parametrize("compile", [True, False])
def test_the_margins_path_jacobians_are_built_with_the_mpc_not_in_its_steps(compile):
    """With the path form, the MPC builds the plant's flow Jacobians for its margin's path
    (``MARGIN_SAMPLES (D + 1)`` points) when it is constructed, compiled as its ``compile``
    setting says; its steps add none (nothing compiled inside a timed step)."""
    plant = Linear(discretisation="exact")
    bound = ModelErrorBound(_hand_doc(path_form=True), model=Linear(discretisation="euler"),
                            plant=plant)
    settings = MPCSettings(compile=compile, margin=MarginSettings(enabled=True,
                                                                  constraint_beta=BETA_C))
    met = PMetric(P, TAU, BETA)
    mpc = ImplicitContractionMPC(Linear(discretisation="euler"),
                                 [Segment(TAU, 1, BETA, met), Segment(TAU, 2, BETA, met)],
                                 REGION, U_BOX, path_bounds=REGION, settings=settings,
                                 model_error=bound)
    built = {k for k in plant._fn_cache if k[0] == "path_jac"}
    assert built == {("path_jac", TAU, mpc_module.MARGIN_SAMPLES * (mpc.D + 1), compile)}
    assert mpc.model_error.compile is compile and bound.compile is True  # a copy
    mpc.solve(FEASIBLE_X, X_STAR)
    assert {k for k in plant._fn_cache if k[0] == "path_jac"} == built
