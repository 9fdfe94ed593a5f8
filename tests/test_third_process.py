"""A third process, defined here and not in ``ccmpc``, through the public plant interface.

The process is a small reaction cascade: a feed ``u`` holds an intermediate species ``x2``,
which forms the product ``x1`` by a second-order reaction, and the product decays::

    x1' = -a x1 + c x2^2
    x2' = -x2 + u

``B_c = (0, 1)^T`` is constant and leaves ``x1`` free of ``u`` (``W = W(x1)``); the drift is
polynomial, so the SOS route is exact in ``z = x`` scaled to the region box, with congruence
factors ``a = b = 1``; the equilibria are the curve ``x1 = c x2^2 / a`` (``u* = x2``), which
one component completes (the branch ``x2 >= 0``).

The process is registered in :data:`ccmpc.processes.MODELS` for this module only (fixture
``registered``), and then taken through the synthesis driver
(:func:`ccmpc.synthesis.dccm.synthesise`), the artifact loader
(:func:`ccmpc.synthesis.metric.load`), the sampling verification (:func:`ccmpc.verify.verify`)
and the closed loop (:func:`ccmpc.simulation.case.run_case`) in this one pytest process, with
nothing process-specific in ``ccmpc``. Through Snakemake, a process module named by
``plant.module``: tests/test_own_process.py and tests/test_tutorial.py.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import casadi as ca
import numpy as np
import pytest

from ccmpc import verify as cv
from ccmpc.processes import MODELS, make_process, params_with_defaults, register
from ccmpc.processes.base import Process, RoutePolys, SOSRoute, Variable, vec
from ccmpc.simulation.case import run_case
from ccmpc.status import SUCCESS
from ccmpc.study import config as cc
from ccmpc.study import runs as cr
from ccmpc.synthesis import dccm as cm
from ccmpc.synthesis import metric as cmetric

NAME = "test_reaction_cascade"
DT = 0.1
TAUS = (DT, 5 * DT)
BETA = 0.3
REGION = np.array([[0.25, 2.5], [0.5, 2.5]])
X_BOUNDS = [[0.0, 3.0], [0.0, 3.0]]
U_BOUNDS = [[0.0, 4.0]]
SYNTHESIS = {"W_degree": 2, "L_degree": 4, "objective": "condition_number", "margin": 1.0e-3}

_POS = {"type": "number", "exclusiveMinimum": 0}


@dataclass
class ReactionCascade(Process):
    """``x1' = -a x1 + c x2^2``, ``x2' = -x2 + u``: see the module docstring.

    Parameters
    ----------
    a : float
        Decay rate of the product ``x1`` [1/s].
    c : float
        Rate constant of the second-order reaction ``x2 -> x1`` [L/(mol s)].
    """

    a: float = 1.0
    c: float = 0.5
    name: ClassVar[str] = NAME
    n: ClassVar[int] = 2
    m: ClassVar[int] = 1
    states: ClassVar[tuple[Variable, ...]] = (
        Variable("x1", "product concentration", "mol/L"),
        Variable("x2", "intermediate concentration", "mol/L"),
    )
    inputs: ClassVar[tuple[Variable, ...]] = (Variable("u", "feed of the intermediate",
                                                       "mol/(L s)"),)
    time_unit: ClassVar[str] = "s"
    PARAMS_SCHEMA: ClassVar[dict] = {
        "type": "object",
        "additionalProperties": False,
        "properties": {
            "a": {**_POS, "default": 1.0, "description": "decay rate of x1 [1/s]"},
            "c": {**_POS, "default": 0.5, "description": "reaction rate constant"},
        },
    }

    # --- the interface --------------------------------------------------------------------
    def rhs_drift(self, x: Any) -> Any:
        """``f_c(x) = (-a x1 + c x2^2, -x2)`` (NumPy or CasADi)."""
        return vec([-self.a * x[0] + self.c * x[1] ** 2, -x[1]], x)

    @property
    def B_c(self) -> np.ndarray:
        """``(0, 1)^T``: the feed moves only ``x2``."""
        return np.array([[0.0], [1.0]])

    def rhs_batch(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Closed-form ``f_c`` and ``df_c/dx`` at the rows of ``X``."""
        X = np.atleast_2d(np.asarray(X, float))
        f = np.column_stack([-self.a * X[:, 0] + self.c * X[:, 1] ** 2, -X[:, 1]])
        J = np.zeros((X.shape[0], 2, 2))
        J[:, 0, 0] = -self.a
        J[:, 0, 1] = 2.0 * self.c * X[:, 1]
        J[:, 1, 1] = -1.0
        return f, J

    # --- equilibria: x1 = c x2^2 / a, u* = x2 ---------------------------------------------
    def complete_target(self, x: list) -> np.ndarray:
        """A target gives ``x1`` or ``x2`` (the other ``null``; ``x2 >= 0``), or both."""
        if len(x) != 2 or (x[0] is None and x[1] is None):
            raise ValueError("a cascade target needs [x1, x2] with at least one of them given")
        x1, x2 = x
        if x2 is None:
            if x1 < 0:
                raise ValueError(f"x1 = {x1:g} must be non-negative at an equilibrium")
            return np.array([float(x1), math.sqrt(self.a * x1 / self.c)])
        if x1 is None:
            return np.array([self.c * x2**2 / self.a, float(x2)])
        return np.array([x1, x2], dtype=float)

    def sample_equilibria(self, region: np.ndarray, n: int,
                          rng: np.random.Generator) -> np.ndarray:
        """Equilibria with ``x2 >= 0`` uniform on the part of the curve inside ``region``."""
        region = np.asarray(region, float)
        lo = max(region[1, 0], 0.0, math.sqrt(self.a * max(region[0, 0], 0.0) / self.c))
        hi = min(region[1, 1], math.sqrt(self.a * max(region[0, 1], 0.0) / self.c))
        if not lo < hi:
            raise ValueError("the region contains no equilibrium of the cascade")
        x2 = rng.uniform(lo, hi, size=n)
        return np.column_stack([self.c * x2**2 / self.a, x2])

    # --- the SOS route: exact, z = x scaled to the region box ------------------------------
    def sos_route(self, tau: float, region: np.ndarray) -> SOSRoute:
        """``z = (x - center) / half`` on ``[-1, 1]^2``, ``W = W(x1)``, ``a = b = 1``; exact."""
        region = np.asarray(region, float)
        center = region.mean(axis=1)
        half = 0.5 * (region[:, 1] - region[:, 0])
        a, c = float(self.a), float(self.c)

        def build(z: list) -> RoutePolys:
            from ccmpc.polynomial import Poly, PolyMat

            z1, z2 = z
            one = Poly.constant(z1.nvars, 1.0)
            zero = Poly.constant(z1.nvars, 0.0)
            x1 = z1 * float(half[0]) + float(center[0])
            x2 = z2 * float(half[1]) + float(center[1])
            A = PolyMat([[one * (1.0 - tau * a), x2 * (2.0 * tau * c)],
                         [zero, one * (1.0 - tau)]])
            return RoutePolys(w_now=[x1], w_next=[x1 * (1.0 - tau * a) + (x2**2) * (tau * c)],
                              a=one, b=one, abA=A, B=tau * self.B_c)

        # exact range of x1+ = (1 - tau a) x1 + tau c x2^2 over the box (separable)
        k = 1.0 - tau * a
        r1 = sorted((k * region[0, 0], k * region[0, 1]))
        lo2, hi2 = region[1]
        sq_lo = 0.0 if lo2 <= 0.0 <= hi2 else min(lo2**2, hi2**2)
        sq_hi = max(lo2**2, hi2**2)
        w_next = [r1[0] + tau * c * sq_lo, r1[1] + tau * c * sq_hi]
        return SOSRoute(
            z_lo=-np.ones(2),
            z_hi=np.ones(2),
            coordinates=[{"state": i, "map": "identity", "center": float(center[i]),
                          "scale": float(half[i])} for i in range(2)],
            w_states=(0,),
            w_next_range=np.array([w_next]),
            build=build,
            congruence_min_sq=1.0,
            model={"name": self.name, "discretisation": "euler", "a": a, "c": c,
                   "equations": "x1+ = x1 + tau (-a x1 + c x2^2); x2+ = x2 + tau (-x2 + u)"},
            approximation=None,
        )


