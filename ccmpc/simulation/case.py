"""One closed-loop case from its config: the policy (MPC or baseline), plant, perturbations."""

from __future__ import annotations

from typing import Any

import numpy as np
import pandas as pd

from ccmpc import codegen
from ccmpc.geodesic import DEFAULT_DEGREE, BoxGeodesicSolver, MultiStartDistance
from ccmpc.simulation.audit import audit, summarise
from ccmpc.simulation.columns import input_names, trajectory_columns
from ccmpc.simulation.loop import (
    ContractionPolicy,
    Disturbance,
    MeasurementNoise,
    MPCPolicy,
    Policy,
    Scenario,
    SimResult,
    simulate,
)

__all__ = [
    "build_policy", "compile_summary", "cost_from", "empty_trajectory", "margin_summary",
    "perturbations_from", "price_from", "run_case",
]


def cost_from(cfg: dict) -> Any:
    """The MPC's economic cost ``l(x, u, tau)`` of the config (``mpc.cost``, ``u_ref``,
    ``u_scale``)."""
    from ccmpc.control.economics import make_cost

    mpc_cfg = cfg["mpc"]
    return make_cost(mpc_cfg["cost"], mpc_cfg.get("u_ref"), mpc_cfg.get("u_scale"))


def price_from(cfg: dict) -> Any:
    """The price profile of the run's scenario (``scenario.price``), or ``None``."""
    from ccmpc.control.economics import PriceProfile

    return PriceProfile.from_config(cfg["scenario"].get("price"))


def perturbations_from(cfg: dict) -> tuple[Disturbance | None, MeasurementNoise | None]:
    """The unmeasured disturbance and the measurement noise of a robustness run (the case
    slice's ``perturbation``, :func:`ccmpc.study.runs.case_config`), each ``None`` if absent."""
    from ccmpc.processes import make_process, params_with_defaults

    pert = cfg.get("perturbation") or {}
    dist = noise = None
    if pert.get("disturbance"):
        spec = pert["disturbance"]
        changed = dict(spec.get("params") or {})
        params = params_with_defaults(cfg["plant"]["model"], {**cfg["plant"]["params"], **changed})
        rate = spec.get("rate")
        dist = Disturbance(float(spec["t"]),
                           make_process(cfg["plant"]["model"], params,
                                        cfg["plant"]["discretisation"]),
                           changed, None if rate is None else np.asarray(rate, float))
    std = pert.get("noise_std")
    if std is not None and np.any(np.asarray(std, float) > 0):
        n = len(cfg["bounds"]["x"])
        noise = MeasurementNoise(np.broadcast_to(np.asarray(std, float), (n,)).copy(),
                                 int(pert.get("seed", 0)), np.asarray(cfg["bounds"]["x"], float))
    return dist, noise


