"""Config validation: the shipped configs pass; every bad case fails naming its field."""

import copy
from pathlib import Path

import pytest
import yaml
from study_copy import run_snakemake

from ccmpc import processes
from ccmpc.study import config as cc
from ccmpc.study import runs as cr

ROOT = Path(__file__).resolve().parent.parent
BASE = yaml.safe_load((ROOT / "config" / "config.yaml").read_text())


def _set(path, value):
    def mutate(cfg):
        node = cfg
        for key in path[:-1]:
            node = node[key]
        if value is _DELETE:
            del node[path[-1]]
        else:
            node[path[-1]] = value
    return mutate


_DELETE = object()

BAD_CASES = [
    (_set(["plant", "model"], "no_such_model"), "plant.model"),
    (_set(["plant", "params", "kp"], -13.2), "plant.params.kp"),
    (_set(["plant", "params", "g"], 0), "plant.params.g"),
    (_set(["plant", "params", "alpha1"], "big"), "plant.params.alpha1"),
    (_set(["plant", "params", "extra"], 1.0), "plant.params"),
    (_set(["plant", "discretisation"], "rk45"), "plant.discretisation"),
    (_set(["plant", "dt"], 0.0), "plant.dt"),
    (_set(["mpc", "beta"], 0.0), "mpc.beta"),
    (_set(["mpc", "beta"], 1.5), "mpc.beta"),
    (_set(["mpc", "segments"], []), "mpc.segments"),
    (_set(["mpc", "segments"], [{"tau": -1.0, "N": 1}]), "mpc.segments[0].tau"),
    (_set(["mpc", "segments"], [{"tau": 1.0, "N": 0}, {"tau": 10.0, "N": 3}]),
     "mpc.segments[0].N"),
    (_set(["mpc", "segments"], [{"tau": 1.0, "N": 1.5}, {"tau": 10.0, "N": 3}]),
     "mpc.segments[0].N"),
    (_set(["mpc", "segments"], [{"tau": 1.0, "N": 1}, {"tau": 2.5, "N": 3}]),
     "mpc.segments[1].tau"),
    (_set(["mpc", "segments"], [{"tau": 2.0, "N": 1}, {"tau": 10.0, "N": 3}]),
     "mpc.segments[0].tau"),
    (_set(["sweep", "tau1"], [2.0]), "sweep.tau1[0]"),
    (_set(["mpc", "cost"], "profit"), "mpc.cost"),
    (_set(["mpc", "horizon"], 10), "mpc"),
    (_set(["unknown_section"], {}), "<root>"),
    (_set(["sweep", "beta"], []), "sweep.beta"),
    (_set(["sweep", "N2"], [0]), "sweep.N2[0]"),
    (_set(["sweep", "tau2"], [2.5]), "sweep.tau2[0]"),
    (_set(["sweep", "tau2"], _DELETE), "sweep"),
    (_set(["bounds", "x"], [[0.0, 10.0], [10.0, 0.0]]), "bounds.x[1]"),
    (_set(["bounds", "x"], [[0.0, 10.0]]), "bounds.x"),
    (_set(["bounds", "u"], [[5.0, 10.0], [0.0, 1.0]]), "bounds.u"),
    (_set(["region", "x"], [[0.5, 12.0], [0.5, 10.0]]), "region.x[0]"),
    (_set(["scenario", "x0"], [11.0, 1.0]), "scenario.x0[0]"),
    (_set(["scenario", "x0"], [1.0]), "scenario.x0"),
    (_set(["scenario", "t_end"], -5.0), "scenario.t_end"),
    (_set(["scenario", "targets"], [{"t": 5.0, "x": [2.5, 2.5]}]), "scenario.targets[0].t"),
    (_set(["scenario", "targets"], [{"t": 0.0, "x": [2.5, 2.5]}, {"t": 0.0, "x": [5.0, 5.0]}]),
     "scenario.targets[1].t"),
    (_set(["scenario", "targets"], [{"t": 0.0, "x": [2.5, 2.5]}, {"t": 500.0, "x": [5, 5]}]),
     "scenario.targets[1].t"),
    (_set(["scenario", "targets"], [{"t": 0.0, "x": [5.0, 4.0]}]), "scenario.targets[0].x"),
    (_set(["scenario", "targets"], [{"t": 0.0, "x": [0.2, 0.2]}]), "scenario.targets[0].x[0]"),
    (_set(["synthesis", "objective"], "speed"), "synthesis.objective"),
    (_set(["synthesis", "W_degree"], -1), "synthesis.W_degree"),
    (_set(["scaling", "k_hat"], [0]), "scaling.k_hat[0]"),
    (_set(["scaling", "k_hat"], [6, 6]), "scaling.k_hat"),
    (_set(["scaling", "N_last"], [1.5]), "scaling.N_last[0]"),
    (_set(["scaling", "N_last"], [0]), "scaling.N_last[0]"),
    (_set(["scaling", "horizons"], [3]), "scaling"),
    (_set(["scaling", "timescales"], [[]]), "scaling.timescales[0]"),
    (_set(["scaling", "timescales"], [[{"tau": 1.0}]]), "scaling.timescales[0][0]"),
    (_set(["scaling", "timescales"], [[{"tau": 1.0, "N": 31, "rate": 1}]]),
     "scaling.timescales[0][0]"),
    (_set(["scaling", "timescales"], [[{"tau": 1.0, "N": 31, "beta": 2.0}]]),
     "scaling.timescales[0][0].beta"),
    (_set(["scaling", "timescales"], [[{"tau": 1.0, "N": 1}, {"tau": 2.5, "N": 12}]]),
     "scaling.timescales[0][1].tau"),
    (_set(["scaling", "timescales"], [[{"tau": 2.0, "N": 1}, {"tau": 10.0, "N": 3}]]),
     "scaling.timescales[0][0].tau"),
    (_set(["scaling", "timescales"], [[{"tau": 1.0, "N": 1}, {"tau": 10.0, "N": 3}],
                                      [{"tau": 1.0, "N": 1}, {"tau": 1.0, "N": 30}]]),
     "scaling.timescales[1][1].tau"),
    (_set(["scaling", "timescales"], [[{"tau": 1.0, "N": 31}],
                                      [{"tau": 1.0, "N": 1}, {"tau": 10.0, "N": 4}]]),
     "scaling.timescales[1]"),
    (_set(["scaling", "timescales"], [[{"tau": 1.0, "N": 31}],
                                      [{"tau": 1.0, "N": 31, "beta": 0.5}]]),
     "scaling.timescales[1]"),
    (_set(["mpc", "formulation"], "explicit"), "mpc.formulation"),
    (_set(["mpc", "formulation"], 1), "mpc.formulation"),
]

