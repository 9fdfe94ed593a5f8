"""Stage 4 tables: the paper's Table I, the parameter sweep, the baselines, the solve-time
scaling (tausteps), the named scenarios, equal effort, robustness and the sweep per scenario.

Every table is built from the artifacts of stages 1-3 and written (:func:`write_table`) as
``<name>.csv`` (full precision), ``<name>.meta.json`` (the config slice that produced it, the
column descriptions with units, the source files) and ``<name>.html`` (rounded). A run that did
not happen stays in its table with NaN numbers, its ``status`` and its ``reason``.
"""

from __future__ import annotations

import html
import json
import math
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from ccmpc import __version__, io
from ccmpc.report.html import to_html
from ccmpc.report.specs import (
    BASELINES_COLUMNS,
    COMPUTATION_TIME_COLUMNS,
    EQUAL_EFFORT_COLUMNS,
    EQUAL_EFFORT_ROLES,
    ROBUSTNESS_COLUMNS,
    SCALING_COLUMNS,
    SCENARIO_SWEEP_COLUMNS,
    SCENARIOS_COLUMNS,
    SWEEP_COLUMNS,
    TABLES,
    column_descriptions,
    with_state_iae,
)
from ccmpc.report.summaries import (
    NAN,
    as_number,
    failed_steps,
    iae_per_state,
    key_by_tau_beta,
    load_metrics,
    load_summaries,
    load_verifications,
    newton_fraction,
    priced_cost,
    run_segments,
    run_status,
    safe_ratio,
    solve_times,
    solved_fraction,
    synthesis_status,
    verification_fraction,
)
from ccmpc.report.units import (
    method_label,
    process_of,
    segments_label,
    time_unit,
)
from ccmpc.status import ArtifactStatus
from ccmpc.study import runs as cr

__all__ = [
    "COMPILED_COLUMNS", "COMPILED_DESCRIPTIONS", "FIT_VARIABLE", "SCALING_FITS",
    "baselines_table", "build_all", "compiled_columns", "compiled_html", "computation_time_table",
    "equal_effort_table", "fit_label", "growth_html", "growth_sentences", "json_dumps",
    "power_law_fit", "read_meta", "read_table", "robustness_table", "scaling_growth",
    "scaling_table", "scenario_sweep_table", "scenarios_table", "sweep_table", "time_parts_html",
    "write_table",
]


# The series of the scaling study (:func:`ccmpc.study.runs.scaling_points`) and what each one's
# growth is fitted against: log(median solve time) on log(k_hat) (and, for the multi-timescale
# MPC, on log of its decisions N = sum_i N_i); the timescale count on log(p).
SCALING_FITS = {
    "single-timescale": ("predicted_steps",),
    "multi-timescale": ("predicted_steps", "decisions"),
    "timescales": ("p",),
}


FIT_VARIABLE = {"predicted_steps": "k_hat", "decisions": "N", "p": "p"}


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
                "predicted_steps": cr.predicted_steps(segs, dt),
                **solve_times(summ or {}),
                "solved_fraction": solved_fraction(summ or {}),
                "newton_fraction": newton_fraction(summ or {}),
                "status": status,
                **compiled_columns(summ or {}),
            }
        )
    if len({r["predicted_steps"] for r in rows}) > 1:
        raise ValueError(
            "Table I: the runs predict different numbers of plant steps "
            f"({', '.join(str(r['predicted_steps']) for r in rows)})"
        )
    ref = rows[0]["mean_s"]
    for r in rows:
        r["mean_ratio"] = safe_ratio(r["mean_s"], ref)
    return pd.DataFrame(rows, columns=[*COMPUTATION_TIME_COLUMNS, *COMPILED_COLUMNS])


COMPILED_COLUMNS = ["compiled", "compiled_reason"]
"""Table I's record of :mod:`ccmpc.codegen` (after the columns of
:data:`ccmpc.report.specs.COMPUTATION_TIME_COLUMNS`): solve times depend on it."""


