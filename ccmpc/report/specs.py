"""The stage-4 outputs: one registry of every table and figure (name, report label, title,
caption file, columns), the column descriptions with the process's units, and the study
context every output depends on (:func:`study_context`).

Paths are the run registry's (:mod:`ccmpc.study.runs`); :func:`stage4_outputs` lists them.
"""

from __future__ import annotations

import copy
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from ccmpc.report.units import (
    brackets,
    economic_cost_text,
    energy_unit,
    energy_unit_text,
    iae_state_columns,
    iae_unit,
    iae_unit_text,
    process_of,
    time_unit,
    times_unit,
    wording,
)
from ccmpc.study import runs as cr

__all__ = [
    "BASELINES_COLUMNS", "COMPUTATION_TIME_COLUMNS", "DESCRIPTIONS", "EQUAL_EFFORT_COLUMNS",
    "EQUAL_EFFORT_ROLES", "FIGURES", "OutputSpec", "ROBUSTNESS_COLUMNS",
    "ROLE_DESCRIPTIONS", "SCALING_COLUMNS", "SCENARIOS_COLUMNS", "SCENARIO_FIGURE",
    "SCENARIO_SWEEP_COLUMNS", "SWEEP_COLUMNS", "SWEEP_RUN_FIGURE", "SWEPT_PARAMETERS", "TABLES",
    "column_descriptions", "scenario_runs_of", "stage4_outputs", "study_context",
    "sweep_point_labels", "with_state_iae",
]


COMPUTATION_TIME_COLUMNS = [
    "method",
    "segments",
    "predicted_steps",
    "mean_s",
    "median_s",
    "p95_s",
    "max_s",
    "solved_fraction",
    "newton_fraction",
    "mean_ratio",
    "status",
]


SWEEP_COLUMNS = [
    "beta",
    "N1",
    "N2",
    "tau1",
    "tau2",
    "predicted_steps",
    "synthesis_status",
    "verification_feasible_fraction",
    "iae",
    "control_energy",
    "economic_cost",
    "mean_s",
    "median_s",
    "p95_s",
    "solved_fraction",
    "failed_steps",
    "audit_fraction",
    "status",
    "reason",
    "run_id",
]


BASELINES_COLUMNS = [
    "controller",
    "method",
    "run_id",
    "predicted_steps",
    "iae",
    "control_energy",
    "economic_cost",
    "mean_s",
    "median_s",
    "p95_s",
    "max_s",
    "solved_fraction",
    "failed_steps",
    "relaxed_steps",
    "fallback_steps",
    "audit_fraction",
    "all_targets_within_1pct",
    "iae_vs_main",
    "control_energy_vs_main",
    "median_s_vs_main",
    "status",
    "reason",
]


SCENARIOS_COLUMNS = [
    "run_id",
    "scenario",
    "controller",
    "method",
    "predicted_steps",
    "iae",
    "control_energy",
    "economic_cost",
    "solved_fraction",
    "failed_steps",
    "relaxed_steps",
    "fallback_steps",
    "audit_fraction",
    "audit_worst_ratio",
    "audit_required_ratio",
    "plan_violating_steps",
    "plan_checked_steps",
    "plan_worst_ratio",
    "plan_excess_max",
    "median_s",
    "p95_s",
    "all_targets_within_1pct",
    "status",
    "reason",
]


EQUAL_EFFORT_COLUMNS = [
    "controller",
    "scenario",
    "decisions",
    "lookahead_s",
    "energy_cost",
    "iae",
    "median_s",
    "p95_s",
    "audit_fraction",
    "method",
    "run_id",
    "energy_cost_vs_main",
    "control_energy",
    "relaxed_steps",
    "fallback_steps",
    "status",
    "reason",
]


