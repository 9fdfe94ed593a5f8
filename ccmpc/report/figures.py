"""Stage 4 figures (matplotlib, object-oriented API: no pyplot state, Agg/SVG canvases only).

* :func:`simulation_figure`: the paper's simulation figure, each state against its target and
  each input with its bounds over ``[0, t_end]``, the main MPC with the baselines overlaid
  (:func:`scenario_figure`: the same for the runs of a named scenario);
* :func:`distance_figure`: ``d(x_k, x*_k)`` (log scale) against the guaranteed envelope
  ``sqrt(1 - beta)^(k - k0) d(x_k0, x*_k0)`` of (shrinking_Rdist);
* :func:`sweep_figure`: heat maps of IAE, control energy and median solve time over
  ``N2 x tau2``, one panel row per ``beta``; infeasible / not-run cells hatched and labelled;
* :func:`scaling_figure`: per-step solve time against ``k_hat`` (tausteps, log-log) for the
  multi- and single-timescale MPC with their fitted power laws, and against the number of
  timescales ``p`` at a fixed ``k_hat``; the control period ``tau_Delta`` is the real-time
  limit;
* :func:`run_figure`: a small diagnostic figure of one closed-loop run (the sweep runs).

Every name, label and unit comes from the process description in the context
(``context["process"]``, :func:`ccmpc.report.units.process_of`); trajectories have the generic
columns ``x1..xn``, ``ref_x1..ref_xn``, ``u`` (or ``u1..um``). Solve times are wall-clock
seconds whatever the process's time unit.

:func:`save_figure` writes PNG and SVG atomically with the producing config in the metadata.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence
from typing import Any

import matplotlib as mpl
import numpy as np
import pandas as pd
from matplotlib.colors import Normalize
from matplotlib.figure import Figure

from ccmpc.report import specs, tables, units
from ccmpc.report.canvas import RC, WIDTH, new_figure
from ccmpc.report.summaries import run_segments
from ccmpc.status import ArtifactStatus
from ccmpc.study import runs as cr

__all__ = [
    "BOUND_STYLE", "EQUAL_EFFORT_STYLE", "PRICE_STYLE", "SERIES_STYLE", "STATE_COLORS", "STYLES",
    "TARGET_STYLE", "cell_state", "distance_figure", "equal_effort_figure", "heat_metrics",
    "log_axis", "run_figure", "run_label", "scaling_figure", "scenario_figure",
    "scenario_sweep_figure", "simulation_figure", "sweep_figure", "sweep_grid", "symbol",
]


# Line styles: the main MPC stands out, baselines are thinner and dashed, colour-blind safe.
# (by role: ``main`` or the baseline's name)
STYLES = {
    "main": {"color": "black", "lw": 1.8, "ls": "-", "zorder": 5},
    "single_timescale": {"color": "#0072B2", "lw": 1.2, "ls": "--"},
    "unconstrained": {"color": "#D55E00", "lw": 1.2, "ls": "-."},
    "contraction_controller": {"color": "#009E73", "lw": 1.2, "ls": ":"},
    "short_horizon": {"color": "#E69F00", "lw": 1.2, "ls": (0, (6, 1.5, 1, 1.5))},
}
PRICE_STYLE = {"color": "#F0E442", "alpha": 0.35, "lw": 0, "zorder": 0}
TARGET_STYLE = {"color": "#CC79A7", "lw": 1.0, "ls": (0, (4, 2)), "zorder": 2}
BOUND_STYLE = {"color": "0.35", "lw": 0.9, "ls": (0, (1, 1.5))}
STATE_COLORS = ["#0072B2", "#D55E00", "#009E73", "#E69F00", "#56B4E9", "#CC79A7"]


def heat_metrics(df: pd.DataFrame, context: Mapping) -> list[tuple[str, str, float]]:
    """``[(column, label, scale)]`` of the sweep heat maps
    (:func:`ccmpc.report.units.heat_columns`): the IAE (one panel per state when the states'
    units differ), the control energy (the economic cost instead when the MPC's cost is not
    ``||u||^2``), the median solve time. A
    table without numbers in the per-state IAE (or economic cost) columns, e.g. from summaries
    that predate them, shows the summed IAE, marked as mixed units (or the control energy)."""
    proc = units.process_of(context)

    def has(col: str) -> bool:  # a column with at least one number
        return col in df.columns and bool(np.isfinite(
            pd.to_numeric(df[col], errors="coerce").to_numpy(float)).any())

    cols = units.heat_columns(context, proc)
    if any(c.startswith("iae_") and not has(c) for c, _, _ in cols) and has("iae"):
        cols = [("iae", "IAE", units.iae_unit_text(proc))] + [
            c for c in cols if not c[0].startswith("iae_")]
    if any(c == "economic_cost" for c, _, _ in cols) and not has("economic_cost") \
            and has("control_energy"):
        cols = [("control_energy", "control energy", units.energy_unit_text(proc))
                if c[0] == "economic_cost" else c for c in cols]
    out = []
    for col, title, unit in cols:
        if col.startswith("iae_"):
            title = "IAE of " + symbol(title.removeprefix("IAE of "))
        if col == "economic_cost":
            title = "economic cost Σ l τ_Δ"
        scale = 1e3 if col.endswith("_s") else 1.0
        label = f"{title} [{unit}]" if unit and not unit.startswith("mixed") else (
            f"{title} ({unit})" if unit else title)
        out.append((col, label, scale))
    return out


def symbol(name: str) -> str:
    """A variable's symbol for figures (``x1`` -> ``x₁``)."""
    return units.symbol(name)