COMPILED_DESCRIPTIONS = {
    "compiled": "True when every CasADi function of the run ran compiled to C (ccmpc.codegen); "
                "False when one ran on CasADi's SX virtual machine (slower: its solve times "
                "are not comparable); empty when the run did not happen or its summary has "
                "no record",
    "compiled_reason": "why not compiled: 'functions: reason', the reasons separated by '; ' "
                       "(empty when compiled)",
}


def compiled_columns(summary: Mapping) -> dict[str, Any]:
    """``compiled`` (bool, ``None`` without a record) and ``compiled_reason`` of a run's
    summary (``ccmpc.simulation.case.compile_summary``)."""
    flag = summary.get("compiled")
    if not isinstance(flag, bool):
        return {"compiled": None, "compiled_reason": ""}
    by_reason: dict[str, list[str]] = {}  # the functions of each reason, in order
    for r in summary.get("compiled_reason") or []:
        fn, why = ((str(r.get("function")), str(r.get("reason"))) if isinstance(r, Mapping)
                   else ("-", str(r)))
        by_reason.setdefault(why, []).append(fn)
    text = "; ".join(f"{', '.join(fns)}: {why}" for why, fns in by_reason.items())
    return {"compiled": flag, "compiled_reason": text}


def _times(values: Sequence[float]) -> str:
    text = [cr.fmt(v) for v in values]
    return text[0] if len(text) == 1 else f"{', '.join(text[:-1])} and {text[-1]}"


def failures_html(df: pd.DataFrame, summaries: Mapping[str, Mapping], ctx: Mapping) -> str:
    """The note above the baselines table, from the runs' own summaries: which runs had failed
    steps (an NLP that did not solve, answered by the fallback), how many of their steps, at
    which times and with which statuses; or that none failed."""
    unit = (ctx.get("process") or {}).get("time_unit", "")
    style = '<div class="ccmpc-failures" style="font-family:sans-serif;font-size:0.9em">'
    items = []
    for method, rid in zip(df["method"], df["run_id"], strict=True):
        s = summaries.get(rid) or {}
        at = s.get("failed_at") or []
        if s.get("status") != ArtifactStatus.COMPLETED or not s.get("failed_steps"):
            continue
        when = (f", at t = {_times([t for t, _ in at])} {unit} "
                f"({', '.join(st for _, st in at)})" if at else "")
        items.append(f"<li>{html.escape(str(method))}: {int(s['failed_steps'])} of "
                     f"{int(s['steps'])} steps{html.escape(when)}</li>")
    if not items:
        return f"{style}No step of these runs failed: every NLP solved.</div>\n"
    return (f"{style}<b>Failed steps</b> (from each run's <code>summary.json</code>, "
            f"<code>failed_at</code>):<ul>{''.join(items)}</ul></div>\n")


_PART_LABELS = {"distance": "distance evaluations", "linalg": "linear algebra",
                "nlp": "NLP solver", "rest": "the rest"}


