"""The stage-2 figure: the LMI map of (tractable_con), the pairs' feasibility of
(shrinking_Rdist) over the state space, and the best contraction ratio against the distance.

Axis labels come from the process's state names and units
(:attr:`ccmpc.processes.base.Process.states`). For ``n > 2`` states each row shows a pair of
states (:func:`state_pairs`): the LMI map minimised over the other states, the pairs projected.
For one state the map is a curve over the state and each pair the point ``(x, x*)``.
"""

from __future__ import annotations

import re
from typing import Any

import numpy as np
from matplotlib.colors import Normalize, TwoSlopeNorm
from matplotlib.figure import Figure

from ccmpc.processes.base import Process, Variable
from ccmpc.report import canvas as plots
from ccmpc.verify.feasibility import FeasibilityResult
from ccmpc.verify.lmi import LMIResult

__all__ = [
    "draw", "not_verified_figure", "state_label", "state_pairs", "verification_figure",
]


def state_label(var: Variable, target: bool = False) -> str:
    """``$x_{1}$ [cm]`` for a state ``x1`` in cm (``$x_{1}^*$ [cm]`` for its target);
    names become mathtext (``c_A`` -> ``$c_A$``)."""
    star = "^*" if target else ""
    m = re.fullmatch(r"([A-Za-z]+)(\d+)", var.name)
    if m:
        sym = f"${m.group(1)}_{{{m.group(2)}}}{star}$"
    elif re.fullmatch(r"[A-Za-z]+(_[A-Za-z0-9]+)?", var.name):
        sym = f"${var.name}{star}$"
    else:
        sym = var.name + ("*" if target else "")
    return f"{sym} [{var.unit}]" if var.unit else sym


def state_pairs(n: int) -> list[tuple[int, int]]:
    """The state pairs the figure projects onto: ``(x1, x2), (x3, x4), ...``, the last pair
    ``(x_{n-1}, x_n)`` for odd ``n`` (every state on some axis); none for ``n = 1``."""
    pairs = [(i, i + 1) for i in range(0, n - 1, 2)]
    if n % 2 and n > 2:
        pairs.append((n - 2, n - 1))
    return pairs


def _map_2d(lmi: LMIResult, i: int = 0, j: int = 1) -> np.ndarray:
    """``min_u min eig Omega`` over states ``i < j`` (minimised over the others), axis 0 state
    ``i``."""
    Z = lmi.map_min_eig
    others = tuple(k for k in range(Z.ndim) if k not in (i, j))
    return Z.min(axis=others) if others else Z


def _lmi_panel(fig: Figure, ax: Any, lmi: LMIResult, i: int, j: int, note: str) -> None:
    """The LMI map over states ``i``, ``j`` with the worst point."""
    ax1, ax2 = lmi.map_axes[i], lmi.map_axes[j]
    Z = _map_2d(lmi, i, j).T  # rows: state j, columns: state i
    zmin, zmax = float(np.nanmin(Z)), float(np.nanmax(Z))
    if zmin < 0 < zmax:  # red where the LMI fails, blue where it holds
        norm, cmap = TwoSlopeNorm(vcenter=0.0, vmin=zmin, vmax=zmax), "RdBu"
    else:
        norm, cmap = Normalize(vmin=zmin, vmax=zmax), ("Blues" if zmin >= 0 else "Reds_r")
    mesh = ax.pcolormesh(ax1, ax2, Z, shading="nearest", cmap=cmap, norm=norm,
                         rasterized=True)
    if zmin < 0 < zmax:
        ax.contour(ax1, ax2, Z, levels=[0.0], colors="black", linewidths=0.8)
    wx = lmi.worst["x"]
    ax.plot(wx[i], wx[j], marker="x", color="black", ms=7, mew=1.5, ls="none", clip_on=False,
            label=f"worst: {lmi.min_eig:.3g}")
    fig.colorbar(mesh, ax=ax, location="bottom", shrink=0.9,
                 label=r"$\min_u \lambda_{\min}\,\Omega(x, u)$" + note)
    ax.legend(loc="upper right", framealpha=0.8)


def _groups(feas: FeasibilityResult) -> list[tuple[np.ndarray, str, str, str]]:
    """The pairs by outcome: ``(mask, colour, marker, label)``."""
    P = feas.pairs
    feas_ok = P["feasible"] == 1
    ctrl_ok = P["ctrl_feasible"] == 1 if feas.controller["available"] else feas_ok
    return [(feas_ok & ctrl_ok, "#009E73", "o", "feasible, controller ok"),
            (feas_ok & ~ctrl_ok, "#E69F00", "o", "feasible, controller fails"),
            (~feas_ok, "#D55E00", "x", "infeasible for all u in U")]


