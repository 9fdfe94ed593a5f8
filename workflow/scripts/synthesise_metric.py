"""Stage 1: synthesise one metric by SOS (min:sos) -> results/metrics/tau{tau}_beta{beta}.json.

Thin: parses the wildcards, builds the process from ``plant``, calls
:func:`ccmpc.synthesis.dccm.synthesise`, adds a certified metric's one-step model-error bound
(:func:`ccmpc.synthesis.model_error.model_error_bound`: the Euler model against the exact
flow) and writes the artifact atomically. Infeasible or failed
syntheses are artifacts with that status (the job succeeds); an invalid config (e.g. a non-Euler
plant model, which the SOS route cannot use) fails the job with a one-line error in the log.
"""

from ccmpc import jobserver

jobserver.delegate()  # run in a child of the run's job server, when there is one

import logging  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

from ccmpc import io  # noqa: E402
from ccmpc.processes import make_process  # noqa: E402
from ccmpc.status import ArtifactStatus  # noqa: E402
from ccmpc.synthesis import dccm as metrics  # noqa: E402
from ccmpc.synthesis import metric as metric_io  # noqa: E402
from ccmpc.synthesis.model_error import model_error_bound  # noqa: E402

smk = snakemake  # noqa: F821 - injected by Snakemake
io.remove_parts(smk.output)  # a killed run's temporary files of these outputs
logging.basicConfig(
    filename=smk.log[0],
    level=logging.INFO,
    filemode="w",
    format="%(asctime)s %(levelname)s %(message)s",
)
log = logging.getLogger("synthesise_metric")
t_start = time.perf_counter()

tau, beta = float(smk.wildcards.tau), float(smk.wildcards.beta)
plant, region, bounds = smk.params.plant, smk.params.region, smk.params.bounds
synthesis = dict(smk.params.synthesis)
try:
    process = make_process(plant["model"], plant["params"], plant.get("discretisation", "euler"),
                           module=plant.get("module"))  # the user's process module, if any
    doc = metrics.synthesise(
        process, tau, beta, region, synthesis, bounds=bounds, plant=plant, threads=int(smk.threads)
    )
except ValueError as err:  # invalid config (e.g. a non-Euler model): one line, no traceback
    log.error("%s", err)
    sys.exit(f"synthesise_metric: {err}")

me = dict(smk.params.model_error)
me.pop("recheck_samples", None)  # verification's
if doc["status"] == ArtifactStatus.OPTIMAL:
    model = make_process(plant["model"], plant["params"], "euler", plant.get("module"))
    exact = make_process(plant["model"], plant["params"], "exact", plant.get("module"))
    doc["model_error"] = model_error_bound(metric_io.Metric(doc, smk.output[0]), model, exact,
                                           region["x"], bounds["u"], **me)
    log.info("model error: Gamma_x max %.4g, Gamma_u max %s, disturbance gain %.4g (%.2fs)",
             doc["model_error"]["gamma_x_max"], doc["model_error"]["gamma_u_max"],
             doc["model_error"]["disturbance_gain"], doc["model_error"]["time_s"])
doc["code"] = smk.params.code  # the ccmpc modules that made it (ccmpc.study.provenance)
metrics.write(smk.output[0], doc)
sv, mg = doc["solver"], doc["margin"]
log.info(
    "tau=%g beta=%g status=%s (%s) solve=%.2fs wall=%.2fs iterations=%s margin imposed=%g "
    "certified=%s sampled=%s m_lo=%s m_hi=%s objective %s=%s gram=%s",
    tau,
    beta,
    doc["status"],
    doc["reason"],
    sv["solve_time_s"],
    sv["wall_time_s"],
    sv["iterations"],
    mg["imposed"],
    mg["certified"],
    mg["sampled_min_eig_Omega"],
    doc["m_lo"],
    doc["m_hi"],
    doc["objective"]["name"],
    doc["objective"]["value"],
    doc["problem_size"]["gram_sizes"],
)
log.info("wrote %s in %.2fs", smk.output[0], time.perf_counter() - t_start)