def time_parts_html(summary: Mapping | None, ctx: Mapping) -> str:
    """The note above Table I, from the main run's own counters (its summary's
    ``time_parts_s`` and ``cold_steps``): the mean time per step split into its parts
    (:data:`ccmpc.control.clock.PARTS` and the rest), over all, warm and cold steps, and which
    steps were cold and why ("" without counters)."""
    parts = (summary or {}).get("time_parts_s")
    if not parts:
        return ""
    style = '<div class="ccmpc-time-parts" style="font-family:sans-serif;font-size:0.9em">'
    cols = ["total", *_PART_LABELS]
    head = "".join(f'<th style="padding:2px 6px;text-align:left">{html.escape(h)}</th>'
                   for h in ("steps", "mean per step [ms]", *_PART_LABELS.values()))
    rows = []
    for kind in ("all", "warm", "cold"):
        p = parts[kind]
        if not p["steps"]:
            continue
        share = [f"{1e3 * p[c]:.3f} ({100 * p[c] / p['total']:.0f} %)" if p["total"] > 0
                 else f"{1e3 * p[c]:.3f}" for c in cols[1:]]
        cells = [f"{kind}: {p['steps']}", f"{1e3 * p['total']:.3f}", *share]
        rows.append("<tr>" + "".join(f'<td style="padding:2px 6px">{html.escape(c)}</td>'
                                     for c in cells) + "</tr>")
    unit = (ctx.get("process") or {}).get("time_unit", "")
    by_reason: dict[str, list[float]] = {}
    for t, reason in summary.get("cold_steps") or []:
        by_reason.setdefault(reason, []).append(t)
    cold = "; ".join(f"{html.escape(r)}: t = {_times(ts)} {html.escape(unit)}"
                     for r, ts in by_reason.items()) or "none"
    return (f"{style}<b>Where the main run's time per step goes</b> (from its "
            f"<code>summary.json</code>, <code>time_parts_s</code>; warm steps are the verified "
            f"Newton step from the last solution, cold ones phase 1 and the NLP solver):"
            f'<table style="border-collapse:collapse;font-size:0.95em"><thead><tr>{head}</tr>'
            f"</thead><tbody>{''.join(rows)}</tbody></table>"
            f"<b>Cold steps</b>: {cold}.</div>\n")


def compiled_html(df: pd.DataFrame) -> str:
    """The note above Table I's HTML: which rows did not run compiled, and why ("" when no
    row has a record)."""
    if "compiled" not in df.columns:
        return ""
    flags = [f if isinstance(f, (bool, np.bool_)) else None for f in df["compiled"]]
    if all(f is None for f in flags):
        return ""
    off = [(m, r) for m, f, r in zip(df["method"], flags, df["compiled_reason"], strict=True)
           if f is not None and not f]
    style = '<div class="ccmpc-compiled" style="font-family:sans-serif;font-size:0.9em">'
    if not off:
        return (f"{style}Every run's CasADi functions ran compiled to C "
                "(<code>ccmpc.codegen</code>).</div>\n")
    items = "".join(f"<li>{html.escape(str(m))}: {html.escape(str(r))}</li>" for m, r in off)
    return (f"{style}<b>Not compiled to C</b> (these rows' solve times are CasADi's SX "
            f"virtual machine's, slower; CCMPC_CODEGEN=strict makes this an error):"
            f"<ul>{items}</ul></div>\n")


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
        rid = cr.compose_run_id("sweep", point["id"])
        summ = summaries.get(rid)
        status, reason = run_status(summ)
        syn, syn_reason = synthesis_status(segs, met)
        if status != ArtifactStatus.COMPLETED and syn != ArtifactStatus.OPTIMAL:
            reason = syn_reason  # the stage-1 status and detail: more specific than stage 3's
        fracs = [
            verification_fraction(ver.get((cr.fmt(s["tau"]), cr.fmt(s["beta"])))) for s in segs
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
                "predicted_steps": cr.predicted_steps(segs, dt),
                "synthesis_status": syn,
                "verification_feasible_fraction": frac,
                "iae": as_number(summ.get("iae")),
                **iae_per_state(summ, proc),
                "control_energy": as_number(summ.get("control_energy")),
                "economic_cost": as_number(summ.get("economic_cost")),
                **{k: v for k, v in solve_times(summ).items() if k != "max_s"},
                "solved_fraction": solved_fraction(summ),
                "failed_steps": failed_steps(summ),
                "audit_fraction": as_number(summ.get("audit_fraction")),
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
        rid = cr.base_run_id(role)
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
        r["iae_vs_main"] = safe_ratio(r["iae"], main["iae"])
        r["control_energy_vs_main"] = safe_ratio(r["control_energy"], main["control_energy"])
        r["median_s_vs_main"] = safe_ratio(r["median_s"], main["median_s"])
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
        "predicted_steps": cr.predicted_steps(segs, dt) if segs else None,
        "iae": as_number(s.get("iae")),
        **iae_per_state(s, proc),
        "control_energy": as_number(s.get("control_energy")),
        "economic_cost": as_number(s.get("economic_cost")),
        "solved_fraction": solved_fraction(s),
        "failed_steps": failed_steps(s),
        "relaxed_steps": s.get("relaxed_steps"),
        "fallback_steps": s.get("fallback_steps"),
        "audit_fraction": as_number(s.get("audit_fraction")),
        "all_targets_within_1pct": None if within is None else bool(within),
    }