# The named scenarios (config `scenarios`, here the shipped `falling`): every check of the
# paper's `scenario`, named `scenarios.<id>...`, and the runs that use it.
FALLING = ["scenarios", "falling"]
SCENARIO_BAD_CASES = [
    (_set(FALLING + ["x0"], [11.0, 7.5]), "scenarios.falling.x0[0]"),
    (_set(FALLING + ["x0"], [7.5]), "scenarios.falling.x0"),
    (_set(FALLING + ["x0"], _DELETE), "scenarios.falling"),
    (_set(FALLING + ["t_end"], -5.0), "scenarios.falling.t_end"),
    (_set(FALLING + ["t_end"], "long"), "scenarios.falling.t_end"),
    (_set(FALLING + ["horizon"], 10), "scenarios.falling"),
    (_set(FALLING + ["targets"], []), "scenarios.falling.targets"),
    (_set(FALLING + ["targets"], [{"t": 5.0, "x": [5.0, 5.0]}]),
     "scenarios.falling.targets[0].t"),
    (_set(FALLING + ["targets"], [{"t": 0.0, "x": [7.5, 7.5]}, {"t": 0.0, "x": [5.0, 5.0]}]),
     "scenarios.falling.targets[1].t"),
    (_set(FALLING + ["targets"], [{"t": 0.0, "x": [7.5, 7.5]}, {"t": 60.0, "x": [5.0, 5.0]},
                                  {"t": 40.0, "x": [2.5, 2.5]}]),
     "scenarios.falling.targets[2].t"),
    (_set(FALLING + ["targets"], [{"t": 0.0, "x": [7.5, 7.5]}, {"t": 500.0, "x": [5, 5]}]),
     "scenarios.falling.targets[1].t"),
    (_set(FALLING + ["targets"], [{"t": 0.0, "x": [5.0, 4.0]}]), "scenarios.falling.targets[0].x"),
    (_set(FALLING + ["targets"], [{"t": 0.0, "x": [5.0]}]), "scenarios.falling.targets[0].x"),
    (_set(FALLING + ["targets"], [{"t": 0.0, "x": [7.5, 7.5]}, {"t": 40.0, "x": [0.2, 0.2]}]),
     "scenarios.falling.targets[1].x[0]"),
    (_set(FALLING + ["targets"], [{"t": 0.0, "x": [7.5, "high"]}]),
     "scenarios.falling.targets[0].x[1]"),
    (_set(FALLING + ["targets"], [{"t": 0.0}]), "scenarios.falling.targets[0]"),
    (_set(FALLING + ["runs"], ["main", "baseline-no_such_baseline"]),
     "scenarios.falling.runs[1]"),
    (_set(FALLING + ["runs"], ["sweep/beta0.3_N1-1_tau1-1_N2-3_tau2-10"]),
     "scenarios.falling.runs[0]"),
    (_set(FALLING + ["runs"], ["main", "main"]), "scenarios.falling.runs"),
    (_set(FALLING + ["runs"], []), "scenarios.falling.runs"),
    (_set(["baselines"], ["unconstrained"]), "scenarios.falling.runs[1]"),  # not configured
    (_set(["scenarios", "Falling"], {"x0": [7.5, 7.5], "t_end": 10.0,
                                     "targets": [{"t": 0.0, "x": [7.5, 7.5]}]}), "scenarios"),
    (_set(["scenarios", "two words"], {"x0": [7.5, 7.5], "t_end": 10.0,
                                       "targets": [{"t": 0.0, "x": [7.5, 7.5]}]}), "scenarios"),
    (_set(["scenarios"], [{"x0": [7.5, 7.5]}]), "scenarios"),
]


