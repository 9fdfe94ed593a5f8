# Stage 3: closed-loop MPC simulations (main run, baselines, sweep points, scaling runs, the base
# runs repeated on each named scenario: scenario-<id>/<base run> and scenario-<id>/sweep/<point>,
# and the robustness runs robust-<case>/<base run>: exact plant, disturbance, noise). A run's
# params are its config slice (ccmpc.study.runs.case_config), the scenario it simulates
# included. Run ids, paths and the input functions: common.smk.


# Resources by the run's predicted decisions (the sum of its segments' N): one core, mem_mb
# 1000, runtime 15 min up to SIMULATION_LONG_DECISIONS decisions and 60 min above, at least 8
# times the slowest run of each class in benchmarks/ (the measurements: docs/cluster.md).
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
