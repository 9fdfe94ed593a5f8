"""Receding-horizon closed loop, paper equation (EMPCu), with targets revealed in time.

At every sampling instant ``t_k = k tau_Delta`` the controller sees the measured state and the
target *in effect* (the last scenario target with ``t <= t_k``; later targets are unknown to it),
returns an input, and the plant advances one ``tau_Delta`` with its own discretisation.

Fallback: when the MPC's NLP does not succeed (status other than ``solved``/``acceptable``), the
applied input is the saturated contraction controller (ctl int taus) of the first segment's
metric, and the step is flagged ``fallback`` (``summarise`` counts it in ``failed_steps``, by status
in ``failures``). The applied input is always clipped to ``U`` and is never NaN (a non-finite
input raises). Plant perturbations: :class:`Disturbance` (parameter changes and an additive rate
from a time on) and :class:`MeasurementNoise`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
import pandas as pd

from ccmpc.control.clock import PARTS
from ccmpc.geodesic import GeodesicSolver
from ccmpc.processes.base import Process
from ccmpc.simulation.columns import (
    NO_NLP,
    NO_SLACK,
    PLAN_EXCESS_TOL,
    state_columns,
    trajectory_columns,
)

__all__ = [
    "Action", "ContractionPolicy", "Disturbance", "MPCPolicy", "MeasurementNoise", "Policy",
    "Scenario", "SimResult", "disturbance_text", "simulate",
]



@dataclass
class Action:
    """What a policy returns at one sampling instant."""

    u: np.ndarray
    status: str = NO_NLP
    solve_time_s: float = 0.0
    iterations: int = 0
    slack: float = 0.0
    relaxed: bool = False
    plan_slack: float = 0.0  # largest relative slack of the constraints after the first step
    plan_excess: float = float("nan")  # largest E(c)/d^2 - 1 of the right-hand-side paths
    plan_violations: float = float("nan")  # planned pairs violating (shrinking_Rdist), checked
    plan_ratio: float = float("nan")  # worst d(x_{j+1}) / (sqrt(1 - beta) d(x_j)) of the plan
    newton: bool = False  # solved by the verified Newton step (ccmpc.control.kkt) rather than IPOPT
    resolved: bool = False  # solved again after the plan check found a longer local geodesic
    fallback: bool = False
    cold: str = ""  # why the step was cold (ccmpc.control.result.ColdReason), "" if warm
    time_parts: dict | None = None  # seconds by part (ccmpc.control.clock.PARTS)
    plan_x: np.ndarray | None = None
    plan_u: np.ndarray | None = None


class Policy(Protocol):
    """A feedback policy: ``act(x, x_star, u_star) -> Action``; ``reset()`` between runs."""

    name: str
    plan_t: np.ndarray | None

    def act(self, x: np.ndarray, x_star: np.ndarray, u_star: np.ndarray,
            t: float = 0.0) -> Action: ...

    def reset(self) -> None: ...


@dataclass
class MPCPolicy:
    """The MPC of :mod:`ccmpc.control.mpc` applied in receding horizon, with a contraction
    fallback."""

    mpc: Any
    fallback: Any | None = None  # ContractionController; None -> hold the last applied input
    name: str = "mpc"
    _last_u: np.ndarray | None = None

    @property
    def plan_t(self) -> np.ndarray:
        return self.mpc._plan_t

    def act(self, x: np.ndarray, x_star: np.ndarray, u_star: np.ndarray,
            t: float = 0.0) -> Action:
        res = self.mpc.solve(x, x_star, u_star, t=t)
        # after the timing: how far the plan's right-hand-side paths are from geodesics, and an
        # independent check of every planned contraction constraint on steps without slack
        excess = self.mpc.plan_excess(res, x_star) if res.success else float("nan")
        resolved = False
        if res.success and excess > PLAN_EXCESS_TOL and hasattr(self.mpc, "resolve"):
            # the plan used a longer local geodesic: the controller solves again from a
            # multi-start of its paths (its time is added to the step's solve time)
            again = self.mpc.resolve()
            if again is not None and again.success:
                again.solve_time_s += res.solve_time_s
                again.iterations += res.iterations
                again.time_parts = _sum_parts(res.time_parts, again.time_parts)
                res, resolved = again, True
                excess = self.mpc.plan_excess(res, x_star)
        viol = ratio = float("nan")
        if (self.mpc.constrained and res.success and not res.relaxed
                and float(np.max(res.slack, initial=0.0)) <= NO_SLACK):
            n_checked, n_bad, ratio = self.mpc.plan_check(res, x_star)
            viol = float(n_bad) if n_checked else float("nan")
        if res.success and np.all(np.isfinite(res.u)):
            self._last_u = np.asarray(res.u, float)
            return Action(
                u=res.u,
                status=res.status,
                solve_time_s=res.solve_time_s,
                iterations=res.iterations,
                slack=res.first_slack,
                relaxed=res.relaxed,
                plan_slack=float(np.max(res.slack, initial=0.0)),
                plan_excess=excess,
                plan_violations=viol,
                plan_ratio=ratio,
                newton=res.newton,
                resolved=resolved,
                cold=res.cold,
                time_parts=res.time_parts,
                plan_x=res.plan_x,
                plan_u=res.plan_u,
            )
        if self.fallback is not None:
            u = self.fallback.control(x, x_star).u
        else:  # the economic baseline has no contraction law to fall back on: hold the input
            u = self._last_u if self._last_u is not None else u_star
        return Action(
            u=np.asarray(u, float),
            status=res.status,
            solve_time_s=res.solve_time_s,
            iterations=res.iterations,
            slack=float("nan"),
            relaxed=res.relaxed,
            fallback=True,
            cold=res.cold,
            time_parts=res.time_parts,
            plan_x=np.full_like(res.plan_x, np.nan),
            plan_u=np.full_like(res.plan_u, np.nan),
        )

    def reset(self) -> None:
        self.mpc.reset()
        self._last_u = None


@dataclass
class ContractionPolicy:
    """The contraction controller (ctl int taus) alone, saturated to ``U``: a baseline."""

    controller: Any
    name: str = "contraction_controller"
    plan_t: np.ndarray | None = None

    def act(self, x: np.ndarray, x_star: np.ndarray, u_star: np.ndarray,
            t: float = 0.0) -> Action:
        import time

        t0 = time.perf_counter()
        res = self.controller.control(x, x_star)
        return Action(
            u=np.asarray(res.u, float),
            status=NO_NLP,
            solve_time_s=time.perf_counter() - t0,
            iterations=0,
        )

    def reset(self) -> None:
        if hasattr(self.controller, "reset"):
            self.controller.reset()


@dataclass
class Scenario:
    """Initial state, end time and the targets with the times they take effect."""

    x0: np.ndarray
    t_end: float
    target_times: np.ndarray
    targets: np.ndarray  # (n_targets, n)

    @classmethod
    def from_config(cls, scen: dict) -> Scenario:
        return cls(
            x0=np.asarray(scen["x0"], float),
            t_end=float(scen["t_end"]),
            target_times=np.array([t["t"] for t in scen["targets"]], float),
            targets=np.array([t["x"] for t in scen["targets"]], float),
        )

    def target_index(self, t: float) -> int:
        """Index of the target in effect at ``t`` (revealed only when it takes effect)."""
        return int(np.searchsorted(self.target_times, t + 1e-9, side="right") - 1)


@dataclass
class SimResult:
    """A closed-loop run: the trajectory table and the plans."""

    trajectory: pd.DataFrame
    plans: dict[str, np.ndarray] = field(default_factory=dict)


@dataclass
class Disturbance:
    """An unmeasured step in the plant from time ``t`` on: the plant becomes ``plant`` (the
    same process with parameters ``params`` changed) and its vector field gains the constant
    ``rate`` (``x' = f_c(x) + B_c u + rate``: an unmeasured inflow or outflow, e.g. a leak in
    the lower tank). The controller is not told."""

    t: float
    plant: Process
    params: dict = field(default_factory=dict)
    rate: np.ndarray | None = None

    def step(self, x: np.ndarray, u: np.ndarray, dt: float) -> np.ndarray:
        """The disturbed plant's step."""
        return self.plant.step(x, u, dt, w=self.rate)

    def describe(self) -> str:
        """As the robustness table writes it (:func:`disturbance_text`)."""
        return disturbance_text({"t": self.t, "params": self.params, "rate": self.rate})


