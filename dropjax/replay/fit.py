"""The drag law fitted through the replay: `jax.grad` through every sonde's whole fall.

Parameters: theta = (ln cd_scale, beta), optionally plus a per-sonde ln q_s on CD (with a
Gaussian prior of width `sonde_sd` pulling it to 0). The loss compares, at every saved sample k
of the simulated fall of sonde s, the simulated vz with the MEASURED vz at the simulated
height (the measured fall-speed profile, interpolated in height; the samples are 0.5 s apart, as
the measurements), weighting each sonde equally:

    L(theta) = (1 / S) sum_s (1 / N_s) sum_k m_sk (vz_meas_s(z_sk) - vz_sk)^2 + prior,

with m_sk masking samples after landing or outside the measured span. Minimised by
the project's one Levenberg-Marquardt (`dropjax.least_squares`) on the Jacobian from
`jax.jacfwd` (`method='gauss_newton'`, the default: two
parameters, two tangents, converged in a handful of forward passes) or by SciPy's L-BFGS-B with
the exact gradient from `jax.value_and_grad` (`method='lbfgs'`, reverse mode with
`jax.checkpoint` per saved sample: the choice with per-sonde factors, n + 2 parameters). The
loss is only piecewise smooth (the measured profile is piecewise linear in height, the landing
mask switches), so a line search may stop early at the 1e-6 level; the fit stops when a step
changes the parameters by less than `tol`. The covariance of (cd_scale, beta) is the sandwich
clustered by sonde (the
residuals within a fall are strongly correlated - air motion, model error - so the samples are
not independent; the sondes are), from the per-sonde Jacobians (`jax.jacfwd`).
"""
from __future__ import annotations

import dataclasses
import logging
import time

import jax
import jax.numpy as jnp
import numpy as np

from .. import fall as fall_mod
from ..least_squares import Damping, clustered_covariance, levenberg_marquardt
from .batch import ReplayBatch, fly

__all__ = ["MeasuredProfiles", "measured_profiles", "replay_residuals", "replay_loss",
           "fit_drag_law", "DragLawFit"]

log = logging.getLogger("dropjax.replay")


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class MeasuredProfiles:
    """The measured free-fall samples of each sonde, padded to one length: heights `z` and
    vertical velocities `vz` (n, M), `mask` (n, M) 1 for a real sample, 0 for padding."""

    z: jax.Array
    vz: jax.Array
    mask: jax.Array


def measured_profiles(batch: ReplayBatch) -> MeasuredProfiles:
    """Each sonde's measured (z, vz) samples, padded with masked copies of the last one."""
    m = max(f.z.size for f in batch.falls)
    Z = np.empty((batch.n, m))
    V = np.empty((batch.n, m))
    M = np.zeros((batch.n, m))
    for i, f in enumerate(batch.falls):
        k = f.z.size
        Z[i, :k], V[i, :k], M[i, :k] = f.z, f.vz, 1.0
        Z[i, k:], V[i, k:] = f.z[-1], f.vz[-1]
    dt = batch.params.mass.dtype
    return MeasuredProfiles(z=jnp.asarray(Z, dt), vz=jnp.asarray(V, dt), mask=jnp.asarray(M, dt))


def _law(theta, log_q, batch: ReplayBatch, re_ref: float, reynolds: bool):
    n = batch.n
    scale = jnp.exp(theta[0] + log_q)
    beta = jnp.broadcast_to(theta[1], (n,)) if reynolds else jnp.zeros(n, theta.dtype)
    return fall_mod.DragLaw(cd_scale=scale, beta=beta,
                            re_ref=jnp.full(n, re_ref, theta.dtype), reynolds=reynolds)


def _sim_at_heights(z_sim, vz_sim, zq):
    """Simulated vz at heights zq: the simulated heights fall with time (and stay at the last
    value after landing), so -z is non-decreasing and `jnp.interp` applies; its zero-width
    intervals (after landing) have finite gradients. Heights below the last simulated one
    get the landing value (those samples are masked by the caller)."""
    return jnp.interp(-zq, -z_sim, vz_sim)


