"""Every bad input file of stages 2-4 stops the job that reads it with one line naming the file
(and the field), no traceback, and nothing under ``results/`` changes.

A scratch copy of the session's quick study (tests/conftest.py ``quick_study``) is corrupted one
file at a time: metric JSONs (their ``model_error`` block too) read by ``verify_metric`` and
``simulate_closed_loop``; run summaries, trajectories, metrics and verifications read by
``tabulate`` and the figure rules; the tables and sidecars the table figures read. Each case
runs the real job (its rule's input, output, params and log from the study's DAG) in-process as
Snakemake runs its script (tests/artifact_fuzz.py), after removing the job's outputs as
Snakemake does; one case per stage also runs through ``snakemake --cores 2``.
"""

from __future__ import annotations

import math
import os
import shutil
from dataclasses import dataclass
from pathlib import Path

import pytest
from artifact_fuzz import (
    Digests,
    chopped,
    copied_from,
    csv_cells,
    csv_edit,
    drop_column,
    empty,
    find_job,
    full_digests,
    garbage,
    json_edit,
    parquet_as_csv,
    parquet_edit,
    replaced,
    run_job,
    set_cell,
    study_jobs,
    text,
    truncated,
    without,
)
from artifact_fuzz import at as set_at
from study_copy import QUICK, run_snakemake

pytestmark = pytest.mark.e2e

NAN = math.nan
SWEEP10 = "sweep/beta0.3_N1-1_tau1-1_N2-1_tau2-10"
SWEEP20 = "sweep/beta0.3_N1-1_tau1-1_N2-1_tau2-20"


def sim(run: str, what: str = "summary") -> str:
    return f"results/sims/{run}/{'trajectory.parquet' if what == 'trajectory' else 'summary.json'}"


def metric(tau: str, beta: str) -> str:
    return f"results/metrics/tau{tau}_beta{beta}.json"


def verification(tau: str, beta: str) -> str:
    return f"results/verification/tau{tau}_beta{beta}.json"


def table(name: str, ext: str = "csv") -> str:
    return f"results/tables/{name}.{ext}"


@dataclass(frozen=True)
class Case:
    """One corrupted file and the job that reads it: ``output`` names the job among its
    rule's; ``field``: what the line must also name (any one of a tuple); ``names``: the file the
    line names, when not the corrupted one; ``missing``: the file removed instead."""

    id: str
    rule: str
    output: str | None
    target: str
    corrupt: object = None
    field: str | tuple[str, ...] | None = None
    names: str | None = None
    missing: bool = False

    @property
    def stage(self) -> int:
        return {"verify_metric": 2, "simulate_closed_loop": 3}.get(self.rule, 4)


# ---- the corruptions of a certified metric artifact (stage 1's JSON) ---------------------------
def _swap(path: str, i: int, j: int):
    def edit(doc):
        for k in path.split("."):
            doc = doc[k]
        doc[i], doc[j] = doc[j], doc[i]
    return edit


def _asymmetric(doc):
    doc["W"]["terms"][0]["coefficient"][0][1] += 1.0


def _longer_exponent(doc):
    doc["L"]["terms"][0]["exponent"].append(0)


def _m_lo_above_m_hi(doc):
    doc["m_lo"] = 2.0 * doc["m_hi"]


def _me(key: str, value):
    return set_at(f"model_error.{key}", value)


def _me_cell(key: str, value):
    return set_at(f"model_error.{key}.0", value)


def _gamma_u_null(doc):
    doc["model_error"]["gamma_u"] = [None] * len(doc["model_error"]["gamma_u"])


def _half(key: str):
    def edit(doc):
        values = doc["model_error"][key]
        doc["model_error"][key] = values[:len(values) // 2]
    return edit


def _hi_below_lo(doc):
    me = doc["model_error"]
    me["G_lo"][0], me["G_hi"][0] = me["G_hi"][0], me["G_lo"][0]
    me["G_lo"][0][0] += 1.0  # strictly below, whatever the cell's width


EYE3 = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]

