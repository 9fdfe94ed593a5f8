"""Stage-1 SOS synthesis (min:sos) of (tractable_con): time, problem size, margin and status.

Run as ``python bench/bench_synthesis.py`` (``make bench``); prints a plain-text table for
``tau`` in {1, 10} s, ``beta = 0.3`` and both objectives, with the default ``synthesis`` config
(W_degree 2, L_degree 4, margin 1e-3). ``--sweep`` adds the sweep grid ``tau`` in {1, 5, 10, 20}
x ``beta`` in {0.1, 0.3, 0.5}; ``--set KEY=VALUE`` overrides a synthesis key (JSON value), e.g.
``--set W_degree=4 --set L_degree=6``. Target: each certificate within 10 s on 2 cores. The
CSTR (``ccmpc.processes.cstr``, its region ``c_A in [0.2, 0.8]``, ``T in [330, 370]``) follows
at ``(tau, beta) = (0.05, 0.1)``, ``(0.25, 0.3)`` and ``(0.05, 0.3)`` (expected: no certificate).
Importing the module has no side effects.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

if __package__ in (None, ""):  # run as a script from anywhere: make ``ccmpc`` importable
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from ccmpc.processes import CoupledTanks, make_process  # noqa: E402
from ccmpc.status import ArtifactStatus  # noqa: E402
from ccmpc.synthesis import dccm as metrics  # noqa: E402

REGION = {"x": [[0.5, 10.0], [0.5, 10.0]]}
CSTR_REGION = {"x": [[0.2, 0.8], [330.0, 370.0]]}
BASE = {"W_degree": 2, "L_degree": 4, "objective": "condition_number", "margin": 1.0e-3}
TARGET_S = 10.0


def run(tau: float, beta: float, synthesis: dict, process: str = "coupled_tanks") -> dict:
    """One synthesis with wall-clock timing; returns the row of the table."""
    if process == "cstr":
        proc, region = make_process("cstr", {}), CSTR_REGION
    else:
        proc, region = CoupledTanks(), REGION
    t0 = time.perf_counter()
    doc = metrics.synthesise(proc, tau, beta, region, synthesis)
    wall = time.perf_counter() - t0
    size = doc["problem_size"]
    grams = {k: list(v.values()) for k, v in size["gram_sizes"].items()}
    mb = doc["m_bounds"]
    return {
        "process": process,
        "tau": tau,
        "beta": beta,
        "objective": synthesis["objective"],
        "status": doc["status"],
        "wall_s": wall,
        "solver_s": doc["solver"]["solve_time_s"],
        "phases": "+".join(f"{p['phase'][:4]}:{p['status']}" for p in doc["solver"]["phases"]),
        "iters": doc["solver"]["iterations"],
        "grams": grams,
        "n_vars": size["n_scalar_variables"],
        "n_eq": size["n_equalities"],
        "r": doc["margin"]["imposed"],
        "r_cert": doc["margin"]["certified"],
        "min_eig": doc["margin"]["sampled_min_eig_Omega"],
        "m_lo": doc["m_lo"],
        "m_hi": doc["m_hi"],
        "cond": mb.get("cond_W"),
        "obj": doc["objective"]["value"],
        "max_K": doc["objective"].get("sampled", {}).get("max_norm_K"),
    }


def fmt(v: object) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sweep", action="store_true", help="also the sweep grid of (tau, beta)")
    ap.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a synthesis key (JSON value)",
    )
    args = ap.parse_args(argv)
    base = dict(BASE)
    for item in args.set:
        key, _, value = item.partition("=")
        base[key] = json.loads(value)
    cases = [(tau, 0.3, obj, "coupled_tanks") for tau in (1.0, 10.0) for obj in metrics.OBJECTIVES]
    if args.sweep:
        cases += [
            (tau, beta, "condition_number", "coupled_tanks")
            for tau in (1.0, 5.0, 10.0, 20.0)
            for beta in (0.1, 0.3, 0.5)
            if (tau, beta) not in ((1.0, 0.3), (10.0, 0.3))
        ]
    cases += [(0.05, 0.1, "condition_number", "cstr"), (0.25, 0.3, "condition_number", "cstr"),
              (0.05, 0.3, "condition_number", "cstr")]
    print(f"synthesis config: {json.dumps(base)}  region: tanks {REGION['x']}, "
          f"cstr {CSTR_REGION['x']}")
    cols = [
        "process",
        "tau",
        "beta",
        "objective",
        "status",
        "wall_s",
        "solver_s",
        "iters",
        "phases",
        "n_vars",
        "n_eq",
        "r",
        "r_cert",
        "min_eig",
        "m_lo",
        "m_hi",
        "cond",
        "obj",
        "max_K",
        "grams",
    ]
    print("\t".join(cols))
    slow = []
    for tau, beta, obj, proc in cases:
        row = run(tau, beta, {**base, "objective": obj}, proc)
        print("\t".join(fmt(row[c]) for c in cols), flush=True)
        if row["status"] == ArtifactStatus.OPTIMAL and row["wall_s"] > TARGET_S:
            slow.append(f"{proc} tau={tau:g} beta={beta:g} {obj}: {row['wall_s']:.1f} s")
    print(
        f"target <= {TARGET_S:g} s per certificate: "
        + ("met" if not slow else "MISSED: " + "; ".join(slow))
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
