# ccmpc: contraction-constrained multi-timescale MPC study. The workflow wires; ccmpc computes.
# Stages (one rule file each): 1 synthesis, 2 verification, 3 simulation, 4 tables/figures.
#
# A study is config/config.yaml (the paper's coupled tanks) unless a --configfile names its own
# process: one rule (ccmpc/study/overlay.py) decides. A config file with `plant: {model: ...}` is a
# whole study and stands alone (config/cstr.yaml, config/quick.yaml; schema defaults fill the
# rest); any other file is an overlay laid over config/config.yaml (or over the study given before
# it), in order, mappings merged key by key and other values (lists too) replaced; `--config
# key=value` goes on top. `snakemake --configfile my.yaml` with `my.yaml` holding `mpc: {beta: 0.4}`
# runs the tank study with that change (and reruns only the jobs it changes). Each study writes
# under its own `workdir`, relative to this checkout and inside it (allow_external_workdir: true
# for one elsewhere). A relative `plant.module` (the user's process) is read from the directory
# of the config file that names it; the jobs see its absolute path.
import os
import sys

from snakemake.utils import validate

from ccmpc.study import config as ccmpc_config
from ccmpc.study import overlay as ccmpc_overlay

DEFAULT_CONFIG = os.path.join(workflow.basedir, "config", "config.yaml")  # absolute: see workdir

# No `configfile:` directive: the study's config is composed below from the same files (read by
# libyaml, once; the directive would have Snakemake parse config/config.yaml once more on every
# start, only for the result to be replaced).
try:  # composed here even without --configfile: every file's relative paths from its directory
    composed, used = ccmpc_overlay.compose(
        DEFAULT_CONFIG, workflow.overwrite_configfiles or [], workflow.config_settings.config,
        replace=workflow.config_settings.replace_workflow_config)
    config.clear()
    config.update(composed)
    workflow.configfiles[:] = used  # the report lists the files the study is made of
    config = ccmpc_config.validate(config)
    WORKDIR = ccmpc_config.workdir_path(config, workflow.basedir)
except ccmpc_config.ConfigError as err:
    sys.stderr.write(f"{err}\n")
    sys.exit(1)

# The schema check again through Snakemake's own validator (the workflow convention), against the
# package's schema (workflow/schemas/config.schema.yaml links to it); the library's validator
# above has already given any error its one-line form.
validate(config, str(ccmpc_config.SCHEMA_PATH))

workdir: WORKDIR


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
