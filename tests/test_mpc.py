"""The contraction-constrained MPC and the closed loop, checked independently of the NLP."""

import math

import numpy as np
import pytest

from ccmpc import processes
from ccmpc.control.paths import ContractionMPC, Segment
from ccmpc.geodesic import GeodesicSolver
from ccmpc.simulation import run_case
from ccmpc.study import runs as cr

BETA = 0.3


@pytest.fixture(scope="module")
def setup(paper_config, paper_metrics):
    plant = processes.process_from(paper_config)
    m1, m10 = paper_metrics[(1.0, BETA)], paper_metrics[(10.0, BETA)]
    mpc = ContractionMPC(plant, [Segment(1.0, 1, BETA, m1), Segment(10.0, 3, BETA, m10)],
                         paper_config["bounds"]["x"], paper_config["bounds"]["u"])
    audit = GeodesicSolver(m1.M_casadi, 2, degree=16)  # independent of the NLP's paths
    return plant, mpc, audit


def test_first_step_satisfies_contraction_constraint(setup):
    plant, mpc, audit = setup
    x_star = np.array([2.5, 2.5])
    rng = np.random.default_rng(3)
    checked = 0
    for _ in range(6):
        x = x_star + rng.uniform(-0.3, 0.3, 2)
        mpc.reset()
        res = mpc.solve(x, x_star)
        assert res.success, res.status
        assert 0.0 <= res.u[0] <= 10.0
        d0 = audit.distance(x, x_star)
        d1 = audit.distance(plant.step(x, res.u, 1.0), x_star)
        if not res.relaxed:
            assert res.first_slack == 0.0
            assert d1 <= math.sqrt(1 - BETA) * d0 * (1 + 1e-5)
            checked += 1
    assert checked >= 3  # near the target the hard constraint is feasible


def test_infeasible_first_step_is_the_least_violation_in_U(setup):
    """Right after a 2.5 cm rise no u in U contracts at beta = 0.3: the MPC applies the input
    whose d+/d is least, found here by a fine independent search over U."""
    plant, mpc, audit = setup
    x, x_star = np.array([2.5, 2.5]), np.array([5.0, 5.0])
    mpc.reset()
    res = mpc.solve(x, x_star)
    assert res.success
    d0 = audit.distance(x, x_star)
    grid = np.linspace(0.0, 10.0, 201)
    ratios = [audit.distance(plant.step(x, np.array([u]), 1.0), x_star) / d0 for u in grid]
    best = min(ratios)
    assert best > math.sqrt(1 - BETA)  # the hard constraint is indeed infeasible here
    got = audit.distance(plant.step(x, res.u, 1.0), x_star) / d0
    assert got <= best + 1e-4
    assert res.first_slack > 0 and res.relaxed


def test_unconstrained_economic_mpc_does_not_track_but_constrained_does(paper_config,
                                                                         paper_metrics):
    cfg = {**paper_config, "scenario": {"x0": [1.0, 1.0], "t_end": 40.0,
                                        "targets": [{"t": 0.0, "x": [2.5, 2.5]}]}}
    metrics = [paper_metrics[(1.0, BETA)], paper_metrics[(10.0, BETA)]]
    out = {}
    for controller in ("unconstrained", "mpc"):
        spec = {"id": controller, "controller": controller,
                "segments": cr.segments(paper_config)}
        result, summary = run_case(spec, cfg, metrics)
        out[controller] = (result.trajectory, summary)
    traj_u, summ_u = out["unconstrained"]
    traj_c, summ_c = out["mpc"]
    # l = ||u||^2 alone: the pump stays (nearly) off and the tanks drain. (The Euler tau = 10 s
    # predictions of nearly empty tanks can leave X = [0, 10]^2 whatever u is; such a step is
    # infeasible and gets the documented fallback.)
    solved = traj_u["status"].iloc[:-1] == "solved"
    assert solved.mean() > 0.8
    # (u* = 0.94 V holds the target; what is left keeps the predictions of the draining tanks
    # inside X)
    assert traj_u["u"].iloc[:-1][solved].median() < 0.1
    assert traj_u["x1"].iloc[-1] < 1.0 and not summ_u["iae_per_target"][0]["within_1pct_at_end"]
    assert summ_c["iae_per_target"][0]["within_1pct_at_end"]
    assert abs(traj_c["x1"].iloc[-1] - 2.5) < 0.025


