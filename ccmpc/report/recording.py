"""Rerun recordings (``.rrd``) of one closed-loop run, laid out by a blueprint (rerun-sdk 0.41).

One private :class:`rerun.RecordingStream` per call (never the global recording); time series
go through :meth:`RecordingStream.send_columns` on one duration timeline ``time`` (the process's
time in seconds when its unit is one of :data:`ccmpc.report.units.SECONDS_PER_UNIT`); the
blueprint is stored as the default and active one; the file is written to a hidden temporary
file beside ``path`` and replaced onto it. No viewer, network or analytics is touched.

Names, labels and units come from ``meta["process"]``
(:meth:`ccmpc.processes.base.Process.describe`); without it the states are ``x1..xn``, the
input ``u`` (``u1..um``). Entity paths use the trajectory's generic column names::

    states/{x1..xn,ref_x1..ref_xn}      states and targets
    input/{u,u_min,u_max}               applied input and its bounds (``u1, u1_min, ...``)
    distance/{d,envelope}               d(x_k, x*_k) and its guaranteed bound (shrinking_Rdist)
    distance/{log10_d,log10_envelope}   the same in log10 (Rerun has no log axis for plots)
    solver/{solve_time_ms,iterations,slack,fallback}, solver/status, solver/status_lane
    plan/{x1..xn,u}, plan/past/..., plan/ref/..., plan/guides, plan/u_guides
                                        the predicted horizon at each step against time ahead
    config                              the run's config as YAML (Markdown)

Views: one time-series view per state with its target (titled by its label and name), or one
for both states of a two-state process whose states share a unit (:func:`_state_groups`); one
per input with its bounds; the distance and the solver (tabs); one plan view (value against
time ahead) per state group and per input; the solver log, status lane and config (tabs). More
than two state views are laid out in a two-column grid, in the time-series column and in the
plan column alike. There is no
phase-plane (``x1`` against ``x2``) view: the only 2-D views are the plan views, so nothing
assumes two states or one input.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping, Sequence
from types import SimpleNamespace
from typing import Any

import numpy as np
import pandas as pd
import rerun as rr
import rerun.blueprint as rrb
import yaml
from rerun.error_utils import catch_and_log_exceptions

from ccmpc.io import atomic_path, to_jsonable
from ccmpc.report import units
from ccmpc.status import Status

__all__ = ["APPLICATION_ID", "REQUIRED_COLUMNS", "TIMELINE", "required_columns",
           "write_recording"]

APPLICATION_ID = "ccmpc"
TIMELINE = "time"

# the solver columns of a simulated trajectory that the recording shows
SOLVER_COLUMNS = ("status", "solve_time_s", "iterations", "distance", "envelope", "slack",
                  "fallback")


def required_columns(n: int = 2, m: int = 1) -> tuple[str, ...]:
    """The trajectory columns a recording needs: ``t, x1..xn, ref_x1..ref_xn, u`` (``u1..um``)
    and the solver columns."""
    xs = units.state_columns(n)
    return ("t", *xs, *[f"ref_{c}" for c in xs], *units.input_columns(m), *SOLVER_COLUMNS)


REQUIRED_COLUMNS = required_columns(2, 1)  # two states, one input

_STATE_COLORS = ((31, 119, 180), (255, 127, 14), (148, 103, 189), (140, 86, 75),
                 (227, 119, 194), (23, 190, 207))
_INPUT_COLORS = ((44, 160, 44), (188, 189, 34), (127, 127, 127))
_C_X1 = _STATE_COLORS[0]
_C_U = _INPUT_COLORS[0]
_C_D = (148, 103, 189)
_C_ENV = (214, 39, 40)
_C_GREY = (150, 150, 150)
_C_NOW = (220, 220, 220)

_STATUS_LEVEL = {
    Status.SOLVED: "INFO",
    Status.RELAXED: "INFO",
    Status.NO_NLP: "DEBUG",
    Status.ACCEPTABLE: "WARN",
    Status.INFEASIBLE: "ERROR",
    Status.MAX_ITER: "ERROR",
    Status.SOLVER_FAILED: "ERROR",
    Status.GEODESIC_FAILED: "ERROR",
}
_STATUS_COLOR = {
    Status.SOLVED: (44, 160, 44),
    Status.RELAXED: (120, 190, 60),
    Status.ACCEPTABLE: (255, 200, 0),
    Status.NO_NLP: (150, 150, 150),
    Status.INFEASIBLE: (214, 39, 40),
    Status.MAX_ITER: (255, 127, 14),
    Status.SOLVER_FAILED: (140, 20, 20),
    Status.GEODESIC_FAILED: (120, 40, 120),
}

_LINE = rr.Radius.ui_points(1.5)
_THIN = rr.Radius.ui_points(0.75)
_NODE = rr.Radius.ui_points(3.0)


def write_recording(
    path: str | os.PathLike,
    trajectory: pd.DataFrame,
    plans: Mapping[str, np.ndarray],
    meta: Mapping[str, Any],
) -> None:
    """Write a laid-out Rerun recording of one closed-loop run, atomically.

    Parameters
    ----------
    path
        Destination ``.rrd``; it appears only once complete (temp file + :func:`os.replace`).
    trajectory
        One row per sampling step with the columns of :func:`required_columns` (``n`` states,
        ``m`` inputs); ``t`` strictly increasing, in the process's time unit.
        ``distance``/``envelope`` may be NaN (non-finite or non-positive values are left out of
        the series, also of the log10 ones). Rows with no applied input (inputs NaN, e.g. the
        final state) carry no solver data. May have zero rows.
    plans
        ``plan_t`` (H+1,) times ahead of the predicted states, ``plan_x`` (T, H+1, n) and
        ``plan_u`` (T, H, m), or (T, H) for one input, one per applied input: T is the number of
        rows, or one less when the last row is the final state with no input. May be empty.
        Steps whose plan has non-finite values (fallback steps) are skipped.
    meta
        ``run_id``, ``controller``, ``beta`` (float or None), ``x_bounds`` (n pairs
        ``[lo, hi]``), ``u_bounds`` (m pairs), ``config`` (logged as a text document) and,
        optionally, ``process``: the :meth:`ccmpc.processes.base.Process.describe` dict that
        names the states, inputs, units and time unit (generic ``x1..xn`` / ``u`` without units when
        absent).

    Raises
    ------
    ValueError
        On missing columns / keys or inconsistent shapes (before anything is written).
    RuntimeError
        If Rerun logging is disabled (``RERUN=off``), since no file would be produced.
    """
    run = _run(trajectory, plans, meta)
    blueprint = _blueprint(run.data, run.plan, run.proc, run.x_bounds, run.u_bounds)
    run_id = str(meta["run_id"])
    rec = rr.RecordingStream(application_id=APPLICATION_ID, recording_id=run_id)
    if not rec.is_enabled():
        raise RuntimeError("Rerun logging is disabled (RERUN=off?): no recording written")
    with atomic_path(path, suffix=".rrd") as tmp:
        try:
            # Strict mode for this thread only: a rejected value raises instead of a warning.
            with catch_and_log_exceptions(context="ccmpc.report.recording", strict=True):
                rec.save(tmp)
                rec.send_blueprint(blueprint, make_active=True, make_default=True)
                rec.send_recording_name(f"{run_id} ({meta.get('controller', '?')})")
                _log_run(rec, run, meta)
            rec.flush(timeout_sec=60.0)
        finally:
            rec.disconnect()  # closes the file sink (footer included) before the rename


def _log_run(rec: rr.RecordingStream, run: SimpleNamespace, meta: Mapping[str, Any]) -> None:
    """The run's config, time series, solver data and plans."""
    _log_config(rec, meta, run.proc)
    _log_series(rec, run.data, run.proc, run.u_bounds)
    _log_solver(rec, run.data, run.proc)
    if run.plan:
        _log_plan(rec, run.data, run.plan, run.proc, run.x_bounds, run.u_bounds)