# --------------------------------------------------------------------------------------------
# fixtures
# --------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def registered() -> Iterator[type[Process]]:
    """The cascade registered in ``MODELS`` for this module; the registry restored after."""
    before = MODELS.get(NAME)
    assert register(ReactionCascade) is ReactionCascade
    yield ReactionCascade
    if before is None:
        MODELS.pop(NAME, None)
    else:
        MODELS[NAME] = before


@pytest.fixture(scope="module")
def plant(registered) -> Process:
    """The Euler cascade built through the registry (``plant.params`` partly defaulted)."""
    return make_process(NAME, {"a": 1.0})


@pytest.fixture(scope="module")
def metrics(plant, tmp_path_factory) -> dict:
    """``{tau: (artifact dict, loaded Metric)}`` at ``tau = dt`` and ``5 dt`` (SOS, Clarabel)."""
    out = tmp_path_factory.mktemp("cascade_metrics")
    result = {}
    for tau in TAUS:
        doc = cm.synthesise(plant, tau, BETA, {"x": REGION.tolist()}, SYNTHESIS,
                            bounds={"x": X_BOUNDS, "u": U_BOUNDS},
                            plant={"model": NAME, "params": {"a": 1.0, "c": 0.5}, "dt": DT})
        path = out / Path(cr.metric_file(tau, BETA)).name
        cmetric.write(path, doc)
        result[tau] = (doc, cmetric.load(path))
    return result


