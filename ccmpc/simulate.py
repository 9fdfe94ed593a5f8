"""Receding-horizon closed loop, paper equation (EMPCu), with targets revealed in time.

At every sampling instant ``t_k = k tau_Delta`` the controller sees the measured state and the
target *in effect* (the last scenario target with ``t <= t_k``; later targets are unknown to it),
returns an input, and the plant advances one ``tau_Delta`` with its own discretisation.

Fallback: when the MPC's NLP does not succeed (status other than ``solved``/``acceptable``), the
applied input is the saturated contraction controller (ctl int taus) of the first segment's
metric, and the step is flagged ``fallback`` (``summarise`` counts it in ``failed_steps``, by status
in ``failures``). The applied input is always clipped to ``U`` and is
never NaN (a non-finite input would raise).

After the run, :func:`audit` recomputes ``d(x_k, x*_k)`` under the first segment's metric with an
independent, higher-degree geodesic solve and checks ``d_{k+1} <= sqrt(1 - beta) d_k`` on the
steps where the guarantee applies.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
import pandas as pd

from ccmpc.geodesic import DEFAULT_DEGREE, BoxGeodesicSolver, GeodesicSolver, MultiStartDistance
from ccmpc.models import Process

NO_SLACK = 1e-8
"""A step counts as solved without slack (its plan is checked) when every relative slack of the
planned constraints is at most this (IPOPT leaves ~1e-9 on an inactive bound; Newton 0)."""

PLAN_EXCESS_TOL = 1e-4
"""A step whose plan's right-hand-side distances exceed the independent minimal ones by more
than this (relative, ``plan_excess``) is solved again (``resolved``), issue 11."""

SOLVER_COLUMNS = [
    "status",
    "solve_time_s",
    "iterations",
    "distance",
    "envelope",
    "slack",
    "relaxed",
    "plan_slack",
    "plan_excess",
    "plan_violations",
    "plan_ratio",
    "newton",
    "resolved",
    "fallback",
    "target_index",
]


def state_columns(n: int) -> list[str]:
    """``x1 .. xn``: the state columns of a trajectory table."""
    return [f"x{i + 1}" for i in range(n)]


def input_columns(m: int) -> list[str]:
    """``u`` for one input, else ``u1 .. um``."""
    return ["u"] if m == 1 else [f"u{i + 1}" for i in range(m)]


def trajectory_columns(n: int = 2, m: int = 1) -> list[str]:
    """Columns of a trajectory: ``t, x1..xn, ref_x1..ref_xn, u (or u1..um)``, solver fields."""
    xs = state_columns(n)
    return ["t", *xs, *[f"ref_{c}" for c in xs], *input_columns(m), *SOLVER_COLUMNS]


def _state_names(trajectory: pd.DataFrame) -> list[str]:
    n = 0
    while f"x{n + 1}" in trajectory.columns:
        n += 1
    return state_columns(n)


def _input_names(trajectory: pd.DataFrame) -> list[str]:
    if "u" in trajectory.columns:
        return ["u"]
    m = 0
    while f"u{m + 1}" in trajectory.columns:
        m += 1
    return input_columns(m) if m else []


COLUMNS = trajectory_columns(2, 1)
"""The columns of a two-state, one-input process (the coupled tanks, the CSTR)."""
SUCCESS = ("solved", "acceptable")
NO_NLP = "n/a"  # the status of a step that solves no NLP: the contraction controller alone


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
    newton: bool = False  # solved by the verified Newton step (ccmpc.kkt) rather than IPOPT
    resolved: bool = False  # solved again after the plan check found a longer local geodesic
    fallback: bool = False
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
    """The MPC of :mod:`ccmpc.mpc` applied in receding horizon, with a contraction fallback."""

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
        """As the robustness table writes it (:func:`ccmpc.tables.disturbance_text`)."""
        from ccmpc.tables import disturbance_text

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
    ``t_k`` (a price forecast, :mod:`ccmpc.economics`).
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
        if disturbance is None or t + 1e-9 < disturbance.t:
            x = np.asarray(plant.step(x, u, dt), float).reshape(plant.n)
        else:
            x = np.asarray(disturbance.step(x, u, dt), float).reshape(plant.n)
        if not np.all(np.isfinite(x)):  # nothing left to measure: stop here, in one line
            raise RuntimeError(f"plant: non-finite state {x.tolist()} at t = {t + dt:g} "
                               f"(after u = {u.tolist()} at t = {t:g})")
    traj = pd.DataFrame(rows, columns=trajectory_columns(plant.n, plant.m))
    if noise is not None:  # what the controller saw (the final state is not measured)
        meas = np.vstack([np.asarray(measured, float).reshape(-1, plant.n),
                          np.full((1, plant.n), np.nan)])
        for i, c in enumerate(state_columns(plant.n)):
            traj[f"meas_{c}"] = meas[:, i]
    plans: dict[str, np.ndarray] = {}
    if plan_x and policy.plan_t is not None:
        plans = {
            "plan_t": np.asarray(policy.plan_t, float),
            "plan_x": np.stack(plan_x),
            "plan_u": np.stack(plan_u),
        }
    return SimResult(trajectory=traj, plans=plans)


def _row(t, x, x_star, u, act: Action, d, env, j) -> list:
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
    ]


def audit(
    trajectory: pd.DataFrame, solver: Any, beta: float, rtol: float = 1e-6,
    u_bounds: Any = None,
) -> dict:
    """Certificate audit of a run with an independent geodesic solver (higher degree).

    Counts the steps ``k`` whose target is unchanged at ``k + 1``, whose solve succeeded with
    the hard constraint (not relaxed, zero slack), and checks
    ``d_{k+1} <= sqrt(1 - beta) d_k (1 + rtol)`` on them.

    A run with no hard constraint, the contraction controller (ctl int taus) alone (status
    ``n/a``), is audited on its steps whose input lies strictly inside ``U`` (``u_bounds``,
    ``m`` pairs): there the closed loop maps the geodesic onto a curve from ``x*_{k+1}`` to
    ``x_{k+1}`` whose length the LMI bounds by ``sqrt(1 - beta) d_k``; a saturated input voids
    that bound, so those steps are counted as ``saturated_steps`` and not audited.
    ``basis`` says which rule was applied.
    """
    solver.reset()
    names = _state_names(trajectory)
    xs = trajectory[names].to_numpy()
    refs = trajectory[[f"ref_{c}" for c in names]].to_numpy()
    d = np.array([solver.distance(a, b) for a, b in zip(xs, refs, strict=True)])
    rate = math.sqrt(1.0 - beta)
    if u_bounds is not None:
        ub = np.asarray(u_bounds, float)
        margin = 1e-9 * (ub[:, 1] - ub[:, 0])
        U = trajectory[_input_names(trajectory)].to_numpy(float)
        interior = np.all((U > ub[:, 0] + margin) & (U < ub[:, 1] - margin), axis=1)
    else:
        interior = np.zeros(len(trajectory), bool)
    eligible = held = relaxed = saturated = unconstrained = 0
    worst = -np.inf
    for k in range(len(trajectory) - 1):
        row = trajectory.iloc[k]
        if row["target_index"] != trajectory.iloc[k + 1]["target_index"]:
            continue
        if row["status"] == NO_NLP:  # the contraction controller alone: no hard constraint
            unconstrained += 1
            if not interior[k]:
                saturated += 1
                continue
        elif row["status"] not in SUCCESS or bool(row["fallback"]):
            continue
        elif bool(row["relaxed"]) or not row["slack"] == 0.0:
            relaxed += 1
            continue
        eligible += 1
        ok = d[k + 1] <= rate * d[k] * (1 + rtol) + 1e-12
        held += int(ok)
        if d[k] > 0:
            worst = max(worst, d[k + 1] / d[k])
    return {
        "audit_distance": d.tolist(),
        "eligible_steps": eligible,
        "held_steps": held,
        "audit_fraction": held / eligible if eligible else float("nan"),
        "relaxed_steps": relaxed,
        "saturated_steps": saturated,
        "basis": "unsaturated steps" if unconstrained else "hard constraint",
        "worst_ratio": float(worst) if eligible else float("nan"),
        "required_ratio": rate,
        "audit_degree": solver.degree,
        "rtol": rtol,
    }


def summarise(trajectory: pd.DataFrame, dt: float, cost: Any = None,
              price: Any = None) -> dict:
    """Statistics of a run: solve times, solved fraction, IAE per target interval, energy.

    ``iae`` is ``sum_i int |x_i - x_i*| dt`` over the states (and ``iae_per_state`` each term);
    ``control_energy`` is ``sum |u|^2 dt``; ``economic_cost`` is ``sum l(x, u, dt) dt`` with
    ``cost`` the MPC's economic cost (equal to ``control_energy`` for the paper's ``||u||^2``).
    With a ``price`` (:class:`ccmpc.economics.PriceProfile`) each step's term is weighted by its
    mean price ``pbar_k`` over ``[t_k, t_k + dt]``: ``energy_cost = sum pbar_k |u_k|^2 dt``
    (without a price ``energy_cost = control_energy``).
    """
    applied = trajectory.iloc[:-1]
    names = _state_names(trajectory)
    refs = [f"ref_{c}" for c in names]
    unames = _input_names(trajectory)
    st = applied["solve_time_s"].to_numpy(float)
    solved = applied["status"].isin(SUCCESS).to_numpy()
    err = trajectory[names].to_numpy() - trajectory[refs].to_numpy()
    intervals = []
    for j, grp in trajectory.groupby("target_index"):
        e = err[grp.index.to_numpy()]
        rel = np.abs(e) / np.abs(grp[refs].to_numpy())
        inside = np.all(rel <= 0.01, axis=1)
        # first time after which the states stay within 1% until the interval ends
        settle = None
        if inside[-1]:
            last_out = np.where(~inside)[0]
            first_in = 0 if last_out.size == 0 else int(last_out[-1]) + 1
            settle = float(grp["t"].iloc[first_in] - grp["t"].iloc[0])
        intervals.append(
            {
                "target_index": int(j),
                "t_start": float(grp["t"].iloc[0]),
                "target": grp[refs].iloc[0].tolist(),
                "iae": float(np.abs(e).sum() * dt),
                "final_rel_error": float(rel[-1].max()),
                "within_1pct_at_end": bool(inside[-1]),
                "settling_time_s": settle,
            }
        )
    U = applied[unames].to_numpy(float)
    X = applied[names].to_numpy(float)
    energy = float((U**2).sum() * dt)
    tk = applied["t"].to_numpy(float)
    pbar = (np.ones(len(tk)) if price is None
            else np.array([price.mean(a, a + dt) for a in tk]))
    energy_cost = float((pbar * (U**2).sum(axis=1)).sum() * dt)
    economic = energy_cost if cost is None else float(
        sum(w * float(cost(x, u, dt)) for w, x, u in zip(pbar, X, U, strict=True)) * dt)
    return {
        "steps": int(len(applied)),
        "solve_time_s": {
            "mean": float(np.mean(st)),
            "median": float(np.median(st)),
            "p95": float(np.percentile(st, 95)),
            "max": float(np.max(st)),
        },
        "solved_fraction": float(solved.mean()),
        "fallback_steps": int(applied["fallback"].sum()),
        "relaxed_steps": int(applied["relaxed"].astype(bool).sum()),
        "plan_relaxed_steps": int((applied["plan_slack"].fillna(0) > NO_SLACK).sum()),
        "plan_excess_max": float(np.nanmax(applied["plan_excess"].to_numpy(float), initial=0.0)),
        "plan_check": _plan_check_summary(applied),
        "newton_steps": int(applied["newton"].astype(bool).sum()),
        "resolved_steps": (int(applied["resolved"].astype(bool).sum())
                           if "resolved" in applied else 0),
        "plan_excess_steps": int((applied["plan_excess"].fillna(0) > PLAN_EXCESS_TOL).sum()),
        "status_counts": {str(k): int(v) for k, v in applied["status"].value_counts().items()},
        **_failure_counts(applied),
        "iae": float(sum(i["iae"] for i in intervals)),
        "iae_per_state": [float(np.abs(err[:, i]).sum() * dt) for i in range(len(names))],
        "iae_per_target": intervals,
        "control_energy": energy,
        "energy_cost": energy_cost,
        "economic_cost": economic,
        "all_targets_within_1pct": bool(all(i["within_1pct_at_end"] for i in intervals)),
    }


FAILED_STATUSES = ("infeasible", "max_iter", "solver_failed", "geodesic_failed")
"""The statuses of a failed step (:data:`ccmpc.mpc.STATUSES` but ``solved``/``acceptable``):
its NLP gave no usable plan and the fallback acted. ``n/a`` (a controller without an NLP, the
contraction-controller baseline) is not a failure."""


def _failure_counts(applied: pd.DataFrame) -> dict:
    """``failed_steps``: steps whose NLP failed (any status but ``solved``, ``acceptable`` and
    ``n/a``), answered by the fallback; ``failures``: those steps by status."""
    failed = ~applied["status"].isin((*SUCCESS, NO_NLP))
    counts = applied.loc[failed, "status"].value_counts()
    return {"failed_steps": int(failed.sum()),
            "failures": {str(k): int(counts[k]) for k in sorted(counts.index)}}


def _plan_check_summary(applied: pd.DataFrame) -> dict:
    """Counts of the independent plan check: steps checked (solved, no slack), steps with a
    planned pair violating (shrinking_Rdist), those pairs, the worst planned ratio."""
    v = applied.get("plan_violations", pd.Series(dtype=float)).to_numpy(float)
    r = applied.get("plan_ratio", pd.Series(dtype=float)).to_numpy(float)
    ok = np.isfinite(v)
    return {"checked_steps": int(ok.sum()), "violating_steps": int((v[ok] > 0).sum()),
            "violating_pairs": int(v[ok].sum()),
            "worst_ratio": float(np.nanmax(r)) if np.isfinite(r).any() else None,
            "criterion": "d_i(x_{j+1}) <= sqrt(1 - beta_i) d_i(x_j) (1 + 1e-3) + 1e-4 d_0, "
                         "region-boxed multi-start distance"}


def cost_from(cfg: dict) -> Any:
    """The MPC's economic cost ``l(x, u, tau)`` of the config (``mpc.cost``, ``u_ref``,
    ``u_scale``)."""
    from ccmpc.mpc import make_cost

    mpc_cfg = cfg["mpc"]
    return make_cost(mpc_cfg["cost"], mpc_cfg.get("u_ref"), mpc_cfg.get("u_scale"))


def price_from(cfg: dict) -> Any:
    """The price profile of the run's scenario (``scenario.price``), or ``None``."""
    from ccmpc.economics import PriceProfile

    return PriceProfile.from_config(cfg["scenario"].get("price"))


