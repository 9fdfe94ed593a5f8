"""The former MPC core, the ``paths`` formulation of (EMPC): kept outside the library for the
side-by-side comparison of ``bench/bench_mpc.py`` and the dip analysis of ``bench/analyse_dip.py``.

The library's MPC is :class:`ccmpc.control.mpc.ImplicitContractionMPC` (every squared distance
an implicit function of the predicted state, no path variables); the unconstrained economic
baseline is :class:`ccmpc.control.economic.EconomicMPC`. This module shares their result types
(:mod:`ccmpc.control.result`), statuses and IPOPT options (:mod:`ccmpc.control.settings`).

``paths`` formulation (one NLP per sampling instant, built once with CasADi SX, solved by IPOPT)
-----------------------------------------------------------------------------------------
Segments ``i = 1..p`` with interval ``tau_i``, ``N_i`` steps, metric ``M_i`` and rate ``beta_i``.
Decision variables: inputs ``u_{i,j}`` and predicted states ``x_{i,j+1}`` (multiple shooting,
``x_{1,0} = x_k`` and ``x_{i,0} = x_{i-1,N_{i-1}}``, equation (multi_stage_state)), and for every
predicted state ``x_{i,j}`` but the measured one a path ``c_{i,j}`` from ``x_{i,j}`` to the target
``x*`` given by its interior Chebyshev nodes (``ccmpc.geodesic``). With ``E(c)`` the discrete
energy under ``M_i`` (``E = d^2`` on a geodesic), the contraction constraint (shrinking_Rdist)
``d(x_{i,j+1}, x*) <= sqrt(1 - beta_i) d(x_{i,j}, x*)`` is imposed squared, as::

    E_i(c_{i,j+1}) <= (1 - beta_i) E_i(c_{i,j}) + s_{i,j} E_ref,   s_{i,j} >= 0,

with ``E_1(c_{1,0})`` replaced by ``d_1(x_k, x*)^2``, the distance at the measured state from an
accurate geodesic solve (a parameter of the NLP).

Why it is sound (for the applied step): any path over-estimates the distance,
``d(x_{i,j+1}, x*)^2 <= E(c_{i,j+1})``, so a free path is safe on the left-hand side. On the
right-hand side an over-estimate would loosen
the constraint, so every path whose energy appears there carries the first-order conditions of a
geodesic, ``grad_c E_i(c_{i,j}) = 0`` (equality constraints), so that the path is a critical
point of the energy. The minimising geodesic is one such point, but not the only one: the NLP may
settle on a longer critical path, whose energy over-estimates ``d^2`` and loosens that later
constraint. The first step, the one applied, is immune (its right-hand side is the accurate
``d_1(x_k, x*)`` and its left-hand side a free path); for the rest of the plan,
:meth:`ContractionMPC.plan_excess` measures ``E/d^2 - 1`` of every right-hand-side path against an
accurate geodesic solve after each step, and the closed loop records it (it can be large where the
free minimising geodesic leaves the region that boxes the path nodes, ``path_bounds``; see the
findings in docs/ for the measured cases). The last path of each segment only appears on the
left and needs none. The target is constant over the horizon (it is revealed only when it takes
effect) and an equilibrium, so ``x*_{k+1} = x*_k``.

Infeasibility: right after a target change no ``u`` in ``U`` may satisfy the hard constraint
(a large step of the target with a bounded input). The slacks ``s`` enter
the cost as an exact (L1) penalty ``rho (w_0 s_0 + sum_{j>0} s_j)``: for ``rho`` above the
constraint multipliers the solution coincides with the hard-constrained one whenever that is
feasible, and otherwise the violation is minimised, the applied step's first (``w_0 > 1``).
The slacks are relative to ``E_ref = d_1(x_k, x*)^2``: in absolute energy units the multipliers
of ``E+ <= (1 - beta) E`` grow like ``1/d`` as the state nears the target (input changes scale
with ``d``, energies with ``d^2``), so no fixed ``rho`` would stay exact; relative slacks keep
the multipliers bounded. ``slack`` (the first step's violation in distance units) is recorded.

The cost is pluggable: ``cost(x, u, tau) -> CasADi scalar``; the default is the paper's
``l = ||u||^2`` per predicted step.

Solving (speed). A cold step (first step, new target, after a relaxed or failed step) is solved
by IPOPT. A warm step first tries :class:`~ccmpc.control.kkt.ActiveSetNewton`: Newton's method on
the KKT equations with the active set of the previous solution (updated at most twice when it proves
wrong), with the hard first-step bound ``(1 - beta_1) d_1(x_k, x*)^2``. Its result is accepted
only when it verifies as a strict local minimiser of this same NLP (all constraints and bounds
hold, multipliers have the right signs, the reduced Hessian is positive definite), which also
proves the hard first step feasible (no phase 1); otherwise the step goes to IPOPT as before.
Newton solves the constraints exactly, whereas IPOPT relaxes bounds by ``1e-8`` (its
``bound_relax_factor``); the two agree to about ``1e-5`` in ``u``. The warm start is the previous
solution as it is, not shifted: on the single-timescale ``MPC(1)`` a one-step shift made both
Newton and IPOPT slower (median 119 / 103 ms against 65 / 96 ms unshifted, one run each).
"""