def _time_label(proc: Mapping, note: str = "") -> str:
    label = f"time t{units.brackets(units.time_unit(proc))}"
    return f"{label}  ({note})" if note else label


def _role(run_id: str) -> str | None:
    """A run's role (:func:`ccmpc.study.runs.run_role`); None for a label that is no run id."""
    try:
        return cr.run_role(run_id)
    except ValueError:
        return None


def _style(run_id: str, index: int) -> dict:
    cycle = ["#0072B2", "#D55E00", "#009E73", "#E69F00", "#56B4E9"]
    return dict(STYLES.get(_role(run_id),
                           {"color": cycle[index % len(cycle)], "lw": 1.2, "ls": "--"}))


# ----------------------------------------------------------------------------- helpers
def _targets_step(scenario: Mapping) -> tuple[np.ndarray, np.ndarray]:
    """Step-function coordinates of the targets ``(t, x*)`` over ``[0, t_end]``."""
    ts = [float(t["t"]) for t in scenario["targets"]] + [float(scenario["t_end"])]
    xs = np.array([t["x"] for t in scenario["targets"]], float)
    return np.array(ts), np.vstack([xs, xs[-1:]])


def _target_switches(scenario: Mapping) -> list[float]:
    return [float(t["t"]) for t in scenario["targets"][1:]]


def _completed(traj: pd.DataFrame | None) -> bool:
    return traj is not None and len(traj) > 0


_SUPERSCRIPT = str.maketrans("-0123456789", "⁻⁰¹²³⁴⁵⁶⁷⁸⁹")


def _pow10(value: float, _pos: Any = None) -> str:
    """Tick label ``10⁻³`` in plain Unicode (mathtext parsing is slow and not needed)."""
    if not value > 0:
        return ""
    exp = math.log10(value)
    if abs(exp - round(exp)) < 1e-9:
        return "10" + str(int(round(exp))).translate(_SUPERSCRIPT)
    return f"{value:g}"


def log_axis(ax: Any, axis: str = "y") -> None:
    """Log scale with Unicode decade labels and unlabelled minor ticks."""
    from matplotlib.ticker import FuncFormatter, LogLocator, NullFormatter

    getattr(ax, f"set_{axis}scale")("log")
    target = ax.yaxis if axis == "y" else ax.xaxis
    target.set_major_locator(LogLocator(base=10, numticks=12))
    target.set_major_formatter(FuncFormatter(_pow10))
    target.set_minor_formatter(NullFormatter())


def _positive(values: Any) -> np.ndarray:
    v = np.asarray(values, float)
    return np.where(v > 0, v, np.nan)


# ----------------------------------------------------------------------------- figures
def _state_limits(lo: float, hi: float, values: Sequence[np.ndarray]) -> tuple[float, float]:
    """y limits of a state panel: the data (targets and trajectories) with 20 % of the bound
    span as headroom, clipped to the bounds, plus a 2 % margin (the bounds when not finite)."""
    vals = np.concatenate([np.asarray(v, float).ravel() for v in values] or [np.array([])])
    vals = vals[np.isfinite(vals)]
    span = hi - lo if math.isfinite(hi - lo) and hi > lo else (
        float(np.ptp(vals)) if vals.size else 1.0) or 1.0
    if vals.size:
        low = max(lo, float(vals.min()) - 0.2 * span) if math.isfinite(lo) else \
            float(vals.min()) - 0.2 * span
        high = min(hi, float(vals.max()) + 0.2 * span) if math.isfinite(hi) else \
            float(vals.max()) + 0.2 * span
    else:
        low, high = lo, hi
    return low - 0.02 * span, high + 0.02 * span


def simulation_figure(runs: Sequence[tuple[str, str, pd.DataFrame | None]],
                      context: Mapping, scenario: Mapping | None = None,
                      title: str = "") -> Figure:
    """The paper's simulation figure: one panel per state against its target and one per input
    within its bounds, over ``[0, t_end]``; ``runs`` is ``[(run_id, label, trajectory)]`` with
    the main run first (a run that did not happen has ``None`` or an empty trajectory); the
    run id picks the line style. ``scenario`` (default ``context["scenario"]``) gives the
    targets and ``t_end``; ``title`` heads the legend."""
    scen = context["scenario"] if scenario is None else scenario
    proc = units.process_of(context)
    xs_cols, us_cols = units.state_columns(proc), units.input_columns(proc)
    n, m = len(xs_cols), len(us_cols)
    x_bounds = [(float(a), float(b)) for a, b in context["bounds"]["x"]]
    u_bounds = [(float(a), float(b)) for a, b in context["bounds"]["u"]]
    fig = new_figure(min(6.2 / 3 * (n + m), 9.5))
    done = [traj for _, _, traj in runs if _completed(traj)]
    with mpl.rc_context(RC):
        axes = fig.subplots(n + m, 1, sharex=True)
        axes = np.atleast_1d(axes)
        _state_panels(axes[:n], proc, scen, x_bounds,
                      [[traj[c].to_numpy(float) for traj in done] for c in xs_cols])
        _input_panels(axes[n:], proc, u_bounds)
        _run_lines(axes, runs, xs_cols, us_cols)
        _time_axis(axes, axes[n], proc, scen)
        handles, labels = [], []
        for ax in (axes[0], axes[n]):
            h, lab = ax.get_legend_handles_labels()
            handles += h
            labels += lab
        fig.legend(handles, labels, loc="outside upper center", ncol=3, frameon=False,
                   title=title or None, title_fontproperties={"weight": "bold", "size": 9})
    return fig


