"""Stage-4 figures on a synthetic study: valid PNG/SVG with metadata, marked not-run cells."""

import copy
import json
import xml.etree.ElementTree as ET

import matplotlib as mpl
import numpy as np
import pandas as pd
import pytest
from PIL import Image
from report_browser import build_synthetic_tables

from ccmpc import io
from ccmpc.processes import make_process
from ccmpc.report import canvas, specs, tables
from ccmpc.report import figures as plots

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    root = tmp_path_factory.mktemp("study")
    cfg, ctx, built, paths = build_synthetic_tables(root)

    def run(rid):
        summ = io.read_json(root / f"results/sims/{rid}/summary.json")
        traj = pd.read_parquet(root / f"results/sims/{rid}/trajectory.parquet")
        return summ, traj

    return {"root": root, "cfg": cfg, "ctx": ctx, "built": built, "run": run, "paths": paths}


def _compared(study):
    out = []
    for rid in ["main"] + [f"baseline-{b}" for b in study["ctx"]["baselines"]]:
        summ, traj = study["run"](rid)
        out.append((rid, plots.run_label(rid, summ), traj))
    return out


def _check_png_svg(png, svg, fig, title):
    data = png.read_bytes()
    assert data[:8] == PNG_MAGIC
    with Image.open(png) as im:
        w, h = im.size
        text = dict(im.text)
    fw, fh = fig.get_size_inches()
    assert (w, h) == (round(fw * canvas.PNG_DPI), round(fh * canvas.PNG_DPI))
    assert w >= 1200  # 7 in at 200 dpi: print resolution
    assert text["Title"] == title
    desc = json.loads(text["Description"])
    assert desc["config"]["beta"] == 0.3 and desc["config"]["dt"] == 1.0
    root = ET.fromstring(svg.read_bytes())
    assert root.tag.endswith("svg")
    svg_text = svg.read_text()
    assert "&quot;beta&quot;:0.3" in svg_text or '"beta":0.3' in svg_text  # metadata
    return svg_text


def test_scenario_figure_draws_the_named_scenario(study, tmp_path):
    runs = []
    for base in ("main", "baseline-single_timescale"):
        summ, traj = study["run"](f"scenario-falling/{base}")
        runs.append((base, plots.run_label(base, summ), traj))
    fig = plots.scenario_figure(runs, study["ctx"], "falling")
    axes = fig.axes
    scen = study["ctx"]["scenarios"]["falling"]
    assert axes[0].get_xlim() == (0.0, scen["t_end"]) != (0.0, study["ctx"]["scenario"]["t_end"])
    target = axes[0].get_lines()[0]  # the targets' step line: the falling ones
    assert target.get_label() == "target x*"
    assert list(target.get_ydata()) == [4.0, 2.5, 2.5]
    labels = [line.get_label() for line in axes[0].get_lines()
              if not line.get_label().startswith("_")]
    assert labels[1:] == ["MPC(1,10) (main)", "MPC(1) single-timescale"]
    assert axes[0].get_lines()[1].get_color() == "black"  # styled as the main run
    assert fig.legends[0].get_title().get_text() == "scenario falling"
    png, svg = tmp_path / "scenario-falling.png", tmp_path / "scenario-falling.svg"
    canvas.save_all(fig, [png, svg], canvas.figure_metadata("falling", study["ctx"]))
    _check_png_svg(png, svg, fig, "falling")
    desc = json.loads(Image.open(png).text["Description"])
    assert desc["config"]["scenarios"]["falling"]["x0"] == [5.0, 5.0]


