"""Solver faults injected into short closed loops of the main MPC (the implicit core).

Each fault (an MPC solver failure, an infeasible NLP, a geodesic failure, NaN from the
prediction model) must be recorded with its status in the trajectory, answered by the
fallback (the saturated contraction controller), keep the applied input in ``U``, raise
nothing, and be counted as a failed step by :func:`ccmpc.simulation.audit.summarise`. A first-step
contraction constraint that no ``u`` in ``U`` meets is not a failure: the MPC relaxes it
(phase 1) and records the step as ``relaxed``.
"""

from __future__ import annotations

import copy
import dataclasses
from dataclasses import dataclass

import casadi as ca
import numpy as np
import pytest

from ccmpc import processes
from ccmpc.processes.base import is_casadi
from ccmpc.processes.coupled_tanks import CoupledTanks
from ccmpc.report import specs, tables
from ccmpc.simulation import case
from ccmpc.simulation.audit import summarise
from ccmpc.simulation.columns import SUCCESS
from ccmpc.simulation.loop import Scenario, simulate
from ccmpc.study import runs as cr

FAULT_STEPS = (3, 6)


def _spec(cfg, **seg_beta):
    spec = copy.deepcopy(cr.run_spec(cfg, "main").as_dict())
    for s in spec["segments"]:
        s["beta"] = seg_beta.get("beta", s["beta"])
    return spec


def _metrics(paper_metrics, spec):
    return [paper_metrics[(s["tau"], 0.3)] for s in spec["segments"]]


class StepCounter:
    """Wraps a policy's ``act``: ``k`` is the index of the step being decided."""

    def __init__(self, policy):
        self.k = -1
        self.policy = policy
        act = policy.act

        def counted(x, x_star, u_star, t=0.0):
            self.k += 1
            return act(x, x_star, u_star, t=t)

        policy.act = counted

    @property
    def faulty(self) -> bool:
        return self.k in FAULT_STEPS


def _run(cfg, policy, t_end=9.0, x0=None):
    scen = dict(cfg["scenario"], t_end=t_end)
    if x0 is not None:
        scen["x0"] = list(x0)
    plant = processes.process_from(cfg, "plant")
    return simulate(plant, policy, Scenario.from_config(scen), float(cfg["plant"]["dt"]),
                        cfg["bounds"]["u"]).trajectory


def _check_failures(traj, cfg, steps, status):
    """The faulty steps are recorded with ``status`` and answered by the fallback, in ``U``;
    ``summarise`` counts exactly those steps as failures."""
    applied = traj.iloc[:-1]
    lo, hi = np.asarray(cfg["bounds"]["u"], float)[0]
    u = applied["u"].to_numpy(float)
    assert np.all(np.isfinite(u)) and np.all((u >= lo) & (u <= hi))
    assert np.all(np.isfinite(traj[["x1", "x2"]].to_numpy(float)))
    failed = applied.index[~applied["status"].isin(SUCCESS)].tolist()
    assert failed == list(steps), applied[["t", "status", "fallback"]]
    assert (applied.loc[failed, "status"] == status).all(), applied.loc[failed, "status"]
    assert applied.loc[failed, "fallback"].all()
    assert not applied.drop(index=failed)["fallback"].any()
    summary = summarise(traj, float(cfg["plant"]["dt"]))
    assert summary["failed_steps"] == len(steps) == summary["fallback_steps"]
    assert summary["failures"] == ({status: len(steps)} if steps else {})
    assert summary["solved_fraction"] == pytest.approx(1 - len(steps) / len(applied))
    # the report's baselines table counts them too
    row = tables.baselines_table(specs.study_context(cfg),
                                 {"main": dict(summary, status="completed")}).iloc[0]
    assert row["failed_steps"] == len(steps) and row["fallback_steps"] == len(steps)
    return summary


