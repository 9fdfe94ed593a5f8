"""The priced cost with a forecast, model mismatch, disturbances and noise.

Each routine is checked against something independent: the price integral against a fine
Riemann sum, the MPC's weighting against its scale invariance and against a direct evaluation
of the objective, the priced closed-loop cost against its closed form, the disturbed plant
against the disturbed process stepped by hand, the noise against a second run of the seed.
"""

import copy
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from ccmpc import processes
from ccmpc.control.economics import CostSettings, PriceProfile, stage_weights
from ccmpc.control.mpc import ImplicitContractionMPC
from ccmpc.control.result import Segment
from ccmpc.report import specs, tables
from ccmpc.simulation.audit import summarise
from ccmpc.simulation.loop import (
    ContractionPolicy,
    Disturbance,
    MeasurementNoise,
    Scenario,
    simulate,
)
from ccmpc.study import config as cc
from ccmpc.study import runs as cr

BETA = 0.3
REGION = [[0.5, 10.0], [0.5, 10.0]]
PEAKS = PriceProfile((0.0, 10.0, 30.0, 50.0), (1.0, 5.0, 1.0, 2.5))


def test_price_integral_equals_a_fine_riemann_sum():
    rng = np.random.default_rng(0)
    for _ in range(20):
        a, b = np.sort(rng.uniform(0.0, 80.0, 2))
        s = np.linspace(a, b, 200001)
        mid = 0.5 * (s[1:] + s[:-1])
        riemann = float(np.sum([PEAKS(t) for t in mid[::100]]) * (b - a) / len(mid[::100]))
        assert PEAKS.integral(a, b) == pytest.approx(riemann, rel=2e-3, abs=1e-6)
    assert PEAKS.integral(5.0, 35.0) == pytest.approx(5 * 1 + 20 * 5 + 5 * 1)
    assert PEAKS.mean(9.5, 10.5) == pytest.approx(3.0)
    assert PEAKS(10.0) == 5.0 and PEAKS(9.999) == 1.0 and PEAKS(1e6) == 2.5


def test_stage_weights_of_a_multi_timescale_plan():
    plan_t = np.array([0.0, 1.0, 11.0, 21.0, 31.0])  # MPC(1,10): 1 x 1 s + 3 x 10 s
    w = PEAKS.stage_weights(5.0, plan_t, 1.0)
    # [5,6]: 1; [6,16]: 4 + 6 * 5; [16,26]: 50; [26,36]: 4 * 5 + 6 * 1
    np.testing.assert_allclose(w, [1.0, 34.0, 50.0, 26.0])
    np.testing.assert_array_equal(stage_weights(None, 5.0, plan_t, 1.0), np.ones(4))
    flat = PriceProfile((0.0,), (1.0,))
    np.testing.assert_allclose(flat.stage_weights(3.0, plan_t, 1.0), [1.0, 10.0, 10.0, 10.0])


@pytest.mark.parametrize("entries", [
    [{"t": 1.0, "p": 1.0}], [{"t": 0.0, "p": 1.0}, {"t": 0.0, "p": 2.0}],
    [{"t": 0.0, "p": 0.0}], [{"t": 0.0, "p": float("nan")}]])
def test_bad_price_profiles_are_rejected(entries):
    with pytest.raises(ValueError, match="price"):
        PriceProfile.from_config(entries)


@pytest.fixture(scope="module")
def short_mpc(paper_config, paper_metrics):
    """MPC(1) with N = 4 (the equal-effort baseline), with and without a price."""
    plant = processes.process_from(paper_config)
    m1 = paper_metrics[(1.0, BETA)]

    def make(price):
        return ImplicitContractionMPC(plant, [Segment(1.0, 4, BETA, m1)],
                                      paper_config["bounds"]["x"], paper_config["bounds"]["u"],
                                      path_bounds=REGION, price=price)
    return plant, make