def _state_panels(axes: Sequence, proc: Mapping, scen: Mapping,
                  x_bounds: Sequence[tuple[float, float]], runs: list[list[np.ndarray]]) -> None:
    """Each state's panel: its target steps, labels and limits (``runs``: per state, the
    completed runs' values)."""
    tt, xs = _targets_step(scen)
    x0 = np.asarray(scen.get("x0", []), float)
    n = len(proc["states"])
    for i, (ax, st) in enumerate(zip(axes, proc["states"], strict=True)):
        sym = symbol(st["name"])
        ax.step(tt, xs[:, i], where="post", label="target x*", **TARGET_STYLE)
        ax.set_ylabel(f"{sym}{units.brackets(st['unit'])}")
        ax.set_title(f"{st['label']} {sym}")
        data = [xs[:, i]] + ([x0[i:i + 1]] if x0.size == n else [])
        data += runs[i]
        ax.set_ylim(*_state_limits(*x_bounds[i], data))


def _input_panels(axes: Sequence, proc: Mapping,
                  u_bounds: Sequence[tuple[float, float]]) -> None:
    """Each input's panel: labels, the bounds of ``U`` and limits just outside them."""
    for j, (ax, var) in enumerate(zip(axes, proc["inputs"], strict=True)):
        sym = symbol(var["name"])
        ax.set_title(f"{var['label']} {sym}")
        ax.set_ylabel(f"{sym}{units.brackets(var['unit'])}")
        u_lo, u_hi = u_bounds[j]
        for v in (u_lo, u_hi):
            ax.axhline(v, **BOUND_STYLE)
        pad = 0.06 * (u_hi - u_lo)
        ax.set_ylim(u_lo - pad, u_hi + pad)
    axes[0].plot([], [], label="input bounds U", **BOUND_STYLE)


def _run_lines(axes: Sequence, runs: Sequence[tuple[str, str, pd.DataFrame | None]],
               xs_cols: Sequence[str], us_cols: Sequence[str]) -> None:
    """Every run's states and applied inputs (zero-order hold) in its style; a run that did
    not happen only in the legend."""
    n = len(xs_cols)
    for k, (rid, label, traj) in enumerate(runs):
        st = _style(rid, k)
        if not _completed(traj):
            axes[0].plot([], [], label=f"{label} (not run)", **st)
            continue
        for i, col in enumerate(xs_cols):
            axes[i].plot(traj["t"], traj[col], label=label if i == 0 else "_nolegend_", **st)
        applied = traj.iloc[:-1]
        for j, col in enumerate(us_cols):
            axes[n + j].step(applied["t"], applied[col], where="post", **st)


def _time_axis(axes: Sequence, first_input: Any, proc: Mapping, scen: Mapping) -> None:
    """``[0, t_end]`` on every panel with the target changes and the price peaks marked, and
    the time label with its note (the peaks' legend entry on the first input's panel)."""
    note = "grey lines: target changes"
    peaks = _price_peaks(scen)
    if peaks:
        note += "; shaded: price above its least value"
        first_input.fill_between([], [], label="price peak (p above its least value)",
                                 color=PRICE_STYLE["color"], alpha=PRICE_STYLE["alpha"])
    axes[-1].set_xlabel(_time_label(proc, note))
    for ax in axes:
        ax.set_xlim(0.0, float(scen["t_end"]))
        for ts in _target_switches(scen):
            ax.axvline(ts, color="0.7", lw=0.6, zorder=0)
        for a, b, _ in peaks:
            ax.axvspan(a, b, **PRICE_STYLE)


def _price_peaks(scen: Mapping) -> list[tuple[float, float, float]]:
    """``[(t0, t1, p)]``: the intervals of a scenario's price above its least value."""
    price = scen.get("price") or []
    if not price:
        return []
    low = min(float(e["p"]) for e in price)
    ends = [float(e["t"]) for e in price[1:]] + [float(scen["t_end"])]
    return [(float(e["t"]), b, float(e["p"])) for e, b in zip(price, ends, strict=True)
            if float(e["p"]) > low]


EQUAL_EFFORT_STYLE = {"main": "black", "short_horizon": "#E69F00",
                      "single_timescale": "#0072B2", "contraction_controller": "#009E73"}


