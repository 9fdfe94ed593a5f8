"""The machinery of tests/test_artifact_fuzz.py: the real jobs of a study, each stage script run
in-process as Snakemake runs it, corruptions of artifact files, and digests of ``results/``.

Jobs: ``python tests/artifact_fuzz.py WORKDIR OUT [snakemake args]`` builds the study's DAG
through Snakemake's API (a child process: the API changes the working directory and writes
``.snakemake/``) and pickles, for each job of stages 2-4, the object Snakemake's own script
preamble pickles (:class:`snakemake.iocontainers.Snakemake`: the rule's input, output, params,
wildcards, log). :func:`run_job` runs the rule's script with it as the global ``snakemake``
(:func:`runpy.run_path`), in the study directory, catching its ``SystemExit``: milliseconds per
job instead of a Snakemake start-up.
"""

from __future__ import annotations

import copy
import hashlib
import io
import json
import logging
import os
import pickle
import random
import runpy
import subprocess
import sys
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

STAGE_RULES = {"verify_metric": 2, "simulate_closed_loop": 3, "tabulate": 4,
               "plot_simulation": 4, "plot_scenario": 4, "plot_distance": 4, "plot_sweep": 4,
               "plot_solve_time_scaling": 4, "plot_equal_effort": 4, "plot_scenario_sweep": 4,
               "plot_sweep_runs": 4}
"""The rules whose scripts read the artifacts of earlier stages, and their stage."""


# ---- the study's jobs ------------------------------------------------------------------------
@dataclass
class Job:
    """One job of the DAG: its rule, its script (absolute) and the ``snakemake`` object."""

    rule: str
    script: str
    smk: Any  # snakemake.iocontainers.Snakemake

    @property
    def outputs(self) -> list[str]:
        return [str(p) for p in self.smk.output]

    @property
    def log(self) -> str:
        return str(self.smk.log[0])


def _dump_jobs(work: Path, out: Path, args: list[str]) -> None:  # pragma: no cover - child
    from snakemake.api import SnakemakeApi
    from snakemake.iocontainers import Snakemake
    from snakemake.settings.types import (
        ConfigSettings,
        DAGSettings,
        OutputSettings,
        Quietness,
        ResourceSettings,
    )

    configfiles = [Path(a) for a in args]
    with SnakemakeApi(OutputSettings(quiet={Quietness.ALL})) as api:
        wf = api.workflow(resource_settings=ResourceSettings(cores=1),
                          config_settings=ConfigSettings(configfiles=configfiles),
                          snakefile=work / "Snakefile", workdir=work)
        wf.dag(DAGSettings())
        workflow = wf._workflow
        workflow._prepare_dag(forceall=False, ignore_incomplete=True, lock_warn_only=True,
                              nolock=True)
        workflow._build_dag()
        jobs = []
        for job in workflow.dag.jobs:
            if job.rule.name not in STAGE_RULES:
                continue
            script = (Path(job.rule.basedir) / job.rule.script).resolve()
            smk = Snakemake(job.input, job.output, job.params, job.wildcards, job.threads,
                            job.resources, job.log, workflow.config, job.rule.name, None,
                            str(script.parent))
            jobs.append((job.rule.name, str(script), smk))  # Job is __main__'s here
    out.write_bytes(pickle.dumps(jobs, protocol=4))


def study_jobs(work: Path, configfiles: Iterable[str]) -> list[Job]:
    """The stage 2-4 jobs of the study in ``work`` (a scratch copy: this writes ``.snakemake/``)."""
    out = work / ".fuzz_jobs.pickle"
    proc = subprocess.run([sys.executable, __file__, str(work), str(out), *configfiles],
                          capture_output=True, text=True, timeout=300, cwd=work,
                          stdin=subprocess.DEVNULL)
    if proc.returncode != 0:
        raise RuntimeError(f"building the DAG failed:\n{proc.stderr[-3000:]}")
    jobs = [Job(*job) for job in pickle.loads(out.read_bytes())]
    out.unlink()
    return jobs


