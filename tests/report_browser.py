"""Helpers for the stage-4 tests (importable: ``from report_browser import ...``).

* :func:`check_report_in_browser` opens a Snakemake HTML report in headless Chromium and checks
  that the tables and figures render (used by ``tests/test_report_browser.py`` and by the lead's
  end-to-end test on the quick-config report);
* :func:`write_synthetic_study` writes small, made-up artifacts of stages 1-3 (summaries,
  trajectories, metric and verification JSONs) so that the stage-4 code can be tested without
  running the solvers.

How the browser check decides that the report rendered
------------------------------------------------------
The report is a React single-page app whose results are a JSON blob rendered on navigation, so a
static parse is not enough. The check

1. parses the report file: the ``results`` and ``categories`` blobs must list every expected
   table and figure (by file name), each with a non-empty caption and a ``data:`` URI;
2. writes an instrumented copy that, once the app has mounted, (a) records any uncaught
   JavaScript error, (b) opens every category and subcategory as a user does (from the menu)
   and checks that each of its results appears in its rendered result list (the navigation
   pane's table, by file name or label; not anywhere on the page), (c) opens every expected
   result's info panel and checks that its caption is shown (tables: the caption's HTML
   ``<table>`` with the data rows), (d) shows every
   expected figure in the content pane and checks that the ``<img>`` decoded
   (``naturalWidth > 0``), and (e) checks that the workflow description (landing page) shows
   the study text and the headline Table I; it writes its findings as JSON into
   ``<pre id="ccmpc-check">``;
3. runs ``chromium --headless --dump-dom`` on that copy with a virtual-time budget, reads the
   JSON back and asserts on it; then takes a ``--screenshot`` of the main figure view and checks
   that the picture is not blank.
"""

from __future__ import annotations

import json
import math
import os
import re
import shutil
import signal
import subprocess
import tempfile
from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np
import pandas as pd

CHROMIUM_NAMES = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable")
CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu",
                  "--disable-background-networking", "--disable-dev-shm-usage",
                  "--no-first-run", "--no-default-browser-check", "--hide-scrollbars",
                  "--mute-audio"]

# What the quick config's report must show (file names of results flagged for the report).
EXPECTED_TABLES = ("computation_time.csv", "sweep.csv", "baselines.csv",
                   "solve_time_scaling.csv", "scenarios.csv")
EXPECTED_FIGURES = ("simulation.png", "distance.png", "sweep_heatmaps.png",
                    "solve_time_scaling.png", "scenario-falling.png")
# Figures of other stages that must be in the report too (regular expressions on file names).
EXPECTED_PATTERNS = (r"tau[0-9.]+_beta[0-9.]+\.png",)


def find_chromium() -> str | None:
    """Path of a Chromium binary (``$CHROMIUM`` first), or None."""
    env = os.environ.get("CHROMIUM")
    if env and shutil.which(env):
        return shutil.which(env)
    for name in CHROMIUM_NAMES:
        path = shutil.which(name)
        if path:
            return path
    return None


def _chromium_or_skip() -> str:
    """Chromium's path; skips the calling test without it (fails in CI: tests/prerequisites.py)."""
    from prerequisites import BROWSER_HINT, require

    exe = find_chromium()
    require(exe, "chromium", BROWSER_HINT)
    return exe


def _script_blob(text: str, blob_id: str) -> object:
    """The JSON value assigned in ``<script id="{blob_id}"> var x = {...}; </script>``."""
    m = re.search(rf'<script id="{blob_id}">\s*(?:var|let|const)\s+\w+\s*=\s*(.*?);?\s*</script>',
                  text, flags=re.S)
    if not m:
        raise AssertionError(f"report: no <script id={blob_id!r}> data blob")
    return json.loads(m.group(1))


# The instrumentation: runs after the app has mounted, walks the UI, reports as JSON.
_PROBE = r"""
<script id="ccmpc-probe-errors">
window.__ccmpcErrors = [];
window.addEventListener('error', function (ev) {
  window.__ccmpcErrors.push(String(ev.message || ev));
});
window.addEventListener('unhandledrejection', function (ev) {
  window.__ccmpcErrors.push('unhandled rejection: ' + String(ev.reason));
});
</script>
"""

