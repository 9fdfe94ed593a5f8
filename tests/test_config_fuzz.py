"""Bad input, generated: hypothesis mutates three shipped study configs (the coupled tanks,
``config/config.yaml``, the CSTR, ``config/cstr.yaml``, and the quadruple tank,
``config/quadtank.yaml``) and every mutated config goes
through a real ``snakemake -n``, its file JSON or YAML (:func:`_write_config`).

Each invalid config (wrong types, missing and unknown keys, out-of-range values, reversed
bounds, a region outside the bounds, ``x0`` or a target outside the bounds or not an
equilibrium, unsorted target times, empty lists, wrong lengths, NaN and infinity; see
:mod:`config_mutations`) must be rejected by the dry run with a non-zero exit, no traceback,
and exactly one error line, the last line of stderr, naming the field the mutation broke
(``config error: <field>: ...``). Each valid config drawn the same way (another beta, an
equilibrium target computed by the process, another ``x0``, other target times, other sweep
values, an optional section left out) must be accepted (exit 0).

Every config is first validated in-process through the Snakefile's own code path
(``ccmpc.study.config.copy_tree`` then ``ccmpc.study.config.validate``), so that hypothesis
shrinks a failure to its simplest form; then all of them run as ``snakemake -n --cores 1
--replace-workflow-config --configfile <file>`` by :mod:`dryrun_batch` (Snakemake's entry point
in one forked process per config, two at a time, in a scratch copy of the workflow). The flag
keeps each file a whole study: a mutation deleting ``plant.model`` would otherwise make it an
overlay of config/config.yaml (:mod:`ccmpc.study.overlay`).
"""

from __future__ import annotations

import collections
import copy
import json
import math
import shutil
import subprocess
import sys
import warnings
from pathlib import Path

import config_mutations as cm
import pytest
import yaml
from hypothesis import HealthCheck, given, settings

from ccmpc.study import config as cc

ROOT = Path(__file__).resolve().parent.parent
INVALID_EXAMPLES = 540  # hypothesis draws; at least MIN_INVALID distinct configs among them
MIN_INVALID = 500
VALID_EXAMPLES = 60  # all validated in-process; VALID_DRY_RUNS of them also by snakemake -n
VALID_DRY_RUNS = 10  # a valid config's dry run builds the whole DAG: about 2-6 s each
DRY_RUN_JOBS = 2
YAML_EVERY = 4  # every 4th invalid config (and every valid one) as YAML, the others as JSON


def _write_config(stem: Path, config: dict, yaml_file: bool) -> Path:
    """``config`` as ``<stem>.json`` or, with ``yaml_file`` or when JSON would not give back
    the same config (a key that is no string), ``<stem>.yaml``: Snakemake reads either kind
    of ``--configfile`` (JSON with Python's C parser, NaN and infinity included; YAML with
    its pure-Python one, about 30 ms more per dry run)."""
    if not yaml_file:
        try:
            text = json.dumps(config)
        except (TypeError, ValueError):  # a value JSON has no form for
            text = "null"
        if _same(json.loads(text), config):
            path = stem.with_suffix(".json")
            path.write_text(text)
            return path
    path = stem.with_suffix(".yaml")
    path.write_text(yaml.safe_dump(config, sort_keys=False))
    return path


def _same(a, b) -> bool:
    """Equal as configs: the same types, keys and values, NaN equal to NaN."""
    if type(a) is not type(b):
        return False
    if isinstance(a, dict):
        return list(a) == list(b) and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, list):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, float) and math.isnan(a):
        return math.isnan(b)
    return a == b


def _validate_in_process(mut: cm.Mutation) -> None:
    """The Snakefile's path: its config as plain dicts (``copy_tree``), then ``validate``."""
    cfg = cc.copy_tree(copy.deepcopy(mut.config))
    if mut.field is None:
        cc.validate(cfg)
        return
    with pytest.raises(cc.ConfigError) as info:
        cc.validate(cfg)
    assert info.value.field == mut.field, f"{mut.kind} ({mut.process}): {mut.what}: {info.value}"
    assert "\n" not in str(info.value)


def _draw(strategy, n: int, monkeypatch) -> list[cm.Mutation]:
    out: list[cm.Mutation] = []
    schema = cc.load_schema()
    monkeypatch.setattr(cc, "load_schema", lambda path=None: schema)  # read once, not per draw

    @settings(max_examples=n, derandomize=True, database=None, deadline=None,
              suppress_health_check=list(HealthCheck))
    @given(strategy)
    def draw(mut):
        _validate_in_process(mut)
        out.append(mut)

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        draw()
    monkeypatch.undo()
    # distinct configs only (hypothesis may draw one twice)
    seen, unique = set(), []
    for mut in out:
        key = yaml.safe_dump(mut.config, sort_keys=True)
        if key not in seen:
            seen.add(key)
            unique.append(mut)
    return unique


