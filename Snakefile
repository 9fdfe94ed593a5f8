# ccmpc: contraction-constrained multi-timescale MPC study. The workflow wires; ccmpc computes.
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

rule all:
    input: []
