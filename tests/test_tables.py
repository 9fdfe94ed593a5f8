"""Stage-4 tables on a synthetic study: Table I, sweep, baselines, solve-time scaling."""

import copy
import json
import math

import numpy as np
import pandas as pd
import pytest
from report_browser import build_synthetic_tables

from ccmpc import io
from ccmpc.report import html, specs, tables, units
from ccmpc.report import summaries as rsum
from ccmpc.study import config as cc
from ccmpc.study import runs as cr


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    root = tmp_path_factory.mktemp("study")
    cfg, ctx, built, paths = build_synthetic_tables(root)
    summaries = {s["run_id"]: s for s in map(io.read_json, paths["summaries"])}
    return {"root": root, "cfg": cfg, "ctx": ctx, "built": built, "summaries": summaries,
            "paths": paths}


def test_table_one_rows_are_the_summary_numbers(study):
    df = study["built"]["computation_time"]
    assert list(df.columns[:8]) == ["method", "segments", "predicted_steps", "mean_s",
                                    "median_s", "p95_s", "max_s", "solved_fraction"]
    assert df["method"].tolist() == ["MPC(1,10)", "MPC(1)"]
    assert df["predicted_steps"].tolist() == [31, 31]  # 1*1 + 3*10, and N = 31 steps of 1 s
    for (_, row), rid in zip(df.iterrows(), ["main", "baseline-single_timescale"], strict=True):
        st = study["summaries"][rid]["solve_time_s"]
        for key in ("mean", "median", "p95", "max"):
            assert row[f"{key}_s"] == pytest.approx(st[key], rel=1e-12)
        assert row["solved_fraction"] == study["summaries"][rid]["solved_fraction"]
    ratio = (study["summaries"]["baseline-single_timescale"]["solve_time_s"]["mean"]
             / study["summaries"]["main"]["solve_time_s"]["mean"])
    assert df["mean_ratio"].tolist() == pytest.approx([1.0, ratio])
    assert ratio > 1  # the synthetic single-timescale MPC is slower, as in the paper


def test_table_one_uses_the_scaling_run_without_the_baseline(study):
    cfg = dict(study["cfg"], baselines=["unconstrained"], scaling={"k_hat": [11, 31]},
               scenarios={})
    ctx = specs.study_context(cfg)
    assert ctx["single_timescale_run"] == "scaling/single-k31"
    summ = {"main": study["summaries"]["main"],
            "scaling/single-k31": dict(study["summaries"]["baseline-single_timescale"],
                                       run_id="scaling/single-k31")}
    df = tables.computation_time_table(ctx, summ)
    assert df["method"].tolist() == ["MPC(1,10)", "MPC(1)"]


def test_table_one_refuses_different_horizons(study):
    ctx = dict(study["ctx"])
    summ = dict(study["summaries"])
    single = dict(summ["baseline-single_timescale"])
    single["config"] = {"run": {"segments": [{"tau": 1.0, "N": 11, "beta": 0.3}]}}
    summ["baseline-single_timescale"] = single
    with pytest.raises(ValueError, match="different numbers of plant steps"):
        tables.computation_time_table(ctx, summ)


def test_sweep_has_one_row_per_combination_in_config_order(study):
    df = study["built"]["sweep"]
    points = cr.sweep_points(study["cfg"])
    assert len(df) == len(points) == 8
    assert df["run_id"].tolist() == [f"sweep/{p['id']}" for p in points]
    assert set(map(tuple, df[["beta", "N2", "tau2"]].to_numpy().tolist())) == {
        (b, n, t) for b in (0.3, 0.5) for n in (1, 3) for t in (5.0, 10.0)}
    np.testing.assert_array_equal(df["predicted_steps"], df["N1"] * df["tau1"]
                                  + df["N2"] * df["tau2"])
    assert list(df.columns[:19]) == [
        "beta", "N1", "N2", "tau1", "tau2", "predicted_steps", "synthesis_status",
        "verification_feasible_fraction", "iae", "iae_x1", "iae_x2", "control_energy",
        "economic_cost", "mean_s", "median_s", "p95_s", "solved_fraction", "failed_steps",
        "audit_fraction"]


