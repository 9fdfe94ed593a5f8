"""Stage 4 tables: the paper's Table I, the parameter sweep, the baselines comparison, the
solve-time scaling and the runs of the named scenarios.

Every table is built from the artifacts of stages 1-3 (``results/metrics``,
``results/verification``, ``results/sims/<run>/summary.json``) and written as

* ``<name>.csv``: the data, full precision, one header row, no index;
* ``<name>.meta.json``: a sidecar with the config slice that produced the table
  (:func:`study_context`), the column descriptions with units and the source files;
* ``<name>.html``: the same table rounded for reading (an HTML fragment, embedded in the
  report's captions and workflow description).

A run that did not happen (``status = "not_run"``, e.g. a sweep point whose metric synthesis was
infeasible) stays in the tables with NaN numbers, its ``status`` and its ``reason``: it is a
result, not an error.

Nothing here knows which process it is: :func:`study_context` puts the plant's
:meth:`ccmpc.models.Process.describe` into the context (``context["process"]``), and the column
descriptions (:func:`column_descriptions`), HTML headers (:func:`short_headers`) and the report
captions' phrases (:func:`wording`, ``context["labels"]``) take every name, label and unit from
it. The IAE is summed over the states; when their units differ the sum is flagged as mixed units
and the per-state columns ``iae_x1 .. iae_xn`` (one unit each) are shown beside it.
"""

from __future__ import annotations

import copy
import html
import json
import math
import re
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from ccmpc import __version__, io
from ccmpc.control.status import NO_NLP, SUCCESS
from ccmpc.processes import make_process
from ccmpc.simulation import disturbance_text
from ccmpc.study import config as cc

NAN = float("nan")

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
    "audit_required_ratio",
    "fallback_steps",
    "all_targets_within_1pct",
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
"""The controllers of the equal-effort comparison, in table order (those configured)."""
PAPER_SCENARIO = "paper"
"""The ``scenario`` column's name for the paper's scenario (config ``scenario``)."""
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
# The series of the scaling study (:func:`ccmpc.config.scaling_points`) and what each one's
# growth is fitted against: log(median solve time) on log(k_hat) (and, for the multi-timescale
# MPC, on log of its decisions N = sum_i N_i); the timescale count on log(p).
SCALING_FITS = {
    "single-timescale": ("predicted_steps",),
    "multi-timescale": ("predicted_steps", "decisions"),
    "timescales": ("p",),
}
FIT_VARIABLE = {"predicted_steps": "k_hat", "decisions": "N", "p": "p"}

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
                       "system with the previous active set (ccmpc.kkt), the rest by IPOPT",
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
                               "interval",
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
    "energy_cost_vs_best": "energy_cost / (least energy_cost of the completed points with the "
                           "same scenario and beta) - 1",
    "iae_vs_best": "iae / (least iae of the completed points with the same scenario and "
                   "beta) - 1",
    "plan_excess_max": "largest D / d^2 - 1 of the plan's right-hand-side distances over the "
                       "run, d from an independent multi-start of the same discretisation (0: "
                       "every right-hand side is the minimal path's energy; steps above 1e-4 "
                       "are solved again)",
}

_ROLE_DESCRIPTION = {
    "main": "contraction-constrained multi-timescale MPC (the paper's)",
    "single_timescale": "single-timescale MPC(tau_Delta), same k_hat",
    "unconstrained": "economic MPC without contraction constraints",
    "contraction_controller": "contraction controller (ctl int taus) alone",
}

# Where stage 2 (workflow/scripts/verify_metric.py) stores the fraction of sampled (x, x*)
# pairs for which some u in U satisfies the contraction constraint (shrinking_Rdist):
# ``{"feasibility": {"fraction_feasible": ...}}``; the other keys are accepted fallbacks.
VERIFICATION_FRACTION_PATH = ("feasibility", "fraction_feasible")
VERIFICATION_FRACTION_KEYS = ("constraint_feasible_fraction", "fraction_feasible",
                              "feasible_fraction")
_CERTIFIED = "optimal"


# ----------------------------------------------------------------------------- helpers
def _num(value: Any) -> float:
    """A summary number as float (JSON ``null`` and missing values become NaN)."""
    if value is None or isinstance(value, bool):
        return NAN if value is None else float(value)
    try:
        return float(value)
    except (TypeError, ValueError):
        return NAN


def _ratio(a: float, b: float) -> float:
    return a / b if math.isfinite(a) and math.isfinite(b) and b != 0 else NAN


def method_label(segments: list[dict], controller: str = "mpc") -> str:
    """The paper's name of a controller: ``MPC(1,10)`` for segments tau = 1, 10; ``MPC(1)``."""
    taus = ",".join(cc.fmt(s["tau"]) for s in segments)
    if controller == "unconstrained":
        return f"unconstrained MPC({taus})"
    if controller == "contraction_controller":
        return f"contraction controller (tau={cc.fmt(segments[0]['tau'])})"
    return f"MPC({taus})"


def segments_label(segments: list[dict], unit: str = "") -> str:
    """``N_i x tau_i`` per segment with the time unit, e.g. ``1x1s + 3x10s`` (unit ``s``)."""
    return " + ".join(f"{int(s['N'])}x{cc.fmt(s['tau'])}{unit}" for s in segments)


def run_segments(summary: Mapping) -> list[dict]:
    """The segments of a run, from its summary's ``config.run``."""
    return list(summary.get("config", {}).get("run", {}).get("segments", []))


def solve_times(summary: Mapping) -> dict[str, float]:
    """``mean_s, median_s, p95_s, max_s`` of a summary (NaN when the run did not happen)."""
    st = summary.get("solve_time_s") or {}
    return {f"{k}_s": _num(st.get(k)) for k in ("mean", "median", "p95", "max")}


def newton_fraction(summary: Mapping) -> float:
    """Share of steps solved by the verified Newton step (``ccmpc.kkt``) rather than IPOPT; NaN
    when the summary predates that record or has no steps."""
    steps, newton = summary.get("steps"), summary.get("newton_steps")
    if not steps or newton is None:
        return NAN
    return float(newton) / float(steps)


def solved_fraction(summary: Mapping) -> float:
    """The summary's ``solved_fraction``; NaN for a run without any NLP (every step's status
    is ``n/a``, e.g. the contraction controller alone), where it is undefined, not 0."""
    counts = summary.get("status_counts") or {}
    if counts and set(counts) <= {NO_NLP}:
        return NAN
    return _num(summary.get("solved_fraction"))


def failed_steps(summary: Mapping) -> int | None:
    """The summary's ``failed_steps`` (steps whose NLP failed, :func:`ccmpc.simulate.summarise`),
    or the same count from its ``status_counts`` for a summary written before that key; None
    for a run without a summary."""
    if "failed_steps" in summary:
        return int(summary["failed_steps"])
    counts = summary.get("status_counts")
    if counts is None:
        return None
    return int(sum(v for k, v in counts.items() if k not in (*SUCCESS, NO_NLP)))


def run_status(summary: Mapping | None) -> tuple[str, str]:
    """``(status, reason)``; a missing summary is ``("missing", ...)``."""
    if summary is None:
        return "missing", "no summary.json for this run"
    status = str(summary.get("status", "missing"))
    reason = "" if status == "completed" else str(summary.get("reason", "") or "")
    return status, reason


def parse_tau_beta(path: str | Path) -> tuple[float, float] | None:
    """``(tau, beta)`` from an artifact name ``tau{tau}_beta{beta}.json``; None otherwise."""
    m = re.fullmatch(r"tau([0-9.eE+\-]+)_beta([0-9.eE+\-]+)\.json", Path(path).name)
    return (float(m.group(1)), float(m.group(2))) if m else None


def key_by_tau_beta(artifacts: Mapping[str, Mapping]) -> dict[tuple[str, str], Mapping]:
    """Artifacts ``{path: json}`` keyed by ``(fmt(tau), fmt(beta))`` parsed from the path."""
    out = {}
    for path, obj in artifacts.items():
        tb = parse_tau_beta(path)
        if tb is not None:
            out[(cc.fmt(tb[0]), cc.fmt(tb[1]))] = obj
    return out


