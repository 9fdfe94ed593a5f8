"""Test-only mutation of a metric: ``W' = S W S^T`` breaks (tractable_con), so that the
verification's checks can be shown to bite."""

from __future__ import annotations

from typing import Any

import casadi as ca
import numpy as np


class ScaledMetric:
    """A deliberately broken metric ``W' = S W S^T`` (``M' = S^-T M S^-1``), same gain ``K``.

    Every other attribute (``tau``, ``beta``, ``m_lo``, ``margin``, ...) is the original's, so
    the claims of the artifact stay while the metric changes: verification should flag it.
    """

    def __init__(self, metric: Any, S: Any):
        self._metric = metric
        self.S = np.asarray(S, dtype=float)
        self.S_inv = np.linalg.inv(self.S)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._metric, name)

    def W(self, x: Any) -> np.ndarray:
        return self.S @ np.asarray(self._metric.W(x), float) @ self.S.T

    def M(self, x: Any) -> np.ndarray:
        return self.S_inv.T @ np.asarray(self._metric.M(x), float) @ self.S_inv

    def K(self, x: Any) -> np.ndarray:
        return np.asarray(self._metric.K(x), float)

    def L(self, x: Any) -> np.ndarray:
        return self.K(x) @ self.W(x)

    def W_casadi(self, x: Any) -> Any:
        S = ca.DM(self.S)
        return ca.mtimes([S, self._metric.W_casadi(x), S.T])

    def M_casadi(self, x: Any) -> Any:
        Si = ca.DM(self.S_inv)
        return ca.mtimes([Si.T, self._metric.M_casadi(x), Si])

    def K_casadi(self, x: Any) -> Any:
        return self._metric.K_casadi(x)


def broken_metric(metric: Any, factor: float = 5.0, axis: int = 1, n: int = 2) -> ScaledMetric:
    """``W`` scaled by ``factor`` along state ``axis``: ``S = diag(1, .., factor, .., 1)``."""
    S = np.eye(n)
    S[axis, axis] = factor
    return ScaledMetric(metric, S)
