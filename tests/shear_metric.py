"""A curved test metric with a closed-form distance, shared by the geodesic and controller tests.

``phi`` is a global diffeomorphism of R^2 (two shears, Jacobian determinant 1); the pull-back of
the Euclidean metric, ``M = J^T J`` with ``J`` the Jacobian of ``phi``, has
``d(x, y) = |phi(x) - phi(y)|`` and geodesics ``phi^-1`` of straight lines.
"""

import casadi as ca
import numpy as np

A_SH, B_SH, W_SH = 0.05, 0.5, 0.5


def phi(x: np.ndarray) -> np.ndarray:
    v = x[1] + B_SH * np.sin(W_SH * x[0])
    return np.array([x[0] + A_SH * v**2, v])


def phi_inv(p: np.ndarray) -> np.ndarray:
    v = p[1]
    x1 = p[0] - A_SH * v**2
    return np.array([x1, v - B_SH * np.sin(W_SH * x1)])


def jac_phi(x: np.ndarray) -> np.ndarray:
    v = x[1] + B_SH * np.sin(W_SH * x[0])
    J1 = np.array([[1.0, 0.0], [B_SH * W_SH * np.cos(W_SH * x[0]), 1.0]])
    J2 = np.array([[1.0, 2 * A_SH * v], [0.0, 1.0]])
    return J2 @ J1


def metric_shear(x):
    """``M = J^T J`` on a CasADi column."""
    v = x[1] + B_SH * ca.sin(W_SH * x[0])
    J1 = ca.vertcat(ca.horzcat(1, 0), ca.horzcat(B_SH * W_SH * ca.cos(W_SH * x[0]), 1))
    J2 = ca.vertcat(ca.horzcat(1, 2 * A_SH * v), ca.horzcat(0, 1))
    J = ca.mtimes(J2, J1)
    return ca.mtimes(J.T, J)
