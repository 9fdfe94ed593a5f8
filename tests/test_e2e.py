"""End to end: the whole pipeline on config/quick.yaml in a scratch copy of the workflow.

Checks every stage's artifacts, that a second run has nothing to do (caching) and the HTML
report (its rendering in a browser: tests/test_report_browser.py).
"""

import json
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from study_copy import assert_jobs_served, assert_report_and_captions, run_snakemake

ROOT = Path(__file__).resolve().parent.parent

pytestmark = pytest.mark.e2e


@pytest.fixture(scope="module")
def study(quick_study) -> Path:
    """The session's run of config/quick.yaml (tests/conftest.py)."""
    return quick_study


def _json(path: Path) -> dict:
    return json.loads(path.read_text())


def test_stage1_and_2_artifacts(study):
    certified = _json(study / "results/metrics/tau1_beta0.3.json")
    assert certified["status"] == "optimal" and certified["margin"]["certified"] > 0
    assert certified["config"]["synthesis"]["W_degree"] == 2  # carries its config
    infeasible = _json(study / "results/metrics/tau20_beta0.3.json")
    assert infeasible["status"] != "optimal" and infeasible["reason"]
    ver = _json(study / "results/verification/tau1_beta0.3.json")
    assert ver["status"] != "not_verified"
    assert _json(study / "results/verification/tau20_beta0.3.json")["status"] == "not_verified"
    assert (study / "results/verification/tau1_beta0.3.png").read_bytes()[:4] == b"\x89PNG"


def test_stage3_runs(study):
    from rerun.chunk import RrdReader

    for run in ("main", "baseline-single_timescale", "baseline-unconstrained",
                "baseline-contraction_controller", "scaling/single-k6",
                "sweep/beta0.3_N1-1_tau1-1_N2-1_tau2-10", "scenario-falling/main"):
        folder = study / "results/sims" / run
        summary = _json(folder / "summary.json")
        assert summary["status"] == "completed", run
        assert summary["config"]["run"]["id"] == run
        traj = pd.read_parquet(folder / "trajectory.parquet")
        assert json.loads(traj.attrs["ccmpc_config"])["run"]["id"] == run  # carries its config
        with np.load(folder / "plan.npz", allow_pickle=False) as plan:
            assert json.loads(bytes(plan["config_json"]).decode())["run"]["id"] == run
        assert len(traj) == 41 and {"t", "x1", "x2", "u", "status", "slack"} <= set(traj)
        u = traj["u"].iloc[:-1].to_numpy()
        assert np.all(np.isfinite(u)) and np.all((u >= 0) & (u <= 10))
        paths = {c.entity_path for c in RrdReader(folder / "trajectory.rrd").store().stream()}
        assert "/states/x1" in paths and "/input/u" in paths
    main = _json(study / "results/sims/main/summary.json")
    assert main["solved_fraction"] >= 0.9 and main["audit_fraction"] == 1.0
    # the named falling scenario: its own scenario in every artifact, the pump (nearly) off
    falling = _json(study / "results/sims/scenario-falling/main/summary.json")
    assert falling["config"]["run"]["scenario"] == "falling"
    assert falling["config"]["scenario"]["x0"] == [5.0, 5.0]
    assert falling["config"]["run"]["segments"] == main["config"]["run"]["segments"]
    traj = pd.read_parquet(study / "results/sims/scenario-falling/main/trajectory.parquet")
    assert json.loads(traj.attrs["ccmpc_config"])["scenario"] == falling["config"]["scenario"]
    assert traj["ref_x1"].iloc[0] == 3.75 and traj["ref_x1"].iloc[-1] == 2.5
    assert traj["x1"].iloc[0] == 5.0 and traj["u"].iloc[:5].max() < 0.5  # draining
    assert falling["audit"]["eligible_steps"] > 0
    skipped = _json(study / "results/sims/sweep/beta0.3_N1-1_tau1-1_N2-1_tau2-20/summary.json")
    assert skipped["status"] == "not_run" and "tau20_beta0.3" in skipped["reason"]


