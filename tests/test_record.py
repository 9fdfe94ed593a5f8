"""Rerun recordings: written atomically, read back with ``rerun.chunk.RrdReader`` (rerun 0.41)."""

import os
import subprocess
import sys
import textwrap
import time
from collections import defaultdict
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import rerun as rr
import yaml
from rerun.chunk import RrdReader
from rerun_browser import QUADTANK_PLAN_T, blueprint_layout, outline, quadtank_run, view_by_name

from ccmpc.report import recording as record

ROOT = Path(__file__).resolve().parent.parent
PLAN_T = np.array([0.0, 1.0, 11.0, 21.0, 31.0])  # tau_1 = 1 s x 1, tau_2 = 10 s x 3
CONFIG = {"mpc": {"beta": 0.3, "segments": [{"tau": 1.0, "N": 1}, {"tau": 10.0, "N": 3}]},
          "bounds": {"x": [[0.0, 10.0], [0.0, 10.0]], "u": [[0.0, 10.0]]}}


def _run(n: int = 20, seed: int = 0) -> tuple[pd.DataFrame, dict, dict]:
    """A coupled-tank run laid out like the closed loop's (:mod:`ccmpc.simulation`): n steps
    with an input and a plan (levels approach 2.5 then 5 cm), then the final state (no input,
    no plan). Step 3 is an infeasible solve handled by the fallback, so its plan is NaN."""
    rng = np.random.default_rng(seed)
    t = np.arange(n + 1, dtype=float)
    ref = np.where(t < n / 2, 2.5, 5.0)
    x1 = ref - 1.5 * np.exp(-t / 8.0)
    x2 = ref - 1.0 * np.exp(-t / 6.0)
    u = 3.0 + 0.5 * np.sin(t)
    u[-1] = np.nan
    status = np.array(["solved"] * n + ["n/a"], dtype=object)
    status[3], status[5] = "infeasible", "acceptable"
    d = np.hypot(x1 - ref, x2 - ref)
    traj = pd.DataFrame({
        "t": t, "x1": x1, "x2": x2, "ref_x1": ref, "ref_x2": ref, "u": u, "status": status,
        "solve_time_s": 2e-3 + 1e-3 * rng.random(n + 1), "iterations": np.full(n + 1, 12),
        "distance": d, "envelope": d[0] * np.sqrt(0.7) ** t, "slack": np.zeros(n + 1),
        "fallback": status == "infeasible"})
    grow = 1.0 - np.exp(-PLAN_T / 10.0)
    plan_x = np.stack([np.column_stack([x1[k] + (ref[k] - x1[k]) * grow,
                                        x2[k] + (ref[k] - x2[k]) * grow]) for k in range(n)])
    plan_u = np.repeat(u[:n, None, None], 4, axis=1)
    plan_x[3], plan_u[3] = np.nan, np.nan
    plans = {"plan_t": PLAN_T, "plan_x": plan_x, "plan_u": plan_u}  # plan_x: (n, 5, 2)
    meta = {"run_id": f"main-{seed}", "controller": "ccmpc", "beta": 0.3,
            "x_bounds": [[0.0, 10.0], [0.0, 10.0]], "u_bounds": [[0.0, 10.0]], "config": CONFIG}
    return traj, plans, meta


def _read(path: Path) -> tuple[RrdReader, dict[str, list]]:
    """Entity path -> record batches of the recording (``store()`` needs the RRD footer)."""
    reader = RrdReader(path)
    chunks: dict[str, list] = defaultdict(list)
    for chunk in reader.store().stream():
        chunks[chunk.entity_path.lstrip("/")].append(chunk.to_record_batch().to_pydict())
    return reader, chunks


def _temporal(chunks: dict, entity: str, component: str) -> tuple[np.ndarray, list]:
    """(time in s, values) of one temporal component, sorted by time."""
    times, values = [], []
    for batch in chunks[entity]:
        if "time" in batch and component in batch:
            times += [v.value / 1e9 for v in batch["time"]]
            values += batch[component]
    order = np.argsort(times)
    return np.asarray(times)[order], [values[i] for i in order]


