"""Run ``snakemake -n --cores 1 --replace-workflow-config --configfile <file>`` for many config
files, one process each (each file a whole study, never an overlay of config/config.yaml).

Usage: ``python tests/dryrun_batch.py WORKDIR JOBS < files.json > results.json``; ``files.json``
is a JSON list of config paths, the output a JSON list of ``{"path", "returncode", "stderr",
"stdout", "seconds"}`` in the same order.

Each config is a real Snakemake command line: a child process (``os.fork``) runs Snakemake's own
entry point, ``snakemake.cli.main(["-n", "--cores", "1", "--replace-workflow-config",
"--configfile", path])``, in ``WORKDIR``, with its stdout and stderr in files of their own and
its exit status as the return code. It parses the Snakefile, validates the config and, if that
passes, builds the dry-run DAG, exactly as the ``snakemake`` console script does. What is shared
is only the interpreter start, the module imports and the package's parsed schema (done once
here, before forking, about 2.5 s), which is what makes several hundred dry runs affordable in
the test suite. ``JOBS`` children run at once.
"""

from __future__ import annotations

import json
import os
import sys
import tempfile
import time

from snakemake_server import warm_provenance


def _child(path: str, out: str, err: str) -> None:  # pragma: no cover - runs in the child
    for fd_target, name in ((1, out), (2, err)):
        fd = os.open(name, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        os.dup2(fd, fd_target)
        os.close(fd)
    sys.stdout = os.fdopen(1, "w", closefd=False)
    sys.stderr = os.fdopen(2, "w", closefd=False)
    from snakemake.cli import main

    code = 0
    try:
        main(["-n", "--cores", "1", "--replace-workflow-config", "--configfile", path])
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
    except BaseException:  # an exception Snakemake itself did not handle: show it, as Python would
        import traceback

        traceback.print_exc()
        code = 1
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


def main() -> None:
    workdir, jobs = sys.argv[1], int(sys.argv[2])
    paths = json.load(sys.stdin)
    # the imports a snakemake command line makes, once (the children inherit them)
    import smart_open  # noqa: F401  (imported when Snakemake opens the Snakefile)
    import snakemake.api  # noqa: F401
    import snakemake.cli
    import snakemake.dag  # noqa: F401
    import snakemake.report  # noqa: F401
    import snakemake.workflow  # noqa: F401

    import ccmpc.report.tables  # noqa: F401  (the Snakefile's imports)
    import ccmpc.study.config  # noqa: F401
    import ccmpc.study.overlay  # noqa: F401
    import ccmpc.study.provenance  # noqa: F401

    snakemake.cli.get_argument_parser()  # loads the plugin registries
    warm_provenance()
    ccmpc.study.config.default_schema()  # read once, as by a process that validated before
    os.chdir(workdir)
    scratch = tempfile.mkdtemp(prefix="dryrun-")
    results: list[dict | None] = [None] * len(paths)
    running: dict[int, tuple[int, float]] = {}
    todo = list(range(len(paths)))

    def reap(block: bool) -> None:
        pid, status = os.waitpid(-1, 0 if block else os.WNOHANG)
        if pid == 0:
            return
        i, t0 = running.pop(pid)
        out, err = (os.path.join(scratch, f"{i}.{s}") for s in ("out", "err"))
        with open(out) as fo, open(err) as fe:
            results[i] = {"path": paths[i], "returncode": os.waitstatus_to_exitcode(status),
                          "stdout": fo.read(), "stderr": fe.read(),
                          "seconds": time.perf_counter() - t0}
        os.remove(out)
        os.remove(err)

    while todo or running:
        while todo and len(running) < jobs:
            i = todo.pop(0)
            out, err = (os.path.join(scratch, f"{i}.{s}") for s in ("out", "err"))
            sys.stdout.flush()
            sys.stderr.flush()
            t0 = time.perf_counter()
            pid = os.fork()
            if pid == 0:
                _child(paths[i], out, err)
            running[pid] = (i, t0)
        reap(block=True)
    os.rmdir(scratch)
    json.dump(results, sys.stdout)


if __name__ == "__main__":
    main()