def test_constant_price_leaves_a_uniform_horizon_unchanged(short_mpc):
    """A constant price scales every term of a uniform horizon alike: the same plan."""
    _, make = short_mpc
    x, x_star = np.array([4.6, 4.2]), np.array([5.0, 5.0])
    plain, priced = make(None), make(PriceProfile((0.0,), (3.0,)))
    a, b = plain.solve(x, x_star, t=7.0), priced.solve(x, x_star, t=7.0)
    assert a.success and b.success and not a.relaxed
    np.testing.assert_allclose(b.plan_u, a.plan_u, atol=1e-6)
    assert b.cost == pytest.approx(3.0 * a.cost, rel=1e-6)


def test_priced_objective_is_the_weighted_input_energy(short_mpc):
    """The NLP's optimal value is sum_j w_j ||u_j||^2 of its own plan (no slack)."""
    _, make = short_mpc
    mpc = make(PEAKS)
    x, x_star = np.array([4.6, 4.2]), np.array([5.0, 5.0])
    res = mpc.solve(x, x_star, t=8.0)
    assert res.success and float(np.max(res.slack, initial=0.0)) <= 1e-8
    w = mpc.stage_weights(8.0)
    np.testing.assert_allclose(w, [1.0, 1.0, 5.0, 5.0])
    assert res.cost == pytest.approx(float(np.sum(w * np.sum(res.plan_u**2, axis=1))),
                                     rel=1e-6)


def test_a_price_peak_ahead_moves_input_forward(short_mpc):
    """With the peak two steps ahead, the plan pumps more now and less in the peak than the
    unpriced plan, and its priced cost is lower (it is optimal for the priced cost)."""
    _, make = short_mpc
    x, x_star = np.array([4.6, 4.2]), np.array([5.0, 5.0])
    plain, priced = make(None), make(PEAKS)
    a, b = plain.solve(x, x_star, t=8.0), priced.solve(x, x_star, t=8.0)
    assert a.success and b.success
    assert b.plan_u[0, 0] + b.plan_u[1, 0] > a.plan_u[0, 0] + a.plan_u[1, 0] + 1e-3
    assert b.plan_u[2, 0] + b.plan_u[3, 0] < a.plan_u[2, 0] + a.plan_u[3, 0]
    w = priced.stage_weights(8.0)
    cost = lambda r: float(np.sum(w * np.sum(r.plan_u**2, axis=1)))  # noqa: E731
    assert cost(b) < cost(a)


def test_summary_energy_cost_is_the_priced_input_energy():
    t = np.arange(0.0, 41.0)
    u = np.where(t < 20, 2.0, 1.0)
    traj = pd.DataFrame({"t": t, "x1": 2.5, "x2": 2.5, "ref_x1": 2.5, "ref_x2": 2.5, "u": u,
                         "status": "solved", "solve_time_s": 1e-3, "fallback": False,
                         "relaxed": False, "plan_slack": 0.0, "plan_excess": 0.0,
                         "newton": True, "resolved": False, "target_index": 0})
    s = summarise(traj, 1.0, price=PEAKS)
    # applied steps 0..39: u = 2 on [0, 20), 1 on [20, 40); p = 1, 5 on [10, 30), 1
    expected = 10 * 4 * 1 + 10 * 4 * 5 + 10 * 1 * 5 + 10 * 1 * 1
    assert s["energy_cost"] == pytest.approx(expected)
    assert s["control_energy"] == pytest.approx(20 * 4 + 20 * 1)
    assert summarise(traj, 1.0)["energy_cost"] == s["control_energy"]


def _law_policy(paper_config, paper_metrics):
    from ccmpc.control.contraction import ContractionController

    plant = processes.process_from(paper_config)
    law = ContractionController(paper_metrics[(1.0, BETA)], plant.equilibrium_input,
                                np.asarray(paper_config["bounds"]["u"], float), n=2,
                                box=np.asarray(REGION, float))
    return plant, ContractionPolicy(law)


