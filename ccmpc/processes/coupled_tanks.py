"""The coupled-tank process of the paper, equation (coupledTanks), and its exact SOS route.

``x1`` (upper tank) and ``x2`` (lower tank) are liquid levels in cm, ``u`` the pump voltage in V::

    x1' = -(sigma1/alpha1) sqrt(2 g x1) + (kp/alpha1) u
    x2' =  (sigma2/alpha2) sqrt(2 g x1) - (sigma2/alpha2) sqrt(2 g x2)

whose Euler discretisation with interval ``tau`` is the paper's model exactly. Polynomial route:
in ``z = sqrt(x)`` the Euler model is polynomial, ``x1+ = z1^2 - tau c1 z1 + tau b u``,
``x2+ = z2^2 + tau c2 (z1 - z2)``, and ``z1 z2 A`` is polynomial, so the congruence
``T = diag(z1 I, z2 I)`` makes (tractable_con) a polynomial matrix inequality (no approximation).
The pump moves only ``x1``, so ``W = W(x2)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar

import casadi as ca
import numpy as np

from ccmpc.processes.base import SQRT_FLOOR, Process, RoutePolys, SOSRoute, Variable, is_casadi, vec

__all__ = [
    "CoupledTanks", "PARAMS_SCHEMA", "x2_next_range",
]


_POS = {"type": "number", "exclusiveMinimum": 0}
PARAMS_SCHEMA = {
    "type": "object",
    "additionalProperties": False,
    "required": ["alpha1", "alpha2", "sigma1", "sigma2", "kp", "g"],
    "properties": {
        "alpha1": {**_POS, "description": "cross-section of the upper tank [cm^2]"},
        "alpha2": {**_POS, "description": "cross-section of the lower tank [cm^2]"},
        "sigma1": {**_POS, "description": "outflow orifice of the upper tank [cm^2]"},
        "sigma2": {**_POS, "description": "outflow orifice of the lower tank [cm^2]"},
        "kp": {**_POS, "description": "pump gain [cm^3 / (V s)]"},
        "g": {**_POS, "description": "gravity [cm / s^2]"},
    },
}


def _sqrt_pos(v: Any) -> Any:
    """``sqrt(max(v, 0))``: a level cannot be negative; the model is defined for ``x >= 0``.

    Symbolically (CasADi) the argument is floored at ``SQRT_FLOOR`` instead of 0, so that the
    derivative stays finite when a prediction reaches an empty tank (``sqrt'(0)`` is infinite and
    would put NaN into an NLP's Jacobian); the value changes by at most ``sqrt(SQRT_FLOOR)``.
    """
    if is_casadi(v):
        return ca.sqrt(ca.fmax(v, SQRT_FLOOR))
    return np.sqrt(np.maximum(v, 0.0))


def x2_next_range(zlo: np.ndarray, zhi: np.ndarray, k: float) -> tuple[float, float]:
    """Exact range of ``x2+ = z2^2 - k z2 + k z1`` over the box (``k = tau c2 > 0``)."""

    def g(z2: float) -> float:
        return z2 * z2 - k * z2

    z2_star = min(max(k / 2, zlo[1]), zhi[1])
    return g(z2_star) + k * zlo[0], max(g(zlo[1]), g(zhi[1])) + k * zhi[0]


@dataclass
class CoupledTanks(Process):
    """The coupled-tank process, paper equation (coupledTanks); see the module docstring."""

    alpha1: float = 155.0
    alpha2: float = 15.5
    sigma1: float = 0.178
    sigma2: float = 0.178
    kp: float = 13.2
    g: float = 980.0
    name: ClassVar[str] = "coupled_tanks"
    n: ClassVar[int] = 2
    m: ClassVar[int] = 1
    states: ClassVar[tuple[Variable, ...]] = (
        Variable("x1", "upper tank level", "cm"),
        Variable("x2", "lower tank level", "cm"),
    )
    inputs: ClassVar[tuple[Variable, ...]] = (Variable("u", "pump voltage", "V"),)
    time_unit: ClassVar[str] = "s"
    title: ClassVar[str] = "the paper's coupled-tank process"
    summary: ClassVar[str] = (
        "The illustrative example of McCloy, Wei & Bao: a pump fills an upper tank that drains "
        "through a lower tank; the levels x1, x2 (cm) must follow targets that are revealed only "
        "when they take effect, while the economic cost ||u||^2 (pump energy, u the pump voltage "
        "in V) is minimised. Time in s."
    )
    notes: ClassVar[dict] = {
        "falling_target": (
            "A falling target (a level below the current one) tests the contraction constraint "
            "differently from the paper's rising ones: the pump can drive the levels up with "
            "several times the equilibrium input (u up to the upper bound of U), but the tanks "
            "empty only by gravity, so the fastest descent has the pump off (u at the lower "
            "bound of U) and every contraction constraint must then be met by the uncontrolled "
            "drainage alone, or be relaxed."),
        "falling_target_figure": (
            "When a target lies below the levels, the pump voltage should drop to (or near) its "
            "lower bound: the tanks drain by gravity alone, so the descent, and with it every "
            "contraction constraint, is limited by the drainage rate rather than the pump."),
    }
    PARAMS_SCHEMA: ClassVar[dict] = PARAMS_SCHEMA

    def __post_init__(self) -> None:
        super().__post_init__()
        for name in ("alpha1", "alpha2", "sigma1", "sigma2", "kp", "g"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and value > 0 and math.isfinite(value)):
                raise ValueError(f"plant.params.{name}: must be a positive number, got {value!r}")

    # Coefficients of the model in square-root form (the SOS route):
    # x1' = -c1 sqrt(x1) + b u,  x2' = c2 (sqrt(x1) - sqrt(x2)).
    @property
    def c1(self) -> float:
        """``sigma1 sqrt(2 g) / alpha1`` [cm^0.5 / s]."""
        return self.sigma1 * math.sqrt(2.0 * self.g) / self.alpha1

    @property
    def c2(self) -> float:
        """``sigma2 sqrt(2 g) / alpha2`` [cm^0.5 / s]."""
        return self.sigma2 * math.sqrt(2.0 * self.g) / self.alpha2

    @property
    def b(self) -> float:
        """``kp / alpha1`` [cm / (V s)]."""
        return self.kp / self.alpha1

    def rhs_drift(self, x: Any) -> Any:
        q1 = _sqrt_pos(x[0])
        q2 = _sqrt_pos(x[1])
        return vec([-self.c1 * q1, self.c2 * (q1 - q2)], x)

    @property
    def B_c(self) -> np.ndarray:
        return np.array([[self.b], [0.0]])

    def rhs_batch(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Closed-form ``f_c`` and ``df_c/dx``; ``sqrt'`` is taken as 0 for ``x <= 0`` (where the
        model's own Jacobian is undefined)."""
        X = np.atleast_2d(np.asarray(X, float))
        q = np.sqrt(np.maximum(X, 0.0))
        with np.errstate(divide="ignore"):
            dq = np.where(X > 0, 0.5 / np.where(X > 0, q, 1.0), 0.0)
        f = np.empty_like(X)
        f[:, 0] = -self.c1 * q[:, 0]
        f[:, 1] = self.c2 * (q[:, 0] - q[:, 1])
        J = np.zeros((X.shape[0], 2, 2))
        J[:, 0, 0] = -self.c1 * dq[:, 0]
        J[:, 1, 0] = self.c2 * dq[:, 0]
        J[:, 1, 1] = -self.c2 * dq[:, 1]
        return f, J

    def A_euler(self, x: np.ndarray, tau: float) -> np.ndarray:
        """Jacobian of the Euler model at one point (``x > 0``), from :meth:`rhs_batch`."""
        return np.eye(2) + tau * self.rhs_batch(np.asarray(x, float)[None])[1][0]

    # --- equilibria: x* = (h, h), u* = c1 sqrt(h) / b ---------------------------------------
    def complete_target(self, x: list) -> np.ndarray:
        """``x* = (h, h)``: a target may give one level and ``null`` for the other."""
        known = [v for v in x if v is not None]
        if len(x) != 2 or not known:
            raise ValueError("a coupled-tank target needs two components, at least one given")
        return np.array([known[0] if v is None else v for v in x], dtype=float)

    def sample_equilibria(self, region: np.ndarray, n: int,
                          rng: np.random.Generator) -> np.ndarray:
        """``x* = (h, h)`` with ``h`` uniform on the part of the diagonal inside ``region``."""
        region = np.asarray(region, float)
        h_lo, h_hi = float(region[:, 0].max()), float(region[:, 1].min())
        if not h_lo < h_hi:
            raise ValueError("the region contains no equilibrium x* = (h, h)")
        h = rng.uniform(h_lo, h_hi, size=n)
        return np.column_stack([h, h])

    # --- the SOS route --------------------------------------------------------------------
    def sos_route(self, tau: float, region: np.ndarray) -> SOSRoute:
        """``z = sqrt(x)``, ``W = W(x2)``, congruence ``diag(z1 I, z2 I)``; exact."""
        region = np.asarray(region, float)
        lo, hi = region[:, 0], region[:, 1]
        if not np.all(lo > 0):
            raise ValueError(
                "region.x: the lower bounds must be positive (z = sqrt(x) > 0 makes "
                "the congruence T = diag(z1 I, z2 I) non-singular)"
            )
        c1, c2, b = float(self.c1), float(self.c2), float(self.b)
        zlo, zhi = np.sqrt(lo), np.sqrt(hi)
        x2n = x2_next_range(zlo, zhi, tau * c2)

        def build(z: list) -> RoutePolys:
            from ccmpc.polynomial import Poly, PolyMat

            z1, z2 = z
            zero = Poly.constant(z1.nvars, 0.0)
            abA = PolyMat(
                [
                    [z1 * z2 - (tau * c1 / 2) * z2, zero],
                    [(tau * c2 / 2) * z2, z1 * z2 - (tau * c2 / 2) * z1],
                ]
            )
            return RoutePolys(
                w_now=[z2**2],
                w_next=[z2**2 + tau * c2 * (z1 - z2)],
                a=z1,
                b=z2,
                abA=abA,
                B=np.array([[tau * b], [0.0]]),
            )

        return SOSRoute(
            z_lo=zlo,
            z_hi=zhi,
            coordinates=[
                {"state": i, "map": "sqrt", "center": 0.0, "scale": 1.0} for i in range(2)
            ],
            w_states=(1,),
            w_next_range=np.array([x2n]),
            build=build,
            congruence_min_sq=float(lo.min()),
            model={
                "name": self.name,
                "discretisation": "euler",
                "c1": c1,
                "c2": c2,
                "b": b,
                "equations": "x1+ = x1 - tau c1 sqrt(x1) + tau b u; "
                "x2+ = x2 + tau c2 (sqrt(x1) - sqrt(x2))",
            },
            approximation=None,
        )