def build_policy(spec: dict, cfg: dict, metrics: list[Any]) -> Policy:
    """The policy of a run (:mod:`ccmpc.study.runs`) from its certified metrics, in segment order.

    ``metrics[i]`` is the metric of ``spec['segments'][i]`` (a list with one metric per segment;
    the same object may repeat).
    """
    from ccmpc.control.contraction import ContractionController
    from ccmpc.control.economic import EconomicMPC
    from ccmpc.control.mpc import ImplicitContractionMPC
    from ccmpc.control.result import Segment
    from ccmpc.control.settings import EconomicMPCSettings, MPCSettings
    from ccmpc.processes import make_process, process_from
    from ccmpc.synthesis.model_error import ModelErrorBound

    plant = process_from(cfg, "plant")
    model = process_from(cfg, "mpc")
    u_bounds = np.asarray(cfg["bounds"]["u"], float)
    region = np.asarray(cfg["region"]["x"], float)
    fallback = ContractionController(metrics[0], plant.equilibrium_input, u_bounds, n=plant.n,
                                     box=region)
    if spec["controller"] == "contraction_controller":
        return ContractionPolicy(fallback)
    segs = [
        Segment(s["tau"], s["N"], s["beta"], m)
        for s, m in zip(spec["segments"], metrics, strict=True)
    ]
    if spec["controller"] == "unconstrained":  # holds its last input when a solve fails
        mpc = EconomicMPC(model, segs, cfg["bounds"]["x"], u_bounds, cost=cost_from(cfg),
                          price=price_from(cfg),
                          settings=EconomicMPCSettings.from_config(cfg["mpc"]))
        return MPCPolicy(mpc, fallback=None, name=spec["controller"])
    settings = MPCSettings.from_config(cfg["mpc"])
    bound = None
    if settings.margin.enabled:  # the first segment's certified model-error bound
        doc = getattr(metrics[0], "doc", {}).get("model_error")
        if doc is None:
            raise ValueError(f"{metrics[0].source}: mpc.margin needs the metric's model_error "
                             "bound (synthesise the metric again)")
        # the nominal ODE's flow: the bound's path form evaluates its derivative on the path
        exact = make_process(cfg["plant"]["model"], cfg["plant"]["params"], "exact")
        bound = ModelErrorBound(doc, metrics[0].source, model=model, plant=exact)
    mpc = ImplicitContractionMPC(model, segs, cfg["bounds"]["x"], u_bounds,
                                 path_bounds=cfg["region"]["x"], cost=cost_from(cfg),
                                 price=price_from(cfg), settings=settings, model_error=bound)
    return MPCPolicy(mpc, fallback=fallback, name=spec["controller"])


def _path_box(metrics: list[Any]) -> np.ndarray | None:
    """Intersection of the boxes where the metrics are positive definite (``pd_box``), if any."""
    boxes = [np.asarray(m.pd_box, float) for m in metrics if getattr(m, "pd_box", None) is not None]
    if not boxes:
        return None
    return np.column_stack([np.max([b[:, 0] for b in boxes], axis=0),
                            np.min([b[:, 1] for b in boxes], axis=0)])


def run_case(spec: dict, cfg: dict, metrics: list[Any]) -> tuple[SimResult, dict]:
    """Build, simulate, summarise and audit one run; returns the result and its summary.

    The summary's ``compiled`` and ``compiled_reason`` (:func:`compile_summary`) say whether the
    run's CasADi functions ran compiled to C, and why not: its solve times depend on it.
    """
    with codegen.recording() as record:
        result, summary, policy = _run_and_summarise(spec, cfg, metrics)
    summary.update(compile_summary(record, policy))
    return result, summary


def compile_summary(record: list[dict], policy: Policy) -> dict:
    """``compiled`` and ``compiled_reason`` of a run from its :func:`ccmpc.codegen.recording`:
    false with the fallbacks, with the policy's ``settings.compile`` off (``mpc.compile``), or
    when nothing was compiled (a controller without compiled functions)."""
    out = codegen.record_summary(record)
    if not record:
        out["compiled_reason"] = [{"function": "-", "reason": "this controller compiles no "
                                                              "CasADi function"}]
    settings = getattr(getattr(policy, "mpc", None), "settings", None)
    if getattr(settings, "compile", True) is False:
        out = {"compiled": False, "compiled_reason": [
            *out["compiled_reason"],
            {"function": "the MPC's functions", "reason": "not compiled: mpc.compile is false"}]}
    return out


