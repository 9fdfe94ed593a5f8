"""Contraction-based tracking controller, paper equation (ctl int taus).

The differential feedback ``delta_u = K(x) delta_x`` is integrated along the geodesic ``gamma``
(equation (geodesic)) from the target ``x*`` to the state ``x``:

    u = u* + int_0^1 K(gamma(s)) gamma'(s) ds,   gamma(0) = x*, gamma(1) = x,

so that for a constant gain ``u = u* + K (x - x*)``. The integral is Clenshaw-Curtis quadrature of
the geodesic's polynomial on the solver's quadrature nodes (:meth:`GeodesicSolver.quadrature`),
which is exact for a constant ``K`` whatever the path. Input constraints are imposed afterwards by
projection onto the box ``U`` (see :class:`ContractionController`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from ccmpc.control.settings import ContractionControllerSettings
from ccmpc.geodesic import BoxGeodesicSolver, GeodesicResult, GeodesicSolver

__all__ = ["ContractionController", "ControlResult"]


@dataclass(frozen=True)
class ControlResult:
    """Output of :meth:`ContractionController.control`.

    Attributes
    ----------
    u : numpy.ndarray
        ``(m,)`` applied input, the projection of ``u_unsat`` onto the box ``U``.
    u_unsat : numpy.ndarray
        ``(m,)`` unsaturated contraction control, equation (ctl int taus).
    saturated : bool
        Whether the projection changed ``u_unsat`` (contraction guarantee void for this step).
    distance : float
        Riemannian distance ``d(x, x*)`` of the geodesic used.
    geodesic : GeodesicResult
        The geodesic from ``x*`` to ``x`` (check ``geodesic.converged``).
    """

    u: np.ndarray
    u_unsat: np.ndarray
    saturated: bool
    distance: float
    geodesic: GeodesicResult


class ContractionController:
    """Contracting tracking controller ``u = u* + int_0^1 K(gamma) gamma' ds``, eq. (ctl int taus).

    Parameters
    ----------
    metric : object, optional
        Duck-typed metric with ``M_casadi(x)`` (CasADi ``n x 1`` column -> ``n x n`` CasADi
        matrix, used for the geodesic) and ``K(x)`` (NumPy ``(n,)`` -> ``(m, n)`` gain); its
        ``n`` attribute, if any, gives the state dimension.
    u_star : callable or array-like
        Equilibrium input ``x* -> (m,)``, or a constant ``(m,)`` input.
    u_bounds : array-like, shape ``(m, 2)``
        Box ``U``: rows ``[lower, upper]`` (``+-inf`` allowed).
    M, K : callable, optional
        Explicit metric and gain, overriding those of ``metric``.
    n : int, optional
        State dimension; required unless ``metric.n`` exists.
    box : array-like ``(n, 2)``, optional
        The region whose paths define the distance (the metric's certified region): the
        geodesic is the region-boxed one (:class:`ccmpc.geodesic.BoxGeodesicSolver`); None
        gives the free geodesic.
    settings : ContractionControllerSettings, optional
        The geodesic's degree and solver options
        (:class:`ccmpc.control.settings.ContractionControllerSettings`, the defaults).
    degree : int, optional
        Geodesic path degree, overriding ``settings.degree``.
    **solver_kwargs
        Further :class:`GeodesicSolver` options (``tol``, ``max_iter``, ``quadrature_degree``),
        over ``settings.geodesic``.

    Notes
    -----
    Saturation is the Euclidean projection onto the box, ``u = clip(u_unsat, lower, upper)``,
    component-wise. It keeps ``u`` in ``U`` but the contraction guarantee of the unconstrained
    law does not hold for a step in which it is active, which is why ``saturated`` is reported.
    The geodesic solver warm-starts from the previous call's geodesic, so one controller instance
    should follow one closed loop (it is not thread safe).
    """

    def __init__(
        self,
        metric: Any = None,
        u_star: Callable[[np.ndarray], Any] | Any = None,
        u_bounds: Any = None,
        *,
        M: Callable[[Any], Any] | None = None,
        K: Callable[[np.ndarray], Any] | None = None,
        n: int | None = None,
        degree: int | None = None,
        box: Any = None,
        settings: ContractionControllerSettings | None = None,
        **solver_kwargs: Any,
    ) -> None:
        settings = settings or ContractionControllerSettings()
        degree = settings.degree if degree is None else int(degree)
        solver_kwargs = {**settings.geodesic, **solver_kwargs}
        M = M if M is not None else getattr(metric, "M_casadi", None)
        K = K if K is not None else getattr(metric, "K", None)
        if not callable(M):
            raise ValueError("a metric callable is required: pass metric= (with .M_casadi) or M=")
        if not callable(K):
            raise ValueError("a gain callable is required: pass metric= (with .K) or K=")
        n = n if n is not None else getattr(metric, "n", None)
        if n is None:
            raise ValueError("the state dimension is unknown: pass n= or a metric with .n")
        if u_bounds is None:
            raise ValueError("u_bounds (an (m, 2) array of [lower, upper] rows) is required")
        bounds = np.array(u_bounds, dtype=float)
        if bounds.ndim != 2 or bounds.shape[1] != 2 or bounds.shape[0] < 1:
            raise ValueError(f"u_bounds must have shape (m, 2), got {bounds.shape}")
        if np.isnan(bounds).any() or np.any(bounds[:, 0] > bounds[:, 1]):
            raise ValueError(f"u_bounds rows must be [lower, upper] with lower <= upper: {bounds}")
        if u_star is None:
            raise ValueError("u_star (a callable x* -> (m,) or a constant (m,) input) is required")
        self.m = bounds.shape[0]
        self.u_bounds = bounds
        self.K = K
        self._u_star = u_star
        self.solver = (GeodesicSolver(M, int(n), degree=degree, **solver_kwargs) if box is None
                       else BoxGeodesicSolver(M, int(n), degree, box, **solver_kwargs))
        self.n = self.solver.n

    def u_star(self, x_star: np.ndarray) -> np.ndarray:
        """Equilibrium input at ``x_star`` as an ``(m,)`` array."""
        raw = self._u_star(x_star) if callable(self._u_star) else self._u_star
        u = np.asarray(raw, dtype=float).reshape(-1)
        if u.shape != (self.m,):
            raise ValueError(f"u_star must give {self.m} input(s), got shape {np.shape(raw)}")
        return u

    def feedback(self, geodesic: GeodesicResult) -> np.ndarray:
        """``int_0^1 K(gamma(s)) gamma'(s) ds`` by Clenshaw-Curtis quadrature along ``geodesic``."""
        c, dc, w = self.solver.quadrature(geodesic.path)
        total = np.zeros(self.m)
        for cj, dcj, wj in zip(c, dc, w, strict=True):
            Kj = np.asarray(self.K(cj), dtype=float)
            if Kj.shape != (self.m, self.n):
                raise ValueError(f"K(x) must have shape ({self.m}, {self.n}), got {Kj.shape}")
            total += wj * (Kj @ dcj)
        return total

    def control(self, x: Any, x_star: Any) -> ControlResult:
        """Control input for state ``x`` and target ``x_star``, equation (ctl int taus).

        Parameters
        ----------
        x, x_star : array-like, shape ``(n,)``
            Current state and target (equilibrium) state.

        Returns
        -------
        ControlResult
            ``u`` (projected onto ``U``), ``u_unsat``, ``saturated`` and ``distance``.

        Raises
        ------
        ValueError
            On a wrong shape or non-finite ``x`` / ``x_star``, or a wrong ``K`` / ``u_star`` size.
        """
        geodesic = self.solver.solve(x_star, x)  # gamma(0) = x*, gamma(1) = x
        u_unsat = self.u_star(geodesic.path[0].copy()) + self.feedback(geodesic)
        u = np.clip(u_unsat, self.u_bounds[:, 0], self.u_bounds[:, 1])
        saturated = bool(np.any(u != u_unsat))
        return ControlResult(u, u_unsat, saturated, geodesic.distance, geodesic)

    def reset(self) -> None:
        """Forget the geodesic warm start."""
        self.solver.reset()
