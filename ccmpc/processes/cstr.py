"""The exothermic CSTR of Henson & Seborg, the standard nonlinear and economic MPC benchmark.

State ``x = (c_A [mol/L], T [K])``, input ``u = T_c`` (coolant temperature, K), time in minutes::

    dc_A/dt = q/V (c_Af - c_A) - k(T) c_A
    dT/dt   = q/V (T_f - T) + (-dH)/(rho C_p) k(T) c_A + UA/(V rho C_p) (T_c - T)
    k(T)    = k0 exp(-E/(R T))

The coolant moves only ``T``, so ``W = W(c_A)`` keeps ``W(x+)`` free of ``u``. The equilibria are a
curve: ``c_A`` fixes ``k(T) = q/V (c_Af - c_A) / c_A`` and so ``T``; the nominal point
``(0.5, 350)`` with ``T_c = 300 K`` is open-loop unstable.

Polynomial route: the metric is searched as ``W = S Wt S`` with ``S`` the region's half-widths
(0.3 mol/L, 20 K for the default region), so the distance weighs a concentration error against a
temperature error by their operating ranges, not by their units. The Arrhenius term is not
polynomial. The SOS programme uses its Chebyshev
interpolant ``p(T)`` of degree ``arrhenius_degree`` on the region's temperatures (and ``p'`` for
``dk/dT``) in the scaled coordinates ``z = ((c_A - c) / h, (T - c') / h')`` of the region box;
the maximum errors of ``p`` and ``p'`` are recorded in the artifact. Verification then runs on
the true model (``exp``), as the paper's sampling check intends.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar

import casadi as ca
import numpy as np
from numpy.polynomial import chebyshev as cheb

from ccmpc.processes.base import Process, RoutePolys, SOSRoute, Variable, is_casadi, vec

__all__ = [
    "CSTR", "PARAMS_SCHEMA",
]


_POS = {"type": "number", "exclusiveMinimum": 0}
PARAMS_SCHEMA = {
    "type": "object",
    "additionalProperties": False,
    "properties": {
        "q": {**_POS, "default": 100.0, "description": "feed flow [L/min]"},
        "V": {**_POS, "default": 100.0, "description": "reactor volume [L]"},
        "c_Af": {**_POS, "default": 1.0, "description": "feed concentration [mol/L]"},
        "T_f": {**_POS, "default": 350.0, "description": "feed temperature [K]"},
        "rho": {**_POS, "default": 1000.0, "description": "density [g/L]"},
        "C_p": {**_POS, "default": 0.239, "description": "heat capacity [J/(g K)]"},
        "dH": {"type": "number", "exclusiveMaximum": 0, "default": -5.0e4,
               "description": "heat of reaction [J/mol] (negative: exothermic)"},
        "E_over_R": {**_POS, "default": 8750.0, "description": "activation temperature E/R [K]"},
        "k0": {**_POS, "default": 7.2e10, "description": "pre-exponential factor [1/min]"},
        "UA": {**_POS, "default": 5.0e4, "description": "heat transfer [J/(min K)]"},
        "arrhenius_degree": {"type": "integer", "minimum": 1, "maximum": 10, "default": 5,
                             "description": "degree of the Chebyshev model of k(T) in the SOS "
                                            "programme"},
    },
}


@dataclass
class CSTR(Process):
    """The exothermic CSTR (Henson & Seborg); see the module docstring."""

    q: float = 100.0
    V: float = 100.0
    c_Af: float = 1.0
    T_f: float = 350.0
    rho: float = 1000.0
    C_p: float = 0.239
    dH: float = -5.0e4
    E_over_R: float = 8750.0
    k0: float = 7.2e10
    UA: float = 5.0e4
    arrhenius_degree: int = 5
    substeps_per_second: float = 400.0  # RK4 steps per minute of the exact discretisation
    name: ClassVar[str] = "cstr"
    n: ClassVar[int] = 2
    m: ClassVar[int] = 1
    states: ClassVar[tuple[Variable, ...]] = (
        Variable("c_A", "concentration of A", "mol/L"),
        Variable("T", "reactor temperature", "K"),
    )
    inputs: ClassVar[tuple[Variable, ...]] = (Variable("T_c", "coolant temperature", "K"),)
    time_unit: ClassVar[str] = "min"
    title: ClassVar[str] = "an exothermic CSTR"
    summary: ClassVar[str] = (
        "The exothermic continuous stirred-tank reactor of Henson & Seborg: the concentration "
        "c_A (mol/L) and the temperature T (K) of the reactor must follow equilibrium targets "
        "that are revealed only when they take effect, with the coolant temperature T_c (K) as "
        "input, while the economic cost l = |(u - u_ref) / u_scale|^2 of the configuration's mpc "
        "section is minimised. The nominal operating point is open-loop unstable. Time in min."
    )
    PARAMS_SCHEMA: ClassVar[dict] = PARAMS_SCHEMA

    def __post_init__(self) -> None:
        super().__post_init__()
        for key in ("q", "V", "c_Af", "T_f", "rho", "C_p", "E_over_R", "k0", "UA"):
            v = getattr(self, key)
            if not (isinstance(v, (int, float)) and v > 0 and math.isfinite(v)):
                raise ValueError(f"plant.params.{key}: must be a positive number, got {v!r}")
        if not (isinstance(self.dH, (int, float)) and self.dH < 0):
            raise ValueError(f"plant.params.dH: must be negative (exothermic), got {self.dH!r}")

    # --- coefficients ---------------------------------------------------------------------
    @property
    def dilution(self) -> float:
        """``q / V`` [1/min]."""
        return self.q / self.V

    @property
    def heat(self) -> float:
        """``(-dH) / (rho C_p)`` [K L / mol]."""
        return -self.dH / (self.rho * self.C_p)

    @property
    def cooling(self) -> float:
        """``UA / (V rho C_p)`` [1/min]."""
        return self.UA / (self.V * self.rho * self.C_p)

    def k(self, T: Any) -> Any:
        """Arrhenius rate ``k0 exp(-E/(R T))`` [1/min] (NumPy or CasADi)."""
        if is_casadi(T):
            return self.k0 * ca.exp(-self.E_over_R / T)
        return self.k0 * np.exp(-self.E_over_R / np.asarray(T, float))

    # --- the interface --------------------------------------------------------------------
    def rhs_drift(self, x: Any) -> Any:
        cA, T = x[0], x[1]
        r = self.k(T) * cA
        return vec([self.dilution * (self.c_Af - cA) - r,
                    self.dilution * (self.T_f - T) + self.heat * r - self.cooling * T], x)

    @property
    def B_c(self) -> np.ndarray:
        return np.array([[0.0], [self.cooling]])

    def rhs_batch(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Closed-form ``f_c`` and ``df_c/dx`` (``dk/dT = k E/(R T^2)``)."""
        X = np.atleast_2d(np.asarray(X, float))
        cA, T = X[:, 0], X[:, 1]
        k = self.k(T)
        kT = k * self.E_over_R / T**2
        f = np.column_stack([self.dilution * (self.c_Af - cA) - k * cA,
                             self.dilution * (self.T_f - T) + self.heat * k * cA
                             - self.cooling * T])
        J = np.empty((X.shape[0], 2, 2))
        J[:, 0, 0] = -self.dilution - k
        J[:, 0, 1] = -kT * cA
        J[:, 1, 0] = self.heat * k
        J[:, 1, 1] = -self.dilution - self.cooling + self.heat * kT * cA
        return f, J

    # --- equilibria -----------------------------------------------------------------------
    def T_of_cA(self, cA: Any) -> np.ndarray:
        """Equilibrium temperature for concentration ``c_A`` (``0 < c_A < c_Af``)."""
        cA = np.asarray(cA, float)
        k = self.dilution * (self.c_Af - cA) / cA
        return self.E_over_R / np.log(self.k0 / k)

    def cA_of_T(self, T: Any) -> np.ndarray:
        """Equilibrium concentration for temperature ``T``."""
        return self.dilution * self.c_Af / (self.dilution + self.k(T))

    def complete_target(self, x: list) -> np.ndarray:
        """A target gives ``c_A`` or ``T`` (the other ``null``), or both; see the docstring."""
        if len(x) != 2 or (x[0] is None and x[1] is None):
            raise ValueError("a CSTR target needs [c_A, T] with at least one of them given")
        cA, T = x
        if cA is None:
            return np.array([float(self.cA_of_T(T)), float(T)])
        if not 0 < cA < self.c_Af:
            raise ValueError(f"c_A = {cA:g} must lie in (0, c_Af = {self.c_Af:g}) at an "
                             f"equilibrium")
        if T is None:
            return np.array([float(cA), float(self.T_of_cA(cA))])
        return np.array([cA, T], dtype=float)

    def sample_equilibria(self, region: np.ndarray, n: int,
                          rng: np.random.Generator) -> np.ndarray:
        """Equilibria with ``c_A`` uniform on the part of the equilibrium curve in ``region``."""
        region = np.asarray(region, float)
        # T(c_A) decreases along the curve: the T bounds give a c_A interval
        a = max(region[0, 0], float(self.cA_of_T(region[1, 1])))
        b = min(region[0, 1], float(self.cA_of_T(region[1, 0])), self.c_Af)
        if not a < b:
            raise ValueError("the region contains no equilibrium of the CSTR")
        cA = rng.uniform(a, b, size=n)
        return np.column_stack([cA, self.T_of_cA(cA)])

    # --- the SOS route --------------------------------------------------------------------
    def arrhenius_fit(self, T_lo: float, T_hi: float) -> tuple[np.ndarray, dict]:
        """Power-series coefficients of the Chebyshev interpolant of ``k`` in
        ``s = (T - c) / h`` on ``[T_lo, T_hi]``, and its maximum errors (4001-point grid)."""
        c, h = 0.5 * (T_lo + T_hi), 0.5 * (T_hi - T_lo)
        d = int(self.arrhenius_degree)
        coef_c = cheb.chebinterpolate(lambda s: self.k(c + h * s), d)
        T = np.linspace(T_lo, T_hi, 4001)
        s = (T - c) / h
        k = self.k(T)
        kT = k * self.E_over_R / T**2
        e = np.abs(cheb.chebval(s, coef_c) - k)
        e_d = np.abs(cheb.chebval(s, cheb.chebder(coef_c)) / h - kT)
        info = {
            "term": "k(T) = k0 exp(-E/(R T))",
            "model": f"Chebyshev interpolant of degree {d} on T in [{T_lo:g}, {T_hi:g}] K",
            "max_abs_error": float(e.max()),
            "max_rel_error": float((e / k).max()),
            "max_abs_error_dk_dT": float(e_d.max()),
            "max_rel_error_dk_dT": float((e_d / kT).max()),
            "checked_on": "4001 equispaced temperatures",
        }
        return cheb.cheb2poly(coef_c), info

    def sos_route(self, tau: float, region: np.ndarray) -> SOSRoute:
        """Scaled ``z`` of the region box, ``W = W(c_A)``, the Arrhenius term by ``p(T)``."""
        region = np.asarray(region, float)
        if region.shape != (2, 2):
            raise ValueError("region.x: the CSTR needs two intervals [c_A], [T]")
        if not (region[0, 0] > 0 and region[1, 0] > 0):
            raise ValueError("region.x: c_A and T must be positive on the region")
        center = region.mean(axis=1)
        half = 0.5 * (region[:, 1] - region[:, 0])
        poly_k, info = self.arrhenius_fit(float(region[1, 0]), float(region[1, 1]))
        heat = self.heat
        lo, hi = self._next_cA_range(tau, center, half, poly_k)
        pad = 0.01 * (hi - lo)
        # the model's declared error against the true Euler model, from that of p and p': the
        # grid's maxima widened by 1 % for the error between its nodes (a smooth error of about
        # degree-many extremes exceeds its maximum on a 4001-point grid by ~1e-5 relative)
        e, e_d = 1.01 * info["max_abs_error"], 1.01 * info["max_abs_error_dk_dT"]
        cA_max = float(np.max(np.abs(region[0])))
        A_error = tau * np.array([[e, e_d * cA_max], [heat * e, heat * e_d * cA_max]])
        return SOSRoute(
            z_lo=-np.ones(2),
            z_hi=np.ones(2),
            coordinates=[{"state": i, "map": "identity", "center": float(center[i]),
                          "scale": float(half[i])} for i in range(2)],
            w_states=(0,),
            w_next_range=np.array([[lo - pad, hi + pad]]),
            build=self._route_build(tau, center, half, poly_k),
            congruence_min_sq=1.0,
            model={
                "name": self.name,
                "discretisation": "euler",
                "params": {k: getattr(self, k) for k in (
                    "q", "V", "c_Af", "T_f", "rho", "C_p", "dH", "E_over_R", "k0", "UA",
                    "arrhenius_degree")},
                "equations": "c_A+ = c_A + tau (q/V (c_Af - c_A) - p(T) c_A); "
                "T+ = T + tau (q/V (T_f - T) + (-dH)/(rho C_p) p(T) c_A + UA/(V rho C_p) "
                "(T_c - T)), p the Chebyshev model of k",
                "arrhenius_power_series_in_s": [float(v) for v in poly_k],
                "s": f"(T - {center[1]:g}) / {half[1]:g}",
            },
            approximation=info,
            state_scale=half,
            w_next_error=np.array([tau * e * cA_max]),
            A_error=A_error,
        )

    def _route_build(self, tau: float, center: np.ndarray, half: np.ndarray,
                     poly_k: np.ndarray) -> Any:
        """The route's ``build``: in the scaled ``z``, ``c_A``, its Euler step and the
        Jacobian with the Arrhenius term ``p(T)`` (power series ``poly_k`` in ``z_2``)."""
        dil, heat, cool, cAf = self.dilution, self.heat, self.cooling, self.c_Af

        def build(z: list) -> RoutePolys:
            from ccmpc.polynomial import Poly, PolyMat

            z1, z2 = z
            nv = z1.nvars
            cA = z1 * float(half[0]) + float(center[0])
            p = Poly.constant(nv, float(poly_k[0]))
            dp = Poly.constant(nv, 0.0)
            for j in range(1, len(poly_k)):
                p = p + (z2**j) * float(poly_k[j])
                dp = dp + (z2 ** (j - 1)) * float(j * poly_k[j] / half[1])
            one = Poly.constant(nv, 1.0)
            cA_next = cA + ((cA * -1.0 + cAf) * dil - p * cA) * tau
            A = PolyMat([
                [one + (p * -1.0 - dil) * tau, (dp * cA) * (-tau)],
                [p * (tau * heat), one + (dp * cA * heat - dil - cool) * tau],
            ])
            return RoutePolys(w_now=[cA], w_next=[cA_next], a=one, b=one, abA=A,
                              B=tau * self.B_c)

        return build

    def _next_cA_range(self, tau: float, center: np.ndarray, half: np.ndarray,
                       poly_k: np.ndarray) -> tuple[float, float]:
        """The range of ``c_A+`` over the region (polynomial model), on a fine grid."""
        dil, cAf = self.dilution, self.c_Af
        g1, g2 = np.meshgrid(np.linspace(-1, 1, 401), np.linspace(-1, 1, 401), indexing="ij")
        cA = center[0] + half[0] * g1
        pk = np.polynomial.polynomial.polyval(g2, poly_k)
        cA_next = cA + tau * (dil * (cAf - cA) - pk * cA)
        return float(cA_next.min()), float(cA_next.max())