def find_job(jobs: list[Job], rule: str, output: str | None = None) -> Job:
    """The job of ``rule`` (with ``output`` among its outputs, when given)."""
    found = [j for j in jobs if j.rule == rule and (output is None or output in j.outputs)]
    if len(found) != 1:
        raise LookupError(f"{len(found)} jobs of {rule} with output {output}")
    return found[0]


@dataclass
class Outcome:
    """How a job ended: ``exit`` (its ``SystemExit`` code: 0 or ``None`` a success, a string
    the line it printed) or ``error`` (an exception that escaped the script, with its
    traceback)."""

    exit: Any = None
    error: BaseException | None = None

    @property
    def succeeded(self) -> bool:
        return self.error is None and self.exit in (0, None)


def run_job(job: Job, work: Path) -> Outcome:
    """Run ``job``'s script in-process in ``work`` as Snakemake does (the ``snakemake`` global
    its preamble defines; ``__main__``), catching its exit. The root logger is emptied while it
    runs, so the script's ``logging.basicConfig`` writes the job's own log, as in its own
    process."""
    root = logging.getLogger()
    saved, level = root.handlers[:], root.level
    for handler in saved:
        root.removeHandler(handler)
    cwd = os.getcwd()
    os.chdir(work)
    try:
        runpy.run_path(job.script, init_globals={"snakemake": job.smk}, run_name="__main__")
        return Outcome()
    except SystemExit as exc:
        return Outcome(exit=exc.code)
    except Exception as exc:  # a traceback: what the fuzz test exists to catch
        return Outcome(error=exc)
    finally:
        os.chdir(cwd)
        for handler in root.handlers[:]:
            root.removeHandler(handler)
            handler.close()
        for handler in saved:
            root.addHandler(handler)
        root.setLevel(level)


# ---- digests of results/ ---------------------------------------------------------------------
class Digests:
    """SHA-256 of every file under a folder, cached by each file's ``(size, mtime_ns,
    ctime_ns, inode)``: a file whose status is unchanged has not been written (a write changes
    its mtime and ctime, a rename its inode), so only written files are hashed again."""

    def __init__(self, root: Path) -> None:
        self.root = root
        self._cache: dict[str, tuple[tuple, str]] = {}

    def __call__(self) -> dict[str, str]:
        out = {}
        for dirpath, _dirs, files in os.walk(self.root):
            for name in files:
                path = os.path.join(dirpath, name)
                st = os.lstat(path)
                key = (st.st_size, st.st_mtime_ns, st.st_ctime_ns, st.st_ino)
                rel = os.path.relpath(path, self.root)
                hit = self._cache.get(rel)
                if hit is None or hit[0] != key:
                    with open(path, "rb") as fh:
                        hit = (key, hashlib.file_digest(fh, "sha256").hexdigest())
                    self._cache[rel] = hit
                out[rel] = hit[1]
        return out


def full_digests(root: Path) -> dict[str, str]:
    """SHA-256 of every file under ``root`` (no cache)."""
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file() or p.is_symlink()}


# ---- corruptions -----------------------------------------------------------------------------
Corruption = Callable[[bytes, Path], bytes]
"""``(original bytes, study directory) -> corrupted bytes`` of one file."""


def empty(data: bytes, work: Path) -> bytes:
    return b""


def truncated(fraction: float) -> Corruption:
    """The first ``fraction`` of the file."""
    return lambda data, work: data[:int(len(data) * fraction)]


def chopped(k: int) -> Corruption:
    """The file without its last ``k`` bytes."""
    return lambda data, work: data[:-k]


def garbage(seed: int, size: int | None = None) -> Corruption:
    """Random bytes (the original's length unless ``size``), the same on every machine."""
    return lambda data, work: random.Random(seed).randbytes(size or len(data))


