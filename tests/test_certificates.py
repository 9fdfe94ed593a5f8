"""SOS certificates re-checked from their Gram matrices, without the solver's status: the
identity ``y^T P y = sum_k g_k (Phi_k y)^T Q_k (Phi_k y)`` coefficient by coefficient, expanded
here by hand (dictionaries of monomials, not the programme's matching matrices), and every
``Q_k`` positive semidefinite by its eigenvalues. Planted errors in ``Q`` or ``p`` fail.

Tolerances come from Clarabel's stopping rule (``ccmpc.synthesis.sos`` solves with its
defaults): a solution is returned when ``||A x + s - b||_inf <= tol_feas max(1, ||b||_inf +
||x||_inf + ||s||_inf)``, ``x`` holding ``theta`` and the Gram entries, ``s`` the cone slacks
(the Gram's svec, off-diagonals times sqrt 2, strictly inside the cone). So each coefficient
identity holds to ``tol_feas * scale``, and ``Q`` is within ``tol_feas * scale`` entry-wise of a
PSD matrix: ``lambda_min(Q) >= -size(Q) tol_feas scale`` (``||E||_2 <= size max |E_ij|``).
"""

from __future__ import annotations

import math
from collections import defaultdict
from dataclasses import replace

import numpy as np
import pytest

from ccmpc.polynomial import Poly, PolyMat
from ccmpc.synthesis.sos import SOSCertificate, SOSProgram

TOL_FEAS = 1e-8
"""Clarabel's default ``tol_feas`` (``clarabel.DefaultSettings().tol_feas``), checked below."""


# ---- the independent re-check ------------------------------------------------------------------
def _key(e) -> tuple[int, ...]:
    return tuple(int(v) for v in e)


def p_coefficients(cert: SOSCertificate) -> dict:
    """Coefficients of ``y^T P(x; theta) y``: key ``(i, j, exponent)`` for ``i <= j``, the
    coefficient of ``y_i y_j x^exponent`` (``P_ij + P_ji`` off the diagonal)."""
    out: dict = defaultdict(float)
    k = cert.P.shape[0]
    for i in range(k):
        for j in range(k):
            e = cert.P[i, j]
            for ex, c in zip(e.exps, e.coefficients(cert.theta), strict=True):
                out[(min(i, j), max(i, j), _key(ex))] += float(c)
    return out


def gram_coefficients(grams) -> dict:
    """Coefficients of ``sum_k g_k(x) (Phi_k y)^T Q_k (Phi_k y)``, expanded entry by entry
    (``grams``: ``(multiplier, block, exps, Q)``; ``Phi y``'s entry ``a`` is
    ``y[block[a]] x^exps[a]``; multiplier ``None`` is ``g = 1``)."""
    out: dict = defaultdict(float)
    for g, blk, exps, Q in grams:
        g_terms = ([((0,) * exps.shape[1], 1.0)] if g is None
                   else [(_key(e), float(c)) for e, c in zip(g.exps, g.coefficients(),
                                                             strict=True)])
        for a in range(len(blk)):
            for b in range(len(blk)):
                i, j = sorted((int(blk[a]), int(blk[b])))
                mono = exps[a] + exps[b]
                for ge, gc in g_terms:
                    out[(i, j, _key(mono + np.asarray(ge)))] += gc * float(Q[a, b])
    return out


def identity_residual(p: dict, q: dict) -> float:
    """Largest coefficient of ``y^T P y - sum_k g_k z_k^T Q_k z_k`` (every monomial of either)."""
    return max(abs(p.get(k, 0.0) - q.get(k, 0.0)) for k in set(p) | set(q))


def min_eig(Q: np.ndarray) -> float:
    return float(np.linalg.eigvalsh(0.5 * (Q + Q.T))[0])


def blocks(cert: SOSCertificate) -> list:
    return [(b.multiplier, b.block, b.exps, b.Q) for b in cert.grams]


