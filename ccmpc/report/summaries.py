"""Checked loaders and accessors of the stage 1-3 artifacts the tables and figures read: a run's
``summary.json`` (solve times, solved and failed steps, status) and ``trajectory.parquet``, the
stage-1 metric status and the stage-2 verified fraction.

Every loader raises a one-line :class:`ccmpc.io.ArtifactError` naming the file and the field: a
summary is keyed by the run id of its path, which must be its content's; a metric or
verification must hold the ``tau``, ``beta`` of its file name. A run that did not happen
(status ``not_run``) gives NaN numbers, its status and reason; the statuses are
:class:`ccmpc.status.ArtifactStatus`'s.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from ccmpc import io
from ccmpc.report.units import iae_state_columns
from ccmpc.simulation.columns import input_columns, state_columns
from ccmpc.status import NO_NLP, SUCCESS, ArtifactStatus
from ccmpc.study import runs as cr

__all__ = [
    "COMPLETED_FIELDS", "METRIC_FIELDS", "NAN", "SUMMARY_FIELDS",
    "VERIFICATION_FIELDS", "VERIFICATION_FRACTION_KEYS", "VERIFICATION_FRACTION_PATH",
    "as_number", "drawn_columns", "failed_steps", "iae_per_state", "key_by_tau_beta",
    "load_json_files", "load_metrics", "load_summaries", "load_summary", "load_trajectory",
    "load_verifications",
    "newton_fraction", "priced_cost", "run_id_of", "run_segments", "run_status", "safe_ratio",
    "solve_times", "solved_fraction", "synthesis_status", "verification_fraction",
]


NAN = float("nan")


# Where stage 2 (workflow/scripts/verify_metric.py) stores the fraction of sampled (x, x*)
# pairs for which some u in U satisfies the contraction constraint (shrinking_Rdist):
# ``{"feasibility": {"fraction_feasible": ...}}``; the other keys are accepted fallbacks.
VERIFICATION_FRACTION_PATH = ("feasibility", "fraction_feasible")


VERIFICATION_FRACTION_KEYS = ("constraint_feasible_fraction", "fraction_feasible",
                              "feasible_fraction")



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
    """The summary's ``failed_steps`` (steps whose NLP failed,
    :func:`ccmpc.simulation.audit.summarise`), or the same count from its ``status_counts``
    for a summary written before that key; None for a run without a summary."""
    if "failed_steps" in summary:
        return int(summary["failed_steps"])
    counts = summary.get("status_counts")
    if counts is None:
        return None
    return int(sum(v for k, v in counts.items() if k not in (*SUCCESS, NO_NLP)))


def run_status(summary: Mapping | None) -> tuple[str, str]:
    """``(status, reason)``; a missing summary is ``(missing, ...)``."""
    if summary is None:
        return ArtifactStatus.MISSING, "no summary.json for this run"
    status = str(summary.get("status", ArtifactStatus.MISSING))
    reason = "" if status == ArtifactStatus.COMPLETED else str(summary.get("reason", "") or "")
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
    if not ver or ver.get("status") == ArtifactStatus.NOT_VERIFIED:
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
        status = (ArtifactStatus.MISSING if m is None
                  else str(m.get("status", ArtifactStatus.MISSING)))
        if status != ArtifactStatus.OPTIMAL:
            reason = f"metric tau={key[0]}, beta={key[1]}: {status}"
            detail = None if m is None else (m.get("reason") or m.get("message"))
            if detail:
                reason += f" ({detail})"
            return status, reason
    return ArtifactStatus.OPTIMAL, ""


def load_json_files(paths: Iterable[str | Path]) -> dict[str, Any]:
    """``{path: json}`` for every path (each validated as JSON by :func:`ccmpc.io.read_json`)."""
    return {str(p): io.read_json(p) for p in paths}


_NUMBER = (float, None)  # a number, or null (the writers' non-finite value)

SUMMARY_FIELDS = {"run_id": str, "status": str, "controller": str, "config": dict}
"""What every run summary holds (stage 3, ``workflow/scripts/simulate_closed_loop.py``)."""

COMPLETED_FIELDS = {"steps": int, "solved_fraction": _NUMBER, "iae": _NUMBER,
                    "solve_time_s": {k: _NUMBER for k in ("mean", "median", "p95", "max")}}
"""What the summary of a completed run holds besides :data:`SUMMARY_FIELDS`."""

RUN_STATUSES = (ArtifactStatus.COMPLETED, ArtifactStatus.NOT_RUN)
"""A run summary's ``status``: simulated, or not run (its ``reason`` says why)."""