def _pairs_panel(ax: Any, feas: FeasibilityResult, i: int, j: int, ratio_ax: Any = None) -> None:
    """The pairs and targets projected onto states ``i``, ``j`` (and, into ``ratio_ax``, the
    best ratio against the distance)."""
    P = feas.pairs
    xi, xj = P[f"x{i + 1}"], P[f"x{j + 1}"]
    panels = [(ax, xi, xj)]
    if ratio_ax is not None:
        panels.append((ratio_ax, P["d"], P["ratio_min"]))
    for mask, color, marker, label in _groups(feas):
        for a, xs, ys in panels:
            a.scatter(xs[mask], ys[mask], s=4 if marker == "o" else 6, c=color, marker=marker,
                      linewidths=0.5, label=f"{label} ({int(mask.sum())})", rasterized=True)
    if feas.state_bounds["computed"]:
        out = P["admissible"] == 0
        ax.scatter(xi[out], xj[out], s=14, facecolors="none", edgecolors="0.45",
                   linewidths=0.5, label=f"x+ leaves X for every u in U ({int(out.sum())})",
                   rasterized=True)
    ax.scatter(P[f"xs{i + 1}"], P[f"xs{j + 1}"], s=3, c="black", marker="d", label="targets x*",
               rasterized=True)


def _state_axes(ax: Any, process: Process, lmi: LMIResult, i: int, j: int) -> None:
    s1, s2 = process.states[i], process.states[j]
    ax.set_xlabel(state_label(s1))
    ax.set_ylabel(state_label(s2))
    if s1.unit == s2.unit:  # equal scales only when the axes share a unit
        ax.set_aspect("equal")
    ax.set_xlim(lmi.map_axes[i][0], lmi.map_axes[i][-1])
    ax.set_ylim(lmi.map_axes[j][0], lmi.map_axes[j][-1])


def _lmi_line_panel(ax: Any, lmi: LMIResult, process: Process) -> None:
    """One state: ``min_u min eig Omega`` against the state (the 1-D map), zero and the
    imposed margin marked, the worst point crossed, where the LMI fails shaded red."""
    x, z = np.asarray(lmi.map_axes[0], float), np.asarray(lmi.map_min_eig, float)
    ax.plot(x, z, color="#0072B2", lw=1.3, label=r"$\min_u \lambda_{\min}\,\Omega$ on the grid")
    ax.axhline(0.0, color="black", lw=0.8)
    ax.axhline(lmi.margin, color="0.4", lw=0.8, ls=":",
               label=f"imposed margin r = {lmi.margin:.3g}")
    if np.any(z < 0):
        ax.fill_between(x, z, 0.0, where=z < 0, color="#D55E00", alpha=0.35, lw=0,
                        label="LMI fails")
    ax.plot(lmi.worst["x"][0], lmi.min_eig, marker="x", color="black", ms=7, mew=1.5,
            ls="none", clip_on=False, label=f"worst: {lmi.min_eig:.3g}")
    ax.set_xlabel(state_label(process.states[0]))
    ax.set_ylabel(r"$\min_u \lambda_{\min}\,\Omega(x, u)$")
    ax.set_xlim(x[0], x[-1])
    ax.legend(loc="best", framealpha=0.8)


def _one_state_pairs_panel(ax: Any, feas: FeasibilityResult, lmi: LMIResult,
                           process: Process, ratio_ax: Any) -> None:
    """One state: each pair as the point ``(x, x*)`` (the diagonal is ``x = x*``) and, into
    ``ratio_ax``, the best ratio against the distance."""
    P = feas.pairs
    for mask, color, marker, label in _groups(feas):
        for a, xs, ys in ((ax, P["x1"], P["xs1"]), (ratio_ax, P["d"], P["ratio_min"])):
            a.scatter(xs[mask], ys[mask], s=4 if marker == "o" else 6, c=color, marker=marker,
                      linewidths=0.5, label=f"{label} ({int(mask.sum())})", rasterized=True)
    if feas.state_bounds["computed"]:
        out = P["admissible"] == 0
        ax.scatter(P["x1"][out], P["xs1"][out], s=14, facecolors="none", edgecolors="0.45",
                   linewidths=0.5, label=f"x+ leaves X for every u in U ({int(out.sum())})",
                   rasterized=True)
    lo, hi = lmi.map_axes[0][0], lmi.map_axes[0][-1]
    ax.plot([lo, hi], [lo, hi], color="0.6", lw=0.7, zorder=0, label="_nolegend_")
    var = process.states[0]
    ax.set_xlabel(f"state {state_label(var)}")
    ax.set_ylabel(f"target {state_label(var, target=True)}")
    ax.set_aspect("equal")
    ax.set_xlim(lo, hi)
    ax.set_ylim(lo, hi)


