"""Stage 4 figures: one script for the rules plot_simulation, plot_scenario, plot_distance,
plot_sweep, plot_solve_time_scaling, plot_equal_effort, plot_scenario_sweep and plot_sweep_runs
(``params.figure`` says which).

All drawing is in :mod:`ccmpc.report.figures`; this script reads the inputs (each checked on
load, :mod:`ccmpc.report.summaries`, :func:`ccmpc.report.tables.read_table`: a bad one stops
the job with one line naming the file before anything is drawn) and saves PNG + SVG
atomically, with the config slice in the figure metadata. Names, labels and units come from the
process description in the context (``context["process"]``).
"""

from ccmpc import jobserver

jobserver.delegate()  # run in a child of the run's job server, when there is one

import logging  # noqa: E402
import sys  # noqa: E402

from ccmpc import io  # noqa: E402
from ccmpc.report import canvas, specs, summaries, tables, units  # noqa: E402
from ccmpc.report import figures as plots  # noqa: E402
from ccmpc.status import ArtifactStatus  # noqa: E402

smk = snakemake  # noqa: F821 - injected by Snakemake
io.remove_parts(smk.output)  # a killed run's temporary files of these outputs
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


TABLE_FIGURES = {"sweep_heatmaps": ("sweep", plots.sweep_figure),
                 "solve_time_scaling": ("solve_time_scaling", plots.scaling_figure),
                 "equal_effort": ("equal_effort", plots.equal_effort_figure),
                 "scenario_sweep": ("scenario_sweep", plots.scenario_sweep_figure)}
"""The figures drawn from one table: ``figure -> (table name, drawing function)``."""


def load_runs(summary_paths, trajectory_paths):
    """``[(summary, trajectory or None)]`` in input order, every file checked
    (:func:`ccmpc.report.summaries.load_summary`, :func:`~ccmpc.report.summaries.load_trajectory`)
    before anything is drawn."""
    n, m = len(proc["states"]), len(proc["inputs"])
    out = []
    for sp, tp in zip(summary_paths, trajectory_paths, strict=True):
        summ = summaries.load_summary(sp)
        traj = (summaries.load_trajectory(tp, summ, n, m)
                if summ["status"] == ArtifactStatus.COMPLETED else None)
        out.append((summ, traj))
    return out


def save(fig, title):
    canvas.save_all(fig, [smk.output.png, smk.output.svg],
                    canvas.figure_metadata(title, meta_ctx, sources))


def main() -> None:
    if which in ("simulation", "distance", "scenario"):
        loaded = load_runs(smk.input.summaries, smk.input.trajectories)
        # the scenario figure's params.runs: the base run of each run, for styles and labels
        runs = [(rid, plots.run_label(rid, summ), traj)
                for rid, (summ, traj) in zip(smk.params.runs, loaded, strict=True)]
        if which == "scenario":
            sid = smk.params.scenario
            save(plots.scenario_figure(runs, ctx, sid), specs.SCENARIO_FIGURE.title.format(
                scenario=sid, simulation=TITLES["simulation"]))
        else:
            draw = plots.simulation_figure if which == "simulation" else plots.distance_figure
            save(draw(runs, ctx), TITLES[which])
    elif which in TABLE_FIGURES:
        name, draw = TABLE_FIGURES[which]
        save(draw(tables.read_table(smk.input.table, name), ctx), TITLES[which])
    elif which == "sweep_runs":
        loaded = load_runs(smk.input.summaries, smk.input.trajectories)
        for (summ, traj), out, sp in zip(loaded, smk.output.figures, smk.input.summaries,
                                         strict=True):
            fig = plots.run_figure(traj, summ, ctx)
            canvas.save_figure(fig, out, canvas.figure_metadata(
                specs.SWEEP_RUN_FIGURE.title.format(run=summ["run_id"]), meta_ctx, [sp]))
            log.info("%s (%s) -> %s", summ["run_id"], summ["status"], out)
    else:
        raise ValueError(f"plot_figures: unknown figure {which!r}")
    log.info("%s: wrote %s", which, ", ".join(map(str, smk.output)))


with io.one_line_errors("plot_figures", log):
    main()
sys.exit(0)
