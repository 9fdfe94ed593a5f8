# Stage 4: tables and figures from the artifacts of stages 1-3, flagged for the HTML report
# (`snakemake --report reports/report.html`; captions in workflow/report/*.rst).
#
# Needs common.smk (STAGE4_* and the registries); its STAGE4_OUTPUTS are every final output of
# this stage, for `rule all`.
#
# Tables: `<name>.csv` (data, full precision), `<name>.html` (the same rounded, shown full width
# in the report and embedded in its caption), `headline.html` (Table I and the baselines,
# compact, embedded in the workflow description).
# Provenance: every CSV has a sidecar `<name>.meta.json` (the config slice that produced it,
# column descriptions with units, the source files); every PNG/SVG carries the same config
# slice as JSON in its metadata ("Description": PNG tEXt chunk, SVG <dc:description>).
#
# Resources: tabulate and the plots are seconds of aggregation, so they are local rules (on a
# cluster they run in the main Snakemake process's host, no queueing), mem_mb 500, runtime
# 10 min; plot_sweep_runs grows with the sweep, so it is a cluster job, mem_mb 500, runtime
# 15 min (the measurements behind these: docs/cluster.md).

rule tabulate:
    input:
        summaries=sim_files(STAGE4_CONTEXT["runs"], "summary"),
        metrics=METRIC_FILES,
        verifications=VERIFICATION_FILES,
    output:
        **{name: table_report(name, "csv") for name in ccmpc_specs.TABLES},
        **{f"{name}_html": table_report(name, "html") for name in ccmpc_specs.TABLES},
        **{f"{name}_meta": ccmpc_runs.table_file(name, "meta.json")
           for name in ccmpc_specs.TABLES},
        headline=ccmpc_runs.HEADLINE_FILE,
        process=ccmpc_runs.PROCESS_FILE,  # the process as its module describes it
        # written by ccmpc.report.tables.write_table beside solve_time_scaling.html: the
        # measured growth alone, for the figure's caption
        solve_time_scaling_growth=ccmpc_runs.growth_file(),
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
        summaries=sim_files(STAGE4_COMPARED, "summary"),
        trajectories=sim_files(STAGE4_COMPARED, "trajectory"),
    output:
        png=figure_report("simulation"),
        svg=ccmpc_runs.figure_file("simulation", "svg"),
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
        summaries=scenario_files("summary"),
        trajectories=scenario_files("trajectory"),
    output:
        png=figure_report("scenario"),
        svg=ccmpc_runs.scenario_figure_file("{scenario}", "svg"),
    params:
        code=CODE["plot_figures"],
        figure="scenario",
        scenario=lambda w: w.scenario,
        runs=lambda w: [r["base"] for r in scenario_runs(w)],
        context=STAGE4_CONTEXT,
    log:
        "logs/plot_scenario/{scenario}.log",
    benchmark:
        "benchmarks/plot_scenario/{scenario}.tsv"
    wildcard_constraints:
        scenario=ccmpc_runs.NAME_PATTERN,
    localrule: True  # not inherited from plot_simulation by `use rule`


rule plot_distance:
    input:
        summaries=sim_files(STAGE4_COMPARED, "summary"),
        trajectories=sim_files(STAGE4_COMPARED, "trajectory"),
    output:
        png=figure_report("distance"),
        svg=ccmpc_runs.figure_file("distance", "svg"),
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
        table=ccmpc_runs.table_file("sweep", "csv"),
    output:
        png=figure_report("sweep_heatmaps"),
        svg=ccmpc_runs.figure_file("sweep_heatmaps", "svg"),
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
        table=ccmpc_runs.table_file("solve_time_scaling", "csv"),
        growth=ccmpc_runs.growth_file(),  # not drawn: embedded in the report caption
    output:
        png=figure_report("solve_time_scaling"),
        svg=ccmpc_runs.figure_file("solve_time_scaling", "svg"),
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


# Equal effort / equal lookahead, and the sweep on each scenario, from their tables.
use rule plot_sweep as plot_equal_effort with:
    input:
        table=ccmpc_runs.table_file("equal_effort", "csv"),
    output:
        png=figure_report("equal_effort"),
        svg=ccmpc_runs.figure_file("equal_effort", "svg"),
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
        table=ccmpc_runs.table_file("scenario_sweep", "csv"),
    output:
        png=figure_report("scenario_sweep"),
        svg=ccmpc_runs.figure_file("scenario_sweep", "svg"),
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
        summaries=sim_files(SWEEP_RUN_IDS, "summary"),
        trajectories=sim_files(SWEEP_RUN_IDS, "trajectory"),
    output:
        figures=[report(ccmpc_runs.sweep_run_figure(p["id"]),
                        caption=f"../report/{ccmpc_specs.SWEEP_RUN_FIGURE.caption}",
                        category="3. Closed loop", subcategory="Sweep runs (figures)",
                        labels=ccmpc_specs.sweep_point_labels(p, config["sweep"]))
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
