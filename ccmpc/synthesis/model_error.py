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
``tau exp(tau mu) sqrt(lambda_max(S M S)) |S^-1 wbar|_2`` (Gronwall in the norm
``|S^-1 v|_2``, ``S`` the region's half-widths, ``mu`` the largest logarithmic norm of
``df_c/dx`` over the region in that norm; the step must stay in the region).
:func:`ccmpc.verify.model_error.recheck` tests the bound on fresh random samples of the true
plant.
"""

from __future__ import annotations

import copy
import itertools
import math
import time
from collections.abc import Mapping
from types import SimpleNamespace
from typing import Any

import numpy as np

from ccmpc.processes.base import Process

__all__ = ["DEFAULT_CELLS", "ModelErrorBound", "bound_of", "model_error_bound"]

DEFAULT_CELLS = 24
"""Cells per state of the grid of the region."""


def _jacobians(process: Process, compile: bool = True) -> Any:
    """``(X, U, tau) -> (x+, A, B)`` at a path's points: :meth:`Process.batch_step` for the
    affine (Euler) models, the variational equations folded over the substeps for the others
    (:meth:`Process.path_jacobians`, compiled when ``compile``)."""
    if process.control_affine:
        return process.batch_step
    return lambda X, U, tau: process.path_jacobians(X, U, tau, compile=compile)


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


def _mid_rad(lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Midpoint and radius of the intervals ``[lo, hi]``; an unbounded one (a null cell:
    ``-inf``, ``inf``) has midpoint 0 and radius ``inf`` (never ``NaN``)."""
    bounded = np.isfinite(lo) & np.isfinite(hi)
    with np.errstate(invalid="ignore"):  # -inf + inf where unbounded, replaced
        return np.where(bounded, 0.5 * (lo + hi), 0.0), np.where(bounded, 0.5 * (hi - lo), math.inf)


def _no_nan(gx: float, gu: np.ndarray) -> tuple[float, np.ndarray]:
    """``Gamma_x``, ``Gamma_u`` with every ``NaN`` made ``inf``: a ``NaN`` only comes from the
    infinite bounds of a null cell (or a plant step that overflowed), where no bound holds."""
    return (math.inf if math.isnan(gx) else float(gx),
            np.where(np.isnan(gu), math.inf, np.asarray(gu, float)))


def _axis(lo: float, hi: float, q: int) -> np.ndarray:
    return np.linspace(lo, hi, q) if q > 1 else np.array([0.5 * (lo + hi)])


METHOD = ("cellwise supremum of ||M(w)^1/2 (dphi_plant - dphi_model) M(z)^-1/2|| on a "
          "tensor sample grid plus a Lipschitz covering correction")
"""The bound's ``method`` as the artifact states it."""

PATH_FORM = ("what the MPC evaluates: |G(c(s), u*) v(s)| on its geodesic c from x* to x "
             "(the plant's and the model's exact derivatives at u*, covered along s) "
             "plus the move of G with u from the cells' enclosure G_u_lo/G_u_hi of "
             "dG/du, times kappa (ccmpc.synthesis.model_error.ModelErrorBound.gammas)")
"""The bound's ``path_form``: what the MPC evaluates of it."""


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
    n, m = model.n, model.m
    s = _local_terms(metric, model, plant, region, np.asarray(u_bounds, float), tau,
                     (cells, z_samples, u_samples))
    cov = _covered_terms(s, n, m, z_samples, lipschitz_factor)
    gx, gu, kappa = _over_w(metric, region, cov, (cells, w_samples), lipschitz_factor)
    gain, scale, mu = _disturbance_gain(metric, model, region, (cells, w_samples),
                                        lipschitz_factor)
    finite = _finite_cells(gx, gu, cov)
    return {
        "method": METHOD,
        "path_form": PATH_FORM,
        "model": model.discretisation,
        "plant": {"discretisation": plant.discretisation,
                  "substeps": int(plant.substeps(tau))},
        "tau": tau, "beta": float(metric.beta),
        "region": region.tolist(),
        "cells": [int(cells)] * n,
        "samples": {"z": int(z_samples), "u": int(u_samples), "w": int(w_samples)},
        "lipschitz_factor": float(lipschitz_factor),
        **_cell_bounds(gx, gu, cov, finite),
        "kappa": kappa.tolist(),
        "w_states": [int(j) for j in metric.w_states],
        "gamma_x_max": float(gx[finite].max()) if finite.any() else None,
        "gamma_u_max": gu[finite].max(axis=0).tolist() if finite.any() else None,
        "disturbance_gain": gain,
        "disturbance_scale": scale.tolist(),
        "log_norm": mu,
        "time_s": time.perf_counter() - t0,
    }


