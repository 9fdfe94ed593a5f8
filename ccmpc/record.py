"""Rerun recordings (``.rrd``) of one closed-loop run, laid out by a blueprint.

Written against the installed rerun-sdk 0.41 API:

* one private :class:`rerun.RecordingStream` per call (``application_id="ccmpc"``,
  ``recording_id=run_id``), never the global recording, so several recordings can be written in
  one process;
* time series go through :meth:`RecordingStream.send_columns` with one
  :class:`rerun.TimeColumn` ``time`` (a *duration* timeline in seconds, one tick per step);
* the blueprint is stored in the same file with
  ``RecordingStream.send_blueprint(bp, make_active=True, make_default=True)`` right after
  ``RecordingStream.save(tmp)``: it becomes the default of the ``ccmpc`` application *and* is
  activated on load, even if the viewer cached another layout for that application;
* the file is written to a hidden temporary file in the destination folder, flushed,
  disconnected (which closes the file and writes the RRD footer) and then :func:`os.replace`-d
  onto ``path``.

Entity paths::

    states/{x1,x2,ref_x1,ref_x2}        levels and targets [cm]
    input/{u,u_min,u_max}               applied pump voltage and its bounds [V]
    distance/{d,envelope}               Riemannian distance d(x_k, x*_k) and its guaranteed bound
    distance/{log10_d,log10_envelope}   the same in log10: Rerun 0.41 has no log axis for plots
    solver/{solve_time_ms,iterations,slack,fallback}
    solver/status                       TextLog, one line per step (level by status)
    solver/status_lane                  StateChange, a colour lane per status
    plan/{x1,x2,u}                      predicted horizon at each step (LineStrips2D + Points2D)
    plan/past/{x1,x2,u}, plan/ref/...   measured history and target for the same 2D views
    config                              TextDocument (Markdown with the run's config as YAML)

The plan views use *time ahead* (``plan_t``, s) on the horizontal axis: a Spatial2DView has no
axes of its own, points +y down and keeps a 1:1 aspect, so each plan entity carries a static
:class:`rerun.Transform3D` that flips y and rescales time for display only (the logged positions
stay in seconds and cm / V), and ``plan/guides`` / ``plan/u_guides`` draw the bounds, "now" and
labelled ticks at the non-uniform horizon knots. The last ``plan_t[-1]`` seconds of measured data
are drawn to the left of "now" so the prediction is seen against what happened (absolute time
would not fit: the view cannot follow the time cursor).

Analytics and network: the SDK collects usage analytics only in viewer/catalog code paths
(``re_analytics``, switched off by ``rerun analytics disable``, which writes
``analytics_enabled: false`` to ``~/.config/rerun/analytics.json``, or by the env var ``CI``;
``FORCE_RERUN_ANALYTICS`` forces it on). There is no ``RERUN_ANALYTICS`` variable in 0.41. This
module only creates a buffered stream and a file sink: it never spawns or connects to a viewer,
never serves gRPC and never initialises the analytics pipeline (checked with strace: no
``socket``/``connect`` calls and no analytics config read). Process-wide state (environment,
global strict mode, global recording) is left untouched.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import pandas as pd
import rerun as rr
import rerun.blueprint as rrb
import yaml
from rerun.error_utils import catch_and_log_exceptions

from ccmpc.io import atomic_path, to_jsonable
from ccmpc.simulate import COLUMNS as TRAJECTORY_COLUMNS

__all__ = ["APPLICATION_ID", "TIMELINE", "write_recording"]

APPLICATION_ID = "ccmpc"
TIMELINE = "time"

# the trajectory table of ccmpc.simulate, less the columns the recording does not show
REQUIRED_COLUMNS = tuple(
    c for c in TRAJECTORY_COLUMNS
    if c not in ("relaxed", "plan_slack", "plan_excess", "newton", "target_index")
)

_C_X1 = (31, 119, 180)
_C_X2 = (255, 127, 14)
_C_U = (44, 160, 44)
_C_D = (148, 103, 189)
_C_ENV = (214, 39, 40)
_C_GREY = (150, 150, 150)
_C_NOW = (220, 220, 220)

_STATUS_LEVEL = {
    "solved": "INFO",
    "n/a": "DEBUG",
    "acceptable": "WARN",
    "infeasible": "ERROR",
    "max_iter": "ERROR",
    "solver_failed": "ERROR",
}
_STATUS_COLOR = {
    "solved": (44, 160, 44),
    "acceptable": (255, 200, 0),
    "n/a": (150, 150, 150),
    "infeasible": (214, 39, 40),
    "max_iter": (255, 127, 14),
    "solver_failed": (140, 20, 20),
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
        One row per sampling step with the columns of :data:`REQUIRED_COLUMNS`; ``t`` strictly
        increasing seconds. ``distance``/``envelope`` may be NaN (non-finite or non-positive
        values are left out of the series, also of the log10 ones). Rows with no applied input
        (``u`` NaN, e.g. the final state) carry no solver data. May have zero rows.
    plans
        ``plan_t`` (H+1,) times ahead of the predicted states, ``plan_x`` (T, H+1, 2) and
        ``plan_u`` (T, H, 1) or (T, H), one per applied input: T is the number of rows, or one
        less when the last row is the final state with no input. May be empty. Steps whose plan
        has non-finite values (fallback steps) are skipped.
    meta
        ``run_id``, ``controller``, ``beta`` (float or None), ``x_bounds`` [[lo, hi], [lo, hi]],
        ``u_bounds`` [[lo, hi]] and ``config`` (logged as a text document).

    Raises
    ------
    ValueError
        On missing columns / keys or inconsistent shapes (before anything is written).
    RuntimeError
        If Rerun logging is disabled (``RERUN=off``), since no file would be produced.
    """
    missing = [k for k in ("run_id", "x_bounds", "u_bounds") if k not in meta]
    if missing:
        raise ValueError(f"meta: missing key(s) {missing}")
    data = _columns(trajectory)
    plan = _plans(plans, len(data["t"]))
    run_id = str(meta["run_id"])
    x_bounds = np.asarray(meta["x_bounds"], dtype=float).reshape(2, 2)
    u_bounds = np.asarray(meta["u_bounds"], dtype=float).reshape(-1, 2)[0]
    blueprint = _blueprint(data, plan, x_bounds, u_bounds)

    rec = rr.RecordingStream(application_id=APPLICATION_ID, recording_id=run_id)
    if not rec.is_enabled():
        raise RuntimeError("Rerun logging is disabled (RERUN=off?): no recording written")
    with atomic_path(path, suffix=".rrd") as tmp:
        try:
            # Strict mode for this thread only: a rejected value raises instead of a warning.
            with catch_and_log_exceptions(context="ccmpc.record", strict=True):
                rec.save(tmp)
                rec.send_blueprint(blueprint, make_active=True, make_default=True)
                rec.send_recording_name(f"{run_id} ({meta.get('controller', '?')})")
                _log_config(rec, meta)
                _log_series(rec, data, u_bounds)
                _log_solver(rec, data)
                if plan:
                    _log_plan(rec, data, plan, x_bounds, u_bounds)
            rec.flush(timeout_sec=60.0)
        finally:
            rec.disconnect()  # closes the file sink (footer included) before the rename