def verification_fraction(ver: Mapping | None) -> float:
    """Stage 2's fraction of sampled ``(x, x*)`` pairs where the contraction constraint is
    feasible (:data:`VERIFICATION_FRACTION_PATH`); NaN when not verified or absent."""
    if not ver or ver.get("status") == "not_verified":
        return NAN
    section, key = VERIFICATION_FRACTION_PATH
    if isinstance(ver.get(section), Mapping) and key in ver[section]:
        return _num(ver[section][key])
    for key in VERIFICATION_FRACTION_KEYS:
        if key in ver and not isinstance(ver[key], Mapping):
            return _num(ver[key])
    return NAN


def synthesis_status(
    segments: list[dict], metrics: Mapping[tuple[str, str], Mapping]
) -> tuple[str, str]:
    """``(status, reason)`` of the metrics a sweep point needs: ``optimal`` when all are
    certified; otherwise the first non-certified status and which ``(tau, beta)`` it is."""
    seen = []
    for s in segments:
        key = (cc.fmt(s["tau"]), cc.fmt(s["beta"]))
        if key in seen:
            continue
        seen.append(key)
        m = metrics.get(key)
        status = "missing" if m is None else str(m.get("status", "missing"))
        if status != _CERTIFIED:
            reason = f"metric tau={key[0]}, beta={key[1]}: {status}"
            detail = None if m is None else (m.get("reason") or m.get("message"))
            if detail:
                reason += f" ({detail})"
            return status, reason
    return _CERTIFIED, ""


# ----------------------------------------------------------------------------- process wording
# Every name, label and unit of the stage-4 outputs comes from the process description
# (:meth:`ccmpc.models.Process.describe`, ``context["process"]``); nothing here knows which
# process it is. Trajectory and table columns keep the generic names x1..xn, u / u1..um.
SECONDS_PER_UNIT = {"ms": 1e-3, "s": 1.0, "sec": 1.0, "min": 60.0, "h": 3600.0, "hr": 3600.0,
                    "d": 86400.0}
_SUBSCRIPT = str.maketrans("0123456789", "₀₁₂₃₄₅₆₇₈₉")


def generic_process(n: int, m: int) -> dict:
    """A description with generic names (``x1..xn``, ``u`` or ``u1..um``) and no units."""
    return {"model": "", "n": int(n), "m": int(m),
            "states": [{"name": c, "label": f"state {c}", "unit": ""} for c in state_columns(n)],
            "inputs": [{"name": c, "label": f"input {c}", "unit": ""} for c in input_columns(m)],
            "time_unit": ""}


def process_of(ctx: Mapping) -> dict:
    """``ctx["process"]`` (the describe() dict); generic names from the bounds when absent."""
    proc = ctx.get("process")
    if proc:
        return dict(proc)
    bounds = ctx.get("bounds", {})
    return generic_process(len(bounds.get("x", [[0, 1]] * 2)), len(bounds.get("u", [[0, 1]])))


def state_columns(n: int | Mapping) -> list[str]:
    """``x1 .. xn``, the state columns of trajectories (``n`` or a process description)."""
    n = int(n["n"]) if isinstance(n, Mapping) else int(n)
    return [f"x{i + 1}" for i in range(n)]


def input_columns(m: int | Mapping) -> list[str]:
    """``u`` for one input, else ``u1 .. um`` (``m`` or a process description)."""
    m = int(m["m"]) if isinstance(m, Mapping) else int(m)
    return ["u"] if m == 1 else [f"u{j + 1}" for j in range(m)]


def iae_state_columns(proc: Mapping) -> list[str]:
    """``iae_x1 .. iae_xn``: the per-state IAE columns of the sweep and baselines tables."""
    return [f"iae_{c}" for c in state_columns(proc)]


def symbol(name: str) -> str:
    """A variable name for figures: trailing digits as subscripts (``x1`` -> ``x₁``)."""
    m = re.fullmatch(r"(.*?[^0-9_])_?([0-9]+)", name)
    return m.group(1) + m.group(2).translate(_SUBSCRIPT) if m else name


def brackets(unit: str) -> str:
    """`` [unit]`` or nothing for a dimensionless / unknown unit."""
    return f" [{unit}]" if unit else ""


def times_unit(*units: str) -> str:
    """The product of units as text, e.g. ``cm s``; empty factors are left out."""
    return " ".join(u for u in units if u)


def common_unit(variables: Sequence[Mapping]) -> str | None:
    """The unit shared by every variable, or None when they differ."""
    units = {str(v.get("unit", "")) for v in variables}
    return units.pop() if len(units) == 1 else None


def time_unit(proc: Mapping) -> str:
    """The process's time unit (empty when unknown)."""
    return str(proc.get("time_unit", "") or "")


def seconds_per_time_unit(proc: Mapping) -> float | None:
    """Seconds in one time unit of the process (None when the unit is not known here)."""
    return SECONDS_PER_UNIT.get(time_unit(proc))


def _join(items: Sequence[str]) -> str:
    items = list(items)
    return items[0] if len(items) == 1 else ", ".join(items[:-1]) + " and " + items[-1]


def iae_unit(proc: Mapping) -> str | None:
    """The unit of the summed IAE (``cm s``), or None when the states' units differ."""
    unit = common_unit(proc["states"])
    return None if unit is None else times_unit(unit, time_unit(proc))


def iae_unit_text(proc: Mapping) -> str:
    """The IAE's unit for prose: ``cm s``, or ``mixed units: c_A mol/L min + T K min``."""
    unit = iae_unit(proc)
    if unit is not None:
        return unit or "dimensionless"
    terms = [f"{s['name']} {times_unit(s['unit'], time_unit(proc))}".strip()
             for s in proc["states"]]
    return "mixed units: " + " + ".join(terms)


def energy_unit(proc: Mapping) -> str | None:
    """The unit of ``sum u^2 tau_Delta`` (``V² s``), or None when the inputs' units differ."""
    unit = common_unit(proc["inputs"])
    if unit is None:
        return None
    return times_unit(f"{unit}²" if unit else "", time_unit(proc))


def energy_unit_text(proc: Mapping) -> str:
    unit = energy_unit(proc)
    if unit is not None:
        return unit or "dimensionless"
    terms = [f"{v['name']} {times_unit(v['unit'] + '²', time_unit(proc))}"
             for v in proc["inputs"]]
    return "mixed units: " + " + ".join(terms)


def cost_is_input_energy(ctx: Mapping) -> bool:
    """True when the MPC's economic cost is ``||u||^2`` (no ``u_ref`` / ``u_scale``), so that
    ``economic_cost`` equals ``control_energy``."""
    cost = ctx.get("cost") or {}
    ref, scale = cost.get("u_ref"), cost.get("u_scale")
    return (cost.get("cost", "input_energy") == "input_energy"
            and (ref is None or all(float(v) == 0.0 for v in ref))
            and (scale is None or all(float(v) == 1.0 for v in scale)))


def economic_cost_unit(ctx: Mapping, proc: Mapping | None = None) -> str | None:
    """The unit of ``economic_cost`` (None when unknown: a cost other than input energy)."""
    proc = proc or process_of(ctx)
    cost = ctx.get("cost") or {}
    if cost.get("cost", "input_energy") != "input_energy":
        return None
    if cost.get("u_scale") is not None:  # l is dimensionless, scaled by u_scale
        return time_unit(proc) or "dimensionless"
    return energy_unit_text(proc)


def cost_formula(ctx: Mapping) -> str:
    """The MPC's stage cost as a formula, e.g. ``l = |u|^2`` or
    ``l = |(u - u_ref) / u_scale|^2, u_ref = [300.0], u_scale = [10.0]``."""
    cost = ctx.get("cost") or {}
    if cost.get("cost", "input_energy") != "input_energy":
        return f"l = {cost.get('cost')}"
    inner = "u" if cost.get("u_ref") is None else "u - u_ref"
    text = f"l = |({inner}) / u_scale|^2" if cost.get("u_scale") is not None else f"l = |{inner}|^2"
    extra = [f"{k} = {cost[k]}" for k in ("u_ref", "u_scale") if cost.get(k) is not None]
    return ", ".join([text, *extra])


