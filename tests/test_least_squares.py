"""The one Levenberg-Marquardt and the one clustered covariance (dropjax.least_squares), and the
one Find1/Find2 (dropjax.windfinding)."""
import numpy as np
import pytest

from dropjax import windfinding
from dropjax.least_squares import Damping, clustered_covariance, fit_residual, levenberg_marquardt


def _exp_problem(seed=0):
    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, 4.0, 200)
    y = 2.5 * np.exp(-0.7 * t) + 0.01 * rng.standard_normal(t.size)
    return t, y


def test_fit_residual_reaches_the_least_squares_point():
    """An exponential decay fitted from a poor start reaches the least-squares point: the
    gradient J'r vanishes there (checked against a central-difference J; to the bias of the
    forward-difference Jacobian the fit steps with, ~1e-6 of |J| |r|)."""
    t, y = _exp_problem()
    def fun(x):
        return x[0] * np.exp(-x[1] * t) - y
    x, cost, _ = fit_residual(fun, np.array([1.0, 0.1]), rtol=1e-15, xtol=1e-13, max_iter=200)
    h = 1e-7
    J = np.stack([(fun(x + h * e) - fun(x - h * e)) / (2 * h) for e in np.eye(2)], axis=1)
    r = fun(x)
    assert np.max(np.abs(J.T @ r)) < 1e-6 * np.linalg.norm(J) * np.linalg.norm(r)
    assert cost == pytest.approx(float(r @ r), rel=1e-12)
    assert x == pytest.approx([2.5, 0.7], rel=2e-2)


def test_bounds_hold_a_parameter_whose_descent_points_outwards():
    t, y = _exp_problem()
    def fun(x):
        return x[0] * np.exp(-x[1] * t) - y
    x, _, _ = fit_residual(fun, np.array([1.0, 0.1]), np.array([0.0, 0.0]),
                           np.array([10.0, 0.5]))
    assert x[1] == pytest.approx(0.5)          # the unbounded optimum (0.7) is outside


def test_the_callers_stop_rule_and_damping_schedule_are_used():
    """A quadratic: one undamped Gauss-Newton step is exact, so the stop rule sees the
    minimum after the first accepted step."""
    A = np.array([[3.0, 1.0], [1.0, 2.0]])
    b = np.array([1.0, -1.0])
    def cost(x):
        return float(x @ A @ x - 2 * b @ x)
    seen = []

    def stop(it, x, value, xn, vn, step, H):
        seen.append(it)
        return np.max(np.abs(step)) < 1e-12

    res = levenberg_marquardt(lambda x: (cost(x), A @ x - b, A), cost, np.zeros(2), 0.0,
                              damping=Damping(mu0=1e-14), max_iter=20, stop=stop)
    assert res.reason == "stop"
    assert res.x == pytest.approx(np.linalg.solve(A, b), rel=1e-9)
    assert seen[0] == 0


def test_clustered_covariance_is_the_sandwich_with_the_small_sample_factor():
    rng = np.random.default_rng(3)
    J = rng.standard_normal((60, 2))
    r = rng.standard_normal(60)
    clusters = [np.arange(k, k + 10) for k in range(0, 60, 10)]
    B = np.linalg.inv(J.T @ J)
    scores = np.stack([J[c].T @ r[c] for c in clusters])
    want = B @ scores.T @ scores @ B * 6 / (6 - 2)
    assert clustered_covariance(J, r, clusters, dof=2) == pytest.approx(want, rel=1e-12)
    r_nan = r.copy()
    r_nan[0] = np.nan                           # a non-finite residual leaves its score
    got = clustered_covariance(J, r_nan, clusters, dof=2)
    assert np.all(np.isfinite(got))


def test_find2_takes_w_and_the_gravity_floor_as_arguments():
    vel, acc, vz = np.array([5.0]), np.array([0.2]), np.array([-10.0])
    az = np.array([-9.7])                      # z'' + g = 0.1: below the 5 % floor of g
    exact = windfinding.find2(vel, acc, vz, az, 9.8)
    floored = windfinding.find2(vel, acc, vz, az, 9.8, w=0.0, g_eff_min=0.05)
    assert exact == pytest.approx(vel + acc * 10.0 / 0.1)
    assert floored == pytest.approx(vel + acc * 10.0 / (0.05 * 9.8))
    with_w = windfinding.find2(vel, acc, vz, np.array([0.0]), 9.8, w=1.0)
    assert with_w == pytest.approx(vel + acc * 11.0 / 9.8)
    assert windfinding.find1(vel, acc, vz, 9.8) == pytest.approx(vel - acc * vz / 9.8)
