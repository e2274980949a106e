"""Differentiable calibration of the drag coefficient, and gradient-based sensitivity.

The simulator is a pure JAX function of its parameters, so a misfit between
pseudo-observations (2 Hz sonde positions and velocities) and the simulated
ensemble can be differentiated with `jax.grad` through every RK4 step of every
drop and minimised with optax. Reverse-mode memory is bounded by
`jax.checkpoint` per saved interval (`integrate.simulate_drop(checkpoint=True)`).

What is here:

- **Observations** (`Observations`, `make_observations`, `observations_from_dataset`,
  `synthetic_observations`): validated arrays; NaNs inside a fall, mismatched
  shapes and implausible units raise `ObservationError` naming the field and value.
- **Targets**: `ScalarCD` (the point model's constant CD) and `TableCD` (the
  alternative model's whole CD(alpha) table, 31 knots, with a smoothness prior).
  Both are optimised in log space (CD stays positive, steps are relative).
- **Objective** (`Problem`, `Spec`, `loss`, `residuals`): the Gaussian negative
  log-likelihood of the observations per valid sample, over samples before
  landing only (observed and simulated), plus the prior.
- **Fit** (`fit`): optax L-BFGS (zoom line search), Adam or SGD in a Python loop
  of jitted steps, stopping on convergence, on the iteration limit, or on
  divergence (a NaN/inf loss or one that grows by `diverge_factor`), in which
  case the last finite iterate is returned with `status = "diverged"`.
- **Identifiability** (`information`, `table_diagnostics`): the Jacobian of the
  weighted residuals by forward mode, the Fisher information, the posterior
  covariance and the model-resolution matrix R = H^-1 F (how much of each knot
  the data, not the prior, determine), and the visit histogram of alpha.
- **Effective m/(CD A)** (`fit_mass_ratio`, `mass_ratio_from_dataset`): from a
  measured fall rate and air density, V_t = sqrt(2 g K / rho).
- **Sensitivity** (`profile`, `sensitivity`): d(sonde horizontal velocity
  profile)/d(inertia) and d(...)/d(CD knots) by forward-mode autodiff.
- **Winds for tests and synthetic data** (`gust_wind`): a log-law mean plus smooth
  random gusts on a `GriddedWind`, for a wider range of angles of attack.

Library code never enables float64; callers (tests, entry points) do.
"""

from __future__ import annotations

import dataclasses
import math
import time
from functools import partial
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np

from . import aero as aero_mod
from . import fall, integrate, models
from . import wind as wind_mod
from .constants import G, SONDES

__all__ = [
    "CalibrationError", "ObservationError", "Observations", "make_observations",
    "observations_from_dataset", "synthetic_observations", "ScalarCD", "TableCD", "get_target",
    "Spec", "Problem", "build_problem", "simulate", "residuals", "loss", "loss_and_grad",
    "OptimizerSettings", "FitResult", "fit", "information", "visited_alpha", "table_diagnostics",
    "spline_basis", "fit_mass_ratio", "mass_ratio_from_dataset", "synthetic_fall_profile",
    "profile", "sensitivity",
    "gust_wind", "finite_difference",
]


class CalibrationError(ValueError):
    """A calibration input or setting that cannot give a meaningful fit."""


class ObservationError(CalibrationError):
    """Observations with NaNs, mismatched shapes or implausible units; the message names the
    field and the value."""


# --------------------------------------------------------------------------- observations
@dataclasses.dataclass(frozen=True)
class Observations:
    """Validated pseudo-observations of an ensemble (numpy arrays, SI units).

    - `t`: (n_obs,) s since release, the same grid for all drops, starting at 0.
    - `pos`: (n_drops, n_obs, 3) m, x y z (z height above ground, up).
    - `vel`: (n_drops, n_obs, 3) m/s, vx vy vz (vz negative when falling).
    - `valid`: (n_drops, n_obs) bool; False after landing (values there are ignored).
    - `release_times`: (n_drops,) s, release time of each drop in the wind field.
    - `sigma_pos` m, `sigma_vel` m/s: observation error standard deviations.
    """

    t: np.ndarray
    pos: np.ndarray
    vel: np.ndarray
    valid: np.ndarray
    release_times: np.ndarray
    sigma_pos: float
    sigma_vel: float

    @property
    def n_drops(self) -> int:
        return int(self.pos.shape[0])

    @property
    def n_valid(self) -> int:
        return int(self.valid.sum())


def _first_bad(mask: np.ndarray) -> str:
    idx = np.argwhere(mask)[0]
    if len(idx) >= 2:
        return f"first at drop {int(idx[0])}, sample {int(idx[1])}"
    return f"first at index {int(idx[0])}"


def make_observations(t, pos, vel, release_times, valid=None, sigma_pos: float = 1.0,
                      sigma_vel: float = 0.2) -> Observations:
    """Validate observation arrays and build `Observations`.

    **Arguments:**
    - `t`: (n_obs,) sample times since release, s (increasing, starting at 0).
    - `pos`, `vel`: (n_drops, n_obs, 3) positions m and velocities m/s.
    - `release_times`: (n_drops,) s.
    - `valid`: (n_drops, n_obs) bool, False where there is no observation (after
      landing); default: all True. Values where `valid` is False may be NaN.
    - `sigma_pos`, `sigma_vel`: observation error std, m and m/s (> 0).

    **Returns:** `Observations`. Raises `ObservationError` for NaN/inf values in valid
    samples, mismatched shapes, non-positive errors, or a fall that is not a fall
    (wrong units: positions not in m, velocities not in m/s).
    """
    t = np.asarray(t, dtype=float)
    pos = np.asarray(pos, dtype=float)
    vel = np.asarray(vel, dtype=float)
    rt = np.atleast_1d(np.asarray(release_times, dtype=float))
    if t.ndim != 1 or t.size < 2:
        raise ObservationError(f"observations: t must be 1-D with >= 2 samples, has shape "
                               f"{t.shape}")
    for name, a in (("pos", pos), ("vel", vel)):
        if a.ndim != 3 or a.shape[2] != 3:
            raise ObservationError(f"observations: {name} must have shape (n_drops, n_obs, 3), "
                                   f"has {a.shape}")
    if pos.shape != vel.shape:
        raise ObservationError(f"observations: pos has shape {pos.shape} but vel has {vel.shape}")
    n, s, _ = pos.shape
    if s != t.size:
        raise ObservationError(f"observations: pos/vel have {s} samples per drop but t has "
                               f"{t.size}")
    if rt.shape != (n,):
        raise ObservationError(f"observations: release_times has shape {rt.shape}, expected ({n},) "
                               "(one per drop)")
    valid = np.ones((n, s), bool) if valid is None else np.asarray(valid, dtype=bool)
    if valid.shape != (n, s):
        raise ObservationError(f"observations: valid has shape {valid.shape}, expected {(n, s)}")
    if not np.isfinite(t).all():
        raise ObservationError(f"observations: t has {int((~np.isfinite(t)).sum())} NaN/inf values "
                               f"({_first_bad(~np.isfinite(t))})")
    dt = np.diff(t)
    if (dt <= 0).any():
        k = int(np.argmax(dt <= 0))
        raise ObservationError(f"observations: t not increasing at sample {k + 1}: {t[k]} then "
                               f"{t[k + 1]} s")
    if abs(t[0]) > 1e-9:
        raise ObservationError(f"observations: t[0] = {t[0]} s; times must count from the "
                               "release (0)")
    if not np.isfinite(rt).all():
        raise ObservationError(f"observations: release_times has NaN/inf values "
                               f"({_first_bad(~np.isfinite(rt))})")
    for name, sig in (("sigma_pos", sigma_pos), ("sigma_vel", sigma_vel)):
        if not (np.isfinite(sig) and sig > 0):
            raise ObservationError(f"observations: {name} = {sig}: must be a positive number")
    if not valid.any():
        raise ObservationError("observations: no valid sample")
    comps = ("x", "y", "z"), ("vx", "vy", "vz")
    for a, names in ((pos, comps[0]), (vel, comps[1])):
        for i, nm in enumerate(names):
            bad = valid & ~np.isfinite(a[..., i])
            if bad.any():
                raise ObservationError(f"observations: {nm} has {int(bad.sum())} NaN values "
                                       f"({_first_bad(bad)})")
    # units: a sonde falls a few to tens of m/s; its height is metres above ground
    vz = vel[..., 2][valid]
    med = float(np.median(vz))
    if not (-100.0 < med < -1.0):
        raise ObservationError(f"observations: median vz = {med:.4g}: a falling sonde has vz "
                               "between -100 and -1 m/s (negative down); check units and sign")
    z = pos[..., 2][valid]
    if z.max() > 5.0e4 or z.min() < -1.0e3:
        raise ObservationError(f"observations: z spans {z.min():.4g} to {z.max():.4g}: heights "
                               "must be metres above ground (wrong units?)")
    fall = np.where(valid, pos[..., 2], np.nan)
    drop_rate = -(np.nanmax(fall, axis=1) - np.nanmin(fall, axis=1))
    dur = np.array([t[v].max() - t[v].min() if v.sum() > 1 else np.nan for v in valid])
    rate = np.nanmedian(drop_rate / np.where(dur > 0, dur, np.nan))
    if np.isfinite(rate) and abs(rate - med) > 0.5 * abs(med) + 2.0:
        raise ObservationError(f"observations: heights change at {rate:.4g} m/s but vz says "
                               f"{med:.4g} m/s: positions and velocities are in inconsistent "
                               "units")
    return Observations(t=t, pos=np.where(valid[..., None], pos, 0.0),
                        vel=np.where(valid[..., None], vel, 0.0), valid=valid, release_times=rt,
                        sigma_pos=float(sigma_pos), sigma_vel=float(sigma_vel))