def replay_residuals(theta, log_q, batch: ReplayBatch, meas: MeasuredProfiles, *,
                     re_ref: float = fall_mod.RE_REF, reynolds: bool = True,
                     checkpoint: bool = True):
    """`(r, m)`: residuals vz_meas - vz_sim(z_meas) at every measured sample (n, M), the
    simulated fall speed taken at the measured sample's height, and their 0/1 mask (padding,
    and samples below where the simulated sonde got, are 0)."""
    traj = fly(batch, drag=_law(theta, log_q, batch, re_ref, reynolds), checkpoint=checkpoint)
    z = traj.y[..., 2]
    vz = traj.y[..., 5]
    v_sim = jax.vmap(_sim_at_heights)(z, vz, meas.z)
    z_low = jnp.min(z, axis=1, keepdims=True)
    m = meas.mask * (meas.z >= z_low)
    return jnp.where(m > 0, meas.vz - v_sim, 0.0), m


#: Weight of the per-sonde prior, (m/s)^2 per unit of (ln q_s / sonde_sd)^2: about the
#: variance of a sonde's fall-speed residual that is not drag (air motion, noise).
SONDE_PRIOR_VAR = 0.25


def replay_loss(theta, log_q, batch, meas, *, sonde_sd=None, **kw):
    """The loss of the module docstring (a scalar, (m/s)^2); with `sonde_sd` the ridge
    SONDE_PRIOR_VAR mean_s (ln q_s / sonde_sd)^2 on the per-sonde factors."""
    r, m = replay_residuals(theta, log_q, batch, meas, **kw)
    per = jnp.sum(m * r * r, axis=1) / jnp.maximum(jnp.sum(m, axis=1), 1.0)
    out = jnp.mean(per)
    if sonde_sd is not None:
        out = out + SONDE_PRIOR_VAR * jnp.mean((log_q / sonde_sd) ** 2)
    return out


@dataclasses.dataclass
class DragLawFit:
    """Result: `cd_scale`, `beta` with `cov` (2 x 2, sonde-clustered), `se`; `q` per-sonde
    factors on CD (ones when not fitted); `loss_start`, `loss`; `iterations`, `status`;
    `timing_s`."""

    cd_scale: float
    beta: float
    cov: np.ndarray
    q: np.ndarray
    loss_start: float
    loss: float
    iterations: int
    status: str
    re_ref: float
    reynolds: bool
    timing_s: dict

    @property
    def se(self) -> tuple[float, float]:
        d = np.sqrt(np.maximum(np.diag(self.cov), 0.0))
        return float(d[0]), float(d[1])

    def law(self) -> fall_mod.DragLaw:
        return fall_mod.DragLaw.make(self.cd_scale, self.beta, self.re_ref,
                                     reynolds=self.reynolds)

    def as_dict(self) -> dict:
        se = self.se
        return {"cd_scale": self.cd_scale, "beta": self.beta, "re_ref": self.re_ref,
                "se_cd_scale": se[0], "se_beta": se[1], "cov": self.cov.tolist(),
                "per_sonde_q": self.q.tolist(), "loss_start": self.loss_start,
                "loss": self.loss, "iterations": self.iterations, "status": self.status,
                "timing_s": self.timing_s}