SHIPPED = sorted(p.name for p in (ROOT / "config").glob("*.yaml"))
"""Every whole-study config shipped in config/ (the user modules' processes among them)."""


def test_every_process_has_its_configs():
    """Each shipped process has a whole study and a quick variant in config/."""
    for study in ("cstr", "quadtank", "oscillator", "heated_body"):
        assert {f"{study}.yaml", f"{study}_quick.yaml"} <= set(SHIPPED), study


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_configs_are_valid(name):
    cfg = cc.load(ROOT / "config" / name)
    assert cfg["mpc"]["penalty"] > 0 and cfg["synthesis"]["margin"] > 0


@pytest.mark.parametrize(("mutate", "field"), BAD_CASES + SCENARIO_BAD_CASES)
def test_invalid_config_is_rejected_naming_its_field(mutate, field):
    cfg = copy.deepcopy(BASE)
    mutate(cfg)
    with pytest.raises(cc.ConfigError) as info:
        cc.validate(cfg)
    assert info.value.field == field, str(info.value)
    assert "\n" not in str(info.value)


def test_named_scenario_target_needing_input_outside_U_is_rejected():
    cfg = copy.deepcopy(BASE)
    cfg["bounds"]["u"] = [[0.0, 1.5]]  # 7.5 cm needs u* = 1.635 V; 5.0 cm 1.335 V
    cfg["scenario"]["targets"] = cfg["scenario"]["targets"][:2]
    with pytest.raises(cc.ConfigError,
                       match=r"^config error: scenarios\.falling\.targets\[0\]\.x: needs u\*"):
        cc.validate(cfg)


