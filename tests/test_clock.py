"""Where a solve's time goes (ccmpc.control.clock): the implicit MPC's parts against timers
of the test's own around the same calls, and why each cold step was cold."""

import time

import numpy as np
import pytest

from ccmpc import processes
from ccmpc.control.clock import PARTS, StepClock
from ccmpc.control.mpc import ImplicitContractionMPC
from ccmpc.control.result import ColdReason, Segment
from ccmpc.simulation.audit import summarise
from ccmpc.simulation.loop import MPCPolicy, Scenario, simulate

BETA = 0.3
REGION = [[0.5, 10.0], [0.5, 10.0]]


def test_the_clock_adds_each_calls_time_to_its_part():
    clock = StepClock()
    slow = clock.timed("nlp", lambda s: time.sleep(s) or s)
    t0 = time.perf_counter()
    assert slow(0.01) == 0.01 and slow(0.02) == 0.02
    assert 0.03 <= clock.nlp <= time.perf_counter() - t0
    assert clock.distance == clock.linalg == 0.0
    with pytest.raises(ZeroDivisionError):  # an exception is still counted, and passed on
        clock.timed("linalg", lambda: 1 / 0)()
    assert clock.linalg > 0.0
    clock.reset()
    assert clock.parts() == dict.fromkeys(PARTS, 0.0)
    with pytest.raises(ValueError, match="no part 'python'"):
        clock.timed("python", print)


class _Stopwatch:
    """The test's own timer around a callable: total seconds and calls."""

    def __init__(self, fn):
        self.fn, self.seconds, self.calls = fn, 0.0, 0

    def __call__(self, *args, **kwargs):
        t0 = time.perf_counter()
        try:
            return self.fn(*args, **kwargs)
        finally:
            self.seconds += time.perf_counter() - t0
            self.calls += 1

    def stats(self):  # the CasADi solvers' own method, passed through
        return self.fn.stats()


@pytest.fixture(scope="module")
def mpc(paper_config, paper_metrics):
    plant = processes.process_from(paper_config)
    segs = [Segment(1.0, 1, BETA, paper_metrics[(1.0, BETA)]),
            Segment(10.0, 3, BETA, paper_metrics[(10.0, BETA)])]
    return ImplicitContractionMPC(plant, segs, paper_config["bounds"]["x"],
                                  paper_config["bounds"]["u"], path_bounds=REGION)


def test_the_parts_are_the_time_in_those_calls(mpc):
    """The distance and NLP parts equal the test's stopwatches around every geodesic solve and
    every solver call, to the calls' overheads; the parts add up to no more than the solve
    time."""
    mpc.reset()
    watches = [_Stopwatch(sd.solve) for sd in mpc._sd]
    for sd, watch in zip(mpc._sd, watches, strict=True):
        sd.solve = watch
    solvers = {name: _Stopwatch(getattr(mpc, name))
               for name in ("solver", "solver_cold", "solver_sqp")
               if getattr(mpc, name) is not None}
    for name, watch in solvers.items():
        setattr(mpc, name, watch)
    try:
        x_star = np.array([2.5, 2.5])
        x = np.array([1.0, 1.0])
        for k in range(4):
            for w in (*watches, *solvers.values()):
                w.seconds, w.calls = 0.0, 0
            res = mpc.solve(x, x_star)
            assert res.success, res.status
            parts = res.time_parts
            assert set(parts) == set(PARTS) and all(v >= 0.0 for v in parts.values())
            assert sum(parts.values()) <= res.solve_time_s
            for part, ws in (("distance", watches), ("nlp", list(solvers.values()))):
                seconds, calls = sum(w.seconds for w in ws), sum(w.calls for w in ws)
                # the stopwatch wraps the clock's wrapper of a distance and is wrapped by the
                # clock's timer of a solver call: they differ by the call overheads only
                # (2 ms for a preemption of this process on a loaded machine)
                assert abs(seconds - parts[part]) <= 2e-3 + 20e-6 * calls, (k, part)
            assert (parts["nlp"] > 0.0) == bool(res.cold) == (not res.newton), k
            x = mpc.process.step(x, res.u, 1.0)
    finally:
        for sd, watch in zip(mpc._sd, watches, strict=True):
            sd.solve = watch.fn
        for name, watch in solvers.items():
            setattr(mpc, name, watch.fn)