def scale(cert: SOSCertificate) -> float:
    """``max(1, ||b|| + ||x|| + ||s||)`` of Clarabel's rule: ``b`` the constant parts of ``P``,
    ``x`` theta and the Grams, ``s`` the Grams' svec (at most sqrt 2 their largest entry)."""
    c0 = max(float(np.abs(cert.P[i, j].c0).max(initial=0.0))
             for i in range(cert.P.shape[0]) for j in range(cert.P.shape[1]))
    q = max(float(np.abs(b.Q).max()) for b in cert.grams)
    x = max(q, float(np.abs(cert.theta).max(initial=0.0)))
    return max(1.0, c0 + x + math.sqrt(2.0) * q)


def recheck(cert: SOSCertificate, tol: float | None = None) -> list[str]:
    """The re-check, its failures (empty: the certificate holds): the identity to ``tol``
    (default ``tol_feas * scale``), each ``Q`` PSD to ``size(Q) tol``."""
    tol = TOL_FEAS * scale(cert) if tol is None else tol
    out = []
    resid = identity_residual(p_coefficients(cert), gram_coefficients(blocks(cert)))
    if not resid <= tol:
        out.append(f"{cert.name}: identity residual {resid:.3g} > {tol:.3g}")
    for b in cert.grams:
        lam = min_eig(b.Q)
        if not lam >= -len(b.block) * tol:
            out.append(f"{cert.name}.{b.label}: min eigenvalue {lam:.3g} < "
                       f"{-len(b.block) * tol:.3g}")
    return out


def with_gram(cert: SOSCertificate, k: int, Q: np.ndarray) -> SOSCertificate:
    """``cert`` with its ``k``-th Gram matrix replaced by ``Q``."""
    grams = list(cert.grams)
    grams[k] = replace(grams[k], Q=Q)
    return replace(cert, grams=grams)


def test_clarabel_default_feasibility_tolerance_is_the_one_assumed():
    clarabel = pytest.importorskip("clarabel")
    assert clarabel.DefaultSettings().tol_feas == TOL_FEAS


# ---- small programmes with known certificates -----------------------------------------------
def _x() -> Poly:
    return Poly.variable(1, 0)


def test_a_global_sos_quartic_and_its_gram_matrix_by_hand():
    """``(x^2 + x + 1)^2 = x^4 + 2x^3 + 3x^2 + 2x + 1`` on the basis ``(1, x, x^2)``: the
    identity read off the Gram entries by hand (Q00 = 1, 2 Q01 = 2, 2 Q02 + Q11 = 3, 2 Q12 = 2,
    Q22 = 1), then by the expansion; Q is PSD; planted errors in Q and p are caught."""
    x = _x()
    p = x**4 + 2 * x**3 + 3 * x**2 + 2 * x + 1
    prog = SOSProgram()
    prog.add_sos(p, name="quartic")
    res = prog.solve()
    assert res.certified
    cert = prog.certificate("quartic", res)
    (b,) = cert.grams
    assert b.multiplier is None and b.exps[:, 0].tolist() == [0, 1, 2]  # graded basis
    Q, tol = b.Q, TOL_FEAS * scale(cert)
    by_hand = [Q[0, 0] - 1, 2 * Q[0, 1] - 2, 2 * Q[0, 2] + Q[1, 1] - 3, 2 * Q[1, 2] - 2,
               Q[2, 2] - 1]
    assert max(abs(v) for v in by_hand) <= tol
    assert recheck(cert) == []
    resid = identity_residual(p_coefficients(cert), gram_coefficients(blocks(cert)))
    # the same sums in another order: a few ulps of the largest coefficient (3)
    assert resid == pytest.approx(max(abs(v) for v in by_hand), abs=1e-14)

    # planted: Q01 off by 1e3 tol changes x's coefficient by 2e3 tol
    bad = Q.copy()
    bad[0, 1] += 1e3 * tol
    bad[1, 0] += 1e3 * tol
    (fail,) = recheck(with_gram(cert, 0, bad), tol)
    assert fail.startswith("quartic: identity residual")
    # planted: the certified polynomial's x^3 coefficient off by 1e3 tol
    (fail,) = recheck(replace(cert, P=PolyMat([[cert.P[0, 0] + 1e3 * tol * x**3]])), tol)
    assert fail.startswith("quartic: identity residual")
    # planted: Q moved along its least eigenvector to -1e3 tol (not PSD; the identity breaks
    # too unless the eigenvector is orthogonal to every coefficient's pattern)
    lam, V = np.linalg.eigh(Q)
    fails = recheck(with_gram(cert, 0, Q - (lam[0] + 1e3 * tol) * np.outer(V[:, 0], V[:, 0])),
                    tol)
    assert "quartic.sigma0: min eigenvalue" in " ".join(fails)