_UNITS = {"m": {"m", "meter", "meters", "metre", "metres"},
          "m s-1": {"m s-1", "m/s", "m s^-1", "m.s-1", "meter second-1", "m s**-1"},
          "s": {"s", "second", "seconds", "sec"}}


def observations_from_dataset(ds, sigma_pos: float = 1.0, sigma_vel: float = 0.2,
                              sample_stride: int = 1) -> Observations:
    """Observations from an xarray Dataset in the layout of `dropjax-simulate`'s
    `trajectories.nc` (dims `(drop, time)`, variables x y z vx vy vz, coordinate
    `release_time`, optional `landing_time`).

    Samples after landing are NaN in that file; the valid samples of a drop are
    those before `landing_time` (or, without it, before the trailing block of
    NaNs). A NaN inside the fall, a missing variable or a unit other than m and
    m s-1 raises `ObservationError`.

    **Arguments:**
    - `ds`: the Dataset; `sigma_pos` m, `sigma_vel` m/s: observation errors.
    - `sample_stride`: keep every k-th time sample (e.g. 2 Hz -> 1 Hz).

    **Returns:** `Observations`.
    """
    need = ("x", "y", "z", "vx", "vy", "vz")
    missing = [v for v in need if v not in ds.variables]
    if missing:
        raise ObservationError(f"observations: variables {missing} missing; need {list(need)} on "
                               "(drop, time)")
    for v in need:
        if tuple(ds[v].dims) != ("drop", "time"):
            raise ObservationError(f"observations: {v} has dims {tuple(ds[v].dims)}, expected "
                                   "('drop', 'time')")
        want = "m" if v in ("x", "y", "z") else "m s-1"
        units = str(ds[v].attrs.get("units", "")).strip()
        if units not in _UNITS[want]:
            raise ObservationError(f"observations: {v} has units {units!r}; expected {want!r}")
    tu = str(ds["time"].attrs.get("units", "s")).strip()
    if tu not in _UNITS["s"]:
        raise ObservationError(f"observations: time has units {tu!r}; expected 's' since release")
    if "release_time" not in ds.variables:
        raise ObservationError("observations: coordinate release_time (drop) is missing")
    t = np.asarray(ds["time"].values, float)[::sample_stride]
    cols = [ds[v].transpose("drop", "time").values for v in need]
    pos = np.stack(cols[:3], -1)[:, ::sample_stride]
    vel = np.stack(cols[3:], -1)[:, ::sample_stride]
    finite = np.isfinite(pos).all(-1) & np.isfinite(vel).all(-1)
    if "landing_time" in ds.variables:
        tl = np.asarray(ds["landing_time"].values, float)
        valid = t[None, :] < np.where(np.isfinite(tl), tl, np.inf)[:, None]
        # the sample at or after landing is NaN in the file; "before landing" is t < t_land
        # up to the saved grid: the first sample with t >= t_land is masked
    else:
        last = np.array([np.flatnonzero(f)[-1] if f.any() else -1 for f in finite])
        valid = np.arange(t.size)[None, :] <= last[:, None]
    return make_observations(t, pos, vel, ds["release_time"].values, valid=valid,
                             sigma_pos=sigma_pos, sigma_vel=sigma_vel)


# --------------------------------------------------------------------------- simulation
def _per_drop(release: integrate.Release) -> bool:
    return any(jnp.ndim(x) > 0 for x in jax.tree_util.tree_leaves(release))


@partial(jax.jit, static_argnames=("model", "n_inner", "n_save", "interp", "checkpoint"))
def _simulate_per_drop(model, params, wind, release_times, release, dt, n_inner, n_save,
                       interp="cubic", checkpoint=False):
    p = dataclasses.replace(params, aero=aero_mod.prepare(params.aero, interp))
    n = release_times.shape[0]
    rel = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (n,)), release)

    def one(tr, r):
        return integrate.simulate_drop(model, p, wind, tr, r, dt, n_inner, n_save,
                                       checkpoint=checkpoint)

    return jax.vmap(one)(release_times, rel)


def simulate(model, params, wind, release_times, release, dt, n_inner, n_save, interp="cubic",
             checkpoint=False) -> integrate.Trajectory:
    """The ensemble: `integrate.simulate_ensemble` when the release is shared by all
    drops; a vmap over (release time, release) when `release` holds per-drop arrays
    (e.g. a different initial tilt `alpha0` per drop). Same arguments as
    `simulate_ensemble`."""
    if _per_drop(release):
        return _simulate_per_drop(model, params, wind, release_times, release, dt, n_inner,
                                  n_save, interp, checkpoint)
    return integrate.simulate_ensemble(model, params, wind, release_times, release, dt, n_inner,
                                       n_save, interp, checkpoint)


# --------------------------------------------------------------------------- targets
@dataclasses.dataclass(frozen=True)
class ScalarCD:
    """Target (a): the point model's constant drag coefficient `params.cd`.

    Optimised as u = log(CD)."""

    name: str = "scalar"
    model: str = "point"

    def get(self, params) -> jax.Array:
        return params.cd

    def apply(self, params, cd) -> models.SondeParams:
        return dataclasses.replace(params, cd=cd)

    def penalty(self, cd) -> jax.Array:
        return jnp.zeros((), jnp.result_type(cd))