def test_recording_round_trips(tmp_path):
    traj, plans, meta = _run()
    path = tmp_path / "trajectory.rrd"
    record.write_recording(path, traj, plans, meta)

    reader, chunks = _read(path)
    (rec,) = reader.recordings()
    assert (rec.application_id, rec.recording_id) == ("ccmpc", meta["run_id"])
    for entity in ("states/x1", "states/x2", "states/ref_x1", "states/ref_x2", "input/u",
                   "input/u_min", "input/u_max", "distance/d", "distance/envelope",
                   "distance/log10_d", "distance/log10_envelope", "solver/solve_time_ms",
                   "solver/iterations", "solver/slack", "solver/status", "plan/x1", "plan/x2",
                   "plan/u", "config"):
        assert entity in chunks, entity

    t, x1 = _temporal(chunks, "states/x1", "Scalars:scalars")
    assert len(t) == len(traj)
    np.testing.assert_allclose(t, traj["t"])
    np.testing.assert_allclose([v[0] for v in x1], traj["x1"])
    _, u_max = _temporal(chunks, "input/u_max", "Scalars:scalars")
    assert {v[0] for v in u_max} == {10.0}
    _, log_d = _temporal(chunks, "distance/log10_d", "Scalars:scalars")
    np.testing.assert_allclose([v[0] for v in log_d], np.log10(traj["distance"]))
    ts, ms = _temporal(chunks, "solver/solve_time_ms", "Scalars:scalars")
    np.testing.assert_allclose([v[0] for v in ms], 1e3 * traj["solve_time_s"][:-1])
    assert ts[-1] == traj["t"].iloc[-2]  # the final state has no input, hence no solve

    _, status = _temporal(chunks, "solver/status", "TextLog:text")
    assert len(status) == len(traj) - 1
    assert "infeasible" in status[3][0] and "fallback" in status[3][0]
    _, levels = _temporal(chunks, "solver/status", "TextLog:level")
    assert levels[3] == ["ERROR"] and levels[5] == ["WARN"] and levels[0] == ["INFO"]

    # The non-uniform plan: one strip per step through (time ahead, predicted level);
    # the fallback step (NaN plan) and the final state have none.
    tp, strips = _temporal(chunks, "plan/x1", "LineStrips2D:strips")
    np.testing.assert_allclose(tp, np.delete(traj["t"].to_numpy()[:-1], 3))
    np.testing.assert_allclose(strips[6][0], np.column_stack([PLAN_T, plans["plan_x"][7, :, 0]]),
                               rtol=1e-6)
    tn, nodes = _temporal(chunks, "plan/x2", "Points2D:positions")
    assert tn[6] == 7.0
    np.testing.assert_allclose(np.asarray(nodes[6])[:, 1], plans["plan_x"][7, :, 1], rtol=1e-6)
    tu, _ = _temporal(chunks, "plan/u", "LineStrips2D:strips")
    np.testing.assert_allclose(tu, tp)

    # The config document carries the values that produced the recording.
    (doc,) = chunks["config"]
    text = doc["TextDocument:text"][0][0]
    block = text.split("## Config")[1].split("```yaml\n")[1].split("```")[0]
    assert yaml.safe_load(block) == CONFIG

    # The blueprint is stored in the same file and lays out the expected views.
    (blueprint,) = reader.blueprints()
    assert blueprint.application_id == "ccmpc"
    classes = set()
    for chunk in reader.stream(store=blueprint):
        batch = chunk.to_record_batch().to_pydict()
        for value in batch.get("ViewBlueprint:class_identifier", []):
            classes.update(value)
    assert {"TimeSeries", "2D", "TextDocument", "TextLog"} <= classes


def test_empty_plans_and_nan_distance(tmp_path):
    traj, _, meta = _run(12)
    traj["distance"] = np.nan
    traj["envelope"] = np.nan
    traj["status"] = "n/a"
    traj["iterations"] = pd.array([pd.NA] * len(traj), dtype="Int64")
    path = tmp_path / "baseline.rrd"
    record.write_recording(path, traj, {}, {**meta, "beta": None})

    _, chunks = _read(path)
    assert not any(e.startswith(("plan/", "distance/")) for e in chunks)
    assert "solver/iterations" not in chunks
    t, _ = _temporal(chunks, "states/x2", "Scalars:scalars")
    assert len(t) == len(traj) == 13


