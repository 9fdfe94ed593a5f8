"""The MPC with implicit squared distances (ccmpc.control.mpc), checked independently."""

import math

import numpy as np
import pytest

from ccmpc import processes
from ccmpc.control.mpc import ImplicitContractionMPC
from ccmpc.control.result import Segment
from ccmpc.control.settings import MPCSettings
from ccmpc.geodesic import GeodesicSolver, MultiStartDistance

BETA = 0.3
REGION = [[0.5, 10.0], [0.5, 10.0]]


@pytest.fixture(scope="module")
def implicit(paper_config, paper_metrics):
    plant = processes.process_from(paper_config)
    m1, m10 = paper_metrics[(1.0, BETA)], paper_metrics[(10.0, BETA)]
    segs = [Segment(1.0, 1, BETA, m1), Segment(10.0, 3, BETA, m10)]
    mpc = ImplicitContractionMPC(plant, segs, paper_config["bounds"]["x"],
                                 paper_config["bounds"]["u"], path_bounds=REGION)
    audit = GeodesicSolver(m1.M_casadi, 2, degree=16)  # independent of the MPC's distance
    return plant, mpc, audit, segs


def test_applied_step_contracts_by_an_independent_distance(implicit):
    plant, mpc, audit, _ = implicit
    x_star = np.array([2.5, 2.5])
    rng = np.random.default_rng(3)
    checked = 0
    for _ in range(6):
        x = x_star + rng.uniform(-0.3, 0.3, 2)
        mpc.reset()
        res = mpc.solve(x, x_star)
        assert res.success, res.status
        assert 0.0 <= res.u[0] <= 10.0
        if not res.relaxed:
            d0 = audit.distance(x, x_star)
            d1 = audit.distance(plant.step(x, res.u, 1.0), x_star)
            assert d1 <= math.sqrt(1 - BETA) * d0 * (1 + 1e-6)
            checked += 1
    assert checked >= 3


def test_relaxed_step_applies_the_least_violation_in_U(implicit):
    """No u in U contracts right after a 2.5 cm rise: the applied input is the one whose d+/d
    is least, found here by an independent fine search over U."""
    plant, mpc, audit, _ = implicit
    x, x_star = np.array([2.5, 2.5]), np.array([5.0, 5.0])
    mpc.reset()
    res = mpc.solve(x, x_star)
    assert res.success and res.relaxed
    d0 = audit.distance(x, x_star)
    grid = np.linspace(0.0, 10.0, 201)
    ratios = [audit.distance(plant.step(x, np.array([u]), 1.0), x_star) / d0 for u in grid]
    assert min(ratios) > math.sqrt(1 - BETA)
    got = audit.distance(plant.step(x, res.u, 1.0), x_star) / d0
    assert got <= min(ratios) + 1e-4


def test_closed_loop_plan_holds_and_its_distances_are_minimal(implicit):
    """Every step's plan: each planned pair contracts by the independent region-boxed
    distance (plan_check, degree 8) and each right-hand side is the minimal path's energy
    (plan_excess against an independent multi-start); Newton does the warm steps."""
    plant, mpc, audit, _ = implicit
    x, x_star = np.array([4.2, 4.6]), np.array([5.0, 5.0])
    mpc.reset()
    newton = 0
    for _ in range(15):
        res = mpc.solve(x, x_star)
        assert res.success
        newton += res.newton
        if not res.relaxed and max(res.slack, default=0.0) <= 1e-6:
            checked, bad, worst = mpc.plan_check(res, x_star)
            assert checked == 4 and bad == 0, worst
        assert mpc.plan_excess(res, x_star) <= 1e-4
        x = plant.step(x, res.u, 1.0)
    assert newton >= 10


def test_newton_steps_agree_with_the_ipopt_route(implicit, paper_config):
    plant, mpc, _, segs = implicit
    ipopt = ImplicitContractionMPC(plant, segs, paper_config["bounds"]["x"],
                                   paper_config["bounds"]["u"], path_bounds=REGION,
                                   settings=MPCSettings(newton=False))
    x, x_star = np.array([4.2, 4.6]), np.array([5.0, 5.0])
    mpc.reset()
    compared = 0
    for _ in range(8):
        res, ref = mpc.solve(x, x_star), ipopt.solve(x, x_star)
        assert res.success and ref.success
        if res.newton:
            assert res.u[0] == pytest.approx(ref.u[0], rel=1e-4, abs=1e-6)
            compared += 1
        x = plant.step(x, res.u, 1.0)
    assert compared >= 5


def test_at_the_target_the_plan_holds_the_equilibrium(implicit):
    plant, mpc, _, _ = implicit
    x_star = np.array([5.0, 5.0])
    mpc.reset()
    res = mpc.solve(x_star.copy(), x_star)
    assert res.status == "solved" and res.iterations == 0
    np.testing.assert_allclose(res.u, plant.equilibrium_input(x_star))
    assert mpc.plan_check(res, x_star)[0] == 0  # nothing to check: the plan stays at x*


