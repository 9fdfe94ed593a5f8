"""Benchmark: the paper's Table I side by side in one run, with today's and the former cores.

Per-step solve time of MPC(tau_1, tau_2) and MPC(tau_Delta) at the same k_hat on the paper's
closed-loop scenario, with their ratio, for the study's core (cold steps by the SQP,
``mpc.nlp_solver: sqpmethod``) and the same core with IPOPT for its cold steps (``ipopt``, the
core before the SQP); the same MPC(tau_1, tau_2) as a straightforward CasADi ``Opti`` + IPOPT
formulation (bench/opti_mpc.py) runs beside them. ``BENCH_PATHS=1`` adds the former
path-variable core (bench/paths_mpc.py). ``BENCH_REPEATS=k`` runs every closed loop ``k`` times:
each figure is the median over the runs. Last, the model-error margin's cost (the main MPC on
the exact plant with and without it) and the single-timescale MPC at the config's largest
``scaling.k_hat``. Uses the stage-1 metrics in results/metrics/ when they
exist (run the pipeline first for the exact artifacts), otherwise synthesises them here.
Run: python bench/bench_mpc.py [config.yaml]
"""

from __future__ import annotations

import os

# One core per closed loop, as the pipeline's jobs run (ccmpc.jobserver): a threaded BLAS only
# spins beside the tiny matrices of a step. Set before NumPy loads; the caller's setting wins.
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import statistics  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

from opti_mpc import run_opti_case  # noqa: E402
from paths_mpc import PATHS_CHANGE, run_paths_case  # noqa: E402

from ccmpc import processes  # noqa: E402
from ccmpc.simulation.case import run_case  # noqa: E402
from ccmpc.status import ArtifactStatus  # noqa: E402
from ccmpc.study import config as cc  # noqa: E402
from ccmpc.study import runs as cr  # noqa: E402
from ccmpc.synthesis import dccm as cm  # noqa: E402
from ccmpc.synthesis.metric import Metric  # noqa: E402
from ccmpc.synthesis.model_error import model_error_bound  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent


def load_or_synthesise(cfg: dict, tau: float, beta: float):
    # the study's own stage-1 artifact (under its workdir: the tanks', CSTR's and quadruple
    # tank's metrics share file names)
    path = ROOT / cfg.get("workdir", ".") / cr.metric_file(tau, beta)
    if path.exists():
        return cm.load(path)
    process = processes.process_from(cfg, "mpc")
    doc = cm.synthesise(process, tau, beta, cfg["region"], cfg["synthesis"],
                        bounds=cfg["bounds"], plant=cfg["plant"])
    if doc["status"] == ArtifactStatus.OPTIMAL:  # its model-error bound, as stage 1 adds it
        plant = cfg["plant"]
        exact = processes.make_process(plant["model"], plant["params"], "exact",
                                       plant.get("module"))
        me = {k: v for k, v in cfg["model_error"].items() if k != "recheck_samples"}
        doc["model_error"] = model_error_bound(Metric(doc, "<bench>"), process, exact,
                                               cfg["region"]["x"], cfg["bounds"]["u"], **me)
    # through the artifact and its checked loader, in a private file (mkstemp: 0600, a fresh
    # name nobody can plant or race), removed after
    fd, out = tempfile.mkstemp(prefix=f"ccmpc_bench_tau{cr.fmt(tau)}_beta{cr.fmt(beta)}_",
                               suffix=".json")
    os.close(fd)
    try:
        cm.write(out, doc)
        return cm.load(out)
    finally:
        Path(out).unlink(missing_ok=True)


