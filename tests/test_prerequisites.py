"""tests/conftest.py's suite-wide rules, run on a scratch copy of it: with ``CI=true`` a skip is
a failure (tests/prerequisites.py), and the suite's compiled-code cache is its own
``.cache/test-codegen`` under the repository, mode 0700, unless ``CCMPC_CACHE_DIR`` is set.
Also the Makefile's one line for a machine without Chromium and without root."""

import os
import shutil
import stat
import subprocess
import sys
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent

SAMPLE = '''
import os

import pytest
from prerequisites import require


def test_skips():
    pytest.skip("no widget")


def test_requires():
    require(False, "a widget", "apt-get install widget")


@pytest.mark.xfail(reason="known", strict=True)
def test_xfails():
    raise AssertionError


def test_cache_dir():
    print("CACHE", os.environ["CCMPC_CACHE_DIR"])
'''


@pytest.fixture(scope="module")
def repo(tmp_path_factory) -> Path:
    """A checkout's shape: the conftest and its helpers under ``tests/``, one sample test."""
    root = tmp_path_factory.mktemp("checkout")
    (root / "tests").mkdir()
    for name in ("conftest.py", "prerequisites.py", "study_copy.py", "snakemake_server.py"):
        shutil.copy(HERE / name, root / "tests" / name)
    (root / "tests" / "test_sample.py").write_text(SAMPLE)
    return root


def _pytest(repo: Path, **env: str) -> subprocess.CompletedProcess:
    base = {k: v for k, v in os.environ.items() if k not in ("CI", "CCMPC_CACHE_DIR")}
    return subprocess.run([sys.executable, "-m", "pytest", "-q", "-s", "-p", "no:xdist",
                           "-p", "no:cacheprovider", "-rfEsx", "tests/test_sample.py"],
                          cwd=repo, env={**base, **env}, capture_output=True, text=True,
                          timeout=120)


@pytest.fixture(scope="module")
def local(repo) -> subprocess.CompletedProcess:
    return _pytest(repo)


def test_a_skip_is_a_failure_in_ci_only(repo, local):
    assert local.returncode == 0, local.stdout[-2000:]
    assert "1 passed, 2 skipped, 1 xfailed" in local.stdout
    assert "a widget not available: apt-get install widget" in local.stdout
    mine = repo / "elsewhere"
    ci = _pytest(repo, CI="true", CCMPC_CACHE_DIR=str(mine))
    assert ci.returncode == 1, ci.stdout[-2000:]
    assert "2 failed, 1 passed, 1 xfailed" in ci.stdout  # an xfail is not a skip
    assert "CI=true: skipped, which CI counts as a failure: no widget" in ci.stdout
    assert "CI=true: a widget not available: apt-get install widget" in ci.stdout
    assert f"CACHE {mine}" in ci.stdout  # the user's own choice is kept


def test_the_suite_has_its_own_private_code_cache(repo, local):
    cache = repo / ".cache" / "test-codegen"
    assert f"CACHE {cache}" in local.stdout
    for folder in (cache, cache.parent):
        assert stat.S_IMODE(folder.stat().st_mode) == 0o700, folder


def test_make_says_in_one_line_how_to_get_the_browser_tests(tmp_path):
    """Without Chromium and without root ``make browser`` (a prerequisite of ``make test``)
    prints one line naming the way to get them and succeeds. The PATH holds only an ``id``
    that answers a non-root uid, so neither Chromium nor apt-get is found."""
    make = shutil.which("make")
    if make is None:
        pytest.skip("no make")  # a failure in CI (tests/conftest.py)
    (tmp_path / "id").write_text("#!/bin/sh\necho 1000\n")
    (tmp_path / "id").chmod(0o755)
    proc = subprocess.run([make, "-s", "-C", str(HERE.parent), "browser"],
                          env={"PATH": str(tmp_path), "HOME": str(tmp_path)},
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    assert len(lines) == 1 and "sudo make browser" in lines[0], proc.stdout
    assert "skipped" in lines[0] and not proc.stderr