def test_infeasible_sweep_point_appears_with_its_reason(study):
    df = study["built"]["sweep"]
    bad = df[(df["beta"] == 0.5) & (df["tau2"] == 10.0)]
    assert len(bad) == 2  # N2 = 1 and N2 = 3 both need the infeasible (10, 0.5) metric
    assert (bad["synthesis_status"] == "infeasible").all()
    assert (bad["status"] == "not_run").all()
    assert bad["reason"].str.contains("tau=10, beta=0.5: infeasible").all()
    assert bad[["iae", "control_energy", "median_s", "verification_feasible_fraction"]] \
        .isna().all().all()
    good = df.drop(bad.index)
    assert (good["status"] == "completed").all() and (good["reason"] == "").all()
    assert (good["synthesis_status"] == "optimal").all()


def test_sweep_numbers_are_the_run_summaries(study):
    df = study["built"]["sweep"]
    row = df[df["status"] == "completed"].iloc[0]
    summ = study["summaries"][row["run_id"]]
    assert row["iae"] == summ["iae"]
    assert row["control_energy"] == summ["control_energy"]
    assert row["median_s"] == summ["solve_time_s"]["median"]
    assert row["audit_fraction"] == summ["audit_fraction"]
    # verification: the smaller fraction of the point's two metrics (tau1 = 1, tau2)
    ver = {tau: io.read_json(study["root"] / cr.verification_file(tau, row["beta"]))
           ["feasibility"]["fraction_feasible"] for tau in (row["tau1"], row["tau2"])}
    assert row["verification_feasible_fraction"] == min(ver.values())


def test_baselines_table(study):
    df = study["built"]["baselines"]
    assert df["controller"].tolist() == ["main", "single_timescale", "unconstrained",
                                         "contraction_controller"]
    for col in ("controller", "iae", "control_energy", "mean_s", "median_s", "p95_s",
                "solved_fraction", "relaxed_steps", "fallback_steps", "audit_fraction",
                "all_targets_within_1pct"):
        assert col in df.columns
    for _, row in df.iterrows():
        summ = study["summaries"][row["run_id"]]
        assert row["iae"] == summ["iae"] and row["fallback_steps"] == summ["fallback_steps"]
        # the failed steps, from the summary (or its status counts for an older summary)
        failed = sum(v for k, v in summ["status_counts"].items()
                     if k not in ("solved", "acceptable", "n/a"))
        assert row["failed_steps"] == summ.get("failed_steps", failed) == failed
        assert rsum.failed_steps({k: v for k, v in summ.items() if k != "failed_steps"}) \
            == failed
        assert row["iae_vs_main"] == pytest.approx(summ["iae"]
                                                   / study["summaries"]["main"]["iae"])
    assert df.loc[0, "iae_vs_main"] == 1.0
    # the contraction controller solves no NLP: its solved fraction is undefined, not 0
    assert pd.isna(df.loc[3, "solved_fraction"]) and df.loc[0, "solved_fraction"] == 1.0
    assert df["method"].tolist()[:3] == ["MPC(1,10)", "MPC(1)", "unconstrained MPC(1,10)"]


def test_scaling_table_series(study):
    df = study["built"]["solve_time_scaling"]
    assert list(df.columns) == specs.SCALING_COLUMNS
    assert df["series"].tolist() == ["single-timescale"] * 3 + ["multi-timescale"] * 5
    single = df[df["series"] == "single-timescale"]
    assert single["predicted_steps"].tolist() == [6, 11, 31]
    assert single["run_id"].tolist() == ["scaling/single-k6", "scaling/single-k11",
                                         "baseline-single_timescale"]  # k_main: the baseline
    assert (single["decisions"] == single["predicted_steps"]).all() and (single["p"] == 1).all()
    multi = df[df["series"] == "multi-timescale"]
    # the main segments 1 x 1 s + N2 x 10 s, N2 from the schema default N_last = 1, 2, 3, 5, 10
    assert multi["predicted_steps"].tolist() == [11, 21, 31, 51, 101]
    assert multi["decisions"].tolist() == [2, 3, 4, 6, 11] and (multi["p"] == 2).all()
    assert multi["run_id"].tolist() == ["sweep/beta0.3_N1-1_tau1-1_N2-1_tau2-10",
                                        "scaling/multi-k21", "main", "scaling/multi-k51",
                                        "scaling/multi-k101"]  # reused where they coincide
    assert multi["segments"].tolist()[2] == "1x1s + 3x10s"
    assert (multi["betas"] == "0.3, 0.3").all() and (multi["method"] == "MPC(1,10)").all()
    for _, row in df.iterrows():
        st = study["summaries"][row["run_id"]]["solve_time_s"]
        assert row["median_s"] == st["median"] and row["p95_s"] == st["p95"]
    assert (df["status"] == "completed").all()


