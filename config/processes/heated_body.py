"""A body heated electrically and cooled by radiation and convection (one state, ``n = 1``).

Energy balance of a body of heat capacity ``C`` [J/K], surface ``A`` [m^2] and emissivity
``eps`` in surroundings at ``T_a`` [K], heated by the power ``P`` [W]::

    C T' = P - eps sigma A (T^4 - T_a^4) - h A (T - T_a)

(Stefan-Boltzmann radiation, convection with the coefficient ``h`` [W/(m^2 K)]). The drift is
polynomial and ``B_c = 1/C`` is constant, so the library derives the rest: the SOS route
(``W`` constant, since the heater moves the only state), the equilibria (the input
``P*(T)`` for every temperature) and their sampling.
"""

from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from ccmpc.processes.base import Process, Variable, vec

SIGMA = 5.670374419e-8  # Stefan-Boltzmann constant [W/(m^2 K^4)]
DEFAULTS = {"C": 20.0, "A": 0.01, "eps": 0.9, "h": 10.0, "T_a": 300.0}
UNITS = {"C": "J/K", "A": "m^2", "eps": "1", "h": "W/(m^2 K)", "T_a": "K"}


@dataclass
class HeatedBody(Process):
    """``C T' = P - eps sigma A (T^4 - T_a^4) - h A (T - T_a)``; see the module docstring."""

    C: float = DEFAULTS["C"]
    A: float = DEFAULTS["A"]
    eps: float = DEFAULTS["eps"]
    h: float = DEFAULTS["h"]
    T_a: float = DEFAULTS["T_a"]
    substeps_per_second: float = 1.0  # RK4 of the exact plant: time constants of minutes
    name: ClassVar[str] = "heated_body"
    n: ClassVar[int] = 1
    m: ClassVar[int] = 1
    states: ClassVar[tuple] = (Variable("T", "body temperature", "K"),)
    inputs: ClassVar[tuple] = (Variable("P", "heating power", "W"),)
    time_unit: ClassVar[str] = "s"
    title: ClassVar[str] = "a radiatively cooled heated body"
    summary: ClassVar[str] = ("A body heated by the power P (W) loses heat by radiation "
                              "(T^4) and convection; its temperature T (K) must follow "
                              "targets. Time in s.")
    PARAMS_SCHEMA: ClassVar[dict] = {
        "type": "object", "additionalProperties": False,
        "properties": {k: {"type": "number", "exclusiveMinimum": 0, "default": v,
                           "description": f"[{UNITS[k]}]"} for k, v in DEFAULTS.items()}}

    def rhs_drift(self, x: Any) -> Any:
        """``f_c(T) = -(eps sigma A (T^4 - T_a^4) + h A (T - T_a)) / C``."""
        T = x[0]
        loss = self.eps * SIGMA * self.A * (T**4 - self.T_a**4) + self.h * self.A * (T - self.T_a)
        return vec([-loss / self.C], x)

    @property
    def B_c(self) -> np.ndarray:
        """``(1 / C)``: the heater moves the temperature."""
        return np.array([[1.0 / self.C]])