def test_simulation_figure_png_and_svg(study, tmp_path):
    runs = _compared(study)
    fig = plots.simulation_figure(runs, study["ctx"])
    axes = fig.axes
    assert len(axes) == 3
    # the main run is drawn first, with the baselines overlaid on x1
    labels = [line.get_label() for line in axes[0].get_lines()
              if not line.get_label().startswith("_")]
    assert labels[0] == "target x*"
    assert labels[1:] == [r[1] for r in runs]
    assert labels[1] == "MPC(1,10) (main)"
    # u panel: the bounds are drawn and the limits include them
    lo, hi = axes[2].get_ylim()
    assert lo < 0.0 and hi > 10.0
    assert axes[0].get_xlim() == (0.0, study["ctx"]["scenario"]["t_end"])
    meta = canvas.figure_metadata("simulation", study["ctx"], ["a", "b"])
    png, svg = tmp_path / "sim.png", tmp_path / "sim.svg"
    canvas.save_all(fig, [png, svg], meta)
    svg_text = _check_png_svg(png, svg, fig, "simulation")
    assert "upper tank level" in svg_text  # text kept as text (svg.fonttype none)
    # names and units from the process description of the context
    assert [ax.get_ylabel() for ax in axes] == ["x₁ [cm]", "x₂ [cm]", "u [V]"]
    assert [ax.get_title() for ax in axes] == ["upper tank level x₁", "lower tank level x₂",
                                               "pump voltage u"]
    assert axes[2].get_xlabel().startswith("time t [s]")


def test_a_baseline_that_did_not_run_is_named_in_the_legend(study):
    runs = _compared(study)
    runs[1] = (runs[1][0], runs[1][1], None)
    fig = plots.simulation_figure(runs, study["ctx"])
    assert any("(not run)" in t.get_text() for t in fig.legends[0].get_texts())


def test_distance_figure_is_log_with_envelope(study, tmp_path):
    fig = plots.distance_figure(_compared(study), study["ctx"])
    ax = fig.axes[0]
    assert ax.get_yscale() == "log"
    labels = [line.get_label() for line in ax.get_lines()]
    assert any(lab.startswith("guaranteed envelope") for lab in labels)
    env = next(line for line in ax.get_lines() if line.get_label().startswith("guaranteed"))
    _, traj = study["run"]("main")
    np.testing.assert_allclose(np.asarray(env.get_ydata(), float), traj["envelope"])
    png, svg = tmp_path / "d.png", tmp_path / "d.svg"
    canvas.save_all(fig, [png, svg], canvas.figure_metadata("distance", study["ctx"]))
    _check_png_svg(png, svg, fig, "distance")


def test_cell_state():
    assert plots.cell_state({"synthesis_status": "optimal", "status": "completed"}) == "value"
    assert plots.cell_state({"synthesis_status": "infeasible", "status": "not_run"}) \
        == "infeasible"
    assert plots.cell_state({"synthesis_status": "optimal", "status": "not_run"}) == "not run"
    assert plots.cell_state({"synthesis_status": "solver_failed", "status": "not_run"}) \
        .startswith("not certified")


def test_sweep_heatmaps_mark_infeasible_and_not_run_cells(study, tmp_path):
    df = study["built"]["sweep"].copy()
    # one completed point that did not happen for another reason: a plain "not run" cell
    i = df.index[(df["beta"] == 0.3) & (df["N2"] == 1) & (df["tau2"] == 5.0)][0]
    df.loc[i, ["status", "reason", "iae", "control_energy", "median_s"]] = \
        ["not_run", "killed", np.nan, np.nan, np.nan]
    fig = plots.sweep_figure(df, study["ctx"])
    heat_axes = [ax for ax in fig.axes if ax.images]
    assert len(heat_axes) == 2 * 3  # one row per beta, one column per metric
    hatched = [p for ax in heat_axes for p in ax.patches if p.get_hatch() == "///"]
    assert len(hatched) == 3 * 3  # (2 infeasible + 1 not run) cells x 3 metrics
    texts = [t.get_text() for ax in heat_axes for t in ax.texts]
    assert texts.count("infeasible") == 2 * 3 and texts.count("not run") == 3
    # the value cells are annotated and coloured; hatched cells are NaN in the image
    arr = heat_axes[3].images[0].get_array()  # beta = 0.5, IAE
    assert np.ma.count_masked(arr) + np.isnan(np.ma.filled(arr, np.nan)).sum() >= 2
    n2s, tau2s, vals, states = plots.sweep_grid(df, "iae", {"beta": 0.5})
    assert states[0][1] == states[1][1] == "infeasible"  # tau2 = 10 column
    row = df[(df["beta"] == 0.5) & (df["N2"] == 1) & (df["tau2"] == 5.0)].iloc[0]
    assert vals[0][0] == row["iae"]
    png, svg = tmp_path / "s.png", tmp_path / "s.svg"
    canvas.save_all(fig, [png, svg], canvas.figure_metadata("sweep", study["ctx"]))
    svg_text = _check_png_svg(png, svg, fig, "sweep")
    assert svg_text.count(">infeasible<") == 6 and svg_text.count(">not run<") == 3