def _over_w(metric: Any, region: np.ndarray, cov: dict, sampling: tuple[int, int],
            lipschitz_factor: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``Gamma_x``, ``Gamma_u`` per cell: ``h_x``, ``h_u`` times the metric's worst distortion
    ``kappa = ||M(w)^1/2 M(z)^-1/2||_2`` over every ``w`` in the region; and ``kappa``."""
    cells, w_samples = sampling
    wst = list(metric.w_states)
    kappa, wcell = _distortion(metric, region, cells, wst, w_samples, lipschitz_factor)
    worst = kappa.max(axis=0)[wcell]                  # over every w in the region
    return cov["h_x"] * worst, cov["h_u"] * worst[:, None], kappa


def _finite_cells(gx: np.ndarray, gu: np.ndarray, cov: dict) -> np.ndarray:
    """Per cell, whether every bound and enclosure is finite."""
    return (np.isfinite(gx) & np.all(np.isfinite(gu), axis=-1)
            & np.all(np.isfinite(cov["G_lo"]), axis=-1)
            & np.all(np.isfinite(cov["G_hi"]), axis=-1)
            & np.all(np.isfinite(cov["G_u_lo"]), axis=(-2, -1))
            & np.all(np.isfinite(cov["G_u_hi"]), axis=(-2, -1)))


def _cell_bounds(gx: np.ndarray, gu: np.ndarray, cov: dict, finite: np.ndarray) -> dict:
    """The bound's per-cell entries, null where a cell has no finite bound (e.g. a thermal
    runaway within the step)."""
    return {
        "gamma_x": _cell_values(gx, finite),
        "gamma_u": _cell_rows(gu, finite),
        "unbounded_cells": int((~finite).sum()),
        "h_x": _cell_values(cov["h_x"], finite),
        "G_lo": _cell_rows(cov["G_lo"], finite),
        "G_hi": _cell_rows(cov["G_hi"], finite),
        "h_u": _cell_rows(cov["h_u"], finite),
        # an interval enclosure of dG/du_j over the cell and U (m x n^2 per cell): how far
        # G(z, u) can move from G(z, u*) (the path form of ModelErrorBound.gammas)
        "G_u_lo": [r.tolist() if ok else None for r, ok in zip(cov["G_u_lo"], finite,
                                                               strict=True)],
        "G_u_hi": [r.tolist() if ok else None for r, ok in zip(cov["G_u_hi"], finite,
                                                               strict=True)],
        "error_abs": _cell_rows(cov["error_abs"], finite),
    }


def _cell_values(a: np.ndarray, finite: np.ndarray) -> list:
    """One value per cell, null where the cell has no finite bound."""
    return [float(v) if ok else None for v, ok in zip(a, finite, strict=True)]


def _cell_rows(a: np.ndarray, finite: np.ndarray) -> list:
    """One row of values per cell, null where the cell has no finite bound."""
    return [[float(v) for v in row] if ok else None for row, ok in zip(a, finite, strict=True)]


def _local_terms(metric: Any, model: Process, plant: Process, region: np.ndarray,
                 U: np.ndarray, tau: float, sampling: tuple[int, int, int]) -> SimpleNamespace:
    """The local terms (``w = z``) at every cell's samples ``z`` and every sampled ``u``:
    ``G = M(z)^1/2 J_x M(z)^-1/2`` and its norm, ``|M(z)^1/2 J_u e_j|`` and the one-step
    error ``|x+_plant - x+_model|``, with ``J`` the plant's minus the model's Jacobians."""
    cells, z_samples, u_samples = sampling
    n, m = model.n, model.m
    edges = [np.linspace(lo, hi, cells + 1) for lo, hi in region]
    # sample offsets inside a cell (corners included) and the grids of U and W's states
    cell_w = (region[:, 1] - region[:, 0]) / cells
    offs = [_axis(0.0, float(cw), z_samples) for cw in cell_w]
    ugrid = [_axis(lo, hi, u_samples) for lo, hi in U]
    Uall = np.array(list(itertools.product(*ugrid)), float).reshape(-1, m)
    corners = np.array(list(itertools.product(*[e[:-1] for e in edges])), float)  # (C, n)
    off = np.array(list(itertools.product(*offs)), float)    # (Q_z, n)
    Z = corners[:, None, :] + off[None, :, :]                 # (C, Q_z, n)
    C, Qz, Qu = len(corners), len(off), len(Uall)
    Zf = np.repeat(Z.reshape(-1, n), Qu, axis=0)
    Uf = np.tile(Uall, (C * Qz, 1))
    with np.errstate(all="ignore"):  # a runaway flow overflows: no finite bound there
        xp, Ap, Bp = plant.batch_step(Zf, Uf, tau)
        xm, Am, Bm = model.batch_step(Zf, Uf, tau)
    Jx = (Ap - Am).reshape(C, Qz, Qu, n, n)
    Ju = (Bp - Bm).reshape(C, Qz, Qu, n, m)
    Mz_half, Mz_inv = _sqrtm(metric.M(Z.reshape(-1, n)))
    Mz_half, Mz_inv = Mz_half.reshape(C, Qz, 1, n, n), Mz_inv.reshape(C, Qz, 1, n, n)
    # local terms, w = z: ||M(z)^1/2 J_x M(z)^-1/2||_2 and |M(z)^1/2 J_u e_j|
    with np.errstate(all="ignore"):
        Gx = np.nan_to_num(Mz_half @ Jx @ Mz_inv, nan=np.inf, posinf=np.inf, neginf=np.inf)
        vx = _spectral_norm(Gx)                                  # (C, Qz, Qu)
        vu = np.linalg.norm(Mz_half @ Ju, axis=-2)               # (C, Qz, Qu, m)
        ve = np.abs(xp - xm).reshape(C, Qz, Qu, n)
    return SimpleNamespace(C=C, Qz=Qz, Qu=Qu, cell_w=cell_w, ugrid=ugrid, Gx=Gx, vx=vx, vu=vu,
                           ve=ve)


def _covered_terms(s: SimpleNamespace, n: int, m: int, z_samples: int,
                   lipschitz_factor: float) -> dict:
    """The local terms' suprema over each cell (and ``U``) by the Lipschitz covering of the
    samples: ``h_x``, ``h_u``, the enclosure ``G_lo``/``G_hi`` of ``G``, ``error_abs``, and
    the enclosure ``G_u_lo``/``G_u_hi`` of ``dG/du``."""
    if z_samples < 2:
        raise ValueError("z_samples must be at least 2 (the covering needs slopes)")
    C, Qz, Qu, ugrid = s.C, s.Qz, s.Qu, s.ugrid
    shape = [z_samples] * n + [len(g) for g in ugrid]
    spacing = ([float(cw) / (z_samples - 1) for cw in s.cell_w]
               + [float(g[1] - g[0]) if len(g) > 1 else 0.0 for g in ugrid])

    def cover(v: np.ndarray) -> np.ndarray:
        return _covering(v.reshape(C, *shape), spacing, lipschitz_factor)

    with np.errstate(all="ignore"):
        hx = cover(s.vx)
        # an interval enclosure of G = M^1/2 J_x M^-1/2, entry by entry (for a path's direction)
        Gf = s.Gx.reshape(C, Qz * Qu, n * n)
        g_hi = np.stack([cover(Gf[..., k]) for k in range(n * n)], axis=-1)
        g_lo = -np.stack([cover(-Gf[..., k]) for k in range(n * n)], axis=-1)
        hu = np.stack([cover(s.vu[..., j]) for j in range(m)], axis=-1)
        he = np.stack([cover(s.ve[..., i]) for i in range(n)], axis=-1)
        gu_lo, gu_hi = _input_slopes(s.Gx.reshape(C, Qz, *[len(g) for g in ugrid], n, n),
                                     [z_samples] * n, spacing[:n], ugrid, lipschitz_factor)
    return {"h_x": hx, "G_lo": g_lo, "G_hi": g_hi, "h_u": hu, "error_abs": he,
            "G_u_lo": gu_lo, "G_u_hi": gu_hi}


def _disturbance_gain(metric: Any, model: Process, region: np.ndarray,
                      sampling: tuple[int, int], lipschitz_factor: float
                      ) -> tuple[float, np.ndarray, float]:
    """``tau exp(tau mu) sqrt(lambda_max M)`` (``d``-units per unit ``|w_d|_2``), ``mu`` the
    largest log-norm of ``df_c/dx`` on the region, in the scaled norm ``S = diag(h)``;
    returns the gain, the scale and ``mu``."""
    cells, w_samples = sampling
    tau = float(metric.tau)
    wst = list(metric.w_states)
    scale = 0.5 * (region[:, 1] - region[:, 0])  # S = diag(h): a norm of comparable units
    mu = _log_norm_bound(model, region, 4 * cells + 1, lipschitz_factor, scale)
    wx = np.tile(region.mean(axis=1), (w_samples ** len(wst), 1))
    if wst:
        wx[:, wst] = np.array(list(itertools.product(
            *[_axis(region[j, 0], region[j, 1], w_samples) for j in wst])), float)
    Ms = scale[None, :, None] * metric.M(wx) * scale[None, None, :]
    lam_s = float(np.linalg.eigvalsh(Ms).max())
    gain = tau * math.exp(max(tau * mu, 0.0)) * math.sqrt(lam_s)
    return gain, scale, mu


def _input_slopes(G: np.ndarray, zshape: list[int], zspacing: list[float],
                  ugrid: list[np.ndarray], factor: float) -> tuple[np.ndarray, np.ndarray]:
    """An interval enclosure of ``dG/du_j`` per cell, entry by entry, from the samples
    ``G (C, Q_z, q_1, ..., q_m, n, n)``: the difference quotients along ``u_j`` (the mean
    derivative between neighbouring samples), their extremes over the cell and ``U`` plus
    the covering correction (which also bounds the derivative's move within a difference
    interval). Returns ``(lo, hi)``, each ``(C, m, n * n)``; an input with one sample: 0."""
    C, m, n = G.shape[0], len(ugrid), G.shape[-1]
    lo, hi = np.zeros((C, m, n * n)), np.zeros((C, m, n * n))
    for j, g in enumerate(ugrid):
        if len(g) < 2:
            continue
        h = float(g[1] - g[0])
        D = np.diff(G, axis=2 + j) / h
        shape = list(zshape) + [len(q) - (1 if i == j else 0) for i, q in enumerate(ugrid)]
        spacing = list(zspacing) + [float(q[1] - q[0]) if len(q) > 1 else 0.0 for q in ugrid]
        Df = D.reshape(C, -1, n * n)
        for k in range(n * n):
            vals = Df[..., k].reshape(C, *shape)
            hi[:, j, k] = _covering(vals, spacing, factor)
            lo[:, j, k] = -_covering(-vals, spacing, factor)
    return lo, hi


def _spectral_norm(A: np.ndarray) -> np.ndarray:
    """``||A||_2`` of a batch, ``inf`` where an entry is not finite."""
    ok = np.all(np.isfinite(A), axis=(-2, -1))
    out = np.full(A.shape[:-2], np.inf)
    out[ok] = np.linalg.norm(A[ok], 2, axis=(-2, -1))
    return out


def _distortion(metric: Any, region: np.ndarray, cells: int, wst: list[int], q: int,
                factor: float) -> tuple[np.ndarray, np.ndarray]:
    """``kappa[a, b] = sup ||M(w)^1/2 M(z)^-1/2||_2`` over ``w`` in cell ``a`` and ``z`` in cell
    ``b`` of the grid of ``W``'s states (``M`` depends on those only), from ``q`` samples per
    axis of each cell plus the covering correction; and each region cell's index in that grid.
    Constant ``W``: ``[[1]]``."""
    n = metric.n
    full = np.array(list(itertools.product(*[range(cells)] * n)), int)
    if not wst:
        return np.ones((1, 1)), np.zeros(len(full), int)
    nw = len(wst)
    wcell = np.ravel_multi_index(full[:, wst].T, (cells,) * nw)
    width = (region[wst, 1] - region[wst, 0]) / cells
    idx = np.array(list(itertools.product(*[range(cells)] * nw)), int)          # (Cw, nw)
    off = np.array(list(itertools.product(*[_axis(0.0, float(h), q) for h in width])))
    pts = region[wst, 0][None, None, :] + idx[:, None, :] * width + off[None]      # (Cw, Q, nw)
    X = np.tile(region.mean(axis=1), (pts.shape[0] * pts.shape[1], 1))
    X[:, wst] = pts.reshape(-1, nw)
    half, inv = _sqrtm(metric.M(X))
    Cw, Q = pts.shape[0], pts.shape[1]
    half, inv = half.reshape(Cw, Q, n, n), inv.reshape(Cw, Q, n, n)
    vals = np.linalg.norm(np.einsum("aqij,bpjk->abqpik", half, inv), 2, axis=(-2, -1))
    spacing = [float(h) / (q - 1) if q > 1 else 0.0 for h in width] * 2
    shape = [q] * nw + [q] * nw
    kappa = _covering(vals.reshape(Cw * Cw, *shape), spacing, factor).reshape(Cw, Cw)
    return np.maximum(kappa, 1.0), wcell


def _log_norm_bound(model: Process, region: np.ndarray, q: int, factor: float,
                    scale: np.ndarray) -> float:
    """An upper bound over the region of the logarithmic norm of ``df_c/dx`` in the norm
    ``|S^-1 v|_2`` (``S = diag(scale)``): ``lambda_max`` of the symmetric part of
    ``S^-1 J S``, its maximum on a ``q``-point grid per axis plus the covering correction."""
    axes = [_axis(lo, hi, q) for lo, hi in region]
    grid = np.array(list(itertools.product(*axes)))
    _, J = model.rhs_batch(grid)
    J = J * scale[None, None, :] / scale[None, :, None]
    mu = np.linalg.eigvalsh(0.5 * (J + np.swapaxes(J, 1, 2)))[:, -1]
    spacing = [float(ax[1] - ax[0]) for ax in axes]
    return float(_covering(mu.reshape(1, *[q] * len(axes)), spacing, factor)[0])


class ModelErrorBound:
    """The stored bound of :func:`model_error_bound`, evaluated along a path.

    ``bound(path, length, du)`` is ``Gamma_x(path) length + sum_j Gamma_u,j(path) |du_j|``,
    with the suprema over every cell the path visits (consecutive samples of the path and the
    cells their bounding boxes touch). With the box of the next states (:meth:`next_box`) the
    metric is compared only between that box and the path:
    ``||M(w)^1/2 J M(z)^-1/2|| <= kappa(w, z) ||M(z)^1/2 J M(z)^-1/2||``.
    """

    def __init__(self, doc: Mapping, source: str = "<model_error>", *,
                 model: Process | None = None, plant: Process | None = None) -> None:
        self.model, self.plant, self.compile = model, plant, True  # compile: see prepared()
        if not isinstance(doc, Mapping):
            raise ValueError(f"{source}: model_error: must be an object, got "
                             f"{type(doc).__name__}")
        at = ["tau"]  # the field being read, for the error message

        def get(key: str) -> Any:
            at[0] = key
            return doc[key]

        try:
            self.tau = float(get("tau"))
            self.lipschitz_factor = float(get("lipschitz_factor"))
            self.region = np.asarray(get("region"), float)
            self.cells = np.asarray(get("cells"), int)
            self.n = len(self.cells)
            gx = [math.inf if v is None else float(v) for v in get("gamma_x")]
            self.gamma_x = np.asarray(gx, float).reshape(tuple(self.cells))
            m = next((len(r) for r in get("gamma_u") if r is not None), None)
            if m is None:
                raise ValueError("null in every cell (no finite bound anywhere)")
            gu = [[math.inf] * m if r is None else r for r in get("gamma_u")]
            self.m = m
            self.gamma_u = np.asarray(gu, float).reshape(*self.cells, self.m)
            self.disturbance_gain = float(get("disturbance_gain"))
            self.disturbance_scale = np.asarray(get("disturbance_scale"), float)
            shape = tuple(self.cells)
            self.h_x = np.asarray([math.inf if v is None else float(v) for v in get("h_x")],
                                  float).reshape(shape)
            self.h_u = np.asarray([[math.inf] * m if r is None else r for r in get("h_u")],
                                  float).reshape(*shape, m)
            self.error_abs = np.asarray(
                [[math.inf] * self.n if r is None else r for r in get("error_abs")],
                float).reshape(*shape, self.n)
            self.kappa = np.asarray(get("kappa"), float)
            nn = self.n * self.n
            lo = [[-math.inf] * nn if r is None else r for r in get("G_lo")]
            hi = [[math.inf] * nn if r is None else r for r in get("G_hi")]
            lo = np.asarray(lo, float).reshape(*shape, self.n, self.n)
            hi = np.asarray(hi, float).reshape(*shape, self.n, self.n)
            self.G_mid, self.G_rad = _mid_rad(lo, hi)
            self.w_states = [int(j) for j in get("w_states")]
            self.Gu_mid = self.Gu_rad = None  # absent in an artifact made before the path form
            if doc.get("G_u_lo") is not None:
                bad = [[-math.inf] * nn] * m
                lo = np.asarray([bad if r is None else r for r in get("G_u_lo")], float)
                hi = np.asarray([[[math.inf] * nn] * m if r is None else r
                                 for r in get("G_u_hi")], float)
                lo = lo.reshape(*shape, m, self.n, self.n)
                hi = hi.reshape(*shape, m, self.n, self.n)
                self.Gu_mid, self.Gu_rad = _mid_rad(lo, hi)
        except KeyError:
            raise ValueError(f"{source}: model_error.{at[0]}: missing") from None
        except (TypeError, ValueError) as exc:
            text = " ".join(str(exc).split())
            raise ValueError(f"{source}: model_error.{at[0]}: {text}") from None
        self._check(str(source))
        self.width = (self.region[:, 1] - self.region[:, 0]) / self.cells

    def _check(self, source: str) -> None:
        """One-line ``ValueError`` (``<source>: model_error.<field>: <what>``) unless the grid
        is a box of positive cells and every bound is a number ``>= 0`` (``inf``: a null cell);
        NaN or a negative value is never a bound."""
        def fail(field: str, what: str) -> ValueError:
            return ValueError(f"{source}: model_error.{field}: {what}")

        if np.any(self.cells < 1):
            raise fail("cells", f"must be positive integers, got {self.cells.tolist()}")
        if self.region.shape != (self.n, 2) or not np.all(self.region[:, 0] < self.region[:, 1]):
            raise fail("region", f"must be {self.n} intervals [lo, hi] (one per cells entry)")
        if not (math.isfinite(self.tau) and self.tau > 0):
            raise fail("tau", f"must be a positive number, got {self.tau}")
        fields = {"gamma_x": "gamma_x", "gamma_u": "gamma_u", "h_x": "h_x", "h_u": "h_u",
                  "error_abs": "error_abs", "kappa": "kappa", "G_rad": "G_lo/G_hi",
                  "Gu_rad": "G_u_lo/G_u_hi", "disturbance_gain": "disturbance_gain",
                  "lipschitz_factor": "lipschitz_factor"}
        for name, field in fields.items():
            value = getattr(self, name)
            if value is None:
                continue
            value = np.asarray(value, float)
            if np.any(np.isnan(value)):
                raise fail(field, "NaN (not a bound)")
            if np.any(value < 0):
                what = "hi below lo" if name.endswith("_rad") else "negative"
                raise fail(field, f"{what} ({float(value.min()):.3g})")
        if not np.isfinite(self.disturbance_gain):
            raise fail("disturbance_gain", "must be finite")
        scale = self.disturbance_scale
        if scale.shape != (self.n,) or not np.all(np.isfinite(scale) & (scale > 0)):
            raise fail("disturbance_scale", f"must be {self.n} positive numbers")
        if not all(0 <= j < self.n for j in self.w_states) or (
                len(set(self.w_states)) != len(self.w_states)):
            raise fail("w_states", f"must be distinct state indices in [0, {self.n}), got "
                       f"{self.w_states}")

    def check_matches(self, source: str, n: int | None = None, m: int | None = None,
                      tau: float | None = None) -> None:
        """One-line ``ValueError`` unless the bound is of an ``n``-state, ``m``-input process
        and the step ``tau`` (each checked when given): a bound of another metric's artifact
        is not this one's."""
        for field, have, want in (("cells", self.n, n), ("gamma_u", self.m, m)):
            if want is not None and have != want:
                what = "states" if field == "cells" else "inputs"
                raise ValueError(f"{source}: model_error.{field}: a bound of {have} {what}, "
                                 f"the metric has {want}")
        # both taus are the same JSON number written by one synthesis job
        if tau is not None and not math.isclose(self.tau, tau, rel_tol=1e-12):
            raise ValueError(f"{source}: model_error.tau: {self.tau:g}, the metric's tau is "
                             f"{tau:g}")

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

    def _padded_cells(self, path: np.ndarray) -> np.ndarray:
        """:meth:`segment_cells` as one array ``(segments, K, n)``, each segment's list padded
        with repeats of its first cell (maxima over ``K`` are unchanged); the same cells in the
        same order, counted in each segment's mixed radix (the last state fastest)."""
        path = np.atleast_2d(np.asarray(path, float))
        if len(path) == 1:
            return self._index(path)[None]
        a = self._index(np.minimum(path[:-1], path[1:]))
        # (S - 1, n); at least 1: a non-finite point is clipped to some cell (its path's
        # Jacobians are not finite either, so its bound is infinite all the same)
        span = np.maximum(self._index(np.maximum(path[:-1], path[1:])) - a + 1, 1)
        count = np.prod(span, axis=1)
        k = np.arange(int(count.max()))[None, :]
        rest = np.where(k < count[:, None], k, 0)                          # padding: cell 0
        digits = np.empty((*rest.shape, self.n), int)
        for d in reversed(range(self.n)):
            digits[..., d] = rest % span[:, d, None]
            rest = rest // span[:, d, None]
        return a[:, None, :] + digits

    def next_box(self, x: Any, model: Process, tau: float, u_bounds: Any) -> np.ndarray:
        """A box holding the plant's and the model's next states from ``x`` for every ``u`` in
        ``U``: the model's (its steps at ``U``'s corners, exact for a model affine in ``u``)
        widened by the largest one-step error of ``x``'s cell."""
        x = np.asarray(x, float)
        X1 = np.array([np.asarray(model.step(x, np.array(c), tau), float).ravel()
                       for c in itertools.product(*np.asarray(u_bounds, float))])
        e = self.error_abs[tuple(self._index(x))]
        return np.column_stack([X1.min(axis=0) - e, X1.max(axis=0) + e])

    @staticmethod
    def _directions(path: np.ndarray, M: Any) -> np.ndarray:
        """The unit direction of each segment in ``M`` at its midpoint, ``M^1/2 dx / |dx|_M``."""
        mid = 0.5 * (path[:-1] + path[1:])
        lam, V = np.linalg.eigh(np.asarray(M(mid), float))
        half = np.einsum("sik,sk,sjk->sij", V, np.sqrt(np.maximum(lam, 0.0)), V)
        v = np.einsum("sij,sj->si", half, np.diff(path, axis=0))
        nv = np.linalg.norm(v, axis=1, keepdims=True)
        return np.where(nv > 0, v / np.where(nv > 0, nv, 1.0), 0.0)

    @staticmethod
    def _directional(v: np.ndarray, Gm: np.ndarray, Gr: np.ndarray,
                     fw: np.ndarray) -> np.ndarray:
        """Per segment ``s``, ``max_k fw[s, k] || |Gm[s, k] v_s| + Gr[s, k] |v_s| ||_2``: a
        bound of ``|G v_s|`` for every ``G`` in the interval enclosures ``(Gm, Gr)`` of the
        segment's cells ``k`` (``(S, K, n, n)``), weighted by their metric factors ``fw``."""
        b = (np.abs(np.einsum("skij,sj->ski", Gm, v))
             + np.einsum("skij,sj->ski", Gr, np.abs(v)))
        return (np.linalg.norm(b, axis=-1) * fw).max(axis=1)

    def _w_factor(self, w_box: Any) -> np.ndarray:
        """Per cell of ``W``'s states ``b``: ``max_a kappa[a, b]`` over the cells ``a`` that
        ``w_box`` meets (clipped to the region); all of them without a box."""
        if not self.w_states:
            return np.ones(1)
        if w_box is None:
            return self.kappa.max(axis=0)
        box = np.asarray(w_box, float)[self.w_states]
        lo = self._index_w(box[:, 0])
        hi = self._index_w(box[:, 1])
        rows = [np.ravel_multi_index(i, (int(self.cells[0]),) * len(self.w_states))
                for i in itertools.product(*[range(a, b + 1) for a, b in zip(lo, hi,
                                                                             strict=True)])]
        return self.kappa[rows].max(axis=0)

    def _index_w(self, v: np.ndarray) -> np.ndarray:
        ws = self.w_states
        k = np.floor((v - self.region[ws, 0]) / self.width[ws]).astype(int)
        return np.clip(k, 0, self.cells[ws] - 1)

    def _wcell(self, idx: np.ndarray) -> np.ndarray:
        if not self.w_states:
            return np.zeros(len(idx), int)
        return np.ravel_multi_index(idx[:, self.w_states].T,
                                    (int(self.cells[0]),) * len(self.w_states))

    def attached(self, model: Process, plant: Process) -> ModelErrorBound:
        """A copy with the model and the plant attached (the path form of :meth:`gammas`)."""
        other = copy.copy(self)
        other.model, other.plant = model, plant
        return other

    def prepared(self, points: int, compile: bool) -> ModelErrorBound:
        """A copy whose path form evaluates the flow's Jacobians compiled or not (``compile``,
        an MPC's ``compile`` setting), the functions for a path of ``points`` points built now
        (and compiled: not inside a controller's first step)."""
        other = copy.copy(self)
        other.compile = bool(compile)
        if other.path_form:
            x = np.tile(0.5 * (self.region[:, 0] + self.region[:, 1]), (int(points), 1))
            u = np.zeros((int(points), self.m))
            with np.errstate(all="ignore"):
                for process in (other.plant, other.model):
                    _jacobians(process, other.compile)(x, u, self.tau)
        return other

    @property
    def path_form(self) -> bool:
        """True when the bound can be evaluated along a path at ``u*`` (:meth:`gammas` with
        ``u_star``): the model and the plant are attached and the artifact has ``G_u_lip``."""
        return self.model is not None and self.plant is not None and self.Gu_mid is not None

    def gammas(self, path: np.ndarray, M: Any = None, w_box: Any = None,
               u_star: Any = None, length: float | None = None) -> tuple[float, np.ndarray]:
        """``(Gamma_x, Gamma_u)`` of a path from ``x*`` to ``x`` sampled at uniform ``s``.

        ``Gamma_x`` is the path integral of the segments' bounds, ``int g(c(s)) |c'|_M ds``,
        divided by the path's length (each segment weighted by its length in ``M`` at its
        midpoint; without ``M`` the largest bound along the path); ``Gamma_u`` the mean over
        ``s`` of the segments' bounds (``u(s)`` moves uniformly in ``s``).

        The cell form (no ``u_star``): each segment's bound is the largest of the cells its box
        touches, a supremum over all of ``U``. The path form (``u_star``, :attr:`path_form`):
        ``|G(c(s), u*) v(s)|`` evaluated on the path itself (the plant's and the model's exact
        derivatives at ``u*``) with the covering correction along ``s``, and the move of ``G``
        from ``u*`` to ``u`` by the cells' enclosure of ``dG/du`` along ``v``: that term, times
        the path's length (``length``, default the sampled path's), is added to ``Gamma_u``.

        A path through a null cell (no finite bound) has ``Gamma_x`` or ``Gamma_u`` ``inf``.
        """
        return _no_nan(*self._gammas(path, M, w_box, u_star, length))

    def _gammas(self, path: np.ndarray, M: Any, w_box: Any, u_star: Any,
                length: float | None) -> tuple[float, np.ndarray]:
        path = np.atleast_2d(np.asarray(path, float))
        idx = self._padded_cells(path)                                   # (S - 1, K, n)
        at = tuple(idx[..., a] for a in range(self.n))
        f = self.kappa.max(axis=0) if w_box is None else self._w_factor(w_box)
        fw = f[self._wcell(idx.reshape(-1, self.n))].reshape(idx.shape[:2])
        ell = None
        if M is not None and len(path) > 1:
            dx = np.diff(path, axis=0)
            Mm = np.asarray(M(0.5 * (path[:-1] + path[1:])), float)
            ell = np.sqrt(np.maximum(np.einsum("si,sij,sj->s", dx, Mm, dx), 0.0))
            if ell.sum() <= 0:
                ell = None
        if ell is not None and u_star is not None and self.path_form:
            v = self._directions(path, M)
            gx = self._on_path(path, M, np.asarray(u_star, float).reshape(-1)) * fw.max(axis=1)
            lip = np.stack([self._directional(v, self.Gu_mid[at][..., j, :, :],
                                              self.Gu_rad[at][..., j, :, :], fw)
                            for j in range(self.m)], axis=-1)              # (S - 1, m)
            gu = (self.h_u[at] * fw[..., None]).max(axis=1)
            L = float(ell.sum()) if length is None else float(length)
            w = ell / ell.sum()
            return float(gx @ w), gu.mean(axis=0) + (lip.T @ w) * L
        if w_box is None:  # the stored bounds: every w in the region
            gx = self.gamma_x[at].max(axis=1)
            gu = self.gamma_u[at].max(axis=1)
        else:  # kappa(w, z) |G(z) v| with w in the box of the next states, v the direction
            gx = (self.h_x[at] * fw).max(axis=1)
            if ell is not None:
                gx = np.minimum(gx, self._directional(self._directions(path, M),
                                                      self.G_mid[at], self.G_rad[at], fw))
            gu = (self.h_u[at] * fw[..., None]).max(axis=1)
        if ell is None:
            return float(gx.max()), gu.max(axis=0)
        return float(gx @ ell / ell.sum()), gu.mean(axis=0)

    def _on_path(self, path: np.ndarray, M: Any, u_star: np.ndarray) -> np.ndarray:
        """Per segment of ``path (S, n)``, a bound of ``|G(c(s), u*) v(s)|`` over the segment:
        the larger of its end values plus ``lipschitz_factor`` times the largest change
        between neighbouring samples (the segment and its two neighbours) over two, with
        ``G = M^1/2 (dphi_plant - dphi_model) M^-1/2`` and ``v`` the unit tangent in ``M``."""
        S = len(path)
        U = np.tile(u_star, (S, 1))
        with np.errstate(all="ignore"):
            # the exact plant's RK4 (tens to hundreds of substeps) on a path's few points: one
            # compiled call, several times faster than batch_step's NumPy stages there
            _, Ap, _ = _jacobians(self.plant, self.compile)(path, U, self.tau)
            _, Am, _ = _jacobians(self.model, self.compile)(path, U, self.tau)
            half, inv = _sqrtm(np.asarray(M(path), float))
            G = half @ (Ap - Am) @ inv
            t = np.einsum("sij,sj->si", half, np.gradient(path, axis=0))
            nt = np.linalg.norm(t, axis=1, keepdims=True)
            v = np.where(nt > 0, t / np.where(nt > 0, nt, 1.0), 0.0)
            phi = np.linalg.norm(np.einsum("sij,sj->si", G, v), axis=1)
        phi = np.where(np.isfinite(phi), phi, np.inf)
        dphi = np.abs(np.diff(phi))
        wide = np.maximum(dphi, np.maximum(np.r_[dphi[:1], dphi[:-1]], np.r_[dphi[1:], dphi[-1:]]))
        return np.maximum(phi[:-1], phi[1:]) + self.lipschitz_factor * wide / 2.0

    def bound(self, path: np.ndarray, length: float, du: Any, M: Any = None,
              w_box: Any = None, u_star: Any = None) -> float:
        """The bound on ``d(phi_p(x, u), phi_m(x, u))`` for a path from ``x*`` to ``x`` of
        length at most ``length``, with ``du = u - u*`` (``w_box``: a box holding both next
        states, :meth:`next_box`; ``u_star``: the path form of :meth:`gammas`)."""
        gx, gu = self.gammas(path, M, w_box, u_star=u_star, length=length)
        if not np.isfinite(gx):
            return math.inf
        return gx * float(length) + float(gu @ np.abs(np.asarray(du, float).reshape(-1)))


def bound_of(metric: Any, **processes: Process | None) -> ModelErrorBound | None:
    """The model-error bound stored in a loaded metric artifact (its ``model_error``), checked
    (:class:`ModelErrorBound`, :meth:`ModelErrorBound.check_matches` against the metric's
    ``n``, ``m`` and ``tau``); ``None`` when it has none. ``processes``: ``model``, ``plant``
    for the path form. A malformed bound raises a one-line ``ValueError`` naming the file."""
    doc = getattr(metric, "doc", {}).get("model_error")
    if doc is None:
        return None
    source = str(getattr(metric, "source", "<metric>"))
    bound = ModelErrorBound(doc, source, **processes)
    bound.check_matches(source, n=metric.n, m=metric.m, tau=metric.tau)
    return bound