def main() -> None:
    cfg = cc.load(sys.argv[1] if len(sys.argv) > 1 else ROOT / "config" / "config.yaml")
    mpc0 = dict(cfg["mpc"])
    both = ("main", "baseline-single_timescale")
    variants = [("", {}, run_case, both),
                (" ipopt", {"nlp_solver": "ipopt"}, run_case, both),
                (" Opti", {}, run_opti_case, ("main",))]
    if os.environ.get("BENCH_PATHS") == "1":
        variants.append((" paths", PATHS_CHANGE, run_paths_case, both))
    repeats = max(1, int(os.environ.get("BENCH_REPEATS", "1")))
    rows = {}
    for suffix, change, run, run_ids in variants:
        for run_id in run_ids:
            cfg["mpc"] = {**mpc0, **change}
            spec = cr.run_spec(cfg, run_id).as_dict()
            metrics = [load_or_synthesise(cfg, s["tau"], s["beta"]) for s in spec["segments"]]
            times, walls = [], []
            for _ in range(repeats):
                t0 = time.perf_counter()
                res, summary = run(spec, cr.case_config(cfg, run_id), metrics)
                walls.append(time.perf_counter() - t0)
                times.append(summary["solve_time_s"])
            st = {k: statistics.median(t[k] for t in times) for k in times[0]}
            segs = spec["segments"]
            name = "MPC(" + ",".join(cr.fmt(s["tau"]) for s in segs) + ")" + suffix
            rows[(suffix, run_id)] = (name, cr.predicted_steps(segs, cfg["plant"]["dt"]), st,
                                      summary, statistics.median(walls))
    cfg["mpc"] = mpc0
    print(f"{'method':<18} {'k_hat':>5} {'mean ms':>9} {'median ms':>9} {'p95 ms':>9} "
          f"{'max ms':>9} {'solved':>7} {'relaxed':>7} {'newton':>7} {'resolved':>8} "
          f"{'plan viol':>9} {'excess':>9} {'IAE':>8} {'cost':>8} {'wall s':>7}")
    for name, k, st, summary, wall in rows.values():
        pc = summary.get("plan_check") or {"violating_steps": 0, "checked_steps": 0}
        print(f"{name:<18} {k:>5} {1e3 * st['mean']:>9.2f} {1e3 * st['median']:>9.2f} "
              f"{1e3 * st['p95']:>9.2f} {1e3 * st['max']:>9.2f} "
              f"{summary['solved_fraction']:>7.3f} {summary['relaxed_steps']:>7d} "
              f"{summary.get('newton_steps', 0):>7d} {summary.get('resolved_steps', 0):>8d} "
              f"{pc['violating_steps']:>4d}/{pc['checked_steps']:<4d} "
              f"{summary.get('plan_excess_max', float('nan')):>9.1e} {summary['iae']:>8.2f} "
              f"{summary['economic_cost']:>8.2f} {wall:>7.1f}")
    main, single = rows[("", "main")], rows[("", "baseline-single_timescale")]
    m0, s1 = main[2], single[2]
    for suffix, label in (("", "SQP cold steps"), (" ipopt", "IPOPT cold steps")):
        a, b = rows[(suffix, "main")][2], rows[(suffix, "baseline-single_timescale")][2]
        print(f"ratio MPC(tau_Delta) / MPC(tau_1,tau_2), {label}: mean "
              f"{b['mean'] / a['mean']:.1f}, median {b['median'] / a['median']:.1f}   "
              f"(paper, Table I: 3.106 s / 0.425 s = 7.3)")
    opti = rows[(" Opti", "main")][2]
    print(f"Opti + IPOPT / MPC(tau_1,tau_2): mean {opti['mean'] / m0['mean']:.1f}x "
          f"(target >= 50), p95 {opti['p95'] / m0['p95']:.1f}x (target >= 20), median "
          f"{opti['median'] / m0['median']:.1f}x; repeats {repeats}")
    print(f"targets: MPC(1,10) median <= 0.5 ms: {1e3 * m0['median']:.2f}, max <= 10 ms: "
          f"{1e3 * m0['max']:.2f} (mean {1e3 * m0['mean']:.2f}, p95 {1e3 * m0['p95']:.2f}); "
          f"MPC(1) k_hat=31 mean <= 10 ms: {1e3 * s1['mean']:.2f}; main IAE "
          f"{main[3]['iae']:.2f}, economic cost {main[3]['economic_cost']:.2f} (unchanged)")
    for suffix in ("", " ipopt"):
        for run_id in both:
            name, _, _, summary, _ = rows[(suffix, run_id)]
            print(_parts_line(name, summary))
    margin_ratio(cfg, repeats)
    longest_single(cfg, repeats)


