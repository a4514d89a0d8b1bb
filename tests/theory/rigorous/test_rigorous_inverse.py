"""Verified inverse of JJ' as hints inside the graphs (casmm/theory/rigorous/inverse.py): the enclosure
contains the true inverses and refuses a box with a singular matrix, the named nodes are the graph's
inverse and determinant, the hinted graph equals the original, and bounds stay above samples."""

from __future__ import annotations

import math

import numpy as np
import pytest
from flint import arb

from casmm.control.gains import Gains
from casmm.scenario import Scenario
from casmm.theory.error_model import gain_inputs
from casmm.theory.region import ConfigurationRegion
from casmm.theory.rigorous.constants import (
    _entries,
    _point_value,
    _quantity,
    prove_constants,
    region_functions,
)
from casmm.theory.rigorous.intervals import IntervalFunction, ball, ball_bounds
from casmm.theory.rigorous.inverse import verified_inverse
from casmm.theory.runs import run_for_region


def _balls(A, r):
    n = A.shape[0]
    return [arb(float(A[i, j]), float(r[i, j])) for j in range(n) for i in range(n)]


def _inside(x: float, b: arb) -> bool:
    lo, hi = ball_bounds(b)
    return lo <= x <= hi


def test_verified_inverse_contains_the_inverse_of_every_sampled_matrix():
    rng = np.random.default_rng(7)
    for trial in range(20):
        n = 3
        A0 = rng.normal(size=(n, n)) + 3 * np.eye(n)
        r = np.abs(rng.normal(size=(n, n))) * 10 ** rng.uniform(-6, -2)
        enc = verified_inverse(_balls(A0, r))
        assert enc.proved and enc.beta < 1
        for _ in range(20):
            A = A0 + rng.uniform(-1, 1, (n, n)) * r
            Ai = np.linalg.inv(A)
            assert all(_inside(Ai[k % n, k // n], w) for k, w in enumerate(enc.W))
            assert _inside(np.linalg.det(A), enc.det)
    # tight for a point matrix
    enc = verified_inverse(_balls(A0, np.zeros((3, 3))))
    assert max(float(w.rad()) for w in enc.W) < 1e-12 * np.abs(np.linalg.inv(A0)).max()


def test_verified_inverse_refuses_a_box_that_contains_a_singular_matrix():
    rng = np.random.default_rng(8)
    for _ in range(10):
        U = np.linalg.qr(rng.normal(size=(3, 3)))[0]
        S = U @ np.diag([2.0, 1.0, 0.0]) @ U.T                 # singular
        enc = verified_inverse(_balls(S + 1e-3 * U[:, [2]] @ U[:, [2]].T, np.full((3, 3), 2e-3)))
        assert not enc.proved and enc.W is None and enc.beta >= 1
    assert not verified_inverse([arb("nan")] + [arb(1)] * 3).proved


@pytest.fixture(scope="module")
def paper():
    sc = Scenario.paper(1)
    g, p, s = gain_inputs(Gains.paper(), None, sc)
    return sc, region_functions(sc), (g, p, s), (g.tolist(), p.tolist(), s.tolist())


@pytest.mark.parametrize("name", ["M", "Nd", "L"])
def test_named_nodes_are_the_inverse_and_the_determinant_and_the_graph_is_unchanged(paper, name):
    _, rf, fx, fl = paper
    f, _, nodes, jnodes = rf.inverse_nodes(name)
    assert nodes is not None and nodes.merged and jnodes is not None and len(nodes.entries) == 9
    F = IntervalFunction(f)
    rng = np.random.default_rng(3)
    for _ in range(5):
        x = np.array([rng.uniform(0, 12), rng.uniform(-3, 3), rng.uniform(-2, 2), rng.uniform(-1.2, 0.38)])
        A = np.asarray(rf.aux["JJt"](x, *fx)).reshape(3, 3, order="F")
        Ai, dA = np.linalg.inv(A), np.linalg.det(A)
        vals = F.node_values(x.tolist(), *fl, nodes=[nodes.det] + [w for w, _, _ in nodes.entries])
        assert math.isclose(float(vals[nodes.det].mid()), dA, rel_tol=1e-9)
        assert math.isclose(float(rf.aux["det_JJt"](x, *fx)), dA, rel_tol=1e-9)       # Cauchy-Binet
        for w, k, sign in nodes.entries:
            assert math.isclose(sign * float(vals[w].mid()), Ai[k % 3, k // 3], rel_tol=1e-8,
                                abs_tol=1e-10 * np.abs(Ai).max())
        # the hinted Function's output 0 is the original Function (same graph, extra output only)
        ref = np.asarray(rf.fn[name](x, *fx)).ravel(order="F")
        out = np.asarray(f(x, *fx)[0]).ravel(order="F")
        assert np.allclose(out, ref, rtol=1e-11, atol=1e-11 * np.abs(ref).max())


def test_hints_close_a_box_the_plain_graph_cannot_and_contain_samples(paper):
    _, rf, fx, fl = paper
    c, w = np.array([1.0, 0.5, 0.3, -0.4]), 1e-2
    xb = [ball(1.0, 1.01)] + [ball(v - w, v + w) for v in c[1:]]
    plain = IntervalFunction(rf.fn["M"])(xb, *fl)[0]
    assert not all(v.is_finite() for v in plain)                   # measured: a determinant ball containing 0
    h = rf.box_hints(xb, fl)
    assert h["det"].is_finite() and h["det"] > 0
    vals = _entries(rf, "M", xb, fl, ("natural", "mean_value", "affine"), h)
    m_hi = _quantity("m_hi", vals)
    rng = np.random.default_rng(4)
    top = 0.0
    for _ in range(40):
        x = np.r_[rng.uniform(1.0, 1.01), c[1:] + rng.uniform(-w, w, 3)]
        v = np.asarray(rf.fn["M"](x, *fx)).ravel(order="F")
        assert all(_inside(a, b) for a, b in zip(v, vals))
        top = max(top, _point_value("m_hi", v))
    assert top <= m_hi < 1.3 * top                                  # measured 17.6 against 15.8
    # a smaller box: the verified inverse itself is proved and the hinted bound is not worse than the plain one
    w = 1e-3
    xb = [ball(1.0, 1.001)] + [ball(v - w, v + w) for v in c[1:]]
    h = rf.box_hints(xb, fl)
    assert h["proved"] and h["beta"] < 1
    hinted = _quantity("Nd", _entries(rf, "Nd", xb, fl, ("natural",), h))
    f, _ = rf.interval("Nd")
    plain = _quantity("Nd", f(xb, *fl)[0])
    assert hinted <= plain


def test_subbox_hints_cover_the_box(paper):
    """The union over sub-boxes encloses every sampled inverse and determinant of the big box."""
    _, rf, fx, fl = paper
    c, w = np.array([1.0, 0.5, 0.3, -0.4]), 1.5e-2
    xb = [ball(1.0, 1.01)] + [ball(v - w, v + w) for v in c[1:]]
    h1 = rf.box_hints(xb, fl)                                       # beta ~ 2 on the box itself (measured)
    h = rf.box_hints(xb, fl, max_boxes=64, scale=(5.0, 1, 1, 1))
    assert not h1["proved"] and h["proved"] and h["pieces"] > 1
    rng = np.random.default_rng(6)
    for _ in range(30):
        x = np.r_[rng.uniform(1.0, 1.01), c[1:] + rng.uniform(-w, w, 3)]
        A = np.asarray(rf.aux["JJt"](x, *fx)).reshape(3, 3, order="F")
        Ai = np.linalg.inv(A)
        assert _inside(np.linalg.det(A), h["det"])
        assert all(_inside(Ai[k % 3, k // 3], h[("W", k)]) for k in range(9))


@pytest.fixture(scope="module")
def default_region():
    sc = Scenario.paper(1)
    run, _ = run_for_region(Gains.paper(), sc, None)
    return sc, ConfigurationRegion.from_result(run, scenario=sc)


def test_default_region_window_is_bounded_within_a_small_budget_and_above_samples(default_region, paper):
    """One time window of the gain study's default region (delta = 0.1 rad, theta_2 over its whole range):
    without the hints N_d is inf within 200 boxes (measured: a determinant ball containing 0); with them it
    is finite (measured 2.7e7 against the point value 53: finite, not tight) and above every sample."""
    sc, reg = default_region
    _, rf, fx, _ = paper
    window = (1.0, 1.01)
    pc = prove_constants(Gains.paper(), sc, reg, names=["Nd"], t_range=window, budget=200, rel_tol=0.02,
                         forms=("natural", "mean_value"))
    b = pc.bounds["Nd"]
    assert math.isfinite(b.upper) and b.lower <= b.upper
    rng = np.random.default_rng(9)
    lo2, hi2 = reg.theta2_range
    for _ in range(50):
        t = rng.uniform(*window)
        ctr = reg.center([t])[:, 0]
        x = [t, ctr[2] + rng.uniform(-reg.delta, reg.delta), ctr[3] + rng.uniform(-reg.delta, reg.delta),
             rng.uniform(lo2, hi2)]
        assert np.linalg.norm(np.asarray(rf.fn["Nd"](x, *fx))) <= b.upper


def test_affine_inverse_forms_contain_the_inverse_at_each_point_of_the_box(paper):
    """The first-order forms of W: at the noise values of a sampled point, W(x) is within the remainder."""
    _, rf, fx, fl = paper
    c, w = np.array([1.0, 0.5, 0.3, -0.4]), 2e-3
    lo, hi = np.r_[1.0, c[1:] - w], np.r_[1.002, c[1:] + w]
    xb = [ball(a, b) for a, b in zip(lo, hi)]
    h = rf.box_hints(xb, fl)
    forms = [h[("Wf", k)] for k in range(9)]
    rng = np.random.default_rng(12)
    for _ in range(30):
        x = rng.uniform(lo, hi)
        eps = (x - 0.5 * (lo + hi)) / (0.5 * (hi - lo))          # one noise symbol per box input, in order
        Ai = np.linalg.inv(np.asarray(rf.aux["JJt"](x, *fx)).reshape(3, 3, order="F"))
        for k, f in enumerate(forms):
            assert abs(Ai[k % 3, k // 3] - (f.c + f.a @ eps)) <= f.e * (1 + 1e-9) + 1e-12
    # the ball hints are met with the forms' ranges: no wider than them
    assert all(float(h[("W", k)].rad()) <= forms[k].radius() * (1 + 1e-6) for k in range(9))