def _scaling_study():
    """A synthetic scaling table with all three series, single-timescale t = 1 ms k^1.5 and
    multi-timescale t = 3 ms N^1.2 (N = sum_i N_i decisions)."""
    from report_browser import SCALING_SERIES, synthetic_raw_config

    from ccmpc.study import config as cc

    raw = synthetic_raw_config()
    raw["scaling"] = copy.deepcopy(SCALING_SERIES)
    ctx = specs.study_context(cc.validate(raw))
    summaries = {}
    for pt in ctx["scaling_points"]:
        t = 1e-3 * pt["k_hat"] ** 1.5 if pt["p"] == 1 else 3e-3 * pt["decisions"] ** 1.2
        summaries[pt["run_id"]] = {
            "run_id": pt["run_id"], "status": "completed", "solved_fraction": 1.0,
            "solve_time_s": {"mean": 1.2 * t, "median": t, "p95": 2.5 * t, "max": 4 * t}}
    return ctx, tables.scaling_table(ctx, summaries)


def test_scaling_figure(study, tmp_path):
    ctx, df = _scaling_study()
    fig = plots.scaling_figure(df, ctx)
    ax, axp = fig.axes
    assert ax.get_xscale() == ax.get_yscale() == "log" and axp.get_yscale() == "log"
    labels = [t.get_text() for t in fig.legends[0].get_texts()]
    assert "single-timescale MPC(1): median" in labels
    assert "multi-timescale MPC(1,10): median" in labels
    fits = [lab for lab in labels if lab.strip().startswith("fit")]
    assert fits == ["  fit t ≈ 1 ms · k̂^1.50 (R² 1.00)", fits[1]]  # the known exponent
    assert fits[1].startswith("  fit t ≈ ") and "k̂^0." in fits[1]
    assert sum("control period" in lab for lab in labels) == 1
    assert any(lab.startswith("p timescales at k̂ = 31") for lab in labels)
    # the fitted line of the single-timescale series is c k^b over its k_hat range
    fit_line = next(ln for ln in ax.get_lines() if ln.get_label().startswith("  fit t ≈ 1 ms"))
    xs, ys = (np.asarray(v, float) for v in fit_line.get_data())
    np.testing.assert_allclose(ys, 1e-3 * xs ** 1.5, rtol=1e-9)
    assert (xs.min(), xs.max()) == (6.0, 101.0)
    # the band reaches from the median to the 95th percentile
    assert len(ax.collections) == 2
    # right: p = 1, 2, 3 at k_hat = 31, each labelled with its horizon
    assert [t.get_text() for t in axp.get_xticklabels()] == ["1", "2", "3"]
    notes = [t.get_text() for t in axp.texts]
    assert notes[2] == "MPC(1,5,10)\n1x1+2x5+2x10\nN=5"
    assert "31" in axp.get_title()
    png, svg = tmp_path / "k.png", tmp_path / "k.svg"
    canvas.save_all(fig, [png, svg], canvas.figure_metadata("scaling", ctx))
    _check_png_svg(png, svg, fig, "scaling")
    # the synthetic study has no timescales series: one panel
    fig = plots.scaling_figure(study["built"]["solve_time_scaling"], study["ctx"])
    assert len(fig.axes) == 1


def test_scaling_figure_marks_runs_that_did_not_happen(study):
    df = study["built"]["solve_time_scaling"].copy()
    i = df.index[df["run_id"] == "scaling/multi-k101"][0]
    df.loc[i, ["status", "median_s", "p95_s"]] = ["not_run", np.nan, np.nan]
    fig = plots.scaling_figure(df, study["ctx"])
    ax = fig.axes[0]
    dotted = [ln for ln in ax.get_lines() if ln.get_linestyle() == ":"]
    assert len(dotted) == 1 and np.asarray(dotted[0].get_xdata(), float)[0] == 101.0
    df["status"] = "not_run"
    fig = plots.scaling_figure(df, study["ctx"])
    labels = [t.get_text() for t in fig.legends[0].get_texts()]
    assert "multi-timescale MPC(1,10): no completed runs" in labels


