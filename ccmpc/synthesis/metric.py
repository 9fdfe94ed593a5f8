"""A stage-1 metric artifact and its evaluator: ``W``, ``L``, ``M = W^-1``, ``K = L W^-1``.

Corollary (cc_tractable): the synthesised pair ``(W, L)`` gives the control contraction metric
``M = W^-1`` and the differential gain ``K = L W^-1`` of (dsys_fed_taus). This module loads and
validates the JSON artifact written by :mod:`ccmpc.synthesis.dccm` and evaluates it in NumPy and
CasADi for any process: it imports neither cvxpy nor the SOS machinery, so simulation and
verification jobs stay light.

Representation (``schema_version`` 2):

* ``W(x) = sum_k C_k prod_j x_{v_j}^{e_kj}``: a symmetric ``n x n`` polynomial in the states
  ``W.variables`` (plant coordinates), those ``u`` does not move in one step; none (``[]``):
  ``W`` constant.
* ``L(x) = sum_a C_a z^a / den(z)``, ``(m, n)``, in the coordinates
  ``z_i = (g_i(x_{state_i}) - center_i) / scale_i`` (``L.coordinates``; ``g_i`` one of
  :data:`COORDINATE_MAPS`) with ``den`` the polynomial ``L.denominator`` (1 if absent).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from ccmpc.status import ArtifactStatus

__all__ = [
    "COORDINATE_MAPS", "Metric", "SCHEMA_VERSION", "SQRT_FLOOR", "load", "shared_coefficients",
    "write",
]


SCHEMA_VERSION = 2
SQRT_FLOOR = 1e-12
"""``sqrt(max(x, SQRT_FLOOR))`` in the ``sqrt`` coordinate map (NumPy and CasADi alike)."""

COORDINATE_MAPS = {
    "identity": (lambda v: np.asarray(v, float), lambda v: v),
    "sqrt": (lambda v: np.sqrt(np.maximum(np.asarray(v, float), SQRT_FLOOR)),
             lambda v: ca.sqrt(ca.fmax(v, SQRT_FLOOR))),
}
"""Elementwise maps ``g`` of the ``L`` coordinates: ``name -> (NumPy g, CasADi g)``."""


def _fail(src: str, fld: str, msg: str) -> ValueError:
    return ValueError(f"{src}: field {fld}: {msg}")


def _number(doc: Mapping, key: str, src: str, allow_none: bool = False) -> float | None:
    if key not in doc:
        raise _fail(src, key, "missing")
    v = doc[key]
    if v is None and allow_none:
        return None
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise _fail(src, key, f"must be a finite number, got {v!r}")
    return float(v)


def _posint(doc: Mapping, key: str, src: str) -> int:
    v = doc.get(key) if isinstance(doc, Mapping) else None
    if isinstance(v, bool) or not isinstance(v, int) or v < 1:
        raise _fail(src, key, f"must be a positive integer, got {v!r}")
    return v


def _terms_array(
    doc: Any, src: str, fld: str, nexp: int, shape: tuple[int, int], key: str = "terms"
) -> tuple[np.ndarray, np.ndarray]:
    terms = doc.get(key) if isinstance(doc, Mapping) else None
    if not isinstance(terms, list) or not terms:
        raise _fail(src, f"{fld}.{key}", "must be a non-empty list of {exponent, coefficient}")
    exps, coefs = [], []
    for k, term in enumerate(terms):
        f = f"{fld}.{key}[{k}]"
        if not isinstance(term, Mapping):
            raise _fail(src, f, "must be a mapping")
        e = term.get("exponent")
        if (
            not isinstance(e, list)
            or len(e) != nexp
            or not all(isinstance(v, int) and not isinstance(v, bool) and v >= 0 for v in e)
        ):
            raise _fail(src, f"{f}.exponent", f"must be {nexp} non-negative integers, got {e!r}")
        try:
            c = np.asarray(term.get("coefficient"), dtype=float)
        except (TypeError, ValueError):
            raise _fail(src, f"{f}.coefficient", "must be a matrix of numbers") from None
        if c.shape != shape or not np.all(np.isfinite(c)):
            raise _fail(src, f"{f}.coefficient", f"must be a finite {shape[0]}x{shape[1]} matrix")
        exps.append(e)
        coefs.append(c)
    return np.array(exps, dtype=np.int64), np.array(coefs)


def _coordinates(L: Mapping, src: str, n: int) -> list[tuple[int, str, float, float]]:
    coords = L.get("coordinates")
    if not isinstance(coords, list) or not coords:
        raise _fail(src, "L.coordinates", "must be a non-empty list of {state, map, center, scale}")
    out = []
    for i, c in enumerate(coords):
        f = f"L.coordinates[{i}]"
        if not isinstance(c, Mapping):
            raise _fail(src, f, "must be a mapping")
        j = c.get("state")
        if isinstance(j, bool) or not isinstance(j, int) or not 0 <= j < n:
            raise _fail(src, f"{f}.state", f"must be a state index in [0, {n}), got {j!r}")
        g = c.get("map")
        if g not in COORDINATE_MAPS:
            raise _fail(src, f"{f}.map", f"must be one of {sorted(COORDINATE_MAPS)}, got {g!r}")
        center = _number(c, "center", f"{src}: {f}")
        scale = _number(c, "scale", f"{src}: {f}")
        if not scale > 0:
            raise _fail(src, f"{f}.scale", "must be positive")
        out.append((j, g, center, scale))
    return out


def _upper(n: int) -> list[tuple[int, int]]:
    """The upper triangle's positions ``(i, j)``, ``i <= j``, row by row."""
    return [(i, j) for i in range(n) for j in range(i, n)]


