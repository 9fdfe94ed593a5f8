# Profile for a SLURM cluster (snakemake-executor-plugin-slurm, pinned in pyproject.toml):
#   snakemake --profile profiles/slurm [--configfile config/quick.yaml ...]
# run from the checkout on a login node, on a file system the compute nodes share (see the
# README, "Running on a cluster"). The rules' own resources (threads, mem_mb, runtime: measured,
# see workflow/rules/*.smk) become each job's sbatch request; platform settings live here,
# never in the Snakefile. profiles/default/ (the workflow profile: cores, rerun-incomplete) is
# read too. Any key can be overridden on the command line, e.g. `--jobs 20` or
# `--default-resources slurm_partition=short`.

# Submit every non-local rule as a SLURM job through the plugin.
executor: slurm

# At most this many SLURM jobs queued or running at once (the tank study, config/config.yaml,
# has 66 cluster jobs and 7 local ones).
jobs: 100

# Applied to every job; a rule's own resources win for the keys it sets.
default-resources:
  # The partition the jobs go to: set your cluster's (`sinfo -s` lists them). The one-node test
  # cluster of tests/test_slurm.py has a partition of this name.
  slurm_partition: "batch"
  # Fallbacks for a rule without its own (every rule of this workflow declares both).
  mem_mb: 1000
  runtime: 15

# How job states are read. `squeue` works without the accounting database (slurmdbd), which
# `sacct` needs, as long as finished jobs stay visible to squeue for a while (slurm.conf
# MinJobAge, default 300 s): the plugin itself switches to `sacct` when MinJobAge is below
# three times the first interval below and sacct is installed.
slurm-status-command: squeue

# Seconds before the first status check and between checks (the plugin's default is 40 for
# both; it adds 10 s per check that finds no finished job, up to 180 s, and returns to this
# interval when one finishes). The study's jobs take seconds to minutes, so 40 s would
# dominate a small run.
slurm-init-seconds-before-status-checks: 5
seconds-between-status-checks: 5

# Seconds to wait for a finished job's outputs to appear on the login node (a shared file
# system such as NFS shows another node's writes with a delay).
latency-wait: 60

# Cores for the local rules (tabulate and the figures, seconds each), run on the login node.
local-cores: 2