from __future__ import annotations

import time
from typing import Any

import casadi as ca
import numpy as np

from ccmpc.control.economics import CostFn, PriceProfile, input_energy, stage_weights
from ccmpc.control.kkt import ActiveSetNewton
from ccmpc.control.plan_check import check_plan
from ccmpc.control.result import MPCResult, Segment
from ccmpc.control.settings import PLAN_CONSTRAINTS, cold_options, ipopt_options
from ccmpc.control.status import from_ipopt
from ccmpc.geodesic import (
    DEFAULT_DEGREE,
    BoxGeodesicSolver,
    MultiStartDistance,
    assemble_path,
    energy,
)
from ccmpc.processes.base import Process
from ccmpc.status import SUCCESS

__all__ = ["ContractionMPC"]


class ContractionMPC:
    """Contraction-constrained multi-timescale MPC (EMPC); baselines from the same code.

    Parameters
    ----------
    process : Process
        Prediction model (its own discretisation; independent of the plant's).
    segments : list of Segment
        The non-uniform horizon. One segment of ``N = k_hat`` steps of ``tau_Delta`` is the
        single-timescale ``MPC(tau_Delta)``.
    x_bounds, u_bounds : (n, 2), (m, 2) arrays
        The sets ``X`` and ``U`` (boxes).
    path_bounds : (n, 2) array, optional
        Box for the interior path nodes; default unbounded. A box that cuts through a geodesic
        makes its first-order conditions infeasible, so it must contain the geodesics (use the
        set where every metric is positive definite, not the contraction region).
    constrained : bool
        ``False`` drops the contraction constraints: the purely economic MPC baseline.
    cost : callable
        ``l(x, u, tau)``.
    price : ccmpc.control.economics.PriceProfile, optional
        A known price ``p(t)``: the term of predicted step ``j`` is weighted by
        ``pbar_j tau_j / tau_Delta`` (:mod:`ccmpc.control.economics`); ``solve(..., t=)`` gives the
        time. Default none: (multi_cost) as in the paper.
    geodesic_degree : int
        Degree ``D`` of the paths inside the NLP.
    penalty : float
        Exact-penalty weight ``rho`` on the (relative) slacks.
    energy_floor : float
        Lower bound of the slack normalisation ``E_ref = max(d_1(x_k, x*)^2, floor)``.
    max_iter, tol : int, float
        IPOPT's iteration limit and tolerance.
    jit : bool
        Compile the NLP's functions to C (CasADi JIT with the system compiler): evaluations
        about 3x faster, but compiling takes on the order of a minute per NLP; off by default.
    plan_constraints : str
        ``absolute`` (default) or ``relative`` (:data:`PLAN_CONSTRAINTS`): the later steps'
        constraints scaled by ``d_1(x_k, x*)^2`` so the solver's tolerance is relative.
    newton : bool
        On warm steps, first solve the KKT equations by Newton's method with the previous
        solution's active set (:class:`ccmpc.control.kkt.ActiveSetNewton`), accepted only when it
        verifies as a strict local minimiser of this NLP; otherwise, and on cold steps, IPOPT.
    """

    def __init__(
        self,
        process: Process,
        segments: list[Segment],
        x_bounds: np.ndarray,
        u_bounds: np.ndarray,
        *,
        path_bounds: np.ndarray | None = None,
        constrained: bool = True,
        cost: CostFn = input_energy,
        price: PriceProfile | None = None,
        geodesic_degree: int = 4,
        distance_degree: int | None = None,
        penalty: float = 1e4,
        energy_floor: float = 1e-10,
        max_iter: int = 200,
        tol: float = 1e-8,
        jit: bool = False,
        newton: bool = True,
        plan_constraints: str = "absolute",
    ) -> None:
        self._init_common(process, segments, x_bounds, u_bounds, path_bounds, constrained,
                          geodesic_degree, penalty, energy_floor, jit, newton, plan_constraints)
        self.price = price
        # One distance: geodesics over paths inside the region that boxes the NLP's path nodes
        # (the metrics' certified region), for the measured state's d_1 and every check.
        self._distance = (
            BoxGeodesicSolver(
                self.segments[0].metric.M_casadi,
                self.n,
                DEFAULT_DEGREE if distance_degree is None else distance_degree,
                self.path_bounds,
            )
            if constrained
            else None
        )
        self._p1_prev: tuple[np.ndarray, np.ndarray] | None = None
        self._build(cost, max_iter, tol)
        self._last_u: np.ndarray | None = None
        self._last_sol: tuple[np.ndarray, np.ndarray] | None = None
        self._accurate = ([MultiStartDistance(sg.metric, self.n, DEFAULT_DEGREE, self.path_bounds)
                           for sg in self.segments] if constrained else [])
        if constrained:
            self._build_phase1()
            self._check = BoxGeodesicSolver(self.segments[0].metric.M_casadi, self.n, self.D,
                                            self.path_bounds)
        self._warm: dict | None = None
        self._last_target: np.ndarray | None = None

    def _init_common(self, process, segments, x_bounds, u_bounds, path_bounds, constrained,
                     geodesic_degree, penalty, energy_floor, jit, newton,
                     plan_constraints) -> None:
        """The attributes and checks both formulations share (see the class parameters)."""
        if plan_constraints not in PLAN_CONSTRAINTS:
            raise ValueError(f"mpc.plan_constraints: {plan_constraints!r} is not one of "
                             f"{PLAN_CONSTRAINTS}")
        self.process = process
        self.segments = list(segments)
        self.n, self.m = process.n, process.m
        self.x_bounds = np.asarray(x_bounds, float).reshape(self.n, 2)
        self.u_bounds = np.asarray(u_bounds, float).reshape(self.m, 2)
        self.path_bounds = (self.x_bounds if path_bounds is None
                            else np.asarray(path_bounds, float).reshape(self.n, 2))
        self.constrained = constrained
        self.D = int(geodesic_degree)
        self.penalty = float(penalty)
        self.energy_floor = float(energy_floor)
        if constrained and any(s.metric is None for s in self.segments):
            raise ValueError("every segment needs a metric when constrained=True")
        self.N = sum(s.N for s in self.segments)
        self.jit = jit
        self.use_newton = bool(newton)
        self.plan_constraints = plan_constraints
        self.phase1_tol = 1e-6
        self.price: PriceProfile | None = None

    def stage_weights(self, t: float) -> np.ndarray:
        """The weights of the predicted steps' terms of (multi_cost) for a plan made at time
        ``t``: ``pbar_j tau_j / tau_Delta`` under :attr:`price`, else 1 (the paper)."""
        return stage_weights(self.price, t, self._plan_t, self.segments[0].tau)

    # ----------------------------------------------------------------------------------------
    def _build(self, cost: CostFn, max_iter: int, tol: float) -> None:
        n, m = self.n, self.m
        xk = ca.SX.sym("x_k", n)
        xs = ca.SX.sym("x_star", n)
        E0 = ca.SX.sym("E0")  # d_1(x_k, x*)^2
        E_ref = ca.SX.sym("E_ref")  # max(E0, floor): the slacks are relative to it
        E1_rhs = ca.SX.sym("E1_rhs")  # max((1 - beta_1) E0, least achievable E_1) (phase 1)
        cw = ca.SX.sym("stage_weights", self.N)  # (multi_cost)'s weights (ccmpc.control.economics)
        w, lbw, ubw, g, lbg, ubg = [], [], [], [], [], []
        self._idx: dict[str, list] = {"u": [], "x": [], "path": [], "slack": []}
        nw = 0

        def add(var, lb, ub, kind):
            nonlocal nw
            w.append(var)
            lbw.extend(np.broadcast_to(lb, var.shape[0] * var.shape[1]).ravel().tolist())
            ubw.extend(np.broadcast_to(ub, var.shape[0] * var.shape[1]).ravel().tolist())
            size = var.numel()
            self._idx[kind].append(slice(nw, nw + size))
            nw += size

        J = 0
        x = xk
        t = 0.0
        self._plan_t = [0.0]
        slack_terms = []
        self._E1_expr = None
        self._rhs_paths: list[tuple[int, int]] = []  # (segment, index of the start in plan_x)
        rhs_energies = []
        k_state = 0
        for i, seg in enumerate(self.segments):
            step = self.process.casadi_step(seg.tau)
            M = seg.metric.M_casadi if self.constrained else None
            E_prev = None
            if self.constrained:
                if i == 0:
                    E_prev = E0
                else:  # geodesic (with first-order conditions) from the segment's first state
                    E_prev = self._path(x, xs, M, add, g, lbg, ubg, kkt=True)
                    self._rhs_paths.append((i, k_state))
                    rhs_energies.append(E_prev)
            for j in range(seg.N):
                u = ca.SX.sym(f"u_{i}_{j}", m)
                add(u, self.u_bounds[:, 0], self.u_bounds[:, 1], "u")
                xn = ca.SX.sym(f"x_{i}_{j + 1}", n)
                add(xn, self.x_bounds[:, 0], self.x_bounds[:, 1], "x")
                g.append(step(x, u) - xn)
                lbg.extend([0.0] * n)
                ubg.extend([0.0] * n)
                J = J + cw[len(self._idx['u']) - 1] * cost(x, u, seg.tau)
                if self.constrained:
                    last = j == seg.N - 1
                    E_next = self._path(xn, xs, M, add, g, lbg, ubg, kkt=not last)
                    if not last:
                        self._rhs_paths.append((i, k_state + 1))
                        rhs_energies.append(E_next)
                    if i == 0 and j == 0:
                        # hard: E1_rhs is achievable by construction (phase 1)
                        self._E1_expr = E_next
                        g.append((E_next - E1_rhs) / E_ref)
                    else:
                        s = ca.SX.sym(f"s_{i}_{j}")
                        add(s, 0.0, np.inf, "slack")
                        slack_terms.append(s)
                        if self.plan_constraints == "relative":
                            # relative to E_ref = d_1(x_k, x*)^2: the solver's tolerance is
                            # relative, so the plan holds near the target too
                            g.append((E_next - (1.0 - seg.beta) * E_prev) / E_ref - s)
                        else:  # in energy units: below d ~ 1e-3 under the solver's tolerance
                            g.append(E_next - (1.0 - seg.beta) * E_prev - s * E_ref)
                    lbg.append(-np.inf)
                    ubg.append(0.0)
                    E_prev = E_next
                x = xn
                k_state += 1
                t += seg.tau
                self._plan_t.append(t)
        if slack_terms:
            J = J + self.penalty * ca.sum1(ca.vertcat(*slack_terms))
        wv = ca.vertcat(*[ca.vec(v) for v in w])
        p = ca.vertcat(xk, xs, E0, E_ref, E1_rhs, cw)
        nlp = {"x": wv, "f": J, "g": ca.vertcat(*g), "p": p}
        opts = ipopt_options(max_iter, tol)
        if self.jit:
            opts.update(
                {
                    "jit": True,
                    "compiler": "shell",
                    "jit_options": {"flags": ["-O1"], "verbose": False},
                }
            )
        self.solver = ca.nlpsol("ccmpc", "ipopt", nlp, opts)
        self.solver_cold = ca.nlpsol("ccmpc_cold", "ipopt", nlp, cold_options(opts))
        self._E_rhs = ca.Function("E_rhs", [wv, p], [ca.vertcat(*rhs_energies)
                                                      if rhs_energies else ca.SX(0, 1)])
        self._finish_build(lbw, ubw, lbg, ubg, nw, wv, p)
        self._newton = (ActiveSetNewton(nlp, self._lbw, self._ubw, self._lbg, self._ubg)
                        if self.use_newton else None)

    def _finish_build(self, lbw, ubw, lbg, ubg, nw, wv, p) -> None:
        self._lbw, self._ubw = np.array(lbw), np.array(ubw)
        self._lbg, self._ubg = np.array(lbg), np.array(ubg)
        self.nw, self.ng = nw, len(lbg)
        self._E1 = (
            ca.Function("E1", [wv, p], [self._E1_expr]) if self._E1_expr is not None else None
        )
        self._plan_t = np.array(self._plan_t)

    def _path(self, x0, xs, M, add, g, lbg, ubg, kkt: bool):
        n, D = self.n, self.D
        z = ca.SX.sym("path", (D - 1) * n)
        add(
            z,
            np.tile(self.path_bounds[:, 0], D - 1),
            np.tile(self.path_bounds[:, 1], D - 1),
            "path",
        )
        C = assemble_path(x0, ca.reshape(z, n, D - 1).T, xs)
        E = energy(M, C)
        if kkt:  # first-order conditions of a geodesic: grad_z E = 0
            g.append(ca.gradient(E, z))
            lbg.extend([0.0] * z.numel())
            ubg.extend([0.0] * z.numel())
        return E

    # ----------------------------------------------------------------------------------------
    def distance(self, x: np.ndarray, x_star: np.ndarray) -> float:
        """``d_1(x, x*)`` under the first segment's metric (accurate geodesic solve)."""
        if self._distance is None:
            return float("nan")
        return self._distance.distance(x, x_star)

    def _initial_guess(self, x: np.ndarray, x_star: np.ndarray, u_guess: np.ndarray) -> np.ndarray:
        w0 = np.zeros(self.nw)
        for sl in self._idx["u"]:
            w0[sl] = u_guess
        # predicted states: simulate the guess input
        xi = x.copy()
        xs_pred = []
        k = 0
        for seg in self.segments:
            for _ in range(seg.N):
                xi = np.clip(
                    self.process.step(xi, u_guess, seg.tau),
                    self.x_bounds[:, 0],
                    self.x_bounds[:, 1],
                )
                w0[self._idx["x"][k]] = xi
                xs_pred.append(xi)
                k += 1
        s_int = np.sin(np.pi * np.arange(1, self.D) / (2 * self.D)) ** 2
        starts = self._path_starts(x, xs_pred) if self.constrained else []
        for sl, a in zip(self._idx["path"], starts, strict=True):
            nodes = a[None, :] + s_int[:, None] * (x_star - a)[None, :]
            w0[sl] = nodes.ravel()
        return w0

    def _path_starts(self, x: np.ndarray, xs_pred: list[np.ndarray]) -> list[np.ndarray]:
        starts = []
        k = 0
        prev = x
        for i, seg in enumerate(self.segments):
            if i > 0:
                starts.append(prev)
            for _ in range(seg.N):
                starts.append(xs_pred[k])
                prev = xs_pred[k]
                k += 1
        return starts

    def solve(
        self, x: np.ndarray, x_star: np.ndarray, u_star: np.ndarray | None = None,
        t: float = 0.0,
    ) -> MPCResult:
        """Solve (EMPC) at the measured state ``x`` for the target ``x*``; warm-started.
        ``t`` is the time of the measurement (it sets the stage weights of a price)."""
        x = np.asarray(x, float).reshape(self.n)
        x_star = np.asarray(x_star, float).reshape(self.n)
        u_star = (
            np.asarray(u_star, float).reshape(self.m)
            if u_star is not None
            else self.process.equilibrium_input(x_star)
        )
        t0 = time.perf_counter()
        d0 = self.distance(x, x_star) if self.constrained else float("nan")
        E0 = d0 * d0 if self.constrained else 0.0
        target_changed = self._last_target is None or not np.allclose(x_star, self._last_target)
        if self._warm is None or target_changed:
            w0 = self._initial_guess(x, x_star, u_star)
            args = {}
        else:
            w0 = self._warm["x"]
            args = {"lam_x0": self._warm["lam_x"], "lam_g0": self._warm["lam_g"]}
        E1_rhs = (1.0 - self.segments[0].beta) * E0
        cw = self.stage_weights(t)
        relaxed = False
        if args and self._newton is not None:
            # Fast path: Newton on the KKT system with the previous active set and the hard
            # first-step bound; a verified result is a strict local minimiser of this NLP (and
            # proves the hard constraint feasible, so phase 1 is not needed).
            p = np.concatenate([x, x_star, [E0, max(E0, self.energy_floor), E1_rhs], cw])
            nr = self._newton.solve(w0, args["lam_x0"], args["lam_g0"], p)
            if nr.success:
                sol = {"x": nr.w, "f": nr.f, "lam_x": nr.lam_x, "lam_g": nr.lam_g}
                return self._finish(x, x_star, E0, d0, p, w0, sol, "solved", nr.iterations,
                                    t0, relaxed=False, newton=True)
        if self.constrained and not self._hard_feasible(x, x_star, u_star, E1_rhs):
            E1_min = self._least_first_energy(x, x_star, u_star)
            relaxed = E1_min * (1.0 + self.phase1_tol) > E1_rhs
            E1_rhs = max(E1_rhs, E1_min * (1.0 + self.phase1_tol))
        p = np.concatenate([x, x_star, [E0, max(E0, self.energy_floor), E1_rhs], cw])
        sol, stats, status = self._run(w0, p, args)
        iterations = int(stats.get("iter_count", 0))
        if args and self.constrained and not self._clean(sol, status):
            # The warm start can sit in a local solution that relaxes later constraints a lot
            # (a review found the cost growing 1e3-fold over steps): solve cold as well and keep
            # the cheaper of the two.
            alt = self._run(self._initial_guess(x, x_star, u_star), p, {})
            iterations += int(alt[1].get("iter_count", 0))
            if alt[2] in SUCCESS and (
                status not in SUCCESS or float(alt[0]["f"]) < float(sol["f"])
            ):
                sol, stats, status = alt
        return self._finish(x, x_star, E0, d0, p, w0, sol, status, iterations, t0,
                            relaxed=relaxed, newton=False)

    def _finish(self, x, x_star, E0, d0, p, w0, sol, status, iterations, t0, *, relaxed,
                newton) -> MPCResult:
        """Keep the warm start and assemble the :class:`MPCResult` of a solve."""
        elapsed = time.perf_counter() - t0
        wopt = w0 if sol is None else np.array(sol["x"]).ravel()
        if self._clean(sol, status) and not relaxed:
            self._warm = {
                "x": wopt,
                "lam_x": np.array(sol["lam_x"]).ravel(),
                "lam_g": np.array(sol["lam_g"]).ravel(),
            }
            self._last_target = x_star.copy()
        else:
            self._warm = None
        u_plan = np.array([wopt[sl] for sl in self._idx["u"]]).reshape(self.N, self.m)
        x_plan = np.vstack([x] + [wopt[sl] for sl in self._idx["x"]])
        slack = np.array([wopt[sl][0] for sl in self._idx["slack"]])
        d1 = (
            float(np.sqrt(max(0.0, float(self._E1(wopt, p)))))
            if self._E1 is not None
            else float("nan")
        )
        u0 = np.clip(u_plan[0], self.u_bounds[:, 0], self.u_bounds[:, 1])
        self._last_sol = (wopt, p) if sol is not None else None
        res = MPCResult(
            u=u0,
            status=status,
            solve_time_s=elapsed,
            iterations=iterations,
            cost=float(sol["f"]) if sol is not None else float("nan"),
            slack=slack,
            distance0=d0,
            distance1=d1,
            plan_t=self._plan_t.copy(),
            plan_x=x_plan,
            plan_u=u_plan,
        )
        res._rhs0 = (1.0 - self.segments[0].beta) * E0
        res.relaxed = relaxed
        res.newton = newton
        self._last_u = u0.copy() if res.success else None
        return res

    def _build_phase1(self) -> None:
        """Phase 1: ``min_{u in U} d_1(F(x_k, u, tau_1), x*)^2`` with a free path (no KKT
        needed: minimising over the path too gives the geodesic)."""
        n, m, D = self.n, self.m, self.D
        seg = self.segments[0]
        xk, xs = ca.SX.sym("x_k", n), ca.SX.sym("x_star", n)
        u = ca.SX.sym("u", m)
        z = ca.SX.sym("path", (D - 1) * n)
        xn = self.process.casadi_step(seg.tau)(xk, u)
        E = energy(seg.metric.M_casadi, assemble_path(xn, ca.reshape(z, n, D - 1).T, xs))
        nlp = {"x": ca.vertcat(u, z), "f": E, "p": ca.vertcat(xk, xs)}
        opts = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes",
                "ipopt.tol": 1e-10, "ipopt.max_iter": 100, "error_on_fail": False}
        self._phase1 = ca.nlpsol("ccmpc_phase1", "ipopt", nlp, opts)
        self._p1_lb = np.concatenate([self.u_bounds[:, 0], np.tile(self.path_bounds[:, 0], D - 1)])
        self._p1_ub = np.concatenate([self.u_bounds[:, 1], np.tile(self.path_bounds[:, 1], D - 1)])

    def _hard_feasible(self, x: np.ndarray, x_star: np.ndarray, u_star: np.ndarray,
                       E1_rhs: float) -> bool:
        """Cheap sufficient test that the hard first-step constraint is feasible: some candidate
        input (the last applied one, ``u*``) already meets it with the NLP's own discretisation
        (degree ``D`` paths), so phase 1 can be skipped."""
        candidates = [u_star] if self._last_u is None else [self._last_u, u_star]
        for u in candidates:
            u = np.clip(u, self.u_bounds[:, 0], self.u_bounds[:, 1])
            xn = np.asarray(self.process.step(x, u, self.segments[0].tau), float).ravel()
            res = self._check.solve(xn, x_star)
            if res.converged and res.energy <= E1_rhs * (1.0 - self.phase1_tol):
                return True
        return False

    def _least_first_energy(self, x: np.ndarray, x_star: np.ndarray, u_star: np.ndarray) -> float:
        """Least achievable first-step energy over ``U`` (phase 1), warm-started from the
        previous phase-1 solution (input and path) while the target is unchanged, else from
        ``u*`` and a straight path."""
        D = self.D
        if self._p1_prev is not None and np.allclose(self._p1_prev[1], x_star):
            w0 = self._p1_prev[0]
        else:
            s_int = np.sin(np.pi * np.arange(1, D) / (2 * D)) ** 2
            u0 = np.clip(u_star, self.u_bounds[:, 0], self.u_bounds[:, 1])
            xn = np.asarray(self.process.step(x, u0, self.segments[0].tau), float).ravel()
            z0 = (xn[None, :] + s_int[:, None] * (x_star - xn)[None, :]).ravel()
            w0 = np.concatenate([u0, z0])
        sol = self._phase1(x0=w0, lbx=self._p1_lb, ubx=self._p1_ub, p=np.concatenate([x, x_star]))
        if not self._phase1.stats()["success"]:  # phase 1 failed: keep the hard constraint
            self._p1_prev = None
            return 0.0
        self._p1_prev = (np.array(sol["x"]).ravel(), x_star.copy())
        return float(sol["f"])

    def _clean(self, sol: Any, status: str) -> bool:
        """Success with every later slack (relative) below 1e-6: a solution worth warm-starting
        from."""
        if sol is None or status not in SUCCESS:
            return False
        w = np.array(sol["x"]).ravel()
        return all(float(w[sl][0]) <= 1e-6 for sl in self._idx["slack"])

    def plan_excess(self, res: MPCResult, x_star: np.ndarray) -> float:
        """Largest ``E(c)/d^2 - 1`` over the plan's right-hand-side paths: 0 when each is the
        minimising geodesic; positive when the NLP settled on a non-minimal critical path (the
        first-order conditions admit those), which loosens that later constraint. The first step
        is not affected (its right-hand side is the accurate ``d_1(x_k, x*)``)."""
        if not self.constrained or not self._rhs_paths or self._last_sol is None:
            return 0.0
        energies = np.array(self._E_rhs(*self._last_sol)).ravel()
        worst = 0.0
        for (i, k), E in zip(self._rhs_paths, energies, strict=True):
            d = self._accurate[i].distance(res.plan_x[k], x_star)
            if d > 1e-9:
                worst = max(worst, float(E) / (d * d) - 1.0)
        return worst

    def plan_check(self, res: MPCResult, x_star: np.ndarray, rtol: float = 1e-3,
                   atol_rel: float = 1e-4, starts: int | None = None,
                   hints: dict | None = None) -> tuple[int, int, float]:
        """The library's independent check of the plan ``res`` (shrinking_Rdist,
        :func:`ccmpc.control.plan_check.check_plan`) with this MPC's accurate distances;
        nothing to check without contraction constraints."""
        if not self.constrained:
            return 0, 0, float("nan")
        return check_plan(self.segments, self._accurate, res, x_star,
                          energy_floor=self.energy_floor, rtol=rtol, atol_rel=atol_rel,
                          starts=starts, hints=hints)

    def _run(self, w0: np.ndarray, p: np.ndarray, args: dict) -> tuple[Any, dict, str]:
        solver = self.solver if args else self.solver_cold
        try:
            sol = solver(x0=w0, lbx=self._lbw, ubx=self._ubw, lbg=self._lbg,
                              ubg=self._ubg, p=p, **args)
            stats = solver.stats()
            return sol, stats, from_ipopt(stats)
        except RuntimeError as exc:  # pragma: no cover - CasADi raises on NaN evaluations
            return None, {"iter_count": 0, "error": str(exc)}, "solver_failed"

    def reset(self) -> None:
        """Forget warm starts (between closed-loop runs)."""
        self._warm = None
        self._last_target = None
        self._p1_prev = None
        self._last_u = None
        self._last_sol = None
        for solver in self._accurate:
            solver.reset()
        if self.constrained:
            self._check.reset()
        if self._distance is not None:
            self._distance.reset()