def equal_effort_figure(df: pd.DataFrame, context: Mapping) -> Figure:
    """The equal-effort table (:func:`ccmpc.report.tables.equal_effort_table`): per scenario, the
    energy cost of each controller relative to the main MPC's (left) and the median solve time
    against the number of decisions (right, log scale)."""
    proc = units.process_of(context)
    tu = units.time_unit(proc)
    fig = new_figure(3.4)
    scens = list(dict.fromkeys(df["scenario"].astype(str)))
    roles = [r for r in specs.EQUAL_EFFORT_ROLES if r in set(df["controller"])]
    with mpl.rc_context(RC):
        ax, bx = fig.subplots(1, 2)
        width = 0.8 / max(len(roles), 1)
        for j, role in enumerate(roles):
            sub = df[df["controller"] == role].set_index("scenario")
            vals = [float(sub["energy_cost_vs_main"].get(sc, np.nan)) if sc in sub.index
                    else np.nan for sc in scens]
            look = sub["lookahead_s"].dropna()
            dec = sub["decisions"].dropna()
            label = (f"{role.replace('_', ' ')}: {int(dec.iloc[0]) if len(dec) else '?'} "
                     f"decisions, {cr.fmt(float(look.iloc[0])) if len(look) else '?'}"
                     f"{' ' + tu if tu else ''} ahead")
            ax.bar(np.arange(len(scens)) + (j - (len(roles) - 1) / 2) * width, vals, width,
                   color=EQUAL_EFFORT_STYLE.get(role, "0.5"), label=label)
            ok = sub[(sub["status"] == ArtifactStatus.COMPLETED) & (sub["decisions"] > 0)]
            if len(ok):
                bx.scatter(ok["decisions"].astype(float), ok["median_s"].astype(float) * 1e3,
                           color=EQUAL_EFFORT_STYLE.get(role, "0.5"), s=22, zorder=3)
        ax.axhline(1.0, color="0.3", lw=0.8)
        ax.set_xticks(np.arange(len(scens)), scens)
        ax.set_ylabel("energy cost / main MPC's")
        ax.set_title("energy cost Σ p̄ₖ l(xₖ, uₖ) τ_Δ, relative")
        lo = np.nanmin(pd.to_numeric(df["energy_cost_vs_main"], errors="coerce"))
        hi = np.nanmax(pd.to_numeric(df["energy_cost_vs_main"], errors="coerce"))
        if np.isfinite(lo) and np.isfinite(hi):
            pad = 0.05 * max(hi - lo, 0.02)
            ax.set_ylim(min(lo, 1.0) - pad, max(hi, 1.0) + pad)
        bx.set_xscale("log")
        log_axis(bx)
        ticks = sorted({int(v) for v in df["decisions"].dropna() if v > 0})
        bx.set_xticks(ticks, [str(t) for t in ticks])
        bx.xaxis.set_minor_formatter(mpl.ticker.NullFormatter())
        bx.set_xlabel("decisions N = Σ Nᵢ")
        bx.set_ylabel("median solve time [ms]")
        bx.set_title("solve effort")
        fig.legend(*ax.get_legend_handles_labels(), loc="outside lower center", ncol=2,
                   fontsize=7, frameon=False)
    return fig


def scenario_sweep_figure(df: pd.DataFrame, context: Mapping) -> Figure:
    """The sweep on each scenario (:func:`ccmpc.report.tables.scenario_sweep_table`): energy cost
    relative to the best point of the same scenario and beta, against the lookahead ``k_hat``,
    one panel per scenario, one marker per ``tau2`` and one colour per ``beta``."""
    scens = list(dict.fromkeys(df["scenario"].astype(str)))
    fig = new_figure(3.2)
    betas = sorted(set(df["beta"].astype(float)))
    taus = sorted(set(df["tau2"].dropna().astype(float)))
    markers = ["o", "s", "D", "^", "v", "P"]
    with mpl.rc_context(RC):
        axes = np.atleast_1d(fig.subplots(1, len(scens), sharey=True))
        for ax, sc in zip(axes, scens, strict=True):
            sub = df[(df["scenario"] == sc) & (df["status"] == ArtifactStatus.COMPLETED)]
            for bi, b in enumerate(betas):
                for ti, tau in enumerate(taus):
                    cell = sub[(sub["beta"] == b) & (sub["tau2"] == tau)].sort_values(
                        "predicted_steps")
                    if not len(cell):
                        continue
                    ax.plot(cell["predicted_steps"], 100 * cell["energy_cost_vs_best"],
                            marker=markers[ti % len(markers)], ms=4, lw=0.8,
                            color=STATE_COLORS[bi % len(STATE_COLORS)],
                            label=f"β = {cr.fmt(b)}, τ₂ = {cr.fmt(tau)}")
            ax.set_xscale("log")
            ax.set_title(f"scenario {sc}")
            ax.set_xlabel("k̂ (plant steps predicted)")
        axes[0].set_ylabel("energy cost above the best cell [%]")
        fig.legend(*axes[0].get_legend_handles_labels(), loc="outside right center",
                   fontsize=6.5, frameon=False)
    return fig


def scenario_figure(runs: Sequence[tuple[str, str, pd.DataFrame | None]], context: Mapping,
                    scenario_id: str) -> Figure:
    """:func:`simulation_figure` of the runs of the named scenario ``scenario_id``
    (``context["scenarios"]``): its targets and ``t_end``; ``runs`` as there, each with the id
    of its base run (``main``, ``baseline-<name>``) so the styles are those of the paper's
    figure."""
    scen = context["scenarios"][scenario_id]
    return simulation_figure(runs, context, scenario=scen, title=f"scenario {scenario_id}")


