"""The run registry (ccmpc.study.runs): run ids composed and parsed back for every run of the
tank and CSTR studies, the paths it owns, and the wildcard patterns the rules use."""

import re
from pathlib import Path

import pytest

from ccmpc.study import config as cc
from ccmpc.study import runs as cr

ROOT = Path(__file__).resolve().parent.parent
STUDIES = ["config/config.yaml", "config/cstr.yaml", "config/quick.yaml"]


@pytest.fixture(scope="module", params=STUDIES)
def study(request):
    cfg = cc.load(ROOT / request.param)
    return cfg, cr.runs(cfg)


def test_every_run_id_round_trips_through_compose_and_parse(study):
    cfg, runs = study
    ids = [r.id for r in runs]
    assert len(ids) == len(set(ids))
    kinds = {r.kind for r in runs}
    assert {"main", "baseline", "sweep"} <= kinds
    for spec in runs:
        parts = cr.parse_run_id(spec.id)
        assert cr.compose_run_id(**parts) == spec.id
        assert (spec.kind, spec.name, spec.scenario, spec.case, spec.base) == (
            parts["kind"], parts["name"], parts["scenario"], parts["case"], parts["base"])
        if spec.base is not None:  # a scenario's or robustness case's run repeats a base run
            base = cr.run_spec(cfg, spec.base)
            assert base.kind in ("main", "baseline", "sweep")
            # the same horizon; a case's margin may certify the first metric for a faster rate
            plain = tuple({k: v for k, v in s.items() if k != "metric_beta"}
                          for s in spec.segments)
            assert (spec.controller, plain) == (base.controller, base.segments)
            assert spec.role == base.role
        assert cr.run_spec(cfg, spec.id) == spec
    assert len({hash(r) for r in runs}) == len(runs)  # a RunSpec can key a dict or a set


def test_kinds_scenarios_and_cases_follow_the_config(study):
    cfg, runs = study
    by_kind = {k: [r for r in runs if r.kind == k] for k in cr.KINDS}
    assert [r.name for r in by_kind["baseline"]] == list(cfg["baselines"])
    assert [r.name for r in by_kind["sweep"]] == [p["id"] for p in cr.sweep_points(cfg)]
    assert {r.scenario for r in by_kind["scenario"]} <= set(cfg["scenarios"])
    assert {r.case for r in by_kind["robust"]} <= set(cfg.get("robustness", {}).get("cases", {}))
    assert cr.base_run_ids(cfg) == ["main"] + [r.id for r in by_kind["baseline"]]
    scaling_ids = {p["run_id"] for p in cr.scaling_points(cfg)}
    assert {r.id for r in by_kind["scaling"]} <= scaling_ids


@pytest.mark.parametrize("kind, kw, rid", [
    ("main", {}, "main"),
    ("baseline", {"name": "single_timescale"}, "baseline-single_timescale"),
    ("sweep", {"name": "beta0.3_N1-1_tau1-1_N2-3_tau2-10"},
     "sweep/beta0.3_N1-1_tau1-1_N2-3_tau2-10"),
    ("scaling", {"name": "p3-k31-1x1_2x5_2x10"}, "scaling/p3-k31-1x1_2x5_2x10"),
    ("scenario", {"scenario": "priced", "base": "sweep/beta0.3_N1-1"},
     "scenario-priced/sweep/beta0.3_N1-1"),
    ("scenario", {"scenario": "falling", "base": "baseline-short_horizon"},
     "scenario-falling/baseline-short_horizon"),
    ("robust", {"case": "noise_seed2", "base": "main"}, "robust-noise_seed2/main"),
])
def test_compose_and_parse(kind, kw, rid):
    assert cr.compose_run_id(kind, **kw) == rid
    parts = cr.parse_run_id(rid)
    assert parts["kind"] == kind and all(parts[k] == v for k, v in kw.items())


@pytest.mark.parametrize("bad", [
    "", "mian", "baseline-", "baseline-Single", "sweep", "sweep/", "scaling/a b", "main/x",
    "scenario-priced", "scenario-Priced/main", "scenario-priced/scaling/single-k6",
    "robust-all/sweep/beta0.3", "robust-all/scenario-priced/main", "results/sims/main",
])
def test_malformed_ids_are_rejected_by_the_parser_and_the_wildcard(bad):
    with pytest.raises(ValueError, match="run id"):
        cr.parse_run_id(bad)
    assert re.fullmatch(cr.RUN_ID_PATTERN, bad) is None


def test_the_wildcard_pattern_accepts_exactly_what_the_parser_accepts(study):
    _, runs = study
    for spec in runs:
        assert re.fullmatch(cr.RUN_ID_PATTERN, spec.id)
    for text in [r.id + suffix for r in runs[:5] for suffix in ("/", "/x", " ", "-")]:
        try:
            cr.parse_run_id(text)
            parsed = True
        except ValueError:
            parsed = False
        assert parsed == bool(re.fullmatch(cr.RUN_ID_PATTERN, text)), text


def test_bad_compose_names_the_kind_or_id():
    with pytest.raises(ValueError, match="run kind: 'nope'"):
        cr.compose_run_id("nope")
    with pytest.raises(ValueError, match="run id: 'scenario-Bad/main'"):
        cr.compose_run_id("scenario", scenario="Bad", base="main")


def test_unknown_run_is_a_one_line_config_error(study):
    cfg, _ = study
    with pytest.raises(cc.ConfigError, match="run: no run 'baseline-nope' in this config"):
        cr.run_spec(cfg, "baseline-nope")


