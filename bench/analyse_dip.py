"""Analysis: why the former MPC core's pump input dips to 0.08 V at t = 92 s in the main run.

In the main closed loop (``MPC(tau_1, tau_2)``, config/config.yaml) the input is 0.99, 2.02 and
1.95 V at t = 89, 90, 91 s, then 0.08, 0.15, 0.18, 0.20 V at t = 92..95 s and 1.40 V at 96 s,
while ``MPC(tau_Delta)`` stays at 1.07-1.19 V. This script reproduces the run and prints:

1. per step (t = 86..96): the applied input, the multipliers of the hard first-step constraint and
   of the geodesic equalities ``grad E_2(c_20) = 0`` of the slow segment's first right-hand-side
   path ``c_20`` (from ``x_{1,1}``), the least eigenvalue of ``E_2``'s Hessian there, the
   excess ``E_2(c_20)/d_2^2 - 1`` against an accurate distance (region-boxed, multistart,
   degree 16), the plan's worst contraction ratio under that distance, and the error of the
   Euler ``tau = 10`` prediction of the first slow step against ten steps of the plant;
2. at t = 89..91: whether a critical point of ``E_2`` exists next to ``c_20`` when ``x_{1,1}``
   has less water (a fold of the critical-point branch pins ``u_0``), and the same NLP re-solved
   with ``c_20`` started on the minimising geodesic;
3. at t = 92: the least input meeting the first-step constraint at the state reached;
4. closed-loop counterfactuals: IPOPT only, the exact (RK4) prediction model (both segments, or
   the slow one only), a cost weighted by the step length (``tau ||u||^2``), and the NLP without
   the slow segment's first constraint (``c_20`` and its geodesic equalities removed).

It analyses the former MPC core (``bench/paths_mpc.py``), where the dip happens; the implicit
core of the study (``ccmpc.control.mpc``) has no path variables to settle on such a saddle.
Run (after the pipeline has written results/metrics/): python bench/analyse_dip.py
"""

from __future__ import annotations

import copy
import sys
from pathlib import Path

import casadi as ca
import numpy as np
from paths_mpc import PATHS_CHANGE, ContractionMPC, paths_policy
from scipy.optimize import least_squares

from ccmpc import processes
from ccmpc.geodesic import MultiStartDistance, assemble_path, cgl_nodes, energy
from ccmpc.processes import make_process
from ccmpc.simulation.case import CaseSettings
from ccmpc.simulation.loop import MPCPolicy, Scenario, simulate
from ccmpc.study import config as cc
from ccmpc.study import runs as cr
from ccmpc.synthesis import metric as cm

ROOT = Path(__file__).resolve().parent.parent
STEPS = range(86, 97)


class WithoutFirstSlowPath(ContractionMPC):
    """The NLP without the slow segment's first constraint ``E(c_21) <= (1 - beta) E(c_20)``:
    ``c_20`` keeps its variables (fixed, unused) and its energy is replaced by a constant far
    above any path energy, so neither that constraint nor its geodesic equalities act."""

    def __init__(self, *args, **kwargs):
        segments, index, self._skip = args[1], 0, set()
        for i, seg in enumerate(segments):
            if i > 0:
                self._skip.add(index)
                index += 1
            index += seg.N
        self._calls = 0
        super().__init__(*args, **kwargs)

    def _path(self, x0, xs, M, add, g, lbg, ubg, kkt):
        k, self._calls = self._calls, self._calls + 1
        if k not in self._skip:
            return super()._path(x0, xs, M, add, g, lbg, ubg, kkt)
        mid = np.tile(self.path_bounds.mean(axis=1), self.D - 1)
        add(ca.SX.sym("unused", mid.size), mid, mid, "path")
        return ca.SX(1e6)


class SlowExact:
    """Prediction model: the plant's Euler step for ``tau <= dt``, RK4 (``exact``) above."""

    def __init__(self, plant_cfg: dict):
        self.dt = float(plant_cfg["dt"])
        self.euler = make_process(plant_cfg["model"], plant_cfg["params"], "euler")
        self.exact = make_process(plant_cfg["model"], plant_cfg["params"], "exact")
        self.n, self.m = self.euler.n, self.euler.m

    def _pick(self, tau: float):
        return self.euler if tau <= self.dt + 1e-12 else self.exact

    def casadi_step(self, tau: float):
        return self._pick(tau).casadi_step(tau)

    def step(self, x, u, tau: float):
        return self._pick(tau).step(x, u, tau)

    def equilibrium_input(self, x_star):
        return self.euler.equilibrium_input(x_star)