def test_named_scenarios_are_validated_like_the_scenario():
    cfg = copy.deepcopy(BASE)
    cfg["scenarios"]["hold"] = {"x0": [5.0, 5.0], "t_end": 20.0,
                                "targets": [{"t": 0.0, "x": [5.0, None]},
                                            {"t": 10.0, "x": [None, 2.5]}]}
    out = cc.validate(cfg)
    assert cfg == dict(BASE, scenarios={**BASE["scenarios"], "hold": cfg["scenarios"]["hold"]})
    hold = out["scenarios"]["hold"]
    assert hold["runs"] == ["main"]  # the default
    assert [t["x"] for t in hold["targets"]] == [[5.0, 5.0], [2.5, 2.5]]  # completed
    falling = out["scenarios"]["falling"]
    assert falling["runs"] == ["main", "baseline-single_timescale"]
    assert [t["t"] for t in falling["targets"]] == [0.0, 40.0, 80.0]
    assert [t["x"] for t in falling["targets"]] == [[7.5, 7.5], [5.0, 5.0], [2.5, 2.5]]
    assert out["scenario"] == cc.validate(copy.deepcopy(BASE))["scenario"]  # the paper's
    # every falling target is an equilibrium held by a u* in U, as in the rising scenario
    p = processes.process_from(out)
    for tgt in falling["targets"]:
        assert p.equilibrium_residual(tgt["x"]) < 1e-9
        assert 0.0 <= p.equilibrium_input(tgt["x"])[0] <= 10.0
    # no section: no named scenario, nothing else changes
    bare = copy.deepcopy(BASE)
    del bare["scenarios"]
    out = cc.validate(bare)
    assert out["scenarios"] == {} and cr.scenario_runs(out) == []
    assert not any(r.kind == "scenario" for r in cr.runs(out))


def test_named_scenario_runs_are_listed_and_select_their_scenario():
    cfg = cc.validate(copy.deepcopy(BASE))
    ids = [r.id for r in cr.runs(cfg)]
    scen = [i for i in ids if i.startswith("scenario-falling/")]
    assert scen == ["scenario-falling/main", "scenario-falling/baseline-single_timescale"]
    assert len(ids) == len(set(ids))
    assert cr.compose_run_id("scenario", scenario="falling", base="main") == \
        "scenario-falling/main"
    by_id = {r.id: r for r in cr.runs(cfg)}
    for base in ("main", "baseline-single_timescale"):
        spec = cr.run_spec(cfg, f"scenario-falling/{base}")
        assert spec.scenario == "falling" and spec.base == base
        assert (spec.controller, spec.segments) == (by_id[base].controller,
                                                    by_id[base].segments)
        assert spec.metric_files == cr.run_spec(cfg, base).metric_files
        case = cr.case_config(cfg, f"scenario-falling/{base}")
        assert case["scenario"] == {"x0": [7.5, 7.5], "t_end": 120.0,
                                    "targets": cfg["scenarios"]["falling"]["targets"]}
        assert case["run"]["scenario"] == "falling"  # the artifacts name the scenario too
        assert "scenarios" not in case
        base_case = cr.case_config(cfg, base)
        assert base_case["scenario"] == cfg["scenario"] and "scenario" not in base_case["run"]
        assert {k: v for k, v in case.items() if k not in ("scenario", "run")} == \
            {k: v for k, v in base_case.items() if k not in ("scenario", "run")}
    # the case is a copy: editing it leaves the config alone
    case["scenario"]["targets"][0]["x"][0] = 0.0
    assert cfg["scenarios"]["falling"]["targets"][0]["x"][0] == 7.5
    # a named scenario's run is never reused as a scaling point (another closed loop)
    assert all(not p["run_id"].startswith("scenario-") for p in cr.scaling_points(cfg))
    with pytest.raises(cc.ConfigError, match="no run 'scenario-rising/main'"):
        cr.run_spec(cfg, "scenario-rising/main")


