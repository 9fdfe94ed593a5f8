"""Benchmark: equal effort and equal lookahead side by side in one run.

On the priced scenario (config ``scenarios.priced``) and on the paper's, the main MPC(1,10)
(4 decisions, 31 s ahead), MPC(1) with N = 4 (4 decisions, 4 s ahead: the ``short_horizon``
baseline) and MPC(1) with N = 31 (31 decisions, 31 s ahead: ``single_timescale``), one after
the other in this process: per-step solve time (median, p95) and the closed loop's energy cost.
The pipeline's ``equal_effort.csv`` has the same runs, timed while other jobs run beside them.
Run: python bench/bench_equal_effort.py [config.yaml]
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

from bench_mpc import load_or_synthesise

from ccmpc.simulation.case import run_case
from ccmpc.study import config as cc
from ccmpc.study import runs as cr

ROOT = Path(__file__).resolve().parent.parent
BASES = ("main", "baseline-short_horizon", "baseline-single_timescale")


def main() -> None:
    cfg = cc.load(sys.argv[1] if len(sys.argv) > 1 else ROOT / "config" / "config.yaml")
    priced = [sid for sid, s in cfg.get("scenarios", {}).items() if s.get("price")]
    if not priced or not {"short_horizon", "single_timescale"} <= set(cfg["baselines"]):
        sys.exit("bench_equal_effort: needs a scenario with a price and the short_horizon and "
                 "single_timescale baselines")
    sid = priced[0]
    cfg["scenarios"][sid]["runs"] = [b for b in BASES]
    print(f"{'scenario':<9} {'method':<12} {'N':>3} {'ahead':>6} {'median ms':>10} "
          f"{'p95 ms':>8} {'energy cost':>12} {'vs main':>8} {'IAE':>8} {'relaxed':>7} "
          f"{'wall s':>7}")
    for scen in ("paper", sid):
        first = None
        for base in BASES:
            rid = (base if scen == "paper"
                   else cr.compose_run_id("scenario", scenario=sid, base=base))
            spec = cr.run_spec(cfg, rid).as_dict()
            metrics = [load_or_synthesise(cfg, s["tau"], s["beta"]) for s in spec["segments"]]
            t0 = time.perf_counter()
            _, s = run_case(spec, cr.case_config(cfg, rid), metrics)
            wall = time.perf_counter() - t0
            segs = spec["segments"]
            name = "MPC(" + ",".join(cr.fmt(x["tau"]) for x in segs) + ")"
            first = first or s["energy_cost"]
            print(f"{scen:<9} {name:<12} {sum(x['N'] for x in segs):>3} "
                  f"{cr.predicted_steps(segs, cfg['plant']['dt']) * cfg['plant']['dt']:>6g} "
                  f"{1e3 * s['solve_time_s']['median']:>10.2f} "
                  f"{1e3 * s['solve_time_s']['p95']:>8.2f} {s['energy_cost']:>12.1f} "
                  f"{s['energy_cost'] / first:>8.3f} {s['iae']:>8.2f} {s['relaxed_steps']:>7d} "
                  f"{wall:>7.1f}", flush=True)


if __name__ == "__main__":
    main()