def test_disturbance_changes_the_plant_from_its_time(paper_config, paper_metrics):
    plant, policy = _law_policy(paper_config, paper_metrics)
    scen = Scenario(np.array([2.0, 2.0]), 8.0, np.array([0.0]), np.array([[2.5, 2.5]]))
    params = {**paper_config["plant"]["params"], "sigma2": 0.2136}
    other = cc.make_process("coupled_tanks", params, "euler")
    dist = Disturbance(4.0, other, {"sigma2": 0.2136})
    ub = paper_config["bounds"]["u"]
    traj = simulate(plant, policy, scen, 1.0, ub, disturbance=dist).trajectory
    X, U = traj[["x1", "x2"]].to_numpy(), traj["u"].to_numpy()
    for k in range(8):  # by hand: the nominal plant before t = 4, the disturbed one after
        step = plant if k < 4 else other
        np.testing.assert_allclose(X[k + 1], step.step(X[k], np.array([U[k]]), 1.0),
                                   rtol=1e-12)
    nominal = simulate(plant, policy, scen, 1.0, ub).trajectory
    np.testing.assert_array_equal(nominal[["x1", "x2"]].to_numpy()[:5], X[:5])
    assert not np.allclose(nominal["x2"].to_numpy()[6:], X[6:, 1])
    assert "sigma2 = 0.2136 from t = 4" == dist.describe()


def test_additive_rate_disturbance_against_a_fine_euler_integration(paper_config):
    """``step(x, u, tau, w)`` integrates ``x' = f_c + B_c u + w``: Euler in closed form, the
    exact (RK4) step against 20000 Euler steps of the same ODE."""
    w = np.array([0.0, -0.05])
    x, u = np.array([4.0, 3.0]), np.array([1.5])
    euler = cc.make_process("coupled_tanks", paper_config["plant"]["params"], "euler")
    np.testing.assert_allclose(euler.step(x, u, 1.0, w=w),
                               x + 1.0 * (euler.rhs(x, u) + w), rtol=1e-14)
    exact = cc.make_process("coupled_tanks", paper_config["plant"]["params"], "exact")
    ref = x.copy()
    for _ in range(20000):
        ref = ref + (1.0 / 20000) * (euler.rhs(ref, u) + w)
    np.testing.assert_allclose(exact.step(x, u, 1.0, w=w), ref, atol=1e-4)
    assert exact.step(x, u, 1.0, w=w)[1] < exact.step(x, u, 1.0)[1] - 0.04  # it drains


def test_a_leak_leaves_an_offset_the_law_cannot_remove(paper_config, paper_metrics):
    """A constant unmeasured outflow from the lower tank: the closed loop settles below the
    target (no integral action), with the inputs in U."""
    plant, policy = _law_policy(paper_config, paper_metrics)
    scen = Scenario(np.array([2.5, 2.5]), 60.0, np.array([0.0]), np.array([[2.5, 2.5]]))
    leak = Disturbance(0.0, plant, rate=np.array([0.0, -0.05]))
    traj = simulate(plant, policy, scen, 1.0, paper_config["bounds"]["u"],
                    disturbance=leak).trajectory
    assert traj["x2"].iloc[-1] < 2.5 - 1e-3
    U = traj["u"].to_numpy()[:-1]
    assert np.all((U >= 0.0) & (U <= 10.0))
    assert leak.describe() == "rate [0, -0.05] from t = 0"