def test_mpc_formulation_defaults_to_implicit():
    out = cc.validate(copy.deepcopy(BASE))
    assert out["mpc"]["formulation"] == "implicit"
    assert out["mpc"]["plan_constraints"] == "relative"
    assert out["mpc"]["geodesic_degree"] == 6
    cfg = copy.deepcopy(BASE)
    cfg["mpc"]["formulation"] = "paths"  # the former core left the library (bench/paths_mpc.py)
    with pytest.raises(cc.ConfigError, match="mpc.formulation"):
        cc.validate(cfg)


def test_target_needing_input_outside_U_is_rejected():
    cfg = copy.deepcopy(BASE)
    cfg["bounds"]["u"] = [[0.0, 1.5]]  # 7.5 cm needs u* = 1.635 V
    with pytest.raises(cc.ConfigError, match=r"scenario.targets\[2\].x: needs u\*"):
        cc.validate(cfg)


def test_defaults_are_filled_and_input_not_mutated():
    cfg = copy.deepcopy(BASE)
    out = cc.validate(cfg)
    assert cfg == BASE
    assert out["verification"]["u_grid"] >= 2
    assert out["baselines"] == ["single_timescale", "short_horizon", "unconstrained",
                                "contraction_controller"]


def test_study_helpers():
    cfg = cc.validate(copy.deepcopy(BASE))
    assert cr.predicted_steps(cr.segments(cfg), cfg["plant"]["dt"]) == 31  # paper: k_hat = 31
    points = cr.sweep_points(cfg)
    assert len(points) == 27 and len({p["id"] for p in points}) == 27
    pairs = cr.metric_pairs(cfg)
    assert (1.0, 0.3) in pairs and (10.0, 0.3) in pairs and (20.0, 0.5) in pairs
    # the sweep's 12 and the margin cases' metric_beta 0.35 (0.5 is the sweep's)
    assert (1.0, 0.35) in pairs and len(pairs) == len(set(pairs)) == 13
    assert cr.fmt(10.0) == "10" and cr.fmt(0.3) == "0.3"


def test_scaling_series_of_the_tank_study_reuse_existing_runs():
    cfg = cc.validate(copy.deepcopy(BASE))
    points = cr.scaling_points(cfg)
    by = {}
    for p in points:
        by.setdefault(p["series"], []).append(p)
    assert [p["k_hat"] for p in by["single-timescale"]] == [6, 11, 21, 31, 51, 101]
    assert [p["k_hat"] for p in by["multi-timescale"]] == [11, 21, 31, 51, 101]  # 1 + 10 N2
    assert [p["decisions"] for p in by["multi-timescale"]] == [2, 3, 4, 6, 11]
    assert [(p["p"], p["k_hat"]) for p in by["timescales"]] == [(1, 31), (2, 31), (3, 31)]
    rid = {(p["series"], p["k_hat"], p["p"]): p["run_id"] for p in points}
    # the same closed loop is one run: the main run, the baseline and the sweep runs are reused
    assert rid[("single-timescale", 31, 1)] == rid[("timescales", 31, 1)] \
        == "baseline-single_timescale"
    assert rid[("multi-timescale", 31, 2)] == rid[("timescales", 31, 2)] == "main"
    assert rid[("multi-timescale", 11, 2)] == "sweep/beta0.3_N1-1_tau1-1_N2-1_tau2-10"
    assert rid[("multi-timescale", 51, 2)] == "sweep/beta0.3_N1-1_tau1-1_N2-5_tau2-10"
    assert rid[("timescales", 31, 3)] == "scaling/p3-k31-1x1_2x5_2x10"
    ids = [r.id for r in cr.runs(cfg)]
    assert len(ids) == len(set(ids))
    assert [i for i in ids if i.startswith("scaling/")] == [
        "scaling/single-k6", "scaling/single-k11", "scaling/single-k21", "scaling/single-k51",
        "scaling/single-k101", "scaling/multi-k21", "scaling/multi-k101",
        "scaling/p3-k31-1x1_2x5_2x10"]
    assert "scaling/single-k31" not in ids and "scaling/multi-k31" not in ids
    spec = cr.run_spec(cfg, "scaling/p3-k31-1x1_2x5_2x10")
    assert [(s["tau"], s["N"], s["beta"]) for s in spec.segments] == [
        (1.0, 1, 0.3), (5.0, 2, 0.3), (10.0, 2, 0.3)]
    assert spec.metric_files[1] == "results/metrics/tau5_beta0.3.json"