def distance_figure(runs: Sequence[tuple[str, str, pd.DataFrame | None]],
                    context: Mapping) -> Figure:
    """``d(x_k, x*_k)`` of each run (log scale) with the main run's guaranteed envelope
    ``sqrt(1 - beta)^(k - k0) d_k0`` (shrinking_Rdist) and its independent audit distance."""
    scen = context["scenario"]
    beta = float(context["beta"])
    fig = new_figure(4.0)
    with mpl.rc_context(RC):
        ax = fig.subplots()
        for j, (rid, label, traj) in enumerate(runs):
            st = _style(rid, j)
            if not _completed(traj):
                ax.plot([], [], label=f"{label} (not run)", **st)
                continue
            ax.plot(traj["t"], _positive(traj["distance"]), label=f"{label}: d(xₖ, x*ₖ)", **st)
            if j == 0:
                # drawn over the distance: an active constraint puts d exactly on the envelope
                ax.plot(traj["t"], _positive(traj["envelope"]), color="#E69F00", lw=1.4,
                        ls=(0, (4, 3)), zorder=6,
                        label=f"guaranteed envelope √(1−β)^(k−k₀) · d(k₀)  (β = {cr.fmt(beta)})")
                if "audit_distance" in traj.columns:
                    ax.plot(traj["t"], _positive(traj["audit_distance"]), color="#CC79A7",
                            ls="none", marker="x", ms=3.5, mew=0.8, zorder=7,
                            label=f"{label}: audit distance (independent geodesic)")
        for ts in _target_switches(scen):
            ax.axvline(ts, color="0.7", lw=0.6, zorder=0)
        log_axis(ax)
        ax.set_xlim(0.0, float(scen["t_end"]))
        ax.set_xlabel(_time_label(units.process_of(context),
                                  "grey lines: target changes, where k₀ resets"))
        ax.set_ylabel("Riemannian distance d(xₖ, x*ₖ)")
        ax.set_title("distance to the target under the metric M(τ₁), log scale")
        fig.legend(*ax.get_legend_handles_labels(), loc="outside lower center", ncol=2,
                   fontsize=7, frameon=False)
    return fig


_SYMBOL = {"beta": "β", "N1": "N₁", "tau1": "τ₁", "N2": "N₂", "tau2": "τ₂"}


def _facet_keys(df: pd.DataFrame) -> list[str]:
    keys = ["beta"]
    for col in ("N1", "tau1"):
        if col in df.columns and df[col].nunique(dropna=True) > 1:
            keys.append(col)
    return keys


def cell_state(row: Mapping) -> str:
    """What a heat-map cell shows: ``value``, ``infeasible`` (synthesis not certified: the
    metric status, e.g. ``infeasible`` / ``solver_failed``), ``not run`` or ``n/a``."""
    syn = str(row.get("synthesis_status", ArtifactStatus.OPTIMAL))
    status = str(row.get("status", ArtifactStatus.COMPLETED))
    if syn not in (ArtifactStatus.OPTIMAL, "nan", ""):
        return "infeasible" if syn == "infeasible" else f"not certified ({syn})"
    if status != ArtifactStatus.COMPLETED:
        return "not run"
    return "value"


def sweep_grid(df: pd.DataFrame, metric: str, facet: Mapping[str, Any]
               ) -> tuple[list, list, np.ndarray, list[list[str]]]:
    """``(N2 values, tau2 values, values[N2, tau2], states[N2][tau2])`` of one facet."""
    n2s = sorted(df["N2"].dropna().unique().tolist())
    tau2s = sorted(df["tau2"].dropna().unique().tolist())
    sub = df
    for k, v in facet.items():
        sub = sub[np.isclose(sub[k].astype(float), float(v))]
    vals = np.full((len(n2s), len(tau2s)), np.nan)
    states = [["not run"] * len(tau2s) for _ in n2s]
    for _, r in sub.iterrows():
        i, j = n2s.index(r["N2"]), tau2s.index(r["tau2"])
        state = cell_state(r)
        v = float(r[metric]) if pd.notna(r[metric]) else math.nan
        if state == "value" and not math.isfinite(v):
            state = "n/a"
        states[i][j] = state
        vals[i, j] = v if state == "value" else np.nan
    return n2s, tau2s, vals, states