def test_run_figure_of_a_run_that_did_not_happen_shows_the_reason(study):
    summ, _ = study["run"]("sweep/beta0.5_N1-1_tau1-1_N2-3_tau2-10")
    assert summ["status"] == "not_run"
    fig = plots.run_figure(None, summ, study["ctx"])
    texts = [t.get_text() for ax in fig.axes for t in ax.texts]
    assert any(t.startswith("not run") and "infeasible" in t for t in texts)
    summ, traj = study["run"]("main")
    fig = plots.run_figure(traj, summ, study["ctx"])
    assert fig.axes[2].get_yscale() == "log" and len(fig.axes[0].get_lines()) == 4


def test_save_figure_rejects_other_formats_and_leaves_no_temp_file(study, tmp_path):
    fig = canvas.new_figure(2.0)
    with pytest.raises(ValueError, match="unsupported figure format"):
        canvas.save_figure(fig, tmp_path / "x.jpg", {})
    canvas.save_figure(fig, tmp_path / "x.png", canvas.figure_metadata("t", study["ctx"]))
    assert [p.name for p in tmp_path.iterdir()] == ["x.png"]


def test_figures_do_not_touch_pyplot_state():
    import matplotlib.pyplot as plt

    before = plt.get_fignums()
    canvas.new_figure(2.0)
    assert plt.get_fignums() == before
    assert mpl.rcParams["svg.fonttype"] == mpl.rcParamsDefault["svg.fonttype"]


# ----------------------------------------------------------------------------- another process
def _cstr_context(cfg):
    cfg = dict(cfg, plant={"model": "cstr", "params": {}, "discretisation": "euler", "dt": 1.0},
               bounds={"x": [[0.05, 0.95], [310.0, 390.0]], "u": [[280.0, 320.0]]},
               scenario={"x0": [0.9, 321.7], "t_end": 40.0,
                         "targets": [{"t": 0.0, "x": [0.5, 350.0]},
                                     {"t": 20.0, "x": [0.4, 355.77]}]},
               mpc=dict(cfg["mpc"], u_ref=[300.0], u_scale=[10.0]))
    return specs.study_context(cfg)


def _cstr_trajectory(ctx, gain: float, wobble: float) -> pd.DataFrame:
    """A made-up CSTR closed loop in minutes: c_A and T approach each target geometrically,
    the coolant temperature T_c around its equilibrium value, within its bounds."""
    proc = make_process("cstr", {})
    scen = ctx["scenario"]
    x = np.array(scen["x0"], float)
    rows = []
    steps = int(scen["t_end"])
    for k in range(steps + 1):
        j = 1 if k >= 20 else 0
        ref = np.array(scen["targets"][j]["x"], float)
        u_star = float(proc.equilibrium_input(ref)[0])
        u = np.nan if k == steps else float(np.clip(u_star + 0.4 * (ref[1] - x[1])
                                                    + wobble * np.sin(k), 280.0, 320.0))
        d = float(np.hypot((x[0] - ref[0]) / 0.1, (x[1] - ref[1]) / 10.0))
        rows.append({"t": float(k), "x1": x[0], "x2": x[1], "ref_x1": ref[0], "ref_x2": ref[1],
                     "u": u, "status": "solved" if k < steps else "n/a", "solve_time_s": 3e-3,
                     "iterations": 8, "distance": d, "envelope": 1.2 * d + 1e-3, "slack": 0.0,
                     "fallback": False, "target_index": j})
        x = ref + (x - ref) * gain
    return pd.DataFrame(rows)


@pytest.fixture(scope="module")
def cstr(study):
    ctx = _cstr_context(study["cfg"])
    runs = [("main", "MPC(1,10) (main)", _cstr_trajectory(ctx, 0.75, 0.5)),
            ("baseline-single_timescale", "MPC(1) single-timescale",
             _cstr_trajectory(ctx, 0.8, 1.0)),
            ("baseline-unconstrained", "unconstrained MPC(1,10)", None)]
    return {"ctx": ctx, "runs": runs}


