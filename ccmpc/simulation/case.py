"""One closed-loop case from its config: the config parsed once into :class:`CaseSettings`, and
from its typed pieces the policy (MPC or baseline), plant, perturbations, summary and audit."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd

from ccmpc import codegen
from ccmpc.control.economics import CostSettings, PriceProfile
from ccmpc.control.settings import EconomicMPCSettings, MarginSettings, MPCSettings
from ccmpc.geodesic import DEFAULT_DEGREE, BoxGeodesicSolver, MultiStartDistance
from ccmpc.processes import make_process, params_with_defaults
from ccmpc.processes.base import Process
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
    "CaseSettings", "build_policy", "compile_summary", "empty_trajectory", "margin_summary",
    "perturbations_from", "run_case",
]


@dataclass(frozen=True)
class CaseSettings:
    """A closed-loop case's config parsed once (:meth:`from_config`): the typed pieces the
    run's constructors take, so that none of them reads the config.

    Attributes
    ----------
    plant : Process
        The plant (``plant``, with its own ``discretisation``).
    model : Process
        The MPC's prediction model (``mpc.discretisation``).
    x_bounds, u_bounds : (n, 2), (m, 2) arrays
        The sets ``X`` and ``U`` (``bounds``).
    region : (n, 2) array
        The certified region whose paths define every distance (``region.x``).
    dt : float
        The sampling period ``tau_Delta`` (``plant.dt``).
    scenario : Scenario
        Initial state, end time and targets (``scenario``).
    cost : CostSettings
        The economic cost ``l`` (``mpc.cost``, ``u_ref``, ``u_scale``).
    price : PriceProfile or None
        The scenario's known price (``scenario.price``).
    mpc : MPCSettings
        The MPC's options (``mpc:``), the margin's among them.
    economic : EconomicMPCSettings
        The options the unconstrained economic MPC shares (``mpc:``).
    audit_degree : int
        Degree of the audit's own distance (``audit.geodesic_degree``).
    exact : Process or None
        The nominal ODE's flow (the ``exact`` discretisation) on whose paths the model-error
        bound is evaluated; None without the margin.
    disturbance : Disturbance or None
        A robustness case's unmeasured disturbance (``perturbation``).
    noise : MeasurementNoise or None
        A robustness case's measurement noise (``perturbation``).
    """

    plant: Process
    model: Process
    x_bounds: np.ndarray
    u_bounds: np.ndarray
    region: np.ndarray
    dt: float
    scenario: Scenario
    cost: CostSettings
    price: PriceProfile | None
    mpc: MPCSettings
    economic: EconomicMPCSettings
    audit_degree: int
    exact: Process | None = None
    disturbance: Disturbance | None = None
    noise: MeasurementNoise | None = None

    @property
    def margin(self) -> MarginSettings:
        """The model-error margin (``mpc.margin``)."""
        return self.mpc.margin

    @classmethod
    def from_config(cls, cfg: Mapping[str, Any]) -> CaseSettings:
        """The settings of a validated case config (:func:`ccmpc.study.runs.case_config`, or
        a whole study config: the paper's scenario, no perturbation)."""
        mpc = MPCSettings.from_config(cfg["mpc"])
        plant = cfg["plant"]

        def process(discretisation: str) -> Process:
            return make_process(plant["model"], plant["params"], discretisation,
                                plant.get("module"))

        disturbance, noise = perturbations_from(cfg)
        return cls(plant=process(plant["discretisation"]), model=process(mpc.discretisation),
                   x_bounds=_fixed(cfg["bounds"]["x"]), u_bounds=_fixed(cfg["bounds"]["u"]),
                   region=_fixed(cfg["region"]["x"]), dt=float(plant["dt"]),
                   scenario=Scenario.from_config(cfg["scenario"]),
                   cost=CostSettings.from_config(cfg["mpc"]),
                   price=PriceProfile.from_config(cfg["scenario"].get("price")), mpc=mpc,
                   economic=EconomicMPCSettings.from_config(cfg["mpc"]),
                   audit_degree=int(cfg["audit"]["geodesic_degree"]),
                   exact=process("exact") if mpc.margin.enabled else None,
                   disturbance=disturbance, noise=noise)


def _fixed(value: Any) -> np.ndarray:
    """``value`` as a read-only float array (the record's sets are shared by its consumers)."""
    out = np.array(value, float)
    out.setflags(write=False)
    return out


def perturbations_from(cfg: Mapping[str, Any]) -> tuple[Disturbance | None,
                                                        MeasurementNoise | None]:
    """The unmeasured disturbance and the measurement noise of a robustness run (the case
    slice's ``perturbation``, :func:`ccmpc.study.runs.case_config`), each ``None`` if absent."""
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


def build_policy(spec: dict, case: CaseSettings, metrics: list[Any]) -> Policy:
    """The policy of a run (:mod:`ccmpc.study.runs`) from its parsed settings and certified
    metrics, in segment order.

    ``metrics[i]`` is the metric of ``spec['segments'][i]`` (a list with one metric per segment;
    the same object may repeat).
    """
    from ccmpc.control.contraction import ContractionController
    from ccmpc.control.economic import EconomicMPC
    from ccmpc.control.mpc import ImplicitContractionMPC
    from ccmpc.control.result import Segment

    if not isinstance(case, CaseSettings):
        raise TypeError("build_policy: needs the case's CaseSettings (CaseSettings.from_config), "
                        f"got {type(case).__name__}")
    fallback = ContractionController(metrics[0], case.plant.equilibrium_input, case.u_bounds,
                                     n=case.plant.n, box=case.region)
    if spec["controller"] == "contraction_controller":
        return ContractionPolicy(fallback)
    segs = [
        Segment(s["tau"], s["N"], s["beta"], m)
        for s, m in zip(spec["segments"], metrics, strict=True)
    ]
    if spec["controller"] == "unconstrained":  # holds its last input when a solve fails
        mpc = EconomicMPC(case.model, segs, case.x_bounds, case.u_bounds,
                          cost=case.cost.stage_cost(), price=case.price, settings=case.economic)
        return MPCPolicy(mpc, fallback=None, name=spec["controller"])
    mpc = ImplicitContractionMPC(case.model, segs, case.x_bounds, case.u_bounds,
                                 path_bounds=case.region, cost=case.cost.stage_cost(),
                                 price=case.price, settings=case.mpc,
                                 model_error=_model_error(case, metrics[0]))
    return MPCPolicy(mpc, fallback=fallback, name=spec["controller"])


def _model_error(case: CaseSettings, metric: Any) -> Any:
    """The first segment's certified model-error bound with the margin (``mpc.margin``), else
    None."""
    from ccmpc.synthesis.model_error import ModelErrorBound

    if not case.margin.enabled:
        return None
    doc = getattr(metric, "doc", {}).get("model_error")
    if doc is None:
        raise ValueError(f"{metric.source}: mpc.margin needs the metric's model_error "
                         "bound (synthesise the metric again)")
    # the nominal ODE's flow: the bound's path form evaluates its derivative on the path
    return ModelErrorBound(doc, metric.source, model=case.model, plant=case.exact)


def _path_box(metrics: list[Any]) -> np.ndarray | None:
    """Intersection of the boxes where the metrics are positive definite (``pd_box``), if any."""
    boxes = [np.asarray(m.pd_box, float) for m in metrics if getattr(m, "pd_box", None) is not None]
    if not boxes:
        return None
    return np.column_stack([np.max([b[:, 0] for b in boxes], axis=0),
                            np.min([b[:, 1] for b in boxes], axis=0)])


def run_case(spec: dict, cfg: Mapping[str, Any], metrics: list[Any]) -> tuple[SimResult, dict]:
    """Build, simulate, summarise and audit one run; returns the result and its summary.

    The case config is parsed here, once (:meth:`CaseSettings.from_config`). The summary's
    ``compiled`` and ``compiled_reason`` (:func:`compile_summary`) say whether the run's CasADi
    functions ran compiled to C, and why not: its solve times depend on it.
    """
    case = CaseSettings.from_config(cfg)
    with codegen.recording() as record:
        result, summary, policy = _run_and_summarise(spec, case, metrics)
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


def _run_and_summarise(spec: dict, case: CaseSettings, metrics: list[Any]) -> tuple[
        SimResult, dict, Policy]:
    policy = build_policy(spec, case, metrics)
    beta = spec["segments"][0]["beta"]
    dist = BoxGeodesicSolver(metrics[0].M_casadi, case.plant.n, DEFAULT_DEGREE, case.region)
    result = simulate(case.plant, policy, case.scenario, case.dt, case.u_bounds, distance=dist,
                      beta=beta, disturbance=case.disturbance, noise=case.noise)
    summary = summarise(result.trajectory, case.dt, case.cost.stage_cost(), case.price,
                        region=case.region)
    ub = case.u_bounds
    U = result.trajectory.iloc[:-1][input_names(result.trajectory)].to_numpy(float)
    summary["inputs_in_U"] = bool(np.all(np.isfinite(U)) and np.all(U >= ub[:, 0])
                                  and np.all(U <= ub[:, 1]))
    audit_solver = MultiStartDistance(metrics[0], case.plant.n, case.audit_degree, case.region)
    margin = margin_summary(policy, case.margin, metrics[0], beta)
    aud = audit(result.trajectory, audit_solver, beta, u_bounds=case.u_bounds,
                ball_radius=margin["ball_radius"] if margin["enabled"] else 0.0,
                at_target=float(np.sqrt(case.mpc.energy_floor)))
    result.trajectory["audit_distance"] = aud.pop("audit_distance")
    summary["audit"] = aud
    summary["margin"] = margin
    summary["audit_fraction"] = aud["audit_fraction"]
    return result, summary, policy


def margin_summary(policy: Policy, margin: MarginSettings, metric: Any, beta: float) -> dict:
    """The model-error margin of a run (``mpc.margin``): its settings, the rates, the
    declared disturbance's effect ``dbar = gain |S^-1 wbar|_2`` on one step and the invariant ball's
    radius ``r = dbar / (sqrt(1 - beta) - sqrt(1 - beta_c))``, and the per-step ``Gamma_x``
    (median and largest over the solved steps)."""
    wbar = margin.disturbance_bound
    out = {"enabled": margin.enabled and isinstance(policy, MPCPolicy)
           and hasattr(policy.mpc, "margin_log"),
           "constraint_beta": margin.constraint_beta, "metric_beta": margin.metric_beta,
           "disturbance_bound": None if wbar is None else list(wbar), "ball_radius": 0.0}
    if not out["enabled"]:
        out["enabled"] = False
        return out
    bound = (metric.doc or {}).get("model_error", {})
    rate_d = float(np.sqrt(1.0 - beta))
    rate_c = float(policy.mpc.rate_c)
    wbar = np.asarray(wbar or np.zeros(metric.n), float)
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