def fit_drag_law(batch: ReplayBatch, *, reynolds: bool = True, per_sonde: bool = False,
                 sonde_sd: float = 0.05, re_ref: float = fall_mod.RE_REF,
                 start=(1.0, 0.0), max_iter: int = 60, tol: float = 1e-4,
                 method: str | None = None, progress=None) -> DragLawFit:
    """Fit (cd_scale, beta) [and per-sonde q_s] to the batch's measured falls.

    **Arguments:**
    - `batch`: a `ReplayBatch` (float64 recommended).
    - `reynolds`: fit beta (else only the scale; beta = 0).
    - `per_sonde`: also a factor q_s on each sonde's CD, prior ln q_s ~ N(0, sonde_sd^2).
    - `start`: (cd_scale, beta) to start from; `max_iter`: iterations; `tol`: stop when a step
      moves (ln cd_scale, beta) by less than this. 1e-4 is 1/180 of the SE of ln cd_scale and
      1/600 of beta's on the 22 HALO 2024 RD41 sondes; below it the loss is flat to 1e-9 and
      further steps wander in its round-off (1e-6 took 8 iterations instead of 3 there, the
      same law to 5e-6).
    - `method`: 'gauss_newton' (default without per-sonde factors) or 'lbfgs' (the default
      with them).
    - `progress`: optional callable(iteration, loss, cd_scale, beta).

    **Returns:** `DragLawFit`.
    """
    method = method or ("lbfgs" if per_sonde else "gauss_newton")
    if method not in ("gauss_newton", "lbfgs"):
        raise ValueError(f"method = {method!r}: choose 'gauss_newton' or 'lbfgs'")
    if method == "gauss_newton" and per_sonde:
        raise ValueError("method = 'gauss_newton' fits the shared law only; per-sonde factors "
                         "need method='lbfgs'")
    if method == "gauss_newton":
        return _fit_gauss_newton(batch, reynolds, re_ref, start, max_iter, tol, progress)
    from scipy.optimize import minimize

    t0 = time.perf_counter()
    meas = measured_profiles(batch)
    dt = batch.params.mass.dtype
    n = batch.n
    kw = dict(re_ref=re_ref, reynolds=reynolds)
    sd = sonde_sd if per_sonde else None

    def split(x):
        x = jnp.asarray(x, dt)
        theta = x[:2]
        log_q = x[2:] if per_sonde else jnp.zeros(n, dt)
        return theta, log_q

    vg = jax.jit(jax.value_and_grad(
        lambda x: replay_loss(*split(x), batch, meas, sonde_sd=sd, **kw)))
    x0 = np.concatenate([[np.log(start[0]), start[1] if reynolds else 0.0],
                         np.zeros(n if per_sonde else 0)])
    t_c = time.perf_counter()
    l0, _ = vg(x0)
    t_compile = time.perf_counter() - t_c
    it = {"n": 0}

    def fun(x):
        v, g = vg(x)
        g = np.array(g, dtype=float)  # a writable copy
        if not reynolds:
            g[1] = 0.0
        it["n"] += 1
        return float(v), g

    bounds = [(np.log(0.3), np.log(3.0)), (-1.0, 1.0) if reynolds else (0.0, 0.0)]
    bounds += [(-0.5, 0.5)] * (n if per_sonde else 0)
    res = minimize(fun, x0, jac=True, method="L-BFGS-B", bounds=bounds,
                   options={"maxiter": max_iter, "ftol": 1e-12, "gtol": 1e-9})
    t_fit = time.perf_counter() - t_c - t_compile
    theta, log_q = split(res.x)
    cov = _clustered_cov(theta, log_q, batch, meas, kw) if reynolds else \
        _clustered_cov(theta, log_q, batch, meas, kw, n_par=1)
    status = "converged" if res.success else f"stopped: {res.message}"
    if not np.isfinite(res.fun):
        status = "diverged"
    return DragLawFit(cd_scale=float(np.exp(theta[0])), beta=float(theta[1]), cov=cov,
                      q=np.exp(np.asarray(log_q, float)), loss_start=float(l0),
                      loss=float(res.fun), iterations=int(res.nit), status=status,
                      re_ref=re_ref, reynolds=reynolds,
                      timing_s={"compile_s": round(t_compile, 3), "fit_s": round(t_fit, 3),
                                "evaluations": it["n"],
                                "total_s": round(time.perf_counter() - t0, 3)})


def _weighted(theta, batch, meas, kw, log_q=None):
    """Residuals (n, M) weighted so that their sum of squares is S x the loss (no prior)."""
    log_q = jnp.zeros(batch.n, theta.dtype) if log_q is None else log_q
    r, m = replay_residuals(theta, log_q, batch, meas, **kw)
    w = m / jnp.maximum(jnp.sum(m, axis=1, keepdims=True), 1.0)
    return r * jnp.sqrt(w)


#: The replay fit's damping schedule (the one it has always had: x10 / 10, mu in [1e-7, 1e8],
#: diag(H) + 1e-12, a step that does not raise the loss accepted).
DAMPING = Damping(mu0=1e-3, up=10.0, down=10.0, mu_min=1e-7, mu_max=1e8, accept_equal=True,
                  additive_floor=1e-12)