@dataclasses.dataclass(frozen=True)
class TableCD:
    """Target (b): the alternative model's whole-system CD(alpha) table (all knots).

    Prior, a Gaussian in the knot values c:
    - smoothness: 0.5 sum_k (c[k-1] - 2 c[k] + c[k+1])^2 / smooth_sigma^2 (std
      `smooth_sigma` of the second differences, CD per knot spacing squared). It sets
      the knots the data do not reach: there the fit continues its neighbours with
      the curvature the prior allows;
    - a weak ridge 0.5 sum_k (c[k] - ridge_center)^2 / ridge_sigma^2 (default CD = 0.61
      +- 0.25, Hock & Franklin's value, loosely). It only matters where neither the
      data nor the smoothness decide, e.g. the slope of the table when the sondes
      visit a single angle (a steady wind): without it the posterior is improper there.

    Optimised as u = log(CD) per knot."""

    smooth_sigma: float = 0.005
    ridge_sigma: float = 0.25
    ridge_center: float = 0.61
    name: str = "table"
    model: str = "alternative"

    def get(self, params) -> jax.Array:
        return params.aero.cd

    def apply(self, params, cd) -> models.SondeParams:
        return dataclasses.replace(params, aero=dataclasses.replace(params.aero, cd=cd))

    def penalty(self, cd) -> jax.Array:
        d2 = cd[:-2] - 2.0 * cd[1:-1] + cd[2:]
        dr = cd - self.ridge_center
        return 0.5 * (jnp.sum(d2 * d2) / self.smooth_sigma**2
                      + jnp.sum(dr * dr) / self.ridge_sigma**2)

    def prior_terms(self, c: np.ndarray):
        """Value, gradient and Hessian of `penalty` at c (numpy)."""
        n = c.size
        d = np.zeros((n - 2, n))
        for k in range(n - 2):
            d[k, k:k + 3] = (1.0, -2.0, 1.0)
        h = d.T @ d / self.smooth_sigma**2 + np.eye(n) / self.ridge_sigma**2
        dr = c - self.ridge_center
        value = 0.5 * float(c @ (d.T @ d) @ c) / self.smooth_sigma**2 \
            + 0.5 * float(dr @ dr) / self.ridge_sigma**2
        grad = (d.T @ d) @ c / self.smooth_sigma**2 + dr / self.ridge_sigma**2
        return value, grad, h


def get_target(name: str, **kw):
    """The target called `name` ('scalar' or 'table'), with its settings."""
    if name == "scalar":
        return ScalarCD()
    if name == "table":
        return TableCD(**kw)
    raise CalibrationError(f"target.kind = {name!r}: unknown; choose 'scalar', 'table' (or "
                           "'mass_ratio' in the app)")


# --------------------------------------------------------------------------- objective
@dataclasses.dataclass(frozen=True)
class Spec:
    """Static part of a calibration problem (hashable: shapes and switches)."""

    model: Any
    target: Any
    n_inner: int
    n_save: int
    interp: str = "cubic"
    checkpoint: bool = True


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Problem:
    """Array part of a calibration problem (a pytree; passed into jitted code).

    `params` are the known sonde parameters (the target's values in it are
    replaced by the iterate); `obs_*` the observations, zero-filled where invalid."""

    params: models.SondeParams
    wind: Any
    release_times: jax.Array
    release: integrate.Release
    dt: jax.Array
    obs_pos: jax.Array
    obs_vel: jax.Array
    obs_valid: jax.Array
    sigma_pos: jax.Array
    sigma_vel: jax.Array
    n_valid: jax.Array


def build_problem(sim, obs: Observations, target, checkpoint: bool = True) -> tuple[Spec, Problem]:
    """Combine a simulation setup (a `simconfig.Simulation`: model, params, wind, release,
    dt, steps) with observations into a `(Spec, Problem)`.

    The observation times must be the simulation's saved samples (k * save_dt); the
    number of saved samples is taken from the observations, the release times too.
    Raises `ObservationError` / `CalibrationError` on a mismatch.
    """
    if target.model != sim.model.name:
        raise CalibrationError(f"target {target.name!r} calibrates the {target.model} model, but "
                               f"the simulation uses model.name = {sim.model.name!r}")
    save_dt = float(sim.dt) * sim.n_inner
    grid = np.arange(obs.t.size) * save_dt
    if not np.allclose(obs.t, grid, rtol=0, atol=1e-6 * max(1.0, save_dt)):
        k = int(np.argmax(~np.isclose(obs.t, grid, rtol=0, atol=1e-6 * max(1.0, save_dt))))
        raise ObservationError(f"observations: t[{k}] = {obs.t[k]} s is not on the simulation's "
                               f"save grid ({save_dt} s steps: integrator.save_dt)")
    dtype = jnp.result_type(sim.dt)
    arr = lambda x: jnp.asarray(x, dtype)  # noqa: E731
    z0 = np.asarray(sim.release.z, float)
    zobs = obs.pos[:, 0, 2][obs.valid[:, 0]]
    if zobs.size and np.max(np.abs(zobs - z0)) > 50.0 + 10 * obs.sigma_pos:
        raise ObservationError(f"observations: first z = {zobs[0]:.4g} m but the simulation "
                               f"releases at release.z = {float(np.max(z0)):.4g} m (units or "
                               "release height differ)")
    spec = Spec(model=sim.model, target=target, n_inner=sim.n_inner, n_save=int(obs.t.size),
                interp=sim.interp, checkpoint=checkpoint)
    prob = Problem(params=sim.params, wind=sim.wind, release_times=arr(obs.release_times),
                   release=sim.release, dt=arr(sim.dt), obs_pos=arr(obs.pos), obs_vel=arr(obs.vel),
                   obs_valid=jnp.asarray(obs.valid), sigma_pos=arr(obs.sigma_pos),
                   sigma_vel=arr(obs.sigma_vel), n_valid=arr(obs.n_valid))
    return spec, prob


def _trajectory(phys, prob: Problem, spec: Spec):
    params = spec.target.apply(prob.params, phys)
    return simulate(spec.model, params, prob.wind, prob.release_times, prob.release, prob.dt,
                    spec.n_inner, spec.n_save, spec.interp, spec.checkpoint)


def residuals(phys, prob: Problem, spec: Spec) -> tuple[jax.Array, jax.Array]:
    """Weighted residuals and their mask for the physical target values `phys`.

    **Returns:** `(r, mask)`: `r` (n_drops, n_obs, 6) = ((x_sim - x_obs) / sigma_pos,
    (v_sim - v_obs) / sigma_vel), zero where `mask` is False; `mask` (n_drops, n_obs)
    = observed and not yet landed in the simulation (the frozen samples after a
    landing never enter the loss).
    """
    tr = _trajectory(phys, prob, spec)
    mask = prob.obs_valid & ~tr.landed
    rp = (tr.y[..., 0:3] - prob.obs_pos) / prob.sigma_pos
    rv = (tr.y[..., 3:6] - prob.obs_vel) / prob.sigma_vel
    r = jnp.concatenate([rp, rv], axis=-1)
    return jnp.where(mask[..., None], r, 0.0), mask


