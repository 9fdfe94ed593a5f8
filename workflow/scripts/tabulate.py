"""Stage 4: Table I, the sweep, the baselines and the solve-time scaling -> CSV + sidecar + HTML.

All logic is in :mod:`ccmpc.report.tables`; this script reads the job and writes atomically. A
bad input (a summary, metric or verification) stops the job with one line naming the file and
the field (:func:`ccmpc.io.one_line_errors`) before any table is written.
Column descriptions, headers and units come from the process in the context (``ctx["process"]``).
"""

from ccmpc import jobserver

jobserver.delegate()  # run in a child of the run's job server, when there is one

import logging  # noqa: E402
import sys  # noqa: E402

from ccmpc import io  # noqa: E402
from ccmpc.report import html, tables  # noqa: E402
from ccmpc.status import ArtifactStatus  # noqa: E402

smk = snakemake  # noqa: F821 - injected by Snakemake
io.remove_parts(smk.output)  # a killed run's temporary files of these outputs
logging.basicConfig(filename=smk.log[0], level=logging.INFO, filemode="w",
                    format="%(asctime)s %(levelname)s %(message)s")
log = logging.getLogger("tabulate")

ctx = smk.params.context
# the sidecars record the code version (ccmpc.study.provenance) beside the config slice
meta_ctx = {**ctx, "code": smk.params.code}
summaries, metrics, verifications = (list(smk.input.summaries), list(smk.input.metrics),
                                     list(smk.input.verifications))


def main() -> None:
    # every input is checked on load (ccmpc.report.summaries) before any table is written
    built = tables.build_all(ctx, summaries, metrics, verifications)
    sources = summaries + metrics + verifications
    for name, df in built.items():
        tables.write_table(df, smk.output[name], name=name, context=meta_ctx, sources=sources,
                           meta_path=smk.output[f"{name}_meta"],
                           html_path=smk.output[f"{name}_html"])
        not_done = (int((df["status"] != ArtifactStatus.COMPLETED).sum())
                    if "status" in df.columns else 0)
        log.info("%s: %d rows (%d not completed) -> %s", name, len(df), not_done,
                 smk.output[name])
    for path, text in ((smk.output.headline, html.headline_html(built, ctx)),
                       (smk.output.process, html.process_html(ctx))):
        io.write_atomic(path, lambda tmp, text=text: tmp.write_text(text, encoding="utf-8"))


with io.one_line_errors("tabulate", log):
    main()
sys.exit(0)