class Metric:
    """A stage-1 metric: ``W``, ``L``, ``M = W^-1``, ``K = L W^-1``, plus its claims.

    Attributes ``tau``, ``beta``, ``n``, ``m``, ``region`` (``[[lo, hi], ...]``), ``status``,
    ``certified``, ``reason``, ``margin`` (the imposed ``r``), ``m_lo``, ``m_hi``, ``w_states``,
    ``doc`` (the artifact). The NumPy methods take ``x`` of shape ``(n,)`` (or ``(N, n)``,
    batched); the CasADi ones a column (SX/MX) of size ``n``. Evaluating a metric without
    ``W``/``L`` (infeasible, failed) raises ``ValueError``; an ``optimal_inaccurate`` metric
    evaluates but is not certified.
    """

    def __init__(self, doc: Mapping, source: str = "<metric>") -> None:
        src = str(source)
        if not isinstance(doc, Mapping):
            raise ValueError(f"{src}: the artifact must be a JSON object")
        if doc.get("schema_version") != SCHEMA_VERSION:
            raise _fail(src, "schema_version",
                        f"must be {SCHEMA_VERSION}, got {doc.get('schema_version')!r}")
        self.doc = dict(doc)
        self.source = src
        self._read_header(doc, src)
        self._read_region(doc, src)
        W, L = doc.get("W"), doc.get("L")
        self._W = self._L = None
        self.w_states: tuple[int, ...] = ()
        if (W is None) != (L is None):
            raise _fail(src, "W" if W is None else "L", "W and L must both be present or null")
        if W is not None:
            self._read_terms(W, L, src)
        elif self.certified:
            raise _fail(src, "W", f"status {self.status!r} needs W and L")
        if self.certified and (self.m_lo is None or self.m_hi is None):
            raise _fail(src, "m_lo" if self.m_lo is None else "m_hi", "needed when certified")
        if self.m_lo is not None and self.m_hi is not None and not 0 < self.m_lo <= self.m_hi:
            raise _fail(src, "m_lo", f"need 0 < m_lo <= m_hi, got {self.m_lo}, {self.m_hi}")

    def _read_header(self, doc: Mapping, src: str) -> None:
        """``tau``, ``beta``, the status and its reason, the dimensions, validated."""
        self.tau = _number(doc, "tau", src)
        if not self.tau > 0:
            raise _fail(src, "tau", "must be positive")
        self.beta = _number(doc, "beta", src)
        if not 0 < self.beta <= 1:
            raise _fail(src, "beta", "must be in (0, 1]")
        status = doc.get("status")
        if not isinstance(status, str) or not status:
            raise _fail(src, "status", f"must be a non-empty string, got {status!r}")
        self.status = status
        if "certified" in doc and doc["certified"] != (status == ArtifactStatus.OPTIMAL):
            raise _fail(src, "certified", f"{doc['certified']!r} contradicts status {status!r}")
        self.certified = status == ArtifactStatus.OPTIMAL
        self.reason = doc.get("reason")
        self.message = self.reason
        dims = doc.get("dimensions")
        if not isinstance(dims, Mapping):
            raise _fail(src, "dimensions", "must be a mapping {n, m}")
        self.n = _posint(dims, "n", f"{src}: dimensions")
        self.m = _posint(dims, "m", f"{src}: dimensions")

    def _read_region(self, doc: Mapping, src: str) -> None:
        """The certified region, the margin and the bounds ``m_lo``, ``m_hi``, validated."""
        reg = doc.get("region")
        box = reg.get("x") if isinstance(reg, Mapping) else None
        try:
            arr = np.asarray(box, dtype=float)
        except (TypeError, ValueError):
            arr = np.zeros(0)
        if arr.shape != (self.n, 2) or not np.all(arr[:, 0] < arr[:, 1]):
            raise _fail(src, "region.x", f"must be {self.n} intervals [lo, hi], got {box!r}")
        self.region = arr.tolist()
        mg = doc.get("margin")
        if not isinstance(mg, Mapping):
            raise _fail(src, "margin", "must be a mapping with 'imposed'")
        self.margin = _number(mg, "imposed", src)
        self.m_lo = _number(doc, "m_lo", src, allow_none=True)
        self.m_hi = _number(doc, "m_hi", src, allow_none=True)

    def _read_terms(self, W: Any, L: Any, src: str) -> None:
        """The terms of ``W`` (symmetric, in the states ``w_states``) and of ``L`` (with its
        coordinates and denominator), validated."""
        n, m = self.n, self.m
        if not isinstance(W, Mapping):
            raise _fail(src, "W", "must be a mapping {variables, terms}")
        var = W.get("variables")
        if (not isinstance(var, list) or not all(
                isinstance(v, int) and not isinstance(v, bool) and 0 <= v < n for v in var)):
            raise _fail(src, "W.variables", f"must be state indices in [0, {n}), got {var!r}")
        self.w_states = tuple(var)
        self._W = _terms_array(W, src, "W", len(var), (n, n))
        if not np.allclose(self._W[1], np.swapaxes(self._W[1], 1, 2), rtol=0, atol=0):
            raise _fail(src, "W.terms", "coefficient matrices must be symmetric")
        if not isinstance(L, Mapping):
            raise _fail(src, "L", "must be a mapping {coordinates, terms}")
        self._coords = _coordinates(L, src, n)
        nz = len(self._coords)
        self._L = _terms_array(L, src, "L", nz, (m, n))
        den = L.get("denominator")
        self._den = (None if den is None else
                     _terms_array({"terms": den}, src, "L.denominator", nz, (1, 1)))

    @classmethod
    def from_dict(cls, doc: Mapping, source: str = "<metric>") -> Metric:
        """A :class:`Metric` from an in-memory artifact."""
        return cls(doc, source)

    # --- evaluation ------------------------------------------------------------------------
    def _need(self) -> None:
        if self._W is None:
            raise ValueError(
                f"{self.source}: metric tau={self.tau:g}, beta={self.beta:g} has "
                f"status {self.status!r}: no W/L to evaluate"
            )

    def z(self, x: Any) -> np.ndarray:
        """The ``L`` coordinates ``z`` at ``x``; ``(n,) -> (nz,)``, ``(N, n) -> (N, nz)``."""
        x = np.asarray(x, dtype=float)
        return np.stack([(COORDINATE_MAPS[g][0](x[..., j]) - c) / h
                         for j, g, c, h in self._coords], axis=-1)

    def W(self, x: Any) -> np.ndarray:
        """``W(x)``; ``(n,) -> (n, n)``, ``(N, n) -> (N, n, n)``."""
        self._need()
        x = np.asarray(x, dtype=float)
        v = x[..., list(self.w_states)]
        exps, coefs = self._W
        pw = np.prod(v[..., None, :] ** exps, axis=-1)
        return np.einsum("...k,kij->...ij", pw, coefs)

    def M(self, x: Any) -> np.ndarray:
        """``M(x) = W(x)^-1``."""
        return np.linalg.inv(self.W(x))

    def L(self, x: Any) -> np.ndarray:
        """``L(x)``, shape ``(m, n)`` (batched ``(N, m, n)``)."""
        self._need()
        z = self.z(x)
        exps, coefs = self._L
        mon = np.prod(z[..., None, :] ** exps, axis=-1)
        out = np.einsum("...k,kij->...ij", mon, coefs)
        if self._den is not None:
            de, dc = self._den
            den = np.prod(z[..., None, :] ** de, axis=-1) @ dc[:, 0, 0]
            out = out / den[..., None, None]
        return out

    def K(self, x: Any) -> np.ndarray:
        """``K(x) = L(x) W(x)^-1``, shape ``(m, n)`` (batched ``(N, m, n)``)."""
        W = self.W(x)
        L = self.L(x)
        return np.swapaxes(np.linalg.solve(W, np.swapaxes(L, -1, -2)), -1, -2)  # W symmetric

    def W_casadi(self, x: Any, coefficients: Any = None) -> Any:
        """``W`` as a CasADi ``n x n`` expression of the column ``x`` (SX or MX); with
        ``coefficients`` (a CasADi column laid out as :meth:`W_coefficients`'s vector) they
        replace the artifact's numbers, the same expression otherwise."""
        self._need()
        n = self.n
        v = [x[j] for j in self.w_states]
        exps, coefs = self._W
        upper = _upper(n)
        zero = 0 * x[0]  # an expression of x's CasADi type
        ent = [[zero] * n for _ in range(n)]
        for k, (e, c) in enumerate(zip(exps, coefs, strict=True)):
            p = 1
            for vj, ej in zip(v, e, strict=True):
                if ej:
                    p = p * vj ** int(ej)
            for i in range(n):
                for j in range(n):
                    cij = (float(c[i, j]) if coefficients is None else
                           coefficients[k * len(upper) + upper.index((min(i, j), max(i, j)))])
                    ent[i][j] = ent[i][j] + cij * p
        return ca.vertcat(*[ca.horzcat(*row) for row in ent])

    def W_coefficients(self) -> tuple[tuple, np.ndarray] | None:
        """``(shape, coefficients)`` of ``W``: its shape (``n``, its states, its monomials'
        exponents) and its numbers as one vector (each monomial's upper triangle, row by row),
        so that every metric of one shape shares one compiled function
        (:class:`ccmpc.geodesic.SquaredDistance`); None for a constant ``W``, which compiled
        code folds in."""
        self._need()
        exps, coefs = self._W
        if not np.any(exps):
            return None
        rows, cols = np.array(_upper(self.n)).T
        shape = ("W", self.n, self.w_states, exps.shape, exps.astype(int).tobytes())
        return shape, np.ascontiguousarray(coefs[:, rows, cols].ravel(), dtype=float)

    def M_casadi(self, x: Any, coefficients: Any = None) -> Any:
        """``M = W^-1`` (the explicit inverse for ``n = 2``, else a symbolic solve);
        ``coefficients`` as for :meth:`W_casadi`."""
        W = self.W_casadi(x, coefficients)
        if self.n == 2:
            det = W[0, 0] * W[1, 1] - W[0, 1] * W[1, 0]
            return ca.vertcat(ca.horzcat(W[1, 1], -W[0, 1]), ca.horzcat(-W[1, 0], W[0, 0])) / det
        return ca.inv(W)

    def _z_casadi(self, x: Any) -> list:
        return [(COORDINATE_MAPS[g][1](x[j]) - c) / h if (c, h) != (0.0, 1.0)
                else COORDINATE_MAPS[g][1](x[j]) for j, g, c, h in self._coords]

    @staticmethod
    def _monomial(z: list, e: np.ndarray) -> Any:
        mon = 1
        for zi, ei in zip(z, e, strict=True):
            if ei:
                mon = mon * zi ** int(ei)
        return mon

    def L_casadi(self, x: Any) -> Any:
        """``L`` as a CasADi ``m x n`` expression."""
        self._need()
        z = self._z_casadi(x)
        exps, coefs = self._L
        m, n = self.m, self.n
        ent = [[0 * x[0]] * n for _ in range(m)]
        for e, c in zip(exps, coefs, strict=True):
            mon = self._monomial(z, e)
            for i in range(m):
                for j in range(n):
                    ent[i][j] = ent[i][j] + float(c[i, j]) * mon
        out = ca.vertcat(*[ca.horzcat(*row) for row in ent])
        if self._den is not None:
            den = 0 * x[0]
            for e, c in zip(*self._den, strict=True):
                den = den + float(c[0, 0]) * self._monomial(z, e)
            out = out / den
        return out

    def K_casadi(self, x: Any) -> Any:
        """``K = L W^-1`` as a CasADi ``m x n`` expression."""
        return ca.mtimes(self.L_casadi(x), self.M_casadi(x))

    def __repr__(self) -> str:
        return (
            f"Metric(tau={self.tau:g}, beta={self.beta:g}, n={self.n}, m={self.m}, "
            f"status={self.status!r}, margin={self.margin:g}, m_lo={self.m_lo}, m_hi={self.m_hi})"
        )