def test_scenarios_table_has_one_row_per_scenario_run(study, tmp_path):
    df = study["built"]["scenarios"]
    assert df["run_id"].tolist() == ["scenario-falling/main",
                                     "scenario-falling/baseline-single_timescale"]
    assert df["scenario"].tolist() == ["falling"] * 2
    assert df["controller"].tolist() == ["main", "single_timescale"]
    assert df["method"].tolist() == ["MPC(1,10)", "MPC(1)"]
    assert list(df.columns[:6]) == ["run_id", "scenario", "controller", "method",
                                    "predicted_steps", "iae"]
    for col in ("control_energy", "economic_cost", "solved_fraction", "failed_steps",
                "relaxed_steps", "fallback_steps", "audit_fraction", "audit_worst_ratio",
                "audit_required_ratio",
                "plan_violating_steps", "plan_checked_steps", "plan_excess_max", "median_s",
                "p95_s", "status"):
        assert col in df.columns, col
    for _, row in df.iterrows():
        summ = study["summaries"][row["run_id"]]
        assert summ["config"]["run"]["scenario"] == "falling"
        assert summ["config"]["scenario"]["x0"] == [5.0, 5.0]  # the named scenario's
        assert row["iae"] == summ["iae"] and row["relaxed_steps"] == summ["relaxed_steps"]
        assert row["audit_worst_ratio"] == summ["audit"]["worst_ratio"]
        assert row["audit_required_ratio"] == pytest.approx(math.sqrt(0.7))
        assert row["plan_violating_steps"] == summ["plan_check"]["violating_steps"]
        assert row["plan_checked_steps"] == summ["plan_check"]["checked_steps"]
        assert row["plan_excess_max"] == summ["plan_excess_max"]
        assert row["median_s"] == summ["solve_time_s"]["median"]
        assert row["p95_s"] == summ["solve_time_s"]["p95"]
        assert row["status"] == "completed" and row["reason"] == ""
    # another closed loop than the paper's scenario: other numbers than the base run's
    assert df.loc[0, "iae"] != study["summaries"]["main"]["iae"]
    # written with its sidecar (the named scenarios in its config) and rounded HTML
    csv = tmp_path / "scenarios.csv"
    tables.write_table(df, csv, name="scenarios", context=study["ctx"],
                       html_path=tmp_path / "scenarios.html")
    meta = tables.read_meta(csv)
    assert meta["config"]["scenarios"]["falling"]["runs"] == ["main",
                                                              "baseline-single_timescale"]
    assert meta["config"]["scenario_runs"][0] == {"run_id": "scenario-falling/main",
                                                  "scenario": "falling", "base": "main"}
    assert all(meta["columns"][c] for c in df.columns)
    page = (tmp_path / "scenarios.html").read_text(encoding="utf-8")
    assert page.count("<tr") == len(df) + 1 and "0.8367" in page  # ratios to 4 decimals
    assert [r["base"] for r in specs.scenario_runs_of(study["ctx"], "falling")] == [
        "main", "baseline-single_timescale"]
    assert specs.scenario_runs_of(study["ctx"], "rising") == []
    assert cr.table_file("scenarios") in specs.stage4_outputs(study["cfg"])
    assert cr.scenario_figure_file("falling", "svg") in specs.stage4_outputs(study["cfg"])


def test_scenarios_table_missing_run_and_no_scenarios(study):
    summ = {k: v for k, v in study["summaries"].items() if k != "scenario-falling/main"}
    df = tables.scenarios_table(study["ctx"], summ)
    assert df.loc[0, "status"] == "missing" and pd.isna(df.loc[0, "iae"])
    assert df.loc[1, "status"] == "completed"
    ctx = specs.study_context(dict(study["cfg"], scenarios={}))
    assert ctx["scenario_runs"] == [] and ctx["scenarios"] == {}
    empty = tables.scenarios_table(ctx, study["summaries"])
    assert empty.empty and "plan_checked_steps" in empty.columns
    assert not any("scenario-" in f for f in specs.stage4_outputs(dict(study["cfg"],
                                                                        scenarios={})))


def _timed_summaries(ctx, time_of):
    """Summaries of every scaling point with median solve time ``time_of(point)``."""
    out = {}
    for p in ctx["scaling_points"]:
        t = time_of(p)
        out[p["run_id"]] = {"run_id": p["run_id"], "status": "completed", "steps": 40,
                            "newton_steps": 30, "solved_fraction": 1.0,
                            "status_counts": {"solved": 40},
                            "solve_time_s": {"mean": 1.1 * t, "median": t, "p95": 2 * t,
                                             "max": 3 * t}}
    return out