PATHS_CHANGE = {"plan_constraints": "absolute", "geodesic_degree": 4}
"""The former core's own ``mpc:`` options (absolute plan constraints, degree-4 paths)."""


def paths_policy(spec: dict, case: Any, metrics: list[Any], cls: type = ContractionMPC) -> Any:
    """The policy of a run as the library built it with ``mpc.formulation: paths``: the
    former core ``cls`` under the case's ``mpc:`` options
    (:class:`ccmpc.simulation.case.CaseSettings`), the contraction fallback."""
    from ccmpc.control.contraction import ContractionController
    from ccmpc.simulation.loop import MPCPolicy

    fallback = ContractionController(metrics[0], case.plant.equilibrium_input, case.u_bounds,
                                     n=case.plant.n, box=case.region)
    segs = [Segment(s["tau"], s["N"], s["beta"], m)
            for s, m in zip(spec["segments"], metrics, strict=True)]
    m = case.mpc
    mpc = cls(case.model, segs, case.x_bounds, case.u_bounds, path_bounds=case.region,
              constrained=spec["controller"] == "mpc", cost=case.cost.stage_cost(),
              price=case.price, geodesic_degree=m.geodesic_degree, penalty=m.penalty,
              max_iter=m.max_iter, newton=m.newton, plan_constraints=m.plan_constraints)
    return MPCPolicy(mpc, fallback=fallback, name=spec["controller"])


def run_paths_case(spec: dict, cfg: dict, metrics: list[Any]) -> tuple[Any, dict]:
    """:func:`ccmpc.simulation.run_case` with the former core as the run's policy."""
    from unittest import mock

    from ccmpc.simulation.case import run_case

    with mock.patch("ccmpc.simulation.case.build_policy", paths_policy):
        return run_case(spec, cfg, metrics)