# ----------------------------------------------------------------------------- inputs


def _run(trajectory: pd.DataFrame, plans: Mapping[str, np.ndarray],
         meta: Mapping[str, Any]) -> SimpleNamespace:
    """The checked inputs of :func:`write_recording`: ``x_bounds``, ``u_bounds``, ``proc``,
    ``data`` (:func:`_columns`) and ``plan`` (:func:`_plans`)."""
    missing = [k for k in ("run_id", "x_bounds", "u_bounds") if k not in meta]
    if missing:
        raise ValueError(f"meta: missing key(s) {missing}")
    x_bounds = _bounds(meta["x_bounds"], "x_bounds")
    u_bounds = _bounds(meta["u_bounds"], "u_bounds")
    proc = _process(meta.get("process"), len(x_bounds), len(u_bounds))
    data = _columns(trajectory, proc)
    return SimpleNamespace(x_bounds=x_bounds, u_bounds=u_bounds, proc=proc, data=data,
                           plan=_plans(plans, len(data["t"]), proc))


def _bounds(value: Any, key: str) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.ndim != 2 or arr.shape[1] != 2 or arr.shape[0] == 0:
        raise ValueError(f"meta: {key} must be a list of [lo, hi] pairs, got {value!r}")
    return arr


def _process(desc: Mapping[str, Any] | None, n: int, m: int) -> dict[str, Any]:
    """The process description (checked against the bounds), or generic names without units."""
    if not desc:
        proc = units.generic_process(n, m)
        for v in proc["states"] + proc["inputs"]:
            v["label"] = v["name"]
        return proc
    proc = {"model": str(desc.get("model", "")), "time_unit": str(desc.get("time_unit", "")),
            "states": [dict(v) for v in desc.get("states", [])],
            "inputs": [dict(v) for v in desc.get("inputs", [])]}
    if len(proc["states"]) != n or len(proc["inputs"]) != m:
        raise ValueError(
            f"meta: process {proc['model']!r} has {len(proc['states'])} states and "
            f"{len(proc['inputs'])} inputs, but x_bounds / u_bounds give {n} and {m}"
        )
    for v in proc["states"] + proc["inputs"]:
        v.setdefault("label", v["name"])
        v["unit"] = str(v.get("unit") or "")
    proc["n"], proc["m"] = n, m
    return proc


