"""The stage-2 figure: the LMI map of (tractable_con), the pairs' feasibility of
(shrinking_Rdist) over the state space, and the best contraction ratio against the distance.

Axis labels come from the process's state names and units
(:attr:`ccmpc.processes.base.Process.states`).
For ``n > 2`` states the map shows the first two, the LMI map minimised over the others.
"""

from __future__ import annotations

import re

import numpy as np
from matplotlib.colors import Normalize, TwoSlopeNorm
from matplotlib.figure import Figure

from ccmpc.processes.base import Process, Variable
from ccmpc.report import canvas as plots
from ccmpc.verify.feasibility import FeasibilityResult
from ccmpc.verify.lmi import LMIResult

__all__ = [
    "draw", "not_verified_figure", "state_label", "verification_figure",
]



def state_label(var: Variable) -> str:
    """``$x_{1}$ [cm]`` for a state ``x1`` in cm; names become mathtext (``c_A`` -> ``$c_A$``)."""
    m = re.fullmatch(r"([A-Za-z]+)(\d+)", var.name)
    if m:
        sym = f"${m.group(1)}_{{{m.group(2)}}}$"
    elif re.fullmatch(r"[A-Za-z]+(_[A-Za-z0-9]+)?", var.name):
        sym = f"${var.name}$"
    else:
        sym = var.name
    return f"{sym} [{var.unit}]" if var.unit else sym


def _map_2d(lmi: LMIResult) -> np.ndarray:
    """``min_u min eig Omega`` over the first two states (minimised over the others)."""
    Z = lmi.map_min_eig
    return Z.min(axis=tuple(range(2, Z.ndim))) if Z.ndim > 2 else Z


def draw(fig: Figure, lmi: LMIResult, feas: FeasibilityResult, process: Process, tau: float,
         beta: float) -> None:
    """Draw the three panels into ``fig`` (``n >= 2`` states)."""
    if process.n < 2:
        raise ValueError(f"the verification figure needs n >= 2 states, {process.name} has "
                         f"{process.n}")
    ax_l, ax_r, ax_d = fig.subplots(1, 3, width_ratios=[1.15, 1, 1])
    ax1, ax2 = lmi.map_axes[0], lmi.map_axes[1]
    Z = _map_2d(lmi).T  # rows: state 2, columns: state 1
    zmin, zmax = float(np.nanmin(Z)), float(np.nanmax(Z))
    if zmin < 0 < zmax:  # red where the LMI fails, blue where it holds
        norm, cmap = TwoSlopeNorm(vcenter=0.0, vmin=zmin, vmax=zmax), "RdBu"
    else:
        norm, cmap = Normalize(vmin=zmin, vmax=zmax), ("Blues" if zmin >= 0 else "Reds_r")
    mesh = ax_l.pcolormesh(ax1, ax2, Z, shading="nearest", cmap=cmap, norm=norm,
                           rasterized=True)
    if zmin < 0 < zmax:
        ax_l.contour(ax1, ax2, Z, levels=[0.0], colors="black", linewidths=0.8)
    wx = lmi.worst["x"]
    ax_l.plot(wx[0], wx[1], marker="x", color="black", ms=7, mew=1.5, ls="none", clip_on=False,
              label=f"worst: {lmi.min_eig:.3g}")
    fig.colorbar(mesh, ax=ax_l, location="bottom", shrink=0.9,
                 label=r"$\min_u \lambda_{\min}\,\Omega(x, u)$")
    ax_l.set_title(f"LMI (tractable_con), true model\n$\\Omega > 0$ at "
                   f"{100 * lmi.fraction_pd:.2f}% of {lmi.n_points}")
    ax_l.legend(loc="upper right", framealpha=0.8)

    P = feas.pairs
    feas_ok = P["feasible"] == 1
    ctrl_ok = P["ctrl_feasible"] == 1 if feas.controller["available"] else feas_ok
    groups = [(feas_ok & ctrl_ok, "#009E73", "o", "feasible, controller ok"),
              (feas_ok & ~ctrl_ok, "#E69F00", "o", "feasible, controller fails"),
              (~feas_ok, "#D55E00", "x", "infeasible for all u in U")]
    for mask, color, marker, label in groups:
        for ax, xs, ys in ((ax_r, P["x1"], P["x2"]), (ax_d, P["d"], P["ratio_min"])):
            ax.scatter(xs[mask], ys[mask], s=4 if marker == "o" else 6, c=color, marker=marker,
                       linewidths=0.5, label=f"{label} ({int(mask.sum())})", rasterized=True)
    if feas.state_bounds["computed"]:
        out = P["admissible"] == 0
        ax_r.scatter(P["x1"][out], P["x2"][out], s=14, facecolors="none", edgecolors="0.45",
                     linewidths=0.5, label=f"x+ leaves X for every u in U ({int(out.sum())})",
                     rasterized=True)
    ax_r.scatter(P["xs1"], P["xs2"], s=3, c="black", marker="d", label="targets x*",
                 rasterized=True)
    ctrl_txt = (f"\ncontroller {100 * feas.controller['fraction_feasible']:.1f}% "
                f"(saturated {100 * feas.controller['fraction_saturated']:.0f}%)"
                if feas.controller["available"] else "")
    ax_r.set_title(f"(shrinking_Rdist) feasible: {100 * feas.fraction_feasible:.1f}%"
                   f"{ctrl_txt}")
    rate_line = ax_d.axhline(feas.rate, color="black", lw=0.9, ls="--",
                             label=f"$\\sqrt{{1-\\beta}}$ = {feas.rate:.3f}")
    ax_d.set_xlabel("$d(x, x^*)$")
    ax_d.set_ylabel(r"$\min_{u \in U}\ d(x^+, x^*)\,/\,d(x, x^*)$")
    ax_d.set_title(f"best ratio per pair ({feas.n_pairs})\n"
                   f"worst margin {feas.worst_margin:.3g}")
    ax_d.legend(handles=[rate_line], loc="best", framealpha=0.8)
    handles, labels = ax_r.get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncols=3, markerscale=2.5,
               fontsize=7)
    s1, s2 = process.states[0], process.states[1]
    same_unit = s1.unit == s2.unit
    for ax in (ax_l, ax_r):
        ax.set_xlabel(state_label(s1))
        ax.set_ylabel(state_label(s2))
        if same_unit:  # equal scales only when the axes share a unit
            ax.set_aspect("equal")
        ax.set_xlim(ax1[0], ax1[-1])
        ax.set_ylim(ax2[0], ax2[-1])
    fig.suptitle(f"Verification of the metric for tau = {tau:g} {process.time_unit}, "
                 f"beta = {beta:g} ({process.discretisation} model)")


def verification_figure(lmi: LMIResult, feas: FeasibilityResult, process: Process, tau: float,
                        beta: float) -> Figure:
    """The stage-2 figure (see the module docstring) as a new :class:`Figure`."""
    import matplotlib

    fig = plots.new_figure(3.9)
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