# ----------------------------------------------------------------------------- inputs


def _columns(trajectory: pd.DataFrame) -> dict[str, np.ndarray]:
    """Validate the trajectory and return its columns as NumPy arrays (float/str/bool)."""
    missing = [c for c in REQUIRED_COLUMNS if c not in trajectory.columns]
    if missing:
        raise ValueError(f"trajectory: missing column(s) {missing}")
    out: dict[str, np.ndarray] = {}
    for name in REQUIRED_COLUMNS:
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
    return out


def _plans(plans: Mapping[str, np.ndarray], n: int) -> dict[str, np.ndarray]:
    """Validate the plan arrays; return {} when there is nothing to draw."""
    if not plans or "plan_x" not in plans or n == 0:
        return {}
    if "plan_t" not in plans:
        raise ValueError("plans: 'plan_x' given without 'plan_t'")
    plan_t = np.asarray(plans["plan_t"], dtype=float).reshape(-1)
    plan_x = np.asarray(plans["plan_x"], dtype=float)
    steps = plan_x.shape[0] if plan_x.ndim == 3 else -1
    if steps not in (n, n - 1) or plan_x.shape[1:] != (plan_t.size, 2):
        raise ValueError(
            f"plans: plan_x has shape {plan_x.shape}, expected ({n} or {n - 1}, {plan_t.size}, 2)"
        )
    out = {"plan_t": plan_t, "plan_x": plan_x}
    if "plan_u" in plans and np.size(plans["plan_u"]):
        plan_u = np.asarray(plans["plan_u"], dtype=float)
        plan_u = plan_u.reshape(plan_u.shape[0], -1) if plan_u.ndim == 3 else plan_u
        if plan_u.shape != (steps, plan_t.size - 1):
            raise ValueError(
                f"plans: plan_u has shape {np.shape(plans['plan_u'])}, expected "
                f"{(steps, plan_t.size - 1, 1)}"
            )
        out["plan_u"] = plan_u
    return out