METRIC_FIELDS = {"status": str, "tau": float, "beta": float}
"""What the tables read of a stage-1 metric artifact."""

VERIFICATION_FIELDS = {"status": str, "tau": float, "beta": float}
"""What every stage-2 verification holds; a completed one also ``feasibility`` (a fraction)."""

VERIFICATION_STATUSES = (ArtifactStatus.COMPLETED, ArtifactStatus.NOT_VERIFIED)
"""A verification's ``status``: checked by sampling, or not (its metric was not certified)."""


def run_id_of(path: str | Path) -> str:
    """The run id a summary's or trajectory's path names:
    ``.../results/sims/<run_id>/<file>`` (:func:`ccmpc.study.runs.sim_file`)."""
    text = Path(path).as_posix()
    head = cr.sim_file("\0").split("\0")[0]  # results/sims/
    at = text.rfind(head)
    start = at + len(head)
    rid = text[start:text.rfind("/")] if at >= 0 and (at == 0 or text[at - 1] == "/") else ""
    if not rid:
        raise io.ArtifactError(path, "", f"not a run's file ({head}<run_id>/<file>)")
    return rid


def _same_run(doc: Any, path: str | Path, rid: str, field: str) -> None:
    if doc != rid:
        raise io.ArtifactError(path, field, f"{doc!r} in the file, its path is run {rid!r}")


def load_summary(path: str | Path) -> dict[str, Any]:
    """A run's ``summary.json``: :data:`SUMMARY_FIELDS` (and :data:`COMPLETED_FIELDS` when
    completed), its ``run_id`` (and its config's ``run.id``) the run id of its path."""
    doc = io.read_json(path, SUMMARY_FIELDS)
    rid = run_id_of(path)
    _same_run(doc["run_id"], path, rid, "run_id")
    run = doc["config"].get("run")
    if isinstance(run, Mapping) and "id" in run:
        _same_run(run["id"], path, rid, "config.run.id")
    if doc["status"] not in RUN_STATUSES:
        raise io.ArtifactError(path, "status", f"must be one of {', '.join(RUN_STATUSES)}, got "
                               f"{doc['status']!r}")
    if doc["status"] == ArtifactStatus.COMPLETED:
        io.check_fields(doc, path, COMPLETED_FIELDS)
        if not doc["steps"] >= 0:
            raise io.ArtifactError(path, "steps", f"must be >= 0, got {doc['steps']}")
        if not 0.0 <= doc["solved_fraction"] <= 1.0:
            raise io.ArtifactError(path, "solved_fraction",
                                   f"must be in [0, 1], got {doc['solved_fraction']}")
    return doc


def load_summaries(paths: Iterable[str | Path]) -> dict[str, dict[str, Any]]:
    """``{run_id: summary}`` keyed by each path's run id (:func:`load_summary`)."""
    return {run_id_of(p): load_summary(p) for p in paths}


def drawn_columns(n: int, m: int) -> list[str]:
    """The trajectory columns the stage-4 figures draw (:mod:`ccmpc.report.figures`) of an
    ``n``-state, ``m``-input process: time, states, targets, inputs, distance, envelope."""
    xs = state_columns(n)
    return ["t", *xs, *[f"ref_{c}" for c in xs], *input_columns(m), "distance", "envelope"]


