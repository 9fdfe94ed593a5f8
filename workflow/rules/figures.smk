# Stage 4: tables and figures from the artifacts of stages 1-3, flagged for the HTML report
# (`snakemake --report reports/report.html`; captions in workflow/report/*.rst).
#
# Needs from the Snakefile: `config` (validated) and `ccmpc_config` (the module). Provides
# STAGE4_OUTPUTS, every final output of this stage, for `rule all`.
#
# Tables: `<name>.csv` (data, full precision), `<name>.html` (the same rounded, shown full width
# in the report and embedded in its caption), `headline.html` (Table I and the baselines,
# compact, embedded in the workflow description).
# Provenance: every CSV has a sidecar `<name>.meta.json` (the config slice that produced it,
# column descriptions with units, the source files); every PNG/SVG carries the same config
# slice as JSON in its metadata ("Description": PNG tEXt chunk, SVG <dc:description>).
#
# Resources (benchmarks/<rule>/*.tsv, max_rss and s; full tank and CSTR studies and
# config/quick.yaml, two jobs at once on 2 cores): tabulate 1.5-2.0 s, 131-157 MB; each plot
# 3-15 s, 171-207 MB: seconds of aggregation, so they are local rules (on a cluster they run
# in the main Snakemake process's host, no queueing); mem_mb 500, runtime 10 min. plot_sweep_runs
# grows with the sweep (22.7 s, 225 MB for 36 runs: 0.6 s per figure), so it is a cluster job:
# mem_mb 500, runtime 15 min (about 1400 figures at that rate).

from ccmpc.report import tables as ccmpc_tables

STAGE4_CONTEXT = ccmpc_tables.study_context(config)
STAGE4_OUTPUTS = ccmpc_tables.stage4_outputs(config)
STAGE4_RESULTS = "4. Results"
STAGE4_COMPARED = ["main"] + [f"baseline-{b}" for b in config["baselines"]]
STAGE4_SWEEP = ccmpc_config.sweep_points(config)


rule tabulate:
    input:
        summaries=expand("results/sims/{run}/summary.json", run=STAGE4_CONTEXT["runs"]),
        metrics=[ccmpc_config.metric_file(t, b) for t, b in ccmpc_config.metric_pairs(config)],
        verifications=[ccmpc_tables.verification_file(t, b)
                       for t, b in ccmpc_config.metric_pairs(config)],
    output:
        **{name: report(ccmpc_tables.table_file(name, "csv"), caption=f"../report/{name}.rst",
                        category=STAGE4_RESULTS, subcategory="Tables",
                        labels={"table": title, "file": f"{name}.csv"})
           for name, title in ccmpc_tables.TABLES.items()},
        **{f"{name}_html": report(ccmpc_tables.table_file(name, "html"),
                                  caption=f"../report/{name}.rst", category=STAGE4_RESULTS,
                                  subcategory="Tables",
                                  labels={"table": title, "file": f"{name}.html"})
           for name, title in ccmpc_tables.TABLES.items()},
        **{f"{name}_meta": ccmpc_tables.table_file(name, "meta.json")
           for name in ccmpc_tables.TABLES},
        headline=ccmpc_tables.HEADLINE_FILE,
        # written by ccmpc.tables.write_table beside solve_time_scaling.html: the measured
        # growth alone, for the figure's caption
        solve_time_scaling_growth=ccmpc_tables.growth_file(),
    params:
        code=CODE["tabulate"],
        context=STAGE4_CONTEXT,
    log:
        "logs/tabulate/tabulate.log",
    benchmark:
        "benchmarks/tabulate/tabulate.tsv"
    threads: 1
    resources:
        mem_mb=500,
        runtime=10,
    localrule: True
    script:
        "../scripts/tabulate.py"


