# Stage 1: SOS synthesis of one discrete-time control contraction metric per (tau, beta):
# (tractable_con) certified by the sum-of-squares programme (min:sos), with the metric's
# certified one-step model-error bound (ccmpc.synthesis.model_error). Each artifact is
# synthesised once and cached; infeasibility or a solver failure is a status in the JSON.
# Resources: seconds per metric (about 25 s for tau = 20 at the fallback degree 4; measured
# in docs/cluster.md): one core, mem_mb 500, runtime 10 min.


rule synthesise_metric:
    output:
        ccmpc_runs.metric_file("{tau}", "{beta}"),
    params:
        code=CODE["synthesise_metric"],
        plant=config["plant"],
        region=config["region"],
        bounds=config["bounds"],
        synthesis=config["synthesis"],
        model_error=config["model_error"],
    log:
        "logs/synthesise_metric/tau{tau}_beta{beta}.log",
    benchmark:
        "benchmarks/synthesise_metric/tau{tau}_beta{beta}.tsv"
    wildcard_constraints:
        tau=ccmpc_runs.NUMBER_PATTERN,
        beta=ccmpc_runs.NUMBER_PATTERN,
    threads: 1
    resources:
        mem_mb=500,
        runtime=10,
    script:
        "../scripts/synthesise_metric.py"