def test_stage4_tables_and_figures(study):
    table = pd.read_csv(study / "results/tables/computation_time.csv")
    assert list(table["method"]) == ["MPC(1,10)", "MPC(1)"]
    assert set(table["predicted_steps"]) == {11}
    main = _json(study / "results/sims/main/summary.json")
    assert table["median_s"].iloc[0] == pytest.approx(main["solve_time_s"]["median"])
    sweep = pd.read_csv(study / "results/tables/sweep.csv")
    assert len(sweep) == 2 and set(sweep["status"]) == {"completed", "not_run"}
    scen = pd.read_csv(study / "results/tables/scenarios.csv")
    assert scen["run_id"].tolist() == ["scenario-falling/main", "scenario-priced/main",
                                       "scenario-priced/baseline-short_horizon"]
    falling = _json(study / "results/sims/scenario-falling/main/summary.json")
    row = scen.iloc[0]
    assert row["status"] == "completed" and row["iae"] == pytest.approx(falling["iae"])
    assert row["plan_checked_steps"] == falling["plan_check"]["checked_steps"]
    assert _json(study / "results/tables/scenarios.meta.json")["config"]["scenarios"][
        "falling"]["runs"] == ["main"]
    for name in ("simulation", "distance", "sweep_heatmaps", "solve_time_scaling",
                 "scenario-falling"):
        assert (study / f"results/figures/{name}.png").read_bytes()[:4] == b"\x89PNG"
        assert b"<svg" in (study / f"results/figures/{name}.svg").read_bytes()[:2000]


def test_priced_scenario_and_robustness_runs(study):
    """The priced scenario and robustness through the pipeline: the priced scenario's runs and
    the robustness run, their tables and figures."""
    priced = _json(study / "results/sims/scenario-priced/main/summary.json")
    assert priced["config"]["scenario"]["price"][1] == {"t": 25.0, "p": 5.0}
    assert priced["energy_cost"] > priced["control_energy"]  # the peak is charged at 5
    ee = pd.read_csv(study / "results/tables/equal_effort.csv")
    assert list(ee.columns[:9]) == ["controller", "scenario", "decisions", "lookahead_s",
                                    "energy_cost", "iae", "median_s", "p95_s",
                                    "audit_fraction"]
    row = ee[(ee["scenario"] == "priced") & (ee["controller"] == "short_horizon")].iloc[0]
    assert row["decisions"] == 2 and row["lookahead_s"] == 2.0 and row["status"] == "completed"
    assert ee[(ee["scenario"] == "priced") & (ee["controller"] == "main")].iloc[0][
        "energy_cost"] == pytest.approx(priced["energy_cost"])
    rob = pd.read_csv(study / "results/tables/robustness.csv")
    assert list(rob.columns[:10]) == ["run", "plant", "disturbance", "noise_std", "seed", "iae",
                                      "relaxed_steps", "audit_fraction", "worst_ratio",
                                      "inputs_in_U"]
    r = rob.iloc[0]
    assert r["run"] == "robust-all/main" and r["plant"] == "exact" and bool(r["inputs_in_U"])
    assert r["disturbance"] == "rate [0, -0.05] from t = 25" and r["seed"] == 1
    traj = pd.read_parquet(study / "results/sims/robust-all/main/trajectory.parquet")
    assert {"meas_x1", "meas_x2"} <= set(traj.columns)  # what the controller saw
    assert _json(study / "results/tables/robustness.meta.json")["config"]["robustness"][
        "cases"]["all"]["seed"] == 1
    for name in ("equal_effort", "scenario_sweep", "scenario-priced"):
        assert (study / f"results/figures/{name}.png").read_bytes()[:4] == b"\x89PNG"