def test_cstr_simulation_figure_has_the_cstr_names_and_units(cstr, tmp_path):
    fig = plots.simulation_figure(cstr["runs"], cstr["ctx"])
    axes = fig.axes
    assert [ax.get_ylabel() for ax in axes] == ["c_A [mol/L]", "T [K]", "T_c [K]"]
    assert [ax.get_title() for ax in axes] == ["concentration of A c_A", "reactor temperature T",
                                               "coolant temperature T_c"]
    assert axes[-1].get_xlabel().startswith("time t [min]")
    lo, hi = axes[1].get_ylim()
    assert 310.0 - 1.6 <= lo < 321.7 and 355.77 < hi < 390.0  # the data, near the bounds
    lo, hi = axes[2].get_ylim()
    assert lo < 280.0 and hi > 320.0
    png, svg = tmp_path / "cstr_sim.png", tmp_path / "cstr_sim.svg"
    canvas.save_all(fig, [png, svg], canvas.figure_metadata("simulation", cstr["ctx"]))
    assert "mol/L" in svg.read_text() and "[min]" in svg.read_text()
    words = " ".join(t.get_text() for t in fig.findobj(mpl.text.Text))
    assert "[cm]" not in words and "[V]" not in words and "[s]" not in words
    assert "level" not in words and "pump" not in words


def test_cstr_distance_run_and_scaling_figures(cstr, study):
    fig = plots.distance_figure(cstr["runs"], cstr["ctx"])
    assert "[min]" in fig.axes[0].get_xlabel()
    summ = {"run_id": "main", "status": "completed",
            "config": {"run": {"segments": [{"tau": 1.0, "N": 1, "beta": 0.3}]}}}
    fig = plots.run_figure(cstr["runs"][0][2], summ, cstr["ctx"])
    # c_A and T have different units: one panel each, then T_c and the distance
    assert [ax.get_ylabel() for ax in fig.axes] == ["c_A [mol/L]", "T [K]", "T_c [K]",
                                                    "d(x, x*)"]
    assert fig.axes[-1].get_xlabel() == "time t [min]"
    _, df = _scaling_study()
    df["segments"] = df["segments"].str.replace("s", "min")
    fig = plots.scaling_figure(df, cstr["ctx"])
    labels = [t.get_text() for t in fig.legends[0].get_texts()]
    assert any("τ_Δ = 1 min = 60 s" in lab for lab in labels)
    notes = [t.get_text() for t in fig.axes[1].texts]
    assert notes and not any("min" in t for t in notes)  # horizons without the time unit
    for ax in fig.axes:
        limit = [line for line in ax.get_lines() if "real-time" in line.get_label()]
        assert np.asarray(limit[0].get_ydata(), float)[0] == 60.0  # wall-clock seconds


def test_cstr_sweep_heatmaps_show_one_iae_panel_per_state(cstr, study):
    df = study["built"]["sweep"].copy()
    df["iae_x1"], df["iae_x2"] = 0.01 * df["iae"], df["iae"]
    df["economic_cost"] = 0.1 * df["control_energy"]
    metrics = plots.heat_metrics(df, cstr["ctx"])
    assert [m[0] for m in metrics] == ["iae_x1", "iae_x2", "economic_cost", "median_s"]
    assert metrics[0][1] == "IAE of c_A [mol/L min]" and metrics[1][1] == "IAE of T [K min]"
    fig = plots.sweep_figure(df, cstr["ctx"])
    heat_axes = [ax for ax in fig.axes if ax.images]
    assert len(heat_axes) == 2 * 4
    assert {ax.get_xlabel() for ax in heat_axes} == {"τ₂ [min]"}
    # the tanks: the summed IAE in cm s and the control energy
    assert [m[1] for m in plots.heat_metrics(df, study["ctx"])] == [
        "IAE [cm s]", "control energy [V² s]", "median solve time [ms]"]