def perturbations_from(cfg: dict) -> tuple[Disturbance | None, MeasurementNoise | None]:
    """The unmeasured disturbance and the measurement noise of a robustness run (the case
    slice's ``perturbation``, :func:`ccmpc.config.case_config`), each ``None`` if absent."""
    from ccmpc.processes import make_process, params_with_defaults

    pert = cfg.get("perturbation") or {}
    dist = noise = None
    if pert.get("disturbance"):
        spec = pert["disturbance"]
        changed = dict(spec.get("params") or {})
        params = params_with_defaults(cfg["plant"]["model"], {**cfg["plant"]["params"], **changed})
        rate = spec.get("rate")
        dist = Disturbance(float(spec["t"]),
                           make_process(cfg["plant"]["model"], params,
                                        cfg["plant"]["discretisation"]),
                           changed, None if rate is None else np.asarray(rate, float))
    std = pert.get("noise_std")
    if std is not None and np.any(np.asarray(std, float) > 0):
        n = len(cfg["bounds"]["x"])
        noise = MeasurementNoise(np.broadcast_to(np.asarray(std, float), (n,)).copy(),
                                 int(pert.get("seed", 0)), np.asarray(cfg["bounds"]["x"], float))
    return dist, noise


def build_policy(spec: dict, cfg: dict, metrics: list[Any]) -> Policy:
    """The policy of a run (``ccmpc.config.runs``) from its certified metrics, in segment order.

    ``metrics[i]`` is the metric of ``spec['segments'][i]`` (a list with one metric per segment;
    the same object may repeat).
    """
    from ccmpc.config import process_from
    from ccmpc.controllers import ContractionController
    from ccmpc.mpc import ContractionMPC, Segment

    plant = process_from(cfg, "plant")
    model = process_from(cfg, "mpc")
    u_bounds = np.asarray(cfg["bounds"]["u"], float)
    region = np.asarray(cfg["region"]["x"], float)
    fallback = ContractionController(metrics[0], plant.equilibrium_input, u_bounds, n=plant.n,
                                     box=region)
    if spec["controller"] == "contraction_controller":
        return ContractionPolicy(fallback)
    if spec["controller"] == "unconstrained":
        fallback = None  # the economic baseline holds its last input instead
    segs = [
        Segment(s["tau"], s["N"], s["beta"], m)
        for s, m in zip(spec["segments"], metrics, strict=True)
    ]
    mpc_cfg = cfg["mpc"]
    implicit = (mpc_cfg.get("formulation", "implicit") == "implicit"
                and spec["controller"] == "mpc")
    if implicit:
        from ccmpc.mpc_implicit import ImplicitContractionMPC
    mpc = (ImplicitContractionMPC if implicit else ContractionMPC)(
        model,
        segs,
        cfg["bounds"]["x"],
        u_bounds,
        path_bounds=cfg["region"]["x"],
        constrained=spec["controller"] == "mpc",
        cost=cost_from(cfg),
        price=price_from(cfg),
        geodesic_degree=mpc_cfg["geodesic_degree"],
        penalty=mpc_cfg["penalty"],
        max_iter=mpc_cfg["max_iter"],
        newton=mpc_cfg["newton"],
        plan_constraints=mpc_cfg.get("plan_constraints", "relative"),
    )
    return MPCPolicy(mpc, fallback=fallback, name=spec["controller"])