def scenarios_table(ctx: Mapping, summaries: Mapping[str, Mapping]) -> pd.DataFrame:
    """One row per run of a named scenario (``ctx["scenario_runs"]``, config order): tracking,
    cost, solver outcome, the independent audit (held fraction, worst ratio against
    ``sqrt(1 - beta)``) and plan check (violating / checked steps, worst planned ratio) and the
    per-step solve time. Empty (with its columns) when the config names no scenario."""
    dt = float(ctx["dt"])
    proc = process_of(ctx)
    rows = []
    for entry in ctx.get("scenario_runs", []):
        if cr.run_role(entry["base"]) == "sweep":  # in the scenario_sweep table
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
                **_run_row(s, cr.run_role(entry["base"]), dt, proc),
                "audit_worst_ratio": as_number(audit.get("worst_ratio")),
                "audit_required_ratio": as_number(audit.get("required_ratio")),
                "plan_violating_steps": plan.get("violating_steps"),
                "plan_checked_steps": plan.get("checked_steps"),
                "plan_worst_ratio": as_number(plan.get("worst_ratio")),
                "plan_excess_max": as_number(s.get("plan_excess_max")),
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


def _lookahead(segs: list[dict], dt: float, controller: str) -> tuple[int, float]:
    """``(decisions, lookahead)`` of a run: ``sum_i N_i`` and ``k_hat tau_Delta``; the
    contraction controller has no decisions and looks one step ahead."""
    if controller == "contraction_controller" or not segs:
        return 0, dt
    return sum(int(x["N"]) for x in segs), cr.predicted_steps(segs, dt) * dt