def test_noise_same_seed_same_run(paper_config, paper_metrics):
    plant, policy = _law_policy(paper_config, paper_metrics)
    scen = Scenario(np.array([1.0, 1.0]), 10.0, np.array([0.0]), np.array([[2.5, 2.5]]))
    ub = paper_config["bounds"]["u"]
    xb = np.asarray(paper_config["bounds"]["x"], float)

    def run(seed):
        noise = MeasurementNoise(np.array([0.05, 0.05]), seed, xb)
        return simulate(plant, policy, scen, 1.0, ub, noise=noise).trajectory

    a, b, c = run(1), run(1), run(2)
    pd.testing.assert_frame_equal(a.drop(columns="solve_time_s"),
                                  b.drop(columns="solve_time_s"))
    assert not np.allclose(a["u"].to_numpy()[:-1], c["u"].to_numpy()[:-1])
    # the controller saw x + noise; the state columns are the real plant's
    err = a[["meas_x1", "meas_x2"]].to_numpy()[:-1] - a[["x1", "x2"]].to_numpy()[:-1]
    assert 0.01 < float(np.std(err)) < 0.1
    U = a["u"].to_numpy()[:-1]
    assert np.all((U >= 0.0) & (U <= 10.0))
    rng = np.random.default_rng(1)  # the first measurement, by hand
    np.testing.assert_allclose(a[["meas_x1", "meas_x2"]].to_numpy()[0],
                               np.clip([1.0, 1.0] + 0.05 * rng.standard_normal(2), 0, 10))


# ----------------------------------------------------------------------------- config, tables
def _cfg():
    import yaml

    config_yaml = Path(__file__).resolve().parents[1] / "config" / "config.yaml"
    return yaml.safe_load(config_yaml.read_text())


@pytest.mark.parametrize(("path", "value", "field"), [
    (["scenarios", "priced", "price", 0, "t"], 1.0, "scenarios.priced.price[0].t"),
    (["scenarios", "priced", "price", 2, "t"], 5.0, "scenarios.priced.price[2].t"),
    (["scenarios", "priced", "price", 6, "t"], 130.0, "scenarios.priced.price[6].t"),
    (["scenarios", "priced", "price", 1, "p"], 0.0, "scenarios.priced.price[1].p"),
    (["scenarios", "priced", "runs", 4], "sweeps", "scenarios.priced.runs[4]"),
    (["robustness", "runs", 0], "baseline-nope", "robustness.runs[0]"),
    (["robustness", "cases", "valve", "disturbance", "params"], {"sigma9": 1.0},
     "robustness.cases.valve.disturbance.params"),
    (["robustness", "cases", "valve", "disturbance", "params"], {"sigma2": -1.0},
     "robustness.cases.valve.disturbance.params.sigma2"),
    (["robustness", "cases", "valve", "disturbance", "t"], 500.0,
     "robustness.cases.valve.disturbance.t"),
    (["robustness", "cases", "leak", "disturbance", "rate"], [0.1],
     "robustness.cases.leak.disturbance.rate"),
    (["robustness", "cases", "leak", "disturbance"], {"t": 10.0},
     "robustness.cases.leak.disturbance"),
    (["robustness", "cases", "noise", "noise_std"], [0.1, 0.1, 0.1],
     "robustness.cases.noise.noise_std"),
    (["robustness", "cases", "noise", "noise_std"], -0.1, "robustness.cases.noise.noise_std"),
    (["robustness", "cases", "noise", "plant"], "rk45", "robustness.cases.noise.plant"),
    (["robustness", "cases", "noise", "wind"], 1, "robustness.cases.noise"),
    (["baselines"], ["short_horizon", "short_horizon"], "baselines"),
])
def test_bad_scenario_or_robustness_config_names_its_field(path, value, field):
    cfg = _cfg()
    node = cfg
    for key in path[:-1]:
        node = node[key]
    node[path[-1]] = value
    with pytest.raises(cc.ConfigError) as info:
        cc.validate(cfg)
    assert info.value.field == field, str(info.value)
    assert "\n" not in str(info.value)