def test_power_law_fit_recovers_a_known_exponent():
    rng = np.random.default_rng(0)
    k = np.array([6, 11, 21, 31, 51, 101], float)
    t = 2.0e-4 * k ** 1.7 * np.exp(rng.normal(0.0, 0.01, k.size))
    fit = tables.power_law_fit(k, t)
    assert fit["exponent"] == pytest.approx(1.7, abs=0.03)
    assert fit["prefactor"] == pytest.approx(2.0e-4, rel=0.1)
    assert fit["r2"] > 0.999 and fit["points"] == 6 and (fit["x_min"], fit["x_max"]) == (6, 101)
    exact = tables.power_law_fit([2, 4, 8], [3.0, 12.0, 48.0])
    assert exact["exponent"] == pytest.approx(2.0) and exact["prefactor"] == pytest.approx(0.75)
    for x, y in (([31], [0.1]), ([31, 31], [0.1, 0.2]), ([5, 10], [np.nan, 0.1]), ([], [])):
        fit = tables.power_law_fit(x, y)
        assert math.isnan(fit["exponent"]) and math.isnan(fit["prefactor"])


def test_scaling_growth_of_each_series(study):
    from report_browser import SCALING_SERIES, synthetic_raw_config

    raw = synthetic_raw_config()
    raw["scaling"] = copy.deepcopy(SCALING_SERIES)
    ctx = specs.study_context(cc.validate(raw))

    def time_of(p):  # single: 1 ms k^1.5; multi: 3 ms N^1.2 (decisions N), so in k_hat less
        return 1e-3 * p["k_hat"] ** 1.5 if p["p"] == 1 else 3e-3 * p["decisions"] ** 1.2

    df = tables.scaling_table(ctx, _timed_summaries(ctx, time_of))
    assert df.groupby("series", sort=False).size().to_dict() == {
        "single-timescale": 6, "multi-timescale": 5, "timescales": 3}
    tsc = df[df["series"] == "timescales"]
    assert tsc["p"].tolist() == [1, 2, 3] and set(tsc["predicted_steps"]) == {31}
    assert tsc["run_id"].tolist() == ["baseline-single_timescale", "main",
                                      "scaling/p3-k31-1x1_2x5_2x10"]
    assert tsc["method"].tolist() == ["MPC(1)", "MPC(1,10)", "MPC(1,5,10)"]
    growth = {(g["series"], g["against"]): g for g in tables.scaling_growth(df)}
    assert set(growth) == {("single-timescale", "k_hat"), ("multi-timescale", "k_hat"),
                           ("multi-timescale", "N"), ("timescales", "p")}
    single = growth[("single-timescale", "k_hat")]
    assert single["exponent"] == pytest.approx(1.5) and single["prefactor_s"] == \
        pytest.approx(1e-3) and single["points"] == 6 and single["r2"] == pytest.approx(1.0)
    assert single["method"] == "MPC(1)" and (single["x_min"], single["x_max"]) == (6, 101)
    assert growth[("multi-timescale", "N")]["exponent"] == pytest.approx(1.2)
    assert growth[("multi-timescale", "N")]["prefactor_s"] == pytest.approx(3e-3)
    assert 0.5 < growth[("multi-timescale", "k_hat")]["exponent"] < 1.2
    assert growth[("timescales", "p")]["points"] == 3
    text = " ".join(tables.growth_sentences(df))
    assert "single-timescale MPC(1): median t ≈ 1 ms · k_hat^1.50 (R² = 1.000, 6 runs" in text
    assert "N^1.20" in text and "p = 3, N = 5" in text
    assert "At k_hat = 101 the single-timescale median is" in text
    # a run that did not happen stays in the table and out of the fit
    summ = _timed_summaries(ctx, time_of)
    summ["scaling/single-k101"] = {"run_id": "scaling/single-k101", "status": "not_run",
                                   "reason": "killed"}
    df = tables.scaling_table(ctx, summ)
    row = df[df["run_id"] == "scaling/single-k101"].iloc[0]
    assert row["status"] == "not_run" and math.isnan(row["median_s"])
    fit = next(g for g in tables.scaling_growth(df) if g["series"] == "single-timescale")
    assert fit["points"] == 5 and fit["x_max"] == 51 and fit["exponent"] == pytest.approx(1.5)