def test_scaling_metrics_are_synthesised_and_defaults_filled():
    cfg = copy.deepcopy(BASE)
    cfg["sweep"] = {"beta": [0.3], "N2": [3], "tau2": [10.0]}
    cfg["scaling"] = {"timescales": [[{"tau": 1.0, "N": 1}, {"tau": 4.0, "N": 5},
                                      {"tau": 10.0, "N": 1, "beta": 0.5}]]}
    out = cc.validate(cfg)
    assert out["scaling"]["k_hat"] == [6, 11, 21, 31, 51, 101]  # schema defaults
    assert out["scaling"]["N_last"] == [1, 2, 3, 5, 10]
    pairs = cr.metric_pairs(out)
    assert (4.0, 0.3) in pairs and (10.0, 0.5) in pairs  # only the scaling runs need these
    # (1, 0.35) and (1, 0.5): the robustness cases' faster margin metrics (metric_beta)
    assert pairs == [(1.0, 0.3), (1.0, 0.35), (1.0, 0.5), (4.0, 0.3), (10.0, 0.3), (10.0, 0.5)]
    # without the single_timescale baseline, MPC(1) at the main k_hat is a scaling run of its own
    cfg = copy.deepcopy(BASE)
    cfg["baselines"] = ["unconstrained"]
    cfg["scenarios"]["falling"]["runs"] = ["main"]  # its baseline is not configured here
    cfg["scenarios"]["priced"]["runs"] = ["main"]
    cfg["robustness"]["runs"] = ["main"]
    cfg["scaling"] = {"k_hat": [31], "N_last": [], "timescales": [[{"tau": 1.0, "N": 31}]]}
    out = cc.validate(cfg)
    points = cr.scaling_points(out)
    assert [p["run_id"] for p in points] == ["scaling/single-k31"] * 2
    assert [r.id for r in cr.runs(out)].count("scaling/single-k31") == 1


def test_cstr_scaling_series_use_segment_betas():
    cfg = cc.load(ROOT / "config" / "cstr.yaml")
    points = cr.scaling_points(cfg)
    multi = [p for p in points if p["series"] == "multi-timescale"]
    assert [p["k_hat"] for p in multi] == [14, 24, 44, 64]  # 4 + 10 N2
    assert all([s["beta"] for s in p["segments"]] == [0.05, 0.3] for p in multi)
    assert {p["k_hat"] for p in points if p["series"] == "timescales"} == {44}
    assert (0.1, 0.1) in cr.metric_pairs(cfg)  # the middle timescale of p = 3
    assert [p["run_id"] for p in points if p["series"] == "timescales"][:2] == [
        "baseline-single_timescale", "main"]


def test_N_last_needs_a_multi_timescale_main_mpc():
    # unreachable through validate() today (the sweep's N2/tau2 need two segments first), so
    # the scaling check is exercised on its own
    cfg = cc.validate(copy.deepcopy(BASE))
    cfg["mpc"]["segments"] = [{"tau": 1.0, "N": 31}]
    with pytest.raises(cc.ConfigError) as info:
        cc._validate_scaling(cfg)
    assert info.value.field == "scaling.N_last" and "two mpc.segments" in str(info.value)
    cfg["scaling"]["N_last"] = []
    cc._validate_scaling(cfg)


def _dry_run_errors(path: Path) -> list[str]:
    """``snakemake -n --configfile path`` from the repository: it must fail without a traceback;
    its lines that say "config error"."""
    proc = run_snakemake(ROOT, "-n", "--cores", "1", "--configfile", str(path), timeout=120)
    assert proc.returncode != 0
    assert "Traceback" not in proc.stdout + proc.stderr
    return [ln for ln in (proc.stdout + proc.stderr).splitlines() if "config error" in ln]