def _path_box(metrics: list[Any]) -> np.ndarray | None:
    """Intersection of the boxes where the metrics are positive definite (``pd_box``), if any."""
    boxes = [np.asarray(m.pd_box, float) for m in metrics if getattr(m, "pd_box", None) is not None]
    if not boxes:
        return None
    return np.column_stack([np.max([b[:, 0] for b in boxes], axis=0),
                            np.min([b[:, 1] for b in boxes], axis=0)])


def run_case(spec: dict, cfg: dict, metrics: list[Any]) -> tuple[SimResult, dict]:
    """Build, simulate, summarise and audit one run; returns the result and its summary."""
    from ccmpc.config import process_from

    plant = process_from(cfg, "plant")
    policy = build_policy(spec, cfg, metrics)
    beta = spec["segments"][0]["beta"]
    region = np.asarray(cfg["region"]["x"], float)
    dist = BoxGeodesicSolver(metrics[0].M_casadi, plant.n, DEFAULT_DEGREE, region)
    scenario = Scenario.from_config(cfg["scenario"])
    dt = float(cfg["plant"]["dt"])
    disturbance, noise = perturbations_from(cfg)
    result = simulate(plant, policy, scenario, dt, cfg["bounds"]["u"], distance=dist, beta=beta,
                      disturbance=disturbance, noise=noise)
    summary = summarise(result.trajectory, dt, cost_from(cfg), price_from(cfg))
    ub = np.asarray(cfg["bounds"]["u"], float)
    U = result.trajectory.iloc[:-1][_input_names(result.trajectory)].to_numpy(float)
    summary["inputs_in_U"] = bool(np.all(np.isfinite(U)) and np.all(U >= ub[:, 0])
                                  and np.all(U <= ub[:, 1]))
    audit_solver = MultiStartDistance(metrics[0], plant.n, cfg["audit"]["geodesic_degree"],
                                      region)
    aud = audit(result.trajectory, audit_solver, beta, u_bounds=cfg["bounds"]["u"])
    result.trajectory["audit_distance"] = aud.pop("audit_distance")
    summary["audit"] = aud
    summary["audit_fraction"] = aud["audit_fraction"]
    return result, summary


def empty_trajectory(n: int = 2, m: int = 1) -> pd.DataFrame:
    """A trajectory table with the standard columns and no rows (a run that did not happen)."""
    return pd.DataFrame(
        {c: pd.Series(dtype="object" if c == "status" else "float64")
         for c in trajectory_columns(n, m)}
    )
