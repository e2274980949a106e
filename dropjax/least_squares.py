"""The one damped Gauss-Newton (Levenberg-Marquardt) solver and the one sonde-clustered
sandwich covariance of the measured-data side.

Three fits use them: the loop's shared parameters (`loop.fit`: NumPy, bounded, a
forward-difference Jacobian), the drag law through the replay (`replay.fit`: the Jacobian from
`jax.jacfwd`) and the calibration's CD / CD(alpha) table (`calibrate.optimize`: the Jacobian
from `jax.jacfwd`, plus the target's prior, in log CD). Each hands the solver a `linearize`
(the gradient and Gauss-Newton matrix at a point) and a `trial` (the cost of a candidate); the
solver owns the step, the damping and the bounds. Each fit keeps its own stopping rule (a
tolerance on its own scale: a relative cost decrease, a step in the parameters, a step in
posterior standard deviations) as a `stop` callback, and its own `Damping` (the schedules the
fits had before this module, kept so that every fitted number stays as it was).

Why our own and not optimistix (measured for issue 24 on the replay fit of 5 synthetic sondes,
2 shared CPU cores: optimistix 0.1.0's LevenbergMarquardt took 21 steps and 34 s on its first
call where this took 4 iterations, 8 evaluations and 22 s, to the same values within 1e-10):
the loop's residual is NumPy with state (its effects' projections and per-sonde solves change
with the candidate model), so it cannot be traced, and its bounds need an active set that
optimistix's Levenberg-Marquardt does not have; the replay and table fits are 1-2 parameters
(or 31 table knots) over 10^4-10^5 residuals, where one jitted Jacobian per iteration is the
whole cost and a host loop of a few iterations adds nothing measurable.

The covariance: with residual rows r_i, Jacobian rows J_i and clusters s (a sonde's samples:
the residuals along one fall are correlated, the sondes are not),

    cov = B (sum_s J_s' r_s r_s' J_s) B  G / max(G - dof, 1),    B = (J'J)^+,

over the G clusters (`clustered_covariance`).
"""
from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np

__all__ = ["Damping", "LMResult", "clustered_covariance", "fit_residual", "forward_jacobian",
           "levenberg_marquardt"]


@dataclasses.dataclass(frozen=True)
class Damping:
    """The damping schedule of `levenberg_marquardt`: mu starts at `mu0`, is multiplied by
    `up` after a rejected step (or a singular system) and divided by `down` (not below
    `mu_min`) after an accepted one. An iteration tries steps while mu <= `mu_max` and at
    most `max_tries` times (None: no limit); a step is accepted when its cost is finite and
    lower (`accept_equal`: or equal). The damping matrix is diag(H) (Marquardt's scaling),
    floored at 1e-12 x its largest entry, or, with `additive_floor`, diag(H) + that."""

    mu0: float = 1e-3
    up: float = 5.0
    down: float = 5.0
    mu_min: float = 1e-12
    mu_max: float = 1e10
    max_tries: int | None = None
    accept_equal: bool = False
    additive_floor: float | None = None


@dataclasses.dataclass
class LMResult:
    """`x`, its cost `value`; `iterations` started; `reason`: 'stop' (the caller's rule),
    'no_decrease' (no accepted step in an iteration), 'bounds' (every parameter held on a
    bound), 'nonfinite' (a non-finite gradient or matrix at `x`) or 'max_iter'; `step` the
    last step tried (accepted or not; None before any), `accepted` whether it was."""

    x: np.ndarray
    value: float
    iterations: int
    reason: str
    step: np.ndarray | None
    accepted: bool


def _damping_matrix(H: np.ndarray, additive_floor: float | None) -> np.ndarray:
    d = np.diag(H)
    if additive_floor is not None:
        return np.diag(d + additive_floor)
    return np.diag(np.maximum(d, 1e-12 * max(float(d.max()) if d.size else 0.0, 1e-300)))


def _free(x, g, lo, hi) -> np.ndarray:
    """An active set: a parameter on a bound whose descent direction points outwards is
    held."""
    if lo is None:
        return np.ones(x.size, bool)
    return ~(((x <= lo) & (g > 0)) | ((x >= hi) & (g < 0)))