@dataclass
class MeasurementNoise:
    """Gaussian measurement noise ``y = x + std * e``, ``e ~ N(0, I)`` from a seeded generator
    (same seed, same noise), clipped to ``bounds`` (a sensor's range)."""

    std: np.ndarray
    seed: int
    bounds: np.ndarray

    def __post_init__(self) -> None:
        self.std = np.asarray(self.std, float)
        self.bounds = np.asarray(self.bounds, float)
        self._rng = np.random.default_rng(self.seed)

    def reset(self) -> None:
        self._rng = np.random.default_rng(self.seed)

    def measure(self, x: np.ndarray) -> np.ndarray:
        y = x + self.std * self._rng.standard_normal(x.shape)
        return np.clip(y, self.bounds[:, 0], self.bounds[:, 1])


def simulate(
    plant: Process,
    policy: Policy,
    scenario: Scenario,
    dt: float,
    u_bounds: np.ndarray,
    distance: GeodesicSolver | None = None,
    beta: float | None = None,
    disturbance: Disturbance | None = None,
    noise: MeasurementNoise | None = None,
) -> SimResult:
    """Run the closed loop from ``scenario.x0`` over ``[0, t_end]`` with period ``dt``.

    ``distance`` (a geodesic solver of the first segment's metric) fills the ``distance``
    column and, with ``beta``, the guaranteed envelope ``d_{k0} sqrt(1 - beta)^(k - k0)`` since
    the last target change ``k0``. With a ``disturbance`` the plant changes at its time; with
    ``noise`` the policy sees the noisy measurement (columns ``meas_x1..``) while the state
    columns, the distance and the audit are the true plant state's. The policy is told the time
    ``t_k`` (a price forecast, :mod:`ccmpc.control.economics`).
    """
    u_bounds = np.asarray(u_bounds, float).reshape(plant.m, 2)
    steps = int(math.floor(scenario.t_end / dt + 1e-9))
    policy.reset()
    if distance is not None:
        distance.reset()
    if noise is not None:
        noise.reset()
    x = scenario.x0.astype(float).copy()
    rows, plan_x, plan_u, measured = [], [], [], []
    k0, d_k0, last_j = 0, float("nan"), -1
    for k in range(steps + 1):
        t = k * dt
        j = scenario.target_index(t)
        x_star = scenario.targets[j]
        u_star = plant.equilibrium_input(x_star)
        d = distance.distance(x, x_star) if distance is not None else float("nan")
        if j != last_j:
            k0, d_k0, last_j = k, d, j
        env = (
            d_k0 * math.sqrt(1.0 - beta) ** (k - k0)
            if beta is not None and math.isfinite(d_k0)
            else float("nan")
        )
        if k == steps:  # the final state: recorded, no input applied
            rows.append(_row(t, x, x_star, np.full(plant.m, np.nan), Action(u=np.nan), d, env,
                             j))
            break
        y = x if noise is None else noise.measure(x)
        measured.append(y)
        act = policy.act(y, x_star, u_star, t=t)
        u = np.clip(np.asarray(act.u, float).reshape(plant.m), u_bounds[:, 0], u_bounds[:, 1])
        if not np.all(np.isfinite(u)):
            raise RuntimeError(f"{policy.name}: non-finite input at t = {t:g} s")
        rows.append(_row(t, x, x_star, u, act, d, env, j))
        if act.plan_x is not None:
            plan_x.append(act.plan_x)
            plan_u.append(act.plan_u)
        x = _next_state(plant, disturbance, x, u, t, dt)
    return _result(plant, policy, noise, rows, measured, (plan_x, plan_u))