def test_scaling_table_written_with_its_growth(study, tmp_path):
    df = study["built"]["solve_time_scaling"]
    csv = tmp_path / "tables" / "solve_time_scaling.csv"
    html_path = tmp_path / "tables" / "solve_time_scaling.html"
    tables.write_table(df, csv, name="solve_time_scaling", context=study["ctx"],
                       html_path=html_path)
    meta = tables.read_meta(csv)
    assert [(g["series"], g["against"]) for g in meta["growth"]] == [
        ("single-timescale", "k_hat"), ("multi-timescale", "k_hat"), ("multi-timescale", "N")]
    assert meta["growth"] == json.loads(json.dumps(io.to_jsonable(tables.scaling_growth(df))))
    assert meta["growth_text"][0].startswith("single-timescale MPC(1): median t ≈")
    assert {"series", "p", "decisions", "predicted_steps", "median_s"} <= set(meta["columns"])
    assert meta["columns"]["decisions"].startswith("N = sum_i N_i")
    page = html_path.read_text(encoding="utf-8")
    assert "Measured growth" in page and "k_hat^" in page and page.count("<tr") == len(df) + 1
    growth = (tmp_path / "tables" / "solve_time_scaling_growth.html").read_text("utf-8")
    assert "Measured growth" in growth and "<table" not in growth
    assert cr.growth_file() in specs.stage4_outputs(study["cfg"])
    back = tables.read_table(csv)
    assert back["decisions"].tolist() == df["decisions"].tolist()


def test_written_table_round_trips_with_sidecar_and_html(study, tmp_path):
    df = study["built"]["sweep"]
    csv = tmp_path / "tables" / "sweep.csv"
    tables.write_table(df, csv, name="sweep", context=study["ctx"], sources=["a.json"],
                       html_path=tmp_path / "tables" / "sweep.html")
    back = tables.read_table(csv)
    assert back.shape == df.shape and list(back.columns) == list(df.columns)
    np.testing.assert_allclose(back["iae"], df["iae"].astype(float))
    assert back.loc[df["status"] == "not_run", "reason"].str.contains("infeasible").all()
    meta = tables.read_meta(csv)
    assert meta["config"]["sweep"] == {"beta": [0.3, 0.5], "N2": [1, 3], "tau2": [5.0, 10.0]}
    assert meta["config"]["beta"] == 0.3 and meta["sources"] == ["a.json"]
    assert set(meta["columns"]) == set(df.columns) and meta["columns"]["iae"]
    page = (tmp_path / "tables" / "sweep.html").read_text(encoding="utf-8")
    assert page.count("<tr") == len(df) + 1 and "not-run" in page
    assert sorted(p.name for p in (tmp_path / "tables").iterdir()) == [
        "sweep.csv", "sweep.html", "sweep.meta.json"]  # no temporary files left


def test_verification_fraction_reads_stage_two_and_not_verified():
    assert rsum.verification_fraction(
        {"status": "completed", "lmi": {"fraction_pd": 0.5},
         "feasibility": {"fraction_feasible": 0.75, "controller": {"fraction_feasible": 0.1}}}
    ) == 0.75
    assert math.isnan(rsum.verification_fraction({"status": "not_verified"}))
    assert math.isnan(rsum.verification_fraction(None))


def test_missing_summary_is_reported_not_crashed(study):
    summ = {k: v for k, v in study["summaries"].items() if k != "baseline-unconstrained"}
    df = tables.baselines_table(study["ctx"], summ)
    row = df[df["controller"] == "unconstrained"].iloc[0]
    assert row["status"] == "missing" and pd.isna(row["iae"])


# ----------------------------------------------------------------------------- process wording
def cstr_config(cfg: dict) -> dict:
    """The synthetic study's config with the CSTR as plant (only what stage 4 reads)."""
    return dict(cfg, plant={"model": "cstr", "params": {}, "discretisation": "euler", "dt": 1.0},
                bounds={"x": [[0.05, 0.95], [310.0, 390.0]], "u": [[280.0, 320.0]]},
                scenario={"x0": [0.9, 321.7], "t_end": 40.0,
                          "targets": [{"t": 0.0, "x": [0.5, 350.0]},
                                      {"t": 20.0, "x": [0.4, 355.77]}]},
                mpc=dict(cfg["mpc"], u_ref=[300.0], u_scale=[10.0]))


