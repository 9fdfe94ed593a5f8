"""Stage 2: verify one metric on the true model -> verification JSON, map PNG, per-pair CSV.

Thin: loads the stage-1 artifact, calls :func:`ccmpc.verify.verify`, writes the outputs
atomically. An uncertified metric (synthesis status infeasible / solver_failed) is not verified:
the JSON says ``not_verified`` with the synthesis status, the CSV has only its header, the PNG
says so in text; the job still succeeds.
"""

import os

# One job, one core (threads: 1): the linear algebra is on tiny matrices, where a threaded BLAS
# only adds overhead (3-5x slower eigh on a loaded machine). Snakemake's own setting wins.
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import logging  # noqa: E402
import math  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import matplotlib  # noqa: E402

matplotlib.use("Agg")

import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
from matplotlib.colors import Normalize, TwoSlopeNorm  # noqa: E402

from ccmpc import io, metrics, plots, verify  # noqa: E402
from ccmpc.models import make_process  # noqa: E402

smk = snakemake  # noqa: F821 - injected by Snakemake
logging.basicConfig(filename=smk.log[0], level=logging.INFO, filemode="w",
                    format="%(asctime)s %(levelname)s %(message)s")
log = logging.getLogger("verify_metric")
t_start = time.perf_counter()

metric_path = Path(smk.input[0])
plant, region, bounds = smk.params.plant, smk.params.region, smk.params.bounds
settings = verify.Settings.from_config(smk.params.verification)
tau, beta = float(smk.wildcards.tau), float(smk.wildcards.beta)
config_used = {"plant": plant, "region": region, "bounds": bounds,
               "verification": smk.params.verification, "settings": vars(settings)}
out_json, out_png, out_csv = smk.output.summary, smk.output.figure, smk.output.pairs

try:
    metric = metrics.load(metric_path)
except ValueError as err:  # a malformed artifact: one line naming the file and field
    log.error("%s", err)
    sys.exit(f"verify_metric: {err}")
meta_metric = {"file": metric_path.name, "status": metric.status,
               "certified": bool(metric.certified), "margin": getattr(metric, "margin", None),
               "m_lo": getattr(metric, "m_lo", None), "m_hi": getattr(metric, "m_hi", None),
               "region": getattr(metric, "region", None)}
fig_meta = plots.figure_metadata(f"verification tau={tau:g} beta={beta:g}", config_used,
                                 [str(metric_path)])


def write_pairs(df: pd.DataFrame) -> None:
    io.write_atomic(out_csv, lambda tmp: df.to_csv(tmp, index=False))


if not metric.certified:
    reason = getattr(metric, "reason", None) or getattr(metric, "message", None)
    log.info("not verified: synthesis status %s (%s)", metric.status, reason)
    summary = {"status": "not_verified", "tau": tau, "beta": beta, "metric": meta_metric,
               "synthesis_status": metric.status, "reason": reason, "config": config_used,
               "time_s": time.perf_counter() - t_start}
    write_pairs(pd.DataFrame(columns=verify.PAIR_COLUMNS))
    fig = plots.new_figure(2.0)
    with matplotlib.rc_context(plots.RC):
        ax = fig.add_subplot()
        ax.axis("off")
        ax.text(0.5, 0.5, f"tau = {tau:g} s, beta = {beta:g}: not verified\n"
                f"the synthesis found no certified metric (status {metric.status})"
                + (f"\n{reason}" if reason else ""), ha="center", va="center", wrap=True)
    plots.save_figure(fig, out_png, fig_meta)
    io.write_json_atomic(out_json, summary)
    sys.exit(0)

process = make_process(plant["model"], plant["params"], plant.get("discretisation", "euler"))
if not (math.isclose(metric.tau, tau) and math.isclose(metric.beta, beta)):
    sys.exit(f"verify_metric: {metric_path}: metric has tau={metric.tau}, beta={metric.beta}, "
             f"the file name says tau={tau}, beta={beta}")
result = verify.verify(metric, process, region["x"], bounds["x"], bounds["u"], settings)
lmi, feas = result["lmi"], result["feasibility"]

