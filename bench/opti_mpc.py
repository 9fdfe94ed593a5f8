"""The same MPC as a straightforward CasADi ``Opti`` + IPOPT formulation (a benchmark reference).

What a careful user would write from the paper without this project's machinery: one ``Opti``
problem with the inputs, the predicted states and, for every predicted state, its geodesic to the
target as decision variables (``K`` straight pieces, energy ``K sum dc^T M(mid) dc``, the
midpoint rule), the economic cost plus a penalty on the soft plan constraints, the first step's
contraction constraint hard (``E_1 <= (1 - beta_1) d(x_k, x*)^2``, (shrinking_Rdist)), the later
ones ``E_j <= (1 - beta) E_{j-1} + s_j``. ``d(x_k, x*)`` comes from the project's geodesic solver
(timed with the step). IPOPT is warm-started from the last solution (primal and dual). A failed
solve applies the contraction controller's input, as the project's policy does.

Used by ``bench/bench_mpc.py``; not part of the ``ccmpc`` package.
"""

from __future__ import annotations

import time
from typing import Any

import casadi as ca
import numpy as np

from ccmpc.control.contraction import ContractionController
from ccmpc.geodesic import DEFAULT_DEGREE, BoxGeodesicSolver
from ccmpc.simulation.audit import summarise
from ccmpc.simulation.case import CaseSettings
from ccmpc.simulation.loop import Action, simulate

PIECES = 8
"""Straight pieces of each geodesic path."""