_PROBE_RUN = r"""
<script id="ccmpc-probe-run">
(function () {
  const EXPECTED = __EXPECTED__;
  const sleep = (ms) => new Promise((r) => setTimeout(r, ms));
  const text = () => document.body.innerText || '';
  // the result list of a (sub)category is the navigation pane's table: looking only there, a
  // name that the landing page's text mentions cannot stand in for a list that did not render
  const listed = () => Array.from(document.querySelectorAll('nav table'))
                            .map((t) => t.innerText || '').join('\n');
  async function until(pred, ms) {
    for (let i = 0; i < ms / 25; i++) { if (pred()) return true; await sleep(25); }
    return !!pred();
  }
  async function probe() {
    const out = {errors: [], categories: {}, captions: {}, images: {}, landing: {}};
    const ok = await until(() => typeof app !== 'undefined' && app && app.setView, 5000);
    out.app_mounted = ok;
    if (!ok) return out;
    await sleep(100);
    const desc = document.querySelector('.prose') || document.body;
    out.landing = {text: (desc.innerText || '').slice(0, 4000),
                   tables: desc.querySelectorAll('table').length,
                   table_text: Array.from(desc.querySelectorAll('table'))
                                    .map((t) => t.innerText).join('\n').slice(0, 4000)};
    for (const cat of Object.keys(categories)) {
      const names = [];
      for (const sub of Object.keys(categories[cat])) {
        // as a user gets there: from the menu into the category (and from its folder list into
        // the subcategory); the report's result list keeps the rows it was built with when the
        // view is switched from one list to another directly
        app.setView({navbarMode: 'menu'});
        await sleep(60);
        app.showCategory(cat);
        await sleep(60);
        if (Object.keys(categories[cat]).length > 1) {
          app.setView({navbarMode: 'subcategory', category: cat, subcategory: sub});
          await sleep(60);
        }
        // the view renders asynchronously: wait (bounded) until every result of this
        // subcategory is in its list, by file name or by one of its labels (a labelled
        // result's row shows the labels)
        const keys = (r) => [r.name, ...Object.values(r.labels || {}).map(String)];
        const isShown = (r, t) => keys(r).some((k) => k && t.includes(k));
        await until(() => {
          const t = listed();
          return categories[cat][sub].every((p) => isShown(results[p], t));
        }, 3000);
        const t = listed();
        for (const p of categories[cat][sub]) {
          const r = results[p];
          const shown = isShown(r, t);
          names.push({path: p, name: r.name, shown: shown});
        }
      }
      out.categories[cat] = names;
    }
    for (const [path, r] of Object.entries(results)) {
      if (!EXPECTED.includes(r.name)) continue;
      app.showResultInfo(path);
      await until(() => text().includes('Description'), 1000);
      const items = Array.from(document.querySelectorAll('li.prose'));
      const cap = items.map((li) => li.innerText).join('\n');
      const tables = items.reduce((n, li) => n + li.querySelectorAll('table').length, 0);
      const rows = items.reduce((n, li) => n + li.querySelectorAll('tbody tr').length, 0);
      out.captions[r.name] = {path: path, shown: cap.length > 0, length: cap.length,
                              tables: tables, rows: rows, text: cap.slice(0, 600)};
      if (r.mime_type && r.mime_type.startsWith('image/')) {
        app.setView({content: 'img', contentPath: r.data_uri, resultPath: path});
        const find = () => Array.from(document.images)
                                .find((i) => i.getAttribute('src') === r.data_uri);
        const loaded = await until(() => {
          const img = find();
          return img && img.complete && img.naturalWidth > 0;
        }, 3000);
        const img = find();
        out.images[r.name] = {loaded: loaded, width: img ? img.naturalWidth : 0,
                              height: img ? img.naturalHeight : 0};
      }
    }
    return out;
  }
  window.addEventListener('load', function () {
    probe().catch((e) => ({fatal: String(e)})).then(function (out) {
      out.errors = (window.__ccmpcErrors || []).slice();
      const pre = document.createElement('pre');
      pre.id = 'ccmpc-check';
      pre.textContent = JSON.stringify(out);
      document.body.appendChild(pre);
      document.title = 'ccmpc-check-done';
    });
  });
})();
</script>
"""

_SHOW_FIGURE = r"""
<script id="ccmpc-show">
window.addEventListener('load', function () {
  const go = function () {
    if (typeof app === 'undefined' || !app) { setTimeout(go, 25); return; }
    const path = __PATH__;
    app.setView({navbarMode: 'resultinfo', content: 'img', contentPath: results[path].data_uri,
                 resultPath: path});
  };
  go();
});
</script>
"""