def test_heat_maps_fall_back_to_the_summed_iae_for_older_summaries(cstr, study):
    df = study["built"]["sweep"]  # summaries without iae_per_state / economic_cost
    assert df["iae_x1"].isna().all() and df["economic_cost"].isna().all()
    metrics = plots.heat_metrics(df, cstr["ctx"])
    assert [m[0] for m in metrics] == ["iae", "control_energy", "median_s"]
    assert metrics[0][1] == "IAE (mixed units: c_A mol/L min + T K min)"
    assert metrics[1][1] == "control energy [K² min]"


def test_quadtank_figures_have_a_panel_per_state_and_per_input(study):
    """Four levels of one unit and two pumps: one panel per state and per input, in the
    closed-loop figure and in the per-run figure (which shares a panel only up to two states)."""
    cfg = dict(study["cfg"], plant={"model": "quadtank", "params": {}, "discretisation": "euler",
                                    "dt": 5.0},
               bounds={"x": [[0.5, 30.0]] * 4, "u": [[0.0, 10.0]] * 2},
               scenario={"x0": [8.0, 8.0, 0.976, 0.965], "t_end": 20.0,
                         "targets": [{"t": 0.0, "x": [12.0, 12.0, None, None]}]})
    ctx = specs.study_context(cfg)
    proc = make_process("quadtank", {})
    ref = proc.complete_target([12.0, 12.0, None, None])
    x0 = np.array(cfg["scenario"]["x0"])
    rows = []
    for k in range(5):
        x = ref + (x0 - ref) * 0.7 ** k
        u = proc.equilibrium_input(ref) if k < 4 else [np.nan, np.nan]
        rows.append({"t": 5.0 * k, **{f"x{i + 1}": x[i] for i in range(4)},
                     **{f"ref_x{i + 1}": ref[i] for i in range(4)}, "u1": u[0], "u2": u[1],
                     "status": "solved", "solve_time_s": 1e-3, "iterations": 3,
                     "distance": 0.7 ** k, "envelope": 0.8 ** k, "slack": 0.0,
                     "fallback": False, "target_index": 0})
    traj = pd.DataFrame(rows)
    summ = {"run_id": "main", "status": "completed",
            "config": {"run": {"segments": [{"tau": 5.0, "N": 2, "beta": 0.1}]}}}
    fig = plots.run_figure(traj, summ, ctx)
    assert [ax.get_ylabel() for ax in fig.axes] == [
        "h₁ [cm]", "h₂ [cm]", "h₃ [cm]", "h₄ [cm]", "v₁ [V]", "v₂ [V]", "d(x, x*)"]
    fig = plots.simulation_figure([("main", "MPC(5,20) (main)", traj)], ctx)
    assert [ax.get_ylabel() for ax in fig.axes] == [
        "h₁ [cm]", "h₂ [cm]", "h₃ [cm]", "h₄ [cm]", "v₁ [V]", "v₂ [V]"]


def test_save_all_lays_out_once_and_keeps_the_layout_engine(tmp_path):
    """The constrained layout is solved once, by the PNG's save; the SVG gets the axes where
    it put them (those of a second, equal figure laid out by one save of its own), and the
    figure keeps its layout engine afterwards."""

    def draw():
        fig = canvas.new_figure(3.0)
        axs = fig.subplots(1, 2)
        for ax in axs:
            ax.plot([0, 1], [0, 2], label="x1")
            ax.set_ylabel("level of tank [cm]")
            ax.legend()
        return fig, axs

    fig, axs = draw()
    engine = fig.get_layout_engine()
    solved = []
    execute = engine.execute
    engine.execute = lambda f: solved.append(1) or execute(f)
    meta = canvas.figure_metadata("layout", {})
    canvas.save_all(fig, [tmp_path / "a.png", tmp_path / "a.svg"], meta)
    assert fig.get_layout_engine() is engine and len(solved) == 1
    ref, ref_axs = draw()
    canvas.save_figure(ref, tmp_path / "b.png", meta)
    for ax, want in zip(axs, ref_axs, strict=True):
        assert ax.get_position().bounds == pytest.approx(want.get_position().bounds, abs=1e-12)
    svg = (tmp_path / "a.svg").read_text()
    assert svg.count('id="axes_') == 2