# ----------------------------------------------------------------------------- logging


def _times(t: np.ndarray) -> rr.TimeColumn:
    """Duration column in seconds, rounded to whole nanoseconds (no float truncation)."""
    return rr.TimeColumn(TIMELINE, duration=np.rint(t * 1e9).astype(np.int64).view("m8[ns]"))


def _scalars(
    rec: rr.RecordingStream,
    entity: str,
    t: np.ndarray,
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
        indexes=[_times(t[keep])],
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


def _log_config(rec: rr.RecordingStream, meta: Mapping[str, Any]) -> None:
    head = {k: meta.get(k) for k in ("run_id", "controller", "beta", "x_bounds", "u_bounds")}
    text = (
        f"# Run `{meta['run_id']}`\n\n"
        f"```yaml\n{_yaml(head)}```\n\n## Config\n\n"
        f"```yaml\n{_yaml(meta.get('config', {}))}```\n"
    )
    rec.log("config", rr.TextDocument(text, media_type="text/markdown"), static=True, strict=True)


def _yaml(obj: Any) -> str:
    plain = json.loads(json.dumps(to_jsonable(obj), default=str))  # plain JSON types only
    return yaml.safe_dump(plain, sort_keys=False, default_flow_style=None, width=100)


def _log_series(rec: rr.RecordingStream, d: dict[str, np.ndarray], u_bounds: np.ndarray) -> None:
    t = d["t"]
    if t.size == 0:
        return
    _scalars(rec, "states/x1", t, d["x1"], "x1 [cm]", _C_X1, width=2.0)
    _scalars(rec, "states/x2", t, d["x2"], "x2 [cm]", _C_X2, width=2.0)
    _scalars(rec, "states/ref_x1", t, d["ref_x1"], "x1* [cm]", _C_X1, width=1.0, step=True)
    _scalars(rec, "states/ref_x2", t, d["ref_x2"], "x2* [cm]", _C_X2, width=1.0, step=True)
    _scalars(rec, "input/u", t, d["u"], "u [V]", _C_U, width=2.0, step=True)
    ones = np.ones_like(t)
    _scalars(rec, "input/u_min", t, u_bounds[0] * ones, "u_min", _C_GREY, width=1.0)
    _scalars(rec, "input/u_max", t, u_bounds[1] * ones, "u_max", _C_GREY, width=1.0)
    _scalars(rec, "distance/d", t, d["distance"], "d(x, x*)", _C_D, width=2.0)
    _scalars(rec, "distance/envelope", t, d["envelope"], "envelope", _C_ENV, width=1.0)
    _scalars(rec, "distance/log10_d", t, _log10(d["distance"]), "log10 d(x, x*)", _C_D, width=2.0)
    _scalars(
        rec,
        "distance/log10_envelope",
        t,
        _log10(d["envelope"]),
        "log10 envelope",
        _C_ENV,
        width=1.0,
    )


def _log_solver(rec: rr.RecordingStream, d: dict[str, np.ndarray]) -> None:
    applied = np.isfinite(d["u"])  # the final recorded state has no input, hence no solve
    if not applied.any():
        return
    d = {k: v[applied] for k, v in d.items()}
    t, steps = d["t"], np.flatnonzero(applied)
    _scalars(rec, "solver/solve_time_ms", t, 1e3 * d["solve_time_s"], "solve time [ms]", _C_D)
    _scalars(rec, "solver/iterations", t, d["iterations"], "iterations", _C_X1, step=True)
    _scalars(rec, "solver/slack", t, d["slack"], "slack", _C_ENV)
    _scalars(rec, "solver/fallback", t, d["fallback"].astype(float), "fallback", _C_GREY, step=True)
    status = d["status"]
    lines, levels = [], []
    for k, (s, fb) in enumerate(zip(status, d["fallback"], strict=True)):
        it = d["iterations"][k]
        extra = [f"{it:.0f} it"] if np.isfinite(it) else []
        if np.isfinite(d["solve_time_s"][k]):
            extra.append(f"{1e3 * d['solve_time_s'][k]:.2f} ms")
        if d["slack"][k] > 0:
            extra.append(f"slack {d['slack'][k]:.3g}")
        text = f"k={steps[k]} t={t[k]:g} s: {s}" + (f" ({', '.join(extra)})" if extra else "")
        level = _STATUS_LEVEL.get(s, "WARN")
        if fb:
            text += " -> fallback applied"
            level = "ERROR" if level == "ERROR" else "WARN"
        lines.append(text)
        levels.append(level)
    times = [_times(t)]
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
    """Horizontal extent (time ahead, s) of the plan views: [-horizon, horizon]."""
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
    x_bounds: np.ndarray,
    u_bounds: np.ndarray,
) -> None:
    t, plan_t, plan_x = d["t"], plan["plan_t"], plan["plan_x"]
    x_lo, x_hi = _plan_window(plan_t)
    lo, hi = float(x_bounds[:, 0].min()), float(x_bounds[:, 1].max())
    state_tf = _display(lo, hi, x_lo, x_hi)
    input_tf = _display(float(u_bounds[0]), float(u_bounds[1]), x_lo, x_hi)
    ok = np.all(np.isfinite(plan_x), axis=(1, 2))
    rows = np.flatnonzero(ok)
    n_nodes = plan_t.size
    past_start = np.searchsorted(t, t + x_lo, side="left")

    for j, (name, color) in enumerate((("x1", _C_X1), ("x2", _C_X2))):
        entity = f"plan/{name}"
        if rows.size:
            strips = np.stack(
                [np.broadcast_to(plan_t, (rows.size, n_nodes)), plan_x[rows, :, j]], axis=-1
            )
            rec.send_columns(
                entity,
                indexes=[_times(t[rows])],
                columns=rr.LineStrips2D.columns(strips=strips),
                strict=True,
            )
            rec.send_columns(
                entity,
                indexes=[_times(t[rows])],
                columns=rr.Points2D.columns(positions=strips.reshape(-1, 2)).partition(
                    [n_nodes] * rows.size
                ),
                strict=True,
            )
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
            for k, s in enumerate(past_start)
        ]
        _strips(rec, f"plan/past/{name}", t, past, color, _THIN, state_tf)
        ref = d[f"ref_{name}"]
        ref_strips = [np.array([[0.0, r], [x_hi, r]]) for r in ref]
        _strips(rec, f"plan/ref/{name}", t, ref_strips, color, _THIN, state_tf)

    _guides(rec, "plan/guides", plan_t, (x_lo, x_hi), (lo, hi), "cm", state_tf)

    if "plan_u" in plan:
        plan_u = plan["plan_u"]
        urows = np.flatnonzero(np.all(np.isfinite(plan_u), axis=1))
        stairs = [_staircase(plan_t, plan_u[k]) for k in urows]
        _strips(rec, "plan/u", t[urows], stairs, _C_U, _LINE, input_tf)
        if urows.size:
            nodes = np.stack(
                [np.broadcast_to(plan_t[:-1], (urows.size, n_nodes - 1)), plan_u[urows]], axis=-1
            )
            rec.send_columns(
                "plan/u",
                indexes=[_times(t[urows])],
                columns=rr.Points2D.columns(positions=nodes.reshape(-1, 2)).partition(
                    [n_nodes - 1] * urows.size
                ),
                strict=True,
            )
        rec.log(
            "plan/u", rr.Points2D.from_fields(colors=[_C_U], radii=_NODE), static=True, strict=True
        )
        u = d["u"]
        past_u = [_staircase(t[s : k + 1] - t[k], u[s:k]) for k, s in enumerate(past_start)]
        _strips(rec, "plan/past/u", t, past_u, _C_U, _THIN, input_tf)
        _guides(
            rec,
            "plan/u_guides",
            plan_t,
            (x_lo, x_hi),
            (float(u_bounds[0]), float(u_bounds[1])),
            "V",
            input_tf,
        )