METRIC_CORRUPTIONS = [
    # (name, corruption, field the line must name)
    ("empty", empty, None),
    ("truncated-half", truncated(0.5), None),
    ("truncated-end", chopped(3), None),
    ("garbage", garbage(1, 4096), None),
    ("not-utf8", replaced(b'"status": "optimal"', b'"status": "optim\xe9l"'), None),
    ("nan-literal", json_edit(set_at("m_hi", NAN)), None),
    ("top-level-list", json_edit(lambda d: [d]), None),
    ("schema-version-missing", json_edit(without("schema_version")), "schema_version"),
    ("schema-version-old", json_edit(set_at("schema_version", 1)), "schema_version"),
    ("tau-wrong", json_edit(set_at("tau", 5.0)), "tau"),
    ("beta-wrong", json_edit(set_at("beta", 0.5)), "beta"),
    ("beta-above-1", json_edit(set_at("beta", 1.5)), "beta"),
    ("tau-string", json_edit(set_at("tau", "10")), "tau"),
    ("tau-null", json_edit(set_at("tau", None)), "tau"),
    ("tau-bool", json_edit(set_at("tau", True)), "tau"),
    ("status-missing", json_edit(without("status")), "status"),
    ("status-number", json_edit(set_at("status", 1)), "status"),
    ("certified-contradicts-status", json_edit(set_at("certified", False)), "certified"),
    ("n-wrong", json_edit(set_at("dimensions.n", 3)), ("dimensions", "region.x")),
    ("m-wrong", json_edit(set_at("dimensions.m", 2)), ("dimensions", "L.terms")),
    ("n-zero", json_edit(set_at("dimensions.n", 0)), "dimensions"),
    ("dimensions-missing", json_edit(without("dimensions")), "dimensions"),
    ("region-one-interval", json_edit(set_at("region.x", [[0.5, 10.0]])), "region.x"),
    ("region-reversed", json_edit(set_at("region.x.0", [10.0, 0.5])), "region.x"),
    ("margin-missing", json_edit(without("margin")), "margin"),
    ("margin-text", json_edit(set_at("margin.imposed", "small")), "imposed"),
    ("m_lo-null", json_edit(set_at("m_lo", None)), "m_lo"),
    ("m_lo-above-m_hi", json_edit(_m_lo_above_m_hi), "m_lo"),
    ("W-null", json_edit(set_at("W", None)), "W"),
    ("W-variables-out-of-range", json_edit(set_at("W.variables", [5])), "W.variables"),
    ("W-terms-empty", json_edit(set_at("W.terms", [])), "W.terms"),
    ("W-coefficient-3x3", json_edit(set_at("W.terms.0.coefficient", EYE3)),
     "W.terms[0].coefficient"),
    ("W-coefficient-null", json_edit(set_at("W.terms.0.coefficient.0.0", None)),
     "W.terms[0].coefficient"),
    ("W-asymmetric", json_edit(_asymmetric), "W.terms"),
    ("W-exponent-negative", json_edit(set_at("W.terms.1.exponent", [-1])), "exponent"),
    ("L-map-unknown", json_edit(set_at("L.coordinates.0.map", "log")), "map"),
    ("L-scale-zero", json_edit(set_at("L.coordinates.0.scale", 0.0)), "scale"),
    ("L-state-out-of-range", json_edit(set_at("L.coordinates.0.state", 7)), "state"),
    ("L-exponent-length", json_edit(_longer_exponent), "exponent"),
    ("L-coefficient-text", json_edit(set_at("L.terms.0.coefficient", "abc")), "coefficient"),
    # its certified one-step model-error bound (ccmpc.synthesis.model_error)
    ("model_error-list", json_edit(set_at("model_error", [])), "model_error"),
    ("model_error-text", json_edit(set_at("model_error", "abc")), "model_error"),
    ("gamma_x-missing", json_edit(without("model_error.gamma_x")), "model_error.gamma_x"),
    ("gamma_x-nan", json_edit(_me_cell("gamma_x", "nan")), "gamma_x"),
    ("gamma_x-negative", json_edit(_me_cell("gamma_x", -1.0)), "gamma_x"),
    ("gamma_x-text", json_edit(_me_cell("gamma_x", "abc")), "gamma_x"),
    ("gamma_x-half", json_edit(_half("gamma_x")), "gamma_x"),
    ("gamma_u-null-everywhere", json_edit(_gamma_u_null), "gamma_u"),
    ("gamma_u-two-inputs", json_edit(_me_cell("gamma_u", [0.1, 0.2])), "gamma_u"),
    ("gamma_u-negative", json_edit(_me_cell("gamma_u", [-0.1])), "gamma_u"),
    ("cells-one-state", json_edit(_me("cells", [24])), ("cells", "gamma_x")),
    ("cells-zero", json_edit(_me("cells", [0, 24])), ("cells", "gamma_x")),
    ("model_error-region-shape", json_edit(_me("region", [[0.5, 10.0]])), "region"),
    ("model_error-tau-wrong", json_edit(_me("tau", 5.0)), "model_error.tau"),
    ("model_error-tau-missing", json_edit(without("model_error.tau")), "model_error.tau"),
    ("G-hi-below-lo", json_edit(_hi_below_lo), "G_lo/G_hi"),
    ("disturbance_scale-negative", json_edit(_me("disturbance_scale", [-1.0, 4.75])),
     "disturbance_scale"),
    ("disturbance_scale-length", json_edit(_me("disturbance_scale", [4.75])),
     "disturbance_scale"),
    ("disturbance_gain-null", json_edit(_me("disturbance_gain", None)), "disturbance_gain"),
    ("w_states-out-of-range", json_edit(_me("w_states", [3])), "w_states"),
    ("kappa-negative", json_edit(set_at("model_error.kappa.0.0", -1.0)), "kappa"),
    ("lipschitz_factor-nan", json_edit(_me("lipschitz_factor", "nan")), "lipschitz_factor"),
    ("error_abs-missing", json_edit(without("model_error.error_abs")), "error_abs"),
    ("h_u-text", json_edit(_me_cell("h_u", "x")), "h_u"),
    ("G_u_lo-ragged", json_edit(set_at("model_error.G_u_lo.0.0", [0.0])), "G_u_lo"),
]