MARGIN_RTOL = 1e-3  # Omega >= r I is judged up to the SOS certificate's numerical accuracy
ctrl = feas.controller
verdict = {
    "lmi_holds": lmi.fraction_pd == 1.0,
    "lmi_margin_holds": lmi.min_eig >= (1 - MARGIN_RTOL) * lmi.margin,
    "lmi_margin_rtol": MARGIN_RTOL,
    "bounds_hold": lmi.bounds["fraction_ok"] == 1.0,
    "constraint_always_feasible": feas.fraction_feasible == 1.0,
    "constraint_always_feasible_in_X": (feas.state_bounds["fraction_feasible_in_X"] == 1.0
                                        if feas.state_bounds["computed"] else None),
    "controller_always_feasible": (ctrl["fraction_feasible"] == 1.0
                                   if ctrl["available"] else None),
    "unsaturated_controller_always_feasible": (ctrl["fraction_unsaturated_law_feasible"] == 1.0
                                               if ctrl["available"] else None),
}
verdict["paper_claim_holds"] = bool(verdict["lmi_holds"] and verdict["constraint_always_feasible"])
near = feas.infeasible_nearest
findings = [
    f"LMI (tractable_con) on the true {process.discretisation} model: Omega > 0 at "
    f"{100 * lmi.fraction_pd:.2f}% of {lmi.n_points} points of region x U, min eig "
    f"{lmi.min_eig:.3g} (imposed margin {lmi.margin:.3g}); x+ leaves the region at "
    f"{100 * lmi.fraction_next_outside_region:.1f}% of them",
    f"metric bounds: eig M in [{lmi.bounds['min_eig_M']:.4g}, {lmi.bounds['max_eig_M']:.4g}] "
    f"against the claimed [{lmi.bounds['m_lo_claimed']}, {lmi.bounds['m_hi_claimed']}]",
    f"(shrinking_Rdist) feasible with u in U at {100 * feas.fraction_feasible:.1f}% of "
    f"{feas.n_pairs} pairs (x, x*); worst margin {feas.worst_margin:.3g}"
    + (f"; the nearest infeasible pair is at d = {near['min_d']:.3g} "
       f"(|x - x*| = {near['min_euclidean']:.3g} cm)" if near["n_infeasible"] else ""),
]
sb = feas.state_bounds
if sb["computed"]:
    findings.append(
        f"with x+ also kept in X: feasible at {100 * sb['fraction_feasible_in_X']:.1f}%; at "
        f"{100 * (1 - sb['fraction_admissible']):.1f}% of pairs x+ leaves X for every u in U")
if ctrl["available"]:
    leaves = ctrl["fraction_geodesic_leaves_region"] or 0.0
    findings.append(
        f"saturated contraction controller (ctl int taus) satisfies the constraint at "
        f"{100 * ctrl['fraction_feasible']:.1f}% (saturated at "
        f"{100 * ctrl['fraction_saturated']:.1f}%); unsaturated law at "
        f"{100 * ctrl['fraction_unsaturated_law_feasible']:.1f}%; its (free) geodesic leaves "
        f"the region at {100 * leaves:.1f}%")
summary = {"status": "completed", "tau": tau, "beta": beta, "metric": meta_metric,
           "discretisation": process.discretisation, "verdict": verdict, "findings": findings,
           "lmi": lmi.summary(), "feasibility": feas.summary(), "time_s": result["time_s"],
           "config": config_used}
log.info("tau=%g beta=%g: LMI min eig %.3g (fraction > 0: %.4f), feasible %.4f, worst margin "
         "%.3g, controller feasible %s, %.1f s", tau, beta, lmi.min_eig, lmi.fraction_pd,
         feas.fraction_feasible, feas.worst_margin, feas.controller.get("fraction_feasible"),
         result["time_s"]["total"])

pairs = pd.DataFrame(feas.pairs, columns=verify.PAIR_COLUMNS)
for col in ("feasible", "next_in_bounds", "next_in_region", "saturated", "ctrl_feasible",
            "unsat_feasible", "converged", "grid_checked", "admissible", "feasible_in_X",
            "ctrl_geodesic_leaves_region"):
    pairs[col] = pairs[col].astype("Int64")
