# Stage 2: sampling-based verification of each stage-1 metric on the true model
# (LMI (tractable_con), metric bounds, feasibility of (shrinking_Rdist) with u in U).
#
# Resources: one core (the script pins BLAS to one thread), mem_mb 500, runtime 10 min, from
# benchmarks/verify_metric/ (the measurements: docs/cluster.md).


rule verify_metric:
    input:
        ccmpc_runs.metric_file("{tau}", "{beta}"),
    output:
        summary=ccmpc_runs.verification_file("{tau}", "{beta}", "summary"),
        figure=report(
            ccmpc_runs.verification_file("{tau}", "{beta}", "figure"),
            caption="../report/verification.rst",
            category="2. Verification",
            labels={"tau": "{tau}", "beta": "{beta}"},
        ),
        pairs=ccmpc_runs.verification_file("{tau}", "{beta}", "pairs"),
    params:
        code=CODE["verify_metric"],
        plant=config["plant"],
        region=config["region"],
        bounds=config["bounds"],
        verification=config["verification"],
        model_error=config["model_error"],
    log:
        "logs/verify_metric/tau{tau}_beta{beta}.log",
    benchmark:
        "benchmarks/verify_metric/tau{tau}_beta{beta}.tsv"
    wildcard_constraints:
        tau=ccmpc_runs.NUMBER_PATTERN,
        beta=ccmpc_runs.NUMBER_PATTERN,
    threads: 1
    resources:
        mem_mb=500,
        runtime=10,
    script:
        "../scripts/verify_metric.py"