def loss(phys, prob: Problem, spec: Spec) -> jax.Array:
    """Negative log-likelihood per valid observation sample:
    [0.5 sum(r^2 over samples before landing) + prior(phys)] / n_valid.

    At the truth with correctly specified errors it is about 3 (6 components x 0.5).
    Differentiable in `phys` (the physical CD value or table) and in `prob`."""
    r, _ = residuals(phys, prob, spec)
    return (0.5 * jnp.sum(r * r) + spec.target.penalty(phys)) / prob.n_valid


@partial(jax.jit, static_argnames=("spec",))
def loss_and_grad(phys, prob: Problem, spec: Spec):
    """`(loss, d loss / d phys)` in one jitted reverse-mode pass."""
    return jax.value_and_grad(loss)(phys, prob, spec)


def finite_difference(f: Callable, x, direction, h: float) -> jax.Array:
    """Central finite difference (f(x + h d) - f(x - h d)) / (2 h)."""
    return (f(x + h * direction) - f(x - h * direction)) / (2.0 * h)


# --------------------------------------------------------------------------- optimiser
OPTIMIZERS = ("lbfgs", "adam", "sgd", "gauss_newton")


@dataclasses.dataclass(frozen=True)
class OptimizerSettings:
    """How to minimise (see `fit`).

    - `name`: 'lbfgs' (optax L-BFGS with zoom line search), 'adam', 'sgd' (optax,
      momentum 0.9), or 'gauss_newton' (Levenberg-Marquardt on the weighted residuals,
      a forward-mode Jacobian per iteration: few iterations, best for the table).
    - `learning_rate`: step size in log(CD) for adam/sgd (ignored otherwise).
    - `max_iter`: iteration limit; `memory_size`: L-BFGS history.
    - `ftol`: stop when the relative decrease of the loss stays below it for
      `patience` iterations; `gtol`: stop when the gradient norm (in log CD) is below
      it, or for gauss_newton when the step is below `gtol` posterior standard deviations.
    - `diverge_factor`: stop as diverged when the loss exceeds the best loss times it.
    - `max_linesearch_steps`: L-BFGS zoom line search steps / Gauss-Newton damping tries.
    """

    name: str = "lbfgs"
    learning_rate: float = 0.01
    max_iter: int = 100
    memory_size: int = 10
    ftol: float = 1e-12
    gtol: float = 1e-3
    patience: int = 3
    diverge_factor: float = 1e3
    max_linesearch_steps: int = 30

    def validate(self):
        errs = []
        if self.name not in OPTIMIZERS:
            errs.append(f"optimizer.name = {self.name!r}: unknown; choose one of "
                        f"{list(OPTIMIZERS)}")
        for k in ("learning_rate", "diverge_factor"):
            v = getattr(self, k)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                errs.append(f"optimizer.{k} = {v!r}: must be a positive number")
        for k in ("ftol", "gtol"):
            v = getattr(self, k)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                errs.append(f"optimizer.{k} = {v!r}: must be a number >= 0")
        for k in ("max_iter", "memory_size", "patience", "max_linesearch_steps"):
            v = getattr(self, k)
            if not (isinstance(v, int) and not isinstance(v, bool) and v >= 1):
                errs.append(f"optimizer.{k} = {v!r}: must be a whole number >= 1")
        if errs:
            raise CalibrationError("invalid optimizer settings:\n  " + "\n  ".join(errs))
        return self


@dataclasses.dataclass
class FitResult:
    """Outcome of `fit`.

    - `status`: 'converged', 'max_iter' or 'diverged'.
    - `phys`: fitted physical values (the last finite iterate when diverged), numpy.
    - `loss`: final loss at `phys`; `history`: loss per iteration (at the iterate
      before the step); `grad_norm`: per iteration (see `OptimizerSettings.gtol`).
    - `iterations`, `message`, `elapsed_s` (iterations), `compile_s`.
    """

    status: str
    phys: np.ndarray
    loss: float
    history: list
    grad_norm: list
    iterations: int
    message: str
    elapsed_s: float
    compile_s: float


def _make_optimizer(s: OptimizerSettings):
    import optax

    if s.name == "lbfgs":
        return optax.lbfgs(memory_size=s.memory_size, linesearch=optax.scale_by_zoom_linesearch(
            max_linesearch_steps=s.max_linesearch_steps))
    if s.name == "adam":
        return optax.adam(s.learning_rate)
    return optax.sgd(s.learning_rate, momentum=0.9)


class _Monitor:
    """Shared stopping rules: divergence, gtol, ftol with patience."""

    def __init__(self, settings: OptimizerSettings, log):
        self.s, self.log = settings, log
        self.history, self.gnorms = [], []
        self.best, self.best_x = math.inf, None
        self.small = 0
        self.status = "max_iter"
        self.message = f"stopped at optimizer.max_iter = {settings.max_iter}"

    def __call__(self, it, x, value, gn) -> bool:
        """Record iteration `it` at iterate `x`; True to stop."""
        s = self.s
        self.history.append(value)
        self.gnorms.append(gn)
        if self.log:
            cd = np.exp(np.asarray(x, float))
            self.log(f"iter {it:4d}  loss {value:.10g}  |grad| {gn:.3e}  " + (
                f"cd {float(cd):.6f}" if cd.ndim == 0 else f"cd[mid] {cd[cd.size // 2]:.6f}"))
        if not (math.isfinite(value) and math.isfinite(gn)):
            self.status, self.message = "diverged", f"loss became {value} at iteration {it}"
            return True
        if value > s.diverge_factor * self.best:
            self.status = "diverged"
            self.message = (f"loss grew to {value:.4g} at iteration {it}, more than "
                            f"optimizer.diverge_factor = {s.diverge_factor:g} x the best "
                            f"{self.best:.4g}")
            return True
        if value < self.best:
            self.best, self.best_x = value, x
        if gn < s.gtol:
            self.status = "converged"
            self.message = f"|grad| = {gn:.3g} < optimizer.gtol = {s.gtol:g}"
            return True
        if len(self.history) > 1:
            rel = (self.history[-2] - value) / max(abs(value), 1e-300)
            self.small = self.small + 1 if 0 <= rel < s.ftol else 0
            if self.small >= s.patience:
                self.status = "converged"
                self.message = (f"relative loss decrease < optimizer.ftol = {s.ftol:g} for "
                                f"{s.patience} iterations")
                return True
        return False