def test_snakemake_dry_run_rejects_bad_config_in_one_line(tmp_path):
    bad = copy.deepcopy(BASE)
    bad["mpc"]["beta"] = 1.5
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(bad))
    assert _dry_run_errors(path) == ["config error: mpc.beta: 1.5 is greater than the maximum of 1"]


def test_cstr_study_config_and_its_completed_targets():
    cfg = cc.load(ROOT / "config" / "cstr.yaml")
    p = processes.process_from(cfg)
    assert p.name == "cstr" and cfg["workdir"] == "studies/cstr"
    assert cfg["plant"]["params"]["arrhenius_degree"] == 5
    for tgt in cfg["scenario"]["targets"]:
        assert None not in tgt["x"] and p.equilibrium_residual(tgt["x"]) < 1e-9
    assert cfg["scenario"]["targets"][1]["x"][1] == pytest.approx(350.0, abs=2e-3)
    assert [s["beta"] for s in cr.segments(cfg)] == [0.05, 0.3]


@pytest.mark.parametrize("mutate, field", [
    (lambda c: c["plant"]["params"].update(dH=1.0), "plant.params.dH"),
    (lambda c: c["plant"]["params"].update(arrhenius_degree=0), "plant.params.arrhenius_degree"),
    (lambda c: c["scenario"]["targets"][1].update(x=[0.05, None]), "scenario.targets[1].x[0]"),
    (lambda c: c["scenario"]["targets"][1].update(x=[0.2, None]), "scenario.targets[1].x[1]"),
    (lambda c: c["scenario"]["targets"][1].update(x=[None, None]), "scenario.targets[1].x"),
    (lambda c: c["scenario"]["targets"][1].update(x=[0.5, 340.0]), "scenario.targets[1].x"),
    (lambda c: c["scenario"]["targets"][1].update(x=[0.5]), "scenario.targets[1].x"),
    (lambda c: c["mpc"].update(u_ref=[300.0, 1.0]), "mpc.u_ref"),
    (lambda c: c["mpc"].update(u_scale=[0.0]), "mpc.u_scale[0]"),
])
def test_invalid_cstr_config_is_rejected_naming_its_field(mutate, field):

    cfg = yaml.safe_load((ROOT / "config" / "cstr.yaml").read_text())
    mutate(cfg)
    with pytest.raises(cc.ConfigError) as info:
        cc.validate(cfg)
    assert info.value.field == field, str(info.value)


def test_the_schema_is_package_data():
    assert cc.SCHEMA_PATH.is_file() and cc.SCHEMA_PATH.parent == Path(cc.__file__).parent
    workflow_schema = ROOT / "workflow" / "schemas" / "config.schema.yaml"
    assert cc.load_schema() == cc.load_schema(workflow_schema)


def test_snakemake_dry_run_rejects_a_bad_overlay_in_one_line(tmp_path):
    path = tmp_path / "my.yaml"
    path.write_text("mpc: {beta: 1.5}\n")  # laid over config/config.yaml, then validated
    assert _dry_run_errors(path) == ["config error: mpc.beta: 1.5 is greater than the maximum of 1"]


# ---- ids and paths that cannot escape (re.fullmatch; workdir inside the checkout) ----------
def _first_case(cfg):
    return next(iter(cfg["robustness"]["cases"].values()))


