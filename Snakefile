# ccmpc: contraction-constrained multi-timescale MPC study. The workflow wires; ccmpc computes.
# Stages (one rule file each): 1 synthesis, 2 verification, 3 simulation, 4 tables/figures.
#
# A study is one config file: `snakemake --cores 2` runs config/config.yaml (the paper's coupled
# tanks), `snakemake --cores 2 --configfile config/cstr.yaml` the CSTR study. A --configfile
# *replaces* config/config.yaml (a study names every section it needs; schema defaults fill the
# rest); `--config key=value` still overrides on top. Each study writes under its own `workdir`.
import os
import sys

from snakemake.utils import validate

from ccmpc.study import config as ccmpc_config

DEFAULT_CONFIG = os.path.join(workflow.basedir, "config", "config.yaml")  # absolute: see workdir


configfile: DEFAULT_CONFIG


if workflow.overwrite_configfiles:
    config.clear()
    config.update(ccmpc_config.copy_tree(workflow.config_settings.overwrite_config))
    # the report lists the study's own config files, not the default they replaced
    workflow.configfiles[:] = [f for f in workflow.configfiles
                               if os.path.abspath(f) != DEFAULT_CONFIG]

try:
    config = ccmpc_config.validate(config)
except ccmpc_config.ConfigError as err:
    sys.stderr.write(f"{err}\n")
    sys.exit(1)

# The schema check again through Snakemake's own validator (the workflow convention); the
# library's validator above has already given any error its one-line form.
validate(config, "workflow/schemas/config.schema.yaml")

workdir: config["workdir"]


# `--report reports/report.html` is relative to the workdir too: each study has its own reports/
os.makedirs("reports", exist_ok=True)


report: "workflow/report/workflow.rst"

include: "workflow/rules/common.smk"
include: "workflow/rules/synthesis.smk"
include: "workflow/rules/verification.smk"
include: "workflow/rules/simulation.smk"
include: "workflow/rules/figures.smk"


rule all:
    input:
        METRIC_FILES,
        VERIFICATION_FILES,
        sim_files(RUN_IDS, "summary"),
        STAGE4_OUTPUTS,
    default_target: True
    localrule: True