def _columns(trajectory: pd.DataFrame, proc: Mapping[str, Any]) -> dict[str, np.ndarray]:
    """Validate the trajectory and return its columns as NumPy arrays (float/str/bool), plus
    ``clock``: the time in seconds for the timeline."""
    required = required_columns(proc["n"], proc["m"])
    missing = [c for c in required if c not in trajectory.columns]
    if missing:
        raise ValueError(f"trajectory: missing column(s) {missing}")
    out: dict[str, np.ndarray] = {}
    for name in required:
        col = trajectory[name]
        if name == "status":
            out[name] = np.array(["n/a" if pd.isna(s) else str(s) for s in col], dtype=object)
        elif name == "fallback":
            out[name] = np.array([bool(v) if not pd.isna(v) else False for v in col], dtype=bool)
        else:
            num = pd.to_numeric(col, errors="coerce")
            out[name] = num.to_numpy(dtype=float, na_value=np.nan)
    t = out["t"]
    if not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0):
        raise ValueError("trajectory: 't' must be finite and strictly increasing")
    out["clock"] = t * (units.seconds_per_time_unit(proc) or 1.0)
    us = np.column_stack([out[c] for c in units.input_columns(proc["m"])]) if len(t) else \
        np.zeros((0, proc["m"]))
    out["applied"] = np.all(np.isfinite(us), axis=1)
    return out


def _plans(plans: Mapping[str, np.ndarray], rows: int, proc: Mapping[str, Any]
           ) -> dict[str, np.ndarray]:
    """Validate the plan arrays; return {} when there is nothing to draw.

    ``plan_u`` is returned as ``(steps, H, m)``."""
    if not plans or "plan_x" not in plans or rows == 0:
        return {}
    if "plan_t" not in plans:
        raise ValueError("plans: 'plan_x' given without 'plan_t'")
    n, m = proc["n"], proc["m"]
    plan_t = np.asarray(plans["plan_t"], dtype=float).reshape(-1)
    plan_x = np.asarray(plans["plan_x"], dtype=float)
    steps = plan_x.shape[0] if plan_x.ndim == 3 else -1
    if steps not in (rows, rows - 1) or plan_x.shape[1:] != (plan_t.size, n):
        raise ValueError(
            f"plans: plan_x has shape {plan_x.shape}, expected "
            f"({rows} or {rows - 1}, {plan_t.size}, {n})"
        )
    out = {"plan_t": plan_t, "plan_x": plan_x}
    if "plan_u" in plans and np.size(plans["plan_u"]):
        plan_u = np.asarray(plans["plan_u"], dtype=float)
        if plan_u.ndim == 2 and m == 1:  # (T, H): one input without its axis
            plan_u = plan_u[:, :, None]
        if plan_u.shape != (steps, plan_t.size - 1, m):
            short = f" or {(steps, plan_t.size - 1)}" if m == 1 else ""
            raise ValueError(
                f"plans: plan_u has shape {np.shape(plans['plan_u'])}, expected "
                f"{(steps, plan_t.size - 1, m)}{short} ({m} input(s))"
            )
        out["plan_u"] = plan_u
    return out


# ----------------------------------------------------------------------------- naming


def _with_unit(name: str, unit: str) -> str:
    return f"{name} [{unit}]" if unit else name


# at most this many states (of one unit) share a view; beyond it, one view per state
SHARED_VIEW_MAX_STATES = 2
# the columns of the grid that holds more than two state views (and their plan views)
GRID_COLUMNS = 2


def _title(var: Mapping[str, Any]) -> str:
    """``Label name`` (e.g. ``Coolant temperature T_c``), or the name alone when it is its own
    label (no process description)."""
    label, name = var["label"], var["name"]
    return name if label == name else f"{label[:1].upper()}{label[1:]} {name}"