ROBUSTNESS_COLUMNS = [
    "run",
    "plant",
    "disturbance",
    "noise_std",
    "seed",
    "iae",
    "relaxed_steps",
    "audit_fraction",
    "worst_ratio",
    "inputs_in_U",
    "controller",
    "case",
    "iae_vs_nominal",
    "audit_eligible_steps",
    "audit_held_steps",
    "moving_steps",
    "eligible_fraction",
    "audit_required_ratio",
    "fallback_steps",
    "all_targets_within_1pct",
    "margin",
    "constraint_beta",
    "metric_beta",
    "gamma_x_median",
    "gamma_x_max",
    "gamma_u_max",
    "disturbance_bound",
    "ball_radius",
    "ball_steps",
    "ball_held_steps",
    "energy_cost",
    "no_margin_run",
    "energy_cost_vs_no_margin",
    "iae_vs_no_margin",
    "status",
    "reason",
]


SCENARIO_SWEEP_COLUMNS = [
    "scenario",
    "beta",
    "N2",
    "tau2",
    "predicted_steps",
    "decisions",
    "energy_cost",
    "energy_cost_vs_best",
    "iae",
    "iae_vs_best",
    "relaxed_steps",
    "audit_fraction",
    "median_s",
    "run_id",
    "status",
    "reason",
]


EQUAL_EFFORT_ROLES = ("main", "short_horizon", "single_timescale", "contraction_controller")


SCALING_COLUMNS = [
    "series",
    "p",
    "method",
    "run_id",
    "segments",
    "betas",
    "predicted_steps",
    "decisions",
    "mean_s",
    "median_s",
    "p95_s",
    "max_s",
    "solved_fraction",
    "newton_fraction",
    "status",
]


