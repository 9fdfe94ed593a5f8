"""The quadruple-tank process of Johansson (IEEE TCST 8(3), 2000), with an exact SOS route.

Levels ``h1 .. h4`` in cm (tanks 1, 2 below, 3, 4 above), pump voltages ``v1, v2`` in V, time in
s; ``q_i = a_i sqrt(2 g h_i)`` is the outflow of tank ``i`` [cm^3/s] and pump ``j`` delivers
``k_j v_j``, split by the valve ``gamma_j`` between a lower and the diagonally opposite upper
tank (paper, equations (1))::

    h1' = -(a1/A1) sqrt(2 g h1) + (a3/A1) sqrt(2 g h3) + (gamma1 k1 / A1) v1
    h2' = -(a2/A2) sqrt(2 g h2) + (a4/A2) sqrt(2 g h4) + (gamma2 k2 / A2) v2
    h3' = -(a3/A3) sqrt(2 g h3) + ((1 - gamma2) k2 / A3) v2
    h4' = -(a4/A4) sqrt(2 g h4) + ((1 - gamma1) k1 / A4) v1

The linearisation has a multivariable zero that ``gamma1 + gamma2`` moves: in the left half-plane
for ``1 < gamma1 + gamma2 < 2`` (minimum phase, the paper's setting ``P-``, the defaults here), in
the right half-plane for ``0 < gamma1 + gamma2 < 1`` (``P+``, :data:`NON_MINIMUM_PHASE`). The
measured outputs are ``kc h1, kc h2``; ``kc`` is recorded but does not enter the state equations.

Equilibria: a 2-D surface, linear in the flows (``q = M p``, see :func:`flow_map`); a target
gives two levels (typically ``[h1, h2, null, null]``) and :meth:`QuadTank.complete_target` fills
the others in closed form.

Polynomial route: in ``z = sqrt(h)`` the Euler model is polynomial and ``z1 z2 z3 z4 A`` is
polynomial, so the congruence ``T = diag(z1 z3 I, z2 z4 I)`` makes (tractable_con) a polynomial
matrix inequality (exact). Every state is moved by a pump, so ``W`` is constant
(``w_states = ()``): see :meth:`QuadTank.sos_route`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar

import casadi as ca
import numpy as np

from ccmpc.processes.base import SQRT_FLOOR, Process, RoutePolys, SOSRoute, Variable, is_casadi, vec

__all__ = ["MINIMUM_PHASE", "NON_MINIMUM_PHASE", "PARAMS_SCHEMA", "QuadTank", "flow_map"]


#: Johansson's settings P- and P+ (paper, Table I): valve splits and pump gains (as reproduced
#: by secondary sources, e.g. Bequette's Process Control, Appendix 14.1; not read off the paper).
MINIMUM_PHASE = {"gamma1": 0.70, "gamma2": 0.60, "k1": 3.33, "k2": 3.35}
NON_MINIMUM_PHASE = {"gamma1": 0.43, "gamma2": 0.34, "k1": 3.14, "k2": 3.29}

_POS = {"type": "number", "exclusiveMinimum": 0}
_SPLIT = {"type": "number", "exclusiveMinimum": 0, "exclusiveMaximum": 1}
PARAMS_SCHEMA = {
    "type": "object",
    "additionalProperties": False,
    "properties": {
        "A1": {**_POS, "default": 28.0, "description": "cross-section of tank 1 (lower) [cm^2]"},
        "A2": {**_POS, "default": 32.0, "description": "cross-section of tank 2 (lower) [cm^2]"},
        "A3": {**_POS, "default": 28.0, "description": "cross-section of tank 3 (upper) [cm^2]"},
        "A4": {**_POS, "default": 32.0, "description": "cross-section of tank 4 (upper) [cm^2]"},
        "a1": {**_POS, "default": 0.071, "description": "outlet hole of tank 1 [cm^2]"},
        "a2": {**_POS, "default": 0.057, "description": "outlet hole of tank 2 [cm^2]"},
        "a3": {**_POS, "default": 0.071, "description": "outlet hole of tank 3 [cm^2]"},
        "a4": {**_POS, "default": 0.057, "description": "outlet hole of tank 4 [cm^2]"},
        "g": {**_POS, "default": 981.0, "description": "gravity [cm / s^2]"},
        "kc": {**_POS, "default": 0.50,
               "description": "level measurement gain [V/cm] (outputs kc h1, kc h2; not in the "
                              "state equations)"},
        "gamma1": {**_SPLIT, "default": MINIMUM_PHASE["gamma1"],
                   "description": "valve 1: fraction of pump 1's flow to tank 1 (rest to tank 4) "
                                  "[-]"},
        "gamma2": {**_SPLIT, "default": MINIMUM_PHASE["gamma2"],
                   "description": "valve 2: fraction of pump 2's flow to tank 2 (rest to tank 3) "
                                  "[-]"},
        "k1": {**_POS, "default": MINIMUM_PHASE["k1"],
               "description": "pump 1 gain [cm^3 / (V s)]"},
        "k2": {**_POS, "default": MINIMUM_PHASE["k2"],
               "description": "pump 2 gain [cm^3 / (V s)]"},
    },
}
_PARAMS = tuple(PARAMS_SCHEMA["properties"])


def _sqrt_pos(v: Any) -> Any:
    """``sqrt(max(v, 0))``; symbolically (CasADi) floored at ``SQRT_FLOOR`` so that the
    derivative stays finite at an empty tank (as in :mod:`ccmpc.processes.coupled_tanks`)."""
    if is_casadi(v):
        return ca.sqrt(ca.fmax(v, SQRT_FLOOR))
    return np.sqrt(np.maximum(v, 0.0))


def flow_map(gamma1: float, gamma2: float) -> np.ndarray:
    """``M`` (4 x 2) of the equilibria ``q = M p``: outflows ``q`` from pump flows ``p = k v``.

    At an equilibrium each tank's outflow equals its inflow: ``q3 = (1 - gamma2) p2``,
    ``q4 = (1 - gamma1) p1``, ``q1 = gamma1 p1 + q3``, ``q2 = gamma2 p2 + q4``.
    """
    return np.array([[gamma1, 1.0 - gamma2],
                     [1.0 - gamma1, gamma2],
                     [0.0, 1.0 - gamma2],
                     [1.0 - gamma1, 0.0]])


@dataclass
class QuadTank(Process):
    """The quadruple-tank process (Johansson 2000); see the module docstring.

    Parameters
    ----------
    A1, A2, A3, A4 : float
        Tank cross-sections [cm^2].
    a1, a2, a3, a4 : float
        Outlet hole cross-sections [cm^2].
    g : float
        Gravity [cm/s^2].
    kc : float
        Level measurement gain [V/cm] (documented, unused by the state equations).
    gamma1, gamma2 : float
        Valve splits in ``(0, 1)``; ``gamma1 + gamma2 > 1`` is minimum phase.
    k1, k2 : float
        Pump gains [cm^3/(V s)].
    """

    A1: float = 28.0
    A2: float = 32.0
    A3: float = 28.0
    A4: float = 32.0
    a1: float = 0.071
    a2: float = 0.057
    a3: float = 0.071
    a4: float = 0.057
    g: float = 981.0
    kc: float = 0.50
    gamma1: float = MINIMUM_PHASE["gamma1"]
    gamma2: float = MINIMUM_PHASE["gamma2"]
    k1: float = MINIMUM_PHASE["k1"]
    k2: float = MINIMUM_PHASE["k2"]
    substeps_per_second: float = 2.0  # RK4 step 0.5 s; linearised time constants >= ~10 s
    name: ClassVar[str] = "quadtank"
    n: ClassVar[int] = 4
    m: ClassVar[int] = 2
    states: ClassVar[tuple[Variable, ...]] = (
        Variable("h1", "level of tank 1 (lower left)", "cm"),
        Variable("h2", "level of tank 2 (lower right)", "cm"),
        Variable("h3", "level of tank 3 (upper left)", "cm"),
        Variable("h4", "level of tank 4 (upper right)", "cm"),
    )
    inputs: ClassVar[tuple[Variable, ...]] = (
        Variable("v1", "voltage of pump 1", "V"),
        Variable("v2", "voltage of pump 2", "V"),
    )
    time_unit: ClassVar[str] = "s"
    title: ClassVar[str] = "the quadruple-tank process"
    summary: ClassVar[str] = (
        "The quadruple-tank process of Johansson (IEEE TCST 8(3), 2000): four tank levels h1..h4 "
        "(cm; tanks 1 and 2 below, 3 and 4 above) and two pump voltages v1, v2 (V). Pump 1 feeds "
        "tank 1 (fraction gamma1) and tank 4, pump 2 tank 2 (gamma2) and tank 3; tanks 3 and 4 "
        "drain into 1 and 2. Targets are given for h1, h2 and completed on the equilibrium "
        "manifold; the economic cost is the pump energy v1^2 + v2^2. gamma1 + gamma2 > 1 is "
        "minimum phase; below 1 a multivariable zero in the right half-plane makes one direction "
        "slow. Time in s."
    )
    PARAMS_SCHEMA: ClassVar[dict] = PARAMS_SCHEMA

    def __post_init__(self) -> None:
        super().__post_init__()
        for key in _PARAMS:
            v = getattr(self, key)
            if isinstance(v, bool) or not (isinstance(v, (int, float)) and v > 0
                                           and math.isfinite(v)):
                raise ValueError(f"plant.params.{key}: must be a positive number, got {v!r}")
        for key in ("gamma1", "gamma2"):
            v = getattr(self, key)
            if not v < 1:
                raise ValueError(f"plant.params.{key}: must be in (0, 1), got {v!r}")

    # --- coefficients: h' = -c sqrt(h) + (coupling) + B_c v ---------------------------------
    @property
    def c(self) -> np.ndarray:
        """``c_i = a_i sqrt(2 g) / A_i`` [cm^0.5/s]: tank ``i`` drains at ``c_i sqrt(h_i)``."""
        s = math.sqrt(2.0 * self.g)
        return np.array([self.a1 / self.A1, self.a2 / self.A2, self.a3 / self.A3,
                         self.a4 / self.A4]) * s

    @property
    def c_in(self) -> np.ndarray:
        """``(a3 sqrt(2 g) / A1, a4 sqrt(2 g) / A2)``: inflow of tanks 1, 2 from tanks 3, 4."""
        s = math.sqrt(2.0 * self.g)
        return np.array([self.a3 / self.A1, self.a4 / self.A2]) * s

    @property
    def minimum_phase(self) -> bool:
        """``gamma1 + gamma2 > 1``: the multivariable zero is in the left half-plane."""
        return self.gamma1 + self.gamma2 > 1.0

    # --- the interface --------------------------------------------------------------------
    def rhs_drift(self, x: Any) -> Any:
        """``f_c(h)``: the equations of the module docstring without the pumps."""
        c, ci = self.c, self.c_in
        s = [_sqrt_pos(x[i]) for i in range(4)]
        return vec([-c[0] * s[0] + ci[0] * s[2], -c[1] * s[1] + ci[1] * s[3],
                    -c[2] * s[2], -c[3] * s[3]], x)

    @property
    def B_c(self) -> np.ndarray:
        """``[[g1 k1/A1, 0], [0, g2 k2/A2], [0, (1-g2) k2/A3], [(1-g1) k1/A4, 0]]``."""
        return np.array([[self.gamma1 * self.k1 / self.A1, 0.0],
                         [0.0, self.gamma2 * self.k2 / self.A2],
                         [0.0, (1.0 - self.gamma2) * self.k2 / self.A3],
                         [(1.0 - self.gamma1) * self.k1 / self.A4, 0.0]])

    def rhs_batch(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Closed-form ``f_c`` and ``df_c/dx`` (``d sqrt(h)/dh = 1 / (2 sqrt(h))``, taken as 0
        for ``h <= 0``, where the model's Jacobian is undefined)."""
        X = np.atleast_2d(np.asarray(X, float))
        c, ci = self.c, self.c_in
        q = np.sqrt(np.maximum(X, 0.0))
        dq = np.where(X > 0, 0.5 / np.where(X > 0, q, 1.0), 0.0)
        f = -c * q
        f[:, 0] += ci[0] * q[:, 2]
        f[:, 1] += ci[1] * q[:, 3]
        J = np.zeros((X.shape[0], 4, 4))
        J[:, range(4), range(4)] = -c * dq
        J[:, 0, 2] = ci[0] * dq[:, 2]
        J[:, 1, 3] = ci[1] * dq[:, 3]
        return f, J

    # --- equilibria -----------------------------------------------------------------------
    def equilibrium_levels(self, v: Any) -> np.ndarray:
        """The equilibrium ``h*`` held by constant voltages ``v = (v1, v2) >= 0``: ``q = M k v``,
        ``h_i = q_i^2 / (2 g a_i^2)`` (:func:`flow_map`)."""
        p = np.array([self.k1, self.k2]) * np.asarray(v, float).reshape(2)
        if np.any(p < 0):
            raise ValueError(f"v = {np.asarray(v).tolist()}: pump voltages must be >= 0")
        return self._levels(flow_map(self.gamma1, self.gamma2) @ p)

    def _areas(self) -> np.ndarray:
        return np.array([self.a1, self.a2, self.a3, self.a4])

    def _levels(self, q: np.ndarray) -> np.ndarray:
        return q**2 / (2.0 * self.g * self._areas() ** 2)

    def _complete(self, given: tuple[int, int], H: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Levels ``(N, 4)`` and pump flows ``p (N, 2)`` of the equilibria whose levels ``given``
        are the columns of ``H (N, 2)``: ``M_S p = q_S``, ``q = M p`` (``M_S`` the rows
        ``given`` of :func:`flow_map`; singular only for ``given = (0, 1)`` at
        ``gamma1 + gamma2 = 1``). Rows with ``p < 0`` are not equilibria (returned as is)."""
        M = flow_map(self.gamma1, self.gamma2)
        S = list(given)
        qS = self._areas()[S] * np.sqrt(2.0 * self.g * np.asarray(H, float))
        p = np.linalg.solve(M[S], qS.T).T
        Hfull = self._levels(np.maximum(p, 0.0) @ M.T)
        Hfull[:, S] = H  # the given levels exactly
        return Hfull, p

    def complete_target(self, x: list) -> np.ndarray:
        """The equilibrium with two given levels, the other two ``null``; see below.

        For ``[h1, h2, null, null]`` (the usual target, the measured lower levels), with the
        outflows ``q_i = a_i sqrt(2 g h_i)`` and pump flows ``p_j = k_j v_j``, the equilibrium
        equations ``q3 = (1 - gamma2) p2``, ``q4 = (1 - gamma1) p1``, ``q1 = gamma1 p1 + q3``,
        ``q2 = gamma2 p2 + q4`` are linear in ``p``::

            [gamma1, 1 - gamma2; 1 - gamma1, gamma2] p = (q1, q2),   D = gamma1 + gamma2 - 1
            p1 = (gamma2 q1 - (1 - gamma2) q2) / D,  p2 = (gamma1 q2 - (1 - gamma1) q1) / D
            h3 = ((1 - gamma2) p2 / a3)^2 / (2 g),   h4 = ((1 - gamma1) p1 / a4)^2 / (2 g)

        and ``v = (p1 / k1, p2 / k2)``. It needs ``D != 0`` and ``p >= 0``: for ``D > 0``
        ``(1 - gamma1) / gamma1 <= q1 / q2 <= gamma2 / (1 - gamma2)``, for ``D < 0``
        ``gamma1 / (1 - gamma1) <= q1 / q2 <= (1 - gamma2) / gamma2``. Any other pair of given
        levels is solved the same way (:meth:`_complete`). A full target is returned as given
        (the config checks that it is an equilibrium); anything else, a negative level or a
        target that would need a negative voltage raises a one-line ``ValueError``.
        """
        names = [s.name for s in self.states]
        if len(x) != 4:
            raise ValueError(f"a quadruple-tank target needs 4 components [h1, h2, h3, h4], "
                             f"got {len(x)}")
        given = tuple(i for i, v in enumerate(x) if v is not None)
        if len(given) == 4:
            return np.asarray(x, float)
        if len(given) != 2:
            raise ValueError("a quadruple-tank target gives two levels and null for the other two "
                             "(e.g. [h1, h2, null, null]), or all four")
        vals = np.array([x[i] for i in given], float)
        for i, v in zip(given, vals, strict=True):
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{names[i]} = {v:g}: a level must be a non-negative number")
        M = flow_map(self.gamma1, self.gamma2)
        if abs(np.linalg.det(M[list(given)])) < 1e-12:
            raise ValueError(f"gamma1 + gamma2 = 1: {names[given[0]]}, {names[given[1]]} do not "
                             f"determine the pump flows; give other levels")
        H, p = self._complete(given, vals[None])
        p = p[0]
        tol = 1e-12 * max(1.0, float(np.abs(p).max()))
        for j in range(2):
            if p[j] < -tol:
                what = ", ".join(f"{names[i]} = {v:g}" for i, v in zip(given, vals, strict=True))
                raise ValueError(f"{what} needs {self.inputs[j].name} = "
                                 f"{p[j] / (self.k1, self.k2)[j]:.4g} V < 0: no equilibrium "
                                 f"with non-negative pump voltages")
        return H[0]

    def sample_equilibria(self, region: np.ndarray, n: int,
                          rng: np.random.Generator) -> np.ndarray:
        """``n`` equilibria in ``region``: ``(h1, h2)`` uniform on the region's box (``(h3, h4)``
        if ``gamma1 + gamma2 = 1``), completed (:meth:`_complete`); kept if ``p >= 0`` and inside.
        """
        region = np.asarray(region, float)
        if region.shape != (4, 2):
            raise ValueError("region.x: the quadruple tank needs four intervals [h1..h4]")
        given = (0, 1) if abs(self.gamma1 + self.gamma2 - 1.0) > 1e-9 else (2, 3)
        lo, hi = np.maximum(region[list(given), 0], 0.0), region[list(given), 1]
        if not np.all(lo < hi):
            raise ValueError("the region contains no equilibrium of the quadruple tank")
        out, batch, drawn = [], max(256, 4 * n), 0
        while sum(len(o) for o in out) < n and drawn < 200 * batch:
            H, p = self._complete(given, rng.uniform(lo, hi, size=(batch, 2)))
            drawn += batch
            ok = np.all(p >= 0, axis=1) & np.all((H >= region[:, 0]) & (H <= region[:, 1]),
                                                 axis=1)
            out.append(H[ok])
        X = np.concatenate(out)
        if len(X) < n:
            raise ValueError(f"the region contains no equilibrium of the quadruple tank "
                             f"(found {len(X)} of {n} in {drawn} draws)")
        return X[:n]

    # --- the SOS route --------------------------------------------------------------------
    def sos_route(self, tau: float, region: np.ndarray) -> SOSRoute:
        """``z = sqrt(h)``, constant ``W``, congruence ``diag(z1 z3 I, z2 z4 I)``; exact.

        The Euler model in ``z`` is ``h1+ = z1^2 + tau (-c1 z1 + c13 z3 + b11 v1)``, ...; its
        Jacobian ``A = I + tau J`` has ``J_ii = -c_i / (2 z_i)``, ``J_13 = c13 / (2 z3)``,
        ``J_24 = c24 / (2 z4)``, so ``ab A`` with ``a b = z1 z2 z3 z4`` is polynomial of degree 4
        and (tractable_con) under ``T`` is a polynomial matrix of degree 4 (plus ``L``'s).
        ``B_c`` has no zero row (each pump fills a lower and an upper tank), so no state is
        ``u``-free and ``W`` must not depend on any: ``w_states = ()``, ``W`` constant
        (``W(x+) = W``). ``congruence_min_sq = min(lo1 lo3, lo2 lo4)`` bounds ``min(a, b)^2``.
        (:func:`ccmpc.synthesis.dccm.synthesise` then imposes the ``W`` bounds as plain LMIs.)
        """
        region = np.asarray(region, float)
        if region.shape != (4, 2):
            raise ValueError("region.x: the quadruple tank needs four intervals [h1..h4]")
        lo, hi = region[:, 0], region[:, 1]
        if not np.all(lo > 0):
            raise ValueError("region.x: the lower bounds must be positive (z = sqrt(h) > 0 makes "
                             "the congruence T = diag(z1 z3 I, z2 z4 I) non-singular)")
        c = [float(v) for v in self.c]
        ci = [float(v) for v in self.c_in]
        B = tau * self.B_c

        def build(z: list) -> RoutePolys:
            from ccmpc.polynomial import Poly, PolyMat

            z1, z2, z3, z4 = z
            zero = Poly.constant(z1.nvars, 0.0)
            P = z1 * z2 * z3 * z4
            rest = [z2 * z3 * z4, z1 * z3 * z4, z1 * z2 * z4, z1 * z2 * z3]  # P / z_i
            abA = [[zero] * 4 for _ in range(4)]
            for i in range(4):
                abA[i][i] = P - rest[i] * (tau * c[i] / 2)
            abA[0][2] = rest[2] * (tau * ci[0] / 2)
            abA[1][3] = rest[3] * (tau * ci[1] / 2)
            return RoutePolys(w_now=[], w_next=[], a=z1 * z3, b=z2 * z4, abA=PolyMat(abA), B=B)

        return SOSRoute(
            z_lo=np.sqrt(lo),
            z_hi=np.sqrt(hi),
            coordinates=[{"state": i, "map": "sqrt", "center": 0.0, "scale": 1.0}
                         for i in range(4)],
            w_states=(),
            w_next_range=np.zeros((0, 2)),
            build=build,
            congruence_min_sq=float(min(lo[0] * lo[2], lo[1] * lo[3])),
            model={
                "name": self.name,
                "discretisation": "euler",
                "params": {k: getattr(self, k) for k in _PARAMS},
                "c": c,
                "c_in": ci,
                "B": B.tolist(),
                "equations": "h1+ = h1 + tau (-c1 sqrt(h1) + c13 sqrt(h3) + B11 v1); "
                "h2+ = h2 + tau (-c2 sqrt(h2) + c24 sqrt(h4) + B22 v2); "
                "h3+ = h3 + tau (-c3 sqrt(h3) + B32 v2); h4+ = h4 + tau (-c4 sqrt(h4) + B41 v1)",
            },
            approximation=None,
        )