def _state_groups(proc: Mapping[str, Any], x_bounds: np.ndarray) -> list[dict[str, Any]]:
    """States drawn together: both states of a two-state process when they share a unit, else
    one group per state (one state, different units, or more than
    :data:`SHARED_VIEW_MAX_STATES` states, whose lines and targets in one view could not be told
    apart); a single state's view is titled by its label and name (``Body temperature T``).

    Each group: ``cols`` (trajectory columns), ``idx``, ``unit``, ``range`` (bounds), ``title``
    and ``guides`` (entity of its plan-view axes)."""
    cols = units.state_columns(proc["n"])
    states = proc["states"]
    if 1 < len(states) <= SHARED_VIEW_MAX_STATES and units.common_unit(states) is not None:
        idx = list(range(len(cols)))
        names = ", ".join(s["name"] for s in states)
        return [{"cols": cols, "idx": idx, "unit": states[0]["unit"],
                 "range": (float(x_bounds[:, 0].min()), float(x_bounds[:, 1].max())),
                 "title": f"States {names}", "guides": "plan/guides"}]
    return [{"cols": [c], "idx": [i], "unit": s["unit"],
             "range": (float(x_bounds[i, 0]), float(x_bounds[i, 1])),
             "title": _title(s),
             "guides": f"plan/guides_{c}"}
            for i, (c, s) in enumerate(zip(cols, states, strict=True))]


def _input_entity(col: str, suffix: str) -> str:
    return f"input/{col}_{suffix}"


# ----------------------------------------------------------------------------- logging


def _times(seconds: np.ndarray) -> rr.TimeColumn:
    """Duration column from seconds, rounded to whole nanoseconds (no float truncation)."""
    return rr.TimeColumn(TIMELINE,
                         duration=np.rint(seconds * 1e9).astype(np.int64).view("m8[ns]"))


def _scalars(
    rec: rr.RecordingStream,
    entity: str,
    clock: np.ndarray,
    values: np.ndarray,
    name: str,
    color: Sequence[int],
    *,
    width: float = 1.5,
    step: bool = False,
) -> None:
    """Send one scalar series (finite values only) and its static line style."""
    keep = np.isfinite(values)
    if not keep.any():
        return
    rec.send_columns(
        entity,
        indexes=[_times(clock[keep])],
        columns=rr.Scalars.columns(scalars=values[keep]),
        strict=True,
    )
    mode = "StepAfter" if step else "Linear"
    rec.log(
        entity,
        rr.SeriesLines(names=name, colors=[color], widths=width, interpolation_mode=mode),
        static=True,
        strict=True,
    )


def _log10(values: np.ndarray) -> np.ndarray:
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(values > 0, np.log10(values), np.nan)


def _log_config(rec: rr.RecordingStream, meta: Mapping[str, Any],
                proc: Mapping[str, Any]) -> None:
    head = {k: meta.get(k) for k in ("run_id", "controller", "beta", "x_bounds", "u_bounds")}
    head["process"] = proc.get("model") or "(not given: generic names, no units)"
    tu = proc.get("time_unit", "")
    states = ", ".join(_with_unit(f"{s['name']} ({s['label']})", s["unit"])
                       for s in proc["states"])
    inputs = ", ".join(_with_unit(f"{v['name']} ({v['label']})", v["unit"])
                       for v in proc["inputs"])
    if units.seconds_per_time_unit(proc) is not None:
        clock = f"the `time` timeline is the run's time t [{tu}] as a duration"
    else:
        clock = (f"the `time` timeline shows the run's time t{' [' + tu + ']' if tu else ''} "
                 "as if it were seconds")
    text = (
        f"# Run `{meta['run_id']}`\n\n"
        f"States: {states}. Inputs: {inputs}. Time unit: {tu or 'not given'}; {clock}.\n\n"
        f"```yaml\n{_yaml(head)}```\n\n## Config\n\n"
        f"```yaml\n{_yaml(meta.get('config', {}))}```\n"
    )
    rec.log("config", rr.TextDocument(text, media_type="text/markdown"), static=True, strict=True)


def _yaml(obj: Any) -> str:
    plain = json.loads(json.dumps(to_jsonable(obj), default=str))  # plain JSON types only
    return yaml.safe_dump(plain, sort_keys=False, default_flow_style=None, width=100,
                          allow_unicode=True)