def test_a_putinar_certificate_on_an_interval_with_a_parameter():
    """``max t`` with ``x - t >= 0`` on ``[-1, 1]`` (``g = 1 - x^2``): ``t = -1`` and
    ``x + 1 = (x + 1)^2 / 2 + (1 - x^2) / 2``; the certificate's multiplier term and its
    parameter re-checked, and a sign-flipped multiplier's Gram (not PSD) caught."""
    x = _x()
    prog = SOSProgram()
    t = prog.new_scalar(1)
    prog.add_sos(x - t, domain=[1.0 - x**2], name="lower_bound")
    prog.minimize(-1.0 * t)
    res = prog.solve()
    assert res.certified
    cert = prog.certificate("lower_bound", res)
    # t to Clarabel's duality-gap tolerance (1e-8), with room
    assert float(t.coefficients(res.theta)[0]) == pytest.approx(-1.0, abs=1e-6)
    assert [bk.label for bk in cert.grams] == ["sigma0", "sigma1"]
    assert cert.grams[1].multiplier is not None and len(cert.grams[1].block) == 1
    # by hand: sigma0 = [[a, b], [b, d]], a + c = 1, 2b = 1, d = c and a d >= b^2 leave only
    # c = 1/2 at t = -1; t suboptimal by delta widens that to 1/2 +- sqrt(delta / 2) (1e-4)
    assert float(cert.grams[1].Q[0, 0]) == pytest.approx(0.5, abs=1e-3)
    assert recheck(cert) == []
    tol = TOL_FEAS * scale(cert)
    # the multiplier's Gram negated: the identity breaks and the Gram is not PSD
    s1 = cert.grams[1]
    assert float(s1.Q[0, 0]) > 1e3 * tol  # sigma1 = 1/2 is needed: not a degenerate check
    fails = recheck(with_gram(cert, 1, -s1.Q), tol)
    assert len(fails) == 2 and "lower_bound.sigma1: min eigenvalue" in fails[1], fails


def test_certificate_names_a_missing_constraint_or_solution():
    x = _x()
    prog = SOSProgram()
    prog.add_sos(x**2 + 1, name="p")
    res = prog.solve()
    with pytest.raises(ValueError, match="no SOS constraint 'q'"):
        prog.certificate("q", res)
    bad = SOSProgram()
    bad.add_sos(-1.0 * x**2 - 1, name="neg")
    res = bad.solve()
    assert not res.certified
    with pytest.raises(ValueError, match="certificate neg: the result has no solution"):
        bad.certificate("neg", res)


# ---- the paper's metric (tau = 1 s, beta = 0.3) ------------------------------------------------
@pytest.fixture(scope="module")
def tank_attempt(paper_config, paper_metrics):
    """The tank metric's SOS programme as synthesise() solves it (its first attempt: optimise
    and polish), with the programme kept to read the certificate from."""
    from ccmpc import processes
    from ccmpc.synthesis import dccm

    cfg = paper_config
    process = processes.process_from(cfg, "mpc")
    s = dccm.SynthesisSettings.from_config(cfg["synthesis"])
    box = np.asarray(cfg["region"]["x"], float)
    route = process.sos_route(1.0, box)
    att = dccm._attempt(route, process.n, process.m, 0.3, box[:, 0], box[:, 1], s)
    assert att.final.certified, att.reason
    return att, route, paper_metrics[(1.0, 0.3)]


