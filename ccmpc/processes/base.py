"""The plant interface: multi-timescale process models ``x+ = F(x, u, tau)``, paper (sys_dist_nom).

A process is a continuous-time, control-affine model ``x' = f_c(x) + B_c u`` defined once, in its
own module under :mod:`ccmpc.processes`, by subclassing :class:`Process`. Everything else in
``ccmpc`` (synthesis, verification, MPC, simulation, tables, plots, config validation) takes a
process through this interface only.

What a process module provides
------------------------------
* ``name``, ``n``, ``m``, :attr:`Process.states` and :attr:`Process.inputs` (names, labels,
  units), :attr:`Process.time_unit`; ``PARAMS_SCHEMA``, the JSON schema of its ``plant.params``
  (validated, defaults filled, by :func:`ccmpc.processes.make_process`).
* :meth:`Process.rhs_drift` (one function, written with :func:`vec`, for NumPy, CasADi and the
  polynomials of :mod:`ccmpc.polynomial`) and :attr:`Process.B_c`; the Euler and exact (RK4)
  discretisations, CasADi Jacobians and equilibrium inputs follow from these generically.

That is enough when the drift is polynomial: the rest has defaults derived from it. A process
overrides them where it has something better or where the drift is not polynomial:

* :meth:`Process.rhs_batch`: ``f_c`` and ``df_c/dx`` at many points (default: the CasADi
  Jacobian of ``rhs_drift``; a closed form is faster, and an independent check); the batched
  discrete Jacobians (:meth:`Process.batch_step`, Euler or RK4 with its variational
  equations) are built on it.
* :meth:`Process.complete_target` and :meth:`Process.sample_equilibria`: the equilibria
  (default: solved from the polynomial drift, :class:`ccmpc.processes.equilibria.Equilibria`).
* :meth:`Process.sos_route`: the process's polynomial model of (tractable_con) for the SOS
  programme (:class:`ccmpc.processes.route.SOSRoute`); default: the Euler model itself, derived
  by polynomial algebra (:func:`ccmpc.processes.derive.derived_route`). A non-polynomial drift
  needs a hand-written route: an exact substitution (the tanks' ``z = sqrt(x)``) or a
  polynomial approximation with its stated error (the CSTR's Arrhenius fit). Synthesis checks
  every route against the process's own Euler step and Jacobian
  (:func:`ccmpc.synthesis.route_check.check_route`).

Two discretisations of the continuous-time process:

* ``euler``: ``x+ = x + tau (f_c(x) + B_c u) = f(x, tau) + B(tau) u``, control affine with
  constant ``B(tau) = tau B_c`` (the paper's models).
* ``exact``: the ODE integrated over ``tau`` by fixed-step classical Runge-Kutta (RK4) with
  ``substeps`` steps; converges to the true flow map as ``substeps`` grows. It is not control
  affine in general, so controllers use :meth:`Process.step` and the Jacobians.
"""

from __future__ import annotations

import inspect
import math
from dataclasses import dataclass, field
from typing import Any, ClassVar

import casadi as ca
import numpy as np

from ccmpc.polynomial import Poly
from ccmpc.processes.derive import NotPolynomialError, derived_route, drift_polys
from ccmpc.processes.equilibria import Equilibria
from ccmpc.processes.route import RoutePolys, SOSRoute

__all__ = [
    "BATCH_CHUNK", "DISCRETISATIONS", "Process", "RoutePolys", "SOSRoute", "SQRT_FLOOR",
    "Variable", "is_casadi", "vec",
]


DISCRETISATIONS = ("euler", "exact")
SQRT_FLOOR = 1e-10
BATCH_CHUNK = 8192
"""Rows per block of :meth:`Process.batch_step`'s RK4 with its variational equations (blocks
that stay in cache)."""


def is_casadi(*xs: Any) -> bool:
    """True if any argument is a CasADi SX / MX / DM."""
    return any(isinstance(x, (ca.SX, ca.MX, ca.DM)) for x in xs)


def _polys_in(x: Any) -> Poly | None:
    """The first :class:`Poly` in ``x`` (a Poly, or a sequence / object array holding one)."""
    if isinstance(x, Poly):
        return x
    if isinstance(x, (list, tuple)) or (isinstance(x, np.ndarray) and x.dtype == object):
        return next((v for v in np.ravel(np.asarray(x, dtype=object)) if isinstance(v, Poly)),
                    None)
    return None