def _strips(
    rec: rr.RecordingStream,
    entity: str,
    t: np.ndarray,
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
            indexes=[_times(t[keep])],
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
    transform: rr.Transform3D,
) -> None:
    """Static axes for a plan view: bounds, "now" and the non-uniform horizon knots."""
    (x_lo, x_hi), (lo, hi) = xr, yr
    strips = [[[x_lo, lo], [x_hi, lo]], [[x_lo, hi], [x_hi, hi]], [[0.0, lo], [0.0, hi]]]
    labels = [f"{lo:g} {unit}", f"{hi:g} {unit}", "now"]
    for tk in plan_t[1:]:
        strips.append([[float(tk), lo], [float(tk), lo + 0.04 * (hi - lo)]])
        labels.append(f"+{tk:g} s")
    colors = [_C_GREY, _C_GREY, _C_NOW] + [_C_GREY] * (len(strips) - 3)
    rec.log(
        entity,
        transform,
        rr.LineStrips2D(strips, colors=colors, radii=_THIN, labels=labels, show_labels=True),
        static=True,
        strict=True,
    )


# ----------------------------------------------------------------------------- blueprint


def _blueprint(
    d: dict[str, np.ndarray],
    plan: dict[str, np.ndarray],
    x_bounds: np.ndarray,
    u_bounds: np.ndarray,
) -> rrb.Blueprint:
    """Two columns: time series on the left; plan, solver status and config on the right."""
    lo, hi = float(x_bounds[:, 0].min()), float(x_bounds[:, 1].max())
    u_lo, u_hi = float(u_bounds[0]), float(u_bounds[1])
    pad, u_pad = 0.05 * (hi - lo), 0.05 * (u_hi - u_lo)
    left: list[rrb.Container | rrb.View] = [
        rrb.TimeSeriesView(
            origin="states",
            name="Levels vs targets [cm]",
            axis_y=rrb.ScalarAxis(range=(lo - pad, hi + pad)),
        ),
        rrb.TimeSeriesView(
            origin="input",
            name="Pump voltage u [V]",
            axis_y=rrb.ScalarAxis(range=(u_lo - u_pad, u_hi + u_pad)),
        ),
    ]
    if np.isfinite(d["distance"]).any() or np.isfinite(d["envelope"]).any():
        left.append(
            rrb.Tabs(
                rrb.TimeSeriesView(
                    origin="distance",
                    name="log10 distance",
                    contents=["$origin/log10_d", "$origin/log10_envelope"],
                ),
                rrb.TimeSeriesView(
                    origin="distance",
                    name="distance (linear)",
                    contents=["$origin/d", "$origin/envelope"],
                ),
                name="Distance",
            )
        )
    left.append(
        rrb.Tabs(
            rrb.TimeSeriesView(origin="solver/solve_time_ms", name="Solve time [ms]"),
            rrb.TimeSeriesView(origin="solver/iterations", name="Iterations"),
            rrb.TimeSeriesView(origin="solver/slack", name="Slack"),
            rrb.TimeSeriesView(origin="solver/fallback", name="Fallback"),
            name="Solver",
        )
    )

    right: list[rrb.Container | rrb.View] = []
    if plan:
        x_lo, x_hi = _plan_window(plan["plan_t"])
        right.append(
            _plan_view(
                "Plan: levels (time ahead [s], cm)",
                ["+ plan/**", "- plan/u", "- plan/u_guides", "- plan/past/u"],
                (x_lo, x_hi),
                (lo, hi),
            )
        )
        if "plan_u" in plan:
            right.append(
                _plan_view(
                    "Plan: input (time ahead [s], V)",
                    ["+ plan/u", "+ plan/u_guides", "+ plan/past/u"],
                    (x_lo, x_hi),
                    (u_lo, u_hi),
                )
            )
    right.append(
        rrb.Tabs(
            rrb.TextLogView(origin="solver/status", name="Solver status"),
            rrb.StateTimelineView(origin="solver/status_lane", name="Status lane"),
            rrb.TextDocumentView(origin="config", name="Config"),
            name="Status / config",
        )
    )
    return rrb.Blueprint(
        rrb.Horizontal(rrb.Vertical(*left), rrb.Vertical(*right), column_shares=[3, 2]),
        rrb.TimePanel(timeline=TIMELINE),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
    )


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