def test_the_margin_makes_the_plant_contract(study):
    """The model-error margin through the pipeline: the metric carries its certified bound,
    verification re-checks it on fresh plant samples (never exceeded), and on the exact plant
    the main MPC with the margin contracts on every eligible step, where without it the
    model's active constraint fails on the plant; the robustness table pairs the two."""
    metric = _json(study / "results/metrics/tau1_beta0.35.json")
    assert metric["model_error"]["gamma_x_max"] > 0 and metric["model_error"]["plant"][
        "discretisation"] == "exact"
    ver = _json(study / "results/verification/tau1_beta0.35.json")["model_error"]
    assert ver["checked"] > 50 and ver["exceeded"] == 0 and ver["worst_ratio"] <= 1.0
    on = _json(study / "results/sims/robust-exact_margin/main/summary.json")
    off = _json(study / "results/sims/robust-exact/main/summary.json")
    assert on["margin"]["enabled"] and not off["margin"]["enabled"]
    assert on["config"]["run"]["metric_files"][0].endswith("tau1_beta0.35.json")
    a = on["audit"]
    assert a["eligible_steps"] >= 20 and a["held_steps"] == a["eligible_steps"]
    assert off["audit"]["held_steps"] < off["audit"]["eligible_steps"]
    rob = pd.read_csv(study / "results/tables/robustness.csv").set_index("run")
    row = rob.loc["robust-exact_margin/main"]
    assert bool(row["margin"]) and row["no_margin_run"] == "robust-exact/main"
    assert row["energy_cost_vs_no_margin"] == pytest.approx(
        on["energy_cost"] / off["energy_cost"])


def test_second_run_does_nothing(study):
    proc = run_snakemake(study, "-n", "--cores", "2", "--configfile", "config/quick.yaml",
                         timeout=300)
    assert proc.returncode == 0
    assert "Nothing to be done" in proc.stdout + proc.stderr


def test_the_jobs_ran_in_children_of_the_job_server(study):
    assert_jobs_served(study)


def test_report_is_built(study):
    """``snakemake --report`` ran after the study (tests/conftest.py's ``quick_study``); its
    rendering in a browser is tests/test_report_browser.py's ``test_report_from_env``."""
    report = study / "reports/report.html"
    assert report.stat().st_size > 100_000
    assert b"<script id=\"results\">" in report.read_bytes()


def test_malformed_artifact_fails_with_one_line_naming_the_file(tmp_path):
    work = tmp_path / "bad"
    work.mkdir()
    shutil.copy(ROOT / "Snakefile", work / "Snakefile")
    for folder in ("workflow", "config"):
        shutil.copytree(ROOT / folder, work / folder, ignore=shutil.ignore_patterns("__pycache__"))
    bad = work / "results/metrics/tau1_beta0.3.json"
    bad.parent.mkdir(parents=True)
    bad.write_text('{"schema_version": 1, "status": "optimal", "tau": "one"}')
    proc = run_snakemake(work, "results/verification/tau1_beta0.3.json", "--cores", "1",
                         "--configfile", "config/quick.yaml", "--allowed-rules", "verify_metric",
                         timeout=300)
    out = proc.stdout + proc.stderr
    assert proc.returncode != 0
    lines = [ln for ln in out.splitlines() if ln.startswith("verify_metric: ")]
    assert len(lines) == 1 and "tau1_beta0.3.json" in lines[0], out[-2000:]
    assert "Traceback" not in out


# ---- a second process through the same pipeline, in the same checkout ------------------------
def _digests(folder: Path) -> dict[str, bytes]:
    import hashlib

    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).digest()
            for p in sorted(folder.rglob("*")) if p.is_file() and p.suffix in (".json", ".csv")}