# Descriptions that do not depend on the process; :func:`column_descriptions` adds the names and
# units of the process (IAE, energy, time intervals). Solve times are wall-clock seconds.
DESCRIPTIONS = {
    "method": "controller in the paper's notation: MPC(tau_1,tau_2) multi-timescale, "
    "MPC(tau_Delta) single-timescale",
    "segments": "prediction horizon, N_i x tau_i per segment",
    "predicted_steps": "k_hat = sum_i N_i tau_i / tau_Delta, plant steps predicted (tausteps)",
    "mean_s": "mean per-step solve time (wall clock) [s]",
    "median_s": "median per-step solve time (wall clock) [s]",
    "p95_s": "95th percentile per-step solve time (wall clock) [s]",
    "max_s": "largest per-step solve time (wall clock) [s]",
    "solved_fraction": "fraction of steps whose NLP ended solved/acceptable (empty for a "
                       "controller without an NLP)",
    "newton_fraction": "fraction of steps solved by the verified Newton step on the KKT "
                       "system with the previous active set (ccmpc.control.kkt), the rest by IPOPT",
    "mean_ratio": "mean_s divided by the mean_s of MPC(tau_1,tau_2)",
    "status": "completed | not_run (the run did not happen; see reason)",
    "reason": "why the run did not happen (empty when completed)",
    "beta": "contraction rate of every segment",
    "N1": "steps of the first (fast) segment",
    "N2": "steps of the second (slow) segment",
    "tau1": "time interval of the first segment",
    "tau2": "time interval of the second segment",
    "synthesis_status": "stage-1 status over the point's metrics: optimal when every metric "
    "is certified, otherwise the first non-certified status",
    "verification_feasible_fraction": "stage-2 fraction of sampled (x, x*) pairs where the "
    "contraction constraint is feasible (min over segments)",
    "iae": "sum over the states of the integral of |x_i - x_i*| over the whole scenario",
    "control_energy": "sum of |u|^2 tau_Delta over the scenario",
    "economic_cost": "sum of the MPC's economic cost l times tau_Delta over the scenario",
    "audit_fraction": "fraction of eligible steps where the independent audit confirms "
    "d(x_k+1, x*) <= sqrt(1 - beta) d(x_k, x*) (eligible: target unchanged and solved with the "
    "hard constraint; for the contraction controller alone, input strictly inside U)",
    "run_id": "closed-loop run (results/sims/<run_id>/)",
    "controller": "role in the study: main or the baseline's name",
    "relaxed_steps": "steps whose contraction constraint needed slack",
    "fallback_steps": "steps where the contraction controller replaced a failed NLP",
    "failed_steps": "steps whose NLP failed (status infeasible, max_iter, solver_failed or "
                    "geodesic_failed; by status in the summary's failures), each answered by "
                    "the fallback (the contraction controller; the unconstrained MPC holds its "
                    "last input)",
    "all_targets_within_1pct": "every state within 1 % of every target at the end of its "
                               "interval: |x_i - x_i*| <= 0.01 |x_i*|, or 0.01 times the "
                               "region's width in state i for a zero target component",
    "iae_vs_main": "iae divided by the main MPC's iae",
    "control_energy_vs_main": "control_energy divided by the main MPC's",
    "median_s_vs_main": "median_s divided by the main MPC's",
    "series": "single-timescale: MPC(tau_Delta) with N = k_hat steps (scaling.k_hat); "
              "multi-timescale: the main segments with the last N varied (scaling.N_last); "
              "timescales: p segments at one fixed k_hat (scaling.timescales)",
    "p": "number of timescales (segments) of the MPC",
    "decisions": "N = sum_i N_i, the steps the NLP predicts (each an input, a state and a "
                 "path): the size of the NLP",
    "betas": "contraction rate beta_i of each segment",
    "scenario": "named scenario (config scenarios.<id>) the run simulates",
    "audit_worst_ratio": "largest d(x_k+1, x*) / d(x_k, x*) over the audited steps "
                         "(independent geodesic); the guarantee is audit_required_ratio",
    "audit_required_ratio": "sqrt(1 - beta) of the first segment: the ratio the contraction "
                            "constraint (shrinking_Rdist) guarantees per step",
    "plan_violating_steps": "steps whose plan has a contraction constraint (shrinking_Rdist) "
                            "violated by the independent plan check (summary plan_check)",
    "plan_checked_steps": "steps whose plan was checked (constrained MPC, solved, no slack)",
    "plan_worst_ratio": "largest planned d_i(x_j+1) / (sqrt(1 - beta_i) d_i(x_j)) of the plan "
                        "check (above 1: a planned constraint does not hold)",
    "lookahead_s": "k_hat tau_Delta, how far the controller predicts (the process's time unit); "
                   "the contraction controller: one step",
    "energy_cost": "sum pbar_k l(x_k, u_k) tau_Delta over the scenario, l the MPC's economic "
                   "cost (the paper's: |u|^2) and pbar_k the mean price over step k (1 when the "
                   "scenario has no price)",
    "energy_cost_vs_main": "energy_cost divided by the main MPC's on the same scenario",
    "run": "closed-loop run (results/sims/<run>/)",
    "plant": "the plant's discretisation: euler (the MPC's own model) or exact (the ODE "
             "integrated, RK4): model mismatch",
    "disturbance": "the unmeasured step in plant parameters (none: nominal)",
    "noise_std": "standard deviation of the measurement noise on each state (0: none)",
    "seed": "seed of the noise generator (same seed, same run)",
    "worst_ratio": "largest d(x_k+1, x*) / d(x_k, x*) on the audited steps, measured on the "
                   "real plant state; the guarantee is audit_required_ratio",
    "inputs_in_U": "every applied input finite and inside bounds.u",
    "case": "robustness case (config robustness.cases.<id>)",
    "iae_vs_nominal": "iae divided by the same controller's on the nominal (Euler, "
                      "undisturbed, noiseless) plant",
    "audit_eligible_steps": "steps audited: target unchanged, solved with the hard "
                            "first-step constraint (not relaxed, no fallback); for the "
                            "contraction controller alone, input strictly inside U (its "
                            "bound holds only unsaturated)",
    "audit_held_steps": "audited steps where d(x_k+1, x*) <= sqrt(1 - beta) d(x_k, x*) held on "
                        "the real plant",
    "margin": "the first step's constraint tightened by the metric's certified one-step "
              "model-error bound (mpc.margin), so that the plant contracts",
    "constraint_beta": "beta_c: the tightened constraint demands d(x_k+1) <= sqrt(1 - beta_c) "
                       "d(x_k) of the plant (empty: the segment's beta)",
    "metric_beta": "the beta the first segment's metric was certified for (empty: the "
                   "segment's)",
    "gamma_x_median": "median over the solved steps of Gamma_x, the bound's state term "
                      "(d(x+_plant, x+_model) <= Gamma_x d(x, x*) + Gamma_u |u - u*|)",
    "gamma_x_max": "largest Gamma_x over the solved steps",
    "gamma_u_max": "largest Gamma_u (per unit of |u - u*|) over the solved steps",
    "disturbance_bound": "the declared bound |w_i| <= wbar_i of the additive disturbance",
    "ball_radius": "r = dbar / (sqrt(1 - beta) - sqrt(1 - beta_c)): outside it the plant "
                   "contracts at sqrt(1 - beta), inside it stays (0: no disturbance declared)",
    "moving_steps": "steps with the target unchanged that were not already at it "
                    "(d(x_k, x*) above the MPC's at-target distance)",
    "eligible_fraction": "audit_eligible_steps / moving_steps: the share of the steps that "
                         "matter that were solved with the hard (tightened) constraint and "
                         "audited",
    "ball_steps": "audited steps that started inside the invariant ball",
    "ball_held_steps": "of those, steps whose next distance stayed within r",
    "no_margin_run": "the same controller under the same perturbation without the margin",
    "energy_cost_vs_no_margin": "energy_cost divided by that of no_margin_run (the price of "
                                "the guarantee)",
    "iae_vs_no_margin": "iae divided by that of no_margin_run",
    "energy_cost_vs_best": "energy_cost / (least energy_cost of the completed points with the "
                           "same scenario and beta) - 1",
    "iae_vs_best": "iae / (least iae of the completed points with the same scenario and "
                   "beta) - 1",
    "plan_excess_max": "largest D / d^2 - 1 of the plan's right-hand-side distances over the "
                       "run, d from an independent multi-start of the same discretisation (0: "
                       "every right-hand side is the minimal path's energy; steps above 1e-4 "
                       "are solved again)",
}