rule plot_simulation:
    input:
        summaries=expand("results/sims/{run}/summary.json", run=STAGE4_COMPARED),
        trajectories=expand("results/sims/{run}/trajectory.parquet", run=STAGE4_COMPARED),
    output:
        png=report(ccmpc_tables.figure_file("simulation", "png"),
                   caption="../report/simulation.rst", category=STAGE4_RESULTS,
                   subcategory="Figures",
                   labels={"figure": ccmpc_tables.FIGURES["simulation"],
                           "file": "simulation.png"}),
        svg=ccmpc_tables.figure_file("simulation", "svg"),
    params:
        code=CODE["plot_figures"],
        figure="simulation",
        runs=STAGE4_COMPARED,
        context=STAGE4_CONTEXT,
    log:
        "logs/plot_simulation/plot_simulation.log",
    benchmark:
        "benchmarks/plot_simulation/plot_simulation.tsv"
    threads: 1
    resources:
        mem_mb=500,
        runtime=10,
    localrule: True
    script:
        "../scripts/plot_figures.py"


# The simulation figure of each named scenario (config `scenarios`): its runs, styled and
# labelled by their base runs (main, baseline-<name>), against its targets.
use rule plot_simulation as plot_scenario with:
    input:
        summaries=lambda w: [f"results/sims/{r['run_id']}/summary.json"
                             for r in ccmpc_tables.scenario_runs_of(STAGE4_CONTEXT, w.scenario)],
        trajectories=lambda w: [
            f"results/sims/{r['run_id']}/trajectory.parquet"
            for r in ccmpc_tables.scenario_runs_of(STAGE4_CONTEXT, w.scenario)],
    output:
        png=report(ccmpc_tables.scenario_figure_file("{scenario}", "png"),
                   caption="../report/scenario_figure.rst", category=STAGE4_RESULTS,
                   subcategory="Figures",
                   labels={"figure": "scenario {scenario}", "file": "scenario-{scenario}.png"}),
        svg=ccmpc_tables.scenario_figure_file("{scenario}", "svg"),
    params:
        code=CODE["plot_figures"],
        figure="scenario",
        scenario=lambda w: w.scenario,
        runs=lambda w: [r["base"]
                        for r in ccmpc_tables.scenario_runs_of(STAGE4_CONTEXT, w.scenario)],
        context=STAGE4_CONTEXT,
    log:
        "logs/plot_scenario/{scenario}.log",
    benchmark:
        "benchmarks/plot_scenario/{scenario}.tsv"
    wildcard_constraints:
        scenario=r"[a-z][a-z0-9_]*",
    localrule: True  # not inherited from plot_simulation by `use rule`


rule plot_distance:
    input:
        summaries=expand("results/sims/{run}/summary.json", run=STAGE4_COMPARED),
        trajectories=expand("results/sims/{run}/trajectory.parquet", run=STAGE4_COMPARED),
    output:
        png=report(ccmpc_tables.figure_file("distance", "png"),
                   caption="../report/distance.rst", category=STAGE4_RESULTS,
                   subcategory="Figures",
                   labels={"figure": ccmpc_tables.FIGURES["distance"], "file": "distance.png"}),
        svg=ccmpc_tables.figure_file("distance", "svg"),
    params:
        code=CODE["plot_figures"],
        figure="distance",
        runs=STAGE4_COMPARED,
        context=STAGE4_CONTEXT,
    log:
        "logs/plot_distance/plot_distance.log",
    benchmark:
        "benchmarks/plot_distance/plot_distance.tsv"
    threads: 1
    resources:
        mem_mb=500,
        runtime=10,
    localrule: True
    script:
        "../scripts/plot_figures.py"


rule plot_sweep:
    input:
        table=ccmpc_tables.table_file("sweep", "csv"),
    output:
        png=report(ccmpc_tables.figure_file("sweep_heatmaps", "png"),
                   caption="../report/sweep_heatmaps.rst", category=STAGE4_RESULTS,
                   subcategory="Figures",
                   labels={"figure": ccmpc_tables.FIGURES["sweep_heatmaps"],
                           "file": "sweep_heatmaps.png"}),
        svg=ccmpc_tables.figure_file("sweep_heatmaps", "svg"),
    params:
        code=CODE["plot_figures"],
        figure="sweep_heatmaps",
        context=STAGE4_CONTEXT,
    log:
        "logs/plot_sweep/plot_sweep.log",
    benchmark:
        "benchmarks/plot_sweep/plot_sweep.tsv"
    threads: 1
    resources:
        mem_mb=500,
        runtime=10,
    localrule: True
    script:
        "../scripts/plot_figures.py"