def test_zero_steps(tmp_path):
    traj, _, meta = _run(6)
    path = tmp_path / "not_run.rrd"
    record.write_recording(path, traj.iloc[:0], {}, meta)
    _, chunks = _read(path)
    assert "config" in chunks and "states/x1" not in chunks


def test_write_is_atomic(tmp_path, monkeypatch):
    traj, plans, meta = _run()
    path = tmp_path / "trajectory.rrd"
    record.write_recording(path, traj, plans, meta)
    assert os.listdir(tmp_path) == [path.name]
    before = path.read_bytes()

    def broken(*args, **kwargs):
        raise RuntimeError("disk on fire")

    monkeypatch.setattr(rr.RecordingStream, "send_columns", broken)
    with pytest.raises(RuntimeError, match="disk on fire"):
        record.write_recording(path, traj, plans, meta)
    assert os.listdir(tmp_path) == [path.name]  # no temp file left behind
    assert path.read_bytes() == before  # the old recording is untouched

    fresh = tmp_path / "fresh.rrd"
    with pytest.raises(RuntimeError):
        record.write_recording(fresh, traj, plans, meta)
    assert not fresh.exists()


def test_bad_input_fails_before_writing(tmp_path):
    traj, plans, meta = _run()
    with pytest.raises(ValueError, match="slack"):
        record.write_recording(tmp_path / "a.rrd", traj.drop(columns="slack"), plans, meta)
    with pytest.raises(ValueError, match="plan_x"):
        record.write_recording(tmp_path / "b.rrd", traj, {**plans, "plan_x": plans["plan_x"][1:]},
                               meta)
    assert os.listdir(tmp_path) == []


def test_two_recordings_in_one_process(tmp_path):
    (ta, pa, ma), (tb, pb, mb) = _run(20, seed=1), _run(30, seed=2)
    tb["x1"] += 1.0
    record.write_recording(tmp_path / "a.rrd", ta, pa, ma)
    record.write_recording(tmp_path / "b.rrd", tb, pb, mb)
    for path, traj, meta in ((tmp_path / "a.rrd", ta, ma), (tmp_path / "b.rrd", tb, mb)):
        reader, chunks = _read(path)
        assert [r.recording_id for r in reader.recordings()] == [meta["run_id"]]
        _, x1 = _temporal(chunks, "states/x1", "Scalars:scalars")
        np.testing.assert_allclose([v[0] for v in x1], traj["x1"])


def test_120_steps_is_fast(tmp_path):
    traj, plans, meta = _run(120)
    record.write_recording(tmp_path / "warm.rrd", traj, plans, meta)
    best = np.inf
    for _ in range(2):
        start = time.perf_counter()
        record.write_recording(tmp_path / "main.rrd", traj, plans, meta)
        best = min(best, time.perf_counter() - start)
    assert best < 1.0


def test_no_analytics_no_viewer(tmp_path):
    """A fresh HOME stays empty: the SDK never initialised its analytics (nor a viewer)."""
    home = tmp_path / "home"
    home.mkdir()
    env = {k: v for k, v in os.environ.items()
           if not k.startswith(("XDG_", "RERUN", "FORCE_RERUN")) and k != "CI"}
    env["HOME"] = str(home)
    script = textwrap.dedent(f"""
        import sys
        import numpy as np
        import pandas as pd
        sys.path.insert(0, {str(ROOT)!r})
        from ccmpc.report import recording as record
        n = 5
        traj = pd.DataFrame({{c: np.ones(n) for c in record.REQUIRED_COLUMNS}})
        traj["t"], traj["status"], traj["fallback"] = np.arange(n, dtype=float), "solved", False
        plans = {{"plan_t": np.arange(3.0), "plan_x": np.ones((n, 3, 2)),
                  "plan_u": np.ones((n, 2, 1))}}
        meta = {{"run_id": "r", "x_bounds": [[0, 10], [0, 10]], "u_bounds": [[0, 10]]}}
        record.write_recording({str(tmp_path / "r.rrd")!r}, traj, plans, meta)
    """)
    out = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True,
                         text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert (tmp_path / "r.rrd").stat().st_size > 0
    assert list(home.rglob("*")) == []  # no ~/.config/rerun/analytics.json, no data dir
    assert "usage data" not in out.stderr  # the analytics first-run disclaimer


