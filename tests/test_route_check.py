"""Every SOS route checked against its own process (ccmpc.synthesis.route_check); each test can
fail.

The shipped routes (the tanks' exact ``z = sqrt(h)``, the CSTR's Arrhenius fit with its declared
error, the quadruple tank's ``z = sqrt(h)``) pass at their configs' regions; a route with a planted
error in its Jacobian, in ``W``'s states at ``x+`` or in their range, and an approximate route
without (or with too small) a declared error, are stopped with one line, also through
:func:`ccmpc.synthesis.dccm.synthesise`, before any programme is built.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import yaml
from small_processes import CubicOscillator

from ccmpc.polynomial import PolyMat
from ccmpc.processes import make_process
from ccmpc.processes.route import RoutePolys
from ccmpc.synthesis import dccm
from ccmpc.synthesis.route_check import check_points, check_route

SHIPPED = [("config.yaml", [1.0, 10.0, 20.0]), ("cstr.yaml", [0.025, 0.25, 1.0]),
           ("quadtank.yaml", [1.0, 20.0])]
"""A shipped config and its taus (of its segments and sweep)."""
ROOT = Path(__file__).resolve().parent.parent
OSC_REGION = np.array([[-1.5, 1.5], [-1.0, 1.0]])
SYNTH = {"W_degree": 2, "L_degree": 4, "objective": "condition_number", "margin": 1.0e-3}


def _ratio(summary: dict) -> float:
    return max(v["deviation"] / v["allowed"] for v in summary["worst"].values() if v["allowed"])


def _shipped(config: str) -> tuple[str, object, np.ndarray]:
    cfg = yaml.safe_load((ROOT / "config" / config).read_text())
    model = cfg["plant"]["model"]
    return model, make_process(model, cfg["plant"].get("params")), np.array(cfg["region"]["x"])


@pytest.mark.parametrize(("config", "taus"), SHIPPED, ids=[s[0] for s in SHIPPED])
def test_shipped_routes_agree_with_their_processes(config, taus):
    model, p, box = _shipped(config)
    for tau in taus:
        out = check_route(p, p.sos_route(tau, box), tau, box)
        assert out["points"] == 2 ** p.n + 1 + 256
        assert out["declared_error"] is (model == "cstr")
        # exact routes: rounding only, far below the 1e-9 tolerance; the CSTR: its fit's error
        # reaches its declared bound (the grid maxima widened by 1 %) at the region's corners
        assert _ratio(out) < (0.995 if model == "cstr" else 1e-3), (model, tau, out)
        if model == "cstr":
            assert _ratio(out) > 0.9  # the declared error is not loose either


def test_check_points_hold_the_corners_the_centre_and_uniform_points():
    X = check_points(OSC_REGION, count=10)
    assert X.shape == (4 + 1 + 10, 2)
    assert {tuple(r) for r in X[:4]} == {(-1.5, -1.0), (1.5, -1.0), (-1.5, 1.0), (1.5, 1.0)}
    np.testing.assert_array_equal(X[4], [0.0, 0.0])
    assert np.all((X >= OSC_REGION[:, 0]) & (X <= OSC_REGION[:, 1]))


def _planted(route, **wrong):
    """``route`` with some of its built polynomials replaced (``wrong``: name -> f(polys))."""
    build = route.build

    def planted(z):
        rp = build(z)
        return dataclasses.replace(rp, **{k: f(rp) for k, f in wrong.items()})

    return dataclasses.replace(route, build=planted)


def _wrong_A(rp: RoutePolys) -> PolyMat:
    """The oscillator's ``dx2+/dx1`` with the cubic spring's factor 3 written as 2."""
    n = rp.abA.shape[0]
    rows = [[rp.abA[i, j] for j in range(n)] for i in range(n)]
    x1_sq = rp.w_now[0] ** 2  # x1^2 in z
    rows[1][0] = rows[1][0] + x1_sq * (0.1 * 0.5)  # + tau k3 x1^2: 3 tau k3 -> 2 tau k3
    return PolyMat(rows)


def test_a_planted_wrong_jacobian_stops_with_one_line():
    p = CubicOscillator()
    route = p.sos_route(0.1, OSC_REGION)
    check_route(p, route, 0.1, OSC_REGION)  # the hand route itself is right
    with pytest.raises(ValueError) as err:
        check_route(p, _planted(route, abA=_wrong_A), 0.1, OSC_REGION)
    msg = str(err.value)
    assert "\n" not in msg and "test_cubic_oscillator" in msg and "tau = 0.1" in msg
    # the largest deviation is tau k3 x1^2 = 0.1 * 0.5 * 1.5^2 at |x1| = 1.5
    assert "A[1, 0] is off by 0.112 " in msg and "x = [" in msg


def test_a_planted_wrong_jacobian_stops_synthesis_before_the_programme(monkeypatch):
    @dataclass
    class Wrong(CubicOscillator):
        def sos_route(self, tau, region):
            return _planted(super().sos_route(tau, region), abA=_wrong_A)

    def no_programme(*args, **kwargs):  # pragma: no cover - must not be reached
        raise AssertionError("the programme was built for a wrong route")

    monkeypatch.setattr(dccm, "_attempt", no_programme)
    with pytest.raises(ValueError,
                       match=r"disagrees with the process's own Euler model.*A\[1, 0\]"):
        dccm.synthesise(Wrong(), 0.1, 0.3, {"x": OSC_REGION.tolist()}, SYNTH)


def test_wrong_w_next_and_a_range_that_misses_x_plus_are_stopped():
    p = CubicOscillator()
    route = p.sos_route(0.1, OSC_REGION)
    late = _planted(route, w_next=lambda rp: [rp.w_next[0] + 1e-6])
    with pytest.raises(ValueError, match=r"w_next\[0\] is off by 1e-06"):
        check_route(p, late, 0.1, OSC_REGION)
    # x1+ = x1 + tau x2 reaches 1.6 at the corner (1.5, 1); a range ending at 1.59 misses it
    short = dataclasses.replace(route, w_next_range=np.array([[-1.6, 1.59]]))
    with pytest.raises(ValueError, match=r"w_next_range\[0\] is off by 0.01 .* x = \[1.5, 1\]"):
        check_route(p, short, 0.1, OSC_REGION)


def test_an_approximate_route_needs_its_declared_error():
    _, p, box = _shipped("cstr.yaml")
    route = p.sos_route(0.25, box)
    with pytest.raises(ValueError, match="declares no error bounds"):
        check_route(p, dataclasses.replace(route, A_error=None), 0.25, box)
    # half the declared error is too little: the fit's own error is then caught
    halved = dataclasses.replace(route, A_error=0.5 * route.A_error,
                                 w_next_error=0.5 * route.w_next_error)
    with pytest.raises(ValueError, match="cstr: the SOS route disagrees"):
        check_route(p, halved, 0.25, box)