def _inject(page: str, snippet: str, head: bool = False) -> str:
    """Insert ``snippet`` after the first ``<head>`` or before the *last* ``</body>`` (the
    report's embedded JavaScript contains these strings too)."""
    if head:
        i = page.find("<head>")
        return page[:i + 6] + snippet + page[i + 6:] if i >= 0 else snippet + page
    i = page.rfind("</body>")
    return page[:i] + snippet + page[i:] if i >= 0 else page + snippet


def _kill_group(proc_pid: int) -> None:
    """SIGKILL the process group led by ``proc_pid`` (a process started in its own session)."""
    try:
        os.killpg(proc_pid, signal.SIGKILL)
    except ProcessLookupError:
        pass


def _run_chromium(exe: str, args: Sequence[str], timeout: float,
                  attempts: int = 2) -> subprocess.CompletedProcess:
    """``chromium --headless <args>`` with a fresh profile, at most ``timeout`` seconds in all.

    A run normally ends in 3-10 s (the virtual-time budget is virtual). Rarely, on a loaded
    machine, Chromium's virtual clock stalls and the process never ends (seen once in a full
    suite: 120 s and no output, where the same page took 4 s before and after). So a run that
    outlives its share of ``timeout`` is killed and started again, at most ``attempts`` times
    in all; what is checked is only the output of a run that ended. Every attempt timing out is
    an ``AssertionError`` naming them, not a ``TimeoutExpired`` traceback."""
    per_attempt = timeout / attempts
    for _ in range(attempts):
        with tempfile.TemporaryDirectory(prefix="ccmpc-chromium-") as profile:
            cmd = [exe, *CHROMIUM_FLAGS, f"--user-data-dir={profile}", *args]
            proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                    stdin=subprocess.DEVNULL, text=True, start_new_session=True)
            try:
                out, err = proc.communicate(timeout=per_attempt)
            except subprocess.TimeoutExpired:
                _kill_group(proc.pid)  # Chromium and its helpers
                proc.communicate()
                continue
            return subprocess.CompletedProcess(cmd, proc.returncode, out, err)
    raise AssertionError(f"chromium: {attempts} runs, each killed after {per_attempt:.0f} s "
                         f"without ending: {' '.join(args)}")


def _expected_names(text_results: dict, patterns: Iterable[str]) -> list[str]:
    names = [r["name"] for r in text_results.values()]
    found = []
    for pat in patterns:
        hits = [n for n in names if re.fullmatch(pat, n)]
        if not hits:
            raise AssertionError(f"report: no result matching {pat!r} (have {sorted(names)})")
        found += hits
    return found