def levenberg_marquardt(linearize: Callable, trial: Callable, x0, value0: float, *,
                        damping: Damping = Damping(), max_iter: int = 100, lo=None, hi=None,
                        stop: Callable | None = None) -> LMResult:
    """Minimise a cost by damped Gauss-Newton steps (H + mu D) step = -g.

    **Arguments:**

    - `linearize(x) -> (value, g, H)`: at `x`, the cost (None: keep the trial's value that
      accepted `x`), its gradient and Gauss-Newton matrix (for a sum of squares r'r:
      g = J'r, H = J'J, with a factor common to both).
    - `trial(x) -> value`: the cost at a candidate (it may set the caller's state).
    - `x0`, `value0`: the start and its cost.
    - `damping`: `Damping`; `max_iter`: iterations.
    - `lo`, `hi`: bounds (None: none): steps are clipped to them and a parameter on a bound
      whose descent direction points outwards is held (an active set).
    - `stop(it, x, value, x_new, value_new, step, H) -> bool`: after an accepted step of
      iteration `it` from (x, value) to (x_new, value_new); True ends the fit at x_new.

    **Returns:** `LMResult`.
    """
    x = np.asarray(x0, float)
    lo_a = None if lo is None else np.asarray(lo, float)
    hi_a = None if hi is None else np.asarray(hi, float)
    value, mu, step, accepted = float(value0), damping.mu0, None, False
    for it in range(max_iter):
        v, g, H = linearize(x)
        if v is not None:
            value = float(v)
        g, H = np.asarray(g, float), np.asarray(H, float)
        if not (np.all(np.isfinite(g)) and np.all(np.isfinite(H))):
            return LMResult(x, value, it + 1, "nonfinite", step, False)
        free = _free(x, g, lo_a, hi_a)
        if not free.any():
            return LMResult(x, value, it + 1, "bounds", step, False)
        Hf = H[np.ix_(free, free)]
        D = _damping_matrix(Hf, damping.additive_floor)
        accepted, tries = False, 0
        while mu <= damping.mu_max and (damping.max_tries is None or tries < damping.max_tries):
            tries += 1
            try:
                sf = np.linalg.solve(Hf + mu * D, -g[free])
            except np.linalg.LinAlgError:
                mu *= damping.up
                continue
            step = np.zeros(x.size)
            step[free] = sf
            xn = x + step if lo_a is None else np.clip(x + step, lo_a, hi_a)
            vn = float(trial(xn))
            if np.isfinite(vn) and (vn < value or (damping.accept_equal and vn <= value)):
                accepted = True
                mu = max(mu / damping.down, damping.mu_min)
                break
            mu *= damping.up
        if not accepted:
            return LMResult(x, value, it + 1, "no_decrease", step, False)
        done = stop is not None and stop(it, x, value, xn, vn, step, H)
        x, value = xn, vn
        if done:
            return LMResult(x, value, it + 1, "stop", step, True)
    return LMResult(x, value, max_iter, "max_iter", step, accepted)


def fit_residual(fun, x0, lo=None, hi=None, *, damping: Damping = Damping(),
                 max_iter: int = 100, rtol: float = 1e-8, xtol: float = 1e-10):
    """`levenberg_marquardt` on a NumPy residual `fun` with a forward-difference Jacobian: a
    few parameters over many residuals (the loop's shared fit, the replay's closed-form check).

    **Arguments:**

    - `fun`: `x -> residual vector` (it may set state: it is called at the result last).
    - `x0`, `lo`, `hi`: start and bounds (None: none; steps are clipped to them and a
      parameter on a bound whose descent direction points outwards is held).
    - `damping`, `max_iter`; `rtol`, `xtol`: stop when an accepted step lowers the cost by
      less than `rtol` (relative) or moves no parameter by `xtol`, or when no step lowers it.

    **Returns:** `(x, cost, J)`, cost the sum of squared residuals and J the Jacobian of the
    last linearization (at `x` unless the last step was accepted). SciPy's bounded
    ``least_squares`` costs several times more in the loop: its per-iteration work on the
    tall Jacobian dominates when there are 1-5 parameters and 10^4-10^5 residuals.
    """
    x = np.asarray(x0, float) if lo is None else np.clip(np.asarray(x0, float), lo, hi)
    cur = {"r": fun(x), "J": None}
    pending = {}

    def trial(xn):
        pending["r"] = fun(xn)
        return float(pending["r"] @ pending["r"])

    def linearize(xx):
        cur["J"] = J = forward_jacobian(fun, xx, cur["r"], hi)
        return None, J.T @ cur["r"], J.T @ J

    def stop(it, xx, value, xn, vn, step, H):
        cur["r"] = pending["r"]   # the accepted trial's residual is the new point's
        rel = (value - vn) / max(value, 1e-300)
        return rel < rtol or np.max(np.abs(step)) < xtol

    res = levenberg_marquardt(linearize, trial, x, float(cur["r"] @ cur["r"]), damping=damping,
                              max_iter=max_iter, lo=lo, hi=hi, stop=stop)
    fun(res.x)  # leave the caller's state at x
    return res.x, res.value, cur["J"]


def forward_jacobian(fun, x, r, hi=None) -> np.ndarray:
    """Forward-difference Jacobian of `fun` at `x` (`r` = fun(x)), steps 1e-6 max(1, |x_j|),
    taken backwards where a step would cross the upper bound `hi`."""
    J = np.empty((r.size, x.size))
    for j in range(x.size):
        h = 1e-6 * max(1.0, abs(x[j]))
        xj = x.copy()
        if hi is not None and xj[j] + h > hi[j]:
            h = -h
        xj[j] += h
        J[:, j] = (fun(xj) - r) / h
    return J


def clustered_covariance(J, r, clusters, dof: int = 1, bread_jacobian=None) -> np.ndarray:
    """The sonde-clustered sandwich covariance of least-squares parameters (module docstring).

    **Arguments:**

    - `J` (N, p), `r` (N,): the Jacobian and residuals of the data rows (the scores' rows; a
      row whose residual is not finite is left out).
    - `clusters`: one array of row indices per cluster (a sonde).
    - `dof`: the small-sample correction G / (G - dof) over the G clusters (1: the clusters'
      mean score is estimated; p: the fit's p parameters too).
    - `bread_jacobian`: the Jacobian whose J'J is the bread, when it has more rows than the
      data (a ridge's); default `J`.

    **Returns:** (p, p) covariance.
    """
    J = np.asarray(J, float)
    r = np.asarray(r, float)
    Jb = J if bread_jacobian is None else np.asarray(bread_jacobian, float)
    bread = np.linalg.pinv(Jb.T @ Jb)
    p = J.shape[1]
    meat = np.zeros((p, p))
    n_clusters = 0
    for idx in clusters:
        idx = np.asarray(idx)
        ok = idx[np.isfinite(r[idx])]
        g = J[ok].T @ r[ok]
        meat += np.outer(g, g)
        n_clusters += 1
    return bread @ meat @ bread * (n_clusters / max(n_clusters - dof, 1))