def test_run_paths(study):
    cfg, runs = study
    spec = runs[-1]
    for what, name in cr.SIM_FILES.items():
        assert spec.path(what) == f"results/sims/{spec.id}/{name}"
    assert cr.sim_file("{run}", "plan") == "results/sims/{run}/plan.npz"
    main = cr.run_spec(cfg, "main")
    assert main.metric_files == [cr.metric_file(s["tau"], s["beta"]) for s in main.segments]
    assert main.needed_metric_files == list(dict.fromkeys(main.metric_files))
    assert set(main.metric_files) <= {cr.metric_file(t, b) for t, b in cr.metric_pairs(cfg)}
    d = spec.as_dict()
    assert d["id"] == spec.id and d["metric_files"] == spec.metric_files
    assert ("scenario" in d) == (spec.scenario is not None)
    assert ("robustness" in d) == (spec.case is not None)
    case = cr.case_config(cfg, spec.id)
    assert case["run"] == d


def test_metric_and_verification_paths_round_trip():
    assert cr.metric_file(10.0, 0.3) == "results/metrics/tau10_beta0.3.json"
    assert cr.metric_file("{tau}", "{beta}") == "results/metrics/tau{tau}_beta{beta}.json"
    assert cr.verification_file(1.0, 0.3) == "results/verification/tau1_beta0.3.json"
    assert cr.verification_file(1.0, 0.3, "figure") == "results/verification/tau1_beta0.3.png"
    assert cr.verification_file(1.0, 0.3, "pairs") == \
        "results/verification/tau1_beta0.3_pairs.csv"
    for tau, beta in [(1.0, 0.3), (0.1, 0.05), (20.0, 0.5), (1e-5, 1.0)]:
        key = (cr.fmt(tau), cr.fmt(beta))
        assert cr.metric_key(cr.metric_file(tau, beta)) == key
        assert cr.metric_key("/any/where/" + cr.verification_file(tau, beta)) == key
    assert cr.metric_key("results/metrics/summary.json") is None
    assert cr.metric_key("results/verification/tau1_beta0.3_pairs.csv") is None
    number = re.compile(cr.NUMBER_PATTERN)
    for value in (1.0, 0.3, 20.0, 1e-5, 2.5e-7):
        assert number.fullmatch(cr.fmt(value)), cr.fmt(value)


def test_output_paths():
    assert cr.table_file("sweep") == "results/tables/sweep.csv"
    assert cr.table_file("sweep", "meta.json") == "results/tables/sweep.meta.json"
    assert cr.growth_file() == "results/tables/solve_time_scaling_growth.html"
    assert cr.figure_file("distance", "svg") == "results/figures/distance.svg"
    assert cr.scenario_figure_file("priced") == "results/figures/scenario-priced.png"
    assert cr.sweep_run_figure("p") == "results/figures/sweep_runs/p.png"
    assert cr.HEADLINE_FILE == "results/tables/headline.html"


def test_rules_take_ids_and_paths_from_the_registry():
    """No rule file restates a run id pattern or builds a result path by hand."""
    rules = [ROOT / "Snakefile", *sorted((ROOT / "workflow/rules").glob("*.smk"))]
    for path in rules:
        text = path.read_text()
        for pattern in (r'"results/', r"f\"baseline-", r"f\"sweep/", r"startswith\(",
                        r"\.replace\(", r"\[a-z\]"):
            assert not re.search(pattern, text), f"{path.name}: {pattern}"


def test_scenario_and_case_ids_are_the_schemas():
    """The registry's id pattern for scenarios and robustness cases is the schema's."""
    schema = cc.load_schema()
    scenario_names = schema["properties"]["scenarios"]["propertyNames"]["pattern"]
    assert scenario_names == f"^{cr.NAME_PATTERN}$"
    text = (ROOT / "workflow/schemas/config.schema.yaml").read_text()
    assert text.count(f'propertyNames: {{pattern: "^{cr.NAME_PATTERN}$"}}') == 2  # and cases


@pytest.mark.parametrize("rid, role", [
    ("main", "main"),
    ("baseline-single_timescale", "single_timescale"),
    ("sweep/beta0.3_N1-1", "sweep"),
    ("scaling/single-k11", "scaling"),
    ("scenario-falling/baseline-short_horizon", "short_horizon"),
    ("scenario-priced/sweep/beta0.3_N1-1", "sweep"),
    ("robust-noise_seed2/main", "main"),
])
def test_run_roles(rid, role):
    assert cr.run_role(rid) == role


def test_roles_base_runs_and_scenario_runs_of_a_study(study):
    cfg, runs = study
    for spec in runs:
        assert spec.role == cr.run_role(spec.id)
        if spec.scenario is not None:
            assert cr.scenario_run_id(spec.scenario, spec.base) == spec.id
    assert cr.base_run_id("main") == "main"
    for name in cfg["baselines"]:
        assert cr.base_run_id(name) == f"baseline-{name}"
        assert cr.run_role(cr.base_run_id(name)) == name
    assert cr.scenario_run_id(cr.PAPER_SCENARIO, "baseline-unconstrained") == (
        "baseline-unconstrained")
    assert cr.PAPER_SCENARIO not in cfg.get("scenarios", {})


def test_the_report_asks_the_registry_for_roles_run_ids_and_paths():
    """The report neither parses run ids back into roles nor composes a baseline's, scenario's
    or robustness run's id, nor names a result file by hand."""
    for path in sorted((ROOT / "ccmpc/report").glob("*.py")):
        text = path.read_text()
        for pattern in (r"parse_run_id\(", r"compose_run_id\(\"(baseline|scenario|robust)",
                        r"PAPER_SCENARIO =", r"_growth\.html\"", r"\}\.meta\.json",
                        r"\"results/"):
            assert not re.search(pattern, text), f"{path.name}: {pattern}"