def equal_effort_table(ctx: Mapping, summaries: Mapping[str, Mapping]) -> pd.DataFrame:
    """Equal effort and equal lookahead: on the paper's scenario and on every named
    scenario, the main ``MPC(tau_1,tau_2)`` against ``MPC(tau_Delta)`` with the same number of
    decisions (``short_horizon``) and with the same lookahead (``single_timescale``), and the
    contraction controller, each where configured and run on that scenario: energy cost
    (priced where the scenario has a price), IAE, solve time, audit."""
    dt = float(ctx["dt"])
    roles = [r for r in EQUAL_EFFORT_ROLES if r == "main" or r in ctx["baselines"]]
    scen_runs = {(r["scenario"], r["base"]) for r in ctx.get("scenario_runs", [])}
    rows = []
    for scen in [cr.PAPER_SCENARIO, *ctx.get("scenarios", {})]:
        first = None
        for role in roles:
            base = cr.base_run_id(role)
            if scen != cr.PAPER_SCENARIO and (scen, base) not in scen_runs:
                continue
            rid = cr.scenario_run_id(scen, base)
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
                "iae": as_number(s.get("iae")),
                **{k: v for k, v in solve_times(s).items() if k in ("median_s", "p95_s")},
                "audit_fraction": as_number(s.get("audit_fraction")),
                "method": method_label(segs, controller) if segs else "",
                "run_id": rid,
                "control_energy": as_number(s.get("control_energy")),
                "relaxed_steps": s.get("relaxed_steps"),
                "fallback_steps": s.get("fallback_steps"),
                "status": status,
                "reason": reason,
            }
            if first is None:
                first = row
            row["energy_cost_vs_main"] = (safe_ratio(row["energy_cost"], first["energy_cost"])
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
    """Model mismatch, disturbances and noise: one row per robustness run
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
        from ccmpc.simulation.loop import disturbance_text  # the loop's own wording

        rows.append({
            "run": rid,
            "plant": case.get("plant", "exact"),
            "disturbance": disturbance_text(dist),
            "noise_std": _noise_text(case.get("noise_std")),
            "seed": int(case.get("seed", 0)),
            "iae": as_number(s.get("iae")),
            "relaxed_steps": s.get("relaxed_steps"),
            "audit_fraction": as_number(s.get("audit_fraction")),
            "worst_ratio": as_number(audit.get("worst_ratio")),
            "inputs_in_U": s.get("inputs_in_U"),
            "controller": cr.run_role(entry["base"]),
            "case": entry["case"],
            "iae_vs_nominal": safe_ratio(as_number(s.get("iae")), as_number(nominal.get("iae"))),
            "audit_eligible_steps": audit.get("eligible_steps"),
            "audit_held_steps": audit.get("held_steps"),
            "moving_steps": audit.get("moving_steps"),
            "eligible_fraction": as_number(audit.get("eligible_fraction")),
            "audit_required_ratio": as_number(audit.get("required_ratio")),
            "fallback_steps": s.get("fallback_steps"),
            "all_targets_within_1pct": s.get("all_targets_within_1pct"),
            **_margin_columns(ctx, entry, s, summaries),
            "status": status,
            "reason": reason,
        })
    df = pd.DataFrame(rows, columns=ROBUSTNESS_COLUMNS)
    for col in ("seed", "relaxed_steps", "audit_eligible_steps", "audit_held_steps",
                "moving_steps", "fallback_steps", "ball_steps", "ball_held_steps"):
        df[col] = df[col].astype("Int64")
    for col in ("inputs_in_U", "all_targets_within_1pct", "margin"):
        df[col] = df[col].astype("boolean")
    return df


def _same_perturbation(a: Mapping, b: Mapping) -> bool:
    """Two robustness cases that differ at most in their margin."""
    def strip(c: Mapping) -> dict:
        return {k: v for k, v in c.items() if k != "margin"}
    return strip(a) == strip(b)


def _margin_columns(ctx: Mapping, entry: Mapping, s: Mapping,
                    summaries: Mapping[str, Mapping]) -> dict:
    """A robustness run's model-error margin, and its price against the same controller under
    the same perturbation without the margin (another case of the config)."""
    mg = s.get("margin") or {}
    on = bool(mg.get("enabled"))
    cases = ctx["robustness"]["cases"]
    mine = cases[entry["case"]]
    other = None
    if on:
        for e in ctx.get("robustness_runs", []):
            c = cases[e["case"]]
            if (e["base"] == entry["base"] and e["case"] != entry["case"]
                    and not (c.get("margin") or {}).get("enabled")
                    and _same_perturbation(c, mine)):
                other = e["run_id"]
                break
    o = summaries.get(other) or {} if other else {}
    gu = mg.get("gamma_u_max")
    wbar = mg.get("disturbance_bound")
    return {
        "margin": on,
        "constraint_beta": as_number(mg.get("constraint_beta")) if on else NAN,
        "metric_beta": as_number(mg.get("metric_beta")) if on else NAN,
        "gamma_x_median": as_number(mg.get("gamma_x_median")) if on else NAN,
        "gamma_x_max": as_number(mg.get("gamma_x_max")) if on else NAN,
        "gamma_u_max": (", ".join(f"{float(v):.4g}" for v in gu) if on and gu else ""),
        "disturbance_bound": (", ".join(f"{float(v):g}" for v in wbar) if on and wbar else ""),
        "ball_radius": as_number(mg.get("ball_radius")) if on else NAN,
        "ball_steps": (s.get("audit") or {}).get("ball_steps") if on else None,
        "ball_held_steps": (s.get("audit") or {}).get("ball_held_steps") if on else None,
        "energy_cost": as_number(s.get("energy_cost")),
        "no_margin_run": other or "",
        "energy_cost_vs_no_margin": safe_ratio(as_number(s.get("energy_cost")),
                                               as_number(o.get("energy_cost"))) if other else NAN,
        "iae_vs_no_margin": safe_ratio(as_number(s.get("iae")), as_number(o.get("iae")))
        if other else NAN,
    }


def scenario_sweep_table(ctx: Mapping, summaries: Mapping[str, Mapping]) -> pd.DataFrame:
    """The sweep on the paper's scenario and on every named scenario that repeats it (runs
    ``sweep``), with each point's energy cost and IAE relative to the best point of the same
    scenario and ``beta``: how much the multi-timescale horizon (``N2``, ``tau2``) matters."""
    dt = float(ctx["dt"])
    swept = {r["scenario"] for r in ctx.get("scenario_runs", [])
             if cr.run_role(r["base"]) == "sweep"}
    rows = []
    for scen in [cr.PAPER_SCENARIO, *[sid for sid in ctx.get("scenarios", {}) if sid in swept]]:
        for point in ctx["sweep_points"]:
            segs = point["segments"]
            rid = cr.scenario_run_id(scen, cr.compose_run_id("sweep", point["id"]))
            summ = summaries.get(rid)
            status, reason = run_status(summ)
            s = summ or {}
            s2 = segs[1] if len(segs) > 1 else {"N": None, "tau": NAN}
            rows.append({
                "scenario": scen,
                "beta": float(point["beta"]),
                "N2": None if s2["N"] is None else int(s2["N"]),
                "tau2": float(s2["tau"]),
                "predicted_steps": cr.predicted_steps(segs, dt),
                "decisions": sum(int(x["N"]) for x in segs),
                "energy_cost": priced_cost(s),
                "iae": as_number(s.get("iae")),
                "relaxed_steps": s.get("relaxed_steps"),
                "audit_fraction": as_number(s.get("audit_fraction")),
                "median_s": solve_times(s).get("median_s", NAN),
                "run_id": rid,
                "status": status,
                "reason": reason,
            })
    df = pd.DataFrame(rows, columns=SCENARIO_SWEEP_COLUMNS)
    done = df["status"] == ArtifactStatus.COMPLETED
    for col in ("energy_cost", "iae"):
        best = df[done].groupby(["scenario", "beta"])[col].min()
        ref = [best.get((sc, b), NAN) for sc, b in zip(df["scenario"], df["beta"], strict=True)]
        df[f"{col}_vs_best"] = df[col].to_numpy(float) / np.asarray(ref, float) - 1.0
    for col in ("N2", "relaxed_steps"):
        df[col] = df[col].astype("Int64")
    return df


def scaling_table(ctx: Mapping, summaries: Mapping[str, Mapping]) -> pd.DataFrame:
    """Per-step solve time of every point of the scaling study (``ctx["scaling_points"]``,
    :func:`ccmpc.study.runs.scaling_points`), one row per series and horizon: ``single-timescale``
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
                "betas": ", ".join(cr.fmt(seg["beta"]) for seg in segs),
                "predicted_steps": cr.predicted_steps(segs, dt),
                "decisions": int(sum(int(seg["N"]) for seg in segs)),
                **solve_times(summ or {}),
                "solved_fraction": solved_fraction(summ or {}),
                "newton_fraction": newton_fraction(summ or {}),
                "status": status,
            }
        )
    df = pd.DataFrame(rows, columns=SCALING_COLUMNS)
    order = {name: i for i, name in enumerate(cr.SCALING_SERIES)}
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
        done = sub[(sub["status"] == ArtifactStatus.COMPLETED)]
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
    b, c = as_number(fit.get("exponent")), as_number(fit.get("prefactor_s"))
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
            done = df[(df["series"] == series) & (df["status"] == ArtifactStatus.COMPLETED)]
            values = ", ".join(f"{1e3 * float(r['median_s']):.3g} ms ({r['method']}, p = "
                               f"{int(r['p'])}, N = {int(r['decisions'])})"
                               for _, r in done.sort_values("p").iterrows()
                               if math.isfinite(as_number(r["median_s"])))
            values = f"median {values}; " if values else ""
        if not math.isfinite(as_number(fit["exponent"])):
            out.append(f"{what}: {values}no fit ({fit['points']} completed run(s)).")
            continue
        r2 = as_number(fit["r2"])
        fit_text = "log-log fit t ≈" if values else "median t ≈"
        out.append(f"{what}: {values}{fit_text} {fit_label(fit)} (R² = {r2:.3f}, "
                   f"{fit['points']} runs, {against} = "
                   f"{_fmt_range(fit['x_min'], fit['x_max'])}).")
    done = df[(df["status"] == ArtifactStatus.COMPLETED) & df["median_s"].notna()]
    single = done[done["series"] == "single-timescale"].set_index("predicted_steps")["median_s"]
    multi = done[done["series"] == "multi-timescale"].set_index("predicted_steps")["median_s"]
    common = sorted(set(single.index) & set(multi.index))
    if common:
        k = common[-1]
        times = safe_ratio(float(single.loc[k]), float(multi.loc[k]))
        out.append(f"At k_hat = {k} the single-timescale median is {times:.3g} times the "
                   f"multi-timescale one ({1e3 * float(single.loc[k]):.3g} ms against "
                   f"{1e3 * float(multi.loc[k]):.3g} ms).")
    return out