def test_scenario_and_robustness_runs_and_their_case_slices():
    cfg = cc.validate(_cfg())
    ids = [r.id for r in cr.runs(cfg)]
    assert len(ids) == len(set(ids))
    short = cr.run_spec(cfg, "baseline-short_horizon").as_dict()
    assert short["segments"] == [{"tau": 1.0, "N": 4, "beta": 0.3}]  # 4 decisions of 1 s
    n_sweep = len(cr.sweep_points(cfg))
    priced_sweep = [i for i in ids if i.startswith("scenario-priced/sweep/")]
    assert len(priced_sweep) == n_sweep
    case = cr.case_config(cfg, priced_sweep[0])
    assert case["scenario"]["price"] == cfg["scenarios"]["priced"]["price"]
    base = cr.run_spec(cfg, priced_sweep[0]).base
    assert case["run"]["segments"] == cr.run_spec(cfg, base).as_dict()["segments"]
    rob = cr.case_config(cfg, "robust-valve/main")
    assert rob["plant"]["discretisation"] == "exact" and cfg["plant"]["discretisation"] == "euler"
    assert rob["perturbation"]["disturbance"] == {"t": 60.0, "params": {"sigma2": 0.2136}}
    assert cr.case_config(cfg, "robust-noise/main")["perturbation"]["noise_std"] == 0.05
    assert "perturbation" not in cr.case_config(cfg, "main")
    assert "price" not in cr.case_config(cfg, "main")["scenario"]  # the paper's stays as is


def _summary(rid, controller, segs, **kw):
    base = {"run_id": rid, "status": "completed", "controller": controller,
            "config": {"run": {"segments": segs}}, "iae": 80.0, "control_energy": 900.0,
            "energy_cost": 1000.0, "audit_fraction": 1.0, "relaxed_steps": 5,
            "fallback_steps": 0, "solve_time_s": {"mean": 0.01, "median": 0.005, "p95": 0.03,
                                                  "max": 0.1}}
    base.update(kw)
    return base


def test_equal_effort_robustness_and_scenario_sweep_tables():
    cfg = cc.validate(_cfg())
    ctx = specs.study_context(cfg)
    segs_main = cr.segments(cfg)
    short = [{"tau": 1.0, "N": 4, "beta": 0.3}]
    long = [{"tau": 1.0, "N": 31, "beta": 0.3}]
    summ = {
        "main": _summary("main", "mpc", segs_main),
        "baseline-short_horizon": _summary("baseline-short_horizon", "mpc", short,
                                           energy_cost=950.0),
        "scenario-priced/main": _summary("scenario-priced/main", "mpc", segs_main,
                                         energy_cost=1400.0),
        "scenario-priced/baseline-short_horizon": _summary(
            "scenario-priced/baseline-short_horizon", "mpc", short, energy_cost=1330.0),
        "scenario-priced/baseline-single_timescale": _summary(
            "scenario-priced/baseline-single_timescale", "mpc", long, energy_cost=1260.0),
        "robust-valve/main": _summary("robust-valve/main", "mpc", segs_main, iae=100.0,
                                        audit={"worst_ratio": 0.9, "eligible_steps": 100,
                                               "held_steps": 90, "required_ratio": 0.83666},
                                        audit_fraction=0.9, inputs_in_U=True),
    }
    ee = tables.equal_effort_table(ctx, summ)
    assert list(ee.columns[:9]) == ["controller", "scenario", "decisions", "lookahead_s",
                                    "energy_cost", "iae", "median_s", "p95_s",
                                    "audit_fraction"]
    priced = ee[ee["scenario"] == "priced"].set_index("controller")
    assert list(priced.index) == ["main", "short_horizon", "single_timescale",
                                  "contraction_controller"]
    assert priced.loc["main", "decisions"] == 4 and priced.loc["main", "lookahead_s"] == 31.0
    assert priced.loc["short_horizon", "lookahead_s"] == 4.0
    assert priced.loc["single_timescale", "decisions"] == 31
    assert priced.loc["short_horizon", "energy_cost_vs_main"] == pytest.approx(1330 / 1400)
    assert priced.loc["contraction_controller", "status"] == "missing"
    assert set(ee["scenario"]) == {"paper", "falling", "priced"}
    rob = tables.robustness_table(ctx, summ).set_index("run")
    row = rob.loc["robust-valve/main"]
    assert row["plant"] == "exact" and row["disturbance"] == "sigma2 = 0.2136 from t = 60"
    assert row["iae_vs_nominal"] == pytest.approx(100.0 / 80.0)
    assert row["worst_ratio"] == 0.9 and bool(row["inputs_in_U"])
    assert rob.loc["robust-noise/main", "noise_std"] == "0.05"
    assert rob.loc["robust-noise/main", "status"] == "missing"
    sw = tables.scenario_sweep_table(ctx, summ)
    assert set(sw["scenario"]) == {"paper", "priced"}
    assert len(sw) == 2 * len(ctx["sweep_points"])