def test_resolve_repairs_a_longer_local_geodesic(implicit):
    """A slot's path replaced by a longer critical path (a local geodesic that is not the
    minimal one) is found and replaced by resolve(): the plan's distances are minimal again."""
    plant, mpc, _, _ = implicit
    x, x_star = np.array([4.2, 4.6]), np.array([5.0, 5.0])
    mpc.reset()
    res = mpc.solve(x, x_star)
    assert res.success
    ms = MultiStartDistance(mpc.segments[1].metric, 2, mpc.D, REGION)
    true = [ms.distance(res.plan_x[k], x_star) ** 2 for k in mpc._slots[1]]
    np.testing.assert_allclose(mpc._values[1], true, rtol=1e-9)
    again = mpc.resolve()
    assert again is not None and again.success
    assert again.u[0] == pytest.approx(res.u[0], rel=1e-8)


def test_the_implicit_mpc_needs_a_metric_per_segment(paper_config, paper_metrics):
    plant = processes.process_from(paper_config)
    with pytest.raises(ValueError, match="every segment needs a metric"):
        ImplicitContractionMPC(plant, [Segment(1.0, 1, BETA, None)],
                               [[0, 10], [0, 10]], [[0, 10]])
    with pytest.raises(ValueError, match="mpc.plan_constraints"):
        MPCSettings(plan_constraints="loose")


def test_statuses_are_plain_strings(implicit):
    """A result's status is a :class:`Status` value stored as its plain string (the
    trajectory's status column holds strings)."""
    from ccmpc.status import Status

    _, mpc, _, _ = implicit
    x_star = np.array([5.0, 5.0])
    mpc.reset()
    res = mpc.solve(x_star.copy(), x_star)
    assert type(res.status) is str and res.status == Status.SOLVED == "solved"


def test_near_the_target_the_warm_steps_are_newton_steps(implicit):
    """Close to the target every step after the first is a verified Newton step: the warm
    start is the last plan scaled towards the target by d_1(x_k) / d_1(x_{k-1}) (from the
    unscaled plan, whose relative constraints start 1 - rho^2 off, the Newton step diverged
    there and the SQP/IPOPT route took over)."""
    plant, mpc, _, _ = implicit
    x_star = np.array([2.5, 2.5])
    x = x_star + np.array([0.004, -0.006])
    mpc.reset()
    newton = []
    for _ in range(10):
        res = mpc.solve(x, x_star)
        assert res.success, res.status
        newton.append(res.newton)
        x = np.asarray(plant.step(x, res.u, 1.0), float)
    assert all(newton[1:]), newton


def test_after_a_relaxed_step_one_newton_solve_from_the_last_plan(implicit):
    """After a 2.5 cm rise the first steps are relaxed (no u in U contracts). From a relaxed
    solution phase 1 comes first, its fixed input's multiplier is dropped and the first
    constraint starts active: each following step is one verified Newton solve from the last
    plan. (Before, the Newton step ran from the relaxed solution's active set, failed twice
    with more active constraints than free variables, and the step took 3-5 times longer.)"""
    plant, mpc, _, _ = implicit
    x, x_star = np.array([2.5, 2.5]), np.array([5.0, 5.0])
    mpc.reset()
    calls = []
    solve = mpc._newton.solve

    def counted(*a, **k):
        calls[-1] += 1
        return solve(*a, **k)

    mpc._newton.solve = counted
    try:
        steps = []
        for _ in range(8):
            calls.append(0)
            res = mpc.solve(x, x_star)
            assert res.success, res.status
            steps.append((res.relaxed, res.newton, calls[-1]))
            x = np.asarray(plant.step(x, res.u, 1.0), float)
    finally:
        mpc._newton.solve = solve
    after = [s for prev, s in zip(steps[:-1], steps[1:], strict=True) if prev[0]]
    assert steps[0][0] and after, steps  # relaxed steps, and steps after them
    assert all(newton and n == 1 for _, newton, n in after), steps


def test_a_cold_step_finishes_from_multistart_paths(paper_config, paper_metrics):
    """The main run to just after its second target change (t = 80 s, a cold step: phase 1,
    the SQP, the Newton finish). The finish starts every slot's path from a multi-start at the
    SQP's solution, so the plan's distances are minimal without a re-solve (before, the
    continued paths were longer local geodesics there and the closed loop re-solved the step:
    23-25 ms, the run's slowest)."""
    import copy

    from ccmpc.simulation.case import run_case
    from ccmpc.simulation.columns import PLAN_EXCESS_TOL
    from ccmpc.study import runs as cr

    cfg = copy.deepcopy(paper_config)
    cfg["scenario"]["t_end"] = 83.0
    spec = cr.run_spec(cfg, "main").as_dict()
    metrics = [paper_metrics[(s["tau"], s["beta"])] for s in spec["segments"]]
    result, _ = run_case(spec, cr.case_config(cfg, "main"), metrics)
    row = result.trajectory.set_index("t").loc[80.0]
    assert row["status"] in ("solved", "relaxed"), row
    assert not row["resolved"], row
    assert row["plan_excess"] <= PLAN_EXCESS_TOL, row