def economic_cost_text(ctx: Mapping, proc: Mapping | None = None) -> str:
    """What ``economic_cost`` is, with its unit, from the MPC's cost in the context."""
    proc = proc or process_of(ctx)
    cost = ctx.get("cost") or {}
    unit = economic_cost_unit(ctx, proc)
    if unit is None:
        return (f"sum of the MPC's stage cost l ({cost.get('cost')}) times tau_Delta over the "
                f"scenario{brackets(times_unit('units of l', time_unit(proc)))}")
    inner = "u" if cost.get("u_ref") is None else "u - u_ref"
    if cost.get("u_scale") is not None:
        l_text = f"|({inner}) / u_scale|^2 (dimensionless)"
    else:
        l_text = f"|{inner}|^2"
    extra = [f"{k} = {cost[k]}" for k in ("u_ref", "u_scale") if cost.get(k) is not None]
    note = f"; {', '.join(extra)}" if extra else " (equal to control_energy)"
    return (f"sum of the MPC's economic cost l = {l_text} times tau_Delta over the scenario "
            f"[{unit}]{note}")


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
                                      "its interval")
    return out


def heat_columns(ctx: Mapping, proc: Mapping | None = None) -> list[tuple[str, str, str]]:
    """``[(column, title, unit)]`` of the sweep heat maps: the IAE (one per state when the
    states' units differ, their sum being only indicative), the control energy (the economic
    cost instead when the MPC's cost is not ``||u||^2``) and the median solve time."""
    proc = proc or process_of(ctx)
    tu = time_unit(proc)
    out = []
    if iae_unit(proc) is None:
        out += [(c, f"IAE of {s['name']}", times_unit(s["unit"], tu))
                for c, s in zip(iae_state_columns(proc), proc["states"], strict=True)]
    else:
        out.append(("iae", "IAE", iae_unit(proc)))
    if cost_is_input_energy(ctx):
        out.append(("control_energy", "control energy", energy_unit_text(proc)))
    else:
        out.append(("economic_cost", "economic cost", economic_cost_unit(ctx, proc) or ""))
    out.append(("median_s", "median solve time", "ms"))
    return out


def wording(proc: Mapping, ctx: Mapping) -> dict[str, Any]:
    """Phrases for the report captions (``context["labels"]``), all from the process and the
    MPC's cost; a few flags (``iae_mixed``, ``economic_is_energy``, ``real_time_line``) let a
    caption say what the figures and tables show."""
    tu = time_unit(proc)
    states = [f"{s['label']} {s['name']}" for s in proc["states"]]
    inputs = [f"{v['label']} {v['name']}" for v in proc["inputs"]]
    panels = states + inputs
    if len(panels) == 3:
        where = ["top", "middle", "bottom"]
        panel_text = _join([f"{p} ({w})" for p, w in zip(panels, where, strict=True)])
    else:
        panel_text = "from top to bottom: " + ", ".join(panels)
    bounds = ctx.get("bounds", {}).get("u", [])
    u_bounds = _join([f"{v['name']} in [{cc.fmt(b[0])}, {cc.fmt(b[1])}]"
                      + (f" {v['unit']}" if v["unit"] else "")
                      for v, b in zip(proc["inputs"], bounds, strict=False)]) if bounds else ""
    su = common_unit(proc["states"])
    heat = heat_columns(ctx, proc)
    if len(heat) == 3:
        heat_text = _join([f"{title} ({unit}, {w})" if unit else f"{title} ({w})"
                           for (_, title, unit), w in zip(heat, ["left", "middle", "right"],
                                                          strict=True)])
    else:
        heat_text = "from left to right: " + ", ".join(
            f"{title} ({unit})" if unit else title for _, title, unit in heat)
    dt = float(ctx.get("dt", float("nan")))
    per = seconds_per_time_unit(proc)
    period = f"{cc.fmt(dt)} {tu}".strip()
    if per is not None and tu != "s":
        period += f" = {cc.fmt(dt * per)} s"
    return {
        "model": str(proc.get("model", "")),
        "time_unit": tu or "time units",
        "states": _join(states),
        "state_names": ", ".join(s["name"] for s in proc["states"]),
        "state_units": su if su is not None else ", ".join(
            f"{s['name']} in {s['unit'] or '1'}" for s in proc["states"]),
        "inputs": _join(inputs),
        "input_names": ", ".join(v["name"] for v in proc["inputs"]),
        "input_bounds": u_bounds,
        "panels": panel_text,
        "iae_unit": iae_unit_text(proc),
        "iae_mixed": iae_unit(proc) is None,
        "iae_columns": ", ".join(iae_state_columns(proc)),
        "energy_unit": energy_unit_text(proc),
        "economic_cost": economic_cost_text(ctx, proc),
        "economic_unit": economic_cost_unit(ctx, proc) or "units of l times the time unit",
        "cost_formula": cost_formula(ctx),
        "economic_is_energy": cost_is_input_energy(ctx),
        "heat_panels": heat_text,
        "control_period": period,
        "real_time_line": per is not None,
    }


# ----------------------------------------------------------------------------- context
def single_timescale_run_id(cfg: Mapping) -> str | None:
    """The run that is ``MPC(tau_Delta)`` at the main MPC's ``k_hat`` (Table I's second row):
    ``baseline-single_timescale`` when configured, else ``scaling/single-k{k_hat}``."""
    ids = [r["id"] for r in cc.runs(cfg)]
    k_main = cc.predicted_steps(cc.segments(cfg), float(cfg["plant"]["dt"]))
    for rid in ("baseline-single_timescale", f"scaling/single-k{k_main}"):
        if rid in ids:
            return rid
    return None


def study_context(cfg: Mapping) -> dict:
    """The config slice the stage-4 tables and figures depend on (their Snakemake ``params``
    and the ``config`` of every sidecar / figure metadata).

    ``process`` is the plant's :meth:`ccmpc.models.Process.describe` (names, labels, units),
    ``cost`` the MPC's economic cost, ``labels`` the phrases of the report captions
    (:func:`wording`), ``scenarios`` the named scenarios and ``scenario_runs`` their runs
    (``{run_id, scenario, base}``, :func:`ccmpc.config.scenario_runs`).
    """
    plant = cfg["plant"]
    process = make_process(plant["model"], plant.get("params"),
                           plant.get("discretisation", "euler")).describe()
    cost = {k: cfg["mpc"][k] for k in ("cost", "u_ref", "u_scale")
            if cfg["mpc"].get(k) is not None}
    ctx = {
        "dt": float(cfg["plant"]["dt"]),
        "beta": float(cfg["mpc"]["beta"]),
        "segments": cc.segments(cfg),
        "predicted_steps": cc.predicted_steps(cc.segments(cfg), float(cfg["plant"]["dt"])),
        "baselines": list(cfg.get("baselines", [])),
        "sweep": dict(cfg["sweep"]),
        "sweep_points": cc.sweep_points(cfg),
        "scaling": dict(cfg.get("scaling", {})),
        "scaling_points": cc.scaling_points(cfg),
        "single_timescale_run": single_timescale_run_id(cfg),
        "scenario": dict(cfg["scenario"]),
        "scenarios": {sid: dict(scen) for sid, scen in cfg.get("scenarios", {}).items()},
        "scenario_runs": [{"run_id": r["id"], "scenario": r["scenario"], "base": r["base"]}
                          for r in cc.scenario_runs(cfg)],
        "robustness": copy.deepcopy(dict(cfg.get("robustness", {}))),
        "robustness_runs": [{"run_id": r["id"], "case": r["robustness"], "base": r["base"]}
                            for r in cc.robustness_runs(cfg)],
        "bounds": dict(cfg["bounds"]),
        "runs": [r["id"] for r in cc.runs(cfg)],
        "process": process,
        "cost": cost,
    }
    ctx["labels"] = wording(process, ctx)
    return ctx


# Names of the stage-4 artifacts (the workflow's rules and the report use these).
TABLES = {"computation_time": "Table I: computation time",
          "baselines": "main MPC against the baselines",
          "sweep": "parameter sweep",
          "solve_time_scaling": "solve time against k_hat and p",
          "scenarios": "named scenarios (main and baselines)",
          "equal_effort": "equal effort and equal lookahead",
          "robustness": "model mismatch, disturbance and noise",
          "scenario_sweep": "the sweep on each scenario"}