def fit(prob: Problem, spec: Spec, phys0, settings: OptimizerSettings = OptimizerSettings(),
        log: Callable[[str], None] | None = None) -> FitResult:
    """Minimise `loss` over the target's values, starting from `phys0`.

    Works in u = log(CD) (positive CD, relative steps). Each optax iteration is one
    jitted step (for L-BFGS including its line search: a few loss+gradient
    evaluations); Gauss-Newton iterations are one Jacobian plus a few losses.
    Stops when converged (`ftol` for `patience` iterations, or `gtol`), at `max_iter`,
    or when the loss is NaN/inf or exceeds `diverge_factor` x the best loss so far:
    then `status = 'diverged'` and `phys` is the last finite iterate, never a NaN.

    **Arguments:**
    - `prob`, `spec`: from `build_problem`; `phys0`: starting CD (scalar or table).
    - `settings`: `OptimizerSettings`; `log`: optional progress callback.

    **Returns:** `FitResult`.
    """
    settings.validate()
    dtype = jnp.result_type(prob.dt)
    u0 = jnp.log(jnp.asarray(phys0, dtype))
    if not bool(jnp.all(jnp.isfinite(u0))):
        raise CalibrationError(f"target.start: starting CD must be positive and finite, got "
                               f"{np.asarray(phys0).tolist()}")
    mon = _Monitor(settings, log)
    evaluate = jax.jit(lambda u, prob: loss(jnp.exp(u), prob, spec))
    run = _run_gauss_newton if settings.name == "gauss_newton" else _run_optax
    u, compile_s, elapsed = run(prob, spec, u0, settings, mon, evaluate)
    # the last iterate (not yet evaluated when the loop ran out) unless it is worse than
    # the best evaluated one or not finite: never hand back a NaN as a fit
    final_u, final = (mon.best_x if mon.best_x is not None else u0), mon.best
    if mon.status != "diverged" and u is not None:
        last = float(evaluate(u, prob))
        if math.isfinite(last) and last <= final:
            final_u, final = u, last
    if not math.isfinite(final):
        mon.status, mon.message = "diverged", mon.message + "; no finite iterate"
    return FitResult(status=mon.status, phys=np.exp(np.asarray(final_u, float)), loss=final,
                     history=mon.history, grad_norm=mon.gnorms, iterations=len(mon.history),
                     message=mon.message, elapsed_s=elapsed, compile_s=compile_s)


def _run_optax(prob, spec, u0, settings, mon, evaluate):
    import optax

    opt = _make_optimizer(settings)

    @jax.jit
    def step(u, state, prob):
        fu = lambda w: loss(jnp.exp(w), prob, spec)  # noqa: E731
        if settings.name == "lbfgs":
            value, grad = optax.value_and_grad_from_state(fu)(u, state=state)
            updates, state = opt.update(grad, state, u, value=value, grad=grad, value_fn=fu)
        else:
            value, grad = jax.value_and_grad(fu)(u)
            updates, state = opt.update(grad, state, u)
        return optax.apply_updates(u, updates), state, value, jnp.sqrt(jnp.sum(grad * grad))

    t0 = time.perf_counter()
    state = opt.init(u0)
    compiled = step.lower(u0, state, prob).compile()
    compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    u = u0
    for it in range(settings.max_iter):
        u_new, state_new, value, gn = compiled(u, state, prob)
        if mon(it, u, float(value), float(gn)):
            return (None if mon.status == "diverged" else u), compile_s, time.perf_counter() - t0
        if not bool(jnp.all(jnp.isfinite(u_new))):
            mon.status, mon.message = "diverged", f"the iterate became non-finite at iteration {it}"
            return None, compile_s, time.perf_counter() - t0
        u, state = u_new, state_new
    return u, compile_s, time.perf_counter() - t0


@partial(jax.jit, static_argnames=("spec",))
def _residuals_and_jacobian(phys, prob: Problem, spec: Spec):
    """Flattened weighted residuals r and their Jacobian d r / d phys (forward mode)."""
    def rvec(c):
        r, _ = residuals(c, prob, spec)
        r = r.reshape(-1)
        return r, r

    jac, r = jax.jacfwd(rvec, has_aux=True)(phys)
    return r, jac


def _prior_terms(target, c: np.ndarray):
    """Value, gradient and Hessian of the target's prior at c (numpy)."""
    if hasattr(target, "prior_terms"):
        return target.prior_terms(c)
    n = c.size
    return 0.0, np.zeros(n), np.zeros((n, n))


def _run_gauss_newton(prob, spec, u0, settings, mon, evaluate):
    """Levenberg-Marquardt in u = log CD on r(exp(u)) and the prior (Marquardt scaling).

    Each iteration: r and J = dr/dc at c = exp(u) (one forward-mode Jacobian), the
    Gauss-Newton system (J_u^T J_u + P_u + mu diag) du = -g_u, a step accepted when
    the loss decreases (mu /= 3) or retried with mu *= 4. The step norm in posterior
    standard deviations, sqrt(du^T H_u du), is the convergence measure (`gtol`)."""
    n_valid = float(prob.n_valid)
    t0 = time.perf_counter()
    _residuals_and_jacobian.lower(jnp.exp(u0), prob, spec).compile()
    evaluate.lower(u0, prob).compile()
    compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    u = np.asarray(u0, float).reshape(-1)
    mu = 1e-3
    shape = np.shape(u0)
    dtype = jnp.result_type(prob.dt)
    to_j = lambda x: jnp.asarray(x.reshape(shape), dtype)  # noqa: E731
    for it in range(settings.max_iter):
        c = np.exp(u)
        r, jac = _residuals_and_jacobian(to_j(c), prob, spec)
        r = np.asarray(r, float)
        jac = np.asarray(jac, float).reshape(r.size, -1)
        vp, gp, hp = _prior_terms(spec.target, c)
        nll = 0.5 * float(r @ r) + vp
        value = nll / n_valid
        # chain rule to log space: dc/du = c
        g = (jac.T @ r + gp) * c
        h = (jac.T @ jac + hp) * np.outer(c, c)
        if not (np.all(np.isfinite(g)) and np.all(np.isfinite(h))):
            mon(it, u.reshape(shape), math.nan, math.nan)
            return None, compile_s, time.perf_counter() - t0
        dmat = np.diag(np.maximum(np.diag(h), 1e-12 * max(np.diag(h).max(), 1e-300)))
        accepted = False
        for _ in range(settings.max_linesearch_steps):
            try:
                du = -np.linalg.solve(h + mu * dmat, g)
            except np.linalg.LinAlgError:
                mu *= 4.0
                continue
            trial = float(evaluate(to_j(u + du), prob))
            if math.isfinite(trial) and trial <= value:
                accepted = True
                break
            mu *= 4.0
        step_std = float(np.sqrt(max(du @ h @ du, 0.0))) if accepted else 0.0
        stop = mon(it, u.reshape(shape), value, step_std if accepted else 0.0)
        if stop or not accepted:
            if not accepted and not stop:
                mon.status = "converged"
                mon.message = (f"no decreasing step after {settings.max_linesearch_steps} damping "
                               "increases (at the minimum to rounding)")
            return (None if mon.status == "diverged" else u.reshape(shape)), compile_s, \
                time.perf_counter() - t0
        u = u + du
        mu = max(mu / 3.0, 1e-9)
    return u.reshape(shape), compile_s, time.perf_counter() - t0


# --------------------------------------------------------------------------- identifiability
def information(phys, prob: Problem, spec: Spec) -> dict:
    """Fisher information of the target's values from the observations (forward-mode
    Jacobian of the weighted residuals), the prior's Hessian, the posterior covariance
    H^-1 (H = F + prior) and the model-resolution matrix R = H^-1 F.

    diag(R)[k] in [0, 1] is the share of knot k that the data determine (1: data
    alone; 0: prior alone). Units: the NLL (not divided by n_valid).

    **Returns:** dict of numpy arrays `fisher`, `prior`, `covariance`, `resolution`
    (diagonal), `std` (posterior std per value), `fisher_diag`.
    """
    phys = jnp.asarray(phys, jnp.result_type(prob.dt))
    r, jac = _residuals_and_jacobian(phys, prob, spec)
    jac = np.asarray(jac, float).reshape(r.shape[0], -1)
    fisher = jac.T @ jac
    _, _, prior = _prior_terms(spec.target, np.asarray(phys, float).reshape(-1))
    h = fisher + prior
    cov = np.linalg.pinv(h)
    res = cov @ fisher
    return dict(fisher=fisher, prior=prior, covariance=cov, resolution=np.diag(res).copy(),
                std=np.sqrt(np.clip(np.diag(cov), 0, None)), fisher_diag=np.diag(fisher).copy())


