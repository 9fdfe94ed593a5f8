"""Stage 4 figures: one script for the rules plot_simulation, plot_scenario, plot_distance,
plot_sweep, plot_solve_time_scaling, plot_equal_effort, plot_scenario_sweep and plot_sweep_runs
(``params.figure`` says which).

All drawing is in :mod:`ccmpc.report.figures`; this script reads the inputs and saves PNG + SVG
atomically, with the config slice in the figure metadata. Names, labels and units come from the
process description in the context (``context["process"]``).
"""

import logging
import sys

import pandas as pd

from ccmpc import io
from ccmpc.report import canvas, specs, tables, units
from ccmpc.report import figures as plots

smk = snakemake  # noqa: F821 - injected by Snakemake
logging.basicConfig(filename=smk.log[0], level=logging.INFO, filemode="w",
                    format="%(asctime)s %(levelname)s %(message)s")
log = logging.getLogger("plot_figures")
ctx = smk.params.context
# the figures record the code version (ccmpc.study.provenance) beside the config slice
meta_ctx = {**ctx, "code": smk.params.code}
which = smk.params.figure
sources = [str(p) for p in smk.input]
proc = units.process_of(ctx)  # names and labels from the process description
states = ", ".join(s["label"] for s in proc["states"])
inputs = ", ".join(v["label"] for v in proc["inputs"])
TITLES = {name: spec.title.format(states=states, inputs=inputs)
          for name, spec in specs.FIGURES.items()}


def load_runs(summary_paths, trajectory_paths):
    """``[(summary, trajectory or None)]`` in input order."""
    out = []
    for sp, tp in zip(summary_paths, trajectory_paths, strict=True):
        summ = io.read_json(sp)
        traj = pd.read_parquet(tp) if summ.get("status") == "completed" else None
        out.append((summ, traj))
    return out


if which in ("simulation", "distance"):
    loaded = load_runs(smk.input.summaries, smk.input.trajectories)
    runs = [(rid, plots.run_label(rid, summ), traj)
            for rid, (summ, traj) in zip(smk.params.runs, loaded, strict=True)]
    draw = plots.simulation_figure if which == "simulation" else plots.distance_figure
    fig = draw(runs, ctx)
    canvas.save_all(fig, [smk.output.png, smk.output.svg],
                   canvas.figure_metadata(TITLES[which], meta_ctx, sources))
elif which == "scenario":  # params.runs: the base run of each run, for styles and labels
    loaded = load_runs(smk.input.summaries, smk.input.trajectories)
    runs = [(base, plots.run_label(base, summ), traj)
            for base, (summ, traj) in zip(smk.params.runs, loaded, strict=True)]
    sid = smk.params.scenario
    fig = plots.scenario_figure(runs, ctx, sid)
    canvas.save_all(fig, [smk.output.png, smk.output.svg],
                   canvas.figure_metadata(specs.SCENARIO_FIGURE.title.format(
                       scenario=sid, simulation=TITLES["simulation"]), meta_ctx, sources))
elif which in ("sweep_heatmaps", "solve_time_scaling", "equal_effort", "scenario_sweep"):
    df = tables.read_table(smk.input.table)
    draw = {"sweep_heatmaps": plots.sweep_figure, "solve_time_scaling": plots.scaling_figure,
            "equal_effort": plots.equal_effort_figure,
            "scenario_sweep": plots.scenario_sweep_figure}[which]
    fig = draw(df, ctx)
    canvas.save_all(fig, [smk.output.png, smk.output.svg],
                   canvas.figure_metadata(TITLES[which], meta_ctx, sources))
elif which == "sweep_runs":
    loaded = load_runs(smk.input.summaries, smk.input.trajectories)
    for (summ, traj), out, sp in zip(loaded, smk.output.figures, smk.input.summaries,
                                     strict=True):
        fig = plots.run_figure(traj, summ, ctx)
        canvas.save_figure(fig, out, canvas.figure_metadata(
            specs.SWEEP_RUN_FIGURE.title.format(run=summ.get("run_id")), meta_ctx, [sp]))
        log.info("%s (%s) -> %s", summ.get("run_id"), summ.get("status"), out)
else:
    raise ValueError(f"plot_figures: unknown figure {which!r}")
log.info("%s: wrote %s", which, ", ".join(map(str, smk.output)))
sys.exit(0)
