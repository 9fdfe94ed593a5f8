"""A certified one-step model-error bound in the metric: how far the plant's next state can be
from the model's, relative to the distance to the target.

The MPC predicts with the model ``phi_m(x, u)`` (the Euler step of (sys_dist_nom)); the plant
advances by ``phi_p(x, u)`` (the ODE's flow over ``tau``). Both fix every equilibrium pair
``(x*, u*)``, so the error ``e = phi_p - phi_m`` vanishes there and, along any path ``c`` from
``x*`` to ``x`` with ``u(s) = u* + s (u - u*)``,

    e(x, u) = int_0^1 [J_x(c(s), u(s)) c'(s) + J_u(c(s), u(s)) (u - u*)] ds,

``J = dphi_p - dphi_m``. Measured in ``M(w)`` for any ``w`` on the segment from ``phi_m`` to
``phi_p`` (the straight line is an admissible path of the region-bounded distance when both ends
lie in the convex region), this gives

    d(phi_p(x, u), phi_m(x, u)) <= Gamma_x(c) L(c) + sum_j Gamma_u,j(c) |u_j - u*_j|,

with ``L(c)`` the path's length (the geodesic's: ``d(x, x*)``) and
``Gamma_x = sup ||M(w)^1/2 J_x(z, u) M(z)^-1/2||_2``,
``Gamma_u,j = sup |M(w)^1/2 J_u(z, u) e_j|`` over ``w`` in the region, ``u`` in ``U`` and ``z``
in the cells of a grid of the region that the path visits. Each cell's supremum is the maximum
on a tensor grid of samples (of ``z``, ``u`` and ``W``'s states for ``w``) plus a covering
correction ``sum_a Lhat_a h_a / 2`` (``h_a`` the spacing of axis ``a``, ``Lhat_a`` the largest
finite-difference slope along it, times a safety factor). A bounded additive disturbance
``|w_d|_2 <= wbar`` of the vector field moves the flow by at most
``tau exp(tau mu) sqrt(lambda_max M) wbar`` (Gronwall, ``mu`` the largest logarithmic norm of
``df_c/dx`` over the region). :func:`ccmpc.verify.model_error.recheck` tests the bound on fresh
random samples of the true plant.
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Mapping
from typing import Any

import numpy as np

from ccmpc.processes.base import Process

__all__ = ["DEFAULT_CELLS", "ModelErrorBound", "model_error_bound"]

DEFAULT_CELLS = 24
"""Cells per state of the grid of the region."""


def _sqrtm(M: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``M^1/2`` and ``M^-1/2`` of a batch of SPD matrices ``(..., n, n)``."""
    lam, V = np.linalg.eigh(M)
    if np.any(lam <= 0):
        raise ValueError("the metric is not positive definite at a sample of the region")
    s = np.sqrt(lam)
    half = np.einsum("...ik,...k,...jk->...ij", V, s, V)
    inv = np.einsum("...ik,...k,...jk->...ij", V, 1.0 / s, V)
    return half, inv


def _covering(values: np.ndarray, spacing: list[float], factor: float) -> np.ndarray:
    """Upper bounds of a function over each cell from its values on the cell's sample grid.

    ``values`` has shape ``(C, q_1, ..., q_A)``: the maximum over the grid plus
    ``factor * sum_a Lhat_a h_a / 2`` (``Lhat_a`` the largest slope between neighbours along
    axis ``a``: every point of the box is within ``h_a / 2`` of a sample along each axis).
    """
    C = values.shape[0]
    flat = values.reshape(C, -1)
    corr = np.zeros(C)
    for a, h in enumerate(spacing):
        if values.shape[a + 1] < 2 or h == 0:
            continue
        slope = np.abs(np.diff(values, axis=a + 1)).reshape(C, -1).max(axis=1) / h
        corr += slope * h / 2.0
    return flat.max(axis=1) + factor * corr


def _axis(lo: float, hi: float, q: int) -> np.ndarray:
    return np.linspace(lo, hi, q) if q > 1 else np.array([0.5 * (lo + hi)])


