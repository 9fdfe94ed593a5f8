# Stage 1: SOS synthesis of one discrete-time control contraction metric per (tau, beta):
# (tractable_con) certified by the sum-of-squares programme (min:sos). Each artifact is
# synthesised once and cached; infeasibility or a solver failure is a status in the JSON.


rule synthesise_metric:
    output:
        "results/metrics/tau{tau}_beta{beta}.json",
    params:
        plant=config["plant"],
        region=config["region"],
        bounds=config["bounds"],
        synthesis=config["synthesis"],
    log:
        "logs/synthesise_metric/tau{tau}_beta{beta}.log",
    benchmark:
        "benchmarks/synthesise_metric/tau{tau}_beta{beta}.tsv"
    wildcard_constraints:
        tau=r"[0-9]+(\.[0-9]+)?(e-?[0-9]+)?",
        beta=r"[0-9]+(\.[0-9]+)?(e-?[0-9]+)?",
    threads: 1
    script:
        "../scripts/synthesise_metric.py"