# ----------------------------------------------------------------------------- other processes
CSTR = {"model": "cstr", "n": 2, "m": 1,
        "states": [{"name": "c_A", "label": "concentration of A", "unit": "mol/L"},
                   {"name": "T", "label": "reactor temperature", "unit": "K"}],
        "inputs": [{"name": "T_c", "label": "coolant temperature", "unit": "K"}],
        "time_unit": "min"}


def _cstr_run(n: int = 12) -> tuple[pd.DataFrame, dict, dict]:
    """A CSTR-like run in minutes: c_A [mol/L] and T [K] approach (0.5, 350), T_c near 300 K."""
    traj, plans, meta = _run(n)
    t = traj["t"].to_numpy()
    traj["x1"] = 0.5 + 0.4 * np.exp(-t / 4.0)
    traj["x2"] = 350.0 - 28.0 * np.exp(-t / 4.0)
    traj["ref_x1"], traj["ref_x2"] = 0.5, 350.0
    traj["u"] = 300.0 + 5.0 * np.exp(-t / 4.0)
    traj.loc[len(traj) - 1, "u"] = np.nan
    plan_x = np.stack([np.column_stack([np.full(5, traj["x1"][k]), np.full(5, traj["x2"][k])])
                       for k in range(n)])
    plans = {"plan_t": PLAN_T, "plan_x": plan_x, "plan_u": np.full((n, 4), 300.0)}
    meta = {**meta, "run_id": "cstr-main", "x_bounds": [[0.05, 0.95], [310.0, 390.0]],
            "u_bounds": [[280.0, 320.0]], "process": CSTR}
    return traj, plans, meta


def _blueprint_names(reader: RrdReader) -> set[str]:
    (blueprint,) = reader.blueprints()
    names = set()
    for chunk in reader.stream(store=blueprint):
        for value in chunk.to_record_batch().to_pydict().get("ViewBlueprint:display_name", []):
            names.update(value)
    return names


def _static(chunks: dict, entity: str, component: str) -> list:
    return [v for b in chunks[entity] if component in b for v in b[component]]


def test_cstr_recording_takes_names_units_and_time_from_the_process(tmp_path):
    traj, plans, meta = _cstr_run()
    path = tmp_path / "cstr.rrd"
    record.write_recording(path, traj, plans, meta)
    reader, chunks = _read(path)
    assert _static(chunks, "states/x1", "SeriesLines:names") == [["c_A [mol/L]"]]
    assert _static(chunks, "states/ref_x2", "SeriesLines:names") == [["T* [K]"]]
    assert _static(chunks, "input/u", "SeriesLines:names") == [["T_c [K]"]]
    t, _ = _temporal(chunks, "states/x1", "Scalars:scalars")
    np.testing.assert_allclose(t, 60.0 * traj["t"])  # minutes on a duration timeline
    _, status = _temporal(chunks, "solver/status", "TextLog:text")
    assert status[2][0].startswith("k=2 t=2 min:")
    # c_A and T have different units: one plan view (and guides) per state
    (g1,) = _static(chunks, "plan/guides_x1", "LineStrips2D:labels")
    (g2,) = _static(chunks, "plan/guides_x2", "LineStrips2D:labels")
    assert g1[:2] == ["0.05 mol/L", "0.95 mol/L"] and g2[:2] == ["310 K", "390 K"]
    assert g1[3:] == ["+1 min", "+11 min", "+21 min", "+31 min"]
    (gu,) = _static(chunks, "plan/u_guides", "LineStrips2D:labels")
    assert gu[:2] == ["280 K", "320 K"]
    assert "plan/guides" not in chunks
    names = _blueprint_names(reader)
    assert {"Concentration of A c_A vs targets [mol/L]", "Reactor temperature T vs targets [K]",
            "Coolant temperature T_c [K]", "Plan: c_A (time ahead [min], mol/L)",
            "Plan: T (time ahead [min], K)", "Plan: T_c (time ahead [min], K)"} <= names
    assert not any("cm" in n or "Pump" in n or "level" in n.lower() for n in names)
    (doc,) = chunks["config"]
    assert "Time unit: min" in doc["TextDocument:text"][0][0]