def vec(parts: list, like: Any) -> Any:
    """A column of ``parts``: CasADi if any part (or ``like``) is symbolic; a NumPy object array
    of :class:`Poly` (numbers made constant polynomials) if any part (or ``like``) is a
    polynomial; else NumPy ``(n,)``."""
    if is_casadi(like, *parts):
        return ca.vertcat(*parts)
    poly = next((p for p in (_polys_in(v) for v in (*parts, like)) if p is not None), None)
    if poly is not None:
        out = np.empty(len(parts), dtype=object)
        out[:] = [v if isinstance(v, Poly) else Poly.constant(poly.nvars, float(v))
                  for v in parts]
        return out
    return np.array(parts, dtype=float).reshape(-1)


@dataclass(frozen=True)
class Variable:
    """A state or input of a process: its symbol, a human label and its unit."""

    name: str
    label: str
    unit: str


def _stacked_product(vals: np.ndarray, entries: list[list[tuple[int, int]]],
                     B: np.ndarray) -> np.ndarray:
    """``C[:, :, k] = A[:, :, k] @ B[:, :, k]`` for a stack ``A`` given by its entries that may
    be nonzero (``entries[i]``: ``(j, row of vals)`` of row ``i``, ``j`` ascending; ``vals``
    ``(nnz, N)``) and a component-major stack ``B`` ``(p, q, N)``: the sum over ``j`` in order,
    each term a product of two rows of the ``N`` points (a zero entry adds nothing)."""
    out = np.zeros((len(entries), B.shape[1], B.shape[2]))
    for i, row in enumerate(entries):
        for j, k in row:
            out[i] += vals[k] * B[j]
    return out