def spline_basis(table: aero_mod.AeroTable, alpha, interp: str = "cubic") -> np.ndarray:
    """Weights w (n_alpha, n_knots) with CD(alpha) = w @ cd_knots (the interpolation
    is linear in the table values)."""
    alpha = jnp.atleast_1d(jnp.asarray(alpha, table.alpha.dtype))

    def cd_at(cd):
        t = dataclasses.replace(table, cd=cd)
        itp = aero_mod.prepare(t, interp)
        return jax.vmap(lambda a: aero_mod.coefficients(itp, a)[0])(alpha)

    return np.asarray(jax.jacfwd(cd_at)(table.cd), float)


def visited_alpha(traj, valid=None) -> np.ndarray:
    """Angles of attack (rad) of all saved samples before landing (and `valid`)."""
    m = ~np.asarray(traj.landed)
    if valid is not None:
        m &= np.asarray(valid)
    return np.asarray(traj.alpha, float)[m]


def table_diagnostics(table_true, fitted, start, alpha_visits, info: dict, interp="cubic",
                      resolution_threshold: float = 0.5) -> dict:
    """Compare a fitted CD table with the truth where the sondes flew.

    **Arguments:**
    - `table_true`: `AeroTable` with the true CD (None when unknown); `fitted`,
      `start`: knot values (n,).
    - `alpha_visits`: visited angles of attack (rad), e.g. `visited_alpha`.
    - `info`: from `information`; `resolution_threshold`: a knot is *constrained*
      when diag(R) >= it (the data, not the prior, determine most of it).

    **Returns:** dict (JSON-able): knots in degrees, the visit histogram per knot
    (bins of one knot spacing centred on the knots), resolution, posterior std,
    constrained knot list and, with a truth, the errors: `rms_visited` (RMS of
    CD_fit(alpha) - CD_true(alpha) over the visited samples), `rms_constrained_knots`,
    `rms_all_knots`, `max_abs_visited`.
    """
    tab = table_true
    knots = np.degrees(np.asarray(tab.alpha if tab is not None else info["knots"], float))
    edges = np.concatenate([[knots[0] - 0.5 * (knots[1] - knots[0])],
                            0.5 * (knots[1:] + knots[:-1]),
                            [knots[-1] + 0.5 * (knots[-1] - knots[-2])]])
    a_deg = np.degrees(np.asarray(alpha_visits, float))
    hist, _ = np.histogram(np.clip(a_deg, edges[0], edges[-1] - 1e-9), bins=edges)
    res = np.asarray(info["resolution"], float)
    constrained = res >= resolution_threshold
    knots = np.round(knots, 6)
    out = dict(knots_deg=knots.tolist(), visits=hist.astype(int).tolist(),
               visit_fraction=(hist / max(hist.sum(), 1)).round(6).tolist(),
               alpha_visited_deg=dict(min=float(a_deg.min()), p01=float(np.percentile(a_deg, 1)),
                                      p50=float(np.median(a_deg)),
                                      p99=float(np.percentile(a_deg, 99)),
                                      max=float(a_deg.max()), n=int(a_deg.size)),
               resolution=res.round(6).tolist(), posterior_std=np.asarray(info["std"]).tolist(),
               resolution_threshold=resolution_threshold,
               constrained_knots_deg=knots[constrained].tolist(),
               unconstrained_knots_deg=knots[~constrained].tolist())
    if tab is not None:
        true = np.asarray(tab.cd, float)
        fitted = np.asarray(fitted, float)
        w = spline_basis(tab, np.asarray(alpha_visits), interp)
        err_v = w @ (fitted - true)
        out.update(rms_visited=float(np.sqrt(np.mean(err_v**2))),
                   max_abs_visited=float(np.max(np.abs(err_v))),
                   rms_constrained_knots=float(np.sqrt(np.mean((fitted - true)[constrained] ** 2)))
                   if constrained.any() else None,
                   rms_all_knots=float(np.sqrt(np.mean((fitted - true) ** 2))),
                   start_rms_visited=float(np.sqrt(np.mean((w @ (np.asarray(start) - true)) ** 2))))
    return out


# --------------------------------------------------------------------------- synthetic data
def synthetic_observations(sim, params_true, sigma_pos: float, sigma_vel: float, seed: int = 0,
                           release_times=None):
    """Noisy 2 Hz pseudo-observations from a simulation with the true parameters.

    **Arguments:**
    - `sim`: a `simconfig.Simulation` (model, wind, release, steps); `params_true`:
      the `SondeParams` that generate the data.
    - `sigma_pos` m, `sigma_vel` m/s: Gaussian noise std (independent per sample and
      component); `seed`: numpy RNG seed.

    **Returns:** `(Observations, Trajectory)` (the noiseless true trajectory too).
    """
    rt = sim.release_times if release_times is None else release_times
    tr = simulate(sim.model, params_true, sim.wind, rt, sim.release, sim.dt, sim.n_inner,
                  sim.n_save, sim.interp)
    rng = np.random.default_rng(seed)
    y = np.asarray(tr.y, float)
    valid = ~np.asarray(tr.landed)
    pos = y[..., 0:3] + sigma_pos * rng.standard_normal(y[..., 0:3].shape)
    vel = y[..., 3:6] + sigma_vel * rng.standard_normal(y[..., 3:6].shape)
    obs = make_observations(np.asarray(tr.t[0], float), pos, vel, np.asarray(rt, float), valid,
                            sigma_pos, sigma_vel)
    return obs, tr


def gust_wind(ustar: float = 1.7, z0: float = 0.03, sigma_u: float = 3.0, sigma_v: float = 2.0,
              sigma_w: float = 1.5, t_end: float = 600.0, z_top: float = 600.0, seed: int = 0,
              n_modes: int = 48, period_range=(2.0, 60.0), wavelength_range=(30.0, 600.0),
              dt: float = 0.1, dz: float = 5.0, dtype=None) -> wind_mod.GriddedWind:
    """A log-law mean wind plus smooth random gusts on a (time, height) grid.

    Each component is a sum of `n_modes` travelling cosines with random periods
    (log-uniform in `period_range`, s), vertical wavelengths (`wavelength_range`, m)
    and phases, amplitudes falling as period^(1/3) (a -5/3-like spectrum), scaled to
    the std `sigma_u`, `sigma_v`, `sigma_w` (m/s). Not a turbulence model (that is
    `dropjax.windfield`): a deterministic, differentiable test field that makes the
    relative wind, and so the angle of attack, vary.

    **Returns:** `GriddedWind` from t = 0 to `t_end` s, z = 0 to `z_top` m.
    """
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, t_end + 0.5 * dt, dt)
    z = np.arange(0.0, z_top + 0.5 * dz, dz)
    tt, zz = np.meshgrid(t, z, indexing="ij")
    u_mean = ustar / 0.4 * np.log(np.maximum(zz, z0) / z0)
    comps = []
    for sig in (sigma_u, sigma_v, sigma_w):
        per = np.exp(rng.uniform(np.log(period_range[0]), np.log(period_range[1]), n_modes))
        lam = np.exp(rng.uniform(np.log(wavelength_range[0]), np.log(wavelength_range[1]), n_modes))
        amp = per ** (1.0 / 3.0)
        ph = rng.uniform(0, 2 * np.pi, n_modes)
        sgn = rng.choice([-1.0, 1.0], n_modes)
        field = np.zeros_like(tt)
        for a, p, l_, f, s in zip(amp, per, lam, ph, sgn, strict=True):
            field += a * np.cos(2 * np.pi * (tt / p + s * zz / l_) + f)
        field *= sig / max(field.std(), 1e-12)
        comps.append(field)
    uvw = np.stack([u_mean + comps[0], comps[1], comps[2]], -1)
    arr = lambda x: jnp.asarray(x, dtype)  # noqa: E731
    return wind_mod.GriddedWind(uvw=arr(uvw), t0=arr(0.0), dt=arr(dt), z0=arr(0.0), dz=arr(dz))


