"""Accuracy and speed of :class:`ccmpc.geodesic.GeodesicSolver` versus the path degree.

Run as ``python bench/bench_geodesic.py``; prints a plain-text table. For each test metric and
degree ``D`` (quadrature degree ``K``): the maximum relative distance error over random pairs
against the closed form (or, for the rational metric, against a degree-32 solution), and the
median / 95th-percentile wall time of a warm-started ``.distance`` call (each call warm-started
from the previous pair's geodesic; median of the per-repeat statistics). Importing the module has
no side effects; :func:`bench_metric` times any metric (e.g. the stage-1 SOS metrics).
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

if __package__ in (None, ""):  # run as a script from anywhere: make ``ccmpc`` importable
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from ccmpc import processes
from ccmpc.geodesic import GeodesicSolver, default_quadrature_degree  # noqa: E402

DEGREES = (4, 6, 8, 10, 12, 16)
REFERENCE_DEGREE = 32
LOW, HIGH = 0.5, 10.0  # tank-level box (cm)

# Test metrics, as in tests/test_geodesic.py -------------------------------------------------
P_CONST = np.array([[2.0, 0.6], [0.6, 1.0]])
SHEAR_A, SHEAR_B, SHEAR_W = 0.05, 0.5, 0.5
W_COEF = (1.0, 0.5, 0.3, 1.0, 0.1)  # W(x2) = [[a + b x2, c], [c, d + e x2^2]]


def metric_constant(x: Any) -> Any:
    """Constant metric ``M = P``; ``d(x, y) = sqrt((x - y)^T P (x - y))``."""
    return ca.DM(P_CONST)


def phi_shear(x: np.ndarray) -> np.ndarray:
    """Global diffeomorphism of R^2 (two shears): ``v = x2 + B sin(W x1)``, ``(x1 + A v^2, v)``."""
    v = x[1] + SHEAR_B * np.sin(SHEAR_W * x[0])
    return np.array([x[0] + SHEAR_A * v**2, v])


def metric_shear(x: Any) -> Any:
    """Pull-back metric ``M = J^T J`` of :func:`phi_shear`; ``d(x, y) = |phi(x) - phi(y)|``."""
    v = x[1] + SHEAR_B * ca.sin(SHEAR_W * x[0])
    J1 = ca.vertcat(ca.horzcat(1, 0), ca.horzcat(SHEAR_B * SHEAR_W * ca.cos(SHEAR_W * x[0]), 1))
    J2 = ca.vertcat(ca.horzcat(1, 2 * SHEAR_A * v), ca.horzcat(0, 1))
    J = ca.mtimes(J2, J1)
    return ca.mtimes(J.T, J)


def metric_rational(x: Any) -> Any:
    """``M = W(x2)^{-1}`` with a polynomial SPD ``W`` (the shape of an SOS metric)."""
    a, b, c, d, e = W_COEF
    w11 = a + b * x[1]
    w22 = d + e * x[1] ** 2
    det = w11 * w22 - c * c
    return ca.vertcat(ca.horzcat(w22, -c), ca.horzcat(-c, w11)) / det


# Benchmark ------------------------------------------------------------------------------------
def random_pairs(count: int, seed: int = 0, n: int = 2) -> np.ndarray:
    """``(count, 2, n)`` random endpoint pairs in the tank box ``[0.5, 10]^n``."""
    return np.random.default_rng(seed).uniform(LOW, HIGH, size=(count, 2, n))


def bench_metric(
    M: Callable[[Any], Any],
    n: int,
    pairs: np.ndarray,
    degree: int,
    repeats: int = 5,
    **solver_kwargs: Any,
) -> tuple[float, float]:
    """Wall time of warm-started :meth:`GeodesicSolver.distance` calls.

    Parameters
    ----------
    M : callable
        Metric, CasADi column -> CasADi matrix.
    n : int
        State dimension.
    pairs : array-like, shape ``(P, 2, n)``
        Endpoint pairs, solved in sequence (each warm-started from the previous geodesic).
    degree : int
        Path degree ``D``.
    repeats : int
        Passes over ``pairs`` after one warm-up pass.
    **solver_kwargs
        Passed to :class:`GeodesicSolver` (e.g. ``quadrature_degree``).

    Returns
    -------
    (median_s, p95_s) : tuple of float
        Medians over the repeats of the per-pass median and 95th percentile, in seconds.
    """
    pairs = np.asarray(pairs, dtype=float)
    solver = GeodesicSolver(M, n, degree=degree, **solver_kwargs)
    for x, y in pairs:  # warm-up
        solver.distance(x, y)
    medians, p95s = [], []
    times = np.empty(len(pairs))
    for _ in range(repeats):
        for i, (x, y) in enumerate(pairs):
            t0 = time.perf_counter()
            solver.distance(x, y)
            times[i] = time.perf_counter() - t0
        medians.append(float(np.median(times)))
        p95s.append(float(np.percentile(times, 95)))
    return float(np.median(medians)), float(np.median(p95s))


def max_relative_error(
    M: Callable[[Any], Any],
    n: int,
    pairs: np.ndarray,
    truth: np.ndarray,
    degree: int,
    **solver_kwargs: Any,
) -> tuple[float, bool]:
    """Maximum relative distance error over ``pairs`` and whether every solve converged."""
    solver = GeodesicSolver(M, n, degree=degree, **solver_kwargs)
    errors, converged = [], True
    for (x, y), d in zip(pairs, truth, strict=True):
        r = solver.solve(x, y, warm_start=False)
        converged &= r.converged
        errors.append(abs(r.distance - d) / d)
    return float(max(errors)), converged


def _truths(pairs: np.ndarray) -> dict[str, tuple[Callable[[Any], Any], np.ndarray, str]]:
    diff = pairs[:, 0] - pairs[:, 1]
    const = np.sqrt(np.einsum("pi,ij,pj->p", diff, P_CONST, diff))
    shear = np.array([np.linalg.norm(phi_shear(x) - phi_shear(y)) for x, y in pairs])
    ref = GeodesicSolver(metric_rational, 2, degree=REFERENCE_DEGREE)
    rational = np.array([ref.solve(x, y, warm_start=False).distance for x, y in pairs])
    return {
        "constant": (metric_constant, const, "closed form"),
        "shear": (metric_shear, shear, "closed form"),
        "rational": (metric_rational, rational, f"D={REFERENCE_DEGREE} reference"),
    }


def main(count: int = 50, repeats: int = 5) -> None:
    """Print the error / time table for the test metrics."""
    pairs = random_pairs(count)
    print(f"GeodesicSolver benchmark: {count} random pairs in [{LOW}, {HIGH}]^2, n = 2")
    print("time: wall clock per warm-started .distance call (median of per-pass statistics)\n")
    header = (
        f"{'metric':<10} {'D':>3} {'K':>3} {'max rel err':>12} {'median us':>10} {'p95 us':>8}"
        "  truth"
    )
    print(header)
    print("-" * len(header))
    truths = _truths(pairs)
    for name, (M, truth, label) in truths.items():
        for D in DEGREES:
            err, ok = max_relative_error(M, 2, pairs, truth, D)
            med, p95 = bench_metric(M, 2, pairs, D, repeats=repeats)
            flag = "" if ok else "  (not all converged)"
            print(
                f"{name:<10} {D:>3} {default_quadrature_degree(D):>3} {err:>12.2e} "
                f"{med * 1e6:>10.0f} {p95 * 1e6:>8.0f}  {label}{flag}"
            )
    print("\nquadrature at the path's own nodes (K = D), shear metric: aliasing, E undershoots d^2")
    _, truth, _ = truths["shear"]
    for D in DEGREES:
        err, _ = max_relative_error(metric_shear, 2, pairs, truth, D, quadrature_degree=D)
        med, p95 = bench_metric(metric_shear, 2, pairs, D, repeats=repeats, quadrature_degree=D)
        print(f"{'shear':<10} {D:>3} {D:>3} {err:>12.2e} {med * 1e6:>10.0f} {p95 * 1e6:>8.0f}")


def stage1_metrics(repeats: int = 5) -> None:
    """Per-distance time at the default degree for the stage-1 metrics (tau 1 and 10, beta 0.3):
    from ``results/metrics/`` when the pipeline has run, else synthesised here (about 2 s)."""
    import os
    import tempfile

    from ccmpc.geodesic import DEFAULT_DEGREE
    from ccmpc.study import config as cc
    from ccmpc.study import runs as cr
    from ccmpc.synthesis import dccm as cm

    root = Path(__file__).resolve().parent.parent
    cfg = cc.load(root / "config" / "config.yaml")
    rng = np.random.default_rng(7)
    lo, hi = np.asarray(cfg["region"]["x"], float).T
    pairs = np.stack([rng.uniform(lo, hi, (50, 2)), rng.uniform(lo, hi, (50, 2))], axis=1)
    print(f"\nstage-1 metrics, default degree D = {DEFAULT_DEGREE}, 50 random pairs in the region")
    for tau in (1.0, 10.0):
        path = root / cr.metric_file(tau, 0.3)
        if not path.exists():
            doc = cm.synthesise(processes.process_from(cfg, "mpc"), tau, 0.3, cfg["region"],
                                cfg["synthesis"], bounds=cfg["bounds"], plant=cfg["plant"])
            # a private file (mkstemp: 0600, a fresh name nobody can plant or race), removed
            fd, tmp = tempfile.mkstemp(prefix=f"ccmpc_bench_geo_tau{cr.fmt(tau)}_",
                                       suffix=".json")
            os.close(fd)
            try:
                cm.write(tmp, doc)
                metric = cm.load(tmp)
            finally:
                Path(tmp).unlink(missing_ok=True)
        else:
            metric = cm.load(path)
        med, p95 = bench_metric(metric.M_casadi, 2, pairs, DEFAULT_DEGREE, repeats=repeats)
        print(f"tau = {tau:>4g} s, beta = 0.3: median {med * 1e6:.0f} us, p95 {p95 * 1e6:.0f} us "
              f"per distance (target: 1000 us)")


if __name__ == "__main__":
    main()
    stage1_metrics()
