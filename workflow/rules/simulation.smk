# Stage 3: closed-loop MPC simulations (main run, baselines, sweep points, scaling runs, the base
# runs repeated on each named scenario: scenario-<id>/<base run> and scenario-<id>/sweep/<point>,
# and the robustness runs robust-<case>/<base run>: exact plant, disturbance, noise). A run's
# params are its config slice (ccmpc.config.case_config), the scenario it simulates included.

RUN_IDS = [r["id"] for r in ccmpc_config.runs(config)]


rule simulate_closed_loop:
    input:
        metrics=lambda w: ccmpc_config.run_metric_files(ccmpc_config.run_spec(config, w.run)),
    output:
        summary="results/sims/{run}/summary.json",
        trajectory="results/sims/{run}/trajectory.parquet",
        recording=report("results/sims/{run}/trajectory.rrd", caption="../report/recording.rst",
                         category="3. Closed loop", subcategory="Recordings",
                         labels={"run": "{run}", "file": "recording"}),
        plan="results/sims/{run}/plan.npz",
    params:
        case=lambda w: ccmpc_config.case_config(config, w.run),
    log:
        "logs/simulate_closed_loop/{run}.log",
    benchmark:
        "benchmarks/simulate_closed_loop/{run}.tsv"
    wildcard_constraints:
        run=r"main|baseline-[a-z_]+|(sweep|scaling)/[A-Za-z0-9_.\-]+"
        r"|scenario-[a-z][a-z0-9_]*/(main|baseline-[a-z_]+|sweep/[A-Za-z0-9_.\-]+)"
        r"|robust-[a-z][a-z0-9_]*/(main|baseline-[a-z_]+)",
    threads: 1
    script:
        "../scripts/simulate_closed_loop.py"