@pytest.fixture(scope="module")
def dry_runs(tmp_path_factory):
    """``(mutations, results)``: every generated config and its ``snakemake -n`` outcome."""
    work = tmp_path_factory.mktemp("dryrun")
    shutil.copy(ROOT / "Snakefile", work / "Snakefile")
    for folder in ("workflow", "config"):
        shutil.copytree(ROOT / folder, work / folder,
                        ignore=shutil.ignore_patterns("__pycache__"))
    (work / "reports").mkdir()
    mp = pytest.MonkeyPatch()
    valid = _draw(cm.valid(), VALID_EXAMPLES, mp)
    # a deterministic spread of the valid ones: alternating processes, in drawing order
    by_proc = {p: [m for m in valid if m.process == p] for p in cm.PROCESSES}
    pairs = zip(*by_proc.values(), strict=False)
    spread = [m for pair in pairs for m in pair][:VALID_DRY_RUNS]
    muts = _draw(cm.invalid(), INVALID_EXAMPLES, mp) + spread
    files = work / "configs"
    files.mkdir()
    paths = [str(_write_config(files / f"{i:04d}-{mut.kind}-{mut.process}", mut.config,
                               yaml_file=i % YAML_EVERY == 0 or mut.field is None))
             for i, mut in enumerate(muts)]
    proc = subprocess.run([sys.executable, str(ROOT / "tests" / "dryrun_batch.py"), str(work),
                           str(DRY_RUN_JOBS)], input=json.dumps(paths), capture_output=True,
                          text=True, timeout=1500)
    assert proc.returncode == 0, proc.stderr[-3000:]
    results = json.loads(proc.stdout)
    assert [r["path"] for r in results] == paths
    return muts, results, valid


def test_generated_invalid_configs_are_rejected_by_snakemake_in_one_line(dry_runs):
    muts, results, valid = dry_runs
    bad = []
    for mut, res in zip(muts, results, strict=True):
        if mut.field is None:
            continue
        out = res["stdout"] + res["stderr"]
        lines = [ln for ln in res["stderr"].splitlines() if ln.strip()]
        errors = [ln for ln in lines if "error" in ln.lower()]
        ok = (res["returncode"] != 0 and "Traceback" not in out and len(errors) == 1
              and lines[-1] == errors[0]
              and errors[0].startswith(f"config error: {mut.field}: "))
        if not ok:
            bad.append(f"{mut.kind} ({mut.process}) {mut.what}: expected {mut.field}, "
                       f"exit {res['returncode']}, stderr {res['stderr'][-400:]!r}")
    assert not bad, f"{len(bad)} not rejected as expected:\n" + "\n".join(bad[:20])


def test_generated_valid_configs_are_accepted_by_snakemake(dry_runs):
    muts, results, valid = dry_runs
    bad = [f"{m.kind} ({m.process}) {m.what}: exit {r['returncode']}: {r['stderr'][-600:]}"
           for m, r in zip(muts, results, strict=True)
           if m.field is None and (r["returncode"] != 0 or "Traceback" in r["stderr"])]
    assert not bad, "\n".join(bad[:10])
    assert sum(m.field is None for m in muts) == VALID_DRY_RUNS
    assert len(valid) >= VALID_EXAMPLES // 2  # all accepted in-process (see _draw)


def test_generated_configs_cover_every_kind_for_every_process(dry_runs):
    muts, results, valid = dry_runs
    invalid = [m for m in muts if m.field is not None]
    kinds = collections.Counter((m.kind, m.process) for m in invalid)
    kinds_valid = collections.Counter((m.kind, m.process) for m in valid)
    secs = {k: [r["seconds"] for m, r in zip(muts, results, strict=True)
                if (m.field is None) == k] for k in (False, True)}
    print(f"\ngenerated: {len(invalid)} invalid configs (distinct), all rejected in-process "
          f"and by snakemake -n (mean {sum(secs[False]) / len(secs[False]):.2f} s each); "
          f"{len(valid)} valid, all accepted in-process, {len(secs[True])} of them by "
          f"snakemake -n (mean {sum(secs[True]) / max(1, len(secs[True])):.2f} s each)")
    print("invalid by kind:", dict(sorted(kinds.items())))
    print("valid by kind:", dict(sorted(kinds_valid.items())))
    assert len(invalid) >= MIN_INVALID
    kinds_of_file = collections.Counter(Path(r["path"]).suffix for r in results)
    assert kinds_of_file[".yaml"] >= len(results) // YAML_EVERY and kinds_of_file[".json"] > 0
    for kind in cm.INVALID_KINDS:
        for proc in cm.PROCESSES:
            assert kinds[(kind, proc)] >= 3, (kind, proc, kinds[(kind, proc)])
    assert {p for _, p in kinds_valid} == set(cm.PROCESSES)
