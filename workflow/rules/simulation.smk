# Stage 3: closed-loop MPC simulations (main run, baselines, sweep points, scaling runs, the base
# runs repeated on each named scenario: scenario-<id>/<base run> and scenario-<id>/sweep/<point>,
# and the robustness runs robust-<case>/<base run>: exact plant, disturbance, noise). A run's
# params are its config slice (ccmpc.study.runs.case_config), the scenario it simulates
# included. Run ids, paths and the input functions: common.smk.


# Resources, from benchmarks/simulate_closed_loop/**/*.tsv (max_rss, s) of the full tank and
# CSTR studies, two jobs at once on 2 cores, by the run's predicted decisions (the sum of its
# segments' N): up to 32 decisions 3.5-106 s (tanks: main 11.5 s, MPC(1) at k_hat = 31 51 s;
# CSTR: multi-k42 106 s, single-k32 92 s), 42-101 decisions 125-165 s (tanks single-k51 125 s,
# single-k101 165 s, about 5 min with earlier code; CSTR single-k42 162 s); max_rss 189-376 MB
# (the largest a CSTR sweep cell). One core each, mem_mb 1000, runtime 15 min up to 32
# decisions and 60 min above (at least 8 times the slowest measured run of each class). The
# priced and robustness runs, measured with four jobs' load on the 2 cores: up to
# 298 s (CSTR scenario-priced/baseline-single_timescale, 22 decisions), max_rss 227 MB.
SIMULATION_LONG_DECISIONS = 32


rule simulate_closed_loop:
    input:
        metrics=run_metric_files,
    output:
        summary=ccmpc_runs.sim_file("{run}", "summary"),
        trajectory=ccmpc_runs.sim_file("{run}", "trajectory"),
        recording=report(ccmpc_runs.sim_file("{run}", "recording"),
                         caption="../report/recording.rst",
                         category="3. Closed loop", subcategory="Recordings",
                         labels={"run": "{run}", "file": "recording"}),
        plan=ccmpc_runs.sim_file("{run}", "plan"),
    params:
        code=CODE["simulate_closed_loop"],
        case=run_case,
    log:
        "logs/simulate_closed_loop/{run}.log",
    benchmark:
        "benchmarks/simulate_closed_loop/{run}.tsv"
    wildcard_constraints:
        run=ccmpc_runs.RUN_ID_PATTERN,
    threads: 1
    resources:
        mem_mb=1000,
        runtime=lambda w: 15 if run_of(w).decisions <= SIMULATION_LONG_DECISIONS else 60,
    script:
        "../scripts/simulate_closed_loop.py"
