"""The algebraic force loop (casmm.engine.force_loop) on force laws with known fixed points.

``Lambda(x) = max(0, c - K x)`` is the engine's wall in contact (steep: K = K_lambda-like) and
separated (0): its fixed point is ``c / (1 + K)``. With a saturation piece (the torque limit, the
cascade's clipping) the fixed point lies on the flat piece. Every answer must hold to the solver
tolerance ``FORCE_TOL_ABS + FORCE_TOL_REL * Lambda(0)``, the tolerance the loop promises.
"""

import numpy as np
import pytest

import casmm.engine.force_loop as force_loop
from casmm.engine.force_loop import (FORCE_TOL_ABS, FORCE_TOL_REL, MAX_EVALUATIONS_SEARCH, AffineInForce,
                                     solve_force_loop)


def _wall(c, K, sat=np.inf):
    calls = []

    def lam(x):
        calls.append(x)
        return min(sat, max(0.0, c - K * x))
    return lam, calls


def _tol(c):
    return FORCE_TOL_ABS + FORCE_TOL_REL * c


@pytest.fixture
def brent_calls(monkeypatch):
    """Count the fallbacks to Brent's method."""
    calls = []

    def counted(*args, **kw):
        calls.append(args)
        return brentq(*args, **kw)
    brentq = force_loop.brentq
    monkeypatch.setattr(force_loop, "brentq", counted)
    return calls


@pytest.mark.parametrize("c,K,guess", [(5.0, 12250.0, 0.0), (5.0, 12250.0, 4e-4), (0.5, 1.0, 0.3),
                                       (30.0, 12250.0, 1e-3), (1e-3, 50.0, 0.0)])
def test_fixed_point_of_a_pushed_wall(c, K, guess, brent_calls):
    """Closed form c / (1 + K), a handful of evaluations (Newton on the active piece, no Brent)."""
    lam, calls = _wall(c, K)
    x, n = solve_force_loop(lam, guess)
    assert not brent_calls
    assert abs(x - lam(x)) <= _tol(c)
    assert x == pytest.approx(c / (1 + K), rel=1e-6, abs=2 * _tol(c))
    assert n == len(calls) - 1 and n <= 10


def test_guess_in_the_separated_region_searches_back_into_contact():
    """From a guess where the tip is pulled off (Lambda = 0) the search steps back towards 0."""
    lam, calls = _wall(5.0, 12250.0)
    x, n = solve_force_loop(lam, 2.0)
    assert abs(x - lam(x)) <= _tol(5.0) and n > 4
    assert calls[1] == 2.0 and calls[2] < calls[1]          # the guess, then the step back


def test_no_push_at_zero_force_is_zero_after_one_evaluation():
    lam, _ = _wall(-1.0, 10.0)
    assert solve_force_loop(lam, 0.3) == (0.0, 1)


def test_fixed_point_on_a_saturated_piece():
    """The torque saturates: Lambda is flat at 0.03 N up to x = (c - 0.03)/K = 0.0497, beyond
    0.03, so the root is 0.03 (on the flat piece, slope 1 of x - Lambda)."""
    lam, _ = _wall(5.0, 100.0, sat=0.03)
    x, n = solve_force_loop(lam, 0.0)
    assert x == pytest.approx(0.03, abs=_tol(5.0)) and abs(x - lam(x)) <= _tol(5.0)


def test_an_increasing_force_law_has_no_bracket():
    """Lambda increasing (more measured force, more push: not the wall): no sign change of
    x - Lambda(x) in [0, Lambda(0)], so the solver says so instead of returning a wrong force."""
    x, n = solve_force_loop(lambda x: 1.0 + 2.0 * x, 0.5)
    assert x is None and n >= 3


def test_smooth_force_law_falls_back_to_brent(brent_calls):
    """A curved law where 4 Newton steps do not reach the tolerance: Brent's method does."""
    def lam(x):
        return 10.0 * np.exp(-50.0 * x)
    x, n = solve_force_loop(lam, 0.05)
    assert len(brent_calls) == 1 and abs(x - lam(x)) <= _tol(10.0)


def test_search_is_bounded():
    """A law that is 0 everywhere except at x = 0 keeps the search from finding contact: it stops
    after MAX_EVALUATIONS_SEARCH evaluations, then still returns a bracketed root."""
    x, n = solve_force_loop(lambda x: 1.0 if x == 0.0 else 0.0, 0.5)
    assert n >= MAX_EVALUATIONS_SEARCH and 0.0 <= x <= 1.0


def test_affine_in_force():
    split = AffineInForce(np.array([1.0, 2.0]), np.array([3.0, -2.0]), np.array([0.5]), np.array([1.5]))
    tau, xcd = split.at(0.25)
    assert np.array_equal(tau, [1.5, 1.0]) and np.array_equal(xcd, [0.75])
    const = AffineInForce.constant(np.array([4.0]), np.array([-1.0]))
    assert np.array_equal(const.at(7.0)[0], [4.0]) and np.array_equal(const.at(7.0)[1], [-1.0])