ROLE_DESCRIPTIONS = {
    "main": "contraction-constrained multi-timescale MPC (the paper's)",
    "single_timescale": "single-timescale MPC(tau_Delta), same k_hat",
    "unconstrained": "economic MPC without contraction constraints",
    "contraction_controller": "contraction controller (ctl int taus) alone",
}


def column_descriptions(ctx: Mapping) -> dict[str, str]:
    """Descriptions with units of every table column, from the process in ``ctx``."""
    proc = process_of(ctx)
    tu = time_unit(proc)
    names = [s["name"] for s in proc["states"]]
    inputs = [v["name"] for v in proc["inputs"]]
    out = dict(DESCRIPTIONS)
    out["method"] = ("controller in the paper's notation: MPC(tau_1,tau_2) multi-timescale, "
                     f"MPC(tau_Delta) single-timescale (taus in {tu or 'the time unit'})")
    out["segments"] = ("prediction horizon, N_i x tau_i per segment "
                       f"(tau in {tu or 'the time unit'})")
    out["tau1"] = f"time interval of the first segment{brackets(tu)}"
    out["tau2"] = f"time interval of the second segment{brackets(tu)}"
    unit = iae_unit(proc)
    if unit is not None:
        out["iae"] = (f"sum over the states {', '.join(names)} of the integral of "
                      f"|x_i - x_i*| over the whole scenario{brackets(unit)}")
    else:
        out["iae"] = ("sum over the states of the integral of |x_i - x_i*| over the whole "
                      f"scenario ({iae_unit_text(proc)}; the per-state columns "
                      f"{', '.join(iae_state_columns(proc))} have one unit each)")
    for col, s in zip(iae_state_columns(proc), proc["states"], strict=True):
        out[col] = (f"integral of |{s['name']} - {s['name']}*| ({s['label']}) over the whole "
                    f"scenario{brackets(times_unit(s['unit'], tu))}")
    energy = energy_unit(proc)
    what = "u^2" if len(inputs) == 1 else f"|u|^2 = {' + '.join(f'{v}^2' for v in inputs)}"
    out["control_energy"] = (f"sum {what} tau_Delta over the scenario "
                             f"[{energy or energy_unit_text(proc)}]")
    if energy == "":
        out["control_energy"] = f"sum {what} tau_Delta over the scenario (dimensionless)"
    out["economic_cost"] = economic_cost_text(ctx, proc)
    out["all_targets_within_1pct"] = ("every state within 1 % of every target at the end of "
                                      "its interval: |x_i - x_i*| <= 0.01 |x_i*|, or 0.01 "
                                      "times the region's width in state i for a zero target "
                                      "component")
    return out