def check_report_in_browser(report_html: Path, *, tables: Sequence[str] = EXPECTED_TABLES,
                            figures: Sequence[str] = EXPECTED_FIGURES,
                            patterns: Sequence[str] = EXPECTED_PATTERNS,
                            headline: str = "MPC(", timeout: float = 120.0) -> None:
    """Open ``report_html`` in headless Chromium and assert that it renders the tables and
    figures (see the module docstring); skipped without Chromium (:func:`_chromium_or_skip`)."""
    report_html = Path(report_html).resolve()
    if not report_html.is_file():
        raise AssertionError(f"{report_html}: no such report")
    exe = _chromium_or_skip()
    text = report_html.read_text(encoding="utf-8")

    # 1. static: every expected result is in the report, with a caption and embedded data
    results = _script_blob(text, "results")
    categories = _script_blob(text, "categories")
    by_name = {r["name"]: (path, r) for path, r in results.items()}
    html_tables = [Path(t).with_suffix(".html").name for t in tables]
    expected = (list(tables) + html_tables + list(figures)
                + _expected_names(results, patterns))
    missing = [n for n in expected if n not in by_name]
    assert not missing, f"report: results missing {missing}; has {sorted(by_name)}"
    listed = {p for cat in categories.values() for paths in cat.values() for p in paths}
    for name in expected:
        path, r = by_name[name]
        assert path in listed, f"report: {name} is in no category"
        assert r["caption"].strip(), f"report: {name} has no caption"
        assert str(r["data_uri"]).startswith("data:"), f"report: {name} is not embedded"

    with tempfile.TemporaryDirectory(prefix="ccmpc-report-check-") as tmp:
        tmp = Path(tmp)
        # 2.-3. dynamic: walk the app in the browser
        probe = _PROBE_RUN.replace("__EXPECTED__", json.dumps(expected))
        page = _inject(_inject(text, _PROBE, head=True), probe)
        probed = tmp / "probe.html"
        probed.write_text(page, encoding="utf-8")
        res = _run_chromium(exe, ["--virtual-time-budget=60000", "--window-size=1400,1000",
                                  "--dump-dom", probed.as_uri()], timeout)
        m = re.search(r'<pre id="ccmpc-check">(.*?)</pre>', res.stdout, flags=re.S)
        assert m, (f"chromium: the probe did not finish (exit {res.returncode});"
                   f" stderr: {res.stderr[-2000:]}")
        import html as _html

        out = json.loads(_html.unescape(m.group(1)))
        assert "fatal" not in out, f"browser probe failed: {out['fatal']}"
        assert out["app_mounted"], "report: the React app did not mount"
        assert not out["errors"], f"report: JavaScript errors {out['errors']}"
        landing = out["landing"]
        assert "contraction" in landing["text"].lower(), \
            f"report: the workflow description is not shown: {landing['text'][:300]!r}"
        assert landing["tables"] >= 1 and headline in landing["table_text"], \
            "report: the workflow description does not show the headline table"
        for cat, items in out["categories"].items():
            hidden = [i["name"] for i in items if not i["shown"]]
            assert not hidden, f"report: category {cat!r} does not list {hidden}"
        for name in expected:
            cap = out["captions"].get(name)
            assert cap and cap["shown"] and cap["length"] > 40, \
                f"report: the caption of {name} is not shown ({cap})"
        for name in tables:
            cap = out["captions"][name]
            assert cap["tables"] >= 1 and cap["rows"] >= 1, \
                f"report: the caption of {name} does not render the table ({cap})"
        for name in [n for n in expected if n.endswith((".png", ".svg"))]:
            img = out["images"].get(name)
            assert img and img["loaded"] and img["width"] > 100 and img["height"] > 100, \
                f"report: figure {name} did not render ({img})"

        # 3b. a screenshot of the main figure: the picture is not blank
        fig_path = by_name[figures[0]][0] if figures else None
        if fig_path is not None:
            shot_page = _inject(text, _SHOW_FIGURE.replace("__PATH__", json.dumps(fig_path)))
            shown = tmp / "show.html"
            shown.write_text(shot_page, encoding="utf-8")
            shot = tmp / "shot.png"
            _run_chromium(exe, ["--virtual-time-budget=20000", "--window-size=1400,1000",
                                f"--screenshot={shot}", shown.as_uri()], timeout)
            assert shot.is_file() and shot.stat().st_size > 10_000, "chromium: no screenshot"
            import matplotlib.image as mpimg

            pix = mpimg.imread(shot)[..., :3]
            rgb = (pix.reshape(-1, 3) * 255).astype(np.uint32)
            # the colours as one integer each: a 1-d unique (0.05 s, not 2 s for the rows)
            colours = len(np.unique(rgb[:, 0] << 16 | rgb[:, 1] << 8 | rgb[:, 2]))
            assert pix.std() > 0.05 and colours > 50, \
                f"report: the figure view looks blank (std {pix.std():.3f}, {colours} colours)"


# ----------------------------------------------------------------------------- synthetic data
ROOT = Path(__file__).resolve().parent.parent
# A small study for the stage-4 tests: the paper's plant and MPC (config/config.yaml) on a
# shorter scenario, a 2 x 2 x 2 sweep, two scaling runs and one named falling scenario for the
# main MPC and the single-timescale baseline; the tests make the metric
# (tau = 10, beta = 0.5) infeasible. Everything the tests rely on is set here, so edits of the
# shipped configs do not change it.
SYNTHETIC_INFEASIBLE = ((10.0, 0.5),)


SCALING_SERIES = {"k_hat": [6, 11, 21, 51, 101], "N_last": [1, 2, 5, 10],
                  "timescales": [[{"tau": 1.0, "N": 31}],
                                 [{"tau": 1.0, "N": 1}, {"tau": 10.0, "N": 3}],
                                 [{"tau": 1.0, "N": 1}, {"tau": 5.0, "N": 2},
                                  {"tau": 10.0, "N": 2}]]}
"""A scaling section with all three series (single, multi-timescale, p = 1, 2, 3 at k_hat 31)."""