def test_tank_recording_names(tmp_path):
    traj, plans, meta = _run()
    tanks = {**CSTR, "model": "coupled_tanks", "time_unit": "s",
             "states": [{"name": "x1", "label": "upper tank level", "unit": "cm"},
                        {"name": "x2", "label": "lower tank level", "unit": "cm"}],
             "inputs": [{"name": "u", "label": "pump voltage", "unit": "V"}]}
    record.write_recording(tmp_path / "t.rrd", traj, plans, {**meta, "process": tanks})
    reader, chunks = _read(tmp_path / "t.rrd")
    assert _static(chunks, "states/x1", "SeriesLines:names") == [["x1 [cm]"]]
    assert _static(chunks, "input/u", "SeriesLines:names") == [["u [V]"]]
    (labels,) = _static(chunks, "plan/guides", "LineStrips2D:labels")
    assert labels[:2] == ["0 cm", "10 cm"] and labels[3] == "+1 s"
    assert {"States x1, x2 vs targets [cm]", "Pump voltage u [V]",
            "Plan: x1, x2 (time ahead [s], cm)", "Plan: u (time ahead [s], V)"} \
        <= _blueprint_names(reader)


def test_without_a_process_names_are_generic_and_unitless(tmp_path):
    traj, plans, meta = _run(8)
    record.write_recording(tmp_path / "g.rrd", traj, plans, meta)  # meta has no "process"
    reader, chunks = _read(tmp_path / "g.rrd")
    assert _static(chunks, "states/x1", "SeriesLines:names") == [["x1"]]
    assert _static(chunks, "input/u", "SeriesLines:names") == [["u"]]
    (labels,) = _static(chunks, "plan/guides", "LineStrips2D:labels")
    assert labels[:3] == ["0", "10", "now"] and labels[3] == "+1"
    t, _ = _temporal(chunks, "states/x1", "Scalars:scalars")
    np.testing.assert_allclose(t, traj["t"])
    assert "States x1, x2 vs targets" in _blueprint_names(reader)


def test_three_states_two_inputs(tmp_path):
    n = 6
    t = np.arange(n + 1, dtype=float)
    traj = pd.DataFrame({c: np.linspace(1.0, 2.0, n + 1)
                         for c in record.required_columns(3, 2) if c != "t"})
    traj["t"], traj["status"], traj["fallback"] = t, "solved", False
    traj.loc[n, ["u1", "u2"]] = np.nan
    plans = {"plan_t": np.arange(3.0), "plan_x": np.ones((n, 3, 3)),
             "plan_u": np.ones((n, 2, 2))}
    meta = {"run_id": "r3", "x_bounds": [[0, 10]] * 3, "u_bounds": [[0, 5], [-1, 1]]}
    record.write_recording(tmp_path / "r3.rrd", traj, plans, meta)
    _, chunks = _read(tmp_path / "r3.rrd")
    for entity in ("states/x3", "states/ref_x3", "input/u1", "input/u2", "input/u2_min",
                   "input/u2_max", "plan/x3", "plan/u1", "plan/u2", "plan/u2_guides",
                   "plan/guides_x1", "plan/guides_x3"):
        assert entity in chunks, entity
    assert "plan/guides" not in chunks  # three states: a plan view (and axes) each
    _, u2_min = _temporal(chunks, "input/u2_min", "Scalars:scalars")
    assert {v[0] for v in u2_min} == {-1.0}
    with pytest.raises(ValueError, match="2 states and 1 inputs, but .* give 3 and 2"):
        record.write_recording(tmp_path / "bad.rrd", traj, plans, {**meta, "process": CSTR})
    with pytest.raises(ValueError, match="x3"):
        record.write_recording(tmp_path / "bad.rrd", traj.drop(columns="x3"), plans, meta)


# ----------------------------------------------------------------------------- n = 4, m = 2
def _quadtank(tmp_path: Path) -> tuple[Path, pd.DataFrame, dict, dict]:
    traj, plans, meta = quadtank_run()
    path = tmp_path / "quadtank.rrd"
    record.write_recording(path, traj, plans, meta)
    return path, traj, plans, meta


