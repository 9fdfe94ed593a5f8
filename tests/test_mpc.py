"""The closed loop of the MPCs (the contraction-constrained one and the unconstrained economic
baseline) and their plan checks, verified independently of the NLPs."""

import math

import numpy as np
import pytest

from ccmpc import processes
from ccmpc.control.economic import EconomicMPC
from ccmpc.control.mpc import ImplicitContractionMPC
from ccmpc.control.result import Segment
from ccmpc.control.settings import EconomicMPCSettings, MPCSettings
from ccmpc.geodesic import GeodesicSolver
from ccmpc.simulation.case import run_case
from ccmpc.study import runs as cr

BETA = 0.3
REGION = [[0.5, 10.0], [0.5, 10.0]]


@pytest.fixture(scope="module")
def setup(paper_config, paper_metrics):
    plant = processes.process_from(paper_config)
    m1, m10 = paper_metrics[(1.0, BETA)], paper_metrics[(10.0, BETA)]
    mpc = ImplicitContractionMPC(plant, [Segment(1.0, 1, BETA, m1), Segment(10.0, 3, BETA, m10)],
                                 paper_config["bounds"]["x"], paper_config["bounds"]["u"],
                                 path_bounds=REGION)
    audit = GeodesicSolver(m1.M_casadi, 2, degree=16)  # independent of the NLP's paths
    return plant, mpc, audit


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
    """Both ways of imposing the planned constraints give a plan that holds by the
    independent check."""
    plant, _, _ = setup
    segs = [Segment(1.0, 1, BETA, paper_metrics[(1.0, BETA)]),
            Segment(10.0, 2, BETA, paper_metrics[(10.0, BETA)])]
    x, x_star = np.array([4.9, 4.95]), np.array([5.0, 5.0])
    for how in ("absolute", "relative"):
        mpc = ImplicitContractionMPC(plant, segs, [[0, 10], [0, 10]], [[0, 10]],
                                     path_bounds=REGION,
                                     settings=MPCSettings(plan_constraints=how))
        res = mpc.solve(x, x_star)
        assert res.success and mpc.plan_check(res, x_star)[1] == 0, how


def test_plan_check_only_for_constrained_mpcs(setup, paper_metrics):
    """The economic MPC without contraction constraints has no plan to check: its steps are
    not counted as checked (NaN), while a constrained MPC's clean step is."""
    from ccmpc.simulation.loop import MPCPolicy

    plant, mpc, _ = setup
    segs = [Segment(1.0, 1, BETA, paper_metrics[(1.0, BETA)])]
    free = EconomicMPC(plant, segs, [[0, 10], [0, 10]], [[0, 10]])
    x, x_star = np.array([4.9, 4.95]), np.array([5.0, 5.0])
    act = MPCPolicy(free, name="unconstrained").act(x, x_star, plant.equilibrium_input(x_star))
    assert act.status == "solved" and math.isnan(act.plan_violations)
    mpc.reset()
    act = MPCPolicy(mpc).act(x, x_star, plant.equilibrium_input(x_star))
    assert act.status == "solved" and act.plan_violations == 0.0


def test_economic_mpc_newton_steps_agree_with_ipopt(setup, paper_metrics):
    """The economic MPC's warm steps by the verified Newton step give IPOPT's input on the same
    NLP (to IPOPT's bound relaxation: ``l = ||u||^2`` keeps the pump at its lower bound), and
    its cost is the input energy of its plan."""
    plant, _, _ = setup
    segs = [Segment(1.0, 1, BETA, None), Segment(10.0, 3, BETA, None)]
    mpc = EconomicMPC(plant, segs, [[0, 10], [0, 10]], [[0, 10]])
    ipopt = EconomicMPC(plant, segs, [[0, 10], [0, 10]], [[0, 10]],
                        settings=EconomicMPCSettings(newton=False))
    x, x_star = np.array([4.2, 4.6]), np.array([5.0, 5.0])
    newton = 0
    for _ in range(6):
        res, ref = mpc.solve(x, x_star), ipopt.solve(x, x_star)
        assert res.success and ref.success and not ref.newton
        assert res.u[0] == pytest.approx(ref.u[0], rel=1e-4, abs=1e-4)
        assert res.cost == pytest.approx(float(np.sum(res.plan_u ** 2)), rel=1e-9, abs=1e-12)
        newton += res.newton
        x = plant.step(x, res.u, 1.0)
    assert newton >= 3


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