def longest_single(cfg: dict, repeats: int) -> None:
    """The single-timescale MPC at the config's largest ``scaling.k_hat`` (the study's
    ``scaling/single-k<k_hat>`` run, when the config has one): its per-step times, medians over
    the repeats (issue 29's target at ``k_hat = 101``: a mean of at most 100 ms)."""
    singles = [r for r in cr.runs(cfg) if r.kind == "scaling" and len(r.segments) == 1]
    if not singles:
        return
    longest = max(singles, key=lambda r: cr.predicted_steps(r.segments, cfg["plant"]["dt"]))
    run_id = longest.id
    runs = _summaries(cfg, run_id, repeats)
    st = {k: statistics.median(r["solve_time_s"][k] for r in runs)
          for k in runs[0]["solve_time_s"]}
    k_hat = cr.predicted_steps(longest.segments, cfg["plant"]["dt"])
    print(f"{run_id} (MPC(1), k_hat={k_hat}): mean {1e3 * st['mean']:.1f} ms (target <= 100 at "
          f"k_hat = 101), median {1e3 * st['median']:.1f}, p95 {1e3 * st['p95']:.1f}, max "
          f"{1e3 * st['max']:.1f}; solved {runs[-1]['solved_fraction']:.3f}, IAE "
          f"{runs[-1]['iae']:.4f}")


def margin_ratio(cfg: dict, repeats: int) -> None:
    """The main MPC on the exact plant with and without the model-error margin (the study's
    ``robust-exact`` and ``robust-exact_margin`` cases, when the config has both): the median
    step of each (median over the repeats) and their ratio."""
    cases = cfg.get("robustness", {}).get("cases", {})
    if not {"exact", "exact_margin"} <= set(cases):
        return
    med = {}
    for case in ("exact", "exact_margin"):
        run_id = f"robust-{case}/main"
        runs = _summaries(cfg, run_id, repeats)
        med[case] = statistics.median(r["solve_time_s"]["median"] for r in runs)
        print(f"{run_id}: median {1e3 * med[case]:.2f} ms, mean "
              f"{1e3 * statistics.median(r['solve_time_s']['mean'] for r in runs):.2f} ms, "
              f"IAE {runs[-1]['iae']:.2f}")
    print(f"margin run / the same run without it, medians: "
          f"{med['exact_margin'] / med['exact']:.2f} (target <= 1.5)")


def _summaries(cfg: dict, run_id: str, repeats: int) -> list[dict]:
    """The summaries of ``repeats`` closed loops of the config's run ``run_id``."""
    spec = cr.run_spec(cfg, run_id).as_dict()
    metrics = [load_or_synthesise(cfg, s["tau"], s["beta"]) for s in spec["segments"]]
    return [run_case(spec, cr.case_config(cfg, run_id), metrics)[1] for _ in range(repeats)]


def _parts_line(name: str, summary: dict) -> str:
    """A run's mean time per step by part (the MPC's own counters, summary ``time_parts_s``)
    and its cold steps by reason."""
    parts = summary.get("time_parts_s")
    if not parts:
        return f"{name}: no counters"
    out = []
    for kind in ("all", "warm", "cold"):
        p = parts[kind]
        if p["steps"]:
            split = ", ".join(f"{part} {1e3 * p[part]:.2f}" for part in
                              ("distance", "linalg", "nlp", "rest"))
            out.append(f"{kind} {p['steps']} steps {1e3 * p['total']:.2f} ms ({split})")
    reasons: dict[str, int] = {}
    for _, reason in summary.get("cold_steps") or []:
        reasons[reason] = reasons.get(reason, 0) + 1
    cold = ", ".join(f"{r} {k}" for r, k in reasons.items()) or "none"
    return f"{name} per step: {'; '.join(out)}; cold: {cold}"

if __name__ == "__main__":
    main()