def _points(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    X = rng.uniform(REGION[:, 0], REGION[:, 1], size=(n, 2))
    U = rng.uniform(U_BOUNDS[0][0], U_BOUNDS[0][1], size=(n, 1))
    return X, U


# --------------------------------------------------------------------------------------------
# 0. the registry and the process's parameter schema
# --------------------------------------------------------------------------------------------
def test_registry_fills_defaults_and_names_bad_params(registered):
    assert MODELS[NAME] is ReactionCascade
    assert params_with_defaults(NAME, {"a": 2.0}) == {"a": 2.0, "c": 0.5}
    with pytest.raises(ValueError, match=r"plant\.params\.c"):
        params_with_defaults(NAME, {"c": -1.0})
    with pytest.raises(ValueError, match="unknown key"):
        params_with_defaults(NAME, {"b": 1.0})
    p = make_process(NAME, {}, "exact")
    assert (p.a, p.c, p.discretisation) == (1.0, 0.5, "exact")
    assert p.u_free_states == (0,)
    assert p.describe()["states"][1]["name"] == "x2"


# --------------------------------------------------------------------------------------------
# 1. closed forms against the generic CasADi path
# --------------------------------------------------------------------------------------------
def test_closed_form_rhs_batch_matches_the_generic_casadi_jacobian(plant):
    X, _ = _points(40, seed=1)
    f, J = plant.rhs_batch(X)
    f_gen, J_gen = Process.rhs_batch(plant, X)  # the base class: CasADi jacobian of rhs_drift
    np.testing.assert_allclose(f, f_gen, rtol=1e-14, atol=1e-14)
    np.testing.assert_allclose(J, J_gen, rtol=1e-14, atol=1e-14)
    for k in range(3):
        np.testing.assert_allclose(f[k], plant.rhs_drift(X[k]), rtol=1e-15)


@pytest.mark.parametrize("disc", ["euler", "exact"])
@pytest.mark.parametrize("tau", TAUS)
def test_batch_step_matches_casadi_jacobians(registered, disc, tau):
    p = make_process(NAME, {}, disc)
    X, U = _points(8, seed=2)
    xn, A, B = p.batch_step(X, U, tau)
    jac = p.casadi_jacobians(tau)
    for k in range(X.shape[0]):
        xc, Ac, Bc = (np.array(v) for v in jac(X[k], U[k]))
        np.testing.assert_allclose(xn[k], xc.ravel(), rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(A[k], Ac, rtol=1e-10, atol=1e-13)
        np.testing.assert_allclose(B[k], Bc, rtol=1e-10, atol=1e-13)
        np.testing.assert_allclose(xn[k], p.step(X[k], U[k], tau), rtol=1e-12, atol=1e-14)
    if disc == "euler":
        np.testing.assert_allclose(B, np.broadcast_to(tau * p.B_c, B.shape), rtol=0, atol=0)
        np.testing.assert_allclose(A[:, 0, 1], 2 * tau * p.c * X[:, 1], rtol=1e-14)
    else:  # the RK4 flow moves x2 by u, so B has an x1 component after one step
        assert p.substeps(tau) >= 2 and np.all(B[:, 0, 0] > 0)


def test_equilibria_are_completed_and_sampled_on_the_curve(plant):
    x = plant.complete_target([None, 1.2])
    np.testing.assert_allclose(x, [0.72, 1.2], rtol=1e-15)
    np.testing.assert_allclose(plant.complete_target([0.72, None]), x, rtol=1e-15)
    assert plant.equilibrium_residual(x) < 1e-14
    np.testing.assert_allclose(plant.equilibrium_input(x), [1.2], rtol=1e-14)
    with pytest.raises(ValueError):
        plant.complete_target([None, None])
    Xs = plant.sample_equilibria(REGION, 200, np.random.default_rng(0))
    assert np.all((Xs >= REGION[:, 0]) & (Xs <= REGION[:, 1]))
    assert max(plant.equilibrium_residual(xs) for xs in Xs) < 1e-13
    # the curve's part inside the region is covered from end to end
    assert Xs[:, 1].min() < 0.75 and Xs[:, 1].max() > 2.15


def test_sos_route_is_exactly_the_euler_model(plant):
    from ccmpc.polynomial import BoxScaling

    tau = TAUS[1]
    route = plant.sos_route(tau, REGION)
    assert route.approximation is None and route.w_states == (0,)
    sc = BoxScaling(tuple(route.z_lo), tuple(route.z_hi))
    rp = route.build(sc.z_of_s())  # polynomials in the programme's scaled variables s = z here
    X, _ = _points(30, seed=4)
    Z = (X - REGION.mean(axis=1)) / (0.5 * (REGION[:, 1] - REGION[:, 0]))
    xn, A, _ = plant.batch_step(X, np.zeros((30, 1)), tau)
    np.testing.assert_allclose(rp.w_now[0](Z), X[:, 0], rtol=1e-13)
    np.testing.assert_allclose(rp.w_next[0](Z), xn[:, 0], rtol=1e-13)
    np.testing.assert_allclose(rp.abA(Z), A, rtol=1e-13, atol=1e-15)
    # w_next_range is the exact range of x1+ over the box: contains every sample, attained
    lo, hi = route.w_next_range[0]
    assert np.all((xn[:, 0] >= lo) & (xn[:, 0] <= hi))
    corners = np.array([[REGION[0, 0], REGION[1, 0]], [REGION[0, 1], REGION[1, 1]]])
    np.testing.assert_allclose(plant.batch_step(corners, np.zeros((2, 1)), tau)[0][:, 0],
                               [lo, hi], rtol=1e-14)


# --------------------------------------------------------------------------------------------
# 2. synthesis at two timescales, the artifact and its evaluators
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize("tau", TAUS)
def test_synthesis_certifies_and_the_artifact_evaluates_alike(plant, metrics, tau):
    doc, metric = metrics[tau]
    assert doc["status"] == "optimal", doc["reason"]
    assert doc["approximation"] is None
    assert doc["W"]["variables"] == [0] and doc["W"]["names"] == ["x1"]
    assert doc["margin"]["certified"] > 0
    assert metric.certified and metric.tau == tau and metric.beta == BETA
    assert 0 < metric.m_lo <= metric.m_hi

    # NumPy W, M, K against the CasADi expressions at random points of the region
    xs = ca.SX.sym("x", 2)
    fn = ca.Function("wmk", [xs], [metric.W_casadi(xs), metric.M_casadi(xs),
                                   metric.K_casadi(xs)])
    X, _ = _points(25, seed=5)
    W, M, K = metric.W(X), metric.M(X), metric.K(X)
    for k, x in enumerate(X):
        Wc, Mc, Kc = (np.array(v) for v in fn(x))
        np.testing.assert_allclose(W[k], Wc, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(M[k], Mc, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(K[k], Kc, rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(M @ W, np.broadcast_to(np.eye(2), M.shape), atol=1e-10)

    # (tractable_con) on the true Euler model on a 61 x 61 grid: Omega >= r I
    g = [np.linspace(lo, hi, 61) for lo, hi in REGION]
    grid = np.stack([v.ravel() for v in np.meshgrid(*g, indexing="ij")], axis=1)
    eig = cm.omega_min_eig(metric, plant, grid, tau, BETA)
    assert eig.min() >= metric.margin, (tau, eig.min())
    assert doc["margin"]["sampled_min_eig_Omega"] >= metric.margin


# --------------------------------------------------------------------------------------------
# 3. stage 2 on the true model
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize("tau", TAUS)
def test_verification_finds_the_lmi_at_every_sample(plant, metrics, tau):
    _, metric = metrics[tau]
    settings = cv.Settings(grid=10, random=50, pairs=20, u_grid=51)
    out = cv.verify(metric, plant, REGION.tolist(), X_BOUNDS, U_BOUNDS, settings)
    lmi, verdict = out["lmi"], out["verdict"]
    assert lmi.n_points == 10**2 * settings.lmi_inputs + 50
    assert lmi.fraction_pd == 1.0 and verdict["lmi_holds"]
    assert verdict["lmi_margin_holds"], lmi.min_eig
    assert verdict["bounds_hold"], lmi.bounds
    assert lmi.numpy_casadi_max_diff < 1e-9
    feas = out["feasibility"]
    assert feas.n_pairs == 20 and len(out["findings"]) >= 3
    # the certified law (ctl int taus) contracts wherever U does not cut it off; at tau = 5 dt
    # U = [0, 4] is wide enough for every pair, at tau = dt the rate sqrt(1 - beta) per 0.1 s
    # needs more input than U has at some pairs (a property of U, not of the metric)
    assert verdict["unsaturated_controller_always_feasible"]
    if tau == TAUS[1]:
        assert verdict["paper_claim_holds"] and feas.fraction_feasible == 1.0


# --------------------------------------------------------------------------------------------
# 4. the closed loop from a config
# --------------------------------------------------------------------------------------------
def _config() -> dict:
    return {
        "plant": {"model": NAME, "params": {"a": 1.0}, "discretisation": "euler", "dt": DT},
        "bounds": {"x": X_BOUNDS, "u": U_BOUNDS},
        "region": {"x": REGION.tolist()},
        "scenario": {
            "x0": [0.5, 0.8],
            "t_end": 6.0,
            "targets": [{"t": 0.0, "x": [None, 1.2]}, {"t": 3.0, "x": [1.5, None]}],
        },
        "mpc": {"cost": "input_energy", "beta": BETA,
                "segments": [{"tau": TAUS[0], "N": 2}, {"tau": TAUS[1], "N": 3}]},
        "synthesis": SYNTHESIS,
        "baselines": [],
        "scaling": {"k_hat": []},
        "sweep": {"beta": [BETA], "N2": [3], "tau2": [TAUS[1]]},
    }


def test_config_validation_completes_the_targets(registered):
    cfg = cc.validate(_config())
    assert cfg["plant"]["params"] == {"a": 1.0, "c": 0.5}
    t0, t1 = (t["x"] for t in cfg["scenario"]["targets"])
    np.testing.assert_allclose(t0, [0.72, 1.2], rtol=1e-15)
    np.testing.assert_allclose(t1, [1.5, math.sqrt(3.0)], rtol=1e-15)
    assert cr.metric_pairs(cfg) == [(TAUS[0], BETA), (TAUS[1], BETA)]
    bad = _config()
    bad["scenario"]["targets"][1]["x"] = [1.5, 1.0]  # not on the curve x1 = c x2^2 / a
    with pytest.raises(cc.ConfigError, match=r"scenario\.targets\[1\]\.x.*not an equilibrium"):
        cc.validate(bad)


def test_main_run_solves_every_step_and_passes_the_audit(registered, metrics):
    cfg = cc.validate(_config())
    spec = cr.run_spec(cfg, "main").as_dict()
    ms = [metrics[s["tau"]][1] for s in spec["segments"]]
    result, summary = run_case(spec, cr.case_config(cfg, "main"), ms)
    traj = result.trajectory
    applied = traj.iloc[:-1]
    assert len(applied) == round(cfg["scenario"]["t_end"] / DT)
    assert applied["status"].isin(SUCCESS).all(), summary["status_counts"]
    assert summary["solved_fraction"] == 1.0 and summary["fallback_steps"] == 0
    u = applied["u"].to_numpy()
    assert np.all((u >= U_BOUNDS[0][0]) & (u <= U_BOUNDS[0][1]))
    aud = summary["audit"]
    # only the steps right after a target change are relaxed (no u in U contracts there)
    assert aud["eligible_steps"] >= 50 and aud["relaxed_steps"] <= 4, aud
    assert aud["held_steps"] == aud["eligible_steps"] and summary["audit_fraction"] == 1.0
    x_end = traj[["x1", "x2"]].iloc[-1].to_numpy()
    x_star = np.array(cfg["scenario"]["targets"][-1]["x"])
    np.testing.assert_allclose(traj[["ref_x1", "ref_x2"]].iloc[-1], x_star, rtol=0)
    assert np.max(np.abs(x_end - x_star) / x_star) < 0.01, (x_end, x_star)
    assert summary["all_targets_within_1pct"], summary["iae_per_target"]
    assert result.plans["plan_t"].tolist() == pytest.approx([0.0, 0.1, 0.2, 0.7, 1.2, 1.7])