@pytest.mark.parametrize(("mutate", "field", "words"), [
    (lambda c: c["scenarios"].__setitem__("abc\n", c["scenarios"]["falling"]), "scenarios",
     "does not match"),  # `$` would match before the newline; the schema's ids match whole
    (lambda c: c["scenarios"].__setitem__(".hidden", c["scenarios"]["falling"]), "scenarios",
     "does not match"),
    (lambda c: c["robustness"]["cases"].__setitem__("abc\n", _first_case(c)), "robustness.cases",
     "does not match"),
    (lambda c: c["scenarios"]["falling"].__setitem__("runs", ["sweep/.."]),
     "scenarios.falling.runs[0]", "does not match"),
    (lambda c: c.__setitem__("workdir", "/tmp/study"), "workdir", "is absolute"),
    (lambda c: c.__setitem__("workdir", "../study"), "workdir", "leads out of the checkout"),
    (lambda c: c.__setitem__("workdir", "studies/../../study"), "workdir",
     "leads out of the checkout"),
])
def test_ids_and_workdirs_that_could_escape_are_one_line_errors(mutate, field, words):
    cfg = copy.deepcopy(BASE)
    mutate(cfg)
    with pytest.raises(cc.ConfigError) as info:
        cc.validate(cfg)
    assert info.value.field == field and words in str(info.value), str(info.value)
    assert "\n" not in str(info.value).replace("\\n", "")  # the repr of 'abc\n' is one line


def test_an_external_workdir_needs_the_flag_and_a_symlink_out_is_caught(tmp_path):
    cfg = copy.deepcopy(BASE)
    cfg["workdir"], cfg["allow_external_workdir"] = str(tmp_path / "elsewhere"), True
    assert cc.validate(cfg)["workdir"] == str(tmp_path / "elsewhere")
    checkout = tmp_path / "checkout"
    (checkout / "studies").mkdir(parents=True)
    (checkout / "studies" / "out").symlink_to(tmp_path, target_is_directory=True)
    inside = cc.validate({**copy.deepcopy(BASE), "workdir": "studies/x"})
    assert cc.workdir_path(inside, checkout) == str(checkout / "studies/x")
    out = cc.validate({**copy.deepcopy(BASE), "workdir": "studies/out/x"})
    with pytest.raises(cc.ConfigError, match=r"workdir: 'studies/out/x' resolves to .*, "
                                             "outside the checkout"):
        cc.workdir_path(out, checkout)
    assert cc.workdir_path({**out, "allow_external_workdir": True}, checkout)


def test_snakemake_dry_run_rejects_an_escaping_workdir_in_one_line(tmp_path):
    bad = copy.deepcopy(BASE)
    bad["workdir"] = "../elsewhere"
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(bad))
    assert _dry_run_errors(path) == [
        "config error: workdir: '../elsewhere' leads out of the checkout ('..'; set "
        "allow_external_workdir: true for a directory elsewhere)"]


def test_the_fast_yaml_reader_reads_what_safe_load_reads():
    """``parse_yaml`` (libyaml's loader) against PyYAML's pure-Python ``safe_load`` on every
    shipped config, the schema and YAML's corner cases; a syntax error is an error of both."""
    texts = [p.read_text() for p in sorted((ROOT / "config").rglob("*.yaml"))]
    texts.append(cc.SCHEMA_PATH.read_text())
    texts += ["a: 1e3\nb: 1.0e+3\nc: .inf\nd: -.nan\ne: ~\nf: yes\ng: 0x1f\nh: 2001-12-14\n",
              "- [1, 2, {x: 'y'}]\n- !!str 3\n- &a {k: v}\n- *a\n", ""]
    assert len(texts) > 10
    for text in texts:
        fast, slow = cc.parse_yaml(text), yaml.safe_load(text)
        assert repr(fast) == repr(slow)  # repr: NaN equal to NaN, types and order compared
    for bad in ("mpc: {beta: [", "a: b: c", "\tx: 1"):
        with pytest.raises(yaml.YAMLError):
            cc.parse_yaml(bad)
        with pytest.raises(yaml.YAMLError):
            yaml.safe_load(bad)


def test_the_default_schema_is_read_once_and_is_the_packages():
    """``validate_schema`` without a schema uses the package's, parsed once per process (and
    again if the file changes): the same document as a fresh read."""
    schema, validator = cc.default_schema()
    assert schema == cc.load_schema()
    assert cc.default_schema()[0] is schema and cc.default_schema()[1] is validator
