"""Verification of the one-step model-error bound (:mod:`ccmpc.synthesis.model_error`) on
fresh random samples of the true plant, with an independent region-bounded distance."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ccmpc.geodesic import uniform_matrix
from ccmpc.processes.base import Process
from ccmpc.synthesis.model_error import ModelErrorBound

__all__ = ["recheck"]


def recheck(bound: ModelErrorBound, metric: Any, model: Process, plant: Process, region: Any,
            u_bounds: Any, samples: int, rng: np.random.Generator, distance: Any,
            path_points: int = 64) -> dict:
    """The bound against fresh random samples of the true plant: ``(x, x*, u)`` with ``x`` in
    the region, ``x*`` an equilibrium in it, ``u`` in ``U``; pairs whose next states leave the
    region are skipped (outside the bound's scope).

    ``distance`` is a :class:`ccmpc.geodesic.MultiStartDistance` (region-bounded, independent
    of the bound's grid). Returns counts and the worst ratio of observed to bounded error, for the
    form the MPC uses (``form``: the path form at ``u*`` when the artifact has it) and for the
    stored cells (``cells_worst_ratio``, ``cells_exceeded``).
    """
    region = np.asarray(region, float)
    U = np.asarray(u_bounds, float)
    tau = float(metric.tau)
    X = rng.uniform(region[:, 0], region[:, 1], size=(samples, model.n))
    XS = model.sample_equilibria(region, samples, rng)
    Us = rng.uniform(U[:, 0], U[:, 1], size=(samples, model.m))
    xp, _, _ = plant.batch_step(X, Us, tau)
    xm, _, _ = model.batch_step(X, Us, tau)
    inside = np.all((xp >= region[:, 0]) & (xp <= region[:, 1])
                    & (xm >= region[:, 0]) & (xm <= region[:, 1]), axis=1)
    on_path = bound.attached(model, plant)
    ratios, worst, cell_ratios = [], None, []
    for i in np.flatnonzero(inside):
        us = model.equilibrium_input(XS[i])
        geo = distance.fresh(XS[i], X[i])
        E = uniform_matrix(len(geo.path) - 1, path_points)
        w_box = bound.next_box(X[i], model, tau, U)
        obs = distance.fresh(xm[i], xp[i]).distance
        bc = bound.bound(E @ geo.path, geo.distance, Us[i] - us, metric.M, w_box)
        cell_ratios.append(obs / bc if bc > 0 else (0.0 if obs == 0 else math.inf))
        b = bc
        if on_path.path_form:  # the form the MPC uses: evaluated on the path at u*
            b = on_path.bound(E @ geo.path, geo.distance, Us[i] - us, metric.M, w_box,
                              u_star=us)
        r = obs / b if b > 0 else (0.0 if obs == 0 else math.inf)
        ratios.append(r)
        if worst is None or r > worst[0]:
            worst = (r, X[i].tolist(), XS[i].tolist(), Us[i].tolist(), obs, b)
    ratios, cell_ratios = np.asarray(ratios), np.asarray(cell_ratios)
    return {
        "form": "path" if on_path.path_form else "cells",
        "cells_worst_ratio": float(cell_ratios.max()) if len(cell_ratios) else float("nan"),
        "cells_exceeded": int(np.sum(cell_ratios > 1.0)),
        "samples": int(samples),
        "checked": int(len(ratios)),
        "outside_region": int(samples - inside.sum()),
        "worst_ratio": float(ratios.max()) if len(ratios) else float("nan"),
        "median_ratio": float(np.median(ratios)) if len(ratios) else float("nan"),
        "exceeded": int(np.sum(ratios > 1.0)),
        "worst": None if worst is None else {
            "ratio": worst[0], "x": worst[1], "x_star": worst[2], "u": worst[3],
            "observed": worst[4], "bound": worst[5]},
    }
