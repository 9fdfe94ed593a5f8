"""The economic MPC without contraction constraints: the ``unconstrained`` baseline of (EMPC).

One NLP per sampling instant over the non-uniform horizon of (multi_stage_state), built once
with CasADi SX and solved by IPOPT: inputs ``u_{i,j}`` in ``U`` and predicted states
``x_{i,j+1}`` in ``X`` (multiple shooting), the cost (multi_cost) weighted by a known price
(:mod:`ccmpc.control.economics`). Warm steps (same target, last solve successful) first try the
verified active-set Newton step (:class:`ccmpc.control.kkt.ActiveSetNewton`), then IPOPT from
the previous solution; cold steps run IPOPT from the guess input held over the horizon.
"""

from __future__ import annotations

import time

import casadi as ca
import numpy as np

from ccmpc.control.economics import CostFn, PriceProfile, input_energy, stage_weights
from ccmpc.control.kkt import ActiveSetNewton
from ccmpc.control.result import MPCResult, Segment
from ccmpc.control.settings import EconomicMPCSettings, cold_options, ipopt_options
from ccmpc.control.status import from_ipopt
from ccmpc.processes.base import Process
from ccmpc.status import Status

__all__ = ["EconomicMPC"]


class EconomicMPC:
    """The purely economic MPC over a non-uniform horizon (no contraction constraints).

    Parameters
    ----------
    process : Process
        Prediction model (its own discretisation; independent of the plant's).
    segments : list of Segment
        The non-uniform horizon (their metrics and rates are not used).
    x_bounds, u_bounds : (n, 2), (m, 2) arrays
        The sets ``X`` and ``U`` (boxes).
    cost : callable
        ``l(x, u, tau)`` (:func:`ccmpc.control.economics.make_cost`).
    price : PriceProfile, optional
        A known price ``p(t)`` weighting the predicted steps' terms; None: (multi_cost).
    settings : EconomicMPCSettings
        Solver options (:class:`ccmpc.control.settings.EconomicMPCSettings`).
    """

    constrained = False
    """No contraction constraints: the closed loop checks no plan."""

    def __init__(self, process: Process, segments: list[Segment], x_bounds: np.ndarray,
                 u_bounds: np.ndarray, *, cost: CostFn = input_energy,
                 price: PriceProfile | None = None,
                 settings: EconomicMPCSettings | None = None) -> None:
        self.settings = settings or EconomicMPCSettings()
        self.process = process
        self.segments = list(segments)
        self.n, self.m = process.n, process.m
        self.x_bounds = np.asarray(x_bounds, float).reshape(self.n, 2)
        self.u_bounds = np.asarray(u_bounds, float).reshape(self.m, 2)
        self.N = sum(s.N for s in self.segments)
        self.price = price
        self._build(cost)
        self.reset()

    @property
    def plan_t(self) -> np.ndarray:
        """Times of the predicted states relative to now, ``(N + 1,)``."""
        return self._plan_t

    def _build(self, cost: CostFn) -> None:
        n, m = self.n, self.m
        xk = ca.SX.sym("x_k", n)
        cw = ca.SX.sym("stage_weights", self.N)  # (multi_cost)'s weights
        w, lbw, ubw, g = [], [], [], []
        self._u_idx: list[slice] = []
        self._x_idx: list[slice] = []
        nw, k, t, J, x = 0, 0, 0.0, 0, xk
        plan_t = [0.0]
        for i, seg in enumerate(self.segments):
            step = self.process.casadi_step(seg.tau)
            for j in range(seg.N):
                u = ca.SX.sym(f"u_{i}_{j}", m)
                xn = ca.SX.sym(f"x_{i}_{j + 1}", n)
                for var, box, idx in ((u, self.u_bounds, self._u_idx),
                                      (xn, self.x_bounds, self._x_idx)):
                    w.append(var)
                    lbw.extend(box[:, 0].tolist())
                    ubw.extend(box[:, 1].tolist())
                    idx.append(slice(nw, nw + var.numel()))
                    nw += var.numel()
                g.append(step(x, u) - xn)
                J = J + cw[k] * cost(x, u, seg.tau)
                x = xn
                k += 1
                t += seg.tau
                plan_t.append(t)
        wv = ca.vertcat(*w)
        nlp = {"x": wv, "f": J, "g": ca.vertcat(*g), "p": ca.vertcat(xk, cw)}
        opts = ipopt_options(self.settings.max_iter, self.settings.tol, self.settings.ipopt)
        self.solver = ca.nlpsol("ccmpc_economic", "ipopt", nlp, opts)
        self.solver_cold = ca.nlpsol("ccmpc_economic_cold", "ipopt", nlp, cold_options(opts))
        self._lbw, self._ubw = np.array(lbw), np.array(ubw)
        self._lbg = self._ubg = np.zeros(n * self.N)
        self.nw = nw
        self._plan_t = np.array(plan_t)
        self._newton = (ActiveSetNewton(nlp, self._lbw, self._ubw, self._lbg, self._ubg)
                        if self.settings.newton else None)

    def stage_weights(self, t: float) -> np.ndarray:
        """The weights of the predicted steps' terms of (multi_cost) for a plan made at ``t``."""
        return stage_weights(self.price, t, self._plan_t, self.segments[0].tau)

    def _guess(self, x: np.ndarray, u_guess: np.ndarray) -> np.ndarray:
        """``u_guess`` held over the horizon and the states it predicts (clipped to ``X``)."""
        w0 = np.zeros(self.nw)
        xi = x.copy()
        k = 0
        for seg in self.segments:
            for _ in range(seg.N):
                w0[self._u_idx[k]] = u_guess
                xi = np.clip(self.process.step(xi, u_guess, seg.tau), self.x_bounds[:, 0],
                             self.x_bounds[:, 1])
                w0[self._x_idx[k]] = xi
                k += 1
        return w0

    def solve(self, x: np.ndarray, x_star: np.ndarray, u_star: np.ndarray | None = None,
              t: float = 0.0) -> MPCResult:
        """Solve the economic NLP at the measured state ``x`` (``x*`` and ``u*`` give the
        initial guess of a cold step); ``t`` is the time of the measurement (the price)."""
        x = np.asarray(x, float).reshape(self.n)
        x_star = np.asarray(x_star, float).reshape(self.n)
        u_star = (np.asarray(u_star, float).reshape(self.m) if u_star is not None
                  else self.process.equilibrium_input(x_star))
        t0 = time.perf_counter()
        target_changed = self._last_target is None or not np.allclose(x_star, self._last_target)
        p = np.concatenate([x, self.stage_weights(t)])
        if self._warm is None or target_changed:
            w0, args = self._guess(x, u_star), {}
        else:
            w0 = self._warm["x"]
            args = {"lam_x0": self._warm["lam_x"], "lam_g0": self._warm["lam_g"]}
            if self._newton is not None:
                nr = self._newton.solve(w0, args["lam_x0"], args["lam_g0"], p)
                if nr.success:
                    sol = {"x": nr.w, "f": nr.f, "lam_x": nr.lam_x, "lam_g": nr.lam_g}
                    return self._finish(x, x_star, w0, sol, Status.SOLVED, nr.iterations, t0,
                                        newton=True)
        solver = self.solver if args else self.solver_cold
        try:
            sol = solver(x0=w0, lbx=self._lbw, ubx=self._ubw, lbg=self._lbg, ubg=self._ubg,
                         p=p, **args)
            stats = solver.stats()
            status, iterations = from_ipopt(stats), int(stats.get("iter_count", 0))
        except RuntimeError:  # pragma: no cover - CasADi raises on NaN evaluations
            sol, status, iterations = None, Status.SOLVER_FAILED, 0
        return self._finish(x, x_star, w0, sol, status, iterations, t0, newton=False)

    def _finish(self, x, x_star, w0, sol, status, iterations, t0, *, newton) -> MPCResult:
        """Keep the warm start (after a success) and assemble the :class:`MPCResult`."""
        elapsed = time.perf_counter() - t0
        wopt = w0 if sol is None else np.array(sol["x"]).ravel()
        res = MPCResult(
            u=np.clip(wopt[self._u_idx[0]], self.u_bounds[:, 0], self.u_bounds[:, 1]),
            status=status, solve_time_s=elapsed, iterations=iterations,
            cost=float(sol["f"]) if sol is not None else float("nan"), slack=np.array([]),
            distance0=float("nan"), distance1=float("nan"), plan_t=self._plan_t.copy(),
            plan_x=np.vstack([x] + [wopt[sl] for sl in self._x_idx]),
            plan_u=np.array([wopt[sl] for sl in self._u_idx]).reshape(self.N, self.m),
            newton=newton)
        if sol is not None and res.success:
            self._warm = {"x": wopt, "lam_x": np.array(sol["lam_x"]).ravel(),
                          "lam_g": np.array(sol["lam_g"]).ravel()}
            self._last_target = x_star.copy()
        else:
            self._warm = None
        return res

    def plan_excess(self, res: MPCResult, x_star: np.ndarray) -> float:
        """0: the plan has no distances whose minimality could be in question."""
        return 0.0

    def reset(self) -> None:
        """Forget warm starts (between closed-loop runs)."""
        self._warm: dict | None = None
        self._last_target: np.ndarray | None = None