# --------------------------------------------------------------------------- (c) m/(CD A)
def fit_mass_ratio(vz, rho, g: float = G, mask=None, accel=None) -> dict:
    """Effective K = m / (CD A) (kg m^-2) of a sonde from its fall rate, by least squares.

    A point object at terminal speed has |vz| = V_t = sqrt(2 (g + az) K / rho), so with
    s_i = sqrt(2 (g + az_i) / rho_i) (`fall.terminal_speed_k` at K = 1) the fall speeds are
    linear in sqrt(K): the least squares estimate is sqrt(K) = sum s |vz| / sum s^2 (closed
    form, jax, differentiable in the data; `d/dK` of the misfit is zero there). Vertical
    air motion is the residual; it is correlated along a profile, so `K_std` inflates the
    independent-sample error `K_std_iid` by sqrt((1 + r1) / (1 - r1)), r1 the residuals'
    lag-1 autocorrelation (an AR(1) effective sample size).

    **Arguments:**
    - `vz`: sonde vertical velocity, m/s, negative down (n,); `rho`: air density kg m^-3 (n,).
    - `g`: m s^-2; `mask`: (n,) bool samples to use (default: all finite);
      `accel`: optional sonde vertical acceleration az (n,), m s^-2. The autocorrelation
      is taken between neighbouring array entries: pass successive measurements
      (`mass_ratio_from_dataset` drops the unusable ones first).

    **Returns:** dict of jax scalars `K`, `K_std`, `K_std_iid`, `residual_lag1_corr`,
    `rms_residual` (m/s), `n`.
    """
    vz = jnp.asarray(vz)
    rho = jnp.asarray(rho, vz.dtype)
    m = jnp.isfinite(vz) & jnp.isfinite(rho) & (rho > 0)
    if mask is not None:
        m = m & jnp.asarray(mask, bool)
    if accel is not None:
        a = jnp.asarray(accel, vz.dtype)
        m = m & jnp.isfinite(a)
        geff = g + jnp.where(m, a, 0.0)
    else:
        geff = g + 0.0 * vz
    m = m & (geff > 0)
    speed = jnp.where(m, -vz, 0.0)
    s = jnp.where(m, fall.terminal_speed_k(1.0, jnp.where(m, rho, 1.0), jnp.where(m, geff, 1.0)),
                  0.0)
    n = jnp.sum(m)
    sq = jnp.sum(s * speed) / jnp.sum(s * s)
    res = jnp.where(m, speed - s * sq, 0.0)
    var = jnp.sum(res * res) / jnp.maximum(n - 1, 1)
    sq_std = jnp.sqrt(var / jnp.sum(s * s))
    # vertical air motion is correlated along the fall: inflate by the AR(1) effective
    # sample size n_eff = n (1 - r1) / (1 + r1), r1 the lag-1 residual autocorrelation
    pair = m[1:] & m[:-1]
    r1 = jnp.sum(jnp.where(pair, res[1:] * res[:-1], 0.0)) / jnp.maximum(jnp.sum(res * res), 1e-30)
    r1 = jnp.clip(r1, 0.0, 0.999)
    inflate = jnp.sqrt((1.0 + r1) / (1.0 - r1))
    return dict(K=sq * sq, K_std=2.0 * sq * sq_std * inflate, K_std_iid=2.0 * sq * sq_std,
                residual_lag1_corr=r1, rms_residual=jnp.sqrt(var), n=n)


def synthetic_fall_profile(mass_kg: float = SONDES["RD41"]["mass"],
                           chute_area_m2: float = SONDES["RD41"]["area"],
                           drag_coef: float = SONDES["RD41"]["cd"],
                           true_drag_coef: float | None = None,
                           z_top: float = 10000.0, dt: float = 0.25, w_sigma: float = 0.5,
                           w_scale_s: float = 20.0, rh: float = 0.6, g: float = G,
                           seed: int = 0):
    """A synthetic measured fall in the readers' layout (an xarray Dataset): a point
    object at terminal speed through the ISA atmosphere (moist density), with
    correlated vertical air motion (std `w_sigma`, an AR(1) of time scale `w_scale_s`).

    The file's attributes carry the nominal setting (`mass_kg`, `chute_area_m2`,
    `drag_coef`); the fall uses `true_drag_coef` (default: the nominal), so the true
    K = mass / (true_drag_coef area) is known: `attrs['K_true']`.
    """
    import xarray as xr

    from . import atmosphere

    cd_true = drag_coef if true_drag_coef is None else true_drag_coef
    k_true = fall.mass_ratio(mass_kg, cd_true, chute_area_m2)
    rng = np.random.default_rng(seed)
    a = math.exp(-dt / w_scale_s)
    zg = np.linspace(0.0, z_top, int(z_top / 5.0) + 2)   # density looked up on a 5 m grid
    pg, tg = atmosphere.standard_atmosphere(zg)
    vt_g = fall.terminal_speed_k(k_true, atmosphere.rho_moist(pg, tg, rh), g)
    z, w, zs, ws = z_top, 0.0, [], []
    while z > 0.0:
        zs.append(z)
        ws.append(w)
        z += dt * (w - float(np.interp(z, zg, vt_g)))
        w = a * w + math.sqrt(1 - a * a) * w_sigma * rng.standard_normal()
    z, w = np.array(zs), np.array(ws)
    p, T = atmosphere.standard_atmosphere(z)
    vz = w - fall.terminal_speed_k(k_true, atmosphere.rho_moist(p, T, rh), g)
    t = np.arange(z.size) * dt
    ds = xr.Dataset({"z": ("time", z, {"units": "m"}), "p": ("time", p, {"units": "Pa"}),
                     "T": ("time", T, {"units": "K"}),
                     "rh": ("time", np.full(z.size, rh), {"units": "1"}),
                     "vz": ("time", vz, {"units": "m s-1"})},
                    coords={"time": ("time", t, {"units": "s"})})
    ds.attrs = dict(mass_kg=mass_kg, chute_area_m2=chute_area_m2, drag_coef=drag_coef,
                    K_true=k_true, true_drag_coef=cd_true, sonde_id="synthetic")
    return ds