def replaced(old: bytes, new: bytes) -> Corruption:
    """The first ``old`` replaced by ``new`` (``old`` must occur)."""
    def corrupt(data: bytes, work: Path) -> bytes:
        assert old in data, old
        return data.replace(old, new, 1)
    return corrupt


def text(content: str) -> Corruption:
    return lambda data, work: content.encode()


def copied_from(other: str) -> Corruption:
    """Another file of the study (e.g. another run's summary) in this one's place."""
    return lambda data, work: (work / other).read_bytes()


def json_edit(edit: Callable[[Any], Any]) -> Corruption:
    """The JSON document edited by ``edit`` (which may change it in place or return a new
    one), written again (on one line: the C encoder, 10x faster than ``indent``);
    ``float('nan')`` becomes the literal ``NaN``."""
    def corrupt(data: bytes, work: Path) -> bytes:
        doc = json.loads(data)
        new = edit(doc)
        return (json.dumps(doc if new is None else new, allow_nan=True) + "\n").encode()
    return corrupt


def at(path: str, value: Any) -> Callable[[Any], None]:
    """A JSON edit: set the dotted ``path`` (list indices as numbers) to ``value``."""
    *head, last = _keys(path)

    def edit(doc: Any) -> None:
        for k in head:
            doc = doc[k]
        doc[last] = copy.deepcopy(value)
    return edit


def without(path: str) -> Callable[[Any], None]:
    """A JSON edit: delete the dotted ``path``."""
    *head, last = _keys(path)

    def edit(doc: Any) -> None:
        for k in head:
            doc = doc[k]
        del doc[last]
    return edit


def _keys(path: str) -> list[Any]:
    return [int(k) if k.lstrip("-").isdigit() else k for k in path.split(".")]


def parquet_edit(edit: Callable[[Any], Any]) -> Corruption:
    """The Parquet table (a DataFrame, its ``attrs`` kept) edited by ``edit`` and written
    again."""
    import pandas as pd

    def corrupt(data: bytes, work: Path) -> bytes:
        df = pd.read_parquet(io.BytesIO(data))
        new = edit(df)
        out = io.BytesIO()
        (df if new is None else new).to_parquet(out, index=False)
        return out.getvalue()
    return corrupt


def parquet_as_csv(data: bytes, work: Path) -> bytes:
    """The same table written as CSV text under the Parquet name."""
    import pandas as pd

    return pd.read_parquet(io.BytesIO(data)).to_csv(index=False).encode()


def csv_edit(edit: Callable[[list[str]], list[str]]) -> Corruption:
    """The CSV's lines (without their newlines) edited by ``edit``."""
    def corrupt(data: bytes, work: Path) -> bytes:
        lines = data.decode().splitlines()
        return ("\n".join(edit(lines)) + "\n").encode()
    return corrupt


def csv_cells(edit: Callable[[list[list[str]]], Any]) -> Corruption:
    """The CSV's rows of cells (header first) edited by ``edit``, written by the csv module."""
    import csv

    def corrupt(data: bytes, work: Path) -> bytes:
        rows = list(csv.reader(io.StringIO(data.decode())))
        new = edit(rows)
        out = io.StringIO()
        csv.writer(out, lineterminator="\n").writerows(rows if new is None else new)
        return out.getvalue().encode()
    return corrupt


def drop_column(name: str) -> Callable[[list[list[str]]], list[list[str]]]:
    def edit(rows):
        i = rows[0].index(name)
        return [r[:i] + r[i + 1:] for r in rows]
    return edit


def set_cell(column: str, row: int, value: str) -> Callable[[list[list[str]]], None]:
    def edit(rows):
        rows[row + 1][rows[0].index(column)] = value
    return edit


if __name__ == "__main__":  # pragma: no cover - the child of study_jobs
    _dump_jobs(Path(sys.argv[1]).resolve(), Path(sys.argv[2]), sys.argv[3:])