def load_trajectory(path: str | Path, summary: Mapping, n: int, m: int) -> Any:
    """A completed run's ``trajectory.parquet``: the columns the figures draw
    (:func:`drawn_columns`), ``steps + 1`` rows (its summary's), finite increasing times,
    finite states and targets, and the run id of its path in its config metadata (when it has
    one)."""
    df = io.read_parquet(path, drawn_columns(n, m))
    rid = run_id_of(path)
    if "ccmpc_config" in df.attrs:
        try:
            run = json.loads(df.attrs["ccmpc_config"])["run"]["id"]
        except (ValueError, TypeError, KeyError) as exc:
            raise io.ArtifactError(path, "metadata ccmpc_config", f"not a run's config ({exc})"
                                   ) from None
        _same_run(run, path, rid, "metadata ccmpc_config.run.id")
    if len(df) != summary["steps"] + 1:
        raise io.ArtifactError(path, "rows", f"{len(df)}, its summary has {summary['steps']} "
                               "steps (steps + 1 rows)")
    values = {}
    for col in drawn_columns(n, m):  # numbers (NaN allowed where nothing applies)
        try:
            values[col] = df[col].to_numpy(float)
        except (TypeError, ValueError):
            raise io.ArtifactError(path, f"column {col}", "not numbers") from None
    t = values["t"]
    if not (np.all(np.isfinite(t)) and np.all(np.diff(t) > 0)):
        raise io.ArtifactError(path, "column t", "must be finite and increasing")
    xs = state_columns(n)
    for col in [*xs, *[f"ref_{c}" for c in xs]]:
        bad = ~np.isfinite(values[col])
        if bad.any():
            raise io.ArtifactError(path, f"column {col}", f"not finite in row {int(bad.argmax())}")
    return df


def _check_tau_beta(doc: Mapping, path: str | Path) -> None:
    key = cr.metric_key(path)
    if key is not None and (cr.fmt(doc["tau"]), cr.fmt(doc["beta"])) != key:
        raise io.ArtifactError(path, "tau, beta", f"{cr.fmt(doc['tau'])}, {cr.fmt(doc['beta'])} "
                               f"in the file, its name says {key[0]}, {key[1]}")


def load_metrics(paths: Iterable[str | Path]) -> dict[str, dict[str, Any]]:
    """``{path: metric artifact}`` with :data:`METRIC_FIELDS`, each the ``tau``, ``beta`` of
    its file name."""
    out = {}
    for p in paths:
        out[str(p)] = doc = io.read_json(p, METRIC_FIELDS)
        _check_tau_beta(doc, p)
    return out


def load_verifications(paths: Iterable[str | Path]) -> dict[str, dict[str, Any]]:
    """``{path: verification}`` with :data:`VERIFICATION_FIELDS`, each the ``tau``, ``beta`` of
    its file name; a completed one with ``feasibility.fraction_feasible`` in ``[0, 1]``."""
    out = {}
    for p in paths:
        out[str(p)] = doc = io.read_json(p, VERIFICATION_FIELDS)
        _check_tau_beta(doc, p)
        if doc["status"] not in VERIFICATION_STATUSES:
            raise io.ArtifactError(p, "status", f"must be one of "
                                   f"{', '.join(VERIFICATION_STATUSES)}, got {doc['status']!r}")
        if doc["status"] == ArtifactStatus.COMPLETED:
            io.check_fields(doc, p, {"feasibility": {"fraction_feasible": _NUMBER}})
            frac = doc["feasibility"]["fraction_feasible"]
            if frac is not None and not 0.0 <= frac <= 1.0:
                raise io.ArtifactError(p, "feasibility.fraction_feasible",
                                       f"must be in [0, 1], got {frac}")
    return out


def iae_per_state(summary: Mapping, proc: Mapping) -> dict[str, float]:
    """``{iae_x1: ..., iae_xn: ...}`` from the summary's ``iae_per_state`` (NaN if absent)."""
    values = summary.get("iae_per_state") or []
    cols = iae_state_columns(proc)
    if len(values) != len(cols):
        values = [None] * len(cols)
    return {c: as_number(v) for c, v in zip(cols, values, strict=True)}


def priced_cost(s: Mapping) -> float:
    """The ``energy_cost`` column: the closed loop's economic cost ``sum_k pbar_k l(x_k, u_k)
    tau_Delta`` at the scenario's price (:func:`ccmpc.simulation.audit.summarise`'s
    ``economic_cost``; for the paper's ``l = ||u||^2`` the priced input energy
    ``sum pbar_k |u_k|^2 tau_Delta``)."""
    return as_number(s.get("economic_cost", s.get("energy_cost", s.get("control_energy"))))
