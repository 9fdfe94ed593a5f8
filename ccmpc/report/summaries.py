"""Accessors of the stage 1-3 artifacts the tables read: a run's ``summary.json`` (solve times,
solved and failed steps, status), the stage-1 metric status and the stage-2 verified fraction.

A run that did not happen (``status = "not_run"``) gives NaN numbers, its status and reason.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

from ccmpc import io
from ccmpc.control.status import NO_NLP, SUCCESS
from ccmpc.report.units import iae_state_columns
from ccmpc.study import runs as cr

__all__ = [
    "CERTIFIED", "NAN", "VERIFICATION_FRACTION_KEYS", "VERIFICATION_FRACTION_PATH", "as_number",
    "failed_steps", "iae_per_state", "key_by_tau_beta", "load_json_files", "newton_fraction",
    "priced_cost", "run_segments", "run_status", "safe_ratio", "solve_times", "solved_fraction",
    "summaries_by_run", "synthesis_status", "verification_fraction",
]


NAN = float("nan")


# Where stage 2 (workflow/scripts/verify_metric.py) stores the fraction of sampled (x, x*)
# pairs for which some u in U satisfies the contraction constraint (shrinking_Rdist):
# ``{"feasibility": {"fraction_feasible": ...}}``; the other keys are accepted fallbacks.
VERIFICATION_FRACTION_PATH = ("feasibility", "fraction_feasible")


VERIFICATION_FRACTION_KEYS = ("constraint_feasible_fraction", "fraction_feasible",
                              "feasible_fraction")


CERTIFIED = "optimal"


def as_number(value: Any) -> float:
    """A summary number as float (JSON ``null`` and missing values become NaN)."""
    if value is None or isinstance(value, bool):
        return NAN if value is None else float(value)
    try:
        return float(value)
    except (TypeError, ValueError):
        return NAN


def safe_ratio(a: float, b: float) -> float:
    """``a / b``, NaN unless both are finite and ``b`` is not zero."""
    return a / b if math.isfinite(a) and math.isfinite(b) and b != 0 else NAN


def run_segments(summary: Mapping) -> list[dict]:
    """The segments of a run, from its summary's ``config.run``."""
    return list(summary.get("config", {}).get("run", {}).get("segments", []))


def solve_times(summary: Mapping) -> dict[str, float]:
    """``mean_s, median_s, p95_s, max_s`` of a summary (NaN when the run did not happen)."""
    st = summary.get("solve_time_s") or {}
    return {f"{k}_s": as_number(st.get(k)) for k in ("mean", "median", "p95", "max")}


def newton_fraction(summary: Mapping) -> float:
    """Share of steps solved by the verified Newton step (:mod:`ccmpc.control.kkt`) rather than
    IPOPT; NaN when the summary predates that record or has no steps."""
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
    return as_number(summary.get("solved_fraction"))


def failed_steps(summary: Mapping) -> int | None:
    """The summary's ``failed_steps`` (steps whose NLP failed, :func:`ccmpc.simulation.summarise`),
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


def key_by_tau_beta(artifacts: Mapping[str, Mapping]) -> dict[tuple[str, str], Mapping]:
    """Artifacts ``{path: json}`` keyed by ``(fmt(tau), fmt(beta))`` of their path
    (:func:`ccmpc.study.runs.metric_key`)."""
    out = {}
    for path, obj in artifacts.items():
        key = cr.metric_key(path)
        if key is not None:
            out[key] = obj
    return out


def verification_fraction(ver: Mapping | None) -> float:
    """Stage 2's fraction of sampled ``(x, x*)`` pairs where the contraction constraint is
    feasible (:data:`VERIFICATION_FRACTION_PATH`); NaN when not verified or absent."""
    if not ver or ver.get("status") == "not_verified":
        return NAN
    section, key = VERIFICATION_FRACTION_PATH
    if isinstance(ver.get(section), Mapping) and key in ver[section]:
        return as_number(ver[section][key])
    for key in VERIFICATION_FRACTION_KEYS:
        if key in ver and not isinstance(ver[key], Mapping):
            return as_number(ver[key])
    return NAN


def synthesis_status(
    segments: list[dict], metrics: Mapping[tuple[str, str], Mapping]
) -> tuple[str, str]:
    """``(status, reason)`` of the metrics a sweep point needs: ``optimal`` when all are
    certified; otherwise the first non-certified status and which ``(tau, beta)`` it is."""
    seen = []
    for s in segments:
        key = (cr.fmt(s["tau"]), cr.fmt(s["beta"]))
        if key in seen:
            continue
        seen.append(key)
        m = metrics.get(key)
        status = "missing" if m is None else str(m.get("status", "missing"))
        if status != CERTIFIED:
            reason = f"metric tau={key[0]}, beta={key[1]}: {status}"
            detail = None if m is None else (m.get("reason") or m.get("message"))
            if detail:
                reason += f" ({detail})"
            return status, reason
    return CERTIFIED, ""


def load_json_files(paths: Iterable[str | Path]) -> dict[str, Any]:
    """``{path: json}`` for every path (each validated as JSON by :func:`ccmpc.io.read_json`)."""
    return {str(p): io.read_json(p) for p in paths}


def summaries_by_run(summaries: Iterable[Mapping]) -> dict[str, Mapping]:
    """Summaries keyed by their ``run_id``."""
    return {str(s["run_id"]): s for s in summaries}


def iae_per_state(summary: Mapping, proc: Mapping) -> dict[str, float]:
    """``{iae_x1: ..., iae_xn: ...}`` from the summary's ``iae_per_state`` (NaN if absent)."""
    values = summary.get("iae_per_state") or []
    cols = iae_state_columns(proc)
    if len(values) != len(cols):
        values = [None] * len(cols)
    return {c: as_number(v) for c, v in zip(cols, values, strict=True)}


def priced_cost(s: Mapping) -> float:
    """The ``energy_cost`` column: the closed loop's economic cost ``sum_k pbar_k l(x_k, u_k)
    tau_Delta`` at the scenario's price (:func:`ccmpc.simulation.summarise`'s
    ``economic_cost``; for the paper's ``l = ||u||^2`` the priced input energy
    ``sum pbar_k |u_k|^2 tau_Delta``)."""
    return as_number(s.get("economic_cost", s.get("energy_cost", s.get("control_energy"))))