def test_the_tank_metric_certificate_is_the_fixture_metric(tank_attempt):
    """The programme re-solved here gives the fixture's W (same programme, same solver: to
    the solver's tolerance 1e-8; 1e-6 of W's largest coefficient)."""
    from ccmpc.synthesis import dccm

    att, _, metric = tank_attempt
    W_terms, _ = dccm._extract(att.pg, att.final.theta, att.settings)
    ref = metric.doc["W"]["terms"]
    assert [t["exponent"] for t in W_terms] == [t["exponent"] for t in ref]
    got = np.array([t["coefficient"] for t in W_terms], float)
    want = np.array([t["coefficient"] for t in ref], float)
    assert np.abs(got - want).max() <= 1e-6 * np.abs(want).max()


@pytest.mark.parametrize("name", ["lmi", "W_lower", "W_upper"])
def test_the_tank_metric_certificates_recheck_from_their_grams(tank_attempt, name):
    """Every SOS constraint of the tank metric (the LMI of (tractable_con): a 4 x 4 polynomial
    matrix on the box, Newton-polytope bases, two Putinar multipliers; W's bounds): the identity
    to tol_feas * scale and every Gram PSD to size tol_feas scale."""
    att, _, _ = tank_attempt
    cert = att.pg.prog.certificate(name, att.final)
    assert cert.P.shape[0] == cert.P.shape[1] and len(cert.grams) >= 2
    assert recheck(cert) == []


def test_the_tank_lmi_certificate_proves_its_margin(tank_attempt):
    """The re-derived certificate proves ``y^T P y >= -eps |y|^2`` on the scaled box with
    ``eps = ||R||_2 + sum_k max(0, -lambda_min(Q_k)) n_k |g_k|`` (``R_ij`` the summed coefficient
    residuals of pair ij: each monomial is at most 1 there; ``n_k`` the largest block of
    ``Q_k``'s basis, ``|g_k|`` the sum of its multiplier's coefficients): the LMI holds with the
    imposed margin ``r`` only if ``eps < r min(a, b)^2`` (the congruence factors); eps agrees
    with the solver-side slack (same bound, its own residuals) to 1e-3 of the margin. A planted
    Gram error of the margin's size is caught."""
    att, route, _ = tank_attempt
    cert = att.pg.prog.certificate("lmi", att.final)

    def eps(grams) -> float:
        p, q = p_coefficients(cert), gram_coefficients(grams)
        k = cert.P.shape[0]
        R = np.zeros((k, k))
        for key in set(p) | set(q):
            i, j, _ = key
            R[i, j] = R[j, i] = R[i, j] + abs(p.get(key, 0.0) - q.get(key, 0.0))
        out = float(np.linalg.norm(R, 2))
        for g, blk, _, Q in grams:
            nk = int(np.bincount(blk).max())
            gk = 1.0 if g is None else float(np.abs(g.coefficients()).sum())
            out += max(0.0, -min_eig(Q)) * nk * gk
        return out

    r = att.settings.margin
    budget = r * float(route.congruence_min_sq)
    e = eps(blocks(cert))
    assert e < budget, (e, budget)
    assert e == pytest.approx(att.final.slack["lmi"], abs=1e-3 * budget)
    # planted: sigma0's (0, 0) entry off by the whole budget: the identity residual alone
    # then exceeds what the margin can absorb
    g = blocks(cert)
    Q0 = g[0][3].copy()
    Q0[0, 0] += budget
    assert eps([(g[0][0], g[0][1], g[0][2], Q0), *g[1:]]) >= budget