def synthetic_raw_config() -> dict:
    """The raw (unvalidated) config of the synthetic study."""
    import yaml

    raw = yaml.safe_load((ROOT / "config" / "config.yaml").read_text())
    raw["scenario"] = {"x0": [1.0, 1.0], "t_end": 40.0,
                       "targets": [{"t": 0.0, "x": [2.5, 2.5]}, {"t": 20.0, "x": [5.0, 5.0]}]}
    raw["mpc"].update(beta=0.3, segments=[{"tau": 1.0, "N": 1}, {"tau": 10.0, "N": 3}])
    raw["plant"]["dt"] = 1.0
    raw["baselines"] = ["single_timescale", "unconstrained", "contraction_controller"]
    raw["robustness"] = {}  # the robustness tables have their own tests (test_economics)
    raw["sweep"] = {"beta": [0.3, 0.5], "N2": [1, 3], "tau2": [5.0, 10.0]}
    raw["scaling"] = {"k_hat": [6, 11]}
    raw["scenarios"] = {"falling": {"x0": [5.0, 5.0], "t_end": 30.0,
                                    "targets": [{"t": 0.0, "x": [4.0, 4.0]},
                                                {"t": 15.0, "x": [2.5, 2.5]}],
                                    "runs": ["main", "baseline-single_timescale"]}}
    return raw


def synthetic_config() -> dict:
    """The validated config of the synthetic study."""
    from ccmpc.study import config as cc

    return cc.validate(synthetic_raw_config())


def _trajectory(cfg: dict, gain: float, u_scale: float, solve_s: float, seed: int,
                scenario: dict | None = None) -> pd.DataFrame:
    """A made-up closed loop: levels approach each target geometrically (``scenario``: default
    the config's ``scenario``)."""

    from ccmpc import processes

    rng = np.random.default_rng(seed)
    proc = processes.process_from(cfg)
    scen = cfg["scenario"] if scenario is None else scenario
    dt = float(cfg["plant"]["dt"])
    steps = int(math.floor(scen["t_end"] / dt + 1e-9))
    times = [t["t"] for t in scen["targets"]]
    x = np.array(scen["x0"], float)
    rows, k0, d0, last = [], 0, None, -1
    for k in range(steps + 1):
        t = k * dt
        j = int(np.searchsorted(times, t + 1e-9, side="right") - 1)
        ref = np.array(scen["targets"][j]["x"], float)
        d = float(np.linalg.norm(x - ref))
        if j != last:
            k0, d0, last = k, d, j
        env = d0 * math.sqrt(1 - cfg["mpc"]["beta"]) ** (k - k0)
        u = math.nan if k == steps else float(np.clip(
            u_scale * proc.equilibrium_input(ref)[0] + 0.3 * (ref[0] - x[0]),
            *cfg["bounds"]["u"][0]))
        rows.append({"t": t, "x1": x[0], "x2": x[1], "ref_x1": ref[0], "ref_x2": ref[1],
                     "u": u, "status": "solved" if k < steps else "n/a",
                     "solve_time_s": solve_s * (1 + 0.2 * rng.random()) if k < steps else 0.0,
                     "iterations": 10, "distance": d, "envelope": env, "slack": 0.0,
                     "fallback": False, "target_index": j, "audit_distance": 1.01 * d})
        x = ref + (x - ref) * gain
    return pd.DataFrame(rows)


def _summary(run_id: str, spec: dict, case: dict, traj: pd.DataFrame) -> dict:
    applied = traj.iloc[:-1]
    st = applied["solve_time_s"].to_numpy()
    err = np.abs(applied[["x1", "x2"]].to_numpy() - applied[["ref_x1", "ref_x2"]].to_numpy())
    dt = float(case["plant"]["dt"])
    no_nlp = spec["controller"] == "contraction_controller"  # like ccmpc.simulation.audit.summarise
    return {"run_id": run_id, "controller": spec["controller"], "status": "completed",
            "config": case, "steps": len(applied),
            "solve_time_s": {"mean": float(st.mean()), "median": float(np.median(st)),
                             "p95": float(np.percentile(st, 95)), "max": float(st.max())},
            "solved_fraction": 0.0 if no_nlp else 1.0, "fallback_steps": 0, "relaxed_steps": 1,
            "status_counts": {"n/a" if no_nlp else "solved": len(applied)},
            "iae": float(err.sum() * dt),
            "iae_per_target": [], "control_energy": float((applied["u"] ** 2).sum() * dt),
            "all_targets_within_1pct": True,
            "audit": {"audit_fraction": 1.0, "worst_ratio": 0.8,
                      "required_ratio": math.sqrt(1 - spec["segments"][0]["beta"])},
            "audit_fraction": 1.0, "wall_time_s": 1.0,
            "plan_check": {"checked_steps": len(applied) - 2, "violating_steps": 1,
                           "violating_pairs": 2, "worst_ratio": 1.01},
            "plan_excess_max": 0.25}