def study_context(cfg: Mapping) -> dict:
    """The config slice the stage-4 tables and figures depend on (their Snakemake ``params``
    and the ``config`` of every sidecar / figure metadata).

    ``process`` is the plant's :meth:`ccmpc.processes.base.Process.describe` (names, labels, units),
    ``cost`` the MPC's economic cost, ``labels`` the phrases of the report captions
    (:func:`wording`), ``scenarios`` the named scenarios and ``scenario_runs`` their runs
    (``{run_id, scenario, base}``, :func:`ccmpc.study.runs.scenario_runs`).
    """
    from ccmpc.processes import make_process  # here only: a figure job loads no process

    plant = cfg["plant"]
    process = make_process(plant["model"], plant.get("params"),
                           plant.get("discretisation", "euler")).describe()
    cost = {k: cfg["mpc"][k] for k in ("cost", "u_ref", "u_scale")
            if cfg["mpc"].get(k) is not None}
    ctx = {
        "dt": float(cfg["plant"]["dt"]),
        "beta": float(cfg["mpc"]["beta"]),
        "segments": cr.segments(cfg),
        "predicted_steps": cr.predicted_steps(cr.segments(cfg), float(cfg["plant"]["dt"])),
        "baselines": list(cfg.get("baselines", [])),
        "sweep": dict(cfg["sweep"]),
        "sweep_points": cr.sweep_points(cfg),
        "scaling": dict(cfg.get("scaling", {})),
        "scaling_points": cr.scaling_points(cfg),
        "single_timescale_run": cr.single_timescale_run_id(cfg),
        "scenario": dict(cfg["scenario"]),
        "scenarios": {sid: dict(scen) for sid, scen in cfg.get("scenarios", {}).items()},
        "scenario_runs": [{"run_id": r.id, "scenario": r.scenario, "base": r.base}
                          for r in cr.scenario_runs(cfg)],
        "robustness": copy.deepcopy(dict(cfg.get("robustness", {}))),
        "robustness_runs": [{"run_id": r.id, "case": r.case, "base": r.base}
                            for r in cr.robustness_runs(cfg)],
        "bounds": dict(cfg["bounds"]),
        "runs": [r.id for r in cr.runs(cfg)],
        "process": process,
        "cost": cost,
    }
    ctx["labels"] = wording(process, ctx)
    return ctx


SWEPT_PARAMETERS = ("beta", "N1", "tau1", "N2", "tau2")


def scenario_runs_of(ctx: Mapping, scenario_id: str, sweep: bool = False) -> list[dict]:
    """The runs of the named scenario ``scenario_id`` in the context, ``{run_id, scenario,
    base}`` in config order (the inputs of its figure); its sweep runs only with ``sweep``."""
    return [dict(r) for r in ctx.get("scenario_runs", []) if r["scenario"] == scenario_id
            and (sweep or cr.run_role(r["base"]) != "sweep")]


def sweep_point_labels(point: Mapping, sweep: Mapping) -> dict[str, str]:
    """Report labels of a sweep point: one per parameter listed in the config's ``sweep``."""
    segs = point["segments"]
    values = {"beta": point["beta"], "N1": segs[0]["N"], "tau1": segs[0]["tau"]}
    if len(segs) > 1:
        values.update(N2=segs[1]["N"], tau2=segs[1]["tau"])
    return {k: cr.fmt(values[k]) if k.startswith(("beta", "tau")) else str(int(values[k]))
            for k in SWEPT_PARAMETERS if k in sweep and k in values}