def with_state_iae(summaries: dict) -> dict:
    """Summaries as ccmpc.simulation writes them now: ``iae_per_state`` and ``economic_cost``."""
    out = {}
    for rid, s in summaries.items():
        s = dict(s)
        if s.get("status") == "completed":
            s["iae_per_state"] = [0.25 * s["iae"], 0.75 * s["iae"]]
            s["economic_cost"] = 0.5 * s["control_energy"]
        out[rid] = s
    return out


def test_study_context_describes_the_process(study):
    ctx = study["ctx"]
    assert ctx["process"]["model"] == "coupled_tanks"
    assert [s["unit"] for s in ctx["process"]["states"]] == ["cm", "cm"]
    assert ctx["labels"]["iae_unit"] == "cm s" and ctx["labels"]["energy_unit"] == "V² s"
    assert ctx["labels"]["time_unit"] == "s" and ctx["cost"] == {"cost": "input_energy"}
    cctx = specs.study_context(cstr_config(study["cfg"]))
    assert cctx["process"]["model"] == "cstr" and cctx["process"]["time_unit"] == "min"
    assert cctx["labels"]["iae_unit"] == "mixed units: c_A mol/L min + T K min"
    assert cctx["labels"]["input_bounds"] == "T_c in [280, 320] K"


def test_tank_descriptions_and_headers_keep_their_units(study, tmp_path):
    desc = specs.column_descriptions(study["ctx"])
    assert desc["iae"].endswith("[cm s]") and "x1, x2" in desc["iae"]
    assert desc["control_energy"] == "sum u^2 tau_Delta over the scenario [V² s]"
    assert desc["tau2"].endswith("[s]") and desc["iae_x2"].endswith("[cm s]")
    assert "equal to control_energy" in desc["economic_cost"]
    assert study["built"]["computation_time"]["segments"].tolist()[0] == "1x1s + 3x10s"
    page = html.to_html("baselines", study["built"]["baselines"], context=study["ctx"])
    assert "IAE [cm s]" in page and "energy [V² s]" in page
    assert "economic cost" not in page and "iae_x1" not in page  # same as control_energy


def test_cstr_tables_take_names_and_units_from_the_process(study, tmp_path):
    ctx = specs.study_context(cstr_config(study["cfg"]))
    summaries = with_state_iae(study["summaries"])
    paths = study["paths"]
    df = tables.baselines_table(ctx, summaries)
    main = summaries["main"]
    assert df.loc[0, "iae_x1"] == main["iae_per_state"][0]
    assert df.loc[0, "iae_x2"] == main["iae_per_state"][1]
    assert df.loc[0, "economic_cost"] == main["economic_cost"]
    ct = tables.computation_time_table(ctx, summaries)
    assert ct["segments"].tolist()[0] == "1x1min + 3x10min"
    sweep = tables.sweep_table(ctx, summaries, rsum.load_json_files(paths["metrics"]),
                               rsum.load_json_files(paths["verifications"]))
    csv = tmp_path / "baselines.csv"
    tables.write_table(df, csv, name="baselines", context=ctx, html_path=tmp_path / "b.html")
    cols = tables.read_meta(csv)["columns"]
    assert "mixed units: c_A mol/L min + T K min" in cols["iae"]
    assert cols["iae_x1"].endswith("[mol/L min]") and "c_A" in cols["iae_x1"]
    assert cols["iae_x2"].endswith("[K min]")
    assert cols["control_energy"].endswith("[K² min]")
    assert "u_scale = [10.0]" in cols["economic_cost"] and "[min]" in cols["economic_cost"]
    assert not any("cm" in v or "level" in v for v in cols.values())
    page = (tmp_path / "b.html").read_text(encoding="utf-8")
    assert "IAE c_A [mol/L min]" in page and "IAE T [K min]" in page
    assert "economic cost" in page and "[cm" not in page
    page = html.to_html("sweep", sweep, context=ctx)
    assert "tau2 [min]" in page and "IAE c_A [mol/L min]" in page
    head = html.headline_html({"computation_time": ct, "baselines": df}, ctx)
    assert "IAE (Σ, mixed units)" in head and "energy [K² min]" in head


def test_process_helpers():
    proc = units.generic_process(3, 2)
    assert units.state_columns(proc) == ["x1", "x2", "x3"]
    assert units.input_columns(proc) == ["u1", "u2"] and units.input_columns(1) == ["u"]
    assert units.iae_unit(proc) == "" and units.time_unit(proc) == ""
    assert units.symbol("x1") == "x₁" and units.symbol("c_A") == "c_A"
    assert units.symbol("T_c") == "T_c" and units.symbol("x_12") == "x₁₂"
    assert units.process_of({"bounds": {"x": [[0, 1]], "u": [[0, 1]]}})["n"] == 1


