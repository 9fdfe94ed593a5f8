"""A process's polynomial model of (tractable_con) for the SOS programme of (min:sos).

:class:`SOSRoute` is what :meth:`ccmpc.processes.base.Process.sos_route` returns, written by
hand in a process module (an exact substitution such as the tanks' ``z = sqrt(x)``, or a
polynomial approximation with its stated error such as the CSTR's Arrhenius fit) or derived
from a polynomial drift (:mod:`ccmpc.processes.derive`); :class:`RoutePolys` are its
polynomials from :attr:`SOSRoute.build`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["RoutePolys", "SOSRoute"]


@dataclass
class SOSRoute:
    """A process's polynomial model of (tractable_con) at one ``tau`` (Euler), for SOS.

    The SOS variables ``z`` range over the box ``[z_lo, z_hi]`` (the image of the contraction
    region); each is a map of one state, ``z_i = (g_i(x_{state_i}) - center_i) / scale_i`` with
    ``g_i`` one of :data:`ccmpc.synthesis.metric.COORDINATE_MAPS` (``coordinates``, one dict per
    ``z_i``). ``W`` is a polynomial of the states ``w_states``, which ``u`` does not move in one
    step, so that ``W(x+)`` is free of ``u``; ``w_next_range`` bounds those states at ``x+`` over
    the region. ``build(z)``, given ``z`` as :class:`ccmpc.polynomial.Poly` (in the programme's
    scaled variables), returns a :class:`RoutePolys`. The congruence ``T = diag(a I, b I)`` makes
    ``T (Omega - r I) T`` polynomial; ``congruence_min_sq`` is a lower bound of ``min(a, b)^2`` on
    the box (an SOS residual ``e`` in ``T Omega T`` is at most ``e / congruence_min_sq`` in
    ``Omega``). ``model`` and ``approximation`` describe the polynomial model for the artifact
    (``approximation`` is None when the model is exact, else it states the maximum error).
    ``state_scale`` (optional, ``(n,)``): typical magnitudes ``S`` of the states; the programme
    then searches ``W = S Wt S`` with ``Wt`` normalised (``w_lo I <= Wt <= w_hi I``), so that the
    metric weighs states of different units alike (``None``: ``W`` itself is normalised).

    ``w_next_error`` (``(k,)``, one per W-state) and ``A_error`` (``(n, n)``): an approximate
    route's declared bounds, over the region, of ``|w_next - x+|`` and ``|abA / (a b) - A|``
    against the process's own Euler step and Jacobian; synthesis checks the route against them
    (:func:`ccmpc.synthesis.route_check.check_route`). ``None`` (an exact route): zero.
    """

    z_lo: np.ndarray
    z_hi: np.ndarray
    coordinates: list[dict]
    w_states: tuple[int, ...]
    w_next_range: np.ndarray
    build: Callable[[list], RoutePolys]
    congruence_min_sq: float
    model: dict
    approximation: dict | None = None
    state_scale: np.ndarray | None = None
    w_next_error: np.ndarray | None = None
    A_error: np.ndarray | None = None


@dataclass
class RoutePolys:
    """The polynomial pieces of (tractable_con) from :attr:`SOSRoute.build`.

    ``w_now``, ``w_next``: the ``w_states`` at ``x`` and at ``x+`` (polynomials in ``z``);
    ``a``, ``b``: the congruence factors (positive on the box); ``abA``: ``a b A(z)``, ``n x n``
    polynomial; ``B``: ``B(tau)``, a constant ``(n, m)`` array.
    """

    w_now: list
    w_next: list
    a: Any
    b: Any
    abA: Any
    B: np.ndarray
