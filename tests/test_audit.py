"""The run's summary (ccmpc.simulation.audit.summarise) on hand-built trajectories: IAE, settling
time, final error, within 1 %, solve-time percentiles, energy, with a target change and a zero
target component, every number computed by hand."""

import warnings
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from ccmpc.simulation.audit import ZERO_TARGET, summarise, target_scale
from ccmpc.study import config as cc

ROOT = Path(__file__).resolve().parent.parent
DT = 0.5
REGION = [[0.0, 10.0], [-2.0, 2.0]]  # widths 10 and 4


def _trajectory() -> pd.DataFrame:
    """Six applied steps and the final row. Target 0 = (2, 1) on rows 0-2, target 1 = (4, 0)
    on rows 3-6: a target change and, in target 1, a zero component (scale: width 4).

    |e1| = 1, 0.5, 0.01 | 1, 0.03, 0.01, (0.01)   |e2| = 0.5, 0.2, 0.005 | 0.5, 0.035, 0.05, (0.03)
    (in brackets the final row, where no input is applied). Within 1 %: target 0 needs
    |e1| <= 0.02, |e2| <= 0.01 (row 2 only); target 1 needs |e| <= 0.04 in both states (rows 4
    and 6; row 5 leaves it, |e2| = 0.05)."""
    x1 = [1.0, 1.5, 1.99, 3.0, 3.97, 3.99, 4.01]
    x2 = [1.5, 1.2, 1.005, 0.5, 0.035, 0.05, -0.03]
    rows = len(x1)
    return pd.DataFrame({
        "t": DT * np.arange(rows), "x1": x1, "x2": x2,
        "ref_x1": [2.0, 2.0, 2.0, 4.0, 4.0, 4.0, 4.0],
        "ref_x2": [1.0, 1.0, 1.0, 0.0, 0.0, 0.0, 0.0],
        "u": [1.0, 2.0, 0.0, 3.0, 1.0, 2.0, np.nan],
        # the final row's solve time is no solve: a huge value shows it is not counted
        "solve_time_s": [0.1, 0.2, 0.3, 0.4, 0.5, 1.0, 99.0],
        "status": ["solved"] * 3 + ["max_iter"] + ["solved"] * 3,
        "fallback": [False, False, False, True, False, False, False],
        "relaxed": [False, True, False, False, False, False, False],
        "slack": 0.0, "plan_slack": 0.0, "plan_excess": 0.0, "newton": False,
        "target_index": [0, 0, 0, 1, 1, 1, 1],
    })


def test_summary_against_hand_computation():
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no divide-by-zero warning for the zero component
        s = summarise(_trajectory(), DT, region=REGION)
    # sums of a handful of decimals: equal to rounding
    first, second = s["iae_per_target"]
    assert first["iae"] == pytest.approx((1 + 0.5 + 0.01 + 0.5 + 0.2 + 0.005) * DT, rel=1e-12)
    # the left Riemann sum of the applied steps: the final row (0.01, 0.03) is not counted
    assert second["iae"] == pytest.approx((1 + 0.03 + 0.01 + 0.5 + 0.035 + 0.05) * DT, rel=1e-12)
    assert s["iae"] == pytest.approx(1.1075 + 0.8125, rel=1e-12)
    assert s["iae_per_state"] == pytest.approx([2.55 * DT, 1.29 * DT], rel=1e-12)
    assert (first["target_index"], first["t_start"], first["target"]) == (0, 0.0, [2.0, 1.0])
    assert (second["target_index"], second["t_start"], second["target"]) == (1, 1.5, [4.0, 0.0])
    # the final errors: target 0 at row 2, max(0.01 / 2, 0.005 / 1); target 1 at the final row,
    # max(0.01 / 4, 0.03 / 4): the zero component against the region's width
    assert first["final_rel_error"] == pytest.approx(0.005, rel=1e-12)
    assert second["final_rel_error"] == pytest.approx(0.0075, rel=1e-12)
    assert first["within_1pct_at_end"] and second["within_1pct_at_end"]
    assert s["all_targets_within_1pct"]
    # settled: target 0 from row 2 (t = 1.0 - 0); target 1 from row 6 (row 5 left the band)
    assert first["settling_time_s"] == pytest.approx(1.0)
    assert second["settling_time_s"] == pytest.approx(1.5)
    # solve times of the six applied steps 0.1 .. 0.5, 1.0 (numpy's linear percentile:
    # position 0.95 * 5 = 4.75, between 0.5 and 1.0)
    st = s["solve_time_s"]
    assert st["mean"] == pytest.approx(2.5 / 6, rel=1e-12)
    assert st["median"] == pytest.approx(0.35, rel=1e-12)
    assert st["p95"] == pytest.approx(0.5 + 0.75 * 0.5, rel=1e-12)
    assert st["max"] == 1.0
    assert s["steps"] == 6 and s["solved_fraction"] == pytest.approx(5 / 6)
    assert (s["fallback_steps"], s["failed_steps"], s["failures"]) == (1, 1, {"max_iter": 1})
    assert s["failed_at"] == [[3 * DT, "max_iter"]]  # row 3, when and how
    assert s["relaxed_steps"] == 1
    assert s["control_energy"] == pytest.approx((1 + 4 + 0 + 9 + 1 + 4) * DT, rel=1e-12)
    assert s["energy_cost"] == s["economic_cost"] == s["control_energy"]