def test_paper_scenario_tracks_every_target(paper_config, paper_metrics):
    spec = cr.run_spec(paper_config, "main").as_dict()
    metrics = [paper_metrics[(s["tau"], s["beta"])] for s in spec["segments"]]
    result, summary = run_case(spec, cr.case_config(paper_config, "main"), metrics)
    traj = result.trajectory
    u = traj["u"].iloc[:-1].to_numpy()
    assert np.all(np.isfinite(u)) and np.all((u >= 0.0) & (u <= 10.0))
    assert summary["all_targets_within_1pct"], summary["iae_per_target"]
    assert summary["solved_fraction"] >= 0.95
    # the certificate audit: wherever the constraint was imposed unrelaxed, it held
    assert summary["audit"]["eligible_steps"] > 30
    assert summary["audit_fraction"] == 1.0
    assert set(result.plans) == {"plan_t", "plan_x", "plan_u"}
    assert result.plans["plan_t"].tolist() == [0.0, 1.0, 11.0, 21.0, 31.0]


def test_newton_warm_steps_agree_with_ipopt_and_contract(setup, paper_config, paper_metrics):
    """Warm steps solved by the verified active-set Newton step (ccmpc.kkt) give the input
    IPOPT gives on the same NLP, and the applied step meets the contraction constraint by an
    independent geodesic check."""
    plant, mpc, audit = setup
    m1, m10 = paper_metrics[(1.0, BETA)], paper_metrics[(10.0, BETA)]
    ipopt_only = ContractionMPC(plant, [Segment(1.0, 1, BETA, m1), Segment(10.0, 3, BETA, m10)],
                                paper_config["bounds"]["x"], paper_config["bounds"]["u"],
                                newton=False)
    x, x_star = np.array([4.2, 4.6]), np.array([5.0, 5.0])
    mpc.reset()
    newton_steps = 0
    for _ in range(15):
        res = mpc.solve(x, x_star)
        ref = ipopt_only.solve(x, x_star)
        assert res.success and ref.success
        assert not ref.newton
        if res.newton:
            newton_steps += 1
            assert abs(res.u[0] - ref.u[0]) <= 1e-3 * max(1.0, abs(ref.u[0]))
            d0 = audit.distance(x, x_star)
            d1 = audit.distance(plant.step(x, res.u, 1.0), x_star)
            if not res.relaxed:
                assert d1 <= math.sqrt(1 - BETA) * d0 * (1 + 1e-5)
        x = plant.step(x, res.u, 1.0)
    assert newton_steps >= 10


def test_plan_check_against_an_independent_distance(setup, paper_metrics):
    """The independent plan check counts exactly the planned pairs that violate
    (shrinking_Rdist) under a region-boxed distance computed here from scratch."""
    from ccmpc.geodesic import MultiStartDistance

    plant, mpc, _ = setup
    x_star = np.array([5.0, 5.0])
    mpc.reset()
    res = mpc.solve(np.array([4.6, 4.8]), x_star)
    assert res.success and not res.relaxed
    checked, bad, worst = mpc.plan_check(res, x_star)
    assert checked == 4  # 1 step of tau = 1, 3 of tau = 10
    region = [[0.5, 10.0], [0.5, 10.0]]
    d = {tau: MultiStartDistance(paper_metrics[(tau, BETA)], 2, 8, region) for tau in (1.0, 10.0)}
    rate = math.sqrt(1 - BETA)
    taus = [1.0, 10.0, 10.0, 10.0]
    mine, ratios = 0, []
    for j, tau in enumerate(taus):
        a = d[tau].distance(res.plan_x[j], x_star)
        b = d[tau].distance(res.plan_x[j + 1], x_star)
        mine += int(b > rate * a * (1 + 1e-3) + 1e-4 * res.distance0)
        ratios.append(b / (rate * a))
    assert bad == mine and worst == pytest.approx(max(ratios), rel=1e-6)
    # a plan moved off the target by hand violates the first pair
    res.plan_x = res.plan_x.copy()
    res.plan_x[1] = res.plan_x[0] + 0.5 * (res.plan_x[0] - x_star)
    assert mpc.plan_check(res, x_star)[1] >= 1


