"""A user's process module and whole-study config as files outside ``ccmpc/`` (written to a
scratch directory by :func:`write_study`), for the tests of ``plant.module``.

The module is the two-state polynomial reaction cascade of ``tests/test_third_process.py``
(``x1' = -a x1 + c x2^2``, ``x2' = -x2 + u``) with its hand-written SOS route, as a user would
write it: it imports only ``ccmpc.processes.base``, ``numpy`` and ``ccmpc.polynomial``, and never
calls ``register``. The config names it by a path relative to the config's own directory.
"""

from __future__ import annotations

from pathlib import Path

import yaml

MODEL = "user_cascade"
MODULE_TEXT = '''"""A reaction cascade: x1' = -a x1 + c x2^2, x2' = -x2 + u (a user's process)."""

import math
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from ccmpc.processes.base import Process, RoutePolys, SOSRoute, Variable, vec

_POS = {"type": "number", "exclusiveMinimum": 0}


@dataclass
class UserCascade(Process):
    """The product x1 decays at rate a and forms from the intermediate x2 at rate c x2^2."""

    a: float = 1.0
    c: float = 0.5
    name: ClassVar[str] = "user_cascade"
    n: ClassVar[int] = 2
    m: ClassVar[int] = 1
    states: ClassVar[tuple] = (Variable("x1", "product", "mol/L"),
                               Variable("x2", "intermediate", "mol/L"))
    inputs: ClassVar[tuple] = (Variable("u", "feed of the intermediate", "mol/(L s)"),)
    time_unit: ClassVar[str] = "s"
    PARAMS_SCHEMA: ClassVar[dict] = {
        "type": "object", "additionalProperties": False,
        "properties": {"a": {**_POS, "default": 1.0}, "c": {**_POS, "default": 0.5}}}

    def rhs_drift(self, x: Any) -> Any:
        return vec([-self.a * x[0] + self.c * x[1] ** 2, -x[1]], x)

    @property
    def B_c(self) -> np.ndarray:
        return np.array([[0.0], [1.0]])

    def complete_target(self, x: list) -> np.ndarray:
        if len(x) != 2 or (x[0] is None and x[1] is None):
            raise ValueError("a cascade target needs [x1, x2] with at least one of them given")
        if x[1] is None:
            return np.array([float(x[0]), math.sqrt(self.a * x[0] / self.c)])
        if x[0] is None:
            return np.array([self.c * x[1] ** 2 / self.a, float(x[1])])
        return np.array(x, dtype=float)

    def sample_equilibria(self, region, n, rng):
        region = np.asarray(region, float)
        lo = max(region[1, 0], 0.0, math.sqrt(self.a * max(region[0, 0], 0.0) / self.c))
        hi = min(region[1, 1], math.sqrt(self.a * max(region[0, 1], 0.0) / self.c))
        x2 = rng.uniform(lo, hi, size=n)
        return np.column_stack([self.c * x2 ** 2 / self.a, x2])

    def sos_route(self, tau: float, region) -> SOSRoute:
        region = np.asarray(region, float)
        center, half = region.mean(axis=1), 0.5 * (region[:, 1] - region[:, 0])
        a, c = float(self.a), float(self.c)

        def build(z):
            from ccmpc.polynomial import Poly, PolyMat

            one, zero = Poly.constant(z[0].nvars, 1.0), Poly.constant(z[0].nvars, 0.0)
            x1 = z[0] * float(half[0]) + float(center[0])
            x2 = z[1] * float(half[1]) + float(center[1])
            A = PolyMat([[one * (1.0 - tau * a), x2 * (2.0 * tau * c)],
                         [zero, one * (1.0 - tau)]])
            return RoutePolys(w_now=[x1], w_next=[x1 * (1.0 - tau * a) + (x2 ** 2) * (tau * c)],
                              a=one, b=one, abA=A, B=tau * self.B_c)

        k, (lo2, hi2) = 1.0 - tau * a, region[1]
        r1 = sorted((k * region[0, 0], k * region[0, 1]))
        sq_lo = 0.0 if lo2 <= 0.0 <= hi2 else min(lo2 ** 2, hi2 ** 2)
        w_next = [r1[0] + tau * c * sq_lo, r1[1] + tau * c * max(lo2 ** 2, hi2 ** 2)]
        return SOSRoute(
            z_lo=-np.ones(2), z_hi=np.ones(2),
            coordinates=[{"state": i, "map": "identity", "center": float(center[i]),
                          "scale": float(half[i])} for i in range(2)],
            w_states=(0,), w_next_range=np.array([w_next]), build=build,
            congruence_min_sq=1.0, approximation=None,
            model={"name": self.name, "discretisation": "euler", "a": a, "c": c})
'''

DT = 0.1
BETA = 0.3


def study(module: str = "processes/cascade.py") -> dict:
    """A small whole study of the cascade: two metrics (tau = 0.1, 0.5), the main run only."""
    return {
        "plant": {"model": MODEL, "module": module, "params": {"a": 1.0},
                  "discretisation": "euler", "dt": DT},
        "bounds": {"x": [[0.0, 3.0], [0.0, 3.0]], "u": [[0.0, 4.0]]},
        "region": {"x": [[0.25, 2.5], [0.5, 2.5]]},
        "scenario": {"x0": [0.5, 0.8], "t_end": 1.0,
                     "targets": [{"t": 0.0, "x": [None, 1.2]}, {"t": 0.5, "x": [1.5, None]}]},
        "mpc": {"cost": "input_energy", "beta": BETA,
                "segments": [{"tau": DT, "N": 2}, {"tau": 5 * DT, "N": 3}]},
        "synthesis": {"W_degree": 2, "L_degree": 4, "check_grid": 21, "bounds_grid": 101},
        "model_error": {"cells": 4, "recheck_samples": 20},
        "verification": {"grid": 6, "random": 20, "pairs": 10, "u_grid": 21},
        "baselines": [],
        "scaling": {"k_hat": [], "N_last": []},
        "sweep": {"beta": [BETA], "N2": [3], "tau2": [5 * DT]},
    }


def write_study(root: Path, module_text: str = MODULE_TEXT, **kw) -> tuple[Path, Path]:
    """``(config file, module file)``: ``root/study.yaml`` naming ``processes/cascade.py``
    relative to ``root``."""
    module = root / "processes" / "cascade.py"
    module.parent.mkdir(parents=True, exist_ok=True)
    module.write_text(module_text)
    config = root / "study.yaml"
    config.write_text(yaml.safe_dump(study(**kw), sort_keys=False))
    return config, module