def _run_and_summarise(spec: dict, cfg: dict, metrics: list[Any]) -> tuple[SimResult, dict,
                                                                            Policy]:
    from ccmpc.control.settings import MPCSettings
    from ccmpc.processes import process_from

    plant = process_from(cfg, "plant")
    policy = build_policy(spec, cfg, metrics)
    beta = spec["segments"][0]["beta"]
    region = np.asarray(cfg["region"]["x"], float)
    dist = BoxGeodesicSolver(metrics[0].M_casadi, plant.n, DEFAULT_DEGREE, region)
    scenario = Scenario.from_config(cfg["scenario"])
    dt = float(cfg["plant"]["dt"])
    disturbance, noise = perturbations_from(cfg)
    result = simulate(plant, policy, scenario, dt, cfg["bounds"]["u"], distance=dist, beta=beta,
                      disturbance=disturbance, noise=noise)
    summary = summarise(result.trajectory, dt, cost_from(cfg), price_from(cfg), region=region)
    ub = np.asarray(cfg["bounds"]["u"], float)
    U = result.trajectory.iloc[:-1][input_names(result.trajectory)].to_numpy(float)
    summary["inputs_in_U"] = bool(np.all(np.isfinite(U)) and np.all(U >= ub[:, 0])
                                  and np.all(U <= ub[:, 1]))
    audit_solver = MultiStartDistance(metrics[0], plant.n, cfg["audit"]["geodesic_degree"],
                                      region)
    margin = margin_summary(policy, cfg, metrics[0], beta)
    aud = audit(result.trajectory, audit_solver, beta, u_bounds=cfg["bounds"]["u"],
                ball_radius=margin["ball_radius"] if margin["enabled"] else 0.0,
                at_target=float(np.sqrt(MPCSettings.from_config(cfg["mpc"]).energy_floor)))
    result.trajectory["audit_distance"] = aud.pop("audit_distance")
    summary["audit"] = aud
    summary["margin"] = margin
    summary["audit_fraction"] = aud["audit_fraction"]
    return result, summary, policy


def margin_summary(policy: Policy, cfg: dict, metric: Any, beta: float) -> dict:
    """The model-error margin of a run (``mpc.margin``): its settings, the rates, the
    declared disturbance's effect ``dbar = gain |S^-1 wbar|_2`` on one step and the invariant ball's
    radius ``r = dbar / (sqrt(1 - beta) - sqrt(1 - beta_c))``, and the per-step ``Gamma_x``
    (median and largest over the solved steps)."""
    mg = dict(cfg["mpc"].get("margin") or {})
    out = {"enabled": bool(mg.get("enabled")) and isinstance(policy, MPCPolicy)
           and hasattr(policy.mpc, "margin_log"),
           "constraint_beta": mg.get("constraint_beta"), "metric_beta": mg.get("metric_beta"),
           "disturbance_bound": mg.get("disturbance_bound"), "ball_radius": 0.0}
    if not out["enabled"]:
        out["enabled"] = False
        return out
    bound = (metric.doc or {}).get("model_error", {})
    rate_d = float(np.sqrt(1.0 - beta))
    rate_c = float(policy.mpc.rate_c)
    wbar = np.asarray(mg.get("disturbance_bound") or np.zeros(metric.n), float)
    scale = np.asarray(bound.get("disturbance_scale", np.ones(metric.n)), float)
    delta = float(bound.get("disturbance_gain", 0.0)) * float(np.linalg.norm(wbar / scale))
    radius = 0.0 if delta == 0 else (delta / (rate_d - rate_c) if rate_d > rate_c
                                     else float("inf"))
    log = policy.mpc.margin_log
    gx = np.array([m["gamma_x"] for m in log], float)
    out.update({
        "demanded_rate": rate_d, "constraint_rate": rate_c,
        "disturbance_gain": float(bound.get("disturbance_gain", float("nan"))),
        "disturbance_step": delta, "ball_radius": radius,
        "gamma_x_median": float(np.median(gx)) if len(gx) else float("nan"),
        "gamma_x_max": float(gx.max()) if len(gx) else float("nan"),
        "gamma_u_max": (np.max([m["gamma_u"] for m in log], axis=0).tolist() if log else None),
        "bound_gamma_x_max": bound.get("gamma_x_max"),
        "steps": len(log),
    })
    return out


def empty_trajectory(n: int = 2, m: int = 1) -> pd.DataFrame:
    """A trajectory table with the standard columns and no rows (a run that did not happen)."""
    return pd.DataFrame(
        {c: pd.Series(dtype="object" if c == "status" else "float64")
         for c in trajectory_columns(n, m)}
    )