def model_error_bound(metric: Any, model: Process, plant: Process, region: Any, u_bounds: Any,
                      *, cells: int = DEFAULT_CELLS, z_samples: int = 3, u_samples: int = 5,
                      w_samples: int = 9, lipschitz_factor: float = 2.0) -> dict:
    """The cellwise bound of the module docstring for one ``(tau, beta)`` metric, as JSON.

    Parameters
    ----------
    metric : ccmpc.synthesis.metric.Metric
        A certified metric (``M = W^-1``).
    model, plant : Process
        The prediction model (Euler) and the plant (``exact``: the ODE's flow) of one process.
    region, u_bounds : (n, 2), (m, 2) array-like
        The certified region and ``U``.
    cells : int
        Cells per state of the region's grid.
    z_samples, u_samples, w_samples : int
        Samples per axis of a cell, of ``U`` and of the range of ``W``'s states.
    lipschitz_factor : float
        Safety factor on the estimated Lipschitz constants of the covering correction.

    Returns
    -------
    dict
        ``gamma_x`` (``cells^n`` values, C order), ``gamma_u`` (``cells^n x m``),
        ``disturbance_gain`` (``d``-units per unit ``|w_d|_2``), the grid and how it was made.
    """
    t0 = time.perf_counter()
    tau = float(metric.tau)
    region = np.asarray(region, float)
    U = np.asarray(u_bounds, float)
    n, m = model.n, model.m
    edges = [np.linspace(lo, hi, cells + 1) for lo, hi in region]
    # sample offsets inside a cell (corners included) and the grids of U and W's states
    cell_w = (region[:, 1] - region[:, 0]) / cells
    offs = [_axis(0.0, float(cw), z_samples) for cw in cell_w]
    ugrid = [_axis(lo, hi, u_samples) for lo, hi in U]
    wst = list(metric.w_states)
    wgrid = [_axis(region[j, 0], region[j, 1], w_samples) for j in wst]
    Uall = np.array(list(itertools.product(*ugrid)), float).reshape(-1, m)
    Wpts = np.array(list(itertools.product(*wgrid)), float).reshape(-1, len(wst))
    wx = np.tile(region.mean(axis=1), (len(Wpts), 1))
    wx[:, wst] = Wpts
    Mw_half, _ = _sqrtm(metric.M(wx))                        # (Q_w, n, n)
    lam_max = float(np.linalg.eigvalsh(metric.M(wx)).max())
    corners = np.array(list(itertools.product(*[e[:-1] for e in edges])), float)  # (C, n)
    off = np.array(list(itertools.product(*offs)), float)    # (Q_z, n)
    Z = corners[:, None, :] + off[None, :, :]                 # (C, Q_z, n)
    C, Qz, Qu = len(corners), len(off), len(Uall)
    Zf = np.repeat(Z.reshape(-1, n), Qu, axis=0)
    Uf = np.tile(Uall, (C * Qz, 1))
    _, Ap, Bp = plant.batch_step(Zf, Uf, tau)
    _, Am, Bm = model.batch_step(Zf, Uf, tau)
    Jx = (Ap - Am).reshape(C, Qz, Qu, n, n)
    Ju = (Bp - Bm).reshape(C, Qz, Qu, n, m)
    _, Mz_inv = _sqrtm(metric.M(Z.reshape(-1, n)))
    G = Jx @ Mz_inv.reshape(C, Qz, 1, n, n)                  # J_x M(z)^-1/2
    # ||M(w)^1/2 G||_2 for every w: sqrt(lambda_max(G^T M(w) G))
    Mw = np.einsum("wik,wkj->wij", Mw_half, Mw_half)
    GtMG = np.einsum("czuki,wkl,czulj->czuwij", G, Mw, G)
    vx = np.sqrt(np.maximum(np.linalg.eigvalsh(GtMG)[..., -1], 0.0))   # (C, Qz, Qu, Qw)
    vu = np.linalg.norm(np.einsum("wik,czukj->czuwij", Mw_half, Ju), axis=-2)  # (C,Qz,Qu,Qw,m)
    # the tensor axes of one cell: z (n axes), u (m axes), w (len(wst) axes)
    shape = ([z_samples] * n if z_samples > 1 else [1] * n) + [len(g) for g in ugrid] + \
        [len(g) for g in wgrid]
    spacing = ([float(cw) / (z_samples - 1) if z_samples > 1 else float(cw) for cw in cell_w]
               + [float(g[1] - g[0]) if len(g) > 1 else 0.0 for g in ugrid]
               + [float(g[1] - g[0]) if len(g) > 1 else 0.0 for g in wgrid])
    # a single sample per axis gives no slope: its half-width enters with the largest slope
    if z_samples < 2:
        raise ValueError("z_samples must be at least 2 (the covering needs slopes)")
    gx = _covering(vx.reshape(C, *shape), spacing, lipschitz_factor)
    gu = np.stack([_covering(vu[..., j].reshape(C, *shape), spacing, lipschitz_factor)
                   for j in range(m)], axis=-1)
    # disturbance: tau exp(tau mu) sqrt(lambda_max M), mu the largest log-norm of df_c/dx
    mu = _log_norm_bound(model, region, 4 * cells + 1, lipschitz_factor)
    gain = tau * math.exp(max(tau * mu, 0.0)) * math.sqrt(lam_max)
    return {
        "method": "cellwise supremum of ||M(w)^1/2 (dphi_plant - dphi_model) M(z)^-1/2|| on a "
                  "tensor sample grid plus a Lipschitz covering correction",
        "model": model.discretisation,
        "plant": {"discretisation": plant.discretisation,
                  "substeps": int(plant.substeps(tau))},
        "tau": tau, "beta": float(metric.beta),
        "region": region.tolist(),
        "cells": [int(cells)] * n,
        "samples": {"z": int(z_samples), "u": int(u_samples), "w": int(w_samples)},
        "lipschitz_factor": float(lipschitz_factor),
        "gamma_x": gx.tolist(),
        "gamma_u": gu.tolist(),
        "gamma_x_max": float(gx.max()),
        "gamma_u_max": gu.max(axis=0).tolist(),
        "disturbance_gain": gain,
        "log_norm": mu,
        "time_s": time.perf_counter() - t0,
    }


