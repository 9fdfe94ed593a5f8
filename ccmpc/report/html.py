"""HTML renderings of the stage-4 tables: rounded, inline-styled fragments (solve times in ms)
that the report shows full width and embeds in its captions."""

from __future__ import annotations

import html
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import pandas as pd

from ccmpc import __version__
from ccmpc.report.specs import TABLES
from ccmpc.report.units import (
    brackets,
    cost_is_input_energy,
    economic_cost_unit,
    energy_unit,
    iae_state_columns,
    iae_unit,
    process_of,
    time_unit,
    times_unit,
)
from ccmpc.status import ArtifactStatus
from ccmpc.study import runs as cr

__all__ = ["headline_html", "html_columns", "process_html", "short_headers", "to_html"]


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
    "margin": "margin",
    "gamma_x_median": "Γₓ (median)",
    "ball_radius": "ball r",
    "energy_cost_vs_no_margin": "energy × no margin",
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
    cols = list(columns or (TABLES[name].html_columns if name in TABLES else []))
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
        done = rec.get("status", ArtifactStatus.COMPLETED) in (ArtifactStatus.COMPLETED, None)
        attrs = "" if done else ' class="not-run" style="font-style:italic"'
        body.append(f"<tr{attrs}>{cells}</tr>")
    label = TABLES[name].title if name in TABLES else name
    title = title or f"{label} ({cr.table_file(name)})"
    return ('<meta charset="utf-8">\n'
            f"<!-- ccmpc.report.tables {__version__}: {html.escape(name)}, rounded; data in "
            f"{html.escape(cr.table_file(name))}, config in "
            f"{html.escape(Path(cr.table_file(name, 'meta.json')).name)} -->\n"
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


def process_html(context: Mapping) -> str:
    """The report's introduction of the process: its ``title`` and ``summary`` and a line with
    the states, inputs and time unit (:meth:`ccmpc.processes.base.Process.describe`)."""
    proc = context["process"]

    def names(vs: list) -> str:
        return ", ".join(f"{v['name']} ({v['label']}, {v['unit']})" if v.get("unit")
                         else f"{v['name']} ({v['label']})" for v in vs)

    summary = proc.get("summary") or (
        "Its states must follow equilibrium targets that are revealed only when they take "
        "effect, while the MPC's economic cost is minimised.")
    return ('<meta charset="utf-8">\n<div class="ccmpc-process">\n'
            f"<p><b>{html.escape(proc['title'])}</b> (<code>plant.model: "
            f"{html.escape(proc['model'])}</code>). {html.escape(summary)}</p>\n"
            f"<p>{proc['n']} state{'s' if proc['n'] != 1 else ''}: "
            f"{html.escape(names(proc['states']))}; {proc['m']} "
            f"input{'s' if proc['m'] != 1 else ''}: {html.escape(names(proc['inputs']))}; "
            f"time in {html.escape(proc['time_unit'])}.</p>\n</div>\n")
