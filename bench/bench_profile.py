"""Profile: where a step of the main MPC's solve goes.

Runs the main closed loop (config/config.yaml: the implicit core) with timers around the parts
of a solve and splits the solve time of all steps, each part counted without the parts it calls:
compiled geodesic evaluations (the batched Newton step and energies of ``SquaredDistance``),
compiled KKT evaluations (the active-set Newton step), other compiled evaluations (the careful
geodesic method's pointwise integrand, other solvers), dense linear algebra (LAPACK through
NumPy/SciPy), IPOPT and the SQP (cold and relaxed steps; their own evaluations included), and
the Python that remains (NumPy glue, checks, bookkeeping).
Run: python bench/bench_profile.py [config] [run id]
"""

from __future__ import annotations

import sys
import time
from collections import defaultdict
from pathlib import Path

import numpy as np
from bench_mpc import load_or_synthesise

import ccmpc.control.kkt as kkt
import ccmpc.geodesic as geo
from ccmpc import codegen, processes
from ccmpc.simulation.case import CaseSettings, build_policy
from ccmpc.simulation.loop import Scenario
from ccmpc.study import config as cc
from ccmpc.study import runs as cr

ROOT = Path(__file__).resolve().parent.parent
TIMES: dict[str, float] = defaultdict(float)
CALLS: dict[str, int] = defaultdict(int)
_stack: list[float] = []


def timed(group: str, fn):
    def wrapper(*a, **k):
        _stack.append(0.0)
        t0 = time.perf_counter()
        try:
            return fn(*a, **k)
        finally:
            dt = time.perf_counter() - t0
            child = _stack.pop()
            TIMES[group] += dt - child
            CALLS[group] += 1
            if _stack:
                _stack[-1] += dt
    return wrapper


def evaluator_group(name: str) -> str:
    if "ccmpc_geodesic" in name:  # mapped functions are named map<B>_<name>
        return "compiled geodesic steps"
    if "ccmpc_kkt" in name:
        return "compiled KKT evaluations"
    return "other compiled evaluations"


class _SolverTimer:
    def __init__(self, solver, group):
        self.solver, self.group = solver, group

    def __call__(self, *a, **k):
        return timed(self.group, self.solver)(*a, **k)

    def stats(self):
        return self.solver.stats()


def install(mpc) -> None:
    call = codegen.Evaluator.__call__

    def ev_call(self):
        return timed(evaluator_group(self.name), call)(self)
    codegen.Evaluator.__call__ = ev_call
    for mod, names in ((np.linalg, ("cholesky", "solve", "eigh", "eigvalsh", "lstsq")),
                       (kkt, ("dgesv",)), (geo.solvers, ("dpotrf", "dpotrs"))):
        for name in names:
            setattr(mod, name, timed("dense linear algebra", getattr(mod, name)))
    mpc.solver = _SolverTimer(mpc.solver, "IPOPT")
    mpc.solver_cold = _SolverTimer(mpc.solver_cold, "IPOPT")
    if getattr(mpc, "solver_sqp", None) is not None:
        mpc.solver_sqp = _SolverTimer(mpc.solver_sqp, "SQP (sqpmethod, qrqp)")


def main() -> None:
    cfg = cc.load(sys.argv[1] if len(sys.argv) > 1 else ROOT / "config" / "config.yaml")
    run_id = sys.argv[2] if len(sys.argv) > 2 else "main"
    spec = cr.run_spec(cfg, run_id).as_dict()
    case = cr.case_config(cfg, run_id)
    # the study's stage-1 artifacts, or synthesised here as stage 1 would (a fresh checkout)
    metrics = [load_or_synthesise(cfg, s["tau"], s["beta"]) for s in spec["segments"]]
    mpc = build_policy(spec, CaseSettings.from_config(case), metrics).mpc
    plant = processes.process_from(case, "plant")
    scen = Scenario.from_config(case["scenario"])
    dt = float(case["plant"]["dt"])
    install(mpc)
    solve = timed("Python (glue, checks)", mpc.solve)
    x = scen.x0.astype(float)
    times = []
    for k in range(int(round(scen.t_end / dt))):
        x_star = scen.targets[scen.target_index(k * dt)]
        t0 = time.perf_counter()
        res = solve(x, x_star)
        times.append(time.perf_counter() - t0)
        x = np.asarray(plant.step(x, res.u, dt), float)
    total = float(np.sum(times))
    print(f"{run_id} ({mpc.__class__.__name__}): {len(times)} steps, median "
          f"{1e3 * np.median(times):.2f} ms, mean {1e3 * total / len(times):.2f} ms per step "
          f"(timers included)")
    for group in ("compiled geodesic steps", "compiled KKT evaluations",
                  "other compiled evaluations", "dense linear algebra", "IPOPT",
                  "SQP (sqpmethod, qrqp)", "Python (glue, checks)"):
        t = TIMES.get(group, 0.0)
        print(f"  {group:<28} {1e3 * t / len(times):8.3f} ms/step  {100 * t / total:5.1f} %  "
              f"({CALLS.get(group, 0)} calls)")


if __name__ == "__main__":
    main()
