"""Stage 3: one closed-loop run -> trajectory.parquet, summary.json, trajectory.rrd, plan.npz.

Each metric artifact is checked on load (:func:`ccmpc.synthesis.metric.load`): its dimensions
the plant's, its tau and beta those of the segments that use it. A bad artifact, config or
model-error bound stops the job with one line naming it (:func:`ccmpc.io.one_line_errors`)
before any output is written.
"""

from ccmpc import jobserver

jobserver.delegate()  # run in a child of the run's job server, when there is one

import json  # noqa: E402
import logging  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from ccmpc import io, processes  # noqa: E402
from ccmpc.report import recording as record  # noqa: E402
from ccmpc.simulation import case as simulation  # noqa: E402
from ccmpc.status import ArtifactStatus  # noqa: E402
from ccmpc.synthesis import metric  # noqa: E402
from ccmpc.synthesis.model_error import bound_of  # noqa: E402

smk = snakemake  # noqa: F821 - injected by Snakemake
io.remove_parts(smk.output)  # a killed run's temporary files of these outputs
logging.basicConfig(filename=smk.log[0], level=logging.INFO, filemode="w",
                    format="%(asctime)s %(levelname)s %(message)s")
log = logging.getLogger("simulate_closed_loop")
case = smk.params.case
spec = case["run"]
out_summary, out_traj, out_rrd, out_plan = (smk.output.summary, smk.output.trajectory,
                                            smk.output.recording, smk.output.plan)


def load_metrics(process) -> dict:
    """``{path: Metric}`` of the run's inputs, each checked against the segments using it."""
    wanted = {}  # path -> (tau, beta) of the segments that name it (a margin's metric_beta)
    for seg, path in zip(spec["segments"], spec["metric_files"], strict=True):
        wanted.setdefault(path, (seg["tau"], seg.get("metric_beta", seg["beta"])))
    loaded = {}
    for path in smk.input.metrics:
        tau, beta = wanted.get(path, (None, None))
        loaded[path] = metric.load(path, n=process.n, m=process.m, tau=tau, beta=beta)
        bound_of(loaded[path])  # a stored model-error bound is checked before the run starts
    return loaded


def simulate(process, loaded: dict) -> tuple:
    """``(summary, trajectory, plans)`` of the run (a ``not_run`` one without a certified
    metric)."""
    uncertified = [m for m in loaded.values() if not m.certified]
    if uncertified:
        reasons = "; ".join(f"{Path(p).name}: {m.status}" for p, m in loaded.items()
                            if not m.certified)
        log.info("not run: %s", reasons)
        summary = {"run_id": spec["id"], "controller": spec["controller"],
                   "status": ArtifactStatus.NOT_RUN,
                   "reason": f"no certified metric ({reasons})", "config": case}
        return summary, simulation.empty_trajectory(process.n, process.m), {}
    by_segment = [loaded[path] for path in spec["metric_files"]]
    result, stats = simulation.run_case(spec, case, by_segment)
    summary = {"run_id": spec["id"], "controller": spec["controller"],
               "status": ArtifactStatus.COMPLETED, "config": case,
               "metrics": {p: {"status": m.status, "margin": m.margin}
                           for p, m in loaded.items()},
               **stats}
    log.info("%s: median solve %.2f ms, solved %.3f, IAE %.2f, audit %s",
             spec["id"], 1e3 * stats["solve_time_s"]["median"], stats["solved_fraction"],
             stats["iae"], stats["audit_fraction"])
    return summary, result.trajectory, result.plans


def main() -> None:
    process = processes.process_from(case, "plant")
    loaded = load_metrics(process)
    t0 = time.perf_counter()
    summary, traj, plans = simulate(process, loaded)
    summary["wall_time_s"] = time.perf_counter() - t0
    summary["code"] = smk.params.code  # the ccmpc modules that made it (ccmpc.study.provenance)
    meta = {"run_id": spec["id"], "controller": spec["controller"],
            "process": process.describe(), "beta": spec["segments"][0]["beta"],
            "x_bounds": case["bounds"]["x"], "u_bounds": case["bounds"]["u"], "config": case}
    # every artifact carries the config that produced it: Parquet file metadata (pandas attrs)
    # and, in the NPZ, the JSON text as a uint8 array (no pickle needed to read it back)
    config_json = json.dumps(io.to_jsonable(case), sort_keys=True)
    traj.attrs["ccmpc_config"] = config_json
    traj.attrs["ccmpc_code"] = smk.params.code
    io.write_atomic(out_traj, lambda tmp: traj.to_parquet(tmp, index=False))
    io.write_npz_atomic(out_plan, **plans,
                        config_json=np.frombuffer(config_json.encode(), dtype=np.uint8),
                        code=np.frombuffer(smk.params.code.encode(), dtype=np.uint8))
    record.write_recording(out_rrd, traj, plans, meta)
    io.write_json_atomic(out_summary, summary)


with io.one_line_errors("simulate_closed_loop", log):
    main()
sys.exit(0)
