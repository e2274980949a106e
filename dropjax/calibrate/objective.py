"""The calibration objective: simulate the ensemble with the target's values, compare.

`build_problem` splits a simulation and its observations into a static `Spec` (shapes and
switches) and an array `Problem` (a pytree passed into jitted code). `loss` is the Gaussian
negative log-likelihood per valid sample over the samples before landing (observed and
simulated), plus the target's prior; `loss_and_grad` differentiates it in one reverse pass
through every RK4 step (`jax.checkpoint` per saved interval bounds the memory) and
`residuals_and_jacobian` gives the forward-mode Jacobian for Gauss-Newton and the information.
"""

from __future__ import annotations

import dataclasses
from functools import partial
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np

from .. import integrate, models
from .ensemble import simulate
from .observations import CalibrationError, ObservationError, Observations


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
    """`(loss, d loss / d phys)` in one jitted reverse-mode pass (`spec` static)."""
    return jax.value_and_grad(loss)(phys, prob, spec)


def finite_difference(f: Callable, x, direction, h: float) -> jax.Array:
    """Central finite difference (f(x + h d) - f(x - h d)) / (2 h)."""
    return (f(x + h * direction) - f(x - h * direction)) / (2.0 * h)



@partial(jax.jit, static_argnames=("spec",))
def residuals_and_jacobian(phys, prob: Problem, spec: Spec):
    """Flattened weighted residuals r and their Jacobian d r / d phys (forward mode)."""
    def rvec(c):
        r, _ = residuals(c, prob, spec)
        r = r.reshape(-1)
        return r, r

    jac, r = jax.jacfwd(rvec, has_aux=True)(phys)
    return r, jac