rule plot_solve_time_scaling:
    input:
        table=ccmpc_tables.table_file("solve_time_scaling", "csv"),
        growth=ccmpc_tables.growth_file(),  # not drawn: embedded in the report caption
    output:
        png=report(ccmpc_tables.figure_file("solve_time_scaling", "png"),
                   caption="../report/solve_time_scaling_figure.rst", category=STAGE4_RESULTS,
                   subcategory="Figures",
                   labels={"figure": ccmpc_tables.FIGURES["solve_time_scaling"],
                           "file": "solve_time_scaling.png"}),
        svg=ccmpc_tables.figure_file("solve_time_scaling", "svg"),
    params:
        code=CODE["plot_figures"],
        figure="solve_time_scaling",
        context=STAGE4_CONTEXT,
    log:
        "logs/plot_solve_time_scaling/plot_solve_time_scaling.log",
    benchmark:
        "benchmarks/plot_solve_time_scaling/plot_solve_time_scaling.tsv"
    threads: 1
    resources:
        mem_mb=500,
        runtime=10,
    localrule: True
    script:
        "../scripts/plot_figures.py"


# Issue 12: equal effort / equal lookahead, and the sweep on each scenario, from their tables.
use rule plot_sweep as plot_equal_effort with:
    input:
        table=ccmpc_tables.table_file("equal_effort", "csv"),
    output:
        png=report(ccmpc_tables.figure_file("equal_effort", "png"),
                   caption="../report/equal_effort_figure.rst", category=STAGE4_RESULTS,
                   subcategory="Figures",
                   labels={"figure": ccmpc_tables.FIGURES["equal_effort"],
                           "file": "equal_effort.png"}),
        svg=ccmpc_tables.figure_file("equal_effort", "svg"),
    params:
        code=CODE["plot_figures"],
        figure="equal_effort",
        context=STAGE4_CONTEXT,
    log:
        "logs/plot_equal_effort/plot_equal_effort.log",
    benchmark:
        "benchmarks/plot_equal_effort/plot_equal_effort.tsv"
    localrule: True  # not inherited from plot_sweep by `use rule`


use rule plot_sweep as plot_scenario_sweep with:
    input:
        table=ccmpc_tables.table_file("scenario_sweep", "csv"),
    output:
        png=report(ccmpc_tables.figure_file("scenario_sweep", "png"),
                   caption="../report/scenario_sweep_figure.rst", category=STAGE4_RESULTS,
                   subcategory="Figures",
                   labels={"figure": ccmpc_tables.FIGURES["scenario_sweep"],
                           "file": "scenario_sweep.png"}),
        svg=ccmpc_tables.figure_file("scenario_sweep", "svg"),
    params:
        code=CODE["plot_figures"],
        figure="scenario_sweep",
        context=STAGE4_CONTEXT,
    log:
        "logs/plot_scenario_sweep/plot_scenario_sweep.log",
    benchmark:
        "benchmarks/plot_scenario_sweep/plot_scenario_sweep.tsv"
    localrule: True  # not inherited from plot_sweep by `use rule`


# One job draws every sweep run (one matplotlib start-up instead of one per run); each PNG is
# its own report item, labelled by the swept parameters.
rule plot_sweep_runs:
    input:
        summaries=[f"results/sims/sweep/{p['id']}/summary.json" for p in STAGE4_SWEEP],
        trajectories=[f"results/sims/sweep/{p['id']}/trajectory.parquet" for p in STAGE4_SWEEP],
    output:
        figures=[report(ccmpc_tables.sweep_run_figure(p["id"]), caption="../report/sweep_run.rst",
                        category="3. Closed loop", subcategory="Sweep runs (figures)",
                        labels=ccmpc_tables.sweep_point_labels(p, config["sweep"]))
                 for p in STAGE4_SWEEP],
    params:
        code=CODE["plot_figures"],
        figure="sweep_runs",
        context=STAGE4_CONTEXT,
    log:
        "logs/plot_sweep_runs/plot_sweep_runs.log",
    benchmark:
        "benchmarks/plot_sweep_runs/plot_sweep_runs.tsv"
    threads: 1
    resources:
        mem_mb=500,
        runtime=15,
    script:
        "../scripts/plot_figures.py"