def _metric_cases(prefix: str, rule: str, output: str, target: str, other: str):
    cases = [Case(f"{prefix}-{name}", rule, output, target, corrupt, field)
             for name, corrupt, field in METRIC_CORRUPTIONS]
    # a metric of another (tau, beta) in this one's place
    cases.append(Case(f"{prefix}-another-metric", rule, output, target, copied_from(other),
                      ("tau", "beta")))
    cases.append(Case(f"{prefix}-missing", rule, output, target, missing=True))
    return cases


# stage 2: the verification of tau = 10, beta = 0.3 and of the uncertified tau = 20
STAGE2 = _metric_cases("s2", "verify_metric", verification("10", "0.3"), metric("10", "0.3"),
                       metric("1", "0.3")) + [
    Case(f"s2-uncertified-{name}", "verify_metric", verification("20", "0.3"),
         metric("20", "0.3"), corrupt, field)
    for name, corrupt, field in [
        ("truncated", truncated(0.5), None),
        ("tau-wrong", json_edit(set_at("tau", 10.0)), "tau"),
        ("status-missing", json_edit(without("status")), "status"),
        ("n-wrong", json_edit(set_at("dimensions.n", 1)), ("dimensions", "region.x")),
        ("certified-contradicts-status", json_edit(set_at("certified", True)), "certified"),
    ]]

# stage 3: the main run (metrics tau = 1 and 10, beta = 0.3), the margin run (its metric_beta
# 0.35) and the sweep point without a certificate (tau2 = 20)
STAGE3 = _metric_cases("s3", "simulate_closed_loop", sim("main"), metric("1", "0.3"),
                       metric("1", "0.35")) + [
    Case("s3-margin-beta-wrong", "simulate_closed_loop", sim("robust-exact_margin/main"),
         metric("1", "0.35"), json_edit(set_at("beta", 0.3)), "beta"),
    Case("s3-margin-gamma_u-null-everywhere", "simulate_closed_loop",
         sim("robust-exact_margin/main"), metric("1", "0.35"), json_edit(_gamma_u_null),
         "gamma_u"),
    Case("s3-uncertified-truncated", "simulate_closed_loop", sim(SWEEP20), metric("20", "0.3"),
         truncated(0.5)),
    Case("s3-uncertified-tau-wrong", "simulate_closed_loop", sim(SWEEP20), metric("20", "0.3"),
         json_edit(set_at("tau", 10.0)), "tau"),
    Case("s3-uncertified-m-wrong", "simulate_closed_loop", sim(SWEEP20), metric("20", "0.3"),
         json_edit(set_at("dimensions.m", 2)), ("dimensions", "L.terms")),
]