def _fit_gauss_newton(batch, reynolds, re_ref, start, max_iter, tol, progress) -> DragLawFit:
    """`least_squares.levenberg_marquardt` on (ln cd_scale, beta) with the forward-mode
    Jacobian."""
    t0 = time.perf_counter()
    meas = measured_profiles(batch)
    dt = batch.params.mass.dtype
    kw = dict(re_ref=re_ref, reynolds=reynolds)
    p = 2 if reynolds else 1

    def pad(th):
        return jnp.concatenate([th, jnp.zeros(2 - p, dt)]) if p < 2 else th

    def res_fn(th):
        return _weighted(pad(th), batch, meas, kw)

    # one program, residuals and Jacobian together, evaluated at every trial point too: near
    # the solution (where the fit ends, on an accepted step) a trial is accepted, and then
    # its Jacobian is the next linearisation's and the covariance's. A residual-only trial
    # (about a third of the cost) was followed by the full evaluation at the same point:
    # every accepted step paid twice, and the fit once more at its end (~2 s of the 22 HALO
    # RD41 sondes' 11 s); a rejected trial now costs the Jacobian it did not need.
    rj_fn = jax.jit(lambda th: (res_fn(th), jax.jacfwd(res_fn)(th)))
    th = jnp.asarray([np.log(start[0]), start[1]][:p], dt)
    t_c = time.perf_counter()
    r, J = rj_fn(th)
    t_compile = time.perf_counter() - t_c
    S = batch.n
    st = {"x": np.asarray(th, float), "r": r, "J": J, "n_eval": 1}

    def at(x):
        """(r, J) at `x`: the last evaluation's when it was there, else a new one."""
        if not np.array_equal(st["x"], x):
            st["r"], st["J"] = rj_fn(jnp.asarray(x, dt))
            st["x"] = np.array(x, float)
            st["n_eval"] += 1
        return st["r"], st["J"]

    def linearize(x):
        r, J = at(x)
        Jm = np.asarray(J, float).reshape(-1, p)
        rv = np.asarray(r, float).ravel()
        return None, Jm.T @ rv, Jm.T @ Jm

    def trial(x):
        r_new, _ = at(x)
        return float(jnp.sum(r_new * r_new)) / S

    def stop(it, x, value, xn, vn, step, H):
        if progress is not None:
            progress(it + 1, vn, float(np.exp(xn[0])), float(xn[1]) if p == 2 else 0.0)
        return np.max(np.abs(step)) < tol

    loss0 = float(jnp.sum(r * r)) / S
    res = levenberg_marquardt(linearize, trial, np.asarray(th, float), loss0, damping=DAMPING,
                              max_iter=max_iter, stop=stop)
    status = {"stop": "converged", "max_iter": "max_iter", "nonfinite": "diverged"}.get(
        res.reason, "converged" if res.step is not None
        and np.max(np.abs(res.step)) < 1e3 * tol else "stalled")
    t_fit = time.perf_counter() - t_c - t_compile
    full = pad(jnp.asarray(res.x, dt))
    r, J = at(res.x)   # the accepted last trial's: no evaluation
    # the clustered covariance from the already compiled Jacobian program (the same numbers
    # as `_clustered_cov`, without tracing and compiling the replay's Jacobian again)
    cov = _sandwich(full, np.asarray(J, float), np.asarray(r, float), p)
    loss = res.value
    if not np.isfinite(loss):
        status = "diverged"
    return DragLawFit(cd_scale=float(np.exp(full[0])), beta=float(full[1]), cov=cov,
                      q=np.ones(S), loss_start=loss0, loss=loss, iterations=res.iterations,
                      status=status, re_ref=re_ref, reynolds=reynolds,
                      timing_s={"compile_s": round(t_compile, 3), "fit_s": round(t_fit, 3),
                                "evaluations": st["n_eval"],
                                "total_s": round(time.perf_counter() - t0, 3)})


def _clustered_cov(theta, log_q, batch, meas, kw, n_par: int = 2) -> np.ndarray:
    """Sandwich covariance of (cd_scale, beta), clustered by sonde: H^-1 (sum_s g_s g_s^T)
    H^-1 S / (S - p), with the Gauss-Newton H and the per-sonde scores g_s of the loss;
    the delta method maps ln cd_scale to cd_scale."""
    def rw(th):
        th = jnp.concatenate([th, theta[n_par:]]) if n_par < 2 else th
        return _weighted(th, batch, meas, kw, log_q)

    def value_twice(t):
        v = rw(t)
        return v, v

    th = theta[:n_par]
    J, r = jax.jacfwd(value_twice, has_aux=True)(th)   # one pass: (n, M, p) and (n, M)
    return _sandwich(theta, np.asarray(J, float), np.asarray(r, float), n_par)


def _sandwich(theta, J, r, n_par: int) -> np.ndarray:
    """`_clustered_cov` from the weighted residuals `r` (n, M) and their Jacobian `J`
    (n, M, n_par) in (ln cd_scale[, beta]) at `theta`: `least_squares.clustered_covariance`
    with one cluster per sonde (a row of `r`) and S / (S - p)."""
    S, M = r.shape
    clusters = [np.arange(s * M, (s + 1) * M) for s in range(S)]
    cov = clustered_covariance(J.reshape(S * M, n_par), r.reshape(-1), clusters, dof=n_par)
    full = np.zeros((2, 2))
    full[:n_par, :n_par] = cov
    jac = np.diag([float(np.exp(theta[0])), 1.0])   # d(cd_scale)/d(ln cd_scale)
    return jac @ full @ jac