def sweep_figure(df: pd.DataFrame, context: Mapping) -> Figure:
    """Heat maps over ``N2 x tau2``: columns IAE, control energy, median solve time
    (:func:`heat_metrics`); one row per ``beta`` (and per ``N1``/``tau1`` if swept). One colour
    scale per column, so rows compare; each cell is annotated; infeasible and not-run cells are
    hatched and labelled."""
    keys = _facet_keys(df)
    facets = df[keys].drop_duplicates().sort_values(keys).to_dict("records")
    metrics = heat_metrics(df, context)
    tu = units.time_unit(units.process_of(context))
    nrow, ncol = max(len(facets), 1), len(metrics)
    n2n = max(df["N2"].nunique(), 1)
    fig = new_figure(height=min(1.0 + nrow * (0.55 * n2n + 1.1), 9.5),
                     width=max(WIDTH, 2.35 * ncol))
    with mpl.rc_context(RC):
        axes = np.atleast_2d(fig.subplots(nrow, ncol, squeeze=False))
        for c, (metric, label, scale) in enumerate(metrics):
            finite = df.loc[df.apply(cell_state, axis=1) == "value", metric].astype(float)
            finite = finite[np.isfinite(finite)] * scale
            vmin, vmax = (float(finite.min()), float(finite.max())) if len(finite) else (0, 1)
            if vmin == vmax:
                vmin, vmax = vmin - 0.5 * abs(vmin or 1), vmax + 0.5 * abs(vmax or 1)
            norm, cmap = Normalize(vmin, vmax), mpl.colormaps["viridis"]
            for r, facet in enumerate(facets):
                ax = axes[r, c]
                ax.grid(False)
                n2s, tau2s, vals, states = sweep_grid(df, metric, facet)
                ax.imshow(vals * scale, cmap=cmap, norm=norm, origin="lower", aspect="auto",
                          extent=(-0.5, len(tau2s) - 0.5, -0.5, len(n2s) - 0.5))
                for i in range(len(n2s)):
                    for j in range(len(tau2s)):
                        st = states[i][j]
                        if st == "value":
                            v = vals[i, j] * scale
                            rgba = cmap(norm(v))
                            lum = 0.299 * rgba[0] + 0.587 * rgba[1] + 0.114 * rgba[2]
                            ax.text(j, i, f"{v:.3g}", ha="center", va="center", fontsize=7,
                                    color="black" if lum > 0.5 else "white")
                        else:
                            ax.add_patch(mpl.patches.Rectangle(
                                (j - 0.5, i - 0.5), 1, 1, facecolor="0.92", edgecolor="0.4",
                                hatch="///", lw=0.5, zorder=2))
                            ax.text(j, i, st.replace(" (", "\n("), ha="center", va="center",
                                    fontsize=6.5, color="black", zorder=3,
                                    bbox={"boxstyle": "round,pad=0.15", "fc": "white",
                                          "ec": "none", "alpha": 0.85})
                ax.set_xticks(range(len(tau2s)), [cr.fmt(v) for v in tau2s])
                ax.set_yticks(range(len(n2s)), [str(int(v)) for v in n2s])
                ax.set_xlabel(f"τ₂{units.brackets(tu)}")
                if c == 0:
                    ax.set_ylabel("N₂")
                facet_txt = ", ".join(f"{_SYMBOL.get(k, k)} = {cr.fmt(v)}"
                                      for k, v in facet.items())
                ax.set_title(f"{label}\n{facet_txt}" if r == 0 else facet_txt)
            sm = mpl.cm.ScalarMappable(norm=norm, cmap=cmap)
            fig.colorbar(sm, ax=axes[:, c], location="bottom", shrink=0.85, aspect=25,
                         label=label)
    return fig


def _strip_unit(text: str, unit: str) -> str:
    """``1x1s + 3x10s`` -> ``1x1 + 3x10``: the time unit after each number removed."""
    return re.sub(rf"(?<=[0-9]){re.escape(unit)}(?![A-Za-z])", "", text) if unit else text


SERIES_STYLE = {
    "single-timescale": {"color": "#0072B2", "marker": "s"},
    "multi-timescale": {"color": "black", "marker": "o"},
    "timescales": {"color": "#009E73", "marker": "D"},
}


def _completed_rows(df: pd.DataFrame, series: str) -> pd.DataFrame:
    sub = df[df["series"] == series]
    med = pd.to_numeric(sub["median_s"], errors="coerce")
    return sub[(sub["status"] == ArtifactStatus.COMPLETED) & np.isfinite(med) & (med > 0)]


def _series_method(df: pd.DataFrame, series: str) -> str:
    methods = list(dict.fromkeys(df.loc[df["series"] == series, "method"].astype(str)))
    return methods[0] if len(methods) == 1 else ", ".join(methods)


def _real_time_line(ax: Any, context: Mapping) -> None:
    """The control period ``tau_Delta`` in wall-clock seconds (the real-time limit), or a
    legend note when the process's time unit is not convertible to seconds."""
    dt = float(context["dt"])
    proc = units.process_of(context)
    tu = units.time_unit(proc)
    per_unit = units.seconds_per_time_unit(proc)
    period = f"control period τ_Δ = {cr.fmt(dt)}{' ' + tu if tu else ''}"
    if per_unit is not None:
        if tu != "s":
            period += f" = {cr.fmt(dt * per_unit)} s"
        ax.axhline(dt * per_unit, color="#D55E00", lw=1.0, ls="--",
                   label=f"{period} (real-time limit)")
    else:  # a time unit not convertible to seconds: no wall-clock limit can be drawn
        ax.plot([], [], color="#D55E00", lw=1.0, ls="--",
                label=f"{period} (unit not convertible to s: no real-time limit drawn)")


