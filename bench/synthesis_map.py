"""Where a study's SOS programme (min:sos) has a certificate: a map over ``tau`` x ``beta``.

Run as ``python bench/synthesis_map.py CONFIG --tau 1 5 10 --beta 0.05 0.1 0.3``: for each pair
the study's own process, region, bounds and ``synthesis`` settings (one ``synthesise`` call, as
stage 1 makes it, without the model-error bound) and a line with the status, ``cond W``
(``m_hi / m_lo``), the wall time and the problem's size (scalar variables, Gram blocks). Any
process: nothing here names one. ``--set KEY=VALUE`` overrides a ``synthesis`` key (a JSON
value, e.g. ``--set L_degree=4``); ``--json FILE`` also writes the rows.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

if __package__ in (None, ""):  # run as a script from anywhere: make ``ccmpc`` importable
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from ccmpc import io  # noqa: E402
from ccmpc.processes import make_process  # noqa: E402
from ccmpc.status import ArtifactStatus  # noqa: E402
from ccmpc.study import config as study_config  # noqa: E402
from ccmpc.synthesis import dccm  # noqa: E402


def row(cfg: dict, tau: float, beta: float) -> dict:
    """One synthesis of the study ``cfg`` at ``(tau, beta)``, timed."""
    plant = cfg["plant"]
    process = make_process(plant["model"], plant["params"], "euler")
    t0 = time.perf_counter()
    doc = dccm.synthesise(process, tau, beta, cfg["region"], cfg["synthesis"],
                          bounds=cfg["bounds"], plant=plant, threads=1)
    wall = time.perf_counter() - t0
    ok = doc["status"] == ArtifactStatus.OPTIMAL
    size = doc.get("problem_size") or {}
    return {"tau": tau, "beta": beta, "status": doc["status"], "wall_s": round(wall, 2),
            "cond_W": round(doc["m_hi"] / doc["m_lo"], 3) if ok and doc.get("m_lo") else None,
            "n_variables": size.get("n_scalar_variables"),
            "gram_sizes": {k: sorted(v.values(), reverse=True)
                           for k, v in (size.get("gram_sizes") or {}).items()}}


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("config", help="a study config, e.g. config/quadtank.yaml")
    ap.add_argument("--tau", type=float, nargs="+", required=True)
    ap.add_argument("--beta", type=float, nargs="+", required=True)
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="override a synthesis key (JSON value)")
    ap.add_argument("--json", help="also write the rows to this JSON file")
    args = ap.parse_args(argv)
    cfg = study_config.load(args.config)
    for item in args.set:
        key, _, value = item.partition("=")
        cfg["synthesis"][key] = json.loads(value)
    rows = []
    print(f"{'tau':>7} {'beta':>6} {'status':<22} {'cond W':>9} {'wall s':>7} {'vars':>6}  grams")
    for tau in args.tau:
        for beta in args.beta:
            r = row(cfg, tau, beta)
            rows.append(r)
            cond = f"{r['cond_W']:.3g}" if r["cond_W"] is not None else "-"
            print(f"{tau:7g} {beta:6g} {r['status']:<22} {cond:>9} {r['wall_s']:7.2f} "
                  f"{r['n_variables'] or '-':>6}  {r['gram_sizes'].get('lmi', '')}", flush=True)
    if args.json:
        io.write_json_atomic(args.json, {"config": args.config, "rows": rows})  # durable


if __name__ == "__main__":
    main()
