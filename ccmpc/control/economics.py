"""The economic cost of (multi_cost): the stage cost ``l(x, u, tau)`` and a known price ``p(t)``.

The price is piecewise constant and known in advance (a tariff, a day-ahead market); the targets
stay unknown until they take effect, as in the paper. With a price, the MPC's stage cost of the
predicted step ``j``, which covers ``[t + s_j, t + s_j + tau_j]`` of the non-uniform horizon
(``s_j`` its start relative to now, the MPC's ``plan_t``), is

    ell_j = pbar_j (tau_j / tau_Delta) l(x_j, u_j, tau_j),
    pbar_j = (1 / tau_j) int_{t + s_j}^{t + s_j + tau_j} p(s) ds,

i.e. the paper's ``ell(x, u, tau_i)`` of (multi_cost) weighted by what the step's interval costs:
``pbar_j tau_j`` is the price integrated over the step, divided by ``tau_Delta`` so that a
``tau_Delta`` step at ``p = 1`` is the paper's ``l`` itself. Summed over the horizon this is the
predicted bill ``int p ||u||^2 dt / tau_Delta`` of the plan (``l = ||u||^2``); the closed loop is
charged the same, ``energy_cost = sum_k pbar_k ||u_k||^2 tau_Delta``
(:func:`ccmpc.simulation.audit.summarise`). Without a price every weight is 1: (multi_cost)
unchanged.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

__all__ = ["COSTS", "CostFn", "CostSettings", "PriceProfile", "input_energy", "make_cost",
           "stage_weights"]

CostFn = Callable[[Any, Any, float], Any]
"""A stage cost ``l(x, u, tau) -> CasADi scalar`` of (multi_cost)."""


def input_energy(x: Any, u: Any, tau: float) -> Any:
    """The paper's economic cost ``l(x, u, tau) = ||u||^2``."""
    return ca.sumsqr(u)


COSTS: dict[str, CostFn] = {"input_energy": input_energy}
"""The stage costs of ``mpc.cost`` by name."""


def make_cost(name: str, u_ref: Any = None, u_scale: Any = None) -> CostFn:
    """The economic cost ``l = |(u - u_ref) / u_scale|^2`` of ``mpc.cost`` (``input_energy``).

    With neither ``u_ref`` nor ``u_scale`` it is the paper's ``||u||^2`` (:func:`input_energy`).
    Works on CasADi symbols and on NumPy arrays alike.
    """
    if name not in COSTS:
        raise ValueError(f"mpc.cost: unknown cost {name!r}; known: {sorted(COSTS)}")
    if u_ref is None and u_scale is None:
        return COSTS[name]
    ref = np.zeros(1) if u_ref is None else np.asarray(u_ref, float).ravel()
    scale = np.ones(1) if u_scale is None else np.asarray(u_scale, float).ravel()

    def cost(x: Any, u: Any, tau: float) -> Any:
        return COSTS[name](x, (u - ca.DM(ref)) / ca.DM(scale), tau)

    return cost


@dataclass(frozen=True)
class CostSettings:
    """The economic cost of a config's ``mpc:`` section, ``l = |(u - u_ref) / u_scale|^2``.

    Attributes
    ----------
    name : str
        ``mpc.cost``, a stage cost of :data:`COSTS`.
    u_ref : tuple of float or None
        ``mpc.u_ref``, the reference input; None: 0.
    u_scale : tuple of float or None
        ``mpc.u_scale``, the input's scale; None: 1.
    """

    name: str = "input_energy"
    u_ref: tuple[float, ...] | None = None
    u_scale: tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        if self.name not in COSTS:
            raise ValueError(f"mpc.cost: unknown cost {self.name!r}; known: {sorted(COSTS)}")

    @classmethod
    def from_config(cls, section: Mapping[str, Any]) -> CostSettings:
        """The cost of a config's ``mpc:`` section (``cost``, ``u_ref``, ``u_scale``)."""
        def vector(key: str) -> tuple[float, ...] | None:
            value = section.get(key)
            return None if value is None else tuple(float(v) for v in np.ravel(value))

        return cls(section["cost"], vector("u_ref"), vector("u_scale"))

    def stage_cost(self) -> CostFn:
        """``l(x, u, tau)`` of these settings (:func:`make_cost`)."""
        return make_cost(self.name, self.u_ref, self.u_scale)


@dataclass(frozen=True)
class PriceProfile:
    """``p(t) = prices[i]`` for ``times[i] <= t < times[i + 1]`` (the last price holds on).

    ``times`` start at 0 and increase strictly; prices are positive.
    """

    times: tuple[float, ...]
    prices: tuple[float, ...]

    def __post_init__(self) -> None:
        t = np.asarray(self.times, float)
        p = np.asarray(self.prices, float)
        if t.ndim != 1 or t.size == 0 or t.size != p.size:
            raise ValueError("price: needs one price per time, at least one")
        if t[0] != 0.0:
            raise ValueError("price[0].t: the first price must take effect at t = 0")
        if np.any(np.diff(t) <= 0):
            raise ValueError("price: times must increase strictly")
        if not np.all(np.isfinite(p)) or np.any(p <= 0):
            raise ValueError("price: prices must be positive and finite")

    @classmethod
    def from_config(cls, entries: list[dict] | None) -> PriceProfile | None:
        """The profile of a scenario's ``price`` list (``[{t, p}, ...]``), or ``None``."""
        if not entries:
            return None
        return cls(tuple(float(e["t"]) for e in entries), tuple(float(e["p"]) for e in entries))

    def __call__(self, t: float) -> float:
        """``p(t)``."""
        i = int(np.searchsorted(self.times, t + 1e-12, side="right")) - 1
        return float(self.prices[max(i, 0)])

    def integral(self, t0: float, t1: float) -> float:
        """``int_{t0}^{t1} p(s) ds`` exactly (piecewise constant), ``t0 <= t1``."""
        edges = np.asarray(self.times + (np.inf,), float)
        lo = np.clip(edges[:-1], t0, t1)
        hi = np.clip(edges[1:], t0, t1)
        total = float(np.dot(np.asarray(self.prices, float), hi - lo))
        if t0 < 0.0:  # before the profile: the first price
            total += self.prices[0] * (min(t1, 0.0) - t0)
        return total

    def mean(self, t0: float, t1: float) -> float:
        """``pbar`` over ``[t0, t1]``; ``p(t0)`` for an empty interval."""
        return self.integral(t0, t1) / (t1 - t0) if t1 > t0 else self(t0)

    def stage_weights(self, t: float, plan_t: np.ndarray, dt: float) -> np.ndarray:
        """``pbar_j tau_j / tau_Delta`` of every predicted step of a plan made at ``t``
        (``plan_t``: the predicted states' times relative to ``t``, ``(N + 1,)``)."""
        s = t + np.asarray(plan_t, float)
        return np.array([self.integral(a, b) / dt for a, b in zip(s[:-1], s[1:], strict=True)])

    def describe(self) -> list[dict]:
        """The profile as its config list."""
        return [{"t": t, "p": p} for t, p in zip(self.times, self.prices, strict=True)]


def stage_weights(price: PriceProfile | None, t: float, plan_t: np.ndarray,
                  dt: float) -> np.ndarray:
    """The weights of (multi_cost)'s terms at time ``t``: all 1 without a price."""
    if price is None:
        return np.ones(len(plan_t) - 1)
    return price.stage_weights(t, plan_t, dt)