def _check_profile_units(ds):
    med = lambda v: float(np.nanmedian(np.asarray(ds[v].values, float)))  # noqa: E731
    for v in ("vz", "p", "T"):
        if v not in ds.variables:
            raise ObservationError(f"sonde dataset: variable {v!r} missing (need vz m/s, p Pa, "
                                   "T K)")
        if not np.isfinite(np.asarray(ds[v].values, float)).any():
            raise ObservationError(f"sonde dataset: {v} has no finite value")
    p, T, vz = med("p"), med("T"), med("vz")
    if not 5.0e3 <= p <= 1.2e5:
        hint = " (looks like hPa)" if 50 <= p <= 1200 else ""
        raise ObservationError(f"sonde dataset: median p = {p:.4g}: pressure must be in Pa{hint}")
    if not 150.0 <= T <= 350.0:
        hint = " (looks like degC)" if -100 <= T <= 60 else ""
        raise ObservationError(f"sonde dataset: median T = {T:.4g}: temperature must be in K{hint}")
    if not -100.0 < vz < -1.0:
        raise ObservationError(f"sonde dataset: median vz = {vz:.4g}: a falling sonde has vz "
                               "between -100 and -1 m/s (negative down; check units and sign)")
    if "rh" in ds.variables and np.isfinite(np.asarray(ds["rh"].values, float)).any():
        rh = float(np.nanmax(np.asarray(ds["rh"].values, float)))
        if rh > 1.5:
            raise ObservationError(f"sonde dataset: max rh = {rh:.4g}: relative humidity must be a "
                                   "fraction 0-1 (looks like percent)")


def mass_ratio_from_dataset(ds, density: str = "moist", skip_s: float = 10.0,
                            min_speed: float = 2.0, g: float = G,
                            use_accel: bool = False) -> dict:
    """Fitted and nominal m/(CD A) of a measured sonde (a per-sonde xarray Dataset in
    the readers' layout: `vz` m/s negative down, `p` Pa, `T` K, `rh` 0-1, attrs
    `mass_kg`, `chute_area_m2`, `drag_coef`; time in s since release).

    **Arguments:**
    - `density`: 'moist' (p, T, rh) or 'dry' (ASPEN's p / (R_d T)).
    - `skip_s`: leave out the first seconds after release (parachute opening, not yet
      at terminal speed); `min_speed`: leave out samples falling slower (the splash).
    - `use_accel`: include the sonde's vertical acceleration d vz / dt (noisy in
      measured data, so off by default).

    **Returns:** dict: `K_fit`, `K_std`, `K_nominal` (= mass / (drag_coef area)),
    `ratio` (fit / nominal), `cd_effective` (= mass / (K_fit area), the CD that gives
    the measured fall with the nominal mass and area), `rms_residual` m/s, `n`, and the
    settings used.
    """
    from . import atmosphere

    _check_profile_units(ds)
    if density not in ("moist", "dry"):
        raise CalibrationError(f"density = {density!r}: choose 'moist' or 'dry'")
    vz = np.asarray(ds["vz"].values, float)
    p = np.asarray(ds["p"].values, float)
    T = np.asarray(ds["T"].values, float)
    if density == "moist" and "rh" in ds.variables:
        rh = np.asarray(ds["rh"].values, float)
        rh = np.where(np.isfinite(rh), rh, 0.0)
        rho = atmosphere.rho_moist(p, T, np.clip(rh, 0.0, 1.0))
    else:
        rho = atmosphere.rho_dry(p, T)
    t = np.asarray(ds["time"].values, float)
    mask = (t >= skip_s) & (vz < -min_speed)
    accel = None
    if use_accel:
        ok = np.isfinite(vz)
        accel = np.full_like(vz, np.nan)
        if ok.sum() > 2:
            accel[ok] = np.gradient(vz[ok], t[ok])
    # keep only the usable samples, in order: the residuals' lag-1 autocorrelation is then
    # taken between successive measurements (QC files interleave missing samples)
    keep = mask & np.isfinite(vz) & np.isfinite(rho)
    if accel is not None:
        keep &= np.isfinite(accel)
        accel = accel[keep]
    if keep.sum() < 10:
        raise ObservationError(f"sonde dataset: only {int(keep.sum())} usable samples (finite vz, "
                               f"p, T after skip_s = {skip_s} s, falling faster than {min_speed} "
                               "m/s); need >= 10")
    r = fit_mass_ratio(vz[keep], rho[keep], g=g, accel=accel)
    a = ds.attrs
    mass, area, cd = (float(a.get(k, np.nan)) for k in ("mass_kg", "chute_area_m2", "drag_coef"))
    k_nom = fall.mass_ratio(mass, cd, area) if cd > 0 and area > 0 else float("nan")
    k_fit = float(r["K"])
    return dict(K_fit=k_fit, K_std=float(r["K_std"]), K_std_iid=float(r["K_std_iid"]),
                residual_lag1_corr=float(r["residual_lag1_corr"]), K_nominal=k_nom,
                ratio=k_fit / k_nom,
                cd_effective=mass / (k_fit * area) if area > 0 else float("nan"),
                rms_residual=float(r["rms_residual"]), n=int(r["n"]), density=density,
                skip_s=skip_s, mass_kg=mass, chute_area_m2=area, drag_coef=cd,
                sonde_id=str(a.get("sonde_id", "")))


# --------------------------------------------------------------------------- sensitivity
def profile(traj, z_grid, quantity: str = "vx") -> jax.Array:
    """A quantity of each drop interpolated to heights `z_grid` (m), shape
    (n_drops, n_z): 'vx', 'vy' (sonde horizontal velocity), 'speed' (horizontal
    speed) or 'alpha' (rad). Samples after landing are excluded (their heights are
    pushed below ground so the interpolation never uses them). Differentiable."""
    z = traj.y[..., 2]
    idx = {"vx": 3, "vy": 4}
    if quantity in idx:
        q = traj.y[..., idx[quantity]]
    elif quantity == "speed":
        q = jnp.hypot(traj.y[..., 3], traj.y[..., 4])
    elif quantity == "alpha":
        q = traj.alpha
    else:
        raise CalibrationError(f"quantity = {quantity!r}: choose 'vx', 'vy', 'speed' or 'alpha'")
    n = z.shape[-1]
    below = -1.0e3 - jnp.arange(n, dtype=z.dtype)
    z = jnp.where(traj.landed, below, z)
    zg = jnp.asarray(z_grid, z.dtype)
    return jax.vmap(lambda zz, qq: jnp.interp(zg, zz[::-1], qq[::-1]))(z, q)


def sensitivity(model, params, wind, release_times, release, dt, n_inner, n_save, z_grid,
                wrt: str = "inertia", quantity: str = "vx", interp: str = "cubic") -> dict:
    """Derivative of a height profile with respect to the inertia or the CD knots, by
    forward-mode autodiff through the ensemble.

    **Arguments:** the simulation inputs (as `simulate_ensemble`), `z_grid` (m),
    `wrt` 'inertia' (a JVP, one tangent) or 'cd_table' (`jacfwd`, one tangent per
    knot), `quantity` as `profile`.

    **Returns:** dict with `value` (n_drops, n_z) and `jac`: (n_drops, n_z) for
    inertia (per kg m^2), (n_drops, n_z, n_knots) for the table.
    """
    def prof(p):
        tr = simulate(model, p, wind, release_times, release, dt, n_inner, n_save, interp)
        return profile(tr, z_grid, quantity)

    if wrt == "inertia":
        f = lambda i: prof(dataclasses.replace(params, inertia=i))  # noqa: E731
        val, jac = jax.jvp(f, (params.inertia,), (jnp.ones_like(params.inertia),))
    elif wrt == "cd_table":
        def f(c):
            return prof(dataclasses.replace(params, aero=dataclasses.replace(params.aero, cd=c)))

        val = f(params.aero.cd)
        jac = jax.jacfwd(f)(params.aero.cd)
    else:
        raise CalibrationError(f"wrt = {wrt!r}: choose 'inertia' or 'cd_table'")
    return dict(value=val, jac=jac)