def _log_series(rec: rr.RecordingStream, d: dict[str, np.ndarray], proc: Mapping[str, Any],
                u_bounds: np.ndarray) -> None:
    t, clock = d["t"], d["clock"]
    if t.size == 0:
        return
    for i, (col, st) in enumerate(zip(units.state_columns(proc["n"]), proc["states"], strict=True)):
        color = _STATE_COLORS[i % len(_STATE_COLORS)]
        _scalars(rec, f"states/{col}", clock, d[col], _with_unit(st["name"], st["unit"]), color,
                 width=2.0)
        _scalars(rec, f"states/ref_{col}", clock, d[f"ref_{col}"],
                 _with_unit(f"{st['name']}*", st["unit"]), color, width=1.0, step=True)
    ones = np.ones_like(t)
    for j, (col, var) in enumerate(zip(units.input_columns(proc["m"]), proc["inputs"],
                                       strict=True)):
        color = _INPUT_COLORS[j % len(_INPUT_COLORS)]
        _scalars(rec, f"input/{col}", clock, d[col], _with_unit(var["name"], var["unit"]), color,
                 width=2.0, step=True)
        _scalars(rec, _input_entity(col, "min"), clock, u_bounds[j, 0] * ones,
                 f"{var['name']}_min", _C_GREY, width=1.0)
        _scalars(rec, _input_entity(col, "max"), clock, u_bounds[j, 1] * ones,
                 f"{var['name']}_max", _C_GREY, width=1.0)
    _scalars(rec, "distance/d", clock, d["distance"], "d(x, x*)", _C_D, width=2.0)
    _scalars(rec, "distance/envelope", clock, d["envelope"], "envelope", _C_ENV, width=1.0)
    _scalars(rec, "distance/log10_d", clock, _log10(d["distance"]), "log10 d(x, x*)", _C_D,
             width=2.0)
    _scalars(
        rec,
        "distance/log10_envelope",
        clock,
        _log10(d["envelope"]),
        "log10 envelope",
        _C_ENV,
        width=1.0,
    )


def _log_solver(rec: rr.RecordingStream, d: dict[str, np.ndarray],
                proc: Mapping[str, Any]) -> None:
    applied = d["applied"]  # the final recorded state has no input, hence no solve
    if not applied.any():
        return
    tu = proc.get("time_unit", "")
    d = {k: v[applied] for k, v in d.items()}
    t, clock, steps = d["t"], d["clock"], np.flatnonzero(applied)
    _scalars(rec, "solver/solve_time_ms", clock, 1e3 * d["solve_time_s"], "solve time [ms]",
             _C_D)
    _scalars(rec, "solver/iterations", clock, d["iterations"], "iterations", _C_X1, step=True)
    _scalars(rec, "solver/slack", clock, d["slack"], "slack", _C_ENV)
    _scalars(rec, "solver/fallback", clock, d["fallback"].astype(float), "fallback", _C_GREY,
             step=True)
    status = d["status"]
    lines, levels = [], []
    for k, (s, fb) in enumerate(zip(status, d["fallback"], strict=True)):
        it = d["iterations"][k]
        extra = [f"{it:.0f} it"] if np.isfinite(it) else []
        if np.isfinite(d["solve_time_s"][k]):
            extra.append(f"{1e3 * d['solve_time_s'][k]:.2f} ms")
        if d["slack"][k] > 0:
            extra.append(f"slack {d['slack'][k]:.3g}")
        when = f"t={t[k]:g}{' ' + tu if tu else ''}"
        text = f"k={steps[k]} {when}: {s}" + (f" ({', '.join(extra)})" if extra else "")
        level = _STATUS_LEVEL.get(s, "WARN")
        if fb:
            text += " -> fallback applied"
            level = "ERROR" if level == "ERROR" else "WARN"
        lines.append(text)
        levels.append(level)
    times = [_times(clock)]
    rec.send_columns(
        "solver/status",
        indexes=times,
        columns=rr.TextLog.columns(text=lines, level=levels),
        strict=True,
    )
    rec.send_columns(
        "solver/status_lane",
        indexes=times,
        columns=rr.StateChange.columns(state=list(status)),
        strict=True,
    )
    values = sorted(set(status) | set(_STATUS_COLOR))
    rec.log(
        "solver/status_lane",
        rr.StateConfiguration(
            values=values, colors=[_STATUS_COLOR.get(v, (255, 0, 255)) for v in values]
        ),
        static=True,
        strict=True,
    )


def _plan_window(plan_t: np.ndarray) -> tuple[float, float]:
    """Horizontal extent (time ahead) of the plan views: [-horizon, horizon]."""
    end = float(plan_t[-1]) if plan_t[-1] > 0 else 10.0
    return -end, end


def _display(lo: float, hi: float, x_lo: float, x_hi: float) -> rr.Transform3D:
    """Static display transform: y up (2D views point y down) and a ~2:1 aspect."""
    sx = 2.0 * (hi - lo) / (x_hi - x_lo)
    return rr.Transform3D(scale=[sx, -1.0, 1.0])


