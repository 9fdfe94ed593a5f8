"""Stage-4 tables on a synthetic study: Table I, sweep, baselines, solve-time scaling."""

import math

import numpy as np
import pandas as pd
import pytest
from report_browser import build_synthetic_tables

from ccmpc import config as cc
from ccmpc import io, tables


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
    cfg = dict(study["cfg"], baselines=["unconstrained"], scaling={"k_hat": [11, 31]})
    ctx = tables.study_context(cfg)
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
    points = cc.sweep_points(study["cfg"])
    assert len(df) == len(points) == 8
    assert df["run_id"].tolist() == [f"sweep/{p['id']}" for p in points]
    assert set(map(tuple, df[["beta", "N2", "tau2"]].to_numpy().tolist())) == {
        (b, n, t) for b in (0.3, 0.5) for n in (1, 3) for t in (5.0, 10.0)}
    np.testing.assert_array_equal(df["predicted_steps"], df["N1"] * df["tau1"]
                                  + df["N2"] * df["tau2"])
    assert list(df.columns[:18]) == [
        "beta", "N1", "N2", "tau1", "tau2", "predicted_steps", "synthesis_status",
        "verification_feasible_fraction", "iae", "iae_x1", "iae_x2", "control_energy",
        "economic_cost", "mean_s", "median_s", "p95_s", "solved_fraction", "audit_fraction"]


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
    ver = {tau: io.read_json(study["root"] / cc.metric_file(tau, row["beta"]).replace(
        "metrics", "verification"))["feasibility"]["fraction_feasible"]
        for tau in (row["tau1"], row["tau2"])}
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
        assert row["iae_vs_main"] == pytest.approx(summ["iae"]
                                                   / study["summaries"]["main"]["iae"])
    assert df.loc[0, "iae_vs_main"] == 1.0
    # the contraction controller solves no NLP: its solved fraction is undefined, not 0
    assert pd.isna(df.loc[3, "solved_fraction"]) and df.loc[0, "solved_fraction"] == 1.0
    assert df["method"].tolist()[:3] == ["MPC(1,10)", "MPC(1)", "unconstrained MPC(1,10)"]


def test_scaling_table_series(study):
    df = study["built"]["solve_time_scaling"]
    multi = df[df["series"] == "multi-timescale"]
    single = df[df["series"] == "single-timescale"]
    # multi-timescale: the sweep points at the main beta (0.3), which include the main MPC
    assert sorted(multi["predicted_steps"]) == [6, 11, 16, 31]
    assert (multi["beta"] == 0.3).all() and "main" not in multi["run_id"].tolist()
    assert sorted(single["run_id"]) == ["baseline-single_timescale", "scaling/single-k11",
                                        "scaling/single-k6"]
    assert sorted(single["predicted_steps"]) == [6, 11, 31]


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
    assert tables.verification_fraction(
        {"status": "completed", "lmi": {"fraction_pd": 0.5},
         "feasibility": {"fraction_feasible": 0.75, "controller": {"fraction_feasible": 0.1}}}
    ) == 0.75
    assert math.isnan(tables.verification_fraction({"status": "not_verified"}))
    assert math.isnan(tables.verification_fraction(None))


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
    """Summaries as ccmpc.simulate writes them now: ``iae_per_state`` and ``economic_cost``."""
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
    cctx = tables.study_context(cstr_config(study["cfg"]))
    assert cctx["process"]["model"] == "cstr" and cctx["process"]["time_unit"] == "min"
    assert cctx["labels"]["iae_unit"] == "mixed units: c_A mol/L min + T K min"
    assert cctx["labels"]["input_bounds"] == "T_c in [280, 320] K"


def test_tank_descriptions_and_headers_keep_their_units(study, tmp_path):
    desc = tables.column_descriptions(study["ctx"])
    assert desc["iae"].endswith("[cm s]") and "x1, x2" in desc["iae"]
    assert desc["control_energy"] == "sum u^2 tau_Delta over the scenario [V² s]"
    assert desc["tau2"].endswith("[s]") and desc["iae_x2"].endswith("[cm s]")
    assert "equal to control_energy" in desc["economic_cost"]
    assert study["built"]["computation_time"]["segments"].tolist()[0] == "1x1s + 3x10s"
    page = tables.to_html("baselines", study["built"]["baselines"], context=study["ctx"])
    assert "IAE [cm s]" in page and "energy [V² s]" in page
    assert "economic cost" not in page and "iae_x1" not in page  # same as control_energy


def test_cstr_tables_take_names_and_units_from_the_process(study, tmp_path):
    ctx = tables.study_context(cstr_config(study["cfg"]))
    summaries = with_state_iae(study["summaries"])
    paths = study["paths"]
    df = tables.baselines_table(ctx, summaries)
    main = summaries["main"]
    assert df.loc[0, "iae_x1"] == main["iae_per_state"][0]
    assert df.loc[0, "iae_x2"] == main["iae_per_state"][1]
    assert df.loc[0, "economic_cost"] == main["economic_cost"]
    ct = tables.computation_time_table(ctx, summaries)
    assert ct["segments"].tolist()[0] == "1x1min + 3x10min"
    sweep = tables.sweep_table(ctx, summaries, tables.load_json_files(paths["metrics"]),
                               tables.load_json_files(paths["verifications"]))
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
    page = tables.to_html("sweep", sweep, context=ctx)
    assert "tau2 [min]" in page and "IAE c_A [mol/L min]" in page
    head = tables.headline_html({"computation_time": ct, "baselines": df}, ctx)
    assert "IAE (Σ, mixed units)" in head and "energy [K² min]" in head


def test_process_helpers():
    proc = tables.generic_process(3, 2)
    assert tables.state_columns(proc) == ["x1", "x2", "x3"]
    assert tables.input_columns(proc) == ["u1", "u2"] and tables.input_columns(1) == ["u"]
    assert tables.iae_unit(proc) == "" and tables.time_unit(proc) == ""
    assert tables.symbol("x1") == "x₁" and tables.symbol("c_A") == "c_A"
    assert tables.symbol("T_c") == "T_c" and tables.symbol("x_12") == "x₁₂"
    assert tables.process_of({"bounds": {"x": [[0, 1]], "u": [[0, 1]]}})["n"] == 1