def test_process_html_introduces_any_process():
    """The report's introduction comes from the process module (title, summary, names, units),
    so the workflow description names no process; a process without a summary still gets one."""
    from ccmpc.processes import make_process

    page = html.process_html({"process": make_process("quadtank", {}).describe()})
    assert "the quadruple-tank process" in page and "Johansson" in page
    assert "4 states: h1 (level of tank 1 (lower left), cm)" in page and "2 inputs" in page
    assert "v2 (voltage of pump 2, V)" in page and "time in s." in page
    bare = dict(units.generic_process(3, 1), title="the demo process", summary="", time_unit="h")
    page = html.process_html({"process": bare})
    assert "the demo process" in page and "1 input:" in page and "equilibrium targets" in page


# ----------------------------------------------------------------------------- checked loaders
def _copy_run(study, tmp_path, rid="main", to=None):
    """The run's summary and trajectory copied under ``tmp_path/results/sims/<to>/``."""
    import shutil

    src = study["root"] / cr.sim_file(rid, "summary")
    dst = tmp_path / cr.sim_file(to or rid, "summary")
    dst.parent.mkdir(parents=True, exist_ok=True)
    shutil.copy(src, dst)
    traj = dst.with_name("trajectory.parquet")
    shutil.copy(src.with_name("trajectory.parquet"), traj)
    return dst, traj


def test_summaries_are_keyed_by_their_paths_run_id(study, tmp_path):
    paths = study["paths"]["summaries"]
    loaded = rsum.load_summaries(paths)
    assert list(loaded) == [rsum.run_id_of(p) for p in paths]
    assert all(loaded[rid]["run_id"] == rid for rid in loaded)
    moved, _ = _copy_run(study, tmp_path, "main", to="baseline-unconstrained")
    # a misplaced summary never overrides another run's: its content names another run
    with pytest.raises(io.ArtifactError, match=r"baseline-unconstrained/summary\.json: run_id: "
                                               r"'main' in the file, its path is run"):
        rsum.load_summaries([*paths, moved])
    doc = io.read_json(moved)
    doc["run_id"] = "baseline-unconstrained"  # the config's run id still says main
    io.write_json_atomic(moved, doc)
    with pytest.raises(io.ArtifactError, match=r"summary\.json: config\.run\.id: 'main'"):
        rsum.load_summary(moved)
    stray = tmp_path / "summary.json"
    stray.write_bytes(moved.read_bytes())
    with pytest.raises(io.ArtifactError, match="not a run's file"):
        rsum.load_summary(stray)


@pytest.mark.parametrize(("edit", "what"), [
    (lambda d: d.pop("status"), "status: missing"),
    (lambda d: d.update(steps="many"), "steps: must be an integer"),
    (lambda d: d.update(steps=-1), "steps: must be >= 0"),
    (lambda d: d["solve_time_s"].pop("p95"), r"solve_time_s\.p95: missing"),
    (lambda d: d.update(iae="low"), "iae: must be a finite number or null"),
    (lambda d: d.update(config=[]), "config: must be an object"),
])
def test_a_bad_summary_field_is_one_line(study, tmp_path, edit, what):
    path, _ = _copy_run(study, tmp_path)
    doc = io.read_json(path)
    edit(doc)
    io.write_json_atomic(path, doc)
    with pytest.raises(io.ArtifactError, match=f"^{path}: {what}"):
        rsum.load_summary(path)


def test_a_trajectory_is_checked_against_its_summary(study, tmp_path):
    path, traj_path = _copy_run(study, tmp_path)
    summ = rsum.load_summary(path)
    traj = rsum.load_trajectory(traj_path, summ, 2, 1)
    assert len(traj) == summ["steps"] + 1
    for edit, what in ((lambda df: df.iloc[:-3], "rows: "),
                       (lambda df: df.drop(columns=["ref_x2"]), "column ref_x2: missing"),
                       (lambda df: df.assign(x1=df["x1"].where(df.index != 4)),
                        "column x1: not finite in row 4"),
                       (lambda df: df.assign(t=df["t"][::-1].to_numpy()),
                        "column t: must be finite and increasing")):
        edit(traj).to_parquet(traj_path, index=False)
        with pytest.raises(io.ArtifactError, match=f"^{traj_path}: {what}"):
            rsum.load_trajectory(traj_path, summ, 2, 1)
    bad = traj.copy()
    bad.attrs["ccmpc_config"] = json.dumps({"run": {"id": "sweep/p1"}})
    bad.to_parquet(traj_path, index=False)
    with pytest.raises(io.ArtifactError, match=r"ccmpc_config\.run\.id: 'sweep/p1'"):
        rsum.load_trajectory(traj_path, summ, 2, 1)
    traj_path.write_bytes(b"PAR1 garbage")
    with pytest.raises(io.ArtifactError, match=f"^{traj_path}: not a readable Parquet"):
        rsum.load_trajectory(traj_path, summ, 2, 1)


