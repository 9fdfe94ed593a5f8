# ccmpc: contraction-constrained multi-timescale MPC study. The workflow wires; ccmpc computes.
# Stages (one rule file each): 1 synthesis, 2 verification, 3 simulation, 4 tables/figures.
import sys

from snakemake.utils import validate

from ccmpc import config as ccmpc_config

configfile: "config/config.yaml"


try:
    config = ccmpc_config.validate(config)
except ccmpc_config.ConfigError as err:
    sys.stderr.write(f"{err}\n")
    sys.exit(1)

# The schema check again through Snakemake's own validator (the workflow convention); the
# library's validator above has already given any error its one-line form.
validate(config, "workflow/schemas/config.schema.yaml")

report: "workflow/report/workflow.rst"

METRIC_PAIRS = ccmpc_config.metric_pairs(config)
METRIC_FILES = [ccmpc_config.metric_file(tau, beta) for tau, beta in METRIC_PAIRS]
VERIFICATION_FILES = [f.replace("results/metrics/", "results/verification/")
                      for f in METRIC_FILES]


include: "workflow/rules/synthesis.smk"
include: "workflow/rules/verification.smk"
include: "workflow/rules/simulation.smk"
include: "workflow/rules/figures.smk"


rule all:
    input:
        METRIC_FILES,
        VERIFICATION_FILES,
        expand("results/sims/{run}/summary.json", run=RUN_IDS),
        STAGE4_OUTPUTS,
    default_target: True
