"""The held-out fit without a fold (identify.explain.search.solve_downdated):
a column the training folds do not hold is held at zero for that fold, not
solved from the rounding of the downdated normal equations."""

import numpy as np

from identify.explain.search import DOWNDATE_FLOOR, solve_downdated, solve_normal


def _problem(seed=0, n=4000):
    rng = np.random.default_rng(seed)
    X = rng.normal(size=(n, 3))
    X[: n // 2, 2] = 0.0          # column 2 lives only in the second half
    X[n // 2:, 2] *= 1e-3
    theta = np.array([1.0, -2.0, 0.5])
    y = X @ theta + 0.01 * rng.normal(size=n)
    return X, y, theta


def test_a_column_only_the_held_out_fold_holds_is_held_at_zero():
    X, y, theta = _problem()
    te = np.arange(len(y)) >= len(y) // 2           # the fold that holds column 2
    A, b = X.T @ X, X.T @ y
    th = solve_downdated(A, b, X[te].T @ X[te], X[te].T @ y[te])
    assert th[2] == 0.0
    np.testing.assert_allclose(th[:2], theta[:2], rtol=2e-3)
    # the prediction of the held-out fold stays of the data's size
    r = y[te] - X[te] @ th
    assert np.std(r) < 0.02


def test_a_column_both_parts_hold_is_solved_as_before():
    X, y, theta = _problem()
    te = np.arange(len(y)) % 8 == 3
    A, b = X.T @ X, X.T @ y
    At, bt = X[te].T @ X[te], X[te].T @ y[te]
    np.testing.assert_array_equal(solve_downdated(A, b, At, bt), solve_normal(A - At, b - bt))
    np.testing.assert_allclose(solve_downdated(A, b, At, bt)[:2], theta[:2], rtol=2e-3)


def test_the_floor_is_a_share_of_the_column_energy():
    X, y, _ = _problem()
    A, b = X.T @ X, X.T @ y
    below = np.diag([0.0, 0.0, (1 - 0.5 * DOWNDATE_FLOOR) * A[2, 2]])
    assert solve_downdated(A, b, below, np.zeros(3))[2] == 0.0
    above = np.diag([0.0, 0.0, (1 - 2.0 * DOWNDATE_FLOOR) * A[2, 2]])
    assert solve_downdated(A, b, above, np.zeros(3))[2] != 0.0


def test_several_right_hand_sides():
    X, y, _ = _problem()
    te = np.arange(len(y)) >= len(y) // 2
    Y = np.column_stack([y, 2 * y])
    A, B = X.T @ X, X.T @ Y
    th = solve_downdated(A, B, X[te].T @ X[te], X[te].T @ Y[te])
    assert th.shape == (3, 2) and np.all(th[2] == 0.0)
    np.testing.assert_allclose(th[:, 1], 2 * th[:, 0])