def write_synthetic_study(root: Path, cfg: dict, infeasible: Iterable[tuple[float, float]] = ()
                          ) -> dict[str, list[str]]:
    """Write made-up stage 1-3 artifacts for every run of ``cfg`` under ``root``.

    ``infeasible`` lists ``(tau, beta)`` whose metric synthesis "failed": their metric has
    ``status: infeasible``, their verification ``not_verified``, and every run needing them is
    ``not_run`` with the reason, like the real pipeline. Returns the written paths by kind.
    """
    from ccmpc import io
    from ccmpc.study import runs as cr

    root = Path(root)
    bad = {(cr.fmt(t), cr.fmt(b)) for t, b in infeasible}
    written: dict[str, list[str]] = {"summaries": [], "trajectories": [], "metrics": [],
                                     "verifications": []}
    for tau, beta in cr.metric_pairs(cfg):
        key = (cr.fmt(tau), cr.fmt(beta))
        mpath = cr.metric_file(tau, beta)
        vpath = cr.verification_file(tau, beta)
        status = "infeasible" if key in bad else "optimal"
        io.write_json_atomic(root / mpath, {"status": status, "tau": tau, "beta": beta,
                                            "reason": "SOS program infeasible" if key in bad
                                            else None})
        ver = ({"status": "not_verified", "tau": tau, "beta": beta} if key in bad else
               {"status": "completed", "tau": tau, "beta": beta,
                "lmi": {"fraction_pd": 1.0},
                "feasibility": {"fraction_feasible": round(0.9 + 0.004 * tau, 6),
                                "controller": {"fraction_feasible": 0.5}}})
        io.write_json_atomic(root / vpath, ver)
        written["metrics"].append(mpath)
        written["verifications"].append(vpath)
    for i, run in enumerate(cr.runs(cfg)):
        rid, spec = run.id, run.as_dict()
        case = cr.case_config(cfg, rid)
        needs = {(cr.fmt(s["tau"]), cr.fmt(s["beta"])) for s in spec["segments"]}
        if needs & bad:
            names = ", ".join(f"tau{t}_beta{b}.json: infeasible" for t, b in sorted(needs & bad))
            summ = {"run_id": rid, "controller": spec["controller"], "status": "not_run",
                    "reason": f"no certified metric ({names})", "config": case,
                    "wall_time_s": 0.0}
            traj = pd.DataFrame(columns=_trajectory(cfg, 0.5, 1, 1e-3, 0).columns)
        else:
            k_hat = cr.predicted_steps(spec["segments"], float(cfg["plant"]["dt"]))
            n_vars = sum(s["N"] for s in spec["segments"])
            gain = {"contraction_controller": 0.85, "unconstrained": 0.6}.get(
                spec["controller"], 0.7 - 0.01 * (i % 5))
            traj = _trajectory(cfg, gain, 1.0 if spec["controller"] != "unconstrained"
                               else 0.97, 2e-3 * n_vars + 1e-4 * k_hat, seed=i,
                               scenario=case["scenario"])
            summ = _summary(rid, spec, case, traj)
        (root / run.path("trajectory")).parent.mkdir(parents=True, exist_ok=True)
        traj.to_parquet(root / run.path("trajectory"), index=False)
        io.write_json_atomic(root / run.path("summary"), summ)
        written["summaries"].append(run.path("summary"))
        written["trajectories"].append(run.path("trajectory"))
    return written


def build_synthetic_tables(root: Path) -> tuple[dict, object, dict, dict]:
    """Write a synthetic study under ``root`` and build its stage-4 tables:
    ``(cfg, ctx, built, paths)`` with ``paths`` the written artifacts by kind."""
    from ccmpc.report import specs, tables

    cfg = synthetic_config()
    written = write_synthetic_study(root, cfg, infeasible=SYNTHETIC_INFEASIBLE)
    paths = {k: [str(root / p) for p in v] for k, v in written.items()}
    ctx = specs.study_context(cfg)
    built = tables.build_all(ctx, paths["summaries"], paths["metrics"], paths["verifications"])
    return cfg, ctx, built, paths