def _next_state(plant: Process, disturbance: Disturbance | None, x: np.ndarray, u: np.ndarray,
                t: float, dt: float) -> np.ndarray:
    """The plant's state after applying ``u`` at ``t`` (the disturbed plant from its time);
    a non-finite state ends the run (``RuntimeError``, in one line)."""
    if disturbance is None or t + 1e-9 < disturbance.t:
        x = np.asarray(plant.step(x, u, dt), float).reshape(plant.n)
    else:
        x = np.asarray(disturbance.step(x, u, dt), float).reshape(plant.n)
    if not np.all(np.isfinite(x)):  # nothing left to measure: stop here, in one line
        raise RuntimeError(f"plant: non-finite state {x.tolist()} at t = {t + dt:g} "
                           f"(after u = {u.tolist()} at t = {t:g})")
    return x


def _result(plant: Process, policy: Policy, noise: MeasurementNoise | None, rows: list,
            measured: list, plans_xu: tuple[list, list]) -> SimResult:
    """The trajectory (with what the controller measured, under noise) and the plans."""
    traj = pd.DataFrame(rows, columns=trajectory_columns(plant.n, plant.m))
    if noise is not None:  # what the controller saw (the final state is not measured)
        meas = np.vstack([np.asarray(measured, float).reshape(-1, plant.n),
                          np.full((1, plant.n), np.nan)])
        for i, c in enumerate(state_columns(plant.n)):
            traj[f"meas_{c}"] = meas[:, i]
    plan_x, plan_u = plans_xu
    plans: dict[str, np.ndarray] = {}
    if plan_x and policy.plan_t is not None:
        plans = {
            "plan_t": np.asarray(policy.plan_t, float),
            "plan_x": np.stack(plan_x),
            "plan_u": np.stack(plan_u),
        }
    return SimResult(trajectory=traj, plans=plans)


def _sum_parts(a: dict | None, b: dict | None) -> dict | None:
    """Two solves' seconds by part, added (None where either counted none)."""
    if a is None or b is None:
        return None
    return {part: a[part] + b[part] for part in PARTS}


def _row(t, x, x_star, u, act: Action, d, env, j) -> list:
    parts = act.time_parts or {}
    return [
        t,
        *[float(v) for v in x],
        *[float(v) for v in x_star],
        *[float(v) for v in np.asarray(u, float).ravel()],
        act.status,
        act.solve_time_s,
        act.iterations,
        d,
        env,
        act.slack,
        act.relaxed,
        act.plan_slack,
        act.plan_excess,
        act.plan_violations,
        act.plan_ratio,
        act.newton,
        act.resolved,
        act.fallback,
        j,
        act.cold,
        *[float(parts.get(part, float("nan"))) for part in PARTS],
    ]


def disturbance_text(dist: dict | None) -> str:
    """``sigma2 = 0.2, rate [0, -0.05] from t = 60`` (``none`` without a disturbance)."""
    if not dist:
        return "none"
    parts = [f"{k} = {v:g}" for k, v in (dist.get("params") or {}).items()]
    if dist.get("rate") is not None:
        parts.append("rate [" + ", ".join(f"{float(v):g}" for v in dist["rate"]) + "]")
    return ", ".join(parts) + f" from t = {float(dist['t']):g}"