# ---- stage 4: summaries, trajectories, metrics, verifications, tables and sidecars -------------
SUMMARY_CORRUPTIONS = [
    ("empty", empty, None),
    ("truncated-half", truncated(0.5), None),
    ("truncated-end", chopped(3), None),
    ("garbage", garbage(2), None),
    ("not-utf8", replaced(b'"controller": "mpc"', b'"controller": "mp\xff"'), None),
    ("nan-literal", json_edit(set_at("iae", NAN)), None),
    ("top-level-list", json_edit(lambda d: [d]), None),
    ("run_id-missing", json_edit(without("run_id")), "run_id"),
    ("run_id-wrong", json_edit(set_at("run_id", "main")), "run_id"),
    ("config-run-id-wrong", json_edit(set_at("config.run.id", "main")), "config.run.id"),
    ("status-missing", json_edit(without("status")), "status"),
    ("status-number", json_edit(set_at("status", 3)), "status"),
    ("controller-missing", json_edit(without("controller")), "controller"),
    ("config-list", json_edit(set_at("config", [])), "config"),
    ("steps-missing", json_edit(without("steps")), "steps"),
    ("steps-negative", json_edit(set_at("steps", -1)), "steps"),
    ("steps-text", json_edit(set_at("steps", "40")), "steps"),
    ("solve_time_s-missing", json_edit(without("solve_time_s")), "solve_time_s"),
    ("solve_time-text", json_edit(set_at("solve_time_s.median", "fast")),
     "solve_time_s.median"),
    ("iae-text", json_edit(set_at("iae", "abc")), "iae"),
    ("solved_fraction-missing", json_edit(without("solved_fraction")), "solved_fraction"),
    ("solved_fraction-above-1", json_edit(set_at("solved_fraction", 1.5)), "solved_fraction"),
    ("status-unknown", json_edit(set_at("status", "finished")), "status"),
    ("steps-fractional", json_edit(set_at("steps", 40.5)), "steps"),
]

TRAJECTORY_CORRUPTIONS = [
    ("empty", empty, None),
    ("truncated-half", truncated(0.5), None),
    ("truncated-end", chopped(1), None),
    ("garbage", garbage(3), None),
    ("json-text", text('{"t": [0, 1]}\n'), None),
    ("csv-text", parquet_as_csv, None),
    ("x2-missing", parquet_edit(lambda df: df.drop(columns=["x2"])), "column x2"),
    ("u-missing", parquet_edit(lambda df: df.drop(columns=["u"])), "column u"),
    ("t-missing", parquet_edit(lambda df: df.drop(columns=["t"])), "column t"),
    ("distance-missing", parquet_edit(lambda df: df.drop(columns=["distance"])),
     "column distance"),
    ("x1-renamed", parquet_edit(lambda df: df.rename(columns={"x1": "X1"})), "column x1"),
    ("last-row-missing", parquet_edit(lambda df: df.iloc[:-1]), "rows"),
    ("row-repeated", parquet_edit(lambda df: df.iloc[[0, *range(len(df))]]), "rows"),
    ("no-rows", parquet_edit(lambda df: df.iloc[:0]), "rows"),
    ("x1-nan", parquet_edit(lambda df: df.assign(x1=df["x1"].where(df.index != 5, NAN))),
     "column x1"),
    ("ref_x2-inf", parquet_edit(
        lambda df: df.assign(ref_x2=df["ref_x2"].where(df.index != 7, math.inf))),
     "column ref_x2"),
    ("t-nan", parquet_edit(lambda df: df.assign(t=df["t"].where(df.index != 3, NAN))),
     "column t"),
    ("t-repeated", parquet_edit(lambda df: df.assign(t=df["t"].where(df.index != 3, 1.0))),
     "column t"),
    ("x1-text", parquet_edit(lambda df: df.assign(
        x1=df["x1"].astype(str).where(df.index != 4, "high"))), "column x1"),
]


def _wrong_run_attrs(df):
    import json

    config = json.loads(df.attrs["ccmpc_config"])
    config["run"]["id"] = "main"
    df.attrs["ccmpc_config"] = json.dumps(config)


def _bad_attrs(df):
    df.attrs["ccmpc_config"] = "{not json"