FIGURES = {"simulation": "simulation (the paper's figure)",
           "distance": "distance against the envelope",
           "sweep_heatmaps": "sweep heat maps",
           "solve_time_scaling": "solve time against k_hat and p",
           "equal_effort": "equal effort and equal lookahead",
           "scenario_sweep": "the sweep's energy cost on each scenario"}
HEADLINE_FILE = "results/tables/headline.html"
SWEPT_PARAMETERS = ("beta", "N1", "tau1", "N2", "tau2")


def table_file(name: str, ext: str = "csv") -> str:
    """``results/tables/<name>.<ext>`` (``csv``, ``meta.json`` or ``html``)."""
    return f"results/tables/{name}.{ext}"


def growth_file() -> str:
    """The measured growth of the scaling study as an HTML fragment (:func:`write_table`)."""
    return table_file("solve_time_scaling_growth", "html")


def figure_file(name: str, ext: str = "png") -> str:
    """``results/figures/<name>.<ext>`` (``png`` or ``svg``)."""
    return f"results/figures/{name}.{ext}"


def scenario_figure_file(scenario_id: str, ext: str = "png") -> str:
    """``results/figures/scenario-<id>.<ext>``: the simulation figure of a named scenario."""
    return figure_file(f"scenario-{scenario_id}", ext)


def scenario_runs_of(ctx: Mapping, scenario_id: str, sweep: bool = False) -> list[dict]:
    """The runs of the named scenario ``scenario_id`` in the context, ``{run_id, scenario,
    base}`` in config order (the inputs of its figure); its sweep runs only with ``sweep``."""
    return [dict(r) for r in ctx.get("scenario_runs", []) if r["scenario"] == scenario_id
            and (sweep or not r["base"].startswith("sweep/"))]


def sweep_run_figure(point_id: str) -> str:
    """The diagnostic figure of one sweep run."""
    return f"results/figures/sweep_runs/{point_id}.png"


def verification_file(tau: float, beta: float) -> str:
    """Path of the stage-2 summary of ``(tau, beta)``."""
    return cc.metric_file(tau, beta).replace("results/metrics/", "results/verification/")


def sweep_point_labels(point: Mapping, sweep: Mapping) -> dict[str, str]:
    """Report labels of a sweep point: one per parameter listed in the config's ``sweep``."""
    segs = point["segments"]
    values = {"beta": point["beta"], "N1": segs[0]["N"], "tau1": segs[0]["tau"]}
    if len(segs) > 1:
        values.update(N2=segs[1]["N"], tau2=segs[1]["tau"])
    return {k: cc.fmt(values[k]) if k.startswith(("beta", "tau")) else str(int(values[k]))
            for k in SWEPT_PARAMETERS if k in sweep and k in values}


def stage4_outputs(cfg: Mapping) -> list[str]:
    """Every final output of stage 4 for ``cfg`` (the workflow's ``STAGE4_OUTPUTS``)."""
    return ([table_file(n, e) for n in TABLES for e in ("csv", "meta.json", "html")]
            + [HEADLINE_FILE, growth_file()]
            + [figure_file(n, e) for n in FIGURES for e in ("png", "svg")]
            + [scenario_figure_file(sid, e) for sid in cfg.get("scenarios", {})
               for e in ("png", "svg")]
            + [sweep_run_figure(p["id"]) for p in cc.sweep_points(cfg)])


def load_json_files(paths: Iterable[str | Path]) -> dict[str, Any]:
    """``{path: json}`` for every path (each validated as JSON by :func:`ccmpc.io.read_json`)."""
    return {str(p): io.read_json(p) for p in paths}


def summaries_by_run(summaries: Iterable[Mapping]) -> dict[str, Mapping]:
    """Summaries keyed by their ``run_id``."""
    return {str(s["run_id"]): s for s in summaries}


# ----------------------------------------------------------------------------- tables
def with_state_iae(columns: Sequence[str], proc: Mapping) -> list[str]:
    """``columns`` with the per-state IAE columns ``iae_x1 .. iae_xn`` right after ``iae``."""
    out = []
    for c in columns:
        out.append(c)
        if c == "iae":
            out += iae_state_columns(proc)
    return out


def iae_per_state(summary: Mapping, proc: Mapping) -> dict[str, float]:
    """``{iae_x1: ..., iae_xn: ...}`` from the summary's ``iae_per_state`` (NaN if absent)."""
    values = summary.get("iae_per_state") or []
    cols = iae_state_columns(proc)
    if len(values) != len(cols):
        values = [None] * len(cols)
    return {c: _num(v) for c, v in zip(cols, values, strict=True)}


def computation_time_table(ctx: Mapping, summaries: Mapping[str, Mapping]) -> pd.DataFrame:
    """The paper's Table I: ``MPC(tau_1,tau_2)`` (the main run) and ``MPC(tau_Delta)`` at the
    same ``k_hat``, per-step solve-time statistics from the closed-loop runs.

    Raises ``ValueError`` when the two runs do not predict the same number of plant steps.
    """
    dt = float(ctx["dt"])
    tu = time_unit(process_of(ctx))
    rows = []
    ids = ["main"] + ([ctx["single_timescale_run"]] if ctx.get("single_timescale_run") else [])
    for rid in ids:
        summ = summaries.get(rid)
        segs = run_segments(summ) if summ else []
        if not segs:
            segs = (
                ctx["segments"]
                if rid == "main"
                else [{"tau": dt, "N": int(ctx["predicted_steps"]), "beta": ctx["beta"]}]
            )
        status, _ = run_status(summ)
        rows.append(
            {
                "method": method_label(segs),
                "segments": segments_label(segs, tu),
                "predicted_steps": cc.predicted_steps(segs, dt),
                **solve_times(summ or {}),
                "solved_fraction": solved_fraction(summ or {}),
                "newton_fraction": newton_fraction(summ or {}),
                "status": status,
            }
        )
    if len({r["predicted_steps"] for r in rows}) > 1:
        raise ValueError(
            "Table I: the runs predict different numbers of plant steps "
            f"({', '.join(str(r['predicted_steps']) for r in rows)})"
        )
    ref = rows[0]["mean_s"]
    for r in rows:
        r["mean_ratio"] = _ratio(r["mean_s"], ref)
    return pd.DataFrame(rows, columns=COMPUTATION_TIME_COLUMNS)


def sweep_table(
    ctx: Mapping,
    summaries: Mapping[str, Mapping],
    metrics: Mapping[str, Mapping],
    verifications: Mapping[str, Mapping],
) -> pd.DataFrame:
    """One row per sweep point (every combination of the sweep lists), in config order.

    ``metrics`` / ``verifications`` are ``{path: json}`` of ``tau{tau}_beta{beta}.json`` files.
    A point whose synthesis was not certified shows ``synthesis_status`` and ``reason``.
    """
    dt = float(ctx["dt"])
    proc = process_of(ctx)
    met = key_by_tau_beta(metrics)
    ver = key_by_tau_beta(verifications)
    rows = []
    for point in ctx["sweep_points"]:
        segs = point["segments"]
        rid = f"sweep/{point['id']}"
        summ = summaries.get(rid)
        status, reason = run_status(summ)
        syn, syn_reason = synthesis_status(segs, met)
        if status != "completed" and syn != _CERTIFIED:
            reason = syn_reason  # the stage-1 status and detail: more specific than stage 3's
        fracs = [
            verification_fraction(ver.get((cc.fmt(s["tau"]), cc.fmt(s["beta"])))) for s in segs
        ]
        frac = min(fracs) if fracs and all(math.isfinite(f) for f in fracs) else NAN
        s2 = segs[1] if len(segs) > 1 else {"N": None, "tau": NAN}
        summ = summ or {}
        rows.append(
            {
                "beta": float(point["beta"]),
                "N1": int(segs[0]["N"]),
                "N2": None if s2["N"] is None else int(s2["N"]),
                "tau1": float(segs[0]["tau"]),
                "tau2": float(s2["tau"]),
                "predicted_steps": cc.predicted_steps(segs, dt),
                "synthesis_status": syn,
                "verification_feasible_fraction": frac,
                "iae": _num(summ.get("iae")),
                **iae_per_state(summ, proc),
                "control_energy": _num(summ.get("control_energy")),
                "economic_cost": _num(summ.get("economic_cost")),
                **{k: v for k, v in solve_times(summ).items() if k != "max_s"},
                "solved_fraction": solved_fraction(summ),
                "failed_steps": failed_steps(summ),
                "audit_fraction": _num(summ.get("audit_fraction")),
                "status": status,
                "reason": reason,
                "run_id": rid,
            }
        )
    df = pd.DataFrame(rows, columns=with_state_iae(SWEEP_COLUMNS, proc))
    df["N2"] = df["N2"].astype("Int64")
    df["failed_steps"] = df["failed_steps"].astype("Int64")
    return df


