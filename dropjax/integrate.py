"""Classical RK4 in `lax.scan`, fine steps inside coarse saves, and the ensemble.

`simulate_drop` integrates ONE sonde released at time `t_release`: an outer
scan over `n_save` saved samples, each an inner scan of `n_inner` RK4 steps of
`dt` (0.05 s x 10 = 2 Hz by default). A sonde that reaches the ground is
frozen by a mask (never a branch) and its landing time is interpolated within
the step. `simulate_ensemble` is ONE jitted call, vmapped over release times;
`simulate_ensemble_per_drop` also vmaps over a per-drop `Release` (e.g. a different
initial tilt per drop, `release.alpha0_spread_deg`); `simulate_batch` vmaps over whole
sondes (parameters, air, wind, release, ground).

Shapes and switches (`model`, `n_inner`, `n_save`) are static; every physical
value (params, wind, dt, release height...) is a traced array, so changing a
value does not retrace.
"""

from __future__ import annotations

import dataclasses
from functools import partial

import jax
import jax.numpy as jnp

from . import aero as aero_mod


def rk4_step(f, t, y, dt):
    """One classical 4th-order Runge-Kutta step of dy/dt = f(t, y)."""
    k1 = f(t, y)
    k2 = f(t + 0.5 * dt, y + 0.5 * dt * k1)
    k3 = f(t + 0.5 * dt, y + 0.5 * dt * k2)
    k4 = f(t + dt, y + dt * k3)
    return y + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Release:
    """How a sonde starts (arrays): height `z` m; vertical velocity relative to the
    air `vz_offset` m/s (negative = already falling; 0 = moving with the air,
    zero relative wind); initial angle of attack `alpha0` rad (alternative model)."""

    z: jax.Array
    vz_offset: jax.Array
    alpha0: jax.Array


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Trajectory:
    """Saved samples of one drop (leading ensemble axis when vmapped).

    - `t`: time since release, s, (n_save,).
    - `y`: state, (n_save, n_state) in the model's `state_names` order.
    - `accel`: sonde acceleration (3), `wind`: wind at the sonde (3), (n_save, 3).
    - `cd`: effective drag coefficient; `alpha`: angle of attack rad (zeros for
      the point model), (n_save,).
    - `landed`: True from the first sample at or after landing, (n_save,).
    - `t_land`: landing time since release (inf if it never landed), scalar.
    """

    t: jax.Array
    y: jax.Array
    accel: jax.Array
    wind: jax.Array
    cd: jax.Array
    alpha: jax.Array
    landed: jax.Array
    t_land: jax.Array


def simulate_drop(model, params, wind, t_release, release: Release, dt, n_inner: int,
                  n_save: int, z_ground=0.0, checkpoint: bool = False) -> Trajectory:
    """Integrate one drop. `params.aero` must be prepared (`aero.prepare`).

    With `checkpoint=True` each saved interval is rematerialised in the backward
    pass (`jax.checkpoint`): reverse-mode memory holds one carry per saved sample
    instead of every RK4 stage of every step (about 4 x n_inner times less).
    """
    f = lambda tau, y: model.rhs(t_release + tau, y, params, wind)  # noqa: E731
    y0 = model.init(params, wind, t_release, release.z, release.vz_offset, release.alpha0)
    dtype = y0.dtype
    dt = jnp.asarray(dt, dtype)

    def inner(carry, _):
        k, y, landed, t_land = carry
        tau = k * dt
        y_new = rk4_step(f, tau, y, dt)
        hit = (~landed) & (y_new[2] <= z_ground)
        frac = jnp.clip((y[2] - z_ground) / jnp.where(hit, y[2] - y_new[2], 1.0), 0.0, 1.0)
        t_land = jnp.where(hit, tau + frac * dt, t_land)
        y = jnp.where(landed, y, y_new)
        return (k + 1, y, landed | hit, t_land), None

    def outer(carry, _):
        k, y, landed, t_land = carry
        tau = k * dt
        diag = model.diagnostics(t_release + tau, y, params, wind)
        out = (tau, y, diag["accel"], diag["wind"], diag["cd"],
               diag.get("alpha", jnp.zeros((), dtype)), landed)
        carry, _ = jax.lax.scan(inner, carry, None, length=n_inner)
        return carry, out

    if checkpoint:
        outer = jax.checkpoint(outer)

    init = (jnp.zeros((), jnp.int32), y0, jnp.zeros((), bool), jnp.asarray(jnp.inf, dtype))
    (_, _, _, t_land), (tau, y, acc, w, cd, alpha, landed) = jax.lax.scan(
        outer, init, None, length=n_save)
    return Trajectory(t=tau, y=y, accel=acc, wind=w, cd=cd, alpha=alpha, landed=landed,
                      t_land=t_land)