class OptiMPC:
    """``MPC(tau_1, ..., tau_p)`` of a run spec as one CasADi ``Opti`` problem (see module)."""

    def __init__(self, spec: dict, case: CaseSettings, metrics: list[Any],
                 penalty: float = 1e4) -> None:
        self.model = case.model
        n, m = self.model.n, self.model.m
        self.n, self.m = n, m
        self.u_bounds = case.u_bounds
        region = case.region
        x_bounds = case.x_bounds
        cost = case.cost.stage_cost()
        price = case.price
        self.price = price
        self.segs = spec["segments"]
        xs_sym = ca.SX.sym("x", n)
        Mf = [ca.Function("M", [xs_sym], [mt.M_casadi(xs_sym)]) for mt in metrics]
        opti = ca.Opti()
        self.xk, self.xstar = opti.parameter(n), opti.parameter(n)
        self.E0 = opti.parameter()
        N = sum(int(s["N"]) for s in self.segs)
        self.weights = opti.parameter(N)
        X, U, P, S = [], [], [], []
        J, x, k = 0, self.xk, 0
        E_prev = self.E0
        self.plan_t = [0.0]
        for i, s in enumerate(self.segs):
            tau, beta = float(s["tau"]), float(s["beta"])
            for _ in range(int(s["N"])):
                u = opti.variable(m)
                opti.subject_to(opti.bounded(self.u_bounds[:, 0], u, self.u_bounds[:, 1]))
                xn = opti.variable(n)
                opti.subject_to(opti.bounded(x_bounds[:, 0], xn, x_bounds[:, 1]))
                opti.subject_to(xn == self.model.step(x, u, tau))
                J = J + self.weights[k] * cost(x, u, tau)
                # the geodesic from x* to xn: interior points free, in the region
                c = opti.variable(n, PIECES - 1)
                for q in range(PIECES - 1):
                    opti.subject_to(opti.bounded(region[:, 0], c[:, q], region[:, 1]))
                pts = [self.xstar] + [c[:, q] for q in range(PIECES - 1)] + [xn]
                E = 0
                for a, b in zip(pts[:-1], pts[1:], strict=True):
                    dc = b - a
                    E = E + PIECES * ca.bilin(Mf[i](0.5 * (a + b)), dc, dc)
                if k == 0:
                    opti.subject_to(E <= (1.0 - beta) * self.E0)
                else:
                    sl = opti.variable()
                    opti.subject_to(sl >= 0)
                    opti.subject_to(E <= (1.0 - beta) * E_prev + sl)
                    J = J + penalty * sl
                    S.append(sl)
                X.append(xn)
                U.append(u)
                P.append(c)
                E_prev, x, k = E, xn, k + 1
                self.plan_t.append(self.plan_t[-1] + tau)
        self.plan_t = np.array(self.plan_t)
        opti.minimize(J)
        opti.solver("ipopt", {"print_time": False, "ipopt.print_level": 0, "ipopt.sb": "yes",
                              "ipopt.tol": 1e-8, "ipopt.max_iter": 500,
                              "ipopt.warm_start_init_point": "yes"})
        self.opti, self.X, self.U, self.P = opti, X, U, P
        self.N = N
        self.distance = BoxGeodesicSolver(metrics[0].M_casadi, n, DEFAULT_DEGREE, region)
        self.fallback = ContractionController(metrics[0], self.model.equilibrium_input,
                                              self.u_bounds, n=n, box=region)
        self.name = "opti"
        self._sol = None

    def reset(self) -> None:
        self._sol = None
        self.distance.reset()

    def _initial(self, x: np.ndarray, x_star: np.ndarray, u_star: np.ndarray) -> None:
        """A first guess: ``u*`` held, its Euler predictions, straight paths."""
        xi = x.copy()
        for k, s in enumerate(seg for seg in self.segs for _ in range(int(seg["N"]))):
            xi = np.asarray(self.model.step(xi, u_star, float(s["tau"])), float).ravel()
            self.opti.set_initial(self.U[k], u_star)
            self.opti.set_initial(self.X[k], xi)
            frac = np.arange(1, PIECES) / PIECES
            self.opti.set_initial(self.P[k], x_star[:, None] + (xi - x_star)[:, None] * frac)

    def act(self, x: np.ndarray, x_star: np.ndarray, u_star: np.ndarray,
            t: float = 0.0) -> Action:
        t0 = time.perf_counter()
        x, x_star = np.asarray(x, float), np.asarray(x_star, float)
        u_star = np.clip(np.asarray(u_star, float), self.u_bounds[:, 0], self.u_bounds[:, 1])
        d0 = self.distance.distance(x, x_star)
        opti = self.opti
        opti.set_value(self.xk, x)
        opti.set_value(self.xstar, x_star)
        opti.set_value(self.E0, max(d0 * d0, 1e-12))
        w = np.ones(self.N) if self.price is None else np.array(
            [self.price(t + ti) for ti in self.plan_t[:-1]], float)
        opti.set_value(self.weights, w)
        if self._sol is None:
            self._initial(x, x_star, u_star)
        else:
            opti.set_initial(self._sol.value_variables())
            opti.set_initial(opti.lam_g, self._sol.value(opti.lam_g))
        try:
            sol = opti.solve()
            u = np.atleast_1d(np.asarray(sol.value(self.U[0]), float))
            status, ok = "solved", True
            self._sol = sol
            iters = int(sol.stats().get("iter_count", 0))
        except RuntimeError:
            status, ok, iters = "solver_failed", False, int(opti.stats().get("iter_count", 0))
            self._sol = None
        elapsed = time.perf_counter() - t0
        if not ok:
            u = self.fallback.control(x, x_star).u
        return Action(u=np.asarray(u, float), status=status, solve_time_s=elapsed,
                      iterations=iters, fallback=not ok)


def run_opti_case(spec: dict, cfg: dict, metrics: list[Any]) -> tuple[Any, dict]:
    """The closed loop of a run with :class:`OptiMPC` on the run's plant and scenario."""
    case = CaseSettings.from_config(cfg)
    policy = OptiMPC(spec, case, metrics)
    result = simulate(case.plant, policy, case.scenario, case.dt, case.u_bounds)
    summary = summarise(result.trajectory, case.dt, case.cost.stage_cost(), case.price)
    return result, summary