def _log_norm_bound(model: Process, region: np.ndarray, q: int, factor: float) -> float:
    """An upper bound of ``mu_2(df_c/dx) = lambda_max((J + J^T) / 2)`` over the region: its
    maximum on a ``q``-point grid per axis plus the covering correction."""
    axes = [_axis(lo, hi, q) for lo, hi in region]
    grid = np.array(list(itertools.product(*axes)))
    _, J = model.rhs_batch(grid)
    mu = np.linalg.eigvalsh(0.5 * (J + np.swapaxes(J, 1, 2)))[:, -1]
    spacing = [float(ax[1] - ax[0]) for ax in axes]
    return float(_covering(mu.reshape(1, *[q] * len(axes)), spacing, factor)[0])


class ModelErrorBound:
    """The stored bound of :func:`model_error_bound`, evaluated along a path.

    ``bound(path, length, du)`` is ``Gamma_x(path) length + sum_j Gamma_u,j(path) |du_j|``,
    with the suprema over every cell the path visits (consecutive samples of the path and the
    cells their bounding boxes touch).
    """

    def __init__(self, doc: Mapping, source: str = "<model_error>") -> None:
        try:
            self.region = np.asarray(doc["region"], float)
            self.cells = np.asarray(doc["cells"], int)
            self.n = len(self.cells)
            self.gamma_x = np.asarray(doc["gamma_x"], float).reshape(tuple(self.cells))
            gu = np.asarray(doc["gamma_u"], float)
            self.m = gu.shape[-1]
            self.gamma_u = gu.reshape(*self.cells, self.m)
            self.disturbance_gain = float(doc["disturbance_gain"])
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"{source}: model_error: {exc}") from None
        if self.region.shape != (self.n, 2) or not np.all(np.isfinite(self.gamma_x)):
            raise ValueError(f"{source}: model_error: region or gamma_x malformed")
        self.width = (self.region[:, 1] - self.region[:, 0]) / self.cells

    def _index(self, x: np.ndarray) -> np.ndarray:
        k = np.floor((x - self.region[:, 0]) / self.width).astype(int)
        return np.clip(k, 0, self.cells - 1)

    def segment_cells(self, path: np.ndarray) -> list[np.ndarray]:
        """For each segment of a sampled path ``(S, n)``, the indices of the cells its bounding
        box touches (a fine sampling keeps every cell the continuous path crosses)."""
        path = np.atleast_2d(np.asarray(path, float))
        if len(path) == 1:
            return [self._index(path)]
        a = self._index(np.minimum(path[:-1], path[1:]))
        b = self._index(np.maximum(path[:-1], path[1:]))
        return [np.array(list(itertools.product(*[range(p, q + 1) for p, q in
                                                  zip(i, j, strict=True)])), int)
                for i, j in zip(a, b, strict=True)]

    def gammas(self, path: np.ndarray, M: Any = None) -> tuple[float, np.ndarray]:
        """``(Gamma_x, Gamma_u)`` of a path from ``x*`` to ``x`` sampled at uniform ``s``.

        ``Gamma_x`` is the path integral of the cells' bounds, ``int g(c(s)) |c'|_M ds``,
        divided by the path's length (each segment's bound the largest of the cells its box
        touches, weighted by its length in ``M`` at its midpoint; without ``M`` the largest
        bound along the path); ``Gamma_u`` the mean over ``s`` of the segments' bounds
        (``u(s)`` moves uniformly in ``s``).
        """
        cells = self.segment_cells(path)
        gx = np.array([self.gamma_x[tuple(c.T)].max() for c in cells])
        gu = np.array([self.gamma_u[tuple(c.T)].max(axis=0) for c in cells])
        path = np.atleast_2d(np.asarray(path, float))
        if M is None or len(path) < 2:
            return float(gx.max()), gu.max(axis=0)
        dx = np.diff(path, axis=0)
        Mm = np.asarray(M(0.5 * (path[:-1] + path[1:])), float)
        ell = np.sqrt(np.maximum(np.einsum("si,sij,sj->s", dx, Mm, dx), 0.0))
        if ell.sum() <= 0:
            return float(gx.max()), gu.max(axis=0)
        return float(gx @ ell / ell.sum()), gu.mean(axis=0)

    def bound(self, path: np.ndarray, length: float, du: Any, M: Any = None) -> float:
        """The bound on ``d(phi_p(x, u), phi_m(x, u))`` for a path from ``x*`` to ``x`` of
        length at most ``length``, with ``du = u - u*``."""
        gx, gu = self.gammas(path, M)
        return gx * float(length) + float(gu @ np.abs(np.asarray(du, float).reshape(-1)))
