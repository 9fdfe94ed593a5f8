"""The controllers' settings: every option with its default and meaning, the one source of
defaults (the config schema's ``mpc:`` defaults equal these), and the IPOPT options."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from typing import Any

from ccmpc.geodesic import DEFAULT_DEGREE

__all__ = [
    "FORMULATIONS",
    "NLP_SOLVERS",
    "PLAN_CONSTRAINTS",
    "PROBLEM_KEYS",
    "ContractionControllerSettings",
    "EconomicMPCSettings",
    "MPCSettings",
    "MarginSettings",
    "cold_options",
    "ipopt_options",
    "sqp_options",
]

PLAN_CONSTRAINTS = ("absolute", "relative")
"""How the later (planned) contraction constraints are imposed: ``E+ - (1 - beta) E <= s E_ref``
in energy units (``absolute``), or divided by ``E_ref = d_1(x_k, x*)^2`` (``relative``)."""

NLP_SOLVERS = ("auto", "ipopt", "sqpmethod")
"""The general NLP solvers of the implicit MPC (``mpc.nlp_solver``)."""


FORMULATIONS = ("implicit",)
"""How the distances enter the NLP: ``implicit`` (each squared distance an implicit function of
the predicted state). The former path-variable formulation lives in ``bench/paths_mpc.py``."""

PROBLEM_KEYS = ("cost", "u_ref", "u_scale", "beta", "segments")
"""Keys of the config's ``mpc:`` section that state the problem (the cost, the horizon), not an
option of the solver: :meth:`MPCSettings.from_config` leaves them to the caller."""


def ipopt_options(max_iter: int, tol: float, extra: Mapping[str, Any] | None = None) -> dict:
    """CasADi ``nlpsol`` options of the MPCs' IPOPT solves (warm-started), ``extra`` last.

    ``extra`` holds further ``nlpsol`` options passed through as they are (e.g.
    ``{"ipopt.linear_solver": "ma27"}``), as do-mpc's ``nlpsol_opts``.
    """
    opts = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes",
            "ipopt.max_iter": int(max_iter), "ipopt.tol": float(tol),
            "ipopt.mu_strategy": "adaptive", "ipopt.warm_start_init_point": "yes",
            "ipopt.warm_start_bound_push": 1e-9, "ipopt.warm_start_mult_bound_push": 1e-9,
            "ipopt.linear_solver": "mumps", "error_on_fail": False}
    opts.update(extra or {})
    return opts


def sqp_options(max_iter: int, tol: float) -> dict:
    """CasADi ``nlpsol`` options of ``sqpmethod`` with the ``qrqp`` QP solver: exact Hessian,
    eigenvalues clipped where it is not positive definite, silent, no exception on failure."""
    return {"print_time": False, "print_header": False, "print_iteration": False,
            "print_status": False, "error_on_fail": False, "qpsol": "qrqp",
            "qpsol_options": {"print_iter": False, "print_header": False,
                              "error_on_fail": False},
            "max_iter": int(max_iter), "tol_du": float(tol), "tol_pr": float(tol),
            "hessian_approximation": "exact", "convexify_strategy": "eigen-clip"}


def cold_options(opts: Mapping[str, Any]) -> dict:
    """``opts`` without IPOPT's warm-start initialisation, for cold solves (first step, a new
    target, after a relaxed or failed step): with zero multipliers it costs 3-4x the
    iterations."""
    return {k: v for k, v in opts.items() if not k.startswith("ipopt.warm_start")}


def _from_section(cls: type, section: Mapping[str, Any], prefix: str, ignore: tuple) -> Any:
    names = {f.name for f in fields(cls)}
    for key in section:
        if key not in names and key not in ignore:
            raise ValueError(f"{prefix}.{key}: unknown option of {cls.__name__}")
    return cls(**{k: v for k, v in section.items() if k in names})


@dataclass(frozen=True)
class MarginSettings:
    """The model-error margin of the first step's contraction constraint.

    With the margin, the constraint (shrinking_Rdist) of the applied step is tightened by the
    certified one-step bound ``d(x+_plant, x+_model) <= Gamma_x d(x, x*) + Gamma_u |u - u*|``
    (:mod:`ccmpc.synthesis.model_error`) to
    ``d(x+_model, x*) + Gamma_u |u - u*| <= (sqrt(1 - beta_c) - Gamma_x) d(x, x*)``, so that by
    the triangle inequality the plant's next state contracts at ``sqrt(1 - beta_c)``.

    Attributes
    ----------
    enabled : bool
        Tighten the constraint (off: the paper's formulation).
    constraint_beta : float or None
        ``beta_c``, the rate the tightened constraint demands of the plant; None: the first
        segment's ``beta``. A larger value than ``beta`` leaves room for a bounded disturbance
        (the invariant ball's radius ``r = dbar / (sqrt(1 - beta) - sqrt(1 - beta_c))``).
    metric_beta : float or None
        Synthesise the first segment's metric for this ``beta`` instead of the segment's (a
        metric certified for a faster rate than the constraint demands: room for the margin);
        None: the segment's own.
    disturbance_bound : list of float or None
        A declared bound ``|w_i| <= wbar_i`` of an additive disturbance of the vector field
        (state units per time unit); None: no disturbance is declared.
    """

    enabled: bool = False
    constraint_beta: float | None = None
    metric_beta: float | None = None
    disturbance_bound: tuple[float, ...] | None = None

    @classmethod
    def from_config(cls, section: Mapping[str, Any] | None) -> MarginSettings:
        """The settings of a config's ``mpc.margin`` section (None: the defaults)."""
        section = dict(section or {})
        if section.get("disturbance_bound") is not None:
            section["disturbance_bound"] = tuple(float(v) for v in section["disturbance_bound"])
        return _from_section(cls, section, "mpc.margin", ())


@dataclass(frozen=True)
class MPCSettings:
    """Options of the MPC (EMPC), :class:`~ccmpc.control.mpc.ImplicitContractionMPC`.

    Attributes
    ----------
    discretisation : str
        The prediction model's discretisation (``euler`` or ``exact``), chosen independently of
        the plant's (the run's prediction model is built with it).
    geodesic_degree : int
        Degree ``D`` of the paths of the MPC's own (implicit) distance.
    penalty : float
        Exact-penalty weight ``rho`` on the relative slacks of the planned constraints.
    max_iter : int
        IPOPT's iteration limit.
    plan_constraints : str
        ``relative`` (the later constraints divided by ``d_1(x_k, x*)^2``, so the solver's
        tolerance is relative) or ``absolute`` (energy units); :data:`PLAN_CONSTRAINTS`.
    newton : bool
        Warm steps: Newton on the KKT system with the previous active set
        (:class:`ccmpc.control.kkt.ActiveSetNewton`), accepted only when verified, else IPOPT.
    nlp_solver : str
        The general NLP solver (cold steps, unverified warm steps): ``sqpmethod`` (CasADi's SQP
        with the ``qrqp`` QP solver, exact Hessian; IPOPT where it fails), ``ipopt`` alone, or
        ``auto`` (the SQP for NLPs of at most ``SQP_MAX_SIZE`` variables plus constraints);
        :data:`NLP_SOLVERS`.
    formulation : str
        How the distances enter the NLP; only ``implicit`` (:data:`FORMULATIONS`).
    distance_degree : int or None
        Degree of the accurate multi-start distance of the plan check; None: the geodesic
        package's default degree.
    energy_floor : float
        Lower bound of the slack normalisation ``E_ref = max(d_1(x_k, x*)^2, floor)``; at or
        below it the state is at the target.
    tol : float
        IPOPT's tolerance.
    phase1_tol : float
        Relative margin of phase 1: the first-step bound is raised to ``(1 + phase1_tol)``
        times the least achievable energy when no input meets it.
    rounds : int
        Re-expansions of the distance models in a cold (IPOPT) step.
    compile : bool
        Compile the KKT and geodesic functions to C (:mod:`ccmpc.codegen`).
    ipopt : dict
        Further CasADi ``nlpsol`` options passed through to IPOPT (:func:`ipopt_options`).
    margin : MarginSettings
        The model-error margin of the first step's constraint (:class:`MarginSettings`).
    """

    discretisation: str = "euler"
    geodesic_degree: int = 6
    penalty: float = 1.0e4
    max_iter: int = 200
    plan_constraints: str = "relative"
    newton: bool = True
    nlp_solver: str = "auto"
    formulation: str = "implicit"
    distance_degree: int | None = None
    energy_floor: float = 1e-10
    tol: float = 1e-8
    phase1_tol: float = 1e-6
    rounds: int = 4
    compile: bool = True
    ipopt: Mapping[str, Any] = field(default_factory=dict)
    margin: MarginSettings = field(default_factory=MarginSettings)

    def __post_init__(self) -> None:
        if isinstance(self.margin, Mapping):
            object.__setattr__(self, "margin", MarginSettings.from_config(self.margin))
        if self.plan_constraints not in PLAN_CONSTRAINTS:
            raise ValueError(f"mpc.plan_constraints: {self.plan_constraints!r} is not one of "
                             f"{PLAN_CONSTRAINTS}")
        if self.nlp_solver not in NLP_SOLVERS:
            raise ValueError(f"mpc.nlp_solver: {self.nlp_solver!r} is not one of {NLP_SOLVERS}")
        if self.formulation not in FORMULATIONS:
            raise ValueError(f"mpc.formulation: {self.formulation!r} is not one of "
                             f"{FORMULATIONS} (the paths formulation is bench/paths_mpc.py)")
        if self.discretisation not in ("euler", "exact"):
            raise ValueError(f"mpc.discretisation: {self.discretisation!r} is not one of "
                             "('euler', 'exact')")

    @property
    def distance(self) -> int:
        """The degree of the accurate distance (``distance_degree`` or the default)."""
        return DEFAULT_DEGREE if self.distance_degree is None else int(self.distance_degree)

    @classmethod
    def from_config(cls, section: Mapping[str, Any]) -> MPCSettings:
        """The settings of a config's ``mpc:`` section (its :data:`PROBLEM_KEYS` ignored);
        a ``ValueError`` naming an unknown key."""
        return _from_section(cls, section, "mpc", PROBLEM_KEYS)


@dataclass(frozen=True)
class EconomicMPCSettings:
    """Options of the unconstrained economic MPC, :class:`~ccmpc.control.economic.EconomicMPC`.

    Attributes
    ----------
    max_iter : int
        IPOPT's iteration limit.
    tol : float
        IPOPT's tolerance.
    newton : bool
        Warm steps: the verified active-set Newton step first, else IPOPT.
    ipopt : dict
        Further CasADi ``nlpsol`` options passed through to IPOPT (:func:`ipopt_options`).
    """

    max_iter: int = 200
    tol: float = 1e-8
    newton: bool = True
    ipopt: Mapping[str, Any] = field(default_factory=dict)

    @classmethod
    def from_config(cls, section: Mapping[str, Any]) -> EconomicMPCSettings:
        """The options of a config's ``mpc:`` section that the economic MPC shares (its
        iteration limit, tolerance, Newton and IPOPT options); the others are ignored."""
        names = {f.name for f in fields(cls)}
        return cls(**{k: v for k, v in section.items() if k in names})


@dataclass(frozen=True)
class ContractionControllerSettings:
    """Options of the controller (ctl int taus), :class:`~.contraction.ContractionController`.

    Attributes
    ----------
    degree : int
        Degree of its geodesic (the region-boxed one when a box is given).
    geodesic : dict
        Further :class:`ccmpc.geodesic.GeodesicSolver` options (``tol``, ``max_iter``,
        ``quadrature_degree``) passed through.
    """

    degree: int = DEFAULT_DEGREE
    geodesic: Mapping[str, Any] = field(default_factory=dict)