def test_scenario_sweep_relative_columns():
    cfg = cc.validate(_cfg())
    ctx = specs.study_context(cfg)
    summ = {}
    for k, p in enumerate(ctx["sweep_points"]):
        for scen in ("paper", "priced"):
            rid = f"sweep/{p['id']}" if scen == "paper" else f"scenario-priced/sweep/{p['id']}"
            summ[rid] = _summary(rid, "mpc", p["segments"], energy_cost=100.0 + k,
                                 iae=50.0 + (k % 3))
    sw = tables.scenario_sweep_table(ctx, summ)
    for _, grp in sw.groupby(["scenario", "beta"]):
        assert grp["energy_cost_vs_best"].min() == 0.0
        best = grp["energy_cost"].min()
        np.testing.assert_allclose(grp["energy_cost_vs_best"], grp["energy_cost"] / best - 1)
        assert math.isclose(grp["iae_vs_best"].min(), 0.0)
    assert copy.deepcopy(ctx) == ctx


# ---- the CSTR's scaled economic cost (mpc.u_ref, mpc.u_scale) --------------------------------
def _cstr_config() -> dict:
    return cc.load(Path(__file__).resolve().parent.parent / "config" / "cstr.yaml")


def test_the_cstrs_scaled_cost_is_the_hand_formula():
    """config/cstr.yaml's ``l = ((T_c - 300 K) / 10 K)^2`` by its :class:`CostSettings`, on
    numbers and on CasADi symbols, and ``make_cost`` per component for two inputs, against the
    formula."""
    import casadi as ca

    from ccmpc.control.economics import make_cost

    cfg = _cstr_config()
    assert cfg["mpc"]["u_ref"] == [300.0] and cfg["mpc"]["u_scale"] == [10.0]
    settings = CostSettings.from_config(cfg["mpc"])
    assert settings == CostSettings("input_energy", (300.0,), (10.0,))
    cost = settings.stage_cost()
    x = np.array([0.5, 350.0])
    u = ca.SX.sym("u")
    grad = ca.Function("g", [u], [ca.gradient(cost(x, u, 0.025), u)])
    # u - 300 an integer, / 10 and its square representable: every operation exact in IEEE
    for T_c, hand in ((300.0, 0.0), (310.0, 1.0), (285.0, 2.25), (320.0, 4.0), (280.0, 4.0)):
        assert float(cost(x, np.array([T_c]), 0.025)) == hand
        assert float(grad(T_c)) == pytest.approx(2 * (T_c - 300.0) / 100.0, rel=1e-15, abs=0)
    two = make_cost("input_energy", [1.0, -2.0], [2.0, 0.5])
    assert float(two(None, np.array([3.0, -1.5]), 1.0)) == 2.0  # (2 / 2)^2 + (0.5 / 0.5)^2
    assert float(make_cost("input_energy", None, [4.0])(None, np.array([2.0]), 1.0)) == 0.25
    assert float(make_cost("input_energy", [1.0])(None, np.array([3.0]), 1.0)) == 4.0
    with pytest.raises(ValueError, match="mpc.cost: unknown cost 'heat'"):
        make_cost("heat", [300.0], [10.0])
    with pytest.raises(ValueError, match="mpc.cost: unknown cost 'heat'"):
        CostSettings("heat")