SIDECAR_CORRUPTIONS = [
    ("sidecar-missing", None, None),
    ("sidecar-empty", empty, None),
    ("sidecar-truncated", truncated(0.5), None),
    ("sidecar-garbage", garbage(4, 512), None),
    ("sidecar-rows-wrong", json_edit(set_at("rows", 5)), "rows"),  # the line names the CSV
    ("sidecar-rows-text", json_edit(set_at("rows", "2")), "rows"),
    ("sidecar-columns-missing", json_edit(without("columns")), "columns"),
    ("sidecar-columns-list", json_edit(lambda d: d.update(columns=list(d["columns"]))),
     "columns"),
    ("sidecar-names-another-csv", json_edit(set_at("csv", "baselines.csv")), "csv"),
    ("sidecar-names-another-table", json_edit(set_at("table", "baselines")), "table"),
]


def _swap_columns(rows):
    for r in rows:
        r[0], r[1] = r[1], r[0]


def _extra_column(rows):
    rows[0].append("extra")
    for r in rows[1:]:
        r.append("1")


CSV_CORRUPTIONS = [
    ("empty", empty, None),
    ("last-line-missing", csv_edit(lambda lines: lines[:-1]), "rows"),
    ("truncated-mid-line", chopped(7), None),
    ("garbage", garbage(5), None),
    ("not-utf8", replaced(b"completed", b"compl\xe9ted"), None),
    ("header-only", csv_edit(lambda lines: lines[:1]), "rows"),
    ("row-repeated", csv_edit(lambda lines: lines + lines[-1:]), "rows"),
    ("column-missing", csv_cells(drop_column("iae")), "column iae"),
    ("column-renamed", csv_cells(lambda rows: rows[0].__setitem__(1, "n1")), "column"),
    ("columns-swapped", csv_cells(_swap_columns), "column"),
    ("column-extra", csv_cells(_extra_column), "column extra"),
    ("status-empty", csv_cells(set_cell("status", 0, "")), "column status"),
    ("run_id-empty", csv_cells(set_cell("run_id", 1, "")), "column run_id"),
    ("beta-text", csv_cells(set_cell("beta", 0, "high")), "column beta"),
    ("iae-text", csv_cells(set_cell("iae", 0, "low")), "column iae"),
]


def _csv_cases(prefix: str, rule: str, name: str, corruptions) -> list[Case]:
    out = []
    for cname, corrupt, field in corruptions:
        if cname.startswith("sidecar"):
            names = table(name) if cname == "sidecar-rows-wrong" else None
            out.append(Case(f"{prefix}-{cname}", rule, None, table(name, "meta.json"), corrupt,
                            field, names=names, missing=corrupt is None))
        else:
            out.append(Case(f"{prefix}-{cname}", rule, None, table(name), corrupt, field))
    return out


