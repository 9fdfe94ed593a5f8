"""Stage 2: verify one metric on the true model -> verification JSON, map PNG, per-pair CSV.

Thin: loads the stage-1 artifact (:func:`ccmpc.synthesis.metric.load`: its dimensions the
process's, its tau and beta the job's), builds the process from ``plant``, calls
:func:`ccmpc.verify.verify` and writes the outputs atomically. An uncertified metric (synthesis
status infeasible / solver_failed) is not verified: the JSON says ``not_verified`` with the
synthesis status, the CSV has only its header, the PNG says so in text; the job still succeeds.
A malformed artifact or config fails with one line naming it (:func:`ccmpc.io.one_line_errors`).
"""

from ccmpc import jobserver

jobserver.delegate()  # run in a child of the run's job server, when there is one

import os  # noqa: E402

# One job, one core (threads: 1): the linear algebra is on tiny matrices, where a threaded BLAS
# only adds overhead (3-5x slower eigh on a loaded machine). Snakemake's own setting wins.
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import logging  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import matplotlib  # noqa: E402

matplotlib.use("Agg")

import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from ccmpc import io, verify  # noqa: E402
from ccmpc.geodesic import DEFAULT_DEGREE, MultiStartDistance  # noqa: E402
from ccmpc.processes import make_process  # noqa: E402
from ccmpc.report import canvas as plots  # noqa: E402
from ccmpc.report import verification_figure as figure  # noqa: E402
from ccmpc.status import ArtifactStatus  # noqa: E402
from ccmpc.synthesis import metric as metric_io  # noqa: E402
from ccmpc.synthesis.model_error import bound_of  # noqa: E402
from ccmpc.verify.model_error import recheck  # noqa: E402

smk = snakemake  # noqa: F821 - injected by Snakemake
io.remove_parts(smk.output)  # a killed run's temporary files of these outputs
logging.basicConfig(filename=smk.log[0], level=logging.INFO, filemode="w",
                    format="%(asctime)s %(levelname)s %(message)s")
log = logging.getLogger("verify_metric")
t_start = time.perf_counter()

metric_path = Path(smk.input[0])
plant, region, bounds = smk.params.plant, smk.params.region, smk.params.bounds
tau, beta = float(smk.wildcards.tau), float(smk.wildcards.beta)
out_json, out_png, out_csv = smk.output.summary, smk.output.figure, smk.output.pairs
code = smk.params.code  # the ccmpc modules that made the outputs (ccmpc.study.provenance)


def load():
    """The settings, the process and the metric (checked against them), or one line."""
    settings = verify.Settings.from_config(smk.params.verification)
    process = make_process(plant["model"], plant["params"], plant.get("discretisation", "euler"),
                           plant.get("module"))  # the user's process module, if any
    metric = metric_io.load(metric_path, n=process.n, m=process.m, tau=tau, beta=beta)
    verify.check_grid_size(settings.grid, process.n, settings.lmi_inputs, process.m)
    bound = bound_of(metric)  # its stored model-error bound, checked against it (or None)
    samples = int(smk.params.model_error.get("recheck_samples", 0))
    if not (metric.certified and samples > 0):
        bound = None
    return settings, process, metric, bound, samples


def write_pairs(df: pd.DataFrame) -> None:
    io.write_atomic(out_csv, lambda tmp: df.to_csv(tmp, index=False))


def not_verified(process, metric, meta_metric, config_used, fig_meta) -> None:
    """The outputs of an uncertified metric: the JSON, an empty pair table, a text figure."""
    log.info("not verified: synthesis status %s (%s)", metric.status, metric.reason)
    summary = {"status": ArtifactStatus.NOT_VERIFIED, "tau": tau, "beta": beta,
               "metric": meta_metric, "synthesis_status": metric.status, "reason": metric.reason,
               "config": config_used, "code": code, "time_s": time.perf_counter() - t_start}
    write_pairs(pd.DataFrame(columns=verify.pair_columns(process.n, process.m)))
    plots.save_figure(figure.not_verified_figure(tau, beta, metric.status, metric.reason,
                                                 process.time_unit), out_png, fig_meta)
    io.write_json_atomic(out_json, summary)


def model_error_recheck(bound, metric, settings, process, samples) -> dict:
    """The bound against fresh plant samples (:func:`ccmpc.verify.model_error.recheck`)."""
    t_me = time.perf_counter()
    model = make_process(plant["model"], plant["params"], "euler", plant.get("module"))
    exact = make_process(plant["model"], plant["params"], "exact", plant.get("module"))
    out = recheck(
        bound, metric, model, exact, region["x"], bounds["u"], samples,
        np.random.default_rng(settings.seed + 1),
        MultiStartDistance(metric, process.n, DEFAULT_DEGREE, np.asarray(region["x"], float)))
    out["time_s"] = time.perf_counter() - t_me
    log.info("model-error bound on %d fresh plant samples: worst observed/bound %.4f, "
             "exceeded %d", out["checked"], out["worst_ratio"], out["exceeded"])
    return out


def main() -> None:
    settings, process, metric, bound, samples = load()
    config_used = {"plant": plant, "region": region, "bounds": bounds,
                   "verification": smk.params.verification, "settings": vars(settings)}
    meta_metric = {"file": metric_path.name, "status": metric.status,
                   "certified": bool(metric.certified), "margin": metric.margin,
                   "m_lo": metric.m_lo, "m_hi": metric.m_hi, "region": metric.region}
    fig_meta = plots.figure_metadata(f"verification tau={tau:g} beta={beta:g}",
                                     {**config_used, "code": code}, [str(metric_path)])
    if not metric.certified:
        not_verified(process, metric, meta_metric, config_used, fig_meta)
        return
    result = verify.verify(metric, process, region["x"], bounds["x"], bounds["u"], settings)
    lmi, feas = result["lmi"], result["feasibility"]
    summary = {"status": ArtifactStatus.COMPLETED, "tau": tau, "beta": beta, "metric": meta_metric,
               "discretisation": process.discretisation, "verdict": result["verdict"],
               "findings": result["findings"], "lmi": lmi.summary(),
               "feasibility": feas.summary(), "time_s": result["time_s"],
               **result["compiled"], "config": config_used, "code": code}
    log.info("tau=%g beta=%g: LMI min eig %.3g (fraction > 0: %.4f), feasible %.4f, worst "
             "margin %.3g, controller feasible %s, %.1f s", tau, beta, lmi.min_eig,
             lmi.fraction_pd, feas.fraction_feasible, feas.worst_margin,
             feas.controller.get("fraction_feasible"), result["time_s"]["total"])
    if bound is not None:
        summary["model_error"] = model_error_recheck(bound, metric, settings, process, samples)
    plots.save_figure(figure.verification_figure(lmi, feas, process, tau, beta), out_png,
                      fig_meta)
    summary["time_s"]["script"] = time.perf_counter() - t_start
    write_pairs(verify.pairs_frame(feas, process.n, process.m))
    io.write_json_atomic(out_json, summary)


with io.one_line_errors("verify_metric", log):
    main()
sys.exit(0)