class _FailingSolver:
    """An ``nlpsol`` (IPOPT or the SQP) that fails on the faulty steps: raises (as CasADi does
    on a NaN evaluation) or returns with the status ``Restoration_Failed``."""

    def __init__(self, real, counter, how):
        self.real, self.counter, self.how, self._failed = real, counter, how, False

    def __call__(self, **kw):
        self._failed = self.counter.faulty
        if self._failed and self.how == "raise":
            raise RuntimeError("injected: NaN detected in an evaluation")
        return self.real(**kw)

    def stats(self):
        stats = dict(self.real.stats())
        if self._failed and self.how == "restoration":
            stats.update(return_status="Restoration_Failed", success=False)
        return stats


@pytest.mark.parametrize("how", ["raise", "restoration"])
def test_mpc_solver_failure_falls_back(paper_config, paper_metrics, how):
    cfg = paper_config
    spec = _spec(cfg)
    policy = case.build_policy(spec, case.CaseSettings.from_config(cfg),
                               _metrics(paper_metrics, spec))
    counter = StepCounter(policy)
    mpc = policy.mpc
    mpc.solver = _FailingSolver(mpc.solver, counter, how)
    mpc.solver_cold = _FailingSolver(mpc.solver_cold, counter, how)
    if mpc.solver_sqp is not None:  # the SQP tried first (mpc.nlp_solver)
        mpc.solver_sqp = _FailingSolver(mpc.solver_sqp, counter, how)
    newton = mpc._newton.solve

    def no_newton(*args, **kwargs):  # the warm Newton step fails too on the faulty steps
        res = newton(*args, **kwargs)
        if counter.faulty:
            res.success = False
        return res

    mpc._newton.solve = no_newton
    traj = _run(cfg, policy)
    _check_failures(traj, cfg, FAULT_STEPS, "solver_failed")


def test_infeasible_nlp_falls_back(paper_config, paper_metrics):
    """Genuinely infeasible: near the top of the upper tank with the pump held high
    (``U = [9, 10]`` V), every input overfills it, so no plan stays in ``X`` (the state bounds
    are hard): IPOPT reports the problem infeasible on every step and the contraction
    controller (saturated to ``U``) acts."""
    cfg = copy.deepcopy(paper_config)
    cfg["bounds"]["u"] = [[9.0, 10.0]]
    spec = _spec(cfg)
    policy = case.build_policy(spec, case.CaseSettings.from_config(cfg),
                               _metrics(paper_metrics, spec))
    traj = _run(cfg, policy, t_end=3.0, x0=[9.9, 9.9])
    _check_failures(traj, cfg, (0, 1, 2), "infeasible")


def test_unmeetable_contraction_constraint_is_relaxed_not_failed(paper_config, paper_metrics):
    """beta = 0.99 asks for d(x+) <= 0.1 d(x) in one second: no u in U achieves it, so
    phase 1 applies the least-violating input and the step is recorded as relaxed (status
    ``relaxed``, a success, no fallback): a legitimate outcome, not a failure."""
    cfg = paper_config
    spec = _spec(cfg, beta=0.99)
    policy = case.build_policy(spec, case.CaseSettings.from_config(cfg),
                               _metrics(paper_metrics, spec))
    traj = _run(cfg, policy, t_end=4.0)
    applied = traj.iloc[:-1]
    assert applied["relaxed"].all() and applied["status"].isin(SUCCESS).all()
    assert (applied["status"] == "relaxed").all()  # its own status, not IPOPT's acceptable
    assert not applied["fallback"].any()
    summary = _check_failures(traj, cfg, (), "")
    assert summary["relaxed_steps"] == len(applied) and summary["failed_steps"] == 0