STAGE4 = (
    # every run's summary is read by tabulate: a baseline's and a sweep point's
    [Case(f"s4-tabulate-baseline-summary-{name}", "tabulate", None,
          sim("baseline-single_timescale"), corrupt, field)
     for name, corrupt, field in SUMMARY_CORRUPTIONS]
    + [Case(f"s4-tabulate-sweep-summary-{name}", "tabulate", None, sim(SWEEP10), corrupt, field)
       for name, corrupt, field in SUMMARY_CORRUPTIONS[:10]]
    + [
        Case("s4-tabulate-sweep-summary-of-another-run", "tabulate", None, sim(SWEEP10),
             copied_from(sim("main")), "run_id"),
        Case("s4-tabulate-uncertified-sweep-summary-truncated", "tabulate", None, sim(SWEEP20),
             chopped(2)),
        Case("s4-tabulate-uncertified-sweep-summary-run_id-wrong", "tabulate", None,
             sim(SWEEP20), json_edit(set_at("run_id", SWEEP10)), "run_id"),
    ]
    # the metrics and verifications tabulate reads
    + [Case(f"s4-tabulate-metric-{name}", "tabulate", None, metric("10", "0.3"), corrupt, field)
       for name, corrupt, field in [
           ("truncated", truncated(0.5), None),
           ("garbage", garbage(6, 1000), None),
           ("tau-wrong", json_edit(set_at("tau", 1.0)), "tau, beta"),
           ("status-missing", json_edit(without("status")), "status"),
           ("beta-null", json_edit(set_at("beta", None)), "beta"),
       ]]
    + [Case(f"s4-tabulate-verification-{name}", "tabulate", None, verification("10", "0.3"),
            corrupt, field)
       for name, corrupt, field in [
           ("empty", empty, None),
           ("truncated", truncated(0.5), None),
           ("garbage", garbage(7, 800), None),
           ("nan-literal", json_edit(set_at("feasibility.fraction_feasible", NAN)), None),
           ("tau-wrong", json_edit(set_at("tau", 1.0)), "tau, beta"),
           ("beta-wrong", json_edit(set_at("beta", 0.35)), "tau, beta"),
           ("tau-text", json_edit(set_at("tau", "10")), "tau"),
           ("status-missing", json_edit(without("status")), "status"),
           ("feasibility-missing", json_edit(without("feasibility")), "feasibility"),
           ("feasibility-list", json_edit(set_at("feasibility", [])), "feasibility"),
           ("status-unknown", json_edit(set_at("status", "done")), "status"),
           ("fraction-above-1", json_edit(set_at("feasibility.fraction_feasible", 1.5)),
            "feasibility.fraction_feasible"),
           ("fraction-negative", json_edit(set_at("feasibility.fraction_feasible", -0.1)),
            "feasibility.fraction_feasible"),
           ("fraction-text", json_edit(set_at("feasibility.fraction_feasible", "all")),
            "feasibility.fraction_feasible"),
       ]]
    + [Case("s4-tabulate-verification-of-another-metric", "tabulate", None,
            verification("10", "0.3"), copied_from(verification("1", "0.3")), "tau, beta")]
    # the trajectories and summaries the simulation figures read
    + [Case(f"s4-plot_simulation-trajectory-{name}", "plot_simulation", None,
            sim("baseline-single_timescale", "trajectory"), corrupt, field)
       for name, corrupt, field in TRAJECTORY_CORRUPTIONS]
    + [
        Case("s4-plot_simulation-trajectory-run-id-wrong", "plot_simulation", None,
             sim("baseline-single_timescale", "trajectory"), parquet_edit(_wrong_run_attrs),
             "run.id"),
        Case("s4-plot_simulation-trajectory-metadata-not-json", "plot_simulation", None,
             sim("baseline-single_timescale", "trajectory"), parquet_edit(_bad_attrs),
             "ccmpc_config"),
        Case("s4-plot_simulation-trajectory-of-another-run", "plot_simulation", None,
             sim("baseline-single_timescale", "trajectory"),
             copied_from(sim("baseline-short_horizon", "trajectory")), "run.id"),
        Case("s4-plot_simulation-trajectory-missing", "plot_simulation", None,
             sim("baseline-single_timescale", "trajectory"), missing=True),
        Case("s4-plot_simulation-summary-truncated", "plot_simulation", None,
             sim("baseline-short_horizon"), truncated(0.5)),
        Case("s4-plot_simulation-summary-run_id-wrong", "plot_simulation", None,
             sim("baseline-short_horizon"), json_edit(set_at("run_id", "main")), "run_id"),
        # one step more than the trajectory has rows: the trajectory's row count is wrong
        Case("s4-plot_simulation-summary-steps-more", "plot_simulation", None,
             sim("baseline-short_horizon"), json_edit(set_at("steps", 41)), "rows",
             names=sim("baseline-short_horizon", "trajectory")),
        Case("s4-plot_distance-trajectory-garbage", "plot_distance", None,
             sim("main", "trajectory"), garbage(8)),
        Case("s4-plot_distance-trajectory-distance-missing", "plot_distance", None,
             sim("main", "trajectory"), parquet_edit(lambda df: df.drop(columns=["distance"])),
             "column distance"),
        Case("s4-plot_scenario-trajectory-truncated", "plot_scenario",
             "results/figures/scenario-falling.png", sim("scenario-falling/main", "trajectory"),
             truncated(0.5)),
        Case("s4-plot_scenario-summary-run_id-wrong", "plot_scenario",
             "results/figures/scenario-priced.png", sim("scenario-priced/baseline-short_horizon"),
             json_edit(set_at("run_id", "baseline-short_horizon")), "run_id"),
        Case("s4-plot_sweep_runs-summary-truncated", "plot_sweep_runs", None, sim(SWEEP10),
             truncated(0.5)),
        Case("s4-plot_sweep_runs-summary-steps-text", "plot_sweep_runs", None, sim(SWEEP10),
             json_edit(set_at("steps", "40")), "steps"),
        Case("s4-plot_sweep_runs-trajectory-garbage", "plot_sweep_runs", None,
             sim(SWEEP10, "trajectory"), garbage(9)),
        Case("s4-plot_sweep_runs-trajectory-x1-nan", "plot_sweep_runs", None,
             sim(SWEEP10, "trajectory"),
             parquet_edit(lambda df: df.assign(x1=df["x1"].where(df.index != 0, NAN))),
             "column x1"),
    ]
    # the tables (and sidecars) the table figures read
    + _csv_cases("s4-plot_sweep-sweep", "plot_sweep", "sweep",
                 CSV_CORRUPTIONS + SIDECAR_CORRUPTIONS)
    + _csv_cases("s4-plot_solve_time_scaling", "plot_solve_time_scaling", "solve_time_scaling", [
        ("last-line-missing", csv_edit(lambda lines: lines[:-1]), "rows"),
        ("garbage", garbage(10), None),
        ("column-missing", csv_cells(drop_column("median_s")), "column median_s"),
        ("median_s-text", csv_cells(set_cell("median_s", 1, "slow")), "column median_s"),
        ("sidecar-rows-wrong", json_edit(set_at("rows", 2)), "rows"),
        ("sidecar-truncated", truncated(0.5), None),
    ])
    + _csv_cases("s4-plot_equal_effort", "plot_equal_effort", "equal_effort", [
        ("truncated-mid-line", chopped(5), None),
        ("column-missing", csv_cells(drop_column("energy_cost_vs_main")),
         "column energy_cost_vs_main"),
        ("sidecar-garbage", garbage(11, 300), None),
    ])
    + _csv_cases("s4-plot_scenario_sweep", "plot_scenario_sweep", "scenario_sweep", [
        ("empty", empty, None),
        ("status-empty", csv_cells(set_cell("status", 1, "")), "column status"),
        ("sidecar-missing", None, None),
    ])
)

