"""Shared pieces of stage 2: box checks and the batched true-model dynamics (sys_dist_nom)."""

from __future__ import annotations

from typing import Any

import numpy as np

from ccmpc.processes.base import Process

__all__ = [
    "JACOBIAN_METHODS", "as_box", "batch_dynamics", "inside", "nanmean",
]


JACOBIAN_METHODS = ("auto", "closed_form", "casadi")


def as_box(b: Any, name: str) -> np.ndarray:
    """``b`` as an ``(k, 2)`` array of intervals ``[lo, hi]`` with ``lo < hi``, else ValueError."""
    try:
        arr = np.asarray(b, dtype=float)
    except (TypeError, ValueError):
        arr = np.zeros(0)
    if arr.ndim != 2 or arr.shape[1] != 2 or np.any(arr[:, 0] >= arr[:, 1]):
        raise ValueError(f"{name} must be a list of [lo, hi] intervals with lo < hi, got {b!r}")
    return arr


def inside(X: np.ndarray, box: np.ndarray, tol: float = 1e-12) -> np.ndarray:
    """Rows of ``X (N, k)`` inside ``box (k, 2)`` up to ``tol``: ``(N,)`` booleans."""
    return np.all((X >= box[:, 0] - tol) & (X <= box[:, 1] + tol), axis=1)


def nanmean(v: Any) -> float | None:
    """Mean over the non-NaN entries; None if all are NaN."""
    v = np.asarray(v, float)
    return None if np.all(np.isnan(v)) else float(np.nanmean(v))


def batch_dynamics(process: Process, X: Any, U: Any, tau: float,
                   method: str = "auto") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``x+ = F(x, u, tau)``, ``A = dF/dx`` and ``B = dF/du`` at many points, (sys_dist_nom).

    Parameters
    ----------
    process : Process
    X, U : arrays ``(N, n)``, ``(N, m)``
    tau : float
    method : ``"auto"`` | ``"closed_form"`` | ``"casadi"``
        ``closed_form`` (and ``auto``): :meth:`~ccmpc.processes.base.Process.batch_step`, the
        process's vectorised closed form (RK4 with its variational equations for the ``exact``
        discretisation); ``casadi``: the process's CasADi Jacobians
        (:meth:`~ccmpc.processes.base.Process.casadi_jacobians`) mapped over the points, an
        independent check (slow for ``exact`` with many substeps).

    Returns
    -------
    (x_next (N, n), A (N, n, n), B (N, n, m))
    """
    if method not in JACOBIAN_METHODS:
        raise ValueError(f"method must be one of {JACOBIAN_METHODS}, got {method!r}")
    if method in ("auto", "closed_form"):
        return process.batch_step(X, U, float(tau))
    return process.mapped_jacobians(X, U, float(tau))