def _staircase(t: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Zero-order hold polyline through knots ``t`` (len n+1) with values ``u`` (len n)."""
    xs = np.repeat(t, 2)[1:-1]
    ys = np.repeat(u, 2)
    return np.column_stack([xs, ys])


def _log_plan(
    rec: rr.RecordingStream,
    d: dict[str, np.ndarray],
    plan: dict[str, np.ndarray],
    proc: Mapping[str, Any],
    x_bounds: np.ndarray,
    u_bounds: np.ndarray,
) -> None:
    """The plan views' entities against time ahead: every state group's and every input's
    plan per step, its past and (states) its target, and the views' guides."""
    window = _plan_window(plan["plan_t"])
    ahead = SimpleNamespace(window=window, time_unit=proc.get("time_unit", ""),
                            past_start=np.searchsorted(d["t"], d["t"] + window[0], side="left"))
    for group in _state_groups(proc, x_bounds):
        _log_state_plan(rec, d, plan, group, ahead)
    if "plan_u" not in plan:
        return
    for j, (col, var) in enumerate(zip(units.input_columns(proc["m"]), proc["inputs"],
                                       strict=True)):
        _log_input_plan(rec, d, plan, (j, col, var), (float(u_bounds[j, 0]),
                                                      float(u_bounds[j, 1])), ahead)


def _log_state_plan(rec: rr.RecordingStream, d: dict[str, np.ndarray],
                    plan: dict[str, np.ndarray], group: dict[str, Any],
                    ahead: SimpleNamespace) -> None:
    """One state group's plans (strips and nodes per step), past and targets, and guides."""
    t, clock, plan_t, plan_x = d["t"], d["clock"], plan["plan_t"], plan["plan_x"]
    x_lo, x_hi = ahead.window
    rows = np.flatnonzero(np.all(np.isfinite(plan_x), axis=(1, 2)))
    lo, hi = group["range"]
    state_tf = _display(lo, hi, x_lo, x_hi)
    for j, name in zip(group["idx"], group["cols"], strict=True):
        color = _STATE_COLORS[j % len(_STATE_COLORS)]
        entity = f"plan/{name}"
        if rows.size:
            strips = np.stack(
                [np.broadcast_to(plan_t, (rows.size, plan_t.size)), plan_x[rows, :, j]], axis=-1
            )
            rec.send_columns(
                entity,
                indexes=[_times(clock[rows])],
                columns=rr.LineStrips2D.columns(strips=strips),
                strict=True,
            )
            _send_nodes(rec, entity, clock[rows], strips)
        rec.log(
            entity,
            state_tf,
            rr.LineStrips2D.from_fields(colors=[color], radii=_LINE),
            rr.Points2D.from_fields(colors=[color], radii=_NODE),
            static=True,
            strict=True,
        )
        values = d[name]
        past = [
            np.column_stack([t[s : k + 1] - t[k], values[s : k + 1]])
            for k, s in enumerate(ahead.past_start)
        ]
        _strips(rec, f"plan/past/{name}", clock, past, color, _THIN, state_tf)
        ref_strips = [np.array([[0.0, r], [x_hi, r]]) for r in d[f"ref_{name}"]]
        _strips(rec, f"plan/ref/{name}", clock, ref_strips, color, _THIN, state_tf)
    _guides(rec, group["guides"], plan_t, ahead.window, (lo, hi), group["unit"],
            ahead.time_unit, state_tf)


def _log_input_plan(rec: rr.RecordingStream, d: dict[str, np.ndarray],
                    plan: dict[str, np.ndarray], which: tuple[int, str, Mapping[str, Any]],
                    u_range: tuple[float, float], ahead: SimpleNamespace) -> None:
    """Input ``j``'s (column ``col``, variable ``var``) planned staircase and nodes per step,
    its past inputs, and its guides."""
    j, col, var = which
    t, clock, plan_t = d["t"], d["clock"], plan["plan_t"]
    color = _INPUT_COLORS[j % len(_INPUT_COLORS)]
    input_tf = _display(*u_range, *ahead.window)
    plan_u = plan["plan_u"][:, :, j]
    urows = np.flatnonzero(np.all(np.isfinite(plan_u), axis=1))
    stairs = [_staircase(plan_t, plan_u[k]) for k in urows]
    _strips(rec, f"plan/{col}", clock[urows], stairs, color, _LINE, input_tf)
    if urows.size:
        nodes = np.stack(
            [np.broadcast_to(plan_t[:-1], (urows.size, plan_t.size - 1)), plan_u[urows]], axis=-1
        )
        _send_nodes(rec, f"plan/{col}", clock[urows], nodes)
    rec.log(
        f"plan/{col}", rr.Points2D.from_fields(colors=[color], radii=_NODE), static=True,
        strict=True,
    )
    u = d[col]
    past_u = [_staircase(t[s : k + 1] - t[k], u[s:k]) for k, s in enumerate(ahead.past_start)]
    _strips(rec, f"plan/past/{col}", clock, past_u, color, _THIN, input_tf)
    _guides(rec, f"plan/{col}_guides", plan_t, ahead.window, u_range, var["unit"],
            ahead.time_unit, input_tf)


def _send_nodes(rec: rr.RecordingStream, entity: str, clock: np.ndarray,
                nodes: np.ndarray) -> None:
    """The nodes ``(steps, k, 2)`` of one plan per step as points, ``k`` per step."""
    rec.send_columns(
        entity,
        indexes=[_times(clock)],
        columns=rr.Points2D.columns(positions=nodes.reshape(-1, 2)).partition(
            [nodes.shape[1]] * nodes.shape[0]
        ),
        strict=True,
    )


def _strips(
    rec: rr.RecordingStream,
    entity: str,
    clock: np.ndarray,
    strips: list[np.ndarray],
    color: Sequence[int],
    radius: Any,
    transform: rr.Transform3D,
) -> None:
    """One line strip per step (rows with fewer than two finite points are dropped)."""
    keep = [k for k, s in enumerate(strips) if len(s) >= 2 and np.all(np.isfinite(s))]
    if keep:
        rec.send_columns(
            entity,
            indexes=[_times(clock[keep])],
            columns=rr.LineStrips2D.columns(strips=[strips[k] for k in keep]),
            strict=True,
        )
    rec.log(
        entity,
        transform,
        rr.LineStrips2D.from_fields(colors=[color], radii=radius),
        static=True,
        strict=True,
    )


def _guides(
    rec: rr.RecordingStream,
    entity: str,
    plan_t: np.ndarray,
    xr: tuple[float, float],
    yr: tuple[float, float],
    unit: str,
    time_unit: str,
    transform: rr.Transform3D,
) -> None:
    """Static axes for a plan view: bounds, "now" and the non-uniform horizon knots."""
    (x_lo, x_hi), (lo, hi) = xr, yr
    strips = [[[x_lo, lo], [x_hi, lo]], [[x_lo, hi], [x_hi, hi]], [[0.0, lo], [0.0, hi]]]
    sep_u, sep_t = (" " if unit else ""), (" " if time_unit else "")
    labels = [f"{lo:g}{sep_u}{unit}", f"{hi:g}{sep_u}{unit}", "now"]
    for tk in plan_t[1:]:
        strips.append([[float(tk), lo], [float(tk), lo + 0.04 * (hi - lo)]])
        labels.append(f"+{tk:g}{sep_t}{time_unit}")
    colors = [_C_GREY, _C_GREY, _C_NOW] + [_C_GREY] * (len(strips) - 3)
    rec.log(
        entity,
        transform,
        rr.LineStrips2D(strips, colors=colors, radii=_THIN, labels=labels, show_labels=True),
        static=True,
        strict=True,
    )


# ----------------------------------------------------------------------------- blueprint


def _padded(lo: float, hi: float) -> tuple[float, float]:
    pad = 0.05 * (hi - lo)
    return lo - pad, hi + pad


def _blueprint(
    d: dict[str, np.ndarray],
    plan: dict[str, np.ndarray],
    proc: Mapping[str, Any],
    x_bounds: np.ndarray,
    u_bounds: np.ndarray,
) -> rrb.Blueprint:
    """Two columns: time series on the left; plan, solver status and config on the right.

    The state views (and the state plan views) come first in their column, in a grid of
    :data:`GRID_COLUMNS` columns when there are more than two of them (:func:`_stack`)."""
    groups = _state_groups(proc, x_bounds)
    left = _series_views(d, proc, groups, u_bounds)
    right = _plan_views(plan, proc, groups, u_bounds) if plan else []
    right.append(
        rrb.Tabs(
            rrb.TextLogView(origin="solver/status", name="Solver status"),
            rrb.StateTimelineView(origin="solver/status_lane", name="Status lane"),
            rrb.TextDocumentView(origin="config", name="Config"),
            name="Status / config",
        )
    )
    return rrb.Blueprint(
        rrb.Horizontal(_column(left), _column(right), column_shares=[3, 2]),
        rrb.TimePanel(timeline=TIMELINE),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
    )


def _series_views(d: dict[str, np.ndarray], proc: Mapping[str, Any],
                  groups: list[dict[str, Any]], u_bounds: np.ndarray,
                  ) -> list[rrb.Container | rrb.View]:
    """The left column: states against targets, inputs within ``U``, the distance (when
    logged) and the solver's series."""
    left: list[rrb.Container | rrb.View] = _stack([
        rrb.TimeSeriesView(
            origin="states",
            name=_with_unit(f"{g['title']} vs targets", g["unit"]),
            contents=[f"$origin/{c}" for c in g["cols"]]
            + [f"$origin/ref_{c}" for c in g["cols"]],
            axis_y=rrb.ScalarAxis(range=_padded(*g["range"])),
        )
        for g in groups
    ], "States")
    for j, (col, var) in enumerate(zip(units.input_columns(proc["m"]), proc["inputs"],
                                       strict=True)):
        left.append(rrb.TimeSeriesView(
            origin="input",
            name=_with_unit(_title(var), var["unit"]),
            contents=[f"$origin/{col}", f"$origin/{col}_min", f"$origin/{col}_max"],
            axis_y=rrb.ScalarAxis(range=_padded(float(u_bounds[j, 0]), float(u_bounds[j, 1]))),
        ))
    if np.isfinite(d["distance"]).any() or np.isfinite(d["envelope"]).any():
        left.append(rrb.Tabs(
            rrb.TimeSeriesView(origin="distance", name="log10 distance",
                               contents=["$origin/log10_d", "$origin/log10_envelope"]),
            rrb.TimeSeriesView(origin="distance", name="distance (linear)",
                               contents=["$origin/d", "$origin/envelope"]),
            name="Distance",
        ))
    left.append(rrb.Tabs(
        rrb.TimeSeriesView(origin="solver/solve_time_ms", name="Solve time [ms]"),
        rrb.TimeSeriesView(origin="solver/iterations", name="Iterations"),
        rrb.TimeSeriesView(origin="solver/slack", name="Slack"),
        rrb.TimeSeriesView(origin="solver/fallback", name="Fallback"),
        name="Solver",
    ))
    return left


def _plan_views(plan: dict[str, np.ndarray], proc: Mapping[str, Any],
                groups: list[dict[str, Any]], u_bounds: np.ndarray,
                ) -> list[rrb.Container | rrb.View]:
    """The plan views of the right column: the state groups' (a grid of more than two), then
    the inputs' (when planned)."""
    tu = proc.get("time_unit", "")
    window = _plan_window(plan["plan_t"])
    ahead = f"time ahead{' [' + tu + ']' if tu else ''}"
    plan_views = []
    for g in groups:
        unit = f", {g['unit']}" if g["unit"] else ""
        names = ", ".join(proc["states"][i]["name"] for i in g["idx"])
        contents = [f"+ plan/{p}{c}" for c in g["cols"] for p in ("", "past/", "ref/")]
        plan_views.append(_plan_view(f"Plan: {names} ({ahead}{unit})",
                                     contents + [f"+ {g['guides']}"], window, g["range"]))
    right = _stack(plan_views, "Plans of the states")
    if "plan_u" in plan:
        for j, (col, var) in enumerate(zip(units.input_columns(proc["m"]), proc["inputs"],
                                           strict=True)):
            unit = f", {var['unit']}" if var["unit"] else ""
            right.append(_plan_view(
                f"Plan: {var['name']} ({ahead}{unit})",
                [f"+ plan/{col}", f"+ plan/{col}_guides", f"+ plan/past/{col}"],
                window, (float(u_bounds[j, 0]), float(u_bounds[j, 1])),
            ))
    return right


def _stack(views: list[rrb.View], name: str) -> list[rrb.Container | rrb.View]:
    """The views as they are (up to two), or one grid of :data:`GRID_COLUMNS` columns."""
    if len(views) <= 2:
        return list(views)
    return [rrb.Grid(*views, grid_columns=GRID_COLUMNS, name=name)]


def _column(items: list[rrb.Container | rrb.View]) -> rrb.Vertical:
    """One column; a grid of :func:`_stack` gets one share per row of views, so that its
    views are as tall as the others (no shares when there is no grid)."""
    rows = [-(-len(i.contents) // GRID_COLUMNS) if isinstance(i, rrb.Grid) else 1
            for i in items]
    return rrb.Vertical(*items, row_shares=rows if max(rows) > 1 else None)


def _plan_view(
    name: str, contents: list[str], xr: tuple[float, float], yr: tuple[float, float]
) -> rrb.Spatial2DView:
    """A Spatial2DView whose bounds match the display transform of :func:`_display`."""
    (x_lo, x_hi), (lo, hi) = xr, yr
    sx = 2.0 * (hi - lo) / (x_hi - x_lo)
    py = 0.08 * (hi - lo)
    return rrb.Spatial2DView(
        origin="plan",
        contents=contents,
        name=name,
        visual_bounds=rrb.VisualBounds2D(
            x_range=(sx * x_lo, sx * x_hi), y_range=(-hi - py, -lo + py)
        ),
    )
