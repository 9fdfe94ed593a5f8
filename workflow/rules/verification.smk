# Stage 2: sampling-based verification of each stage-1 metric on the true model
# (LMI (tractable_con), metric bounds, feasibility of (shrinking_Rdist) with u in U).


rule verify_metric:
    input:
        "results/metrics/tau{tau}_beta{beta}.json",
    output:
        summary="results/verification/tau{tau}_beta{beta}.json",
        figure=report(
            "results/verification/tau{tau}_beta{beta}.png",
            caption="../report/verification.rst",
            category="2. Verification",
            labels={"tau": "{tau}", "beta": "{beta}"},
        ),
        pairs="results/verification/tau{tau}_beta{beta}_pairs.csv",
    params:
        plant=config["plant"],
        region=config["region"],
        bounds=config["bounds"],
        verification=config["verification"],
    log:
        "logs/verify_metric/tau{tau}_beta{beta}.log",
    benchmark:
        "benchmarks/verify_metric/tau{tau}_beta{beta}.tsv"
    wildcard_constraints:
        tau=r"[0-9]+(\.[0-9]+)?(e-?[0-9]+)?",
        beta=r"[0-9]+(\.[0-9]+)?(e-?[0-9]+)?",
    threads: 1
    script:
        "../scripts/verify_metric.py"
