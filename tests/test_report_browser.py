"""The HTML report in a real headless browser (Chromium).

* ``test_stage4_report_renders``: builds a report itself: the stage-4 rules
  (workflow/rules/figures.smk, the real scripts and captions) on synthetic stage 1-3 artifacts
  in a temporary directory, then ``--report``; checks it in the browser, and checks that the
  check fails on a broken report.
* ``test_report_from_env`` (last: it may wait for the quick study another worker runs): the
  report of ``CCMPC_REPORT``, else the quick study's (tests/conftest.py's ``quick_study``),
  renders the quick config's tables and figures, the verification maps included.

Without Chromium they skip with a line saying how to get it (``sudo make browser``); with
``CI=true`` that is a failure (tests/prerequisites.py).
"""

import json
import os
import re
import shutil
from pathlib import Path

import pytest
import yaml
from prerequisites import BROWSER_HINT, require
from report_browser import (
    ROOT,
    SYNTHETIC_INFEASIBLE,
    _run_chromium,
    check_report_in_browser,
    find_chromium,
    synthetic_config,
    synthetic_raw_config,
    write_synthetic_study,
)
from study_copy import run_snakemake

pytestmark = pytest.mark.browser

MINI_SNAKEFILE = """\
# Stage 4 alone, on pre-made stage 1-3 artifacts (tests/test_report_browser.py).
from ccmpc.study import config as ccmpc_config

configfile: "config/test.yaml"
config = ccmpc_config.validate(config)

report: "workflow/report/workflow.rst"

include: "workflow/rules/common.smk"
include: "workflow/rules/figures.smk"


rule all:
    input:
        STAGE4_OUTPUTS,
"""


def _snakemake(repo: Path, *args: str) -> None:
    args = ("--cores", "2", "all", *args)
    res = run_snakemake(repo, *args, timeout=600)
    assert res.returncode == 0, f"snakemake {' '.join(args)} failed:\n{res.stdout[-3000:]}\n" \
                                f"{res.stderr[-5000:]}"


@pytest.fixture(scope="module")
def stage4_report(tmp_path_factory):
    require(find_chromium(), "chromium", BROWSER_HINT)
    repo = tmp_path_factory.mktemp("repo")
    for rel in ("workflow/rules/common.smk", "workflow/rules/figures.smk",
                "workflow/scripts/tabulate.py",
                "workflow/scripts/plot_figures.py"):
        (repo / rel).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(ROOT / rel, repo / rel)
    shutil.copytree(ROOT / "workflow" / "report", repo / "workflow" / "report")
    (repo / "config").mkdir()
    (repo / "config" / "test.yaml").write_text(yaml.safe_dump(synthetic_raw_config()))
    (repo / "Snakefile").write_text(MINI_SNAKEFILE)
    write_synthetic_study(repo, synthetic_config(), infeasible=SYNTHETIC_INFEASIBLE)
    _snakemake(repo)
    _snakemake(repo, "--report", "report.html")
    return repo, repo / "report.html"


def test_stage4_report_renders(stage4_report):
    repo, report = stage4_report
    # stage-4 items only: the verification maps come from stage 2, not run here
    check_report_in_browser(report, patterns=())
    # the sweep table in the report shows the infeasible points with their reason
    html = (repo / "results" / "tables" / "sweep.html").read_text(encoding="utf-8")
    assert html.count('class="not-run"') == 2 and "infeasible" in html
    # every stage-4 output exists, logs and benchmarks included
    for rule in ("tabulate", "plot_simulation", "plot_scenario", "plot_distance", "plot_sweep",
                 "plot_solve_time_scaling", "plot_sweep_runs"):
        assert list((repo / "logs" / rule).glob("*.log")), rule
        assert list((repo / "benchmarks" / rule).glob("*.tsv")), rule


def _broken(report: Path, tmp_path: Path, edit) -> Path:
    out = tmp_path / "broken.html"
    out.write_text(edit(report.read_text(encoding="utf-8")), encoding="utf-8")
    return out


def test_check_fails_when_a_figure_is_missing(stage4_report, tmp_path):
    _, report = stage4_report

    def drop_figure(text):
        m = re.search(r'(<script id="results">\s*var results = )(.*?)(;?\s*</script>)', text,
                      flags=re.S)
        results = json.loads(m.group(2))
        results = {k: v for k, v in results.items() if v["name"] != "distance.png"}
        return text[:m.start(2)] + json.dumps(results) + text[m.end(2):]

    with pytest.raises(AssertionError, match="distance.png"):
        check_report_in_browser(_broken(report, tmp_path, drop_figure), patterns=())


def test_check_fails_when_the_page_does_not_render(stage4_report, tmp_path):
    _, report = stage4_report

    def break_app(text):  # the app's entry point throws: nothing renders
        return text.replace("const root = ReactDOM.createRoot",
                            "throw new Error('broken'); const root = ReactDOM.createRoot", 1)

    with pytest.raises(AssertionError, match="did not mount|JavaScript errors|not shown"):
        check_report_in_browser(_broken(report, tmp_path, break_app), patterns=())


def test_check_fails_when_a_result_list_does_not_render(stage4_report, tmp_path):
    """The landing page's text names the tables and figures; a category whose result list does
    not render must still fail (the check reads the navigation pane's list, not the page)."""
    _, report = stage4_report

    def empty_lists(text):  # the app mounts, but every result list renders empty
        assert "this.getResultsTable(this.state.data)" in text
        return text.replace("this.getResultsTable(this.state.data)", "e('table', {})")

    broken = _broken(report, tmp_path, empty_lists)
    with pytest.raises(AssertionError, match="does not list"):
        check_report_in_browser(broken, patterns=())


def test_a_chromium_run_that_never_ends_is_killed_and_run_again(tmp_path):
    """A stand-in for Chromium whose first run never ends, with a helper holding its output
    pipe (as Chromium's renderer would): that run and its helper are killed, the second run's
    output is returned; a stand-in that never ends is an AssertionError naming both runs."""
    flag, pids = tmp_path / "ran", tmp_path / "pids"
    exe = tmp_path / "chromium"
    exe.write_text(f"""#!/bin/sh
if [ -e {flag} ]; then echo rendered; exit 0; fi
touch {flag}
sleep 300 & echo $! >> {pids}
echo $$ >> {pids}
sleep 300
""")
    exe.chmod(0o755)
    res = _run_chromium(str(exe), ["--dump-dom", "x"], timeout=2.0)
    assert res.returncode == 0 and res.stdout == "rendered\n"
    for pid in map(int, pids.read_text().split()):  # both killed (and reaped or init's)
        stat = Path(f"/proc/{pid}/stat")
        assert not stat.exists() or stat.read_text().rsplit(")", 1)[1].split()[0] == "Z"
    exe.write_text("#!/bin/sh\nexec sleep 300\n")
    with pytest.raises(AssertionError, match=r"chromium: 2 runs, each killed after 1 s"):
        _run_chromium(str(exe), ["--dump-dom", "x"], timeout=2.0)


@pytest.mark.e2e
def test_report_from_env(request):
    """The quick study's report (``CCMPC_REPORT`` if set, else the one tests/conftest.py's
    ``quick_study`` built) renders its tables and figures, the verification maps included."""
    require(find_chromium(), "chromium", BROWSER_HINT)
    path = os.environ.get("CCMPC_REPORT")
    report = Path(path) if path else request.getfixturevalue("quick_study") / "reports/report.html"
    check_report_in_browser(report)