def growth_html(df: pd.DataFrame, growth: Sequence[Mapping] | None = None) -> str:
    """An HTML fragment stating the measured growth (:func:`growth_sentences`), for the
    report captions of the scaling table and figure."""
    items = "".join(f"<li>{html.escape(t)}</li>" for t in growth_sentences(df, growth))
    return ('<div class="ccmpc-growth" style="font-family:sans-serif;font-size:0.9em">'
            "<b>Measured growth</b> (least squares of log median solve time on log k_hat, "
            f"per series; data in {Path(cr.table_file('solve_time_scaling')).name}):"
            f"<ul>{items}</ul></div>\n")


def _kind(col: pd.Series) -> str:
    """A column's kind in a table's sidecar: ``number`` (numeric, empty cells allowed),
    ``boolean`` or ``text``."""
    if pd.api.types.is_bool_dtype(col):
        return "boolean"
    if pd.api.types.is_numeric_dtype(col):
        return "number"
    return "text"


def _check_kinds(df: pd.DataFrame, meta: Mapping, csv_path: Path) -> None:
    """Every ``number`` column of the sidecar's ``kinds`` parses as numbers (empty cells
    allowed): a one-line error naming the column and the first bad cell."""
    kinds = meta.get("kinds")
    if not isinstance(kinds, Mapping):
        return
    for col, kind in kinds.items():
        if kind != "number" or col not in df.columns or pd.api.types.is_numeric_dtype(df[col]):
            continue
        parsed = pd.to_numeric(df[col], errors="coerce")
        bad = parsed.isna() & df[col].notna()
        if bad.any():
            row = int(bad.to_numpy().argmax())
            raise io.ArtifactError(csv_path, f"column {col}",
                                   f"not a number in row {row + 1} ({df[col].iloc[row]!r})")
        df[col] = parsed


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
    descriptions = {**column_descriptions(context), **COMPILED_DESCRIPTIONS}
    io.write_atomic(csv_path, lambda tmp: df.to_csv(tmp, index=False))
    meta = {
        "table": name,
        "title": TABLES[name].title if name in TABLES else name,
        "csv": csv_path.name,
        "columns": {c: descriptions.get(c, "") for c in df.columns},
        "kinds": {c: _kind(df[c]) for c in df.columns},
        "rows": int(len(df)),
        "generated_by": f"ccmpc.report.tables {__version__}",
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
    columns = None
    note = df.attrs.get("note", "") + note  # a note build_all computed from the runs' data
    if name == "computation_time":  # whether each row ran compiled, and why not
        note = note + compiled_html(df)
        columns = [*TABLES[name].html_columns, "compiled"]
    meta_path = meta_path or csv_path.with_suffix(".meta.json")
    io.write_json_atomic(meta_path, meta)
    if html_path is not None:
        text = to_html(name, df, columns, context=context, note=note)
        io.write_atomic(html_path, lambda tmp: Path(tmp).write_text(text, encoding="utf-8"))
        if note and name == "solve_time_scaling":  # the growth alone, for the figure's caption
            page = '<meta charset="utf-8">\n' + note
            io.write_atomic(Path(html_path).with_name(Path(cr.growth_file()).name),
                            lambda tmp: Path(tmp).write_text(page, encoding="utf-8"))


def read_table(csv_path: str | Path, name: str | None = None) -> pd.DataFrame:
    """Read a table written by :func:`write_table` (``reason`` empty strings stay strings).

    Checked (:func:`ccmpc.io.read_csv`): the CSV parses, its header and row count are its
    sidecar's, the sidecar names this CSV (and the table ``name`` when given), its ``number``
    columns (sidecar ``kinds``) hold numbers, and no ``status`` or ``run_id`` cell is empty;
    otherwise a one-line ``ValueError`` naming the file.
    """
    csv_path = Path(csv_path)
    # the scaling table's sidecar also describes its measured growth (write_table), not a column
    df, meta = io.read_csv(csv_path, not_columns=("growth",), keep_default_na=True)
    meta_path = csv_path.with_suffix(".meta.json")
    if meta.get("csv") != csv_path.name:
        raise io.ArtifactError(meta_path, "csv", f"{meta.get('csv')!r}, not {csv_path.name!r}")
    if name is not None and meta.get("table") != name:
        raise io.ArtifactError(meta_path, "table", f"{meta.get('table')!r}, not {name!r}")
    _check_kinds(df, meta, csv_path)
    for col in ("status", "run_id"):
        if col in df.columns and df[col].isna().any():
            row = int(df[col].isna().to_numpy().argmax())
            raise io.ArtifactError(csv_path, f"column {col}", f"empty in row {row + 1}")
    if "reason" in df.columns:
        df["reason"] = df["reason"].fillna("").astype(str)
    return df


def read_meta(csv_path: str | Path) -> dict:
    """The sidecar of a table (a JSON object with its ``rows`` and ``columns``)."""
    return io.read_json(Path(csv_path).with_suffix(".meta.json"), {"rows": int, "columns": dict})


def build_all(
    ctx: Mapping,
    summary_files: Iterable[str],
    metric_files: Iterable[str],
    verification_files: Iterable[str],
) -> dict[str, pd.DataFrame]:
    """All stage-4 tables from the artifact files of stages 1-3, each checked on load
    (:func:`ccmpc.report.summaries.load_summaries`: runs keyed by their paths' run ids)."""
    summaries = load_summaries(summary_files)
    metrics = load_metrics(metric_files)
    verifications = load_verifications(verification_files)
    baselines = baselines_table(ctx, summaries)
    baselines.attrs["note"] = failures_html(baselines, summaries, ctx)  # above its HTML
    computation = computation_time_table(ctx, summaries)
    computation.attrs["note"] = time_parts_html(summaries.get("main"), ctx)
    return {
        "computation_time": computation,
        "sweep": sweep_table(ctx, summaries, metrics, verifications),
        "baselines": baselines,
        "solve_time_scaling": scaling_table(ctx, summaries),
        "scenarios": scenarios_table(ctx, summaries),
        "equal_effort": equal_effort_table(ctx, summaries),
        "robustness": robustness_table(ctx, summaries),
        "scenario_sweep": scenario_sweep_table(ctx, summaries),
    }


def json_dumps(obj: Any) -> str:
    """Compact JSON of a context (figure metadata)."""
    return json.dumps(io.to_jsonable(obj), separators=(",", ":"), sort_keys=True)