def record(mpc: ContractionMPC) -> list[dict]:
    """Keep every solve's NLP solution and multipliers."""
    log: list[dict] = []
    solve = mpc.solve

    def wrapped(x, x_star, u_star=None, t=0.0):
        res = solve(x, x_star, u_star, t=t)
        w, p = mpc._last_sol
        warm = mpc._warm or {}
        log.append({"x": np.array(x), "w": np.array(w), "p": np.array(p), "res": res,
                    "lam_g": warm.get("lam_g"), "lam_x": warm.get("lam_x")})
        return res

    mpc.solve = wrapped
    return log


def closed_loop(cfg: dict, policy: MPCPolicy):
    plant = processes.process_from(cfg, "plant")
    log = record(policy.mpc)
    result = simulate(plant, policy, Scenario.from_config(cfg["scenario"]),
                      float(cfg["plant"]["dt"]), cfg["bounds"]["u"])
    return result.trajectory, log


def main() -> None:
    cfg = cc.load(sys.argv[1] if len(sys.argv) > 1 else ROOT / "config" / "config.yaml")
    spec = cr.run_spec(cfg, "main").as_dict()
    case = cr.case_config(cfg, "main")
    # the dip is the former core's (path variables, absolute plan constraints, degree 4); the
    # study's implicit core has none (the findings in docs/, "The dip at t = 92 s")
    case["mpc"].update(PATHS_CHANGE)
    metrics = [cm.load(ROOT / f) for f in spec["metric_files"]]
    region = np.asarray(cfg["region"]["x"], float)
    rate = np.sqrt(1.0 - spec["segments"][0]["beta"])
    plant = processes.process_from(case, "plant")
    policy = paths_policy(spec, CaseSettings.from_config(case), metrics)
    mpc = policy.mpc
    traj, log = closed_loop(case, policy)
    x_star = traj.loc[92, ["ref_x1", "ref_x2"]].to_numpy(float)
    acc = [MultiStartDistance(m, 2, 16, region) for m in metrics]
    D = mpc.D

    z = ca.SX.sym("z", (D - 1) * 2)
    a = ca.SX.sym("a", 2)
    E2 = energy(metrics[1].M_casadi, assemble_path(a, ca.reshape(z, 2, D - 1).T, ca.DM(x_star)))
    hess, grad = ca.hessian(E2, z)
    e2 = ca.Function("e2", [z, a], [E2, grad, hess])

    def dist(i, x):
        return acc[i].fresh(np.asarray(x, float), x_star).distance

    print("1. per step: u0, multipliers, the path c20, the plan under the accurate distance")
    print("   t     u0   lam(1st)  |lam(gradE(c20)=0)|  eig_min(H c20)  c20 excess  "
          "worst plan ratio  Euler10 err x2")
    idx_u, idx_x, idx_p = mpc._idx["u"], mpc._idx["x"], mpc._idx["path"]
    for k in STEPS:
        e = log[k]
        w, lam = e["w"], e["lam_g"]
        if lam is None:  # a step whose NLP failed (the contraction controller acted)
            lam = np.full(3 + 2 * (D - 1), np.nan)
        X = np.vstack([e["x"]] + [w[s] for s in idx_x])
        U = np.array([w[s][0] for s in idx_u])
        E, _, H = (np.array(v) for v in e2(w[idx_p[1]], X[1]))
        d1 = [dist(0, X[0]), dist(0, X[1])]
        d2 = [dist(1, X[j]) for j in range(1, len(X))]
        worst = max([d1[1] / d1[0]] + [d2[j + 1] / d2[j] for j in range(len(d2) - 1)])
        xe = np.asarray(mpc.process.step(X[1], U[1:2], 10.0), float)
        xp = X[1].copy()
        for _ in range(10):
            xp = np.asarray(plant.step(xp, U[1:2], 1.0), float)
        print(f"  {k:3d} {U[0]:6.3f} {lam[2]:9.2e} {np.abs(lam[3:3 + 2 * (D - 1)]).max():12.2e}"
              f" {np.linalg.eigvalsh(H).min():16.2e} {float(E.ravel()[0]) / d2[0] ** 2 - 1:11.3f}"
              f" {worst:10.4f} (<= {rate:.4f}) {xe[1] - xp[1]:+9.3f}")

    print("2. t = 89..91: critical points of E2 near c20 with x11[0] lowered by delta (less input)")
    s_int = cgl_nodes(D)[1:-1]
    for k in (89, 90, 91):
        e = log[k]
        zc, x11 = e["w"][idx_p[1]], e["w"][idx_x[0]]
        rows = []
        for delta in (-0.005, -0.001, 0.001, 0.005):
            a1 = x11 + np.array([delta, 0.0])
            r = least_squares(lambda zz, a1=a1: np.array(e2(zz, a1)[1]).ravel(), zc,
                              jac=lambda zz, a1=a1: np.array(e2(zz, a1)[2]),
                              xtol=1e-15, ftol=1e-15, gtol=1e-15)
            rows.append(f"{delta:+.3f}: {np.abs(r.fun).max():.0e}")
        # the same NLP, c20 started on the minimising geodesic (sampled at the NLP's nodes)
        g = acc[1].fresh(x11, x_star)
        sn = g.s
        L = np.array([[np.prod([(si - sn[m]) / (sn[j] - sn[m]) for m in range(len(sn)) if m != j])
                       for j in range(len(sn))] for si in s_int])
        w0 = log[k - 1]["w"].copy()
        w0[idx_p[1]] = (L @ g.path).ravel()
        sol, _, status = mpc._run(w0, e["p"], {})
        u_new = np.array(sol["x"]).ravel()[idx_u[0]][0]
        print(f"  t={k}: min |grad E2| by delta {', '.join(rows)}; "
              f"re-solved with c20 on the geodesic: {status}, u0 = {u_new:.3f}, "
              f"cost {float(sol['f']):.3f} (recorded u0 = {e['res'].u[0]:.3f}, cost "
              f"{e['res'].cost:.3f})")

    print("3. t = 92: least input meeting the first-step contraction constraint")
    x = traj.loc[92, ["x1", "x2"]].to_numpy(float)
    d0 = dist(0, x)
    ok = [u for u in np.linspace(0.0, 3.0, 301)
          if dist(0, np.asarray(plant.step(x, np.array([u]), 1.0), float)) <= rate * d0]
    print(f"  recorded state {np.round(x, 4)}: u0 >= {ok[0]:.2f} (grid step 0.01)")

    print("4. closed-loop counterfactuals, u at t = 88..97")

    def variant(newton=None, disc=None, cost=None, cls=ContractionMPC, model=None):
        c = copy.deepcopy(case)
        if newton is not None:
            c["mpc"]["newton"] = newton
        if disc is not None:
            c["mpc"]["discretisation"] = disc
        settings = CaseSettings.from_config(c)
        pol = paths_policy(spec, settings, metrics)
        if cost is None and cls is ContractionMPC and model is None:
            return c, pol
        m = pol.mpc
        new = cls(model or m.process, m.segments, m.x_bounds, m.u_bounds,
                  path_bounds=m.path_bounds, cost=cost or settings.cost.stage_cost(),
                  geodesic_degree=m.D,
                  penalty=m.penalty, newton=m.use_newton)
        return c, MPCPolicy(new, fallback=pol.fallback, name="mpc")

    base = traj["u"].to_numpy()
    rows = {"recorded config": base}
    for name, kw in (
        ("mpc.newton: false", {"newton": False}),
        ("mpc.discretisation: exact", {"disc": "exact"}),
        ("slow segment RK4, first step Euler", {"model": SlowExact(cfg["plant"])}),
        ("cost tau ||u||^2", {"cost": lambda x, u, tau: tau * ca.sumsqr(u)}),
        ("without slow constraint 1 (c20)", {"cls": WithoutFirstSlowPath}),
    ):
        c, pol = variant(**kw)
        tr, _ = closed_loop(c, pol)
        fb = tr.index[tr["fallback"].astype(bool)].tolist()
        rows[name + (f" [fallback at t={fb}]" if fb else "")] = tr["u"].to_numpy()
    for name, u in rows.items():
        print(f"  {name:55s} " + " ".join(f"{v:5.2f}" for v in u[88:98]))


if __name__ == "__main__":
    main()