@partial(jax.jit, static_argnames=("model", "n_inner", "n_save", "interp", "checkpoint"))
def simulate_ensemble(model, params, wind, release_times, release: Release, dt, n_inner: int,
                      n_save: int, interp: str = "cubic", checkpoint: bool = False) -> Trajectory:
    """All drops in one jitted call: `simulate_drop` vmapped over `release_times`.

    **Arguments:**
    - `model`: a model from `dropjax.models.get_model` (static).
    - `params`: `SondeParams` with an `AeroTable` (prepared here, once).
    - `wind`: any wind pytree, `wind(t, z) -> (3,)`.
    - `release_times`: (n_drops,) s; `release`: `Release`; `dt`: RK4 step, s.
    - `n_inner`: RK4 steps per saved sample; `n_save`: saved samples (static).
    - `interp`: coefficient interpolation, 'cubic' or 'linear' (static).
    - `checkpoint`: rematerialise saved intervals in reverse mode (static; see
      `simulate_drop`). Forward results are identical.

    **Returns:** `Trajectory` with a leading (n_drops,) axis.
    """
    p = dataclasses.replace(params, aero=aero_mod.prepare(params.aero, interp))
    one = lambda tr: simulate_drop(model, p, wind, tr, release, dt, n_inner, n_save,  # noqa: E731
                                   checkpoint=checkpoint)
    return jax.vmap(one)(release_times)


def release_is_per_drop(release: Release) -> bool:
    """True when any leaf of `release` is an array with a drop axis (not a scalar)."""
    return any(jnp.ndim(x) > 0 for x in jax.tree_util.tree_leaves(release))


@partial(jax.jit, static_argnames=("model", "n_inner", "n_save", "interp", "checkpoint"))
def simulate_ensemble_per_drop(model, params, wind, release_times, release: Release, dt,
                               n_inner: int, n_save: int, interp: str = "cubic",
                               checkpoint: bool = False) -> Trajectory:
    """All drops in one jitted call, each with its own release: `simulate_drop` vmapped over
    (release time, release).

    **Arguments:** as `simulate_ensemble`; every leaf of `release` is a scalar (shared) or
    an (n_drops,) array (one value per drop, e.g. `alpha0`), broadcast to (n_drops,).

    **Returns:** `Trajectory` with a leading (n_drops,) axis.
    """
    p = dataclasses.replace(params, aero=aero_mod.prepare(params.aero, interp))
    n = release_times.shape[0]
    rel = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (n,)), release)

    def one(tr, r):
        return simulate_drop(model, p, wind, tr, r, dt, n_inner, n_save, checkpoint=checkpoint)

    return jax.vmap(one)(release_times, rel)


@partial(jax.jit, static_argnames=("model", "n_inner", "n_save", "interp", "checkpoint"))
def simulate_batch(model, params, wind, release_times, release: Release, z_ground, dt,
                   n_inner: int, n_save: int, interp: str = "cubic",
                   checkpoint: bool = False) -> Trajectory:
    """Different sondes in one jitted call: each with its own parameters, air, drag law, wind,
    release and ground height (the replay of measured falls).

    **Arguments:** as `simulate_ensemble`, except that every leaf of `params`, `wind` and
    `release`, and `release_times` and `z_ground` (m, where each sonde lands), has a leading
    (n_sondes,) axis (pad per-sonde tables, e.g. soundings, to one length first). `dt` and
    the static sizes are shared.

    **Returns:** `Trajectory` with a leading (n_sondes,) axis.
    """
    def one(p, w, tr, rel, zg):
        p = dataclasses.replace(p, aero=aero_mod.prepare(p.aero, interp))
        return simulate_drop(model, p, w, tr, rel, dt, n_inner, n_save, z_ground=zg,
                             checkpoint=checkpoint)

    return jax.vmap(one)(params, wind, release_times, release, z_ground)