def stage4_outputs(cfg: Mapping) -> list[str]:
    """Every final output of stage 4 for ``cfg`` (the workflow's ``STAGE4_OUTPUTS``)."""
    return ([cr.table_file(n, e) for n in TABLES for e in ("csv", "meta.json", "html")]
            + [cr.HEADLINE_FILE, cr.PROCESS_FILE, cr.growth_file()]
            + [cr.figure_file(n, e) for n in FIGURES for e in ("png", "svg")]
            + [cr.scenario_figure_file(sid, e) for sid in cfg.get("scenarios", {})
               for e in ("png", "svg")]
            + [cr.sweep_run_figure(p["id"]) for p in cr.sweep_points(cfg)])


def with_state_iae(columns: Sequence[str], proc: Mapping) -> list[str]:
    """``columns`` with the per-state IAE columns ``iae_x1 .. iae_xn`` right after ``iae``."""
    out = []
    for c in columns:
        out.append(c)
        if c == "iae":
            out += iae_state_columns(proc)
    return out


# columns shown (rounded) in the HTML rendering; seconds are shown in ms
_HTML_COLUMNS = {
    "computation_time": COMPUTATION_TIME_COLUMNS,
    "sweep": [
        "beta",
        "N1",
        "tau1",
        "N2",
        "tau2",
        "predicted_steps",
        "synthesis_status",
        "verification_feasible_fraction",
        "iae",
        "control_energy",
        "median_s",
        "solved_fraction",
        "failed_steps",
        "audit_fraction",
        "status",
        "reason",
    ],
    "baselines": [
        "controller",
        "method",
        "iae",
        "control_energy",
        "median_s",
        "p95_s",
        "solved_fraction",
        "failed_steps",
        "relaxed_steps",
        "fallback_steps",
        "audit_fraction",
        "all_targets_within_1pct",
        "status",
    ],
    "scenarios": [
        "scenario",
        "controller",
        "method",
        "iae",
        "control_energy",
        "solved_fraction",
        "failed_steps",
        "relaxed_steps",
        "fallback_steps",
        "audit_fraction",
        "audit_worst_ratio",
        "audit_required_ratio",
        "plan_violating_steps",
        "plan_checked_steps",
        "plan_excess_max",
        "median_s",
        "p95_s",
        "all_targets_within_1pct",
        "status",
    ],
    "equal_effort": [
        "scenario",
        "controller",
        "method",
        "decisions",
        "lookahead_s",
        "energy_cost",
        "energy_cost_vs_main",
        "iae",
        "median_s",
        "p95_s",
        "relaxed_steps",
        "fallback_steps",
        "audit_fraction",
        "status",
    ],
    "robustness": [
        "run",
        "plant",
        "disturbance",
        "noise_std",
        "seed",
        "iae",
        "iae_vs_nominal",
        "relaxed_steps",
        "fallback_steps",
        "audit_held_steps",
        "audit_eligible_steps",
        "audit_fraction",
        "worst_ratio",
        "audit_required_ratio",
        "margin",
        "gamma_x_median",
        "ball_radius",
        "energy_cost",
        "energy_cost_vs_no_margin",
        "inputs_in_U",
        "status",
    ],
    "scenario_sweep": [c for c in SCENARIO_SWEEP_COLUMNS if c not in ("run_id", "reason")],
    "solve_time_scaling": [
        "series",
        "p",
        "method",
        "segments",
        "betas",
        "predicted_steps",
        "decisions",
        "mean_s",
        "median_s",
        "p95_s",
        "solved_fraction",
        "newton_fraction",
        "run_id",
        "status",
    ],
}


@dataclass(frozen=True)
class OutputSpec:
    """One stage-4 output: a table or a figure of the report.

    Attributes
    ----------
    name : str
        File stem (``results/tables/<name>.csv``, ``results/figures/<name>.png``).
    label : str
        Its label in the report.
    caption : str
        Its caption file in ``workflow/report/``.
    title : str
        A table's caption in its HTML rendering and sidecar; a figure's title in its
        metadata.
    columns : tuple of str
        A table's CSV columns (the per-state IAE columns added by :func:`with_state_iae`).
    html_columns : tuple of str
        The columns its HTML rendering shows.
    """

    name: str
    label: str
    caption: str
    title: str = ""
    columns: tuple[str, ...] = ()
    html_columns: tuple[str, ...] = ()