def scaling_figure(df: pd.DataFrame, context: Mapping) -> Figure:
    """The solve-time scaling study (the table of :func:`ccmpc.report.tables.scaling_table`).

    Left, log-log: median per-step solve time against ``k_hat`` for the single-timescale
    ``MPC(tau_Delta)`` and the multi-timescale MPC (the main segments with the last ``N``
    varied), a band from the median to the 95th percentile, and each series' fitted power law
    ``t = c k_hat^b`` (:func:`ccmpc.report.tables.scaling_growth`) in the legend; the horizontal
    line is the control period ``tau_Delta`` in wall-clock seconds. Right (when the study has a
    ``timescales`` series): the solve time against the number of timescales ``p`` at the fixed
    ``k_hat``, median with a bar to the 95th percentile, each point labelled with its horizon.
    """
    growth = {(g["series"], g["against"]): g for g in tables.scaling_growth(df)}
    has_p = bool((df["series"] == "timescales").any())
    fig = new_figure(4.1)
    with mpl.rc_context(RC):
        if has_p:
            ax, axp = fig.subplots(1, 2, sharey=True, gridspec_kw={"width_ratios": [1.7, 1]})
        else:
            ax, axp = fig.subplots(), None
        ks: set[int] = set()
        for series in ("single-timescale", "multi-timescale"):
            ks.update(_scaling_series(ax, df, series, growth.get((series, "k_hat"))))
        _real_time_line(ax, context)
        ax.set_xscale("log")
        ax.margins(x=0.08)
        log_axis(ax, "y")
        if ks:
            from matplotlib.ticker import FixedLocator, NullFormatter, NullLocator

            ax.xaxis.set_major_locator(FixedLocator(sorted(ks)))
            ax.xaxis.set_major_formatter(mpl.ticker.FuncFormatter(lambda v, _: f"{v:g}"))
            ax.xaxis.set_minor_locator(NullLocator())
            ax.xaxis.set_minor_formatter(NullFormatter())
        ax.set_xlabel("predicted plant steps k̂ = Σᵢ Nᵢ τᵢ / τ_Δ (log scale)")
        ax.set_ylabel("per-step solve time [s] (log scale)")
        ax.set_title("against the horizon k̂ (N = Σᵢ Nᵢ decisions labelled)")
        handles, labels = ax.get_legend_handles_labels()
        if axp is not None:
            _timescales_panel(axp, df, context)
            for h, lab in zip(*axp.get_legend_handles_labels(), strict=True):
                if not lab.startswith("control period"):  # already in the left panel's
                    handles.append(h)
                    labels.append(lab)
        fig.legend(handles, labels, loc="outside lower center", ncol=3, fontsize=6.5,
                   frameon=False)
    return fig


def _scaling_series(ax: Any, df: pd.DataFrame, series: str, fit: Mapping | None) -> set[int]:
    """One series of :func:`scaling_figure`'s left panel: its median and band against
    ``k_hat``, its fitted power law, its runs that did not complete (dotted); returns the
    ``k_hat`` of its completed runs."""
    st = SERIES_STYLE[series]
    sub = df[df["series"] == series]
    if sub.empty:
        return set()
    name = f"{series} {_series_method(df, series)}"
    done = _completed_rows(df, series).sort_values("predicted_steps")
    for _, r in sub[sub["status"] != ArtifactStatus.COMPLETED].iterrows():
        ax.axvline(float(r["predicted_steps"]), color=st["color"], lw=0.6, ls=":")
    if done.empty:
        ax.plot([], [], ls="none", label=f"{name}: no completed runs", **st)
        return set()
    x = done["predicted_steps"].to_numpy(float)
    med = done["median_s"].to_numpy(float)
    p95 = np.maximum(done["p95_s"].to_numpy(float), med)
    ax.plot(x, med, ls="-", lw=0.8, ms=4.5, label=f"{name}: median", **st)
    ax.fill_between(x, med, p95, color=st["color"], alpha=0.15, lw=0,
                    label="  band: median to 95th percentile")
    if fit and math.isfinite(fit["exponent"]):
        xx = np.geomspace(x.min(), x.max(), 50)
        ax.plot(xx, fit["prefactor_s"] * xx ** fit["exponent"], color=st["color"],
                lw=1.0, ls=(0, (5, 3)), alpha=0.8,
                label=f"  fit t ≈ {tables.fit_label(fit, 'k̂')} (R² {fit['r2']:.2f})")
    if series == "multi-timescale":
        for xv, mv, n in zip(x, med, done["decisions"], strict=True):
            ax.annotate(f"N={int(n)}", (xv, mv), xytext=(2, -10),
                        textcoords="offset points", fontsize=6, color="0.3")
    return {int(v) for v in x}


def _timescales_panel(axp: Any, df: pd.DataFrame, context: Mapping) -> None:
    """:func:`scaling_figure`'s right panel: the solve time against the number of timescales
    ``p`` at the fixed ``k_hat``, median with a bar to the 95th percentile, each point
    labelled with its horizon."""
    tu = units.time_unit(units.process_of(context))
    st = SERIES_STYLE["timescales"]
    sub = df[df["series"] == "timescales"]
    done = _completed_rows(df, "timescales").sort_values(["p", "predicted_steps"])
    k_fixed = ", ".join(str(int(k)) for k in sorted(set(sub["predicted_steps"])))
    for _, r in sub[sub["status"] != ArtifactStatus.COMPLETED].iterrows():
        axp.axvline(float(r["p"]), color=st["color"], lw=0.6, ls=":")
    if not done.empty:
        x = done["p"].to_numpy(float)
        med = done["median_s"].to_numpy(float)
        p95 = np.maximum(done["p95_s"].to_numpy(float), med)
        axp.errorbar(x, med, yerr=[np.zeros_like(med), p95 - med], ls="-", lw=0.8,
                     capsize=2.5, ms=5, label=f"p timescales at k̂ = {k_fixed}: "
                     "median,\n  bar to 95th percentile", **st)
        for _, r in done.iterrows():
            horizon = _strip_unit(str(r["segments"]), tu).replace(" + ", "+")
            axp.annotate(f"{r['method']}\n{horizon}\nN={int(r['decisions'])}",
                         (float(r["p"]), float(r["median_s"])), xytext=(5, 4),
                         textcoords="offset points", fontsize=6, color="0.25")
    else:
        axp.plot([], [], ls="none", label="timescales: no completed runs", **st)
    _real_time_line(axp, context)
    ps = sorted({int(v) for v in sub["p"]})
    axp.set_xticks(ps, [str(v) for v in ps])
    axp.set_xlim(min(ps) - 0.4, max(ps) + 1.1)
    axp.set_xlabel("number of timescales p (segments)")
    axp.set_title(f"against p at fixed k̂ = {k_fixed}")
    axp.tick_params(labelleft=True)