@dataclass
class Process:
    """A continuous-time process ``x' = f_c(x) + B_c u`` with a chosen discretisation.

    Subclasses set ``name``, ``n``, ``m``, ``states``, ``inputs``, ``time_unit``,
    ``PARAMS_SCHEMA`` and (for the report) ``title`` and ``summary``, and define
    :meth:`rhs_drift` and :attr:`B_c`; :meth:`rhs_batch`, :meth:`complete_target`,
    :meth:`sample_equilibria` and :meth:`sos_route` have defaults, derived for a polynomial
    drift (see the module docstring).
    """

    discretisation: str = "euler"
    substeps_per_second: float = 20.0
    name: ClassVar[str] = ""
    n: ClassVar[int] = 0
    m: ClassVar[int] = 0
    states: ClassVar[tuple[Variable, ...]] = ()
    inputs: ClassVar[tuple[Variable, ...]] = ()
    time_unit: ClassVar[str] = "s"
    PARAMS_SCHEMA: ClassVar[dict] = {"type": "object"}
    title: ClassVar[str] = ""
    """The process in a few words for the report's title, e.g. ``"an exothermic CSTR"``."""
    summary: ClassVar[str] = ""
    """One paragraph of plain text for the report: the process, its states, inputs and units."""
    notes: ClassVar[dict] = {}
    """Commentary on this process for the report's captions, by topic, in plain text with no
    number of any run (captions compute those from the run's data): ``falling_target``, what a
    target below the current state asks of the process (the scenario captions)."""
    _fn_cache: dict = field(default_factory=dict, init=False, repr=False)

    def __post_init__(self) -> None:
        if self.discretisation not in DISCRETISATIONS:
            raise ValueError(
                f"discretisation: {self.discretisation!r} is not one of {DISCRETISATIONS}"
            )

    # --- continuous time -------------------------------------------------------------------
    def rhs_drift(self, x: Any) -> Any:  # pragma: no cover - abstract
        """Drift ``f_c(x)`` of the continuous-time model (NumPy ``(n,)`` or a CasADi column)."""
        raise NotImplementedError

    @property
    def B_c(self) -> np.ndarray:  # pragma: no cover - abstract
        """Constant input matrix ``B_c`` of the continuous-time model, shape ``(n, m)``."""
        raise NotImplementedError

    def rhs_batch(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``f_c`` and ``df_c/dx`` at the rows of ``X (N, n)``: ``((N, n), (N, n, n))``.

        The default maps the CasADi Jacobian of :meth:`rhs_drift` over the points; a process
        module overrides it with its closed form (faster, and an independent check).
        """
        key = ("rhs_batch",)
        if key not in self._fn_cache:
            x = ca.SX.sym("x", self.n)
            f = self.rhs_drift(x)
            self._fn_cache[key] = ca.Function("rhs_jac", [x], [f, ca.jacobian(f, x)])
        X = np.atleast_2d(np.asarray(X, float))
        N = X.shape[0]
        f, J = self._fn_cache[key].map(N)(X.T)
        return np.array(f).T, np.array(J).reshape(self.n, N, self.n).transpose(1, 0, 2)

    def rhs(self, x: Any, u: Any) -> Any:
        """Continuous-time vector field ``f_c(x) + B_c u``."""
        if is_casadi(x, u):
            return self.rhs_drift(x) + ca.DM(self.B_c) @ u
        return self.rhs_drift(np.asarray(x, float)) + self.B_c @ np.atleast_1d(
            np.asarray(u, float)
        )

    @property
    def u_free_states(self) -> tuple[int, ...]:
        """States that ``u`` does not move in one Euler step (zero rows of ``B_c``).

        ``W`` of these states makes ``W(x+)`` independent of ``u`` in (tractable_con).
        """
        return tuple(int(i) for i in np.where(~np.any(self.B_c != 0, axis=1))[0])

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

    def step(self, x: Any, u: Any, tau: float, w: Any = None) -> Any:
        """One step of the discrete model: ``x+ = F(x, u, tau)``, (sys_dist_nom). ``w``, a
        constant additive disturbance of the vector field (``x' = f_c + B_c u + w``), is for
        simulating an unmeasured disturbance; the models the MPC predicts with have none."""
        def rhs(x_: Any) -> Any:
            return self.rhs(x_, u) if w is None else self.rhs(x_, u) + w

        if self.discretisation == "euler":
            return x + tau * rhs(x)
        h = tau / self.substeps(tau)
        for _ in range(self.substeps(tau)):
            k1 = rhs(x)
            k2 = rhs(x + 0.5 * h * k1)
            k3 = rhs(x + 0.5 * h * k2)
            k4 = rhs(x + h * k3)
            x = x + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
        return x

    def batch_step(self, X: Any, U: Any, tau: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``x+ = F(x, u, tau)``, ``A = dF/dx``, ``B = dF/du`` at many points, (sys_dist_nom).

        ``X (N, n)``, ``U (N, m)`` -> ``(x+ (N, n), A (N, n, n), B (N, n, m))`` from
        :meth:`rhs_batch`: Euler directly; RK4 with its variational equations (``Phi = dx/dx0``,
        ``Psi = dx/du``), which for an explicit Runge-Kutta method *is* the derivative of the
        discrete map.
        """
        X = np.atleast_2d(np.asarray(X, dtype=float))
        N, n, m = X.shape[0], self.n, self.m
        U = np.asarray(U, dtype=float).reshape(N, m)
        if self.discretisation != "euler" and N > BATCH_CHUNK:  # row by row the same numbers
            parts = [self.batch_step(X[i:i + BATCH_CHUNK], U[i:i + BATCH_CHUNK], tau)
                     for i in range(0, N, BATCH_CHUNK)]
            return tuple(np.concatenate(z) for z in zip(*parts, strict=True))
        UB = U @ self.B_c.T
        if self.discretisation == "euler":
            f, J = self.rhs_batch(X)
            return (X + tau * (f + UB), np.eye(n) + tau * J,
                    tau * np.array(np.broadcast_to(self.B_c, (N, n, m))))
        steps = self.substeps(tau)
        h = tau / steps
        # Phi, Psi and the Jacobians component-major, (n, n, N): each entry one contiguous row
        # of the N points, the products (_stacked_product) a few vector operations per entry
        x, Phi, Psi = X.copy(), np.zeros((n, n, N)), np.zeros((n, m, N))
        Phi[np.arange(n), np.arange(n)] = 1.0
        Bc = self.B_c[:, :, None]
        sparse, dense = self._jacobian_entries(), self._jacobian_entries(dense=True)
        for _ in range(steps):
            k = []
            xs, Ps, Qs = x, Phi, Psi
            for c in (0.0, 0.5, 0.5, 1.0):
                if k:
                    kx, kP, kQ = k[-1]
                    xs, Ps, Qs = x + c * h * kx, Phi + c * h * kP, Psi + c * h * kQ
                f, J = self.rhs_batch(xs)
                # only the Jacobian's structural nonzeros (of rhs_drift), unless rhs_batch
                # gives a nonzero elsewhere
                ent = sparse if not np.any(J[:, sparse[2], sparse[3]]) else dense
                vals = np.ascontiguousarray(J[:, ent[0], ent[1]].T)
                k.append((f + UB, _stacked_product(vals, ent[4], Ps),
                          _stacked_product(vals, ent[4], Qs) + Bc))
            x = x + (h / 6) * (k[0][0] + 2 * k[1][0] + 2 * k[2][0] + k[3][0])
            Phi = Phi + (h / 6) * (k[0][1] + 2 * k[1][1] + 2 * k[2][1] + k[3][1])
            Psi = Psi + (h / 6) * (k[0][2] + 2 * k[1][2] + 2 * k[2][2] + k[3][2])
        return (x, np.ascontiguousarray(np.moveaxis(Phi, -1, 0)),
                np.ascontiguousarray(np.moveaxis(Psi, -1, 0)))

    def _jacobian_entries(self, dense: bool = False) -> tuple:
        """The entries of ``df_c/dx`` that may be nonzero, from the CasADi Jacobian of
        :meth:`rhs_drift` (structural; every entry with ``dense``): ``(rows, cols, zero rows,
        zero cols, per row [(col, position)])``, row-major."""
        key = ("jacobian_entries", dense)
        if key not in self._fn_cache:
            n = self.n
            pattern = np.ones((n, n), bool)
            if not dense:
                x = ca.SX.sym("x", n)
                sp = ca.jacobian(self.rhs_drift(x), x).sparsity()
                pattern[:] = False
                pattern[np.array(sp.row(), int), np.array(sp.get_col(), int)] = True
            rows, cols = np.nonzero(pattern)
            zr, zc = np.nonzero(~pattern)
            per_row: list[list[tuple[int, int]]] = [[] for _ in range(n)]
            for pos, (i, j) in enumerate(zip(rows.tolist(), cols.tolist(), strict=True)):
                per_row[i].append((j, pos))
            self._fn_cache[key] = (rows, cols, zr, zc, per_row)
        return self._fn_cache[key]

    def mapped_jacobians(self, X: Any, U: Any,
                         tau: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`batch_step`'s ``(x+ (N, n), A (N, n, n), B (N, n, m))`` from the CasADi
        step's Jacobians (:meth:`casadi_jacobians`: the same discrete map, differentiated
        symbolically) mapped over the rows. For the tens to hundreds of points of one path
        with the ``exact`` discretisation, whose NumPy RK4 stages (hundreds of substeps) cost
        more in call overhead than in arithmetic; equal to :meth:`batch_step` to rounding."""
        X = np.atleast_2d(np.asarray(X, dtype=float))
        N, n, m = X.shape[0], self.n, self.m
        U = np.asarray(U, dtype=float).reshape(N, m)
        key = ("jac_map", float(tau), N)
        if key not in self._fn_cache:
            self._fn_cache[key] = self.casadi_jacobians(tau).map(N)
        xn, A, B = self._fn_cache[key](X.T, U.T)
        return (np.array(xn).T, np.array(A).reshape(n, N, n).transpose(1, 0, 2),
                np.array(B).reshape(n, N, m).transpose(1, 0, 2))

    def path_jacobians(self, X: Any, U: Any, tau: float,
                       compile: bool = True) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`mapped_jacobians`' ``(x+ (N, n), A (N, n, n), B (N, n, m))`` by the variational
        equations instead: one RK4 substep of ``(x, Phi, Psi)`` folded over the substeps
        (:meth:`variational_flow`) and mapped over the rows, compiled to C when ``compile``
        (:func:`ccmpc.codegen.compiled`, one small library per ``tau``). For the points of one
        path at every MPC step (the model-error margin's path form), where the unrolled
        Jacobians of :meth:`casadi_jacobians` are slow to evaluate and to compile (minutes for
        a stiff process). Euler: :meth:`batch_step`."""
        if self.control_affine:
            return self.batch_step(X, U, tau)
        X = np.atleast_2d(np.asarray(X, dtype=float))
        N, n, m = X.shape[0], self.n, self.m
        U = np.asarray(U, dtype=float).reshape(N, m)
        key = ("path_jac", float(tau), N, bool(compile))
        if key not in self._fn_cache:
            fold_key = ("variational_fold", float(tau), bool(compile))
            if fold_key not in self._fn_cache:
                fold = self.variational_flow(tau)
                if compile:
                    from ccmpc.codegen import compiled

                    fold = compiled(fold)
                self._fn_cache[fold_key] = fold
            self._fn_cache[key] = self._fn_cache[fold_key].map(N)
        S0 = np.vstack([X.T, np.tile(np.eye(n).reshape(-1, 1), (1, N)), np.zeros((n * m, N))])
        out = np.array(self._fn_cache[key](S0, U.T))
        A = out[n:n + n * n].T.reshape(N, n, n).transpose(0, 2, 1)   # vec(Phi) column-major
        B = out[n + n * n:].T.reshape(N, m, n).transpose(0, 2, 1)
        return np.ascontiguousarray(out[:n].T), np.ascontiguousarray(A), np.ascontiguousarray(B)

    def variational_flow(self, tau: float) -> ca.Function:
        """The ``exact`` step over ``tau`` with its variational equations, ``(s0, u) -> s`` on
        ``s = (x, vec(Phi), vec(Psi))`` (``Phi = dx/dx0``, ``Psi = dx/du``, column-major): one
        RK4 substep, the same stages as :meth:`batch_step`, folded over :meth:`substeps`."""
        n, m = self.n, self.m
        steps = self.substeps(tau)
        h = tau / steps
        x, u = ca.SX.sym("x", n), ca.SX.sym("u", m)
        P, Q = ca.SX.sym("Phi", n, n), ca.SX.sym("Psi", n, m)
        f = self.rhs_drift(x)
        rhs_jac = ca.Function("rhs_jac", [x], [f, ca.jacobian(f, x)])
        Bc = ca.DM(self.B_c)
        k: list = []
        xs, Ps, Qs = x, P, Q
        for c in (0.0, 0.5, 0.5, 1.0):
            if k:
                kx, kP, kQ = k[-1]
                xs, Ps, Qs = x + c * h * kx, P + c * h * kP, Q + c * h * kQ
            fx, J = rhs_jac(xs)
            k.append((fx + ca.mtimes(Bc, u), ca.mtimes(J, Ps), ca.mtimes(J, Qs) + Bc))
        new = [z + (h / 6) * (k[0][i] + 2 * k[1][i] + 2 * k[2][i] + k[3][i])
               for i, z in enumerate((x, P, Q))]
        s = ca.vertcat(x, ca.vec(P), ca.vec(Q))
        sub = ca.Function("ccmpc_rk4_variational", [s, u],
                          [ca.vertcat(new[0], ca.vec(new[1]), ca.vec(new[2]))])
        s0, um = ca.MX.sym("s0", s.numel()), ca.MX.sym("u", m)
        out = sub.fold(steps)(s0, ca.repmat(um, 1, steps))
        return ca.Function("ccmpc_rk4_flow", [s0, um], [out])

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

    def casadi_jacobians(self, tau: float) -> ca.Function:
        """A cached CasADi Function ``(x, u) -> (x+, dF/dx, dF/du)``."""
        key = ("jac", float(tau))
        if key not in self._fn_cache:
            x = ca.SX.sym("x", self.n)
            u = ca.SX.sym("u", self.m)
            xn = self.step(x, u, tau)
            name = f"jacobians_tau{int(round(tau * 1e6))}"
            self._fn_cache[key] = ca.Function(
                name, [x, u], [xn, ca.jacobian(xn, x), ca.jacobian(xn, u)]
            )
        return self._fn_cache[key]

    def A(self, x: Any, tau: float, u: Any | None = None) -> np.ndarray:
        """Jacobian ``A = dF/dx`` at ``(x, u)`` (for ``euler`` independent of ``u``)."""
        u = np.zeros(self.m) if u is None else u
        return np.array(self.casadi_jacobians(tau)(x, u)[1])

    def B_jac(self, x: Any, tau: float, u: Any | None = None) -> np.ndarray:
        """Jacobian ``dF/du`` at ``(x, u)``; equals ``B(tau)`` for ``euler``."""
        u = np.zeros(self.m) if u is None else u
        return np.array(self.casadi_jacobians(tau)(x, u)[2])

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

    def drift_polynomials(self) -> list[Poly]:
        """``f_c`` as ``n`` exact polynomials in the states (:func:`ccmpc.processes.derive.
        drift_polys`, cached); ``ValueError`` (one line) if the drift is not polynomial."""
        key = ("drift_polys",)
        if key not in self._fn_cache:
            try:
                self._fn_cache[key] = drift_polys(self)
            except NotPolynomialError as exc:
                self._fn_cache[key] = str(exc)
        got = self._fn_cache[key]
        if isinstance(got, str):
            raise NotPolynomialError(got)
        return got

    def _equilibria(self) -> Equilibria:
        key = ("equilibria",)
        if key not in self._fn_cache:
            self._fn_cache[key] = Equilibria(self.drift_polynomials(), self.B_c, self.name)
        return self._fn_cache[key]

    def complete_target(self, x: list, region: Any = None) -> np.ndarray:
        """The equilibrium ``x*`` from a partial target (``None`` where the process fills in).

        A complete target is returned as given (the config checks it is an equilibrium). The
        default solves ``f_c(x) + B_c u = 0`` for the null components and ``u`` when the drift
        is polynomial (:meth:`ccmpc.processes.equilibria.Equilibria.complete`: in ``region``
        if given, ``(n, 2)``; one ``ValueError`` line when there is none or it is not unique);
        a process with another drift overrides it or takes only complete targets.
        """
        if not any(v is None for v in x):
            return np.asarray(x, float)
        try:
            eq = self._equilibria()
        except NotPolynomialError as exc:
            raise ValueError(f"{self.name} needs every component of a target (no nulls): "
                             f"{str(exc).partition(': ')[2]}") from None
        return eq.complete(list(x), region)

    def target_equilibrium(self, x: list, region: Any) -> np.ndarray:
        """:meth:`complete_target` in ``region`` when the process's ``complete_target`` takes
        one (the default does), else without it."""
        if "region" in inspect.signature(self.complete_target).parameters:
            return self.complete_target(x, region=region)
        return self.complete_target(x)

    def sample_equilibria(self, region: np.ndarray, n: int,
                          rng: np.random.Generator) -> np.ndarray:
        """``n`` equilibria ``x*`` in the box ``region`` (uniform-ish along the equilibrium set).

        The default, for a polynomial drift: :meth:`ccmpc.processes.equilibria.Equilibria.
        sample`; a process with another drift must override it.
        """
        try:
            eq = self._equilibria()
        except NotPolynomialError as exc:
            raise ValueError(f"{exc}; a process with a non-polynomial drift defines its own "
                             f"sample_equilibria") from None
        return eq.sample(region, n, rng)

    # --- polynomial route for the SOS programme ---------------------------------------------
    def sos_route(self, tau: float, region: np.ndarray) -> SOSRoute:
        """The polynomial model of (tractable_con) at ``tau`` on ``region`` (Euler); see
        :class:`ccmpc.processes.route.SOSRoute`.

        The default, for a polynomial drift, is the Euler model itself
        (:func:`ccmpc.processes.derive.derived_route`); otherwise one ``ValueError`` line
        naming ``plant.model``: a process with a non-polynomial drift writes its own route.
        """
        try:
            f = self.drift_polynomials()
        except NotPolynomialError as exc:
            raise ValueError(f"plant.model: {exc}; a process with a non-polynomial drift "
                             f"defines its own sos_route") from None
        return derived_route(self, f, tau, region)

    def describe(self) -> dict:
        """Names, labels and units for tables, plots and recordings."""
        return {
            "model": self.name,
            "n": self.n,
            "m": self.m,
            "states": [vars(s) for s in self.states],
            "inputs": [vars(s) for s in self.inputs],
            "time_unit": self.time_unit,
            "title": self.title or f"the {self.name} process",
            "summary": self.summary,
            "notes": dict(self.notes),
        }

    def _require_affine(self) -> None:
        if not self.control_affine:
            raise ValueError(
                f"f(x, tau) + B(tau) u is exact only for the euler discretisation, "
                f"not {self.discretisation!r}: use step() and the Jacobians"
            )
