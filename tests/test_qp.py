"""The dense QP helper (daqp) of the inner and outer loops."""

import numpy as np

from vehicle import qp


def _problem(n=6, seed=0):
    rng = np.random.default_rng(seed)
    g = rng.normal(size=(n, n))
    hess = g.T @ g + np.eye(n)
    f = rng.normal(size=n) * 5.0
    rows = np.tril(np.ones((n, n)))            # cumulative sums, like the nu box
    upper = np.concatenate([np.full(n, 0.5), np.full(n, 1.0)])
    return hess, f, rows, upper, -upper, np.zeros(2 * n, dtype=np.int32)


def test_bounds_hold_and_kkt_is_met():
    hess, f, rows, upper, lower, sense = _problem()
    x, solved, lam = qp.solve(hess, f, rows, upper, lower, sense)
    assert solved
    n = len(x)
    assert np.all(np.abs(x) <= 0.5 + 1e-9) and np.all(np.abs(rows @ x) <= 1.0 + 1e-9)
    # Stationarity: H x + f + [I; A]' lam = 0 (daqp's sign convention: lam of both bounds).
    np.testing.assert_allclose(hess @ x + f + lam[:n] + rows.T @ lam[n:], 0.0, atol=1e-8)


def test_a_non_contiguous_view_solves_the_same_problem():
    # daqp alone misreads a strided view (it reported such a problem non-convex).
    hess, f, rows, upper, lower, sense = _problem()
    big = np.zeros((12, 12))
    big[::2, ::2] = hess
    view = big[::2, ::2]
    assert not view.flags.c_contiguous
    x_view, solved, _ = qp.solve(view, f, rows, upper, lower, sense)
    x, _, _ = qp.solve(hess, f, rows, upper, lower, sense)
    assert solved
    np.testing.assert_array_equal(x_view, x)