@pytest.fixture(scope="module")
def quadtank_study(study) -> Path:
    """config/quadtank_quick.yaml (4 states, 2 pumps) run in the tank study's own checkout: it
    writes under studies/quadtank_quick/ and leaves the tank study's artifacts untouched."""
    before = _digests(study / "results")
    proc = run_snakemake(study, "--cores", "2", "--configfile", "config/quadtank_quick.yaml")
    assert proc.returncode == 0, proc.stderr[-4000:]
    assert _digests(study / "results") == before
    return study / "studies" / "quadtank_quick"


def test_quadtank_study_end_to_end(quadtank_study):
    """n = 4 and m = 2 through every stage: constant-W metrics certified and verified on the
    true model with the search over the 2-D input box, the closed loops with both pumps in U,
    per-input columns, the audit, the margin on the exact plant, the tables and figures."""
    res = quadtank_study / "results"
    for name in ("tau5_beta0.1", "tau20_beta0.1"):
        metric = _json(res / f"metrics/{name}.json")
        assert metric["status"] == "optimal" and metric["model"]["name"] == "quadtank"
        assert metric["degrees"]["W"] == 0 and metric["dimensions"] == {"n": 4, "m": 2}
        ver = _json(res / f"verification/{name}.json")
        assert ver["status"] == "completed" and ver["verdict"]["lmi_holds"]
        feas = ver["feasibility"]
        assert feas["grid_check"]["max_improvement"] <= 1e-3 * max(1.0, feas["worst_margin"])
        pairs = pd.read_csv(res / f"verification/{name}_pairs.csv")
        assert {"u_min1", "u_min2", "x4", "xs4", "x_next4"} <= set(pairs.columns)
        # the JSON's fraction against the pairs CSV's own 0/1 column: a count ratio, exact
        assert feas["n_pairs"] == len(pairs) == 40 and set(pairs["feasible"]) <= {0, 1}
        assert feas["fraction_feasible"] == int(pairs["feasible"].sum()) / len(pairs)
    main = _json(res / "sims/main/summary.json")
    assert main["solved_fraction"] >= 0.99 and main["audit_fraction"] == 1.0
    assert main["inputs_in_U"]  # (150 s per target is too short for 1 %: the full study has 600 s)
    traj = pd.read_parquet(res / "sims/main/trajectory.parquet")
    assert {"x1", "x2", "x3", "x4", "ref_x3", "ref_x4", "u1", "u2"} <= set(traj)
    # h3, h4 of the last target completed on the equilibrium manifold from (h1, h2) = (10, 14)
    from ccmpc.processes.quadtank import QuadTank

    done = QuadTank().complete_target([10.0, 14.0, None, None])
    assert traj[["ref_x3", "ref_x4"]].iloc[-1].to_numpy() == pytest.approx(done[2:], rel=1e-9)
    for run in ("baseline-single_timescale", "baseline-short_horizon",
                "baseline-contraction_controller", "baseline-unconstrained"):
        s = _json(res / f"sims/{run}/summary.json")
        assert s["status"] == "completed" and s["inputs_in_U"], run
    on = _json(res / "sims/robust-exact_margin/main/summary.json")
    a = on["audit"]  # every eligible step contracts on the plant, and most steps are eligible
    # (58 of 59 moving steps when this was written): a bound that cannot hold vacuously
    assert on["margin"]["enabled"] and a["held_steps"] == a["eligible_steps"] >= 40
    assert a["eligible_fraction"] >= 0.8
    table = pd.read_csv(res / "tables/computation_time.csv")
    assert len(table) == 2 and set(table["predicted_steps"]) == {9}
    for name in ("simulation", "distance", "sweep_heatmaps", "solve_time_scaling"):
        assert (res / f"figures/{name}.png").read_bytes()[:4] == b"\x89PNG"
    assert (res / "sims/main/trajectory.rrd").stat().st_size > 10_000


def test_the_quadtank_report_and_every_number_of_its_captions(quadtank_study):
    assert_report_and_captions(quadtank_study.parent.parent, "config/quadtank_quick.yaml",
                               quadtank_study)