def load(path: str | Path, *, n: int | None = None, m: int | None = None,
         tau: float | None = None, beta: float | None = None) -> Metric:
    """Load and validate a ``results/metrics/tau{tau}_beta{beta}.json`` artifact.

    A missing, non-JSON or malformed file raises a one-line ``ValueError`` naming the file and
    the field; so does one whose dimensions are not the process's (``n``, ``m``) or whose
    ``tau``, ``beta`` are not the ones the job asked for (each checked when given).
    """
    from ccmpc import io

    metric = Metric(io.read_json(path), source=str(path))
    for key, want in (("n", n), ("m", m)):
        if want is not None and getattr(metric, key) != want:
            raise _fail(str(path), f"dimensions.{key}", f"the metric has {key} = "
                        f"{getattr(metric, key)}, the process has {key} = {want}")
    for key, want in (("tau", tau), ("beta", beta)):
        # the job's numbers come from file names and config (cr.fmt: 10 significant digits)
        if want is not None and not math.isclose(getattr(metric, key), want, rel_tol=1e-9):
            raise _fail(str(path), key, f"the metric has {key} = {getattr(metric, key):g}, "
                        f"the job asked for {key} = {float(want):g}")
    return metric


def write(path: str | Path, doc: Mapping) -> None:
    """Write an artifact atomically (``ccmpc.io.write_json_atomic``)."""
    from ccmpc import io

    io.write_json_atomic(path, doc)


def shared_coefficients(metric: Any) -> tuple[tuple, np.ndarray] | None:
    """``metric.W_coefficients()`` when ``metric`` is a :class:`Metric` whose ``M`` is ``W^-1``
    of those numbers (a compiled function of that shape can take them as an input: one library
    for every metric of the shape); None for any other metric (a wrapper, a subclass with its
    own ``M_casadi``), whose numbers are built into its own compiled code."""
    if not (isinstance(metric, Metric) and type(metric).M_casadi is Metric.M_casadi):
        return None
    return metric.W_coefficients()