def test_quadtank_recording_has_every_state_and_input(tmp_path):
    """Four levels in cm and two pumps: one series per state and target, one per input with its
    bounds, the plans of each, read back with their values and names."""
    path, traj, plans, meta = _quadtank(tmp_path)
    _, chunks = _read(path)
    for i in range(1, 5):
        for entity in (f"states/x{i}", f"states/ref_x{i}", f"plan/x{i}", f"plan/past/x{i}",
                       f"plan/ref/x{i}", f"plan/guides_x{i}"):
            assert entity in chunks, entity
        assert _static(chunks, f"states/x{i}", "SeriesLines:names") == [[f"h{i} [cm]"]]
        _, x = _temporal(chunks, f"states/x{i}", "Scalars:scalars")
        np.testing.assert_allclose([v[0] for v in x], traj[f"x{i}"])
        (labels,) = _static(chunks, f"plan/guides_x{i}", "LineStrips2D:labels")
        assert labels == ["0 cm", "30 cm", "now", "+5 s", "+25 s", "+45 s"]
    assert "plan/guides" not in chunks  # no shared plan axes: each level has its own view
    for j in (1, 2):
        for entity in (f"input/u{j}", f"input/u{j}_min", f"input/u{j}_max", f"plan/u{j}",
                       f"plan/past/u{j}", f"plan/u{j}_guides"):
            assert entity in chunks, entity
        assert _static(chunks, f"input/u{j}", "SeriesLines:names") == [[f"v{j} [V]"]]
        _, u = _temporal(chunks, f"input/u{j}", "Scalars:scalars")
        np.testing.assert_allclose([v[0] for v in u], traj[f"u{j}"][:-1])
        _, u_max = _temporal(chunks, f"input/u{j}_max", "Scalars:scalars")
        assert {v[0] for v in u_max} == {10.0}
    assert "input/u" not in chunks
    # the plans of the fourth level and of the second pump, step 7 (the 7th drawn: step 3 is
    # the fallback's NaN plan): strips through (time ahead, value), the input a staircase
    _, strips = _temporal(chunks, "plan/x4", "LineStrips2D:strips")
    assert len(strips) == len(traj) - 2
    np.testing.assert_allclose(strips[6][0], np.column_stack([QUADTANK_PLAN_T,
                                                              plans["plan_x"][7, :, 3]]),
                               rtol=1e-6)
    _, stairs = _temporal(chunks, "plan/u2", "LineStrips2D:strips")
    pu = plans["plan_u"][7, :, 1]
    np.testing.assert_allclose(np.asarray(stairs[6][0])[:, 1], np.repeat(pu, 2), rtol=1e-6)
    np.testing.assert_allclose(np.asarray(stairs[6][0])[[0, -1], 0], [0.0, 45.0])
    for entity in ("distance/d", "distance/log10_envelope", "solver/status", "config"):
        assert entity in chunks, entity