pairs["n_solves"] = pairs["n_solves"].astype("Int64")

# ---- figure: LMI map, feasibility map, contraction ratio against distance --------------
def draw(fig) -> None:
    ax_l, ax_r, ax_d = fig.subplots(1, 3, width_ratios=[1.15, 1, 1])
    ax1, ax2 = lmi.map_axes
    Z = lmi.map_min_eig.T  # rows: x2, columns: x1
    zmin, zmax = float(np.nanmin(Z)), float(np.nanmax(Z))
    if zmin < 0 < zmax:  # red where the LMI fails, blue where it holds
        norm, cmap = TwoSlopeNorm(vcenter=0.0, vmin=zmin, vmax=zmax), "RdBu"
    else:
        norm, cmap = Normalize(vmin=zmin, vmax=zmax), ("Blues" if zmin >= 0 else "Reds_r")
    mesh = ax_l.pcolormesh(ax1, ax2, Z, shading="nearest", cmap=cmap, norm=norm,
                           rasterized=True)
    if np.nanmin(Z) < 0 < np.nanmax(Z):
        ax_l.contour(ax1, ax2, Z, levels=[0.0], colors="black", linewidths=0.8)
    wx = lmi.worst["x"]
    ax_l.plot(wx[0], wx[1], marker="x", color="black", ms=7, mew=1.5, ls="none", clip_on=False,
              label=f"worst: {lmi.min_eig:.3g}")
    fig.colorbar(mesh, ax=ax_l, location="bottom", shrink=0.9,
                 label=r"$\min_u \lambda_{\min}\,\Omega(x, u)$")
    ax_l.set_title(f"LMI (tractable_con), true model\n$\\Omega > 0$ at "
                   f"{100 * lmi.fraction_pd:.2f}% of {lmi.n_points}")
    ax_l.legend(loc="upper right", framealpha=0.8)

    feas_ok = pairs["feasible"] == 1
    ctrl_ok = pairs["ctrl_feasible"] == 1 if feas.controller["available"] else feas_ok
    groups = [(feas_ok & ctrl_ok, "#009E73", "o", "feasible, controller ok"),
              (feas_ok & ~ctrl_ok, "#E69F00", "o", "feasible, controller fails"),
              (~feas_ok, "#D55E00", "x", "infeasible for all u in U")]
    for mask, color, marker, label in groups:
        sub = pairs[mask]
        for ax, xs, ys in ((ax_r, sub.x1, sub.x2), (ax_d, sub.d, sub.ratio_min)):
            ax.scatter(xs, ys, s=4 if marker == "o" else 6, c=color, marker=marker,
                       linewidths=0.5, label=f"{label} ({len(sub)})", rasterized=True)
    if feas.state_bounds["computed"]:
        out = pairs[pairs["admissible"] == 0]
        ax_r.scatter(out.x1, out.x2, s=14, facecolors="none", edgecolors="0.45", linewidths=0.5,
                     label=f"x+ leaves X for every u in U ({len(out)})", rasterized=True)
    ax_r.scatter(pairs.xs1, pairs.xs2, s=3, c="black", marker="d", label="targets x*",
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
    for ax in (ax_l, ax_r):
        ax.set_xlabel("$x_1$ [cm]")
        ax.set_ylabel("$x_2$ [cm]")
        ax.set_aspect("equal")
        ax.set_xlim(ax1[0], ax1[-1])
        ax.set_ylim(ax2[0], ax2[-1])
    fig.suptitle(f"Verification of the metric for tau = {tau:g} s, beta = {beta:g} "
                 f"({process.discretisation} model)")


fig = plots.new_figure(3.9)
with matplotlib.rc_context(plots.RC):
    draw(fig)
plots.save_figure(fig, out_png, fig_meta)

summary["time_s"]["script"] = time.perf_counter() - t_start
write_pairs(pairs)
io.write_json_atomic(out_json, summary)
sys.exit(0)