def test_metrics_and_verifications_hold_the_tau_beta_of_their_names(study, tmp_path):
    mpath = study["paths"]["metrics"][0]
    vpath = study["paths"]["verifications"][0]
    assert rsum.load_metrics([mpath])[mpath]["tau"] == io.read_json(mpath)["tau"]
    rsum.load_verifications([vpath])
    for src, loader, edit, what in (
            (mpath, rsum.load_metrics, {"tau": 123.0}, "tau, beta: 123, "),
            (mpath, rsum.load_metrics, {"status": None}, "status: must be a string"),
            (vpath, rsum.load_verifications, {"beta": 0.99}, "tau, beta: "),
            (vpath, rsum.load_verifications, {"feasibility": {"fraction_feasible": 1.5}},
             r"feasibility\.fraction_feasible: must be in \[0, 1\], got 1.5")):
        doc = {**io.read_json(src), **edit}
        dst = tmp_path / src.rsplit("/", 1)[1]
        io.write_json_atomic(dst, doc)
        with pytest.raises(io.ArtifactError, match=f"^{dst}: {what}"):
            loader([dst])


def test_a_table_is_checked_against_its_sidecar(study, tmp_path):
    import shutil

    csv = tmp_path / "sweep.csv"
    tables.write_table(study["built"]["sweep"], csv, name="sweep", context=study["ctx"])
    good = csv.read_bytes()
    assert len(tables.read_table(csv, "sweep")) == len(study["built"]["sweep"])
    with pytest.raises(io.ArtifactError, match=r"sweep\.meta\.json: table: 'sweep', not 'x'"):
        tables.read_table(csv, "x")
    no_status = pd.read_csv(csv).astype({"status": object})
    no_status.loc[1, "status"] = None
    lines = good.splitlines(keepends=True)
    for write, what in ((lambda: csv.write_bytes(b"".join(lines[:-1])), "rows: "),  # a line lost
                        (lambda: csv.write_bytes(good[:-7]), "truncated"),
                        (lambda: no_status.to_csv(csv, index=False), "column status: empty in "
                                                                     "row 2"),
                        (lambda: csv.write_bytes(b"\x00\xff" * 40 + b"\n"), "")):
        write()
        with pytest.raises(io.ArtifactError, match=f"^{csv}: {what}"):
            tables.read_table(csv, "sweep")
    csv.write_bytes(good)
    shutil.copy(csv, tmp_path / "other.csv")
    shutil.copy(csv.with_suffix(".meta.json"), tmp_path / "other.meta.json")
    with pytest.raises(io.ArtifactError, match=r"other\.meta\.json: csv: 'sweep\.csv', not"):
        tables.read_table(tmp_path / "other.csv")


def test_the_baselines_note_says_which_steps_failed_from_the_summaries():
    """The note above the baselines table is computed from the runs' own summaries: each run
    with failed steps, its count of its steps, their times and statuses; nothing else."""
    df = pd.DataFrame({"method": ["MPC(1,10)", "unconstrained MPC(1,10)"],
                       "run_id": ["main", "baseline-unconstrained"]})
    summaries = {
        "main": {"status": "completed", "steps": 120, "failed_steps": 0, "failed_at": []},
        "baseline-unconstrained": {"status": "completed", "steps": 120, "failed_steps": 3,
                                   "failed_at": [[80.0, "max_iter"], [81.0, "max_iter"],
                                                 [82.0, "infeasible"]]}}
    note = tables.failures_html(df, summaries, {"process": {"time_unit": "s"}})
    assert ("unconstrained MPC(1,10): 3 of 120 steps, at t = 80, 81 and 82 s (max_iter, "
            "max_iter, infeasible)") in note
    assert "MPC(1,10): 0" not in note and note.count("<li>") == 1
    summaries["baseline-unconstrained"].update(failed_steps=0, failed_at=[])
    assert "No step of these runs failed" in tables.failures_html(df, summaries, {})