def test_each_cold_step_says_why(mpc):
    """The first step has no last solution; the next ones at the same target are warm; a new
    target is cold for that reason; the closed loop's summary lists them with their times."""
    mpc.reset()
    x_star, x = np.array([2.5, 2.5]), np.array([1.0, 1.0])
    first = mpc.solve(x, x_star)
    assert first.cold == ColdReason.NO_SOLUTION
    x = mpc.process.step(x, first.u, 1.0)
    warm = mpc.solve(x, x_star)
    assert warm.newton and warm.cold == "" and warm.time_parts["nlp"] == 0.0
    moved = mpc.solve(x, np.array([5.0, 5.0]))
    assert moved.cold == ColdReason.NEW_TARGET
    # at the target no plan is solved, so the next step away from it has no warm start
    mpc.reset()
    at = mpc.solve(np.array([5.0, 5.0]), np.array([5.0, 5.0]))
    assert at.cold == "" and at.time_parts["nlp"] == 0.0 and not at.newton
    assert mpc.solve(np.array([4.9, 5.0]), np.array([5.0, 5.0])).cold == ColdReason.AT_TARGET

    mpc.reset()
    scen = Scenario(x0=np.array([1.0, 1.0]), t_end=12.0, target_times=np.array([0.0, 6.0]),
                    targets=np.array([[2.5, 2.5], [3.0, 3.0]]))
    traj = simulate(mpc.process, MPCPolicy(mpc), scen, 1.0, mpc.u_bounds).trajectory
    summary = summarise(traj, 1.0)
    cold_at = dict(summary["cold_steps"])
    assert cold_at[0.0] == ColdReason.NO_SOLUTION and cold_at[6.0] == ColdReason.NEW_TARGET
    parts = summary["time_parts_s"]
    assert parts["all"]["steps"] == parts["warm"]["steps"] + parts["cold"]["steps"] == 12
    assert parts["cold"]["steps"] == len(cold_at)
    applied = traj.iloc[:-1]
    assert parts["all"]["total"] == pytest.approx(applied["solve_time_s"].mean(), rel=1e-12)
    for part in PARTS:
        assert parts["all"][part] == pytest.approx(applied[f"time_{part}_s"].mean(), rel=1e-12)
    assert parts["all"]["rest"] == pytest.approx(
        parts["all"]["total"] - sum(parts["all"][p] for p in PARTS), rel=1e-9, abs=1e-15)


def test_the_reports_note_is_the_runs_counters():
    """Table I's note: each kind's mean per step and parts in ms with their shares, the cold
    steps grouped by reason; nothing for a run without counters."""
    from ccmpc.report.tables import time_parts_html

    parts = {"all": {"steps": 4, "total": 0.004, "distance": 0.002, "linalg": 0.001,
                     "nlp": 0.0005, "rest": 0.0005},
             "warm": {"steps": 2, "total": 0.001, "distance": 0.0005, "linalg": 0.0005,
                      "nlp": 0.0, "rest": 0.0},
             "cold": {"steps": 0, "total": 0.0, "distance": 0.0, "linalg": 0.0, "nlp": 0.0,
                      "rest": 0.0}}
    note = time_parts_html({"time_parts_s": parts,
                            "cold_steps": [[0.0, "no last solution"], [20.0, "new target"],
                                           [30.0, "new target"]]},
                           {"process": {"time_unit": "s"}})
    assert "all: 4" in note and "4.000" in note and "2.000 (50 %)" in note
    assert "0.500 (12 %)" in note and "warm: 2" in note and "cold: 0" not in note
    assert "no last solution: t = 0 s; new target: t = 20 and 30 s." in note
    assert time_parts_html({"time_parts_s": None}, {}) == ""
    assert time_parts_html(None, {}) == ""