CASES = STAGE2 + STAGE3 + STAGE4


# ---- the study copy and one case ---------------------------------------------------------------
@dataclass
class Study:
    work: Path
    pristine: Path
    jobs: list
    digests: Digests


@pytest.fixture(scope="module")
def study(quick_study, tmp_path_factory) -> Study:
    """A copy of the quick study and its jobs (the fixture's own directory is never touched)."""
    work = tmp_path_factory.mktemp("fuzz") / "study"
    shutil.copytree(quick_study, work, symlinks=True)
    jobs = study_jobs(work, QUICK[1:])
    return Study(work, quick_study, jobs, Digests(work / "results"))


def _script(rule: str) -> str:
    return {"verify_metric": "verify_metric", "simulate_closed_loop": "simulate_closed_loop",
            "tabulate": "tabulate"}.get(rule, "plot_figures")


def _fields(field) -> tuple[str, ...]:
    return () if field is None else field if isinstance(field, tuple) else (field,)


def test_every_stage_has_cases():
    ids = [c.id for c in CASES]
    assert len(ids) == len(set(ids))
    counts = {s: sum(c.stage == s for c in CASES) for s in (2, 3, 4)}
    assert sum(counts.values()) >= 100 and min(counts.values()) >= 30, counts


@pytest.mark.parametrize("case", CASES, ids=[c.id for c in CASES])
def test_bad_file_stops_its_job_with_one_line(study, case, capfd):
    work = study.work
    job = find_job(study.jobs, case.rule, case.output)
    target = work / case.target
    original = target.read_bytes()
    outputs = [work / p for p in job.outputs]
    for path in outputs:  # Snakemake removes a job's outputs before it runs
        path.unlink(missing_ok=True)
    if case.missing:
        target.unlink()
    else:
        target.write_bytes(case.corrupt(original, work))
    before = study.digests()
    try:
        outcome = run_job(job, work)
        after = study.digests()
        written = [p.relative_to(work).as_posix() for p in outputs if p.exists()]
        log = (work / job.log).read_text() if (work / job.log).exists() else ""
    finally:
        target.write_bytes(original)
        shutil.copystat(study.pristine / case.target, target)  # its mtime, for Snakemake
        for path in outputs:
            shutil.copy2(study.pristine / path.relative_to(work), path)
    stderr = capfd.readouterr().err

    assert outcome.error is None, (
        f"{case.target}: a traceback, not one line: {type(outcome.error).__name__}: "
        f"{outcome.error}")
    assert not outcome.succeeded, f"{case.target}: accepted, the job succeeded"
    line = outcome.exit
    assert isinstance(line, str) and "\n" not in line, repr(line)
    script = _script(case.rule)
    assert line.startswith(f"{script}: "), line
    named = case.names or case.target
    assert named in line, f"the line does not name {named}: {line}"
    fields = _fields(case.field)
    assert not fields or any(f in line for f in fields), f"names none of {fields}: {line}"
    assert line.removeprefix(f"{script}: ") in log, f"not in the job's log {job.log}: {log!r}"
    assert "Traceback" not in stderr and not stderr.strip(), stderr
    assert not written, f"outputs written: {written}"
    changed = sorted(k for k in before.keys() | after.keys() if before.get(k) != after.get(k))
    assert not changed, f"results/ changed: {changed}"