@pytest.mark.parametrize("how", ["nan", "not_converged", "plan_only"])
def test_geodesic_failure_falls_back(paper_config, paper_metrics, how):
    """The MPC's distance solver returns NaN energies or non-converged paths on the faulty
    steps (``plan_only``: only for the slow segment's batch of predicted states, the measured
    state's distance is fine): the step is ``geodesic_failed``, never solved on a wrong
    distance."""
    cfg = paper_config
    spec = _spec(cfg)
    policy = case.build_policy(spec, case.CaseSettings.from_config(cfg),
                               _metrics(paper_metrics, spec))
    counter = StepCounter(policy)
    for sd in policy.mpc._sd:
        real = sd.solve

        def solve(X, *args, _real=real, **kwargs):
            res = _real(X, *args, **kwargs)
            if counter.faulty and (how != "plan_only" or np.shape(X)[0] > 1):
                res.converged[:] = False
                if how == "nan":
                    res.value[:] = np.nan
            return res

        sd.solve = solve
    traj = _run(cfg, policy)
    _check_failures(traj, cfg, FAULT_STEPS, "geodesic_failed")


@dataclass
class _NaNTanks(CoupledTanks):
    """The tanks model, NaN where the lower level is in ``nan_band``."""

    nan_band: tuple = (1.45, 1.55)

    def rhs_drift(self, x):
        f = super().rhs_drift(x)
        lo, hi = self.nan_band
        if is_casadi(x):
            return ca.if_else(ca.logic_and(x[1] > lo, x[1] < hi), ca.DM.nan(self.n, 1), f)
        x = np.asarray(x, float)
        return np.where((x[1] > lo) & (x[1] < hi), np.nan, f)


def test_nan_from_the_prediction_model_falls_back(paper_config, paper_metrics):
    """The MPC's prediction model returns NaN where 1.45 < x2 < 1.55 cm (the plant is the
    true model): a step measured there (its first predicted step is NaN) or whose plan must
    pass there fails, is recorded and falls back; the loop goes on past the band."""
    cfg = paper_config
    spec = _spec(cfg)
    settings = dataclasses.replace(case.CaseSettings.from_config(cfg),
                                   model=_NaNTanks(**cfg["plant"]["params"]))
    policy = case.build_policy(spec, settings, _metrics(paper_metrics, spec))
    traj = _run(cfg, policy, t_end=9.0)
    applied = traj.iloc[:-1]
    failed = tuple(applied.index[~applied["status"].isin(SUCCESS)])
    in_band = tuple(applied.index[(applied["x2"] > 1.45) & (applied["x2"] < 1.55)])
    assert in_band and set(in_band) <= set(failed), (in_band, failed)
    assert applied["status"].isin(SUCCESS).iloc[max(failed) + 1:].any()  # recovers
    _check_failures(traj, cfg, failed, "solver_failed")


def test_nan_from_the_plant_stops_with_one_clear_error(paper_config, paper_metrics):
    """A plant (the true model) that returns NaN leaves nothing to measure: the closed loop
    stops with one error naming the time, not deep inside a controller."""
    cfg = paper_config
    spec = _spec(cfg)
    policy = case.build_policy(spec, case.CaseSettings.from_config(cfg),
                               _metrics(paper_metrics, spec))
    plant = _NaNTanks(**cfg["plant"]["params"])
    scen = Scenario.from_config(dict(cfg["scenario"], t_end=9.0))
    with pytest.raises(RuntimeError, match=r"plant: non-finite state .* at t = \d"):
        simulate(plant, policy, scen, 1.0, cfg["bounds"]["u"])


def test_summary_counts_failures_by_status():
    traj = case.empty_trajectory(2, 1)
    rows = []
    for k, (status, fb) in enumerate([("solved", False), ("max_iter", True),
                                      ("acceptable", False), ("infeasible", True),
                                      ("max_iter", True), ("n/a", False)]):
        rows.append({"t": float(k), "x1": 1.0, "x2": 1.0, "ref_x1": 2.0, "ref_x2": 2.0, "u": 0.5,
                     "status": status, "fallback": fb, "relaxed": False, "newton": False,
                     "resolved": False, "target_index": 0, "solve_time_s": 0.0})
    import pandas as pd

    traj = pd.concat([traj, pd.DataFrame(rows)], ignore_index=True)
    summary = summarise(traj, 1.0)
    # the last row is the final state (no input): 5 applied steps, "n/a" never fails
    assert summary["failed_steps"] == 3
    assert summary["failures"] == {"infeasible": 1, "max_iter": 2}
