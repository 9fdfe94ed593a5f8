"""A constant ``(W, L)`` metric for any ``n`` and ``m``: a duck-typed stand-in of
:class:`ccmpc.synthesis.metric.Metric` for the verification tests."""

import casadi as ca
import numpy as np


class ConstantMetric:
    """Constant ``W`` (n x n) and ``L`` (m x n; a vector is one input's row)."""

    def __init__(self, W, L, tau=1.0, beta=0.3, margin=1e-3):
        self.W0 = np.asarray(W, float)
        self.L0 = np.atleast_2d(np.asarray(L, float))
        self.M0 = np.linalg.inv(self.W0)
        self.K0 = self.L0 @ self.M0
        self.n, self.m = self.W0.shape[0], self.L0.shape[0]
        self.tau, self.beta, self.margin = tau, beta, margin
        ev = np.linalg.eigvalsh(self.M0)
        self.m_lo, self.m_hi = float(ev[0]), float(ev[-1])
        self.status, self.certified = "optimal", True

    def W(self, x):
        return self.W0.copy()

    def M(self, x):
        return self.M0.copy()

    def K(self, x):
        return self.K0.copy()

    def L(self, x):
        return self.L0.copy()

    def W_casadi(self, x):
        return ca.DM(self.W0)

    def M_casadi(self, x):
        return ca.DM(self.M0)

    def K_casadi(self, x):
        return ca.DM(self.K0)