SHARED_PANEL_MAX_STATES = 2
"""States of one unit share a panel of :func:`run_figure` up to this many (two levels, as in the
recordings' views); more get a panel each."""


def run_figure(traj: pd.DataFrame | None, summary: Mapping, context: Mapping) -> Figure:
    """One closed-loop run: the states against their targets (one panel when at most
    ``SHARED_PANEL_MAX_STATES`` states share a unit, else one per state), one panel per input,
    and the distance (log)."""
    run = summary.get("config", {}).get("run", {})
    segs = run.get("segments", [])
    title = f"{summary.get('run_id', '?')}"
    if segs:
        horizon = ", ".join(f"N={s['N']} tau={cr.fmt(s['tau'])}" for s in segs)
        title += f"  ({horizon}, beta={cr.fmt(segs[0]['beta'])})"
    proc = units.process_of(context)
    xs_cols, us_cols = units.state_columns(proc), units.input_columns(proc)
    shared = units.common_unit(proc["states"])
    state_groups = ([list(range(len(xs_cols)))]
                    if shared is not None and len(xs_cols) <= SHARED_PANEL_MAX_STATES
                    else [[i] for i in range(len(xs_cols))])
    nax = len(state_groups) + len(us_cols) + 1
    fig = new_figure(4.2 / 3 * nax, width=6.0)
    with mpl.rc_context(RC):
        axes = np.atleast_1d(fig.subplots(nax, 1, sharex=True))
        fig.suptitle(title, fontsize=8)
        t_end = float(context["scenario"]["t_end"])
        if not _completed(traj) or summary.get("status") != ArtifactStatus.COMPLETED:
            for ax in axes:
                ax.set_axis_off()
            reason = str(summary.get("reason", "no trajectory"))
            mid = axes[len(axes) // 2]
            mid.text(0.5, 0.5, f"not run:\n{reason}", ha="center", va="center",
                     wrap=True, fontsize=8, transform=mid.transAxes)
            return fig
        tt, xs = _targets_step(context["scenario"])
        for ax, group in zip(axes, state_groups, strict=False):
            for i in group:
                c = STATE_COLORS[i % len(STATE_COLORS)]
                ax.step(tt, xs[:, i], where="post", color=c, lw=0.8, ls=":")
                ax.plot(traj["t"], traj[xs_cols[i]], color=c,
                        label=symbol(proc["states"][i]["name"]))
            names = ", ".join(symbol(proc["states"][i]["name"]) for i in group)
            unit = proc["states"][group[0]]["unit"]
            ax.set_ylabel(f"{names}{units.brackets(unit)}")
            if len(group) > 1:
                ax.legend(loc="lower right", frameon=False, ncol=len(group))
        applied = traj.iloc[:-1]
        for j, (col, var) in enumerate(zip(us_cols, proc["inputs"], strict=True)):
            ax = axes[len(state_groups) + j]
            ax.step(applied["t"], applied[col], where="post", color="black")
            for v in context["bounds"]["u"][j]:
                ax.axhline(float(v), **BOUND_STYLE)
            ax.set_ylabel(f"{symbol(var['name'])}{units.brackets(var['unit'])}")
        axd = axes[-1]
        axd.plot(traj["t"], _positive(traj["distance"]), color="black", lw=1.0, label="d")
        axd.plot(traj["t"], _positive(traj["envelope"]), color="#E69F00", ls="--",
                 label="envelope")
        log_axis(axd)
        axd.set_ylabel("d(x, x*)")
        axd.set_xlabel(_time_label(proc))
        axd.legend(loc="upper right", frameon=False, ncol=2)
        for ax in axes:
            ax.set_xlim(0.0, t_end)
    return fig


def run_label(run_id: str, summary: Mapping | None) -> str:
    """Legend label of a run in the paper's notation, e.g. ``MPC(1,10) (main)``,
    ``MPC(1) single-timescale``, ``unconstrained MPC(1,10)``, ``contraction controller``."""
    segs = run_segments(summary or {})
    controller = (summary or {}).get("controller", "mpc")
    role = _role(run_id)  # a scenario's or robustness case's run: the run it repeats
    if controller == "contraction_controller" or role == "contraction_controller":
        return "contraction controller"
    method = units.method_label(segs, controller) if segs else run_id
    if role == "main":
        return f"{method} (main)"
    if role == "single_timescale":
        return f"{method} single-timescale"
    if role == "short_horizon":
        return f"{method} equal effort"
    return method
