"""The contraction-constrained multi-timescale MPC (EMPC), each squared distance an implicit
function of the predicted state.

Formulation
-----------
Decision variables: inputs ``u_{i,j}``, predicted states ``x_{i,j+1}`` (multiple shooting over
the non-uniform horizon, (multi_stage_state)) and slacks; no path variables. For every
predicted state ``x`` with the metric ``M_i`` of its segment ("slot"), ``D_i(x) = d_i(x, x*)^2``
is the least discrete energy over paths inside the certified region
(:class:`ccmpc.geodesic.SquaredDistance`: the same CGL discretisation and box as every other
distance of the project), with gradient from the first variation and Hessian from the
implicit-function theorem on the path's optimality conditions. The contraction constraints
(shrinking_Rdist), squared and relative to ``E_ref = max(d_1(x_k, x*)^2, floor)``::

    (D_1(x_{1,1}) - E1_rhs) / E_ref <= 0                                    (applied step, hard)
    (D_i(x_{i,j+1}) - (1 - beta_i) D_i(x_{i,j})) / E_ref <= s_{i,j},   s >= 0     (the plan)

with ``E1_rhs = (1 - beta_1) d_1(x_k, x*)^2`` (raised to the least achievable value when no
``u`` in ``U`` meets it: phase 1, the step is then ``relaxed``). Because every ``D`` is the
minimising path's energy (never a longer critical path: the NLP has no path variables it could
move to one), both sides of every planned constraint are the distance itself, and dividing by
``E_ref`` makes the solver's tolerance relative to the step, so the plan holds near the target.

How the NLP sees ``D``: as a parameterised second-order model around the current states,
``D(x) ~ D(xb) + g^T (x - xb) + (x - xb)^T H (x - xb) / 2``, whose parameters
``(xb, D, g, H)`` are refreshed by the geodesic solver (warm-started from the last paths) at
every evaluation. At ``x = xb`` the model's value, gradient and Hessian are exactly those of
``D``; so the Newton iteration on the KKT equations (:class:`ccmpc.control.kkt.ActiveSetNewton`,
with the parameters refreshed before every evaluation) is Newton's method on the true problem, and
its final checks (feasibility, multiplier signs, second-order sufficiency) are made with the
true ``D``. Cold steps (first step, a new target, a rejected Newton result) run the general NLP
solver (``mpc.nlp_solver``: CasADi's exact-Hessian SQP with the ``qrqp`` QP solver, or IPOPT) on
the model (Hessians projected to be positive semidefinite, so the model is a convex quadratic),
re-expand it at that solution, and finish with the Newton iteration on the true problem.

Minimality: at the first evaluation of each step every slot's path starts from the least energy
among its last path shifted to the new endpoints, the straight line and the L-shaped paths
(``SquaredDistance.check_starts``); within a step the paths are continued (warm starts). The
closed loop (:mod:`ccmpc.simulation`) measures what remains (``plan_excess``) and checks every
plan with distances of its own (:mod:`ccmpc.control.plan_check`).
"""

from __future__ import annotations

import math
import time
from types import SimpleNamespace
from typing import Any

import casadi as ca
import numpy as np

from ccmpc.control.clock import StepClock
from ccmpc.control.economics import CostFn, PriceProfile, input_energy, stage_weights
from ccmpc.control.kkt import ActiveSetNewton
from ccmpc.control.plan_check import check_plan
from ccmpc.control.result import ColdReason, MPCResult, Segment
from ccmpc.control.settings import MPCSettings, cold_options, ipopt_options, sqp_options
from ccmpc.control.status import from_ipopt
from ccmpc.geodesic import (
    MultiStartDistance,
    SquaredDistance,
    uniform_matrix,
)
from ccmpc.processes.base import Process
from ccmpc.status import SUCCESS, Status
from ccmpc.synthesis.metric import shared_coefficients
from ccmpc.synthesis.model_error import ModelErrorBound

__all__ = ["NEWTON_MAX_ITER", "PLAN_TOL", "UNROLL", "ImplicitContractionMPC"]

MARGIN_SMOOTHING = 1e-3
"""The margin's ``|u - u*|`` is smoothed to ``sqrt(du^2 + eps^2)`` with
``Gamma_u eps = MARGIN_SMOOTHING a``: sound (an upper bound), at most this fraction of the
allowance ``a`` per input, and smooth on the allowance's own scale."""
SQP_MAX_ITER = 20
"""Iterations of the SQP (``mpc.nlp_solver``) before IPOPT takes over."""

SQP_MAX_SIZE = 100
"""``mpc.nlp_solver: auto`` uses the SQP for NLPs of at most this many variables plus
constraints (MPC(1,10) of the tanks: 27; MPC(1) with N = 31: 278, where IPOPT is faster)."""

PLAN_TOL = 1e-10
"""Tolerance of the planned (later) relative contraction constraints, in units of ``E_ref``."""

NEWTON_MAX_ITER = 20
"""Newton iterations (all active-set rounds together) of the verified KKT step. Cold finishes
of long horizons converge quadratically over two or three active sets in 11-13 iterations; a
budget of 10 cut them off and handed them to IPOPT (slower: docs/performance.md)."""

UNROLL = 5
"""Newton steps (compiled calls) of a fast geodesic solve before the careful method
(:class:`ccmpc.geodesic.SquaredDistance`)."""
MARGIN_SAMPLES = 8
"""Samples per node of the geodesic where the margin evaluates its model-error bound along
the path (:meth:`ImplicitContractionMPC._set_margin`)."""


class _Rows:
    """The NLP's variables ``w`` with their bounds and index blocks (``u``, ``x``, ``slack``)
    and its constraints ``g`` with theirs, in the order they are added."""

    def __init__(self) -> None:
        self.w: list = []
        self.lbw: list[float] = []
        self.ubw: list[float] = []
        self.g: list = []
        self.lbg: list[float] = []
        self.ubg: list[float] = []
        self.idx: dict[str, list] = {"u": [], "x": [], "slack": []}
        self.nw = 0

    def add(self, var: Any, lb: Any, ub: Any, kind: str) -> None:
        """Append the variable ``var`` with its bounds to the block ``kind``."""
        self.w.append(var)
        self.lbw.extend(np.broadcast_to(lb, var.numel()).tolist())
        self.ubw.extend(np.broadcast_to(ub, var.numel()).tolist())
        self.idx[kind].append(slice(self.nw, self.nw + var.numel()))
        self.nw += var.numel()