def test_plan_constraints_option(setup, paper_metrics):
    plant, _, _ = setup
    segs = [Segment(1.0, 1, BETA, paper_metrics[(1.0, BETA)])]
    with pytest.raises(ValueError, match="mpc.plan_constraints"):
        ContractionMPC(plant, segs, [[0, 10], [0, 10]], [[0, 10]], plan_constraints="loose")
    rel = ContractionMPC(plant, segs + [Segment(10.0, 2, BETA, paper_metrics[(10.0, BETA)])],
                         [[0, 10], [0, 10]], [[0, 10]], plan_constraints="relative")
    res = rel.solve(np.array([4.9, 4.95]), np.array([5.0, 5.0]))
    assert res.success and rel.plan_check(res, np.array([5.0, 5.0]))[1] == 0


def test_plan_check_only_for_constrained_mpcs(setup, paper_metrics):
    """The economic MPC without contraction constraints has no plan to check: its steps are
    not counted as checked (NaN), while a constrained MPC's clean step is."""
    from ccmpc.simulation import MPCPolicy

    plant, mpc, _ = setup
    segs = [Segment(1.0, 1, BETA, paper_metrics[(1.0, BETA)])]
    free = ContractionMPC(plant, segs, [[0, 10], [0, 10]], [[0, 10]], constrained=False)
    x, x_star = np.array([4.9, 4.95]), np.array([5.0, 5.0])
    act = MPCPolicy(free, name="unconstrained").act(x, x_star, plant.equilibrium_input(x_star))
    assert act.status == "solved" and math.isnan(act.plan_violations)
    mpc.reset()
    act = MPCPolicy(mpc).act(x, x_star, plant.equilibrium_input(x_star))
    assert act.status == "solved" and act.plan_violations == 0.0


def test_contraction_controller_contracts_on_every_unsaturated_step(paper_config, paper_metrics):
    """The contraction controller (ctl int taus) alone, on the paper's scenario: where its input
    is not saturated, the LMI bounds d(x_k+1, x*) by sqrt(1 - beta) d(x_k, x*) for the Euler
    model exactly, and the independent degree-16 audit finds it so on every such step; the
    saturated steps (the pump at 0 or 10 V after a target change) are counted, not audited."""
    run_id = "baseline-contraction_controller"
    spec = cr.run_spec(paper_config, run_id).as_dict()
    metrics = [paper_metrics[(s["tau"], s["beta"])] for s in spec["segments"]]
    result, summary = run_case(spec, cr.case_config(paper_config, run_id), metrics)
    aud = summary["audit"]
    u = result.trajectory["u"].to_numpy()[:-1]
    interior = (u > 1e-8) & (u < 10.0 - 1e-8)
    same = np.diff(result.trajectory["target_index"].to_numpy()) == 0
    assert aud["basis"] == "unsaturated steps"
    assert aud["eligible_steps"] == int((interior & same).sum()) > 40
    assert aud["saturated_steps"] == int((~interior & same).sum()) > 0
    assert aud["held_steps"] == aud["eligible_steps"] and summary["audit_fraction"] == 1.0
    assert aud["worst_ratio"] <= math.sqrt(1 - BETA)