def _first_row_titles(ax_l: Any, ax_r: Any, lmi: LMIResult, feas: FeasibilityResult) -> None:
    ax_l.set_title(f"LMI (tractable_con), true model\n$\\Omega > 0$ at "
                   f"{100 * lmi.fraction_pd:.2f}% of {lmi.n_points}")
    ctrl_txt = (f"\ncontroller {100 * feas.controller['fraction_feasible']:.1f}% "
                f"(saturated {100 * feas.controller['fraction_saturated']:.0f}%)"
                if feas.controller["available"] else "")
    ax_r.set_title(f"(shrinking_Rdist) feasible: {100 * feas.fraction_feasible:.1f}%"
                   f"{ctrl_txt}")


def _pair_rows(fig: Figure, axes: np.ndarray, lmi: LMIResult, feas: FeasibilityResult,
               process: Process) -> None:
    """``n >= 2``: one row per pair of :func:`state_pairs`, the LMI map and the pairs."""
    names = [s.name for s in process.states]
    for row, (i, j) in enumerate(state_pairs(process.n)):
        ax_l, ax_r = axes[row, 0], axes[row, 1]
        rest = [names[k] for k in range(process.n) if k not in (i, j)]
        note = f" (min over {', '.join(rest)})" if rest else ""
        _lmi_panel(fig, ax_l, lmi, i, j, note)
        _pairs_panel(ax_r, feas, i, j, axes[0, 2] if row == 0 else None)
        if row == 0:
            _first_row_titles(ax_l, ax_r, lmi, feas)
        else:
            ax_r.set_title(f"the pairs projected onto ({names[i]}, {names[j]})")
            axes[row, 2].axis("off")
        for ax in (ax_l, ax_r):
            _state_axes(ax, process, lmi, i, j)


def draw(fig: Figure, lmi: LMIResult, feas: FeasibilityResult, process: Process, tau: float,
         beta: float) -> None:
    """Draw the panels into ``fig``: for ``n >= 2`` one row per pair of :func:`state_pairs`;
    for one state one row, the LMI against the state and the pairs as points ``(x, x*)``; the
    ratio panel in the first row."""
    rows = max(len(state_pairs(process.n)), 1)
    axes = np.asarray(fig.subplots(rows, 3, width_ratios=[1.15, 1, 1], squeeze=False))
    if process.n == 1:
        _lmi_line_panel(axes[0, 0], lmi, process)
        _one_state_pairs_panel(axes[0, 1], feas, lmi, process, axes[0, 2])
        _first_row_titles(axes[0, 0], axes[0, 1], lmi, feas)
    else:
        _pair_rows(fig, axes, lmi, feas, process)
    ax_d = axes[0, 2]
    rate_line = ax_d.axhline(feas.rate, color="black", lw=0.9, ls="--",
                             label=f"$\\sqrt{{1-\\beta}}$ = {feas.rate:.3f}")
    ax_d.set_xlabel("$d(x, x^*)$")
    ax_d.set_ylabel(r"$\min_{u \in U}\ d(x^+, x^*)\,/\,d(x, x^*)$")
    ax_d.set_title(f"best ratio per pair ({feas.n_pairs})\n"
                   f"worst margin {feas.worst_margin:.3g}")
    ax_d.legend(handles=[rate_line], loc="best", framealpha=0.8)
    handles, labels = axes[0, 1].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncols=3, markerscale=2.5,
               fontsize=7)
    fig.suptitle(f"Verification of the metric for tau = {tau:g} {process.time_unit}, "
                 f"beta = {beta:g} ({process.discretisation} model)")


def verification_figure(lmi: LMIResult, feas: FeasibilityResult, process: Process, tau: float,
                        beta: float) -> Figure:
    """The stage-2 figure (see the module docstring) as a new :class:`Figure`."""
    import matplotlib

    fig = plots.new_figure(3.9 + 3.4 * (max(len(state_pairs(process.n)), 1) - 1))
    with matplotlib.rc_context(plots.RC):
        draw(fig, lmi, feas, process, tau, beta)
    return fig


def not_verified_figure(tau: float, beta: float, status: str, reason: str | None,
                        time_unit: str = "s") -> Figure:
    """A text-only figure for a metric that synthesis did not certify."""
    import matplotlib

    fig = plots.new_figure(2.0)
    with matplotlib.rc_context(plots.RC):
        ax = fig.add_subplot()
        ax.axis("off")
        ax.text(0.5, 0.5, f"tau = {tau:g} {time_unit}, beta = {beta:g}: not verified\n"
                f"the synthesis found no certified metric (status {status})"
                + (f"\n{reason}" if reason else ""), ha="center", va="center", wrap=True)
    return fig