def test_summary_economic_cost_is_the_scaled_cost_of_the_applied_inputs():
    """``summarise``'s ``economic_cost`` with the CSTR's cost is ``sum l(u_k) dt`` (the final
    row, where no input is applied, not counted), ``control_energy`` stays ``sum u^2 dt``;
    with a price each term is weighted by its step's mean price."""
    cost, dt = CostSettings.from_config(_cstr_config()["mpc"]).stage_cost(), 0.5
    u = [300.0, 310.0, 285.0, 320.0, np.nan]
    traj = pd.DataFrame({"t": dt * np.arange(5), "x1": 0.5, "x2": 350.0, "ref_x1": 0.5,
                         "ref_x2": 350.0, "u": u, "status": "solved", "solve_time_s": 1e-3,
                         "fallback": False, "relaxed": False, "plan_slack": 0.0,
                         "plan_excess": 0.0, "newton": False, "target_index": 0})
    s = summarise(traj, dt, cost=cost)
    # four exact terms (see above) times dt = 0.5: exact
    assert s["economic_cost"] == (0.0 + 1.0 + 2.25 + 4.0) * dt
    assert s["control_energy"] == pytest.approx((300**2 + 310**2 + 285**2 + 320**2) * dt,
                                                rel=1e-15)
    price = PriceProfile((0.0, 1.0), (1.0, 3.0))  # steps at t = 1, 1.5 pay 3
    priced = summarise(traj, dt, cost=cost, price=price)
    assert priced["economic_cost"] == (0.0 + 1.0 + 3 * 2.25 + 3 * 4.0) * dt


def test_the_economic_mpc_minimises_the_scaled_cost_of_its_plan():
    """The CSTR's economic MPC (no contraction constraint) with ``l = ((T_c - 300) / 10)^2``:
    at the steady state with ``U = [280, 320]`` its plan holds ``T_c = u_ref`` (cost 0; the
    unscaled ``T_c^2`` would sit at 280 K), and with ``U = [305, 320]`` the plan sits on the
    bound 305 K, four steps of cost 0.25 each: the objective is the hand formula's."""
    from ccmpc.control.economic import EconomicMPC

    cfg = cc.load(Path(__file__).resolve().parent.parent / "config" / "cstr_quick.yaml")
    model = processes.process_from(cfg, "mpc")
    segs = [Segment(s["tau"], s["N"], s["beta"], None) for s in cfg["mpc"]["segments"]]
    x_star = model.complete_target([0.5, None])
    x_b = np.asarray(cfg["bounds"]["x"], float)
    cost = CostSettings.from_config(cfg["mpc"]).stage_cost()
    for U, u_opt in (([[280.0, 320.0]], 300.0), ([[305.0, 320.0]], 305.0)):
        mpc = EconomicMPC(model, segs, x_b, np.asarray(U, float), cost=cost)
        res = mpc.solve(x_star, x_star)
        assert res.success
        # IPOPT's tolerance (1e-8) on a cost with curvature 2 / u_scale^2 = 0.02 per K^2,
        # and its bound relaxation (1e-8 of the bound): the inputs to 1e-5 K
        np.testing.assert_allclose(res.plan_u, u_opt, atol=1e-5)
        hand = float(np.sum(((res.plan_u - 300.0) / 10.0) ** 2))
        assert res.cost == pytest.approx(hand, rel=1e-9, abs=1e-12)  # the same plan's value
        # the inputs' 1e-5 K through the cost's slope 2 |u - 300| / 100 per K and step
        slope = len(res.plan_u) * 2 * abs(u_opt - 300.0) / 100.0
        assert hand == pytest.approx(len(res.plan_u) * ((u_opt - 300.0) / 10.0) ** 2,
                                     abs=slope * 1e-5 + 1e-9)