def baselines_table(ctx: Mapping, summaries: Mapping[str, Mapping]) -> pd.DataFrame:
    """The main MPC against each configured baseline on the same scenario."""
    dt = float(ctx["dt"])
    proc = process_of(ctx)
    rows = []
    for role in ["main"] + list(ctx["baselines"]):
        rid = "main" if role == "main" else f"baseline-{role}"
        summ = summaries.get(rid)
        status, reason = run_status(summ)
        s = summ or {}
        rows.append(
            {
                **_run_row(s, role, dt, proc),
                "run_id": rid,
                **solve_times(s),
                "status": status,
                "reason": reason,
            }
        )
    main = rows[0]
    for r in rows:
        r["iae_vs_main"] = _ratio(r["iae"], main["iae"])
        r["control_energy_vs_main"] = _ratio(r["control_energy"], main["control_energy"])
        r["median_s_vs_main"] = _ratio(r["median_s"], main["median_s"])
    df = pd.DataFrame(rows, columns=with_state_iae(BASELINES_COLUMNS, proc))
    for col in ("predicted_steps", "failed_steps", "relaxed_steps", "fallback_steps"):
        df[col] = df[col].astype("Int64")
    df["all_targets_within_1pct"] = df["all_targets_within_1pct"].astype("boolean")
    return df


def _run_row(s: Mapping, role: str, dt: float, proc: Any) -> dict:
    """The columns a run's row shares in the baselines and scenarios tables: its controller
    (``role``) and method, horizon, tracking, cost and solver outcome, from its summary ``s``."""
    segs = run_segments(s)
    controller = s.get("controller") or ("mpc" if role in ("main", "single_timescale") else role)
    within = s.get("all_targets_within_1pct")
    return {
        "controller": role,
        "method": method_label(segs, controller) if segs else "",
        "predicted_steps": cc.predicted_steps(segs, dt) if segs else None,
        "iae": _num(s.get("iae")),
        **iae_per_state(s, proc),
        "control_energy": _num(s.get("control_energy")),
        "economic_cost": _num(s.get("economic_cost")),
        "solved_fraction": solved_fraction(s),
        "failed_steps": failed_steps(s),
        "relaxed_steps": s.get("relaxed_steps"),
        "fallback_steps": s.get("fallback_steps"),
        "audit_fraction": _num(s.get("audit_fraction")),
        "all_targets_within_1pct": None if within is None else bool(within),
    }


def _role(base_id: str) -> str:
    """``main`` or the baseline's name of a base run id (``baseline-<name>``)."""
    return base_id.removeprefix("baseline-")


def scenarios_table(ctx: Mapping, summaries: Mapping[str, Mapping]) -> pd.DataFrame:
    """One row per run of a named scenario (``ctx["scenario_runs"]``, config order): tracking,
    cost, solver outcome, the independent audit (held fraction, worst ratio against
    ``sqrt(1 - beta)``) and plan check (violating / checked steps, worst planned ratio) and the
    per-step solve time. Empty (with its columns) when the config names no scenario."""
    dt = float(ctx["dt"])
    proc = process_of(ctx)
    rows = []
    for entry in ctx.get("scenario_runs", []):
        if entry["base"].startswith("sweep/"):  # in the scenario_sweep table
            continue
        rid = entry["run_id"]
        summ = summaries.get(rid)
        status, reason = run_status(summ)
        s = summ or {}
        audit = s.get("audit") or {}
        plan = s.get("plan_check") or {}
        rows.append(
            {
                "run_id": rid,
                "scenario": entry["scenario"],
                **_run_row(s, _role(entry["base"]), dt, proc),
                "audit_worst_ratio": _num(audit.get("worst_ratio")),
                "audit_required_ratio": _num(audit.get("required_ratio")),
                "plan_violating_steps": plan.get("violating_steps"),
                "plan_checked_steps": plan.get("checked_steps"),
                "plan_worst_ratio": _num(plan.get("worst_ratio")),
                "plan_excess_max": _num(s.get("plan_excess_max")),
                **{k: v for k, v in solve_times(s).items() if k in ("median_s", "p95_s")},
                "status": status,
                "reason": reason,
            }
        )
    df = pd.DataFrame(rows, columns=with_state_iae(SCENARIOS_COLUMNS, proc))
    for col in ("predicted_steps", "failed_steps", "relaxed_steps", "fallback_steps",
                "plan_violating_steps", "plan_checked_steps"):
        df[col] = df[col].astype("Int64")
    df["all_targets_within_1pct"] = df["all_targets_within_1pct"].astype("boolean")
    return df


def priced_cost(s: Mapping) -> float:
    """The ``energy_cost`` column: the closed loop's economic cost ``sum_k pbar_k l(x_k, u_k)
    tau_Delta`` at the scenario's price (:func:`ccmpc.simulate.summarise`'s
    ``economic_cost``; for the paper's ``l = ||u||^2`` the priced input energy
    ``sum pbar_k |u_k|^2 tau_Delta``)."""
    return _num(s.get("economic_cost", s.get("energy_cost", s.get("control_energy"))))


def _scenario_run_id(scenario: str, base: str) -> str:
    return base if scenario == PAPER_SCENARIO else cc.scenario_run_id(scenario, base)


def _lookahead(segs: list[dict], dt: float, controller: str) -> tuple[int, float]:
    """``(decisions, lookahead)`` of a run: ``sum_i N_i`` and ``k_hat tau_Delta``; the
    contraction controller has no decisions and looks one step ahead."""
    if controller == "contraction_controller" or not segs:
        return 0, dt
    return sum(int(x["N"]) for x in segs), cc.predicted_steps(segs, dt) * dt


def equal_effort_table(ctx: Mapping, summaries: Mapping[str, Mapping]) -> pd.DataFrame:
    """Equal effort and equal lookahead (issue 12): on the paper's scenario and on every named
    scenario, the main ``MPC(tau_1,tau_2)`` against ``MPC(tau_Delta)`` with the same number of
    decisions (``short_horizon``) and with the same lookahead (``single_timescale``), and the
    contraction controller, each where configured and run on that scenario: energy cost
    (priced where the scenario has a price), IAE, solve time, audit."""
    dt = float(ctx["dt"])
    roles = [r for r in EQUAL_EFFORT_ROLES if r == "main" or r in ctx["baselines"]]
    scen_runs = {(r["scenario"], r["base"]) for r in ctx.get("scenario_runs", [])}
    rows = []
    for scen in [PAPER_SCENARIO, *ctx.get("scenarios", {})]:
        first = None
        for role in roles:
            base = "main" if role == "main" else f"baseline-{role}"
            if scen != PAPER_SCENARIO and (scen, base) not in scen_runs:
                continue
            rid = _scenario_run_id(scen, base)
            summ = summaries.get(rid)
            status, reason = run_status(summ)
            s = summ or {}
            segs = run_segments(s)
            controller = s.get("controller") or ("contraction_controller"
                                                 if role == "contraction_controller" else "mpc")
            decisions, lookahead = _lookahead(segs, dt, controller)
            row = {
                "controller": role,
                "scenario": scen,
                "decisions": decisions,
                "lookahead_s": lookahead,
                "energy_cost": priced_cost(s),
                "iae": _num(s.get("iae")),
                **{k: v for k, v in solve_times(s).items() if k in ("median_s", "p95_s")},
                "audit_fraction": _num(s.get("audit_fraction")),
                "method": method_label(segs, controller) if segs else "",
                "run_id": rid,
                "control_energy": _num(s.get("control_energy")),
                "relaxed_steps": s.get("relaxed_steps"),
                "fallback_steps": s.get("fallback_steps"),
                "status": status,
                "reason": reason,
            }
            if first is None:
                first = row
            row["energy_cost_vs_main"] = (_ratio(row["energy_cost"], first["energy_cost"])
                                          if first["controller"] == "main" else NAN)
            rows.append(row)
    df = pd.DataFrame(rows, columns=EQUAL_EFFORT_COLUMNS)
    for col in ("decisions", "relaxed_steps", "fallback_steps"):
        df[col] = df[col].astype("Int64")
    return df


