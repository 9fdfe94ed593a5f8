"""Multi-timescale process models ``x+ = F(x, u, tau)``, paper equation (sys_dist_nom).

One definition serves NumPy (simulation, verification) and CasADi (MPC prediction, geodesics):
every model method accepts either a NumPy array or a CasADi symbol and returns the same kind.

Two discretisations of the continuous-time process ``x' = f_c(x) + B_c u``:

* ``euler``: ``x+ = x + tau (f_c(x) + B_c u) = f(x, tau) + B(tau) u``, exactly the paper's
  equation (coupledTanks); control affine with constant ``B(tau) = tau B_c``.
* ``exact``: the ODE integrated over ``tau`` by fixed-step classical Runge-Kutta (RK4) with
  ``substeps`` steps; converges to the true flow map as ``substeps`` grows. It is not control
  affine in general, so controllers use :meth:`Process.step` and the Jacobians, never ``f + B u``
  unless :attr:`Process.control_affine` is true.

A second process is added by subclassing :class:`Process` (``n``, ``m``, ``rhs``,
``equilibrium_input``) and registering it in :data:`MODELS`; no controller changes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, ClassVar

import casadi as ca
import numpy as np

DISCRETISATIONS = ("euler", "exact")
SQRT_FLOOR = 1e-10


def _is_casadi(*xs: Any) -> bool:
    return any(isinstance(x, (ca.SX, ca.MX, ca.DM)) for x in xs)


def _sqrt_pos(v: Any) -> Any:
    """``sqrt(max(v, 0))``: a level cannot be negative; the model is defined for ``x >= 0``.

    Symbolically (CasADi) the argument is floored at ``SQRT_FLOOR`` instead of 0, so that the
    derivative stays finite when a prediction reaches an empty tank (``sqrt'(0)`` is infinite and
    would put NaN into an NLP's Jacobian); the value changes by at most ``sqrt(SQRT_FLOOR)``.
    """
    if _is_casadi(v):
        return ca.sqrt(ca.fmax(v, SQRT_FLOOR))
    return np.sqrt(np.maximum(v, 0.0))


def _vec(parts: list, like: Any) -> Any:
    if _is_casadi(like, *parts):
        return ca.vertcat(*parts)
    return np.array(parts, dtype=float).reshape(-1)


@dataclass
class Process:
    """A continuous-time process ``x' = f_c(x) + B_c u`` with a chosen discretisation.

    Subclasses define :meth:`rhs_drift`, :attr:`B_c` and :meth:`equilibrium_input`.
    """

    discretisation: str = "euler"
    substeps_per_second: float = 20.0
    n: ClassVar[int] = 0
    m: ClassVar[int] = 0
    _fn_cache: dict = field(default_factory=dict, init=False, repr=False)

    def __post_init__(self) -> None:
        if self.discretisation not in DISCRETISATIONS:
            raise ValueError(
                f"discretisation: {self.discretisation!r} is not one of {DISCRETISATIONS}"
            )

    # --- continuous time -------------------------------------------------------------------
    def rhs_drift(self, x: Any) -> Any:  # pragma: no cover - abstract
        """Drift ``f_c(x)`` of the continuous-time model."""
        raise NotImplementedError

    @property
    def B_c(self) -> np.ndarray:  # pragma: no cover - abstract
        """Constant input matrix ``B_c`` of the continuous-time model, shape ``(n, m)``."""
        raise NotImplementedError

    def rhs(self, x: Any, u: Any) -> Any:
        """Continuous-time vector field ``f_c(x) + B_c u``."""
        if _is_casadi(x, u):
            return self.rhs_drift(x) + ca.DM(self.B_c) @ u
        return self.rhs_drift(np.asarray(x, float)) + self.B_c @ np.atleast_1d(
            np.asarray(u, float)
        )

    # --- discrete time ---------------------------------------------------------------------
    @property
    def control_affine(self) -> bool:
        """True when ``x+ = f(x, tau) + B(tau) u`` holds exactly (the Euler discretisation)."""
        return self.discretisation == "euler"

    def substeps(self, tau: float) -> int:
        """Number of RK4 steps of the ``exact`` discretisation over ``tau``."""
        return max(1, math.ceil(tau * self.substeps_per_second))

    def f(self, x: Any, tau: float) -> Any:
        """Drift of the discrete model, ``f(x, tau)`` in (sys_dist_nom) (``euler`` only)."""
        self._require_affine()
        return x + tau * self.rhs_drift(x)

    def B(self, tau: float) -> np.ndarray:
        """Input matrix of the discrete model, ``B(tau) = tau B_c`` (``euler`` only)."""
        self._require_affine()
        return tau * self.B_c

    def step(self, x: Any, u: Any, tau: float) -> Any:
        """One step of the discrete model: ``x+ = F(x, u, tau)``, (sys_dist_nom)."""
        if self.discretisation == "euler":
            return x + tau * self.rhs(x, u)
        h = tau / self.substeps(tau)
        for _ in range(self.substeps(tau)):
            k1 = self.rhs(x, u)
            k2 = self.rhs(x + 0.5 * h * k1, u)
            k3 = self.rhs(x + 0.5 * h * k2, u)
            k4 = self.rhs(x + h * k3, u)
            x = x + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
        return x

    def casadi_step(self, tau: float) -> ca.Function:
        """A cached CasADi Function ``(x, u) -> x+`` built from :meth:`step` on SX symbols."""
        key = ("step", float(tau))
        if key not in self._fn_cache:
            x = ca.SX.sym("x", self.n)
            u = ca.SX.sym("u", self.m)
            name = f"step_tau{int(round(tau * 1e6))}"
            self._fn_cache[key] = ca.Function(
                name, [x, u], [self.step(x, u, tau)], ["x", "u"], ["x_next"]
            )
        return self._fn_cache[key]

    def _jacobians(self, tau: float) -> ca.Function:
        key = ("jac", float(tau))
        if key not in self._fn_cache:
            x = ca.SX.sym("x", self.n)
            u = ca.SX.sym("u", self.m)
            xn = self.step(x, u, tau)
            name = f"jacobians_tau{int(round(tau * 1e6))}"
            self._fn_cache[key] = ca.Function(
                name, [x, u], [ca.jacobian(xn, x), ca.jacobian(xn, u)]
            )
        return self._fn_cache[key]

    def A(self, x: Any, tau: float, u: Any | None = None) -> np.ndarray:
        """Jacobian ``A = dF/dx`` at ``(x, u)`` (for ``euler`` independent of ``u``)."""
        u = np.zeros(self.m) if u is None else u
        return np.array(self._jacobians(tau)(x, u)[0])

    def B_jac(self, x: Any, tau: float, u: Any | None = None) -> np.ndarray:
        """Jacobian ``dF/du`` at ``(x, u)``; equals ``B(tau)`` for ``euler``."""
        u = np.zeros(self.m) if u is None else u
        return np.array(self._jacobians(tau)(x, u)[1])

    # --- equilibria ------------------------------------------------------------------------
    def equilibrium_input(self, x_star: Any) -> np.ndarray:
        """Least-squares ``u*`` with ``f_c(x*) + B_c u* = 0``; see :meth:`equilibrium_residual`.

        An equilibrium of the ODE is a fixed point of both discretisations, so ``u*`` does not
        depend on ``tau`` or the discretisation.
        """
        x_star = np.asarray(x_star, float)
        u, *_ = np.linalg.lstsq(self.B_c, -self.rhs_drift(x_star), rcond=None)
        return u

    def equilibrium_residual(self, x_star: Any) -> float:
        """``|f_c(x*) + B_c u*(x*)|``: zero iff ``x*`` is an equilibrium for some input."""
        x_star = np.asarray(x_star, float)
        return float(np.linalg.norm(self.rhs(x_star, self.equilibrium_input(x_star))))

    def _require_affine(self) -> None:
        if not self.control_affine:
            raise ValueError(
                f"f(x, tau) + B(tau) u is exact only for the euler discretisation, "
                f"not {self.discretisation!r}: use step() and the Jacobians"
            )


@dataclass
class CoupledTanks(Process):
    """The coupled-tank process, paper equation (coupledTanks).

    ``x1`` (upper tank) and ``x2`` (lower tank) are liquid levels in cm, ``u`` the pump voltage
    in V::

        x1' = -(sigma1/alpha1) sqrt(2 g x1) + (kp/alpha1) u
        x2' =  (sigma2/alpha2) sqrt(2 g x1) - (sigma2/alpha2) sqrt(2 g x2)

    whose Euler discretisation with interval ``tau`` is the paper's model exactly.
    """

    alpha1: float = 155.0
    alpha2: float = 15.5
    sigma1: float = 0.178
    sigma2: float = 0.178
    kp: float = 13.2
    g: float = 980.0
    n: ClassVar[int] = 2
    m: ClassVar[int] = 1

    def __post_init__(self) -> None:
        super().__post_init__()
        for name in ("alpha1", "alpha2", "sigma1", "sigma2", "kp", "g"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and value > 0 and math.isfinite(value)):
                raise ValueError(f"plant.params.{name}: must be a positive number, got {value!r}")

    # Coefficients of the model in square-root form, used by the exact SOS route:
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
        return _vec([-self.c1 * q1, self.c2 * (q1 - q2)], x)

    @property
    def B_c(self) -> np.ndarray:
        return np.array([[self.b], [0.0]])

    def A_euler(self, x: np.ndarray, tau: float) -> np.ndarray:
        """Closed-form Jacobian of the Euler model (for ``x > 0``), for tests and synthesis."""
        q1, q2 = math.sqrt(x[0]), math.sqrt(x[1])
        return np.array(
            [
                [1.0 - tau * self.c1 / (2 * q1), 0.0],
                [tau * self.c2 / (2 * q1), 1.0 - tau * self.c2 / (2 * q2)],
            ]
        )


MODELS: dict[str, type[Process]] = {"coupled_tanks": CoupledTanks}


def make_process(model: str, params: dict, discretisation: str = "euler") -> Process:
    """Build a process from its config: ``plant.model``, ``plant.params``, a discretisation."""
    if model not in MODELS:
        raise ValueError(f"plant.model: unknown model {model!r}; known: {sorted(MODELS)}")
    return MODELS[model](discretisation=discretisation, **params)
