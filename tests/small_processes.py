"""Two small polynomial processes with hand-written SOS routes, for the tests that take a one-state
process and an oscillator through every stage (``tests/test_one_state_process.py``,
``tests/test_oscillator_process.py``).

* :class:`HeatedBody` (``n = m = 1``): a body heated by ``u`` and losing heat by radiation and
  convection, in temperatures scaled by the ambient one, ``T' = -a (T^4 - T_a^4) - b (T - T_a)
  + c u``. ``B_c`` moves ``T``, so ``W`` is constant (``w_states = ()``).
* :class:`CubicOscillator` (``n = 2``, ``m = 1``): a lightly damped mass on a hardening spring,
  ``x1' = x2``, ``x2' = -k x1 - k3 x1^3 - c x2 + u``; its equilibria have ``x2 = 0``.
  ``B_c`` moves only ``x2``, so ``W = W(x1)``.

Both drifts are polynomial: each route is the Euler model itself in ``z = (x - center) / half``
on ``[-1, 1]^n``, with congruence factors ``a = b = 1`` (exact, no approximation). Neither is
registered in :data:`ccmpc.processes.MODELS` here: a test module registers the one it takes
through the stages for that module only (:func:`registered`).
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from ccmpc.processes import MODELS, register
from ccmpc.processes.base import Process, RoutePolys, SOSRoute, Variable, vec

_POS = {"type": "number", "exclusiveMinimum": 0}


def _box(region: Any) -> tuple[np.ndarray, np.ndarray]:
    region = np.asarray(region, float)
    return region.mean(axis=1), 0.5 * (region[:, 1] - region[:, 0])


def _coordinates(center: np.ndarray, half: np.ndarray) -> list[dict]:
    return [{"state": i, "map": "identity", "center": float(c), "scale": float(h)}
            for i, (c, h) in enumerate(zip(center, half, strict=True))]


@dataclass
class HeatedBody(Process):
    """``T' = -a (T^4 - T_a^4) - b (T - T_a) + c u``: see the module docstring.

    Parameters
    ----------
    a : float
        Radiative loss coefficient (emissivity times area over heat capacity) [1/s].
    b : float
        Convective loss coefficient [1/s].
    c : float
        Heating gain [1/s].
    T_a : float
        Ambient temperature (the temperature scale).
    """

    a: float = 0.1
    b: float = 0.5
    c: float = 1.0
    T_a: float = 1.0
    name: ClassVar[str] = "test_heated_body"
    n: ClassVar[int] = 1
    m: ClassVar[int] = 1
    states: ClassVar[tuple[Variable, ...]] = (Variable("T", "body temperature", ""),)
    inputs: ClassVar[tuple[Variable, ...]] = (Variable("q", "heating power", ""),)
    time_unit: ClassVar[str] = "s"
    title: ClassVar[str] = "a radiatively cooled heated body"
    PARAMS_SCHEMA: ClassVar[dict] = {
        "type": "object", "additionalProperties": False,
        "properties": {k: {**_POS, "default": v, "description": k}
                       for k, v in {"a": 0.1, "b": 0.5, "c": 1.0, "T_a": 1.0}.items()},
    }

    def rhs_drift(self, x: Any) -> Any:
        """``f_c(T) = -a (T^4 - T_a^4) - b (T - T_a)`` (NumPy or CasADi)."""
        T = x[0]
        return vec([-self.a * (T**4 - self.T_a**4) - self.b * (T - self.T_a)], x)

    @property
    def B_c(self) -> np.ndarray:
        """``(c)``: the heater moves ``T``."""
        return np.array([[self.c]])

    def sample_equilibria(self, region: np.ndarray, n: int,
                          rng: np.random.Generator) -> np.ndarray:
        """Every ``T`` is an equilibrium (``u* = -f_c(T) / c``): uniform in the region."""
        region = np.asarray(region, float)
        return rng.uniform(region[0, 0], region[0, 1], size=(n, 1))

    def sos_route(self, tau: float, region: np.ndarray) -> SOSRoute:
        """``z = (T - center) / half``, ``W`` constant, ``a = b = 1``; exact."""
        center, half = _box(region)
        a, b = float(self.a), float(self.b)

        def build(z: list) -> RoutePolys:
            from ccmpc.polynomial import Poly, PolyMat

            one = Poly.constant(z[0].nvars, 1.0)
            T = z[0] * float(half[0]) + float(center[0])
            A = PolyMat([[one * (1.0 - tau * b) - (T**3) * (4.0 * tau * a)]])
            return RoutePolys(w_now=[], w_next=[], a=one, b=one, abA=A, B=tau * self.B_c)

        return SOSRoute(z_lo=-np.ones(1), z_hi=np.ones(1), coordinates=_coordinates(center, half),
                        w_states=(), w_next_range=np.zeros((0, 2)), build=build,
                        congruence_min_sq=1.0,
                        model={"name": self.name, "discretisation": "euler", "a": a, "b": b,
                               "equations": "T+ = T + tau (-a (T^4 - T_a^4) - b (T - T_a) + c u)"})


@dataclass
class CubicOscillator(Process):
    """``x1' = x2``, ``x2' = -k x1 - k3 x1^3 - c x2 + u``: see the module docstring.

    Parameters
    ----------
    k : float
        Linear spring stiffness per mass [1/s^2].
    k3 : float
        Cubic (hardening) stiffness per mass [1/(m^2 s^2)].
    c : float
        Damping per mass [1/s] (light: ``c < 2 sqrt(k)``).
    """

    k: float = 1.0
    k3: float = 0.5
    c: float = 0.2
    name: ClassVar[str] = "test_cubic_oscillator"
    n: ClassVar[int] = 2
    m: ClassVar[int] = 1
    states: ClassVar[tuple[Variable, ...]] = (Variable("x1", "position", "m"),
                                              Variable("x2", "velocity", "m/s"))
    inputs: ClassVar[tuple[Variable, ...]] = (Variable("u", "force per mass", "m/s^2"),)
    time_unit: ClassVar[str] = "s"
    title: ClassVar[str] = "a lightly damped oscillator with a hardening spring"
    PARAMS_SCHEMA: ClassVar[dict] = {
        "type": "object", "additionalProperties": False,
        "properties": {k: {**_POS, "default": v, "description": k}
                       for k, v in {"k": 1.0, "k3": 0.5, "c": 0.2}.items()},
    }

    def rhs_drift(self, x: Any) -> Any:
        """``f_c(x) = (x2, -k x1 - k3 x1^3 - c x2)`` (NumPy or CasADi)."""
        return vec([x[1], -self.k * x[0] - self.k3 * x[0] ** 3 - self.c * x[1]], x)

    @property
    def B_c(self) -> np.ndarray:
        """``(0, 1)^T``: the force moves only the velocity."""
        return np.array([[0.0], [1.0]])

    def complete_target(self, x: list) -> np.ndarray:
        """A target gives ``x1``; ``x2`` is 0 at every equilibrium (``null`` fills it in)."""
        if len(x) != 2 or x[0] is None:
            raise ValueError("an oscillator target needs [x1, x2] with x1 given")
        if x[1] is not None and x[1] != 0:
            raise ValueError(f"x2 = {x[1]:g}: the velocity is 0 at every equilibrium")
        return np.array([float(x[0]), 0.0])

    def sample_equilibria(self, region: np.ndarray, n: int,
                          rng: np.random.Generator) -> np.ndarray:
        """``(x1, 0)`` with ``x1`` uniform in the region (which must contain ``x2 = 0``)."""
        region = np.asarray(region, float)
        if not region[1, 0] <= 0.0 <= region[1, 1]:
            raise ValueError("the region contains no equilibrium of the oscillator (x2 = 0)")
        return np.column_stack([rng.uniform(region[0, 0], region[0, 1], size=n), np.zeros(n)])

    def sos_route(self, tau: float, region: np.ndarray) -> SOSRoute:
        """``z = (x - center) / half``, ``W = W(x1)``, ``a = b = 1``; exact."""
        region = np.asarray(region, float)
        center, half = _box(region)
        k, k3, c = float(self.k), float(self.k3), float(self.c)

        def build(z: list) -> RoutePolys:
            from ccmpc.polynomial import Poly, PolyMat

            one = Poly.constant(z[0].nvars, 1.0)
            x1 = z[0] * float(half[0]) + float(center[0])
            x2 = z[1] * float(half[1]) + float(center[1])
            A = PolyMat([[one, one * tau],
                         [one * (-tau * k) - (x1**2) * (3.0 * tau * k3), one * (1.0 - tau * c)]])
            return RoutePolys(w_now=[x1], w_next=[x1 + x2 * tau], a=one, b=one, abA=A,
                              B=tau * self.B_c)

        # x1+ = x1 + tau x2 is affine and separable: its exact range over the box
        w_next = [region[0, 0] + tau * region[1, 0], region[0, 1] + tau * region[1, 1]]
        return SOSRoute(z_lo=-np.ones(2), z_hi=np.ones(2), coordinates=_coordinates(center, half),
                        w_states=(0,), w_next_range=np.array([w_next]), build=build,
                        congruence_min_sq=1.0,
                        model={"name": self.name, "discretisation": "euler", "k": k, "k3": k3,
                               "c": c, "equations": "x1+ = x1 + tau x2; "
                               "x2+ = x2 + tau (-k x1 - k3 x1^3 - c x2 + u)"})


@contextmanager
def registered(cls: type[Process]) -> Iterator[type[Process]]:
    """``cls`` in :data:`ccmpc.processes.MODELS` inside the block; the registry restored after."""
    before = MODELS.get(cls.name)
    register(cls)
    try:
        yield cls
    finally:
        if before is None:
            MODELS.pop(cls.name, None)
        else:
            MODELS[cls.name] = before
