# Workflow profile for local runs. Snakemake reads profiles/default/ beside the Snakefile on
# every run, so plain `snakemake` uses it (`--workflow-profile none` turns it off); options on
# the command line win over it. It is also read under `--profile profiles/slurm`, so it holds
# only what suits every platform.
#
# cores: the machine this study was measured on has 2 (`make study` passes CORES, default 2).
# On a cluster (`--executor slurm`, which sets `jobs`) Snakemake does not limit the cluster
# jobs by it.
cores: 2
# Resume after an interruption (Ctrl-C, a killed or crashed run, a lost node): the outputs of
# jobs that were running are deleted and those jobs run again, instead of Snakemake stopping
# with "IncompleteFilesException". Every artifact is written to a temporary file and renamed,
# so a finished output is never partial.
rerun-incomplete: true