def _noise_text(std: Any) -> str:
    if std is None:
        return "0"
    vals = np.atleast_1d(np.asarray(std, float))
    return f"{vals[0]:g}" if np.all(vals == vals[0]) else ";".join(f"{v:g}" for v in vals)


def robustness_table(ctx: Mapping, summaries: Mapping[str, Mapping]) -> pd.DataFrame:
    """Model mismatch, disturbances and noise (issue 12): one row per robustness run
    (``ctx["robustness_runs"]``), the audit measured on the real plant state (how often
    ``d(x_k+1) <= sqrt(1 - beta) d(x_k)`` still holds, the worst ratio where it fails)."""
    rows = []
    for entry in ctx.get("robustness_runs", []):
        rid = entry["run_id"]
        case = ctx["robustness"]["cases"][entry["case"]]
        summ = summaries.get(rid)
        status, reason = run_status(summ)
        s = summ or {}
        audit = s.get("audit") or {}
        nominal = summaries.get(entry["base"]) or {}
        dist = case.get("disturbance")
        rows.append({
            "run": rid,
            "plant": case.get("plant", "exact"),
            "disturbance": disturbance_text(dist),
            "noise_std": _noise_text(case.get("noise_std")),
            "seed": int(case.get("seed", 0)),
            "iae": _num(s.get("iae")),
            "relaxed_steps": s.get("relaxed_steps"),
            "audit_fraction": _num(s.get("audit_fraction")),
            "worst_ratio": _num(audit.get("worst_ratio")),
            "inputs_in_U": s.get("inputs_in_U"),
            "controller": _role(entry["base"]),
            "case": entry["case"],
            "iae_vs_nominal": _ratio(_num(s.get("iae")), _num(nominal.get("iae"))),
            "audit_eligible_steps": audit.get("eligible_steps"),
            "audit_held_steps": audit.get("held_steps"),
            "audit_required_ratio": _num(audit.get("required_ratio")),
            "fallback_steps": s.get("fallback_steps"),
            "all_targets_within_1pct": s.get("all_targets_within_1pct"),
            "status": status,
            "reason": reason,
        })
    df = pd.DataFrame(rows, columns=ROBUSTNESS_COLUMNS)
    for col in ("seed", "relaxed_steps", "audit_eligible_steps", "audit_held_steps",
                "fallback_steps"):
        df[col] = df[col].astype("Int64")
    for col in ("inputs_in_U", "all_targets_within_1pct"):
        df[col] = df[col].astype("boolean")
    return df


def scenario_sweep_table(ctx: Mapping, summaries: Mapping[str, Mapping]) -> pd.DataFrame:
    """The sweep on the paper's scenario and on every named scenario that repeats it (runs
    ``sweep``), with each point's energy cost and IAE relative to the best point of the same
    scenario and ``beta``: how much the multi-timescale horizon (``N2``, ``tau2``) matters."""
    dt = float(ctx["dt"])
    swept = {r["scenario"] for r in ctx.get("scenario_runs", [])
             if r["base"].startswith("sweep/")}
    rows = []
    for scen in [PAPER_SCENARIO, *[sid for sid in ctx.get("scenarios", {}) if sid in swept]]:
        for point in ctx["sweep_points"]:
            segs = point["segments"]
            rid = _scenario_run_id(scen, f"sweep/{point['id']}")
            summ = summaries.get(rid)
            status, reason = run_status(summ)
            s = summ or {}
            s2 = segs[1] if len(segs) > 1 else {"N": None, "tau": NAN}
            rows.append({
                "scenario": scen,
                "beta": float(point["beta"]),
                "N2": None if s2["N"] is None else int(s2["N"]),
                "tau2": float(s2["tau"]),
                "predicted_steps": cc.predicted_steps(segs, dt),
                "decisions": sum(int(x["N"]) for x in segs),
                "energy_cost": priced_cost(s),
                "iae": _num(s.get("iae")),
                "relaxed_steps": s.get("relaxed_steps"),
                "audit_fraction": _num(s.get("audit_fraction")),
                "median_s": solve_times(s).get("median_s", NAN),
                "run_id": rid,
                "status": status,
                "reason": reason,
            })
    df = pd.DataFrame(rows, columns=SCENARIO_SWEEP_COLUMNS)
    done = df["status"] == "completed"
    for col in ("energy_cost", "iae"):
        best = df[done].groupby(["scenario", "beta"])[col].min()
        ref = [best.get((sc, b), NAN) for sc, b in zip(df["scenario"], df["beta"], strict=True)]
        df[f"{col}_vs_best"] = df[col].to_numpy(float) / np.asarray(ref, float) - 1.0
    for col in ("N2", "relaxed_steps"):
        df[col] = df[col].astype("Int64")
    return df


def scaling_table(ctx: Mapping, summaries: Mapping[str, Mapping]) -> pd.DataFrame:
    """Per-step solve time of every point of the scaling study (``ctx["scaling_points"]``,
    :func:`ccmpc.config.scaling_points`), one row per series and horizon: ``single-timescale``
    (``MPC(tau_Delta)`` against ``k_hat``), ``multi-timescale`` (the main segments with the last
    ``N`` varied) and ``timescales`` (``p`` segments at one ``k_hat``). A point that reuses
    another run (``main``, a baseline, a sweep run) shows that run's id. The fitted growth of
    each series is :func:`scaling_growth` of this table."""
    dt = float(ctx["dt"])
    tu = time_unit(process_of(ctx))
    rows = []
    for point in ctx.get("scaling_points", []):
        rid = point["run_id"]
        summ = summaries.get(rid)
        segs = point["segments"]
        status, _ = run_status(summ)
        rows.append(
            {
                "series": point["series"],
                "p": int(point["p"]),
                "method": method_label(segs),
                "run_id": rid,
                "segments": segments_label(segs, tu),
                "betas": ", ".join(cc.fmt(seg["beta"]) for seg in segs),
                "predicted_steps": cc.predicted_steps(segs, dt),
                "decisions": int(sum(int(seg["N"]) for seg in segs)),
                **solve_times(summ or {}),
                "solved_fraction": solved_fraction(summ or {}),
                "newton_fraction": newton_fraction(summ or {}),
                "status": status,
            }
        )
    df = pd.DataFrame(rows, columns=SCALING_COLUMNS)
    order = {name: i for i, name in enumerate(cc.SCALING_SERIES)}
    df = df.assign(_order=df["series"].map(order)).sort_values(
        ["_order", "p", "predicted_steps", "run_id"], kind="stable", ignore_index=True)
    return df.drop(columns="_order")


def power_law_fit(x: Sequence[float], y: Sequence[float]) -> dict[str, Any]:
    """Least squares of ``log y = log c + b log x``: ``{exponent b, prefactor c, r2, points}``
    (NaN exponent and prefactor with fewer than two distinct positive ``x``)."""
    xa, ya = np.asarray(x, float), np.asarray(y, float)
    ok = np.isfinite(xa) & np.isfinite(ya) & (xa > 0) & (ya > 0)
    xa, ya = xa[ok], ya[ok]
    out: dict[str, Any] = {"exponent": NAN, "prefactor": NAN, "r2": NAN, "points": int(xa.size),
                           "x_min": float(xa.min()) if xa.size else NAN,
                           "x_max": float(xa.max()) if xa.size else NAN}
    if np.unique(xa).size < 2:
        return out
    lx, ly = np.log(xa), np.log(ya)
    b, a = np.polyfit(lx, ly, 1)
    resid = ly - (a + b * lx)
    ss = float(((ly - ly.mean()) ** 2).sum())
    out.update(exponent=float(b), prefactor=float(math.exp(a)),
               r2=float(1.0 - float((resid ** 2).sum()) / ss) if ss > 0 else NAN)
    return out


