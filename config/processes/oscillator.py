"""A lightly damped mass on a hardening spring (a Duffing oscillator), driven by a force.

Newton's law for a mass ``M`` [kg] on a spring of stiffness ``k`` [N/m] hardening with ``k3``
[N/m^3], with viscous damping ``c`` [N s/m] and the applied force ``F`` [N]::

    x' = v
    M v' = -k x - k3 x^3 - c v + F

Lightly damped (``c < 2 sqrt(k M)``: the defaults' damping ratio is 0.1); every equilibrium is
at rest (``v = 0``, ``F* = k x + k3 x^3``), so a target gives the position and leaves the
velocity ``null``. The drift is polynomial and ``B_c = (0, 1/M)`` constant, so the library
derives the rest: the SOS route with ``W = W(x)`` (the force moves only ``v``), the range of
``x+`` over the region, and the equilibria.
"""

from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from ccmpc.processes.base import Process, Variable, vec

DEFAULTS = {"M": 1.0, "k": 4.0, "k3": 2.0, "c": 0.4}
UNITS = {"M": "kg", "k": "N/m", "k3": "N/m^3", "c": "N s/m"}


@dataclass
class Oscillator(Process):
    """``x' = v``, ``M v' = -k x - k3 x^3 - c v + F``; see the module docstring."""

    M: float = DEFAULTS["M"]
    k: float = DEFAULTS["k"]
    k3: float = DEFAULTS["k3"]
    c: float = DEFAULTS["c"]
    name: ClassVar[str] = "oscillator"
    n: ClassVar[int] = 2
    m: ClassVar[int] = 1
    states: ClassVar[tuple] = (Variable("x", "position", "m"), Variable("v", "velocity", "m/s"))
    inputs: ClassVar[tuple] = (Variable("F", "force", "N"),)
    time_unit: ClassVar[str] = "s"
    title: ClassVar[str] = "a lightly damped oscillator with a hardening spring"
    summary: ClassVar[str] = ("A mass on a hardening spring, lightly damped, driven by the "
                              "force F (N): its position x (m) must follow targets at rest "
                              "(velocity v = 0, m/s). Time in s.")
    PARAMS_SCHEMA: ClassVar[dict] = {
        "type": "object", "additionalProperties": False,
        "properties": {k: {"type": "number", "exclusiveMinimum": 0, "default": v,
                           "description": f"[{UNITS[k]}]"} for k, v in DEFAULTS.items()}}

    def rhs_drift(self, x: Any) -> Any:
        """``f_c(x, v) = (v, -(k x + k3 x^3 + c v) / M)``."""
        pos, vel = x[0], x[1]
        return vec([vel, -(self.k * pos + self.k3 * pos**3 + self.c * vel) / self.M], x)

    @property
    def B_c(self) -> np.ndarray:
        """``(0, 1/M)^T``: the force accelerates the mass."""
        return np.array([[0.0], [1.0 / self.M]])