def test_a_constant_error_integrates_over_the_applied_steps_only():
    """|e| = 0.2 on every row of T = 8 steps: IAE = T dt |e| (the final row would add one
    more dt |e|)."""
    traj = _trajectory().iloc[[0, 1, 2, 3, 4, 5, 6, 6, 6]].reset_index(drop=True)
    traj = traj.assign(t=DT * np.arange(9), x1=2.2, x2=1.0, ref_x1=2.0, ref_x2=1.0,
                       target_index=0)
    s = summarise(traj, DT, region=REGION)
    assert s["iae"] == pytest.approx(8 * DT * 0.2, rel=1e-12)
    assert s["iae_per_state"] == pytest.approx([8 * DT * 0.2, 0.0], rel=1e-12, abs=0)
    # 0.2 is 10 % of the target 2: never within 1 %, no settling time
    only = s["iae_per_target"][0]
    assert not only["within_1pct_at_end"] and only["settling_time_s"] is None
    assert only["final_rel_error"] == pytest.approx(0.1, rel=1e-12)


def test_a_zero_target_is_measured_against_the_regions_width():
    traj = _trajectory()
    # the final x2 error 0.03 is within 1 % of the width 4 (0.04), not of 0.01 * |0| = 0
    assert summarise(traj, DT, region=REGION)["iae_per_target"][1]["within_1pct_at_end"]
    # 0.05 is not: the scale is the width, not something larger
    late = traj.assign(x2=traj["x2"].where(traj.index < 6, 0.05))
    out = summarise(late, DT, region=REGION)["iae_per_target"][1]
    assert not out["within_1pct_at_end"] and out["final_rel_error"] == pytest.approx(0.0125)
    # a target computed as zero up to rounding counts as zero
    tiny = traj.assign(ref_x2=traj["ref_x2"].where(traj.index < 3, 1e-17))
    assert summarise(tiny, DT, region=REGION)["iae_per_target"][1]["within_1pct_at_end"]
    # without a region there is no scale for it: one line naming the component
    with pytest.raises(ValueError, match=r"^summarise: target component x2 is 0; .*region=\)$"):
        summarise(traj, DT)
    X = np.array([[2.0, 0.0], [-3.0, 4.0 * ZERO_TARGET * 0.5]])
    np.testing.assert_array_equal(target_scale(X, REGION), [[2.0, 4.0], [3.0, 4.0]])
    np.testing.assert_array_equal(target_scale(X[:1, :1]), [[2.0]])


@pytest.mark.parametrize("name", ["config", "cstr", "quadtank", "quadtank_nmp", "quick",
                                  "cstr_quick", "quadtank_quick"])
def test_the_shipped_targets_keep_their_own_size_as_scale(name):
    """No shipped target has a zero component: their within-1 % test (and the tables) are
    the relative error against |x*| as before."""
    cfg = cc.load(ROOT / "config" / f"{name}.yaml")
    scenarios = [cfg["scenario"], *(cfg.get("scenarios") or {}).values()]
    X = np.array([t["x"] for scen in scenarios for t in scen.get("targets", [])], float)
    assert X.shape[0] >= 2
    np.testing.assert_array_equal(target_scale(X, cfg["region"]["x"]), np.abs(X))