def scaling_growth(df: pd.DataFrame) -> list[dict[str, Any]]:
    """The measured growth of each series of the scaling table: median solve time
    ``t = c x^b`` fitted by least squares in log-log (:func:`power_law_fit`) over the completed
    runs, ``x`` the series' variable (:data:`SCALING_FITS`: ``k_hat``, the decisions ``N``, or
    ``p``). Each entry: ``{series, method, against, column, exponent, prefactor_s, r2, points,
    x_min, x_max}``; ``prefactor_s`` is ``c`` in seconds (the time at ``x = 1``)."""
    out = []
    for series, columns in SCALING_FITS.items():
        sub = df[df["series"] == series]
        if sub.empty:
            continue
        done = sub[(sub["status"] == "completed")]
        methods = list(dict.fromkeys(sub["method"]))
        for col in columns:
            fit = power_law_fit(done[col].to_numpy(float), done["median_s"].to_numpy(float))
            out.append({"series": series, "method": ", ".join(methods),
                        "against": FIT_VARIABLE[col], "column": col,
                        "statistic": "median_s", "exponent": fit["exponent"],
                        "prefactor_s": fit["prefactor"], "r2": fit["r2"],
                        "points": fit["points"], "x_min": fit["x_min"], "x_max": fit["x_max"]})
    return out


def fit_label(fit: Mapping[str, Any], symbol: str | None = None) -> str:
    """``0.91 ms · k_hat^1.42`` (``symbol`` replaces the variable's name); ``no fit`` when the
    series has fewer than two distinct points."""
    b, c = _num(fit.get("exponent")), _num(fit.get("prefactor_s"))
    if not (math.isfinite(b) and math.isfinite(c)):
        return "no fit (fewer than two completed runs)"
    return f"{1e3 * c:.3g} ms · {symbol or fit['against']}^{b:.2f}"


def _fmt_range(lo: float, hi: float) -> str:
    return f"{lo:g}" if lo == hi else f"{lo:g}–{hi:g}"


def growth_sentences(df: pd.DataFrame, growth: Sequence[Mapping] | None = None) -> list[str]:
    """The measured growth in words, one sentence per series (plain text, for the report):
    the fitted power law, its R² and range, and the ratio of the series at their largest
    common ``k_hat``."""
    growth = scaling_growth(df) if growth is None else growth
    out = []
    for fit in growth:
        series, against = fit["series"], fit["against"]
        what = {"single-timescale": "single-timescale", "multi-timescale": "multi-timescale",
                "timescales": "timescales"}.get(series, series)
        if series == "timescales":
            ks = sorted(set(df.loc[df["series"] == series, "predicted_steps"].astype(int)))
            what = f"number of timescales p at k_hat = {', '.join(map(str, ks))}"
        else:
            what = f"{what} {fit['method']}"
        if against == "N":
            what += ", against its decisions N = Σ N_i"
        values = ""
        if series == "timescales":  # three points or so: the values say more than a fit
            done = df[(df["series"] == series) & (df["status"] == "completed")]
            values = ", ".join(f"{1e3 * float(r['median_s']):.3g} ms ({r['method']}, p = "
                               f"{int(r['p'])}, N = {int(r['decisions'])})"
                               for _, r in done.sort_values("p").iterrows()
                               if math.isfinite(_num(r["median_s"])))
            values = f"median {values}; " if values else ""
        if not math.isfinite(_num(fit["exponent"])):
            out.append(f"{what}: {values}no fit ({fit['points']} completed run(s)).")
            continue
        r2 = _num(fit["r2"])
        fit_text = "log-log fit t ≈" if values else "median t ≈"
        out.append(f"{what}: {values}{fit_text} {fit_label(fit)} (R² = {r2:.3f}, "
                   f"{fit['points']} runs, {against} = "
                   f"{_fmt_range(fit['x_min'], fit['x_max'])}).")
    done = df[(df["status"] == "completed") & df["median_s"].notna()]
    single = done[done["series"] == "single-timescale"].set_index("predicted_steps")["median_s"]
    multi = done[done["series"] == "multi-timescale"].set_index("predicted_steps")["median_s"]
    common = sorted(set(single.index) & set(multi.index))
    if common:
        k = common[-1]
        ratio = _ratio(float(single.loc[k]), float(multi.loc[k]))
        out.append(f"At k_hat = {k} the single-timescale median is {ratio:.3g} times the "
                   f"multi-timescale one ({1e3 * float(single.loc[k]):.3g} ms against "
                   f"{1e3 * float(multi.loc[k]):.3g} ms).")
    return out


def growth_html(df: pd.DataFrame, growth: Sequence[Mapping] | None = None) -> str:
    """An HTML fragment stating the measured growth (:func:`growth_sentences`), for the
    report captions of the scaling table and figure."""
    items = "".join(f"<li>{html.escape(t)}</li>" for t in growth_sentences(df, growth))
    return ('<div class="ccmpc-growth" style="font-family:sans-serif;font-size:0.9em">'
            "<b>Measured growth</b> (least squares of log median solve time on log k_hat, "
            f"per series; data in solve_time_scaling.csv):<ul>{items}</ul></div>\n")


# ----------------------------------------------------------------------------- output
_TITLES = {
    "computation_time": "Table I: computation time per step",
    "sweep": "Parameter sweep (beta x N2 x tau2)",
    "baselines": "Main MPC against the baselines",
    "solve_time_scaling": "Per-step solve time against predicted steps k_hat and timescales p",
    "scenarios": "Named scenarios: the main MPC and baselines on further target sequences",
    "equal_effort": "Equal solve effort and equal lookahead: energy cost, tracking, solve time",
    "robustness": "Model mismatch, an unmeasured disturbance and measurement noise",
    "scenario_sweep": "The (beta, N2, tau2) sweep on each scenario: does the horizon matter?",
}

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
_SHORT = {
    "predicted_steps": "k_hat",
    "verification_feasible_fraction": "verified feasible",
    "synthesis_status": "synthesis",
    "solved_fraction": "solved",
    "audit_fraction": "audit held",
    "all_targets_within_1pct": "within 1 %",
    "mean_ratio": "× MPC(τ1,τ2)",
    "relaxed_steps": "relaxed",
    "fallback_steps": "fallback",
    "failed_steps": "failed",
    "decisions": "N = Σ Nᵢ",
    "newton_fraction": "Newton",
    "audit_worst_ratio": "worst audit ratio",
    "audit_required_ratio": "√(1−β)",
    "plan_violating_steps": "plan violating",
    "plan_checked_steps": "plan checked",
    "lookahead_s": "lookahead",
    "energy_cost": "energy cost",
    "energy_cost_vs_main": "× main",
    "energy_cost_vs_best": "energy vs best",
    "iae_vs_best": "IAE vs best",
    "iae_vs_nominal": "IAE × nominal",
    "audit_eligible_steps": "audited",
    "audit_held_steps": "held",
    "worst_ratio": "worst ratio",
    "inputs_in_U": "u in U",
    "noise_std": "noise σ",
    "plan_excess_max": "max plan excess",
}


def short_headers(ctx: Mapping | None) -> dict[str, str]:
    """HTML column headers; those with units come from the process in ``ctx``."""
    out = dict(_SHORT)
    if ctx is None:
        return out
    proc = process_of(ctx)
    unit = iae_unit(proc)
    out["iae"] = "IAE" + (brackets(unit) if unit is not None else " (Σ, mixed units)")
    for col, st in zip(iae_state_columns(proc), proc["states"], strict=True):
        out[col] = f"IAE {st['name']}{brackets(times_unit(st['unit'], time_unit(proc)))}"
    energy = energy_unit(proc)
    out["control_energy"] = "energy" + (brackets(energy) if energy is not None
                                        else " (mixed units)")
    eco = economic_cost_unit(ctx, proc)
    out["economic_cost"] = "economic cost" + (brackets(eco) if eco else "")
    out["tau1"] = f"tau1{brackets(time_unit(proc))}"
    out["tau2"] = f"tau2{brackets(time_unit(proc))}"
    return out