# ---- through Snakemake: one bad file per stage, one run, -k --------------------------------------
SNAKEMAKE_CASES = [
    # (stage, rule, target output, corrupted file, corruption, what the line must hold)
    (2, "verify_metric", verification("20", "0.3"), metric("20", "0.3"), truncated(0.5),
     "not valid JSON"),
    (3, "simulate_closed_loop", sim("robust-exact_margin/main"), metric("1", "0.35"),
     json_edit(set_at("model_error.gamma_x.3", -1.0)), "model_error.gamma_x"),
    (4, "plot_sweep_runs", f"results/figures/sweep_runs/{SWEEP10.split('/')[1]}.png",
     sim(SWEEP10), truncated(0.5), "not valid JSON"),
    (4, "plot_sweep", "results/figures/sweep_heatmaps.png", table("sweep"),
     csv_edit(lambda lines: lines[:-1]), "rows"),
]


def test_snakemake_stops_each_job_with_one_line(quick_study, tmp_path):
    """Four bad files, one per job (stages 2, 3, 4, 4), through ``snakemake --cores 2 -k`` of
    the jobs' outputs, removed first: each job fails with its one line on stderr and in its log,
    no traceback, its outputs removed, and no other file under ``results/`` changes. Two runs:
    a failed verification holds back the tables, so the table's reader runs in the second."""
    work = tmp_path / "study"
    shutil.copytree(quick_study, work, symlinks=True)
    for _stage, _rule, _output, path, corrupt, _what in SNAKEMAKE_CASES:
        target = work / path
        stat = target.stat()
        target.write_bytes(corrupt(target.read_bytes(), work))
        # its old time kept: the readers of a corrupted metric outside the four stay up to date
        os.utime(target, ns=(stat.st_atime_ns, stat.st_mtime_ns))
    before = full_digests(work / "results")
    jobs = study_jobs(work, QUICK[1:])
    removed = set()
    for cases in (SNAKEMAKE_CASES[:3], SNAKEMAKE_CASES[3:]):
        # the jobs' outputs removed (as Snakemake does before it runs a job): missing outputs
        # rerun exactly those jobs
        for _stage, rule, output, _path, _corrupt, _what in cases:
            for out in find_job(jobs, rule, output).outputs:
                (work / out).unlink(missing_ok=True)
        proc = run_snakemake(work, *[c[2] for c in cases], "--cores", "2", *QUICK, "-k",
                             "--rerun-triggers", "mtime")
        assert proc.returncode != 0, proc.stderr[-3000:]
        assert "Traceback" not in proc.stderr, proc.stderr[-5000:]
        for _stage, rule, output, path, _corrupt, what in cases:
            job = find_job(jobs, rule, output)
            lines = [ln for ln in proc.stderr.splitlines()
                     if ln.startswith(f"{_script(rule)}: {path}: ")]
            assert len(lines) == 1 and what in lines[0], (rule, path, proc.stderr[-5000:])
            log = (work / job.log).read_text()
            assert lines[0].removeprefix(f"{_script(rule)}: ") in log, log
            assert f"Error in rule {rule}:" in proc.stderr
            for out in job.outputs:
                assert not (work / out).exists(), out
                removed.add(str(Path(out).relative_to("results")))
    after = full_digests(work / "results")
    changed = sorted(k for k in before.keys() | after.keys()
                     if before.get(k) != after.get(k) and k not in removed)
    assert not changed, changed
    assert removed <= before.keys() and not removed & after.keys()