class ImplicitContractionMPC:
    """Contraction-constrained multi-timescale MPC (EMPC) with implicit squared distances.

    Parameters
    ----------
    process : Process
        Prediction model (its own discretisation; independent of the plant's).
    segments : list of Segment
        The non-uniform horizon, each with its metric. One segment of ``N = k_hat`` steps of
        ``tau_Delta`` is the single-timescale ``MPC(tau_Delta)``.
    x_bounds, u_bounds : (n, 2), (m, 2) arrays
        The sets ``X`` and ``U`` (boxes).
    path_bounds : (n, 2) array, optional
        The region whose paths define every distance (the metrics' certified region);
        default ``X``.
    cost : callable
        ``l(x, u, tau)`` (:func:`ccmpc.control.economics.make_cost`).
    price : PriceProfile, optional
        A known price ``p(t)``: the term of predicted step ``j`` is weighted by
        ``pbar_j tau_j / tau_Delta`` (:mod:`ccmpc.control.economics`); ``solve(..., t=)``
        gives the time. Default none: (multi_cost) as in the paper.
    settings : MPCSettings
        Every option and its default (:class:`ccmpc.control.settings.MPCSettings`).
    model_error : ModelErrorBound, optional
        The first segment's certified one-step model-error bound, needed with
        ``settings.margin.enabled``: the applied step's constraint is then
        ``d_1(x_{1,1}) + Gamma_u |u - u*| <= (sqrt(1 - beta_c) - Gamma_x) d_1(x_k)``
        (:class:`~ccmpc.control.settings.MarginSettings`), so the plant contracts.
    """

    constrained = True
    """The contraction constraints are imposed: the closed loop checks every plan."""

    def __init__(
        self,
        process: Process,
        segments: list[Segment],
        x_bounds: np.ndarray,
        u_bounds: np.ndarray,
        *,
        path_bounds: np.ndarray | None = None,
        cost: CostFn = input_energy,
        price: PriceProfile | None = None,
        settings: MPCSettings | None = None,
        model_error: ModelErrorBound | None = None,
    ) -> None:
        self.settings = s = settings or MPCSettings()
        self.margin = s.margin.enabled
        if self.margin and model_error is None:
            raise ValueError("mpc.margin: the first segment's metric carries no model-error "
                             "bound (model_error) to tighten its constraint with")
        # the margin's path (_set_margin): its Jacobians built (compiled) now, not in a step
        self.model_error = (model_error.prepared(MARGIN_SAMPLES * (int(s.geodesic_degree) + 1),
                                                 s.compile) if self.margin else model_error)
        beta_c = s.margin.constraint_beta
        self.rate_c = math.sqrt(1.0 - (segments[0].beta if beta_c is None else float(beta_c)))
        self.process = process
        self.segments = list(segments)
        if any(sg.metric is None for sg in self.segments):
            raise ValueError("segments: every segment needs a metric (the contraction "
                             "constraints); the unconstrained baseline is EconomicMPC")
        self.n, self.m = process.n, process.m
        self.x_bounds = np.asarray(x_bounds, float).reshape(self.n, 2)
        self.u_bounds = np.asarray(u_bounds, float).reshape(self.m, 2)
        self.path_bounds = (self.x_bounds if path_bounds is None
                            else np.asarray(path_bounds, float).reshape(self.n, 2))
        self.N = sum(sg.N for sg in self.segments)
        self.D = int(s.geodesic_degree)
        self.penalty = float(s.penalty)
        self.energy_floor = float(s.energy_floor)
        self.plan_constraints = s.plan_constraints
        self.phase1_tol = float(s.phase1_tol)
        self.use_newton = bool(s.newton)
        self.rounds = int(s.rounds)
        self.price = price
        # one distance per segment metric: region-boxed, degree D, compiled (one library for
        # every metric of one shape, its numbers an input, when it offers them)
        self._sd = [SquaredDistance(sg.metric.M_casadi, self.n, self.D, self.path_bounds,
                                    compile=s.compile, unroll=UNROLL,
                                    coefficients=shared_coefficients(sg.metric))
                    for sg in self.segments]
        self.clock = StepClock()  # each solve's time by part (MPCResult.time_parts)
        for sd in self._sd:
            sd.solve = self.clock.timed("distance", sd.solve)
        self._slots = self._make_slots()
        self._build(cost, s.compile)
        # the plan check's distances at the accurate degree; minimality at the NLP's own
        self._accurate = self._independent_distances(s.distance, s.compile)
        self._minimal = self._independent_distances(self.D, s.compile)
        self.reset()

    def _independent_distances(self, degree: int, compile: bool) -> list[MultiStartDistance]:
        """Per segment, a multi-start distance of its own (the plan check's, independent of the
        NLP's) at ``degree`` in the region, compiled as the MPC is (one library per metric
        shape and degree)."""
        return [MultiStartDistance(sg.metric, self.n, degree, self.path_bounds, compile=compile)
                for sg in self.segments]

    @property
    def plan_t(self) -> np.ndarray:
        """Times of the predicted states relative to now, ``(N + 1,)``."""
        return self._plan_t

    def stage_weights(self, t: float) -> np.ndarray:
        """The weights of the predicted steps' terms of (multi_cost) for a plan made at time
        ``t``: ``pbar_j tau_j / tau_Delta`` under :attr:`price`, else 1 (the paper)."""
        return stage_weights(self.price, t, self._plan_t, self.segments[0].tau)

    # ----------------------------------------------------------------------------------------
    def _make_slots(self) -> list[np.ndarray]:
        """Per segment ``i``, the plan indices ``k`` (``plan_x[k]``, ``k >= 1``) whose
        ``D_i`` the constraints use: the segment's states, its first one included unless it
        is the measured state."""
        out, k = [], 0
        for i, seg in enumerate(self.segments):
            first = k if i > 0 else 1
            out.append(np.arange(first, k + seg.N + 1))
            k += seg.N
        return out

    def _build(self, cost: CostFn, compile: bool) -> None:
        """Assemble the NLP of (EMPC) over the horizon (:meth:`_horizon`), its solvers, and the
        maps from its variables to the plan and to the slots' states."""
        n, m = self.n, self.m
        sy = SimpleNamespace(xk=ca.SX.sym("x_k", n), xs=ca.SX.sym("x_star", n))
        sy.E0, sy.E_ref, sy.E1_rhs = ca.SX.sym("E0"), ca.SX.sym("E_ref"), ca.SX.sym("E1_rhs")
        sy.cw = ca.SX.sym("stage_weights", self.N)  # (multi_cost)'s weights, last in p
        # the margin: a = (rate_c - Gamma_x) d_1(x_k), Gamma_u, u* (before the weights in p)
        sy.m_a, sy.m_gu = ca.SX.sym("margin_a"), ca.SX.sym("margin_gu", m)
        sy.m_us = ca.SX.sym("u_star", m)
        slot_p, model = self._slot_models()
        rows = _Rows()
        self._idx = rows.idx
        J = self._horizon(cost, sy, model, rows)
        wv = ca.vertcat(*[ca.vec(v) for v in rows.w])
        margin_p = [sy.m_a, sy.m_gu, sy.m_us] if self.margin else []
        p = ca.vertcat(sy.xk, sy.xs, sy.E0, sy.E_ref, sy.E1_rhs, *slot_p, *margin_p, sy.cw)
        self._np = p.numel()
        self._p_margin = self._np - self.N - (1 + 2 * m) if self.margin else None
        nlp = {"x": wv, "f": J, "g": ca.vertcat(*rows.g), "p": p}
        self._make_solvers(nlp, rows.nw + len(rows.lbg))
        self._lbw, self._ubw = np.array(rows.lbw), np.array(rows.ubw)
        self._lbg, self._ubg = np.array(rows.lbg), np.array(rows.ubg)
        self.nw, self.ng = rows.nw, len(rows.lbg)
        self._gfun = ca.Function("ccmpc_implicit_g", [wv, p], [nlp["g"]])
        self._plan_t = np.array(self._plan_t)
        # index of each slot's state in w (k >= 1: the x block of step k - 1)
        x_start = np.array([sl.start for sl in self._idx["x"]])
        self._slot_w = [x_start[ks - 1][:, None] + np.arange(n) for ks in self._slots]
        self._newton = (ActiveSetNewton(nlp, self._lbw, self._ubw, self._lbg, self._ubg,
                                        max_iter=NEWTON_MAX_ITER, compile=compile,
                                        refresh=self._refresh, clock=self.clock)
                        if self.use_newton else None)

    def _slot_models(self) -> tuple[list, Any]:
        """Every slot's parameters (expansion point, value, gradient, Hessian of ``D``) and
        ``model(i, k, x)``: segment ``i``'s second-order model of ``D`` at plan index ``k``."""
        n = self.n
        slot_p, models = [], []
        for i in range(len(self.segments)):
            per = []
            for _ in self._slots[i]:
                xb, Dv = ca.SX.sym("xb", n), ca.SX.sym("D")
                gv, Hv = ca.SX.sym("g", n), ca.SX.sym("H", n, n)
                slot_p.append(ca.vertcat(xb, Dv, gv, ca.vec(Hv)))
                per.append((xb, Dv, gv, Hv))
            models.append(per)
        self._slot_size = 2 * n + 1 + n * n
        self._p_base = 2 * n + 3

        def model(i: int, k: int, x: Any) -> Any:
            xb, Dv, gv, Hv = models[i][int(np.flatnonzero(self._slots[i] == k)[0])]
            dx = x - xb
            return Dv + ca.dot(gv, dx) + 0.5 * ca.bilin(Hv, dx, dx)

        return slot_p, model

    def _horizon(self, cost: CostFn, sy: SimpleNamespace, model: Any, rows: _Rows) -> Any:
        """The horizon's variables and rows, step by step (multi_stage_state): the input, the
        next state, the dynamics and the contraction row (:meth:`_contraction_row`); returns
        the cost (multi_cost) with the slacks' penalty."""
        n, m = self.n, self.m
        J, x, t, k = 0, sy.xk, 0.0, 0
        self._plan_t = [0.0]
        slacks = []
        self._con_rows = []
        for i, seg in enumerate(self.segments):
            step = self.process.casadi_step(seg.tau)
            for j in range(seg.N):
                u = ca.SX.sym(f"u_{i}_{j}", m)
                rows.add(u, self.u_bounds[:, 0], self.u_bounds[:, 1], "u")
                xn = ca.SX.sym(f"x_{i}_{j + 1}", n)
                rows.add(xn, self.x_bounds[:, 0], self.x_bounds[:, 1], "x")
                rows.g.append(step(x, u) - xn)
                rows.lbg.extend([0.0] * n)
                rows.ubg.extend([0.0] * n)
                J = J + sy.cw[k] * cost(x, u, seg.tau)
                s = self._contraction_row((i, j, k), seg, (x, u, xn), sy, model, rows)
                if s is not None:
                    slacks.append(s)
                x = xn
                k += 1
                t += seg.tau
                self._plan_t.append(t)
        if slacks:
            J = J + self.penalty * ca.sum1(ca.vertcat(*slacks))
        return J

    def _contraction_row(self, at: tuple[int, int, int], seg: Segment, xux: tuple,
                         sy: SimpleNamespace, model: Any, rows: _Rows) -> Any:
        """The contraction row (shrinking_Rdist) of step ``j`` of segment ``i`` (plan index
        ``k``): the applied step's hard row (with the margin, if on), else the plan's relative
        row with its slack (returned; None for the applied step)."""
        i, j, k = at
        x, u, xn = xux
        s = None
        D_next = model(i, k + 1, xn)
        if i == 0 and j == 0 and self.margin:
            # sqrt(du^2 + eps^2) >= |du|: a smooth upper bound, so still sound. eps
            # scales with the allowance a (near a target d and u - u* shrink together):
            # the bound exceeds Gamma_u |du| by at most MARGIN_SMOOTHING a per input,
            # and its curvature stays about 1 / (MARGIN_SMOOTHING a), not 1 / eps_u
            eps_u = 1e-9 * (self.u_bounds[:, 1] - self.u_bounds[:, 0])
            eps = ca.fmax(MARGIN_SMOOTHING * sy.m_a / ca.fmax(sy.m_gu, 1e-12), ca.DM(eps_u))
            du = ca.sqrt((u - sy.m_us) ** 2 + eps ** 2)
            # sqrt(D + 1e-14 E_ref) >= d: smooth at D = 0, and an upper bound
            d_next = ca.sqrt(ca.fmax(D_next, 0.0) + 1e-14 * sy.E_ref)
            rows.g.append((d_next + ca.dot(sy.m_gu, du) - sy.m_a) / ca.sqrt(sy.E_ref))
        elif i == 0 and j == 0:
            rows.g.append((D_next - sy.E1_rhs) / sy.E_ref)
        else:
            s = ca.SX.sym(f"s_{i}_{j}")
            rows.add(s, 0.0, np.inf, "slack")
            D_prev = sy.E0 if k == 0 else model(i, k, x)
            if self.plan_constraints == "relative":
                rows.g.append((D_next - (1.0 - seg.beta) * D_prev) / sy.E_ref - s)
            else:
                rows.g.append(D_next - (1.0 - seg.beta) * D_prev - s * sy.E_ref)
        self._con_rows.append(len(rows.lbg))
        rows.lbg.append(-np.inf)
        # the plan's rows to PLAN_TOL of E_ref (the independent plan check allows
        # 1e-4 d_0 in distance, ~1e-8 E_ref): far down a long horizon the planned
        # energies fall below what any solver resolves (k_hat = 101: 1e-16 E_ref)
        rows.ubg.append(PLAN_TOL if (i, j) != (0, 0) and self.plan_constraints == "relative"
                        else 0.0)
        return s

    def _make_solvers(self, nlp: dict, size: int) -> None:
        """IPOPT (warm and cold options) and, for ``mpc.nlp_solver`` (``auto``: NLPs of at
        most :data:`SQP_MAX_SIZE` variables plus constraints), the SQP."""
        s = self.settings
        opts = ipopt_options(s.max_iter, s.tol, s.ipopt)
        self.solver = ca.nlpsol("ccmpc_implicit", "ipopt", nlp, opts)
        self.solver_cold = ca.nlpsol("ccmpc_implicit_cold", "ipopt", nlp, cold_options(opts))
        # the SQP (mpc.nlp_solver): tried first on the convex model; IPOPT where it fails
        # (at most SQP_MAX_ITER iterations: where it converges it needs a handful). auto: the
        # SQP for small NLPs only, where its dense QPs beat IPOPT's overhead
        use_sqp = (s.nlp_solver == "sqpmethod"
                   or (s.nlp_solver == "auto" and size <= SQP_MAX_SIZE))
        self.solver_sqp = (ca.nlpsol("ccmpc_implicit_sqp", "sqpmethod", nlp,
                                     sqp_options(min(s.max_iter, SQP_MAX_ITER), s.tol))
                           if use_sqp else None)

    # ----------------------------------------------------------------------------------------
    def reset(self) -> None:
        """Forget warm starts (between closed-loop runs)."""
        self._warm = None
        self._last_target = None
        self._last_u = None
        self._last_sol = None
        self._paths: list[Any] = [None] * len(self.segments)
        self._fixed: list[Any] = [None] * len(self.segments)
        self._path0: Any = None
        self._fixed0: Any = None
        self._x_star = None
        self._fresh = True
        self._dist_ok = True
        self._values: list[np.ndarray] = [np.zeros(len(s)) for s in self._slots]
        self._memo: list[Any] = [None] * len(self.segments)
        self._problem = None
        self._u_fix = None
        self._feasible_u = None
        self._last_lam = None
        self._relaxed = False
        self._d_prev: float | None = None
        self._cold_reason = ""
        self._no_warm = ColdReason.NO_SOLUTION  # why there is no warm start (_why_cold)
        self.margin_log: list[dict] = []  # each solved step's margin (MPCResult.margin)
        for a in self._accurate + self._minimal:
            a.reset()

    def _refresh(self, w: np.ndarray, p: np.ndarray, psd: bool = False) -> None:
        """Expand every slot's model at the states of ``w`` (geodesic solves, warm-started);
        writes the slot parameters into ``p``."""
        n, ss, pos = self.n, self._slot_size, self._p_base
        ok = True
        fresh_used = False
        for i, sd in enumerate(self._sd):
            X = w[self._slot_w[i]]
            B = X.shape[0]
            memo = self._memo[i]
            if (memo is not None and memo[4] is psd and np.array_equal(memo[0], X)
                    and np.array_equal(memo[5], self._x_star)):  # the same states: the same D
                p[pos:pos + B * ss] = self._memo[i][1]
                pos += B * ss
                ok &= self._memo[i][2]
                continue
            # first new states of a step: check the line and the L-paths too; later ones
            # continue the paths (one Newton step per fast call)
            sd.check_starts = self._fresh
            r = sd.solve(X, self._x_star, warm=self._paths[i], warm_fixed=self._fixed[i])
            sd.check_starts = False
            fresh_used = True
            self._paths[i], self._fixed[i] = r.paths, r.fixed
            ok &= bool(r.converged.all())
            H = r.hess
            if psd:  # convex model for IPOPT: eigenvalues clipped at 0
                lam, V = self._eigh(H)
                H = np.einsum("bij,bj,bkj->bik", V, np.maximum(lam, 0.0), V)
            blk = np.concatenate([X, r.value[:, None], r.grad, H.reshape(B, n * n)],
                                 axis=1).ravel()
            p[pos:pos + B * ss] = blk
            pos += B * ss
            self._values[i] = r.value
            self._memo[i] = (X, blk, bool(r.converged.all()), None, psd, self._x_star)
        if fresh_used:  # the start check is made at the first new states of a step
            self._fresh = False
        self._dist_ok = ok

    def distance(self, x: np.ndarray, x_star: np.ndarray) -> float:
        """``d_1(x, x*)`` by the MPC's own distance (segment 1's metric, the region)."""
        x = np.asarray(x, float).reshape(1, self.n)
        sd = self._sd[0]
        sd.check_starts = True  # the least energy of the last path, the line, the L-paths
        r = sd.solve(x, np.asarray(x_star, float), warm=self._path0, warm_fixed=self._fixed0)
        sd.check_starts = False
        if not r.converged[0]:
            r = sd.solve(x, np.asarray(x_star, float), starts=self.n + 1)
        if not r.converged[0]:  # a path that is no geodesic over-estimates d: NaN, a failure
            return float("nan")
        self._path0, self._fixed0 = r.paths, r.fixed
        return float(np.sqrt(r.value[0]))

    def _guess(self, x: np.ndarray, u_guess: np.ndarray) -> np.ndarray:
        w0 = np.zeros(self.nw)
        xi = x.copy()
        k = 0
        for seg in self.segments:
            for _ in range(seg.N):
                w0[self._idx["u"][k]] = u_guess
                xi = np.clip(self.process.step(xi, u_guess, seg.tau), self.x_bounds[:, 0],
                             self.x_bounds[:, 1])
                w0[self._idx["x"][k]] = np.asarray(xi, float).ravel()
                k += 1
        return w0

    # ----------------------------------------------------------------------------------------
    def solve(self, x: np.ndarray, x_star: np.ndarray,
              u_star: np.ndarray | None = None, t: float = 0.0) -> MPCResult:
        """Solve (EMPC) at the measured state ``x`` for the target ``x*``; warm-started.
        ``t`` is the time of the measurement (it sets the stage weights of a price)."""
        x = np.asarray(x, float).reshape(self.n)
        x_star = np.asarray(x_star, float).reshape(self.n)
        u_star = (np.asarray(u_star, float).reshape(self.m) if u_star is not None
                  else self.process.equilibrium_input(x_star))
        t0 = time.perf_counter()
        self.clock.reset()
        self._cold_reason = ""
        d0 = self.distance(x, x_star)
        if not np.isfinite(d0):  # no distance at the measured state: no constraint to impose
            self._x_star = x_star
            return self._finish_implicit(x, x_star, d0 * d0, d0, None, Status.GEODESIC_FAILED, 0,
                                         t0, relaxed=False, newton=False, E1_rhs=float("nan"))
        E0 = d0 * d0
        target_changed = self._last_target is None or not np.allclose(x_star, self._last_target)
        self._x_star = x_star
        self._feasible_u = None
        self._fresh = True
        E1_rhs = (1.0 - self.segments[0].beta) * E0
        p = np.zeros(self._np)
        p[:2 * self.n] = np.concatenate([x, x_star])
        p[2 * self.n:self._p_base] = [E0, max(E0, self.energy_floor), E1_rhs]
        p[self._np - self.N:] = self.stage_weights(t)
        if self.margin:
            self._set_margin(p, x, d0, u_star)
        self._problem = (x, x_star, u_star, p, E0, d0)
        if E0 <= self.energy_floor:
            return self._at_target(x, x_star, u_star, E0, d0, t0)
        if not target_changed and not self._relaxed:
            # (after a relaxed step phase 1 comes first: the next is most often relaxed too)
            res = self._newton_from_warm(x, x_star, E0, d0, p, t0, False, E1_rhs)
            if res is not None:
                return res
        self._cold_reason = self._why_cold(target_changed)
        return self._cold(x, x_star, u_star, p, E0, d0, E1_rhs, t0, target_changed)

    def _why_cold(self, target_changed: bool) -> str:
        """Why a step is not the verified Newton step from the last solution (its
        ``MPCResult.cold``)."""
        if self._last_target is None:
            return ColdReason.NO_SOLUTION  # the first step, or after a failed one
        if target_changed:
            return ColdReason.NEW_TARGET
        if self._relaxed:
            return ColdReason.AFTER_RELAXED
        if self._warm is None:
            return self._no_warm  # at the target, or a plan with slack
        return ColdReason.NOT_VERIFIED

    def _newton_from_warm(self, x, x_star, E0, d0, p, t0, relaxed, E1_rhs) -> MPCResult | None:
        """The verified Newton step from the last solution (its active set) for the problem
        ``p``: the finished result when it verifies with converged distances, else None."""
        if self._warm is None or self._newton is None:
            return None
        lam_x, lam_g = self._warm["lam_x"], self._warm["lam_g"]
        active = None
        if relaxed:
            # the first input is fixed and its constraint lifted: not active any more (kept,
            # its row and the fixed input's bound leave more active rows than free variables)
            lam_g = lam_g.copy()
            lam_g[self._con_rows[0]] = 0.0
        elif self._relaxed:
            # from a relaxed solution: its first input was held (a multiplier of either sign,
            # no bound) and its constraint lifted; now the input is free and the constraint,
            # just met again, most likely active
            lam_x = lam_x.copy()
            lam_x[self._idx["u"][0]] = 0.0
            active = [self._con_rows[0]]
        nr = None
        # (from a relaxed plan, which did not contract as demanded, the plain one)
        w_h = None if active is not None else self._homothetic_start(x_star, d0)
        if w_h is not None:
            nr = self._newton.solve(w_h, lam_x, lam_g, p, active=active)
        if nr is None or not (nr.success and self._dist_ok):
            nr = self._newton.solve(self._warm["x"], lam_x, lam_g, p, active=active)
        if not (nr.success and self._dist_ok):
            return None
        sol = {"x": nr.w, "f": nr.f, "lam_x": nr.lam_x, "lam_g": nr.lam_g}
        return self._finish_implicit(x, x_star, E0, d0, sol, Status.SOLVED, nr.iterations, t0,
                                     relaxed=relaxed, newton=True, E1_rhs=E1_rhs)

    def _homothetic_start(self, x_star: np.ndarray, d0: float) -> np.ndarray | None:
        """The last solution scaled towards the target by ``rho = d_1(x_k) / d_1(x_{k-1})``:
        every planned state ``x* + rho (x_j - x*)``, every input ``u* + rho (u_j - u*)`` (the
        target unchanged). Where the dynamics are nearly linear about the target the new
        optimum is close to it; the unscaled plan starts the relative constraints 1 - rho^2 off
        (0.3 at beta = 0.3), which near the target made the Newton step diverge. None without
        a last distance."""
        prev = self._d_prev
        if prev is None or not (prev > 0 and np.isfinite(d0) and d0 > 0):
            return None
        rho = d0 / prev
        if rho == 1.0:
            return None
        u_star = self._problem[2]
        w = self._warm["x"].copy()
        for sl in self._idx["x"]:
            w[sl] = x_star + rho * (w[sl] - x_star)
        for sl in self._idx["u"]:
            w[sl] = np.clip(u_star + rho * (w[sl] - u_star), self._lbw[sl], self._ubw[sl])
        return w

    def _at_target(self, x, x_star, u_star, E0, d0, t0) -> MPCResult:
        """At the target (``d_1(x_k, x*)^2 <= energy_floor``): the contraction constraints
        ``D(x_j) <= (1 - beta) D(x_{j-1})`` leave only the plan that stays at the equilibrium,
        so its input ``u*`` is the NLP's solution (no solver is called)."""
        u = np.clip(u_star, self.u_bounds[:, 0], self.u_bounds[:, 1])
        self._warm, self._last_sol, self._last_lam = None, None, None
        self._no_warm = ColdReason.AT_TARGET
        self._last_target = x_star.copy()
        self._last_u = u.copy()
        self._values = [np.zeros(len(s)) for s in self._slots]
        res = MPCResult(u=u, status=Status.SOLVED, solve_time_s=time.perf_counter() - t0,
                        iterations=0, cost=float("nan"),
                        slack=np.zeros(len(self._idx["slack"])), distance0=d0, distance1=d0,
                        plan_t=self._plan_t.copy(), plan_x=np.vstack([x] + [x_star] * self.N),
                        plan_u=np.tile(u, (self.N, 1)), time_parts=self.clock.parts())
        res._rhs0 = (1.0 - self.segments[0].beta) * E0
        return res

    def resolve(self) -> MPCResult | None:
        """Solve the last problem again after a multi-start of every slot's path (Newton from
        the straight line, the L-shaped paths and the current path; the least energy kept):
        for a step whose plan used a longer local geodesic than the minimal one (the closed
        loop's independent check finds it, ``plan_excess``). None without a last solution."""
        if self._last_sol is None or self._problem is None:
            return None
        t0 = time.perf_counter()
        self.clock.reset()
        self._cold_reason = ColdReason.RESOLVE
        x, x_star, u_star, p, E0, d0 = self._problem
        w = self._last_sol[0]
        lam = self._last_lam
        for i, sd in enumerate(self._sd):
            X = w[self._slot_w[i]]
            paths = np.array(self._paths[i], float)
            fixed = np.array(self._fixed[i], float)
            # the independent check's paths where they are shorter (same discretisation)
            fresh = self.clock.timed("distance", self._minimal[i].fresh)
            for b, xb in enumerate(X):
                alt = fresh(xb, x_star)
                if alt.converged and alt.energy < self._values[i][b] * (1 - 1e-12):
                    paths[b], fixed[b] = alt.path, 0.0
            r = sd.solve(X, x_star, warm=paths, warm_fixed=fixed, starts=self.n + 2)
            self._paths[i], self._fixed[i] = r.paths, r.fixed
        self._memo = [None] * len(self.segments)
        self._fresh = False
        E1_rhs = float(p[self._p_base - 1])
        self._warm = {"x": w, "lam_x": lam[0], "lam_g": lam[1]}
        return self._cold(x, x_star, u_star, p, E0, d0, E1_rhs, t0, False, keep_paths=True,
                          relaxed=self._relaxed)

    def _multistart_paths(self, w: np.ndarray) -> None:
        """Every slot's path at the states of ``w`` by a multi-start of the MPC's distance
        (Newton from the current paths, the line and the L-paths, batched; the least converged
        energy kept): the next evaluations continue these."""
        for i, sd in enumerate(self._sd):
            X = w[self._slot_w[i]]
            r = sd.solve(X, self._x_star, warm=self._paths[i], warm_fixed=self._fixed[i],
                         starts=self.n + 2)
            self._paths[i], self._fixed[i] = r.paths, r.fixed
        self._memo = [None] * len(self.segments)
        self._fresh = False

    def _cold(self, x, x_star, u_star, p, E0, d0, E1_rhs, t0, target_changed, *,
              keep_paths: bool = False, relaxed: bool | None = None) -> MPCResult:
        """Phase 1 (:meth:`_phase1`), then the general NLP solver (``mpc.nlp_solver``: the SQP,
        IPOPT where it fails) on the (convex) model re-expanded at its solutions, each finished
        by the Newton iteration on the true problem (:meth:`_ipopt_rounds`)."""
        if relaxed is not None:  # a re-solve: phase 1 is done
            u_fix = self._u_fix if relaxed else None
        else:
            relaxed, E1_rhs, u_fix = self._phase1(x, x_star, u_star, p, d0, E1_rhs)
        self._u_fix = u_fix
        sl = self._idx["u"][0]
        saved = self._lbw[sl].copy(), self._ubw[sl].copy()
        try:
            if u_fix is not None:
                self._lbw[sl] = u_fix
                self._ubw[sl] = u_fix
                if self._newton is not None:
                    self._newton.lbw[sl] = u_fix
                    self._newton.ubw[sl] = u_fix
            if (u_fix is not None or keep_paths or self._relaxed) and not target_changed:
                # a relaxed step (the input fixed), the step after one or a re-solve with new
                # paths: Newton from the last solution first
                res = self._newton_from_warm(x, x_star, E0, d0, p, t0, u_fix is not None,
                                             E1_rhs)
                if res is not None:
                    return res
            return self._ipopt_rounds(x, x_star, u_star, p, E0, d0, E1_rhs, t0,
                                      target_changed, keep_paths, relaxed)
        finally:
            self._lbw[sl], self._ubw[sl] = saved
            if self._newton is not None:
                self._newton.lbw[sl], self._newton.ubw[sl] = saved

    def _phase1(self, x, x_star, u_star, p, d0, E1_rhs) -> tuple[Any, float, Any]:
        """Phase 1 of a cold step: does some ``u`` in ``U`` meet the applied step's constraint
        (with the margin: :meth:`_phase1_margin`)? Returns ``(relaxed, E1_rhs, u_fix)``; a
        relaxed step's right-hand side is raised to the least violation, its input ``u_fix``
        fixed, and ``p`` changed to match."""
        if self.margin and (not self._margin_bounded()
                            or not self._hard_feasible(x, x_star, u_star, E1_rhs)):
            return self._phase1_margin(x, x_star, u_star, p, d0, E1_rhs)
        if self.margin or self._hard_feasible(x, x_star, u_star, E1_rhs):
            return False, E1_rhs, None
        E1_min, u_p1 = self._least_first_energy(x, x_star, u_star)
        relaxed = E1_min * (1.0 + self.phase1_tol) > E1_rhs
        if not relaxed:
            return relaxed, E1_rhs, None
        # no u in U meets the hard constraint: the applied input is the least violation
        # (phase 1's minimiser), fixed; the rest of the plan is optimised behind it.
        # The first-step constraint then holds by construction (D(x_1) = E1_min) and is
        # lifted in the NLP, whose models of D are only exact at their expansion point.
        E1_rhs = E1_min * (1.0 + self.phase1_tol)
        p[self._p_base - 1] = E1_rhs + 1e6 * p[self._p_base - 2]
        return relaxed, E1_rhs, u_p1

    def _phase1_margin(self, x, x_star, u_star, p, d0, E1_rhs) -> tuple[Any, float, Any]:
        """Phase 1 with the margin, where no candidate meets the tightened constraint: the
        least ``d_1(F(x_k, u)) + Gamma_u |u - u*|`` over ``U``; where it exceeds the allowance
        (or no bound is finite along the path) the step is relaxed to the model's own
        constraint, and to its least violation where ``U`` cannot meet that either."""
        if self._margin_bounded():
            v_min, u_p1 = self._least_first_margin(x, x_star, u_star)
            relaxed = v_min * (1.0 + self.phase1_tol) > self._margin_a
        else:  # the path crosses a cell with no finite bound: no margin to tighten by
            relaxed = True
        if not relaxed:
            return relaxed, E1_rhs, None
        # no u in U meets the tightened constraint: the step keeps the model's own
        # (the paper's, d_1(x_1) <= sqrt(1 - beta_c) d_1(x_k)) and is counted relaxed;
        # the greedy least violation of the tightened one would be applied step after
        # step, however the plan behind it fares (on the CSTR it heats into a runaway)
        self._margin_a = self.rate_c * d0
        self._margin_gu = np.zeros(self.m)
        p[self._p_margin] = self._margin_a
        p[self._p_margin + 1:self._p_margin + 1 + self.m] = 0.0
        E1_rhs = self._margin_a ** 2
        u_fix = None
        if not self._hard_feasible(x, x_star, u_star, E1_rhs):
            E1_min, u_p1 = self._least_first_energy(x, x_star, u_star)
            if E1_min * (1.0 + self.phase1_tol) > E1_rhs:  # as below, without margin
                self._margin_a = math.sqrt(E1_min * (1.0 + self.phase1_tol))
                E1_rhs = self._margin_a ** 2
                p[self._p_margin] = self._margin_a + 1e3 * math.sqrt(p[self._p_base - 2])
                u_fix = u_p1
        return relaxed, E1_rhs, u_fix

    def _ipopt_rounds(self, x, x_star, u_star, p, E0, d0, E1_rhs, t0, target_changed,
                      keep_paths, relaxed) -> MPCResult:
        """Up to ``rounds + 1`` solves of the model (:meth:`_solve_model`), each re-expanded
        at the last solution and finished by the Newton iteration on the true problem; a
        failed warm start is retried once from the input that meets the first step. Without a
        verified finish, the last solution judged on the true problem."""
        w, args = self._round_start(x, u_star, target_changed, keep_paths)
        iterations, status, sol = 0, Status.SOLVER_FAILED, None
        retried = False
        for _ in range(self.rounds + 1):
            self._refresh(w, p, psd=True)
            out, status, its = self._solve_model(w, p, args)
            iterations += its
            if out is None:
                break
            if status not in SUCCESS:
                if args and not retried:
                    # the model expanded at the warm start can be infeasible where the true
                    # problem is not: start again from the input that meets the first step
                    retried = True
                    u0 = self._feasible_u if self._feasible_u is not None else u_star
                    w = self._guess(x, np.clip(u0, self.u_bounds[:, 0], self.u_bounds[:, 1]))
                    args = {}
                    self._fresh = True
                    continue
                break
            w_new = np.array(out["x"]).ravel()
            sol = {"x": w_new, "f": float(out["f"]), "lam_x": np.array(out["lam_x"]).ravel(),
                   "lam_g": np.array(out["lam_g"]).ravel()}
            args = {"lam_x0": sol["lam_x"], "lam_g0": sol["lam_g"]}
            if self._newton is not None:  # finish on the true problem
                nr = self._newton_finish(w_new, sol, p)
                iterations += nr.iterations
                if nr.success and self._dist_ok:
                    sol = {"x": nr.w, "f": nr.f, "lam_x": nr.lam_x, "lam_g": nr.lam_g}
                    return self._finish_implicit(x, x_star, E0, d0, sol, Status.SOLVED, iterations,
                                                 t0, relaxed=relaxed, newton=False,
                                                 E1_rhs=E1_rhs)
            moved = np.abs(w_new - w).max()
            w = w_new
            if moved <= 1e-9 * max(1.0, np.abs(w).max()):
                break
        if sol is not None:
            status = self._judge_model_solution(sol, p, status)
        return self._finish_implicit(x, x_star, E0, d0, sol, status, iterations, t0,
                                     relaxed=relaxed, newton=False, E1_rhs=E1_rhs)

    def _round_start(self, x, u_star, target_changed, keep_paths) -> tuple[np.ndarray, dict]:
        """The first round's start: the last solution and its multipliers (same target), else
        the plan of ``u*`` held (and, unless kept, fresh paths)."""
        if self._warm is not None and not target_changed:
            return self._warm["x"], {"lam_x0": self._warm["lam_x"],
                                     "lam_g0": self._warm["lam_g"]}
        w = self._guess(x, np.clip(u_star, self.u_bounds[:, 0], self.u_bounds[:, 1]))
        if not keep_paths:
            self._paths = [None] * len(self.segments)
            self._fixed = [None] * len(self.segments)
            self._fresh = True
        return w, {}

    def _solve_model(self, w: np.ndarray, p: np.ndarray, args: dict) -> tuple[Any, Status, int]:
        """One solve of the model from ``w``: the SQP (if built), then IPOPT where it fails.
        Returns the last solver's output (None if it raised), its status and the
        iterations."""
        solvers = [self.solver if args else self.solver_cold]
        if self.solver_sqp is not None:
            solvers.insert(0, self.solver_sqp)
        out, status, iterations = None, Status.SOLVER_FAILED, 0
        for solver in solvers:  # the SQP, and IPOPT where it fails
            t0 = time.perf_counter()
            try:
                out = solver(x0=w, lbx=self._lbw, ubx=self._ubw, lbg=self._lbg,
                             ubg=self._ubg, p=p, **args)
            except RuntimeError:  # pragma: no cover - NaN in an evaluation
                out, status = None, Status.SOLVER_FAILED
                continue
            finally:
                self.clock.nlp += time.perf_counter() - t0
            stats = solver.stats()
            iterations += int(stats.get("iter_count", 0))
            status = from_ipopt(stats)
            if status in SUCCESS:
                break
        return out, status, iterations

    def _newton_finish(self, w_new: np.ndarray, sol: dict, p: np.ndarray) -> Any:
        """The Newton iteration on the true problem from the model's solution ``sol``."""
        # the paths at the NLP's solution: a multi-start (Newton from the continued
        # paths, the line and the L-paths; the least energy kept), as the solver
        # moved the states far from where the paths were continued. Small NLPs only:
        # with many slots (k_hat = 101: 404 paths) it costs more than the closed
        # loop's re-solve of the few steps that need one (docs/performance.md)
        if self.nw + self.ng <= SQP_MAX_SIZE:
            self._multistart_paths(w_new)
        else:
            self._fresh = True
        return self._newton.solve(w_new, sol["lam_x"], sol["lam_g"], p)

    def _judge_model_solution(self, sol: dict, p: np.ndarray, status: Status) -> Status:
        """The model's last solution judged on the true problem: feasible within tolerance
        (``acceptable`` with a Newton check that did not verify it), else a failure."""
        self._refresh(sol["x"], p)
        g = self._constraints(sol["x"], p)
        ok = self._dist_ok and np.all(g <= self._ubg + 1e-6) and np.all(g >= self._lbg - 1e-6)
        if not ok:
            return Status.SOLVER_FAILED if self._dist_ok else Status.GEODESIC_FAILED
        if self._newton is not None:  # feasible, but not verified by the Newton check
            return Status.ACCEPTABLE
        return status

    def _eigh(self, H: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``numpy.linalg.eigh``, its time counted as linear algebra."""
        t0 = time.perf_counter()
        try:
            return np.linalg.eigh(H)
        finally:
            self.clock.linalg += time.perf_counter() - t0

    def _constraints(self, w: np.ndarray, p: np.ndarray) -> np.ndarray:
        return np.array(self._gfun(w, p)).ravel()

    def _finish_implicit(self, x, x_star, E0, d0, sol, status, iterations, t0, *, relaxed,
                         newton, E1_rhs) -> MPCResult:
        elapsed = time.perf_counter() - t0
        self._d_prev = d0  # the next warm step's homothetic start scales by d_1 against it
        ok = sol is not None and status in SUCCESS
        wopt = np.array(sol["x"]).ravel() if sol is not None else self._guess(x, np.zeros(self.m))
        slack = np.array([wopt[sl][0] for sl in self._idx["slack"]])
        clean = ok and all(float(s) <= 1e-6 for s in slack)
        if clean:
            self._warm = {"x": wopt, "lam_x": np.asarray(sol["lam_x"]).ravel(),
                          "lam_g": np.asarray(sol["lam_g"]).ravel()}
            self._last_target = x_star.copy()
        else:
            self._warm, self._no_warm = None, ColdReason.SLACK
            self._last_target = x_star.copy() if ok else None
        u_plan = np.array([wopt[sl] for sl in self._idx["u"]]).reshape(self.N, self.m)
        x_plan = np.vstack([x] + [wopt[sl] for sl in self._idx["x"]])
        d1 = float(np.sqrt(max(0.0, float(self._values[0][0])))) if ok else float("nan")
        u0 = np.clip(u_plan[0], self.u_bounds[:, 0], self.u_bounds[:, 1])
        self._last_sol = (wopt, None) if ok else None
        self._last_lam = ((np.asarray(sol["lam_x"]).ravel(), np.asarray(sol["lam_g"]).ravel())
                          if ok else None)
        self._relaxed = relaxed
        if ok and relaxed:
            status = Status.RELAXED  # solved, with its first constraint at the least violation
        res = MPCResult(u=u0, status=status, solve_time_s=elapsed, iterations=iterations,
                        cost=float(sol["f"]) if sol is not None else float("nan"),
                        slack=slack, distance0=d0, distance1=d1, plan_t=self._plan_t.copy(),
                        plan_x=x_plan, plan_u=u_plan, time_parts=self.clock.parts(),
                        cold=str(self._cold_reason))
        if self.margin:  # the first slack: d_1(x_1) + Gamma_u |u - u*| - a
            du = float(self._margin_gu @ np.abs(u0 - self._margin_us))
            res._rhs0 = max(0.0, self._margin_a - du) ** 2
            res.margin = {"gamma_x": self._margin_gx, "a": self._margin_a,
                          "gamma_u": self._margin_gu.tolist(), "du_term": du}
            self.margin_log.append(res.margin)
        else:
            res._rhs0 = E1_rhs if relaxed else (1.0 - self.segments[0].beta) * E0
        res.relaxed = relaxed
        res.newton = newton
        self._last_u = u0.copy() if res.success else None
        return res

    # ----------------------------------------------------------------------------------------
    def _set_margin(self, p: np.ndarray, x: np.ndarray, d0: float, u_star: np.ndarray) -> None:
        """The margin's parameters at the measured state: ``Gamma_x``, ``Gamma_u`` along the
        geodesic from ``x_k`` to ``x*`` (the MPC's own, just computed; the bound's path form at
        ``u*`` when the plant's flow is attached, else its cells), the metric compared with the
        box of the next states for every ``u`` in ``U``."""
        path = np.asarray(self._path0, float)[0]
        S = uniform_matrix(path.shape[0] - 1, MARGIN_SAMPLES * path.shape[0])
        w_box = self.model_error.next_box(x, self.process, self.segments[0].tau, self.u_bounds)
        gx, gu = self.model_error.gammas(S @ path, self.segments[0].metric.M, w_box,
                                         u_star=u_star, length=d0)
        self._margin_gx, self._margin_gu = float(gx), np.asarray(gu, float)
        self._margin_us = np.asarray(u_star, float).copy()
        self._margin_a = max(0.0, (self.rate_c - gx) * d0)
        p[self._p_margin] = self._margin_a
        # the NLP never sees an infinite Gamma_u (an unbounded step is relaxed: _cold)
        p[self._p_margin + 1:self._p_margin + 1 + self.m] = np.where(
            np.isfinite(self._margin_gu), self._margin_gu, 0.0)
        p[self._p_margin + 1 + self.m:self._p_margin + 1 + 2 * self.m] = self._margin_us

    def _margin_bounded(self) -> bool:
        """The model-error bound is finite along the step's path (``Gamma_x``, ``Gamma_u``); a
        path through a null cell has none, and its step keeps the model's own constraint
        (relaxed)."""
        return math.isfinite(self._margin_gx) and bool(np.all(np.isfinite(self._margin_gu)))

    def _margin_value(self, r: Any, u: np.ndarray, u_star: np.ndarray) -> float:
        """``d_1(F(x_k, u)) + Gamma_u |u - u*|``: what the tightened constraint bounds."""
        return float(np.sqrt(max(float(r.value[0]), 0.0))
                     + self._margin_gu @ np.abs(np.asarray(u, float) - u_star))

    def _phase1_candidates(self, x: np.ndarray, x_star: np.ndarray, u_star: np.ndarray,
                           per_axis: int, random: int) -> tuple[np.ndarray, Any]:
        """Phase 1's starting inputs: a grid of ``U`` (``per_axis`` points per input for
        ``m <= 2``, else ``random`` quasi-random points), ``u*`` and the last input; and the
        squared distances of their model steps ``D_1(F(x_k, u))``."""
        lo, hi = self.u_bounds[:, 0], self.u_bounds[:, 1]
        m = self.m
        if m <= 2:
            axes = [np.linspace(lo[i], hi[i], per_axis) for i in range(m)]
            grid = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, m)
        else:
            grid = lo + (hi - lo) * np.random.default_rng(0).random((random, m))
        cands = np.vstack([grid, np.clip(u_star, lo, hi)]
                          + ([np.clip(self._last_u, lo, hi)] if self._last_u is not None else []))
        step = self.process.casadi_step(self.segments[0].tau)
        Xn = np.array(step.map(len(cands))(np.tile(x, (len(cands), 1)).T, cands.T)).T
        return cands, self._sd[0].solve(Xn, x_star, starts=2)

    def _least_first_margin(self, x: np.ndarray, x_star: np.ndarray,
                            u_star: np.ndarray) -> tuple[float, np.ndarray]:
        """Phase 1 with the margin: ``min_{u in U} d_1(F(x_k, u)) + Gamma_u |u - u*|`` from
        the best of a grid of ``U`` (and ``u*``, the last input), refined by a compass search
        (steps halved to 1e-9 of ``U``'s width). Returns the least value and its input."""
        lo, hi = self.u_bounds[:, 0], self.u_bounds[:, 1]
        m = self.m
        cands, r0 = self._phase1_candidates(x, x_star, u_star, 21, 128)
        vals = (np.sqrt(np.maximum(r0.value, 0.0))
                + np.abs(cands - u_star) @ self._margin_gu)
        vals = np.where(r0.converged, vals, np.inf)
        u = cands[int(np.argmin(vals))].copy()
        best = float(vals.min())
        h = (hi - lo) / 20.0
        while np.any(h > 1e-9 * (hi - lo)):
            moved = False
            for i in range(m):
                for sgn in (1.0, -1.0):
                    ut = u.copy()
                    ut[i] = np.clip(u[i] + sgn * h[i], lo[i], hi[i])
                    if ut[i] == u[i]:
                        continue
                    r, _ = self._first_energy(x, x_star, ut)
                    v = self._margin_value(r, ut, u_star) if r.converged[0] else np.inf
                    if v < best:
                        u, best, moved = ut, v, True
            if not moved:
                h = h / 2.0
        return best, u

    def _first_energy(self, x: np.ndarray, x_star: np.ndarray, u: np.ndarray):
        jac = self.process.casadi_jacobians(self.segments[0].tau)
        xn, _, Fu = jac(x, u)
        xn = np.array(xn).ravel()
        sd = self._sd[0]
        sd.check_starts = True
        r = sd.solve(xn[None], x_star, warm=self._path0, warm_fixed=self._fixed0)
        sd.check_starts = False
        return r, np.array(Fu)

    def _hard_feasible(self, x: np.ndarray, x_star: np.ndarray, u_star: np.ndarray,
                       E1_rhs: float) -> bool:
        """Some candidate input (the last applied one, ``u*``) meets the hard first-step
        constraint with the MPC's own distance: phase 1 can be skipped."""
        candidates = [u_star] if self._last_u is None else [self._last_u, u_star]
        for u in candidates:
            u = np.clip(u, self.u_bounds[:, 0], self.u_bounds[:, 1])
            r, _ = self._first_energy(x, x_star, u)
            if self.margin:
                met = r.converged[0] and (self._margin_value(r, u, u_star)
                                          <= self._margin_a * (1.0 - self.phase1_tol))
            else:
                met = r.converged[0] and r.value[0] <= E1_rhs * (1.0 - self.phase1_tol)
            if met:
                self._feasible_u = u
                return True
        return False

    def _least_first_energy(self, x: np.ndarray, x_star: np.ndarray,
                            u_star: np.ndarray) -> float:
        """Phase 1: ``min_{u in U} D_1(F(x_k, u, tau_1))`` by projected Newton in ``u`` with
        the implicit distance (gradient ``F_u^T grad D``, Gauss-Newton Hessian
        ``F_u^T hess D F_u``, exact for models affine in ``u``), from the best of a grid of
        ``U``, ``u*`` and the last input. Returns the least energy and its input."""
        lo, hi = self.u_bounds[:, 0], self.u_bounds[:, 1]
        # D_1(F(x, u)) is not convex in u: start from the best of a grid of U (11 points per
        # input for m <= 2, else 64 quasi-random points), u* and the last input
        cands, r0 = self._phase1_candidates(x, x_star, u_star, 11, 64)
        vals = np.where(r0.converged, r0.value, np.inf)
        u = cands[int(np.argmin(vals))].copy()
        r, Fu = self._first_energy(x, x_star, u)
        E = float(r.value[0])
        for _ in range(30):
            g = Fu.T @ r.grad[0]
            H = Fu.T @ r.hess[0] @ Fu
            free = ~(((u <= lo) & (g > 0)) | ((u >= hi) & (g < 0)))
            if not free.any() or np.abs(g[free]).max() <= 1e-12 * max(1.0, E):
                break
            Hf = H[np.ix_(free, free)]
            lam, V = self._eigh(Hf)
            lam = np.maximum(np.abs(lam), 1e-12 * max(float(np.abs(lam).max()), 1e-300))
            step = np.zeros_like(u)
            step[free] = -V @ ((V.T @ g[free]) / lam)
            t = 1.0
            for _ in range(30):
                ut = np.clip(u + t * step, lo, hi)
                rt, Fut = self._first_energy(x, x_star, ut)
                if rt.value[0] <= E + 1e-4 * float(g @ (ut - u)):
                    break
                t *= 0.5
            else:
                break
            if np.abs(ut - u).max() <= 1e-12 * max(1.0, np.abs(u).max()):
                u, E, r, Fu = ut, float(rt.value[0]), rt, Fut
                break
            u, E, r, Fu = ut, float(rt.value[0]), rt, Fut
        return E, u

    # ----------------------------------------------------------------------------------------
    def plan_check(self, res: MPCResult, x_star: np.ndarray, rtol: float = 1e-3,
                   atol_rel: float = 1e-4, starts: int | None = None,
                   hints: dict | None = None) -> tuple[int, int, float]:
        """The independent check of the plan ``res`` (shrinking_Rdist) at the accurate degree
        (:func:`ccmpc.control.plan_check.check_plan`); ``hints`` default to the MPC's own
        geodesics (the multi-start alone can miss a minimal path that runs along the region's
        boundary). Returns ``(pairs checked, pairs violated, worst ratio)``."""
        if hints is None and self._last_sol is not None:
            hints = {(i, int(k)): self._paths[i][j] for i, ks in enumerate(self._slots)
                     if self._paths[i] is not None for j, k in enumerate(ks)}
        return check_plan(self.segments, self._accurate, res, x_star,
                          energy_floor=self.energy_floor, rtol=rtol, atol_rel=atol_rel,
                          starts=starts, hints=hints)

    def plan_excess(self, res: MPCResult, x_star: np.ndarray) -> float:
        """Largest ``D_i(x)/d_i(x)^2 - 1`` over the plan's right-hand-side states, with ``d_i``
        from an independent multi-start solve (:class:`ccmpc.geodesic.MultiStartDistance`) of
        the same discretisation (degree ``D``, the region): 0 when every right-hand side is the
        minimal path's energy, positive when the NLP used a longer local geodesic. (The
        discretisation's own error is what :meth:`plan_check`, at a higher degree, and the
        audit see.)"""
        if self._last_sol is None:
            return 0.0
        worst = 0.0
        for i, ks in enumerate(self._slots):
            for j, k in enumerate(ks[:-1]):  # a segment's last state: left-hand side only
                d = self._minimal[i].distance(res.plan_x[k], x_star)
                if d > 1e-9:
                    worst = max(worst, float(self._values[i][j]) / (d * d) - 1.0)
        return worst