def html_columns(name: str, ctx: Mapping | None, columns: Sequence[str] | None = None
                 ) -> list[str]:
    """The columns of the HTML rendering: per-state IAE when the states' units differ (their
    sum is then only indicative) and the economic cost when it is not the control energy."""
    cols = list(columns or _HTML_COLUMNS.get(name, []))
    if ctx is None:
        return cols
    proc = process_of(ctx)
    out = []
    for c in cols:
        out.append(c)
        if c == "iae" and iae_unit(proc) is None:
            out += iae_state_columns(proc)
        if c == "control_energy" and not cost_is_input_energy(ctx):
            out.append("economic_cost")
    return out


def _cell(col: str, value: Any) -> str:
    if value is None or value is pd.NA or (isinstance(value, float) and math.isnan(value)):
        return "–"
    if col.endswith("_s") and isinstance(value, (int, float)):
        return f"{1e3 * value:.3g}"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        if col.endswith("fraction"):
            return f"{value:.3f}"
        if col.startswith(("audit_", "plan_")) and col.endswith("ratio"):
            return f"{value:.4f}"  # against sqrt(1 - beta): two decimals would hide a breach
        if col.endswith(("ratio", "_vs_main")):
            return f"{value:.2f}"
        return f"{value:.4g}"
    return str(value)


_TH = "padding:2px 6px;border-bottom:1px solid #888;text-align:left;white-space:nowrap"
_TD = "padding:2px 6px;border-bottom:1px solid #ccc;white-space:nowrap"


def to_html(name: str, df: pd.DataFrame, columns: Sequence[str] | None = None,
            title: str | None = None, context: Mapping | None = None,
            note: str = "") -> str:
    """A rounded HTML table of ``df`` (solve times in ms), inline-styled, UTF-8.

    The text is both a standalone page (it starts with ``<meta charset>``; the report shows it
    full width) and a fragment embedded in the report's captions. ``context`` (the study
    context) gives the headers their units and picks the process-dependent columns
    (:func:`html_columns`). ``note`` is an HTML fragment shown above the table (the scaling
    table's measured growth, :func:`growth_html`).
    """
    cols = html_columns(name, context, columns) or list(df.columns)
    cols = [c for c in cols if c in df.columns]
    short = short_headers(context)
    head = "".join(
        f'<th style="{_TH}">'
        f"{html.escape(short.get(c, c[:-2] + ' [ms]' if c.endswith('_s') else c))}</th>"
        for c in cols)
    body = []
    for rec in df[cols].astype(object).to_dict("records"):
        cells = "".join(f'<td style="{_TD}">{html.escape(_cell(c, rec[c]))}</td>' for c in cols)
        done = rec.get("status", "completed") in ("completed", None)
        attrs = "" if done else ' class="not-run" style="font-style:italic"'
        body.append(f"<tr{attrs}>{cells}</tr>")
    title = title or f"{_TITLES.get(name, name)} (results/tables/{name}.csv)"
    return ('<meta charset="utf-8">\n'
            f"<!-- ccmpc.tables {__version__}: {html.escape(name)}, rounded; data in "
            f"results/tables/{html.escape(name)}.csv, config in {html.escape(name)}.meta.json -->\n"
            f'<div class="ccmpc-table" data-table="{html.escape(name)}" '
            'style="overflow-x:auto;max-width:100%;margin:0.5em 0;font-family:sans-serif">\n'
            + note +
            '<table style="border-collapse:collapse;font-size:0.8em">\n'
            f'<caption style="text-align:left;font-weight:bold">{html.escape(title)}</caption>\n'
            f"<thead><tr>{head}</tr></thead>\n<tbody>\n" + "\n".join(body) +
            "\n</tbody>\n</table>\n</div>\n")


def headline_html(built: Mapping[str, pd.DataFrame], context: Mapping | None = None) -> str:
    """Compact Table I and baselines tables for the report's workflow description."""
    parts = [to_html("computation_time", built["computation_time"],
                     ["method", "predicted_steps", "mean_s", "median_s", "solved_fraction",
                      "mean_ratio", "status"], "Table I: per-step solve time (ms)", context),
             to_html("baselines", built["baselines"],
                     ["controller", "iae", "control_energy", "median_s", "solved_fraction",
                      "audit_fraction", "status"], "Main MPC against the baselines", context)]
    return parts[0] + "\n".join(p.removeprefix('<meta charset="utf-8">\n') for p in parts[1:])


def write_table(
    df: pd.DataFrame,
    csv_path: str | Path,
    *,
    name: str,
    context: Mapping,
    sources: Iterable[str] = (),
    meta_path: str | Path | None = None,
    html_path: str | Path | None = None,
) -> None:
    """Write ``df`` as CSV plus its ``.meta.json`` sidecar (and HTML rendering), atomically.

    The sidecar's column descriptions carry the names and units of the process in ``context``
    (:func:`column_descriptions`). The scaling table (``solve_time_scaling``) also stores its
    measured growth (:func:`scaling_growth`) in the sidecar under ``growth``, states it above
    its HTML table and, beside the HTML, in ``solve_time_scaling_growth.html``
    (:func:`growth_file`, embedded in the figure's report caption)."""
    csv_path = Path(csv_path)
    descriptions = column_descriptions(context)
    io.write_atomic(csv_path, lambda tmp: df.to_csv(tmp, index=False))
    meta = {
        "table": name,
        "title": _TITLES.get(name, name),
        "csv": csv_path.name,
        "columns": {c: descriptions.get(c, "") for c in df.columns},
        "rows": int(len(df)),
        "generated_by": f"ccmpc.tables {__version__}",
        "config": context,
        "sources": sorted(str(s) for s in sources),
    }
    note = ""
    if name == "solve_time_scaling":
        growth = scaling_growth(df)
        meta["growth"] = growth
        meta["growth_text"] = growth_sentences(df, growth)
        meta["columns"]["growth"] = (
            "per series, median solve time t = prefactor_s * x^exponent fitted by least "
            "squares of log t on log x over the completed runs; x = k_hat (against = k_hat), "
            "the decisions N = sum_i N_i (N) or the number of timescales (p); prefactor_s in "
            "s, r2 of the log-log fit")
        note = growth_html(df, growth)
    meta_path = meta_path or csv_path.with_suffix(".meta.json")
    io.write_json_atomic(meta_path, meta)
    if html_path is not None:
        text = to_html(name, df, context=context, note=note)
        io.write_atomic(html_path, lambda tmp: Path(tmp).write_text(text, encoding="utf-8"))
        if note:
            page = '<meta charset="utf-8">\n' + note
            io.write_atomic(Path(html_path).with_name(f"{name}_growth.html"),
                            lambda tmp: Path(tmp).write_text(page, encoding="utf-8"))


def read_table(csv_path: str | Path) -> pd.DataFrame:
    """Read a table written by :func:`write_table` (``reason`` empty strings stay strings)."""
    df = pd.read_csv(csv_path, keep_default_na=True)
    if "reason" in df.columns:
        df["reason"] = df["reason"].fillna("").astype(str)
    return df


def read_meta(csv_path: str | Path) -> dict:
    """The sidecar of a table."""
    return io.read_json(Path(csv_path).with_suffix(".meta.json"))


def build_all(
    ctx: Mapping,
    summary_files: Iterable[str],
    metric_files: Iterable[str],
    verification_files: Iterable[str],
) -> dict[str, pd.DataFrame]:
    """All stage-4 tables from the artifact files of stages 1-3."""
    summaries = summaries_by_run(load_json_files(summary_files).values())
    metrics = load_json_files(metric_files)
    verifications = load_json_files(verification_files)
    return {
        "computation_time": computation_time_table(ctx, summaries),
        "sweep": sweep_table(ctx, summaries, metrics, verifications),
        "baselines": baselines_table(ctx, summaries),
        "solve_time_scaling": scaling_table(ctx, summaries),
        "scenarios": scenarios_table(ctx, summaries),
        "equal_effort": equal_effort_table(ctx, summaries),
        "robustness": robustness_table(ctx, summaries),
        "scenario_sweep": scenario_sweep_table(ctx, summaries),
    }


def json_dumps(obj: Any) -> str:
    """Compact JSON of a context (figure metadata)."""
    return json.dumps(io.to_jsonable(obj), separators=(",", ":"), sort_keys=True)
