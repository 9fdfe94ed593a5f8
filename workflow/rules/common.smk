# Targets and input functions of the rules. Every run id and path comes from the run registry
# (ccmpc.study.runs) and every stage-4 output from the output registry (ccmpc.report.specs):
# the rules name these, they never build or parse an id or a path themselves.
#
# Needs from the Snakefile: `config` (validated). Provides the names below.

import os

from ccmpc.report import specs as ccmpc_specs
from ccmpc import jobserver as ccmpc_jobserver
from ccmpc.study import provenance as ccmpc_provenance
from ccmpc.study import runs as ccmpc_runs

# The version of the code behind each artifact: per stage script, a hash of the ccmpc modules it
# imports (transitively). Each rule passes its script's hash as `params.code`, so a change in a
# module reruns exactly the jobs whose scripts use it (Snakemake's params rerun trigger), and each
# script records the hash in its artifacts' metadata.
# The stages that build the process from its code (PROCESS_STAGES) also hash the source files of
# a process outside ccmpc (plant.module, an entry point's package): editing the user's module
# reruns its synthesis, verification and simulation jobs; stage 4 follows from their outputs.
# Each file's imports are parsed once and kept in .snakemake/ccmpc/imports.json, keyed by its
# bytes: a later start parses only what changed (the hashes are always of the files as they are).
SCRIPTS_DIR = os.path.join(workflow.basedir, "workflow", "scripts")
with ccmpc_provenance.parse_cache(os.path.join(".snakemake", "ccmpc", "imports.json")):
    CODE = {name[:-3]: ccmpc_provenance.script_hash(os.path.join(SCRIPTS_DIR, name))
            for name in sorted(os.listdir(SCRIPTS_DIR)) if name.endswith(".py")}
PROCESS_STAGES = ("synthesise_metric", "verify_metric", "simulate_closed_loop")
PROCESS_SOURCES = ccmpc_provenance.process_sources(config)
CODE.update({name: ccmpc_provenance.with_sources(CODE[name], PROCESS_SOURCES)
             for name in PROCESS_STAGES if name in CODE})  # a workflow of stage 4 alone too

# Each job script's first statement hands the job to a server that imported what the scripts
# import once per run (ccmpc.jobserver): the job is a child forked from it instead of a
# fresh interpreter, about a second less per job; without the server (another node, a changed
# module, CCMPC_JOBSERVER=off) the job runs as a fresh process.
onstart:
    if workflow.is_main_process:
        ccmpc_jobserver.start([os.path.join(SCRIPTS_DIR, f"{name}.py") for name in CODE],
                              os.path.join(".snakemake", "ccmpc", "jobserver.log"))


RUNS = {spec.id: spec for spec in ccmpc_runs.runs(config)}
RUN_IDS = list(RUNS)
METRIC_PAIRS = ccmpc_runs.metric_pairs(config)
METRIC_FILES = [ccmpc_runs.metric_file(tau, beta) for tau, beta in METRIC_PAIRS]
VERIFICATION_FILES = [ccmpc_runs.verification_file(tau, beta) for tau, beta in METRIC_PAIRS]

STAGE4_CONTEXT = ccmpc_specs.study_context(config)
STAGE4_OUTPUTS = ccmpc_specs.stage4_outputs(config)
STAGE4_RESULTS = "4. Results"
STAGE4_COMPARED = ccmpc_runs.base_run_ids(config)  # main and the baselines: the paper's figure
STAGE4_SWEEP = ccmpc_runs.sweep_points(config)
SWEEP_RUN_IDS = [ccmpc_runs.compose_run_id("sweep", p["id"]) for p in STAGE4_SWEEP]


def sim_files(run_ids, what):
    """The `what` file (summary, trajectory, recording, plan) of each run."""
    return [ccmpc_runs.sim_file(rid, what) for rid in run_ids]


def run_of(wildcards):
    """The RunSpec of the job's `run` wildcard (a one-line error for an unknown run)."""
    spec = RUNS.get(wildcards.run)
    return spec if spec is not None else ccmpc_runs.run_spec(config, wildcards.run)


def run_metric_files(wildcards):
    """The metric artifacts the run needs, each once."""
    return run_of(wildcards).needed_metric_files


def run_case(wildcards):
    """The config slice of the run (its params)."""
    return ccmpc_runs.case_config(config, run_of(wildcards))


def scenario_runs(wildcards):
    """The runs of the named scenario `wildcards.scenario` drawn in its figure."""
    return ccmpc_specs.scenario_runs_of(STAGE4_CONTEXT, wildcards.scenario)


def scenario_files(what):
    """Input function: the `what` file of each run of the scenario figure's scenario."""
    return lambda wildcards: sim_files([r["run_id"] for r in scenario_runs(wildcards)], what)


def table_report(name, ext):
    """A stage-4 table's file (`ext`: csv or html) flagged for the report, with the label and
    caption of its spec."""
    spec = ccmpc_specs.TABLES[name]
    path = ccmpc_runs.table_file(name, ext)
    return report(path, caption=f"../report/{spec.caption}", category=STAGE4_RESULTS,
                  subcategory="Tables",
                  labels={"table": spec.label, "file": os.path.basename(path)})


def figure_report(name):
    """A stage-4 figure's PNG flagged for the report, with the label and caption of its spec;
    `scenario`: the figure of the named scenario in the `scenario` wildcard."""
    if name == "scenario":
        spec, path = ccmpc_specs.SCENARIO_FIGURE, ccmpc_runs.scenario_figure_file("{scenario}")
    else:
        spec, path = ccmpc_specs.FIGURES[name], ccmpc_runs.figure_file(name)
    return report(path, caption=f"../report/{spec.caption}", category=STAGE4_RESULTS,
                  subcategory="Figures",
                  labels={"figure": spec.label, "file": os.path.basename(path)})