TABLES = {spec.name: spec for spec in (
    OutputSpec("computation_time", "Table I: computation time", "computation_time.rst",
               "Table I: computation time per step", tuple(COMPUTATION_TIME_COLUMNS),
               tuple(_HTML_COLUMNS["computation_time"])),
    OutputSpec("baselines", "main MPC against the baselines", "baselines.rst",
               "Main MPC against the baselines", tuple(BASELINES_COLUMNS),
               tuple(_HTML_COLUMNS["baselines"])),
    OutputSpec("sweep", "parameter sweep", "sweep.rst", "Parameter sweep (beta x N2 x tau2)",
               tuple(SWEEP_COLUMNS), tuple(_HTML_COLUMNS["sweep"])),
    OutputSpec("solve_time_scaling", "solve time against k_hat and p", "solve_time_scaling.rst",
               "Per-step solve time against predicted steps k_hat and timescales p",
               tuple(SCALING_COLUMNS), tuple(_HTML_COLUMNS["solve_time_scaling"])),
    OutputSpec("scenarios", "named scenarios (main and baselines)", "scenarios.rst",
               "Named scenarios: the main MPC and baselines on further target sequences",
               tuple(SCENARIOS_COLUMNS), tuple(_HTML_COLUMNS["scenarios"])),
    OutputSpec("equal_effort", "equal effort and equal lookahead", "equal_effort.rst",
               "Equal solve effort and equal lookahead: energy cost, tracking, solve time",
               tuple(EQUAL_EFFORT_COLUMNS), tuple(_HTML_COLUMNS["equal_effort"])),
    OutputSpec("robustness", "model mismatch, disturbance and noise", "robustness.rst",
               "Model mismatch, an unmeasured disturbance and measurement noise",
               tuple(ROBUSTNESS_COLUMNS), tuple(_HTML_COLUMNS["robustness"])),
    OutputSpec("scenario_sweep", "the sweep on each scenario", "scenario_sweep.rst",
               "The (beta, N2, tau2) sweep on each scenario: does the horizon matter?",
               tuple(SCENARIO_SWEEP_COLUMNS), tuple(_HTML_COLUMNS["scenario_sweep"])),
)}
"""Every stage-4 table, in the order the workflow writes them."""
FIGURES = {spec.name: spec for spec in (
    OutputSpec("simulation", "simulation (the paper's figure)", "simulation.rst",
               "Closed-loop simulation: {states} against the targets, {inputs}"),
    OutputSpec("distance", "distance against the envelope", "distance.rst",
               "Distance d(x_k, x*_k) against the guaranteed envelope"),
    OutputSpec("sweep_heatmaps", "sweep heat maps", "sweep_heatmaps.rst",
               "Sweep heat maps over N2 x tau2"),
    OutputSpec("solve_time_scaling", "solve time against k_hat and p",
               "solve_time_scaling_figure.rst",
               "Per-step solve time against predicted steps k_hat"),
    OutputSpec("equal_effort", "equal effort and equal lookahead", "equal_effort_figure.rst",
               "Equal effort and equal lookahead: energy cost and solve time"),
    OutputSpec("scenario_sweep", "the sweep's energy cost on each scenario",
               "scenario_sweep_figure.rst", "The sweep's energy cost on each scenario"),
)}
"""Every stage-4 figure drawn once per study (a figure's ``title``, its metadata title, may
name the process's ``{states}`` and ``{inputs}``)."""
SCENARIO_FIGURE = OutputSpec("scenario", "scenario {scenario}", "scenario_figure.rst",
                             "Named scenario {scenario}: {simulation}")
"""The simulation figure of each named scenario (``{scenario}`` its id, ``{simulation}`` the
simulation figure's title)."""
SWEEP_RUN_FIGURE = OutputSpec("sweep_runs", "sweep run", "sweep_run.rst",
                              "Closed-loop run {run}")
"""The diagnostic figure of each sweep run (``{run}`` its id)."""
