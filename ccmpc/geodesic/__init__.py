"""Riemannian geodesics and the distance: equations (Riemannian distance and energy), (geodesic).

``d(x, x*) = min_c int_0^1 sqrt(c'^T M(c) c') ds``; as in Leung & Manchester (2017) the energy
``E(c) = int_0^1 c'^T M(c) c' ds`` is minimised instead (``E = d^2`` at its constant-speed
minimisers). Paths are polynomials on Chebyshev-Gauss-Lobatto nodes
(:mod:`~ccmpc.geodesic.discretisation`), minimised free, inside the certified region or from
several starts (:mod:`~ccmpc.geodesic.solvers`); :mod:`~ccmpc.geodesic.implicit` gives the squared
distance with its derivatives in the start point, batched, for the MPC. There is one distance:
paths inside the certified region.
"""

from ccmpc.geodesic.discretisation import (
    DEFAULT_DEGREE,
    DEFAULT_TOL,
    MetricFn,
    assemble_path,
    cgl_nodes,
    clenshaw_curtis_weights,
    default_quadrature_degree,
    differentiation_matrix,
    energy,
    interpolation_matrix,
    quadrature_rule,
    regrid_matrix,
    uniform_matrix,
)
from ccmpc.geodesic.implicit import DistanceBatch, SquaredDistance
from ccmpc.geodesic.solvers import (
    BoxGeodesicSolver,
    GeodesicResult,
    GeodesicSolver,
    MultiStartDistance,
    make_geodesic_solver,
    multistart_solve,
)

__all__ = [
    "DEFAULT_DEGREE", "DEFAULT_TOL", "BoxGeodesicSolver", "DistanceBatch", "GeodesicResult",
    "GeodesicSolver", "MetricFn", "MultiStartDistance", "SquaredDistance", "assemble_path",
    "cgl_nodes", "clenshaw_curtis_weights", "default_quadrature_degree", "differentiation_matrix",
    "energy", "interpolation_matrix", "make_geodesic_solver", "multistart_solve",
    "regrid_matrix", "uniform_matrix",
    "quadrature_rule",
]