def test_quadtank_blueprint_one_view_per_state_and_per_input(tmp_path):
    """The blueprint of an n = 4, m = 2 recording: a 2 x 2 grid of level views (one each, not
    one view of eight lines) beside the inputs' views with their bounds, the distance and the
    solver; on the right the same grid of the levels' plans, the pumps' plans and the status."""
    path, _, _, meta = _quadtank(tmp_path)
    layout = blueprint_layout(path)
    states = [s["label"][:1].upper() + s["label"][1:] + f" {s['name']} vs targets [cm]"
              for s in meta["process"]["states"]]
    assert states[0] == "Level of tank 1 (lower left) h1 vs targets [cm]"
    plans = [f"Plan: h{i} (time ahead [s], cm)" for i in range(1, 5)]
    assert outline(layout) == ("Horizontal", None, [
        ("Vertical", None, [
            ("Grid", "States", states),
            "Voltage of pump 1 v1 [V]", "Voltage of pump 2 v2 [V]",
            ("Tabs", "Distance", ["log10 distance", "distance (linear)"]),
            ("Tabs", "Solver", ["Solve time [ms]", "Iterations", "Slack", "Fallback"])]),
        ("Vertical", None, [
            ("Grid", "Plans of the states", plans),
            "Plan: v1 (time ahead [s], V)", "Plan: v2 (time ahead [s], V)",
            ("Tabs", "Status / config", ["Solver status", "Status lane", "Config"])])])
    grids = [c for c in layout["containers"].values() if c["kind"] == "Grid"]
    assert [g["grid_columns"] for g in grids] == [2, 2]
    for i, name in enumerate(states, start=1):
        view = view_by_name(layout, name)
        assert (view["class"], view["origin"]) == ("TimeSeries", "states")
        assert view["contents"] == [f"$origin/x{i}", f"$origin/ref_x{i}"]
        assert view["axis_y"] == pytest.approx((-1.5, 31.5))
        plan = view_by_name(layout, plans[i - 1])
        assert (plan["class"], plan["origin"]) == ("2D", "plan")
        assert plan["contents"] == [f"+ plan/x{i}", f"+ plan/past/x{i}", f"+ plan/ref/x{i}",
                                    f"+ plan/guides_x{i}"]
        assert plan["bounds"]["y_range"] == pytest.approx([-32.4, 2.4])
    for j in (1, 2):
        view = view_by_name(layout, f"Voltage of pump {j} v{j} [V]")
        assert view["contents"] == [f"$origin/u{j}", f"$origin/u{j}_min", f"$origin/u{j}_max"]
        assert view["axis_y"] == pytest.approx((-0.5, 10.5))
        plan = view_by_name(layout, f"Plan: v{j} (time ahead [s], V)")
        assert plan["contents"] == [f"+ plan/u{j}", f"+ plan/u{j}_guides", f"+ plan/past/u{j}"]
    # no phase plane: the only 2-D views are the plans (value against time ahead)
    two_d = sorted(v["name"] for v in layout["views"].values() if v["class"] == "2D")
    assert two_d == sorted(plans + ["Plan: v1 (time ahead [s], V)",
                                    "Plan: v2 (time ahead [s], V)"])
    assert {v["class"] for v in layout["views"].values()} == {
        "TimeSeries", "2D", "TextLog", "StateTimeline", "TextDocument"}


def test_row_shares_only_with_a_grid(tmp_path):
    """A column with a grid gives the grid one share per row of views, so that its views are as
    tall as the others; the two-state layouts (tank, CSTR) keep their columns without shares."""
    def shares(path: Path) -> list:
        containers = blueprint_layout(path)["containers"].values()
        return sorted((c["row_shares"] for c in containers if c["kind"] == "Vertical"),
                      key=lambda s: len(s or []))

    path, *_ = _quadtank(tmp_path)
    assert shares(path) == [[2.0, 1.0, 1.0, 1.0], [2.0, 1.0, 1.0, 1.0, 1.0]]
    traj, plans, meta = _cstr_run()
    record.write_recording(tmp_path / "cstr.rrd", traj, plans, meta)
    assert shares(tmp_path / "cstr.rrd") == [None, None]
    traj, plans, meta = _run()
    record.write_recording(tmp_path / "tank.rrd", traj, plans, meta)
    assert shares(tmp_path / "tank.rrd") == [None, None]


def test_generic_four_states_get_a_view_each(tmp_path):
    """Without a process description four unitless states share a unit (none) but still get
    one view each, titled by their names."""
    traj, plans, meta = quadtank_run(12)
    meta = {k: v for k, v in meta.items() if k != "process"}
    record.write_recording(tmp_path / "g4.rrd", traj, plans, meta)
    layout = blueprint_layout(tmp_path / "g4.rrd")
    left = outline(layout)[2][0][2]
    assert left[:3] == [("Grid", "States", [f"x{i} vs targets" for i in range(1, 5)]),
                        "u1", "u2"]
    _, chunks = _read(tmp_path / "g4.rrd")
    assert _static(chunks, "states/x4", "SeriesLines:names") == [["x4"]]


def test_plan_u_without_an_input_axis_only_for_one_input(tmp_path):
    """``plan_u`` of shape (T, H) is one input's plan; with two inputs it is an error that says
    the expected (T, H, m)."""
    traj, plans, meta = quadtank_run(10)
    flat = {**plans, "plan_u": plans["plan_u"][:, :, 0]}
    with pytest.raises(ValueError, match=r"plan_u has shape \(10, 3\), expected \(10, 3, 2\) "
                                         r"\(2 input\(s\)\)"):
        record.write_recording(tmp_path / "bad.rrd", traj, flat, meta)
    assert not (tmp_path / "bad.rrd").exists()
