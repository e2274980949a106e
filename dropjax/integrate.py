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


def _drop_start(model, params, wind, t_release, release: Release, dt):
    """One drop's right-hand side in time since release, its initial state and `dt`."""
    f = lambda tau, y: model.rhs(t_release + tau, y, params, wind)  # noqa: E731
    y0 = model.init(params, wind, t_release, release.z, release.vz_offset, release.alpha0)
    return f, y0, jnp.asarray(dt, y0.dtype)


def _steps(f, carry, dt, n_inner: int, z_ground):
    """`n_inner` masked RK4 steps of one drop; `carry` = (k, y, landed, t_land), k the step
    count since release. A landed sonde is frozen; its landing time is interpolated in the step.

    The right-hand side is one nested `jit` of `f`, traced (and batched, under `vmap`) once for
    the four RK4 stages instead of four times: tracing the ensemble is most of a warm run's
    `compile_s`; XLA inlines the calls."""
    f_once = jax.jit(f)

    def inner(carry, _):
        k, y, landed, t_land = carry
        tau = k * dt
        y_new = rk4_step(f_once, tau, y, dt)
        hit = (~landed) & (y_new[2] <= z_ground)
        frac = jnp.clip((y[2] - z_ground) / jnp.where(hit, y[2] - y_new[2], 1.0), 0.0, 1.0)
        t_land = jnp.where(hit, tau + frac * dt, t_land)
        y = jnp.where(landed, y, y_new)
        return (k + 1, y, landed | hit, t_land), None

    return jax.lax.scan(inner, carry, None, length=n_inner)[0]


def _saved(model, params, wind, t_release, tau, y, landed, dtype):
    """What a saved sample holds, in `Trajectory` order after `t`."""
    diag = model.diagnostics(t_release + tau, y, params, wind)
    return (tau, y, diag["accel"], diag["wind"], diag["cd"],
            diag.get("alpha", jnp.zeros((), dtype)), landed)


def simulate_drop(model, params, wind, t_release, release: Release, dt, n_inner: int,
                  n_save: int, z_ground=0.0, checkpoint: bool = False) -> Trajectory:
    """Integrate one drop. `params.aero` must be prepared (`aero.prepare`).

    Every one of the `n_save x n_inner` steps is taken (a landed sonde is frozen by a mask):
    a plain `lax.scan`, differentiable in forward and reverse mode. The ensembles
    (`simulate_ensemble`, ...) give the same result but, by default, stop once all their
    sondes have landed (`early_exit`).

    With `checkpoint=True` each saved interval is rematerialised in the backward
    pass (`jax.checkpoint`): reverse-mode memory holds one carry per saved sample
    instead of every RK4 stage of every step (about 4 x n_inner times less).
    """
    f, y0, dt = _drop_start(model, params, wind, t_release, release, dt)
    dtype = y0.dtype

    def outer(carry, _):
        k, y, landed, _ = carry
        out = _saved(model, params, wind, t_release, k * dt, y, landed, dtype)
        return _steps(f, carry, dt, n_inner, z_ground), out

    if checkpoint:
        outer = jax.checkpoint(outer)

    init = (jnp.zeros((), jnp.int32), y0, jnp.zeros((), bool), jnp.asarray(jnp.inf, dtype))
    (_, _, _, t_land), (tau, y, acc, w, cd, alpha, landed) = jax.lax.scan(
        outer, init, None, length=n_save)
    return Trajectory(t=tau, y=y, accel=acc, wind=w, cd=cd, alpha=alpha, landed=landed,
                      t_land=t_land)


# --- the ensemble: one masked scan per drop (differentiable), or stop when all have landed ---
#
# `_ensemble` runs `simulate_drop` for a batch, vmapped with `axes` = the in_axes of (params,
# wind, release_times, release, z_ground). With `early_exit` (the default of the public
# functions) the forward run is `_until_landed`: the same steps, vmapped, in a `lax.while_loop`
# over saved intervals that stops as soon as every sonde of the batch (of each device's block,
# when sharded) is on the ground; the saves after that hold the frozen state, as the masked
# scan would. That skips the steps a masked scan spends on landed sondes (36 % of them in the
# paper's 80 s runs; docs/performance.md has the measured gain). A `while_loop` has no
# reverse-mode derivative, so derivatives go through a `custom_jvp` whose rule is the JVP of
# `_skipping_scan`: the same saved intervals in a `lax.scan` whose step skips (`lax.cond`)
# once all have landed. `jax.jvp`/`jacfwd` and `jax.grad` (which transposes that JVP) see a
# differentiable scan with the masked scan's numbers (a landed sonde's state is frozen, so
# its tangent passes a skipped interval unchanged, as through the masked steps), and
# forward mode skips the landed intervals' tangent work as the forward run skips theirs.


def _ensemble(model, params, wind, release_times, release, z_ground, dt, n_inner: int,
              n_save: int, checkpoint: bool, axes: tuple, early_exit: bool) -> Trajectory:
    args = (params, wind, release_times, release, z_ground, dt)
    if early_exit:
        return _until_landed_jvp((model, n_inner, n_save, checkpoint, axes), *args)
    return _masked_scan((model, n_inner, n_save, checkpoint, axes), *args)


def _masked_scan(static, params, wind, release_times, release, z_ground, dt) -> Trajectory:
    model, n_inner, n_save, checkpoint, axes = static

    def one(p, w, tr, rel, zg):
        return simulate_drop(model, p, w, tr, rel, dt, n_inner, n_save, z_ground=zg,
                             checkpoint=checkpoint)

    return jax.vmap(one, in_axes=axes)(params, wind, release_times, release, z_ground)


def _batch_start(model, axes, params, wind, release_times, release, dt):
    """The batch's initial states (n, n_state) and `dt` in their dtype."""
    pa, wa, ta, ra, _ = axes

    def start(p, w, tr, rel):
        _, y0, _ = _drop_start(model, p, w, tr, rel, dt)
        return y0

    y0 = jax.vmap(start, in_axes=(pa, wa, ta, ra))(params, wind, release_times, release)
    return y0, jnp.asarray(dt, y0.dtype)


def _batch_interval(model, n_inner: int, axes, dt):
    """One saved interval (`n_inner` masked steps) of every drop of the batch, from step
    count `k`: `(params, wind, release_times, release, z_ground, k, y, landed, t_land) ->
    (y, landed, t_land)`."""
    pa, wa, ta, ra, za = axes

    def interval(p, w, tr, rel, zg, k, y, landed, t_land):  # one drop, one saved interval
        f, _, _ = _drop_start(model, p, w, tr, rel, dt)
        return _steps(f, (k, y, landed, t_land), dt, n_inner, zg)[1:]

    return jax.vmap(interval, in_axes=(pa, wa, ta, ra, za, None, 0, 0, 0))


def _batch_trajectory(model, n_inner: int, n_save: int, axes, params, wind, release_times,
                      ys, ls, t_land, dt) -> Trajectory:
    """The `Trajectory` of saved states `ys` (n_save, n, n_state) and landed flags `ls`
    (n_save, n), save-major as the loops fill them: the diagnostics are evaluated after the
    loop, all saves at once (1/(4 n_inner) of the work of the steps)."""
    pa, wa, ta, _, _ = axes
    dtype = ys.dtype
    tau = jnp.arange(n_save, dtype=jnp.int32) * n_inner * dt       # = k * dt, as in the scan

    def diagnose(p, w, tr, y_saves, l_saves):  # one drop, all saves
        return jax.vmap(lambda tau_, y_, l_: _saved(model, p, w, tr, tau_, y_, l_, dtype))(
            tau, y_saves, l_saves)

    t, y_out, acc, wd, cd, alpha, lnd = jax.vmap(diagnose, in_axes=(pa, wa, ta, 0, 0))(
        params, wind, release_times, ys.swapaxes(0, 1), ls.swapaxes(0, 1))
    return Trajectory(t=t, y=y_out, accel=acc, wind=wd, cd=cd, alpha=alpha, landed=lnd,
                      t_land=t_land)


def _until_landed(static, params, wind, release_times, release, z_ground, dt) -> Trajectory:
    """`_masked_scan`'s result, integrating saved intervals only until all sondes have landed."""
    model, n_inner, n_save, _, axes = static
    n = release_times.shape[0]
    y0, dt = _batch_start(model, axes, params, wind, release_times, release, dt)
    dtype = y0.dtype
    interval = _batch_interval(model, n_inner, axes, dt)

    def body(c):
        s, y, landed, t_land, ys, ls = c
        ys = jax.lax.dynamic_update_index_in_dim(ys, y, s, 0)     # save-major: in place
        ls = jax.lax.dynamic_update_index_in_dim(ls, landed, s, 0)
        y, landed, t_land = interval(params, wind, release_times, release, z_ground,
                                     s * n_inner, y, landed, t_land)
        return s + 1, y, landed, t_land, ys, ls

    def cond(c):
        return (c[0] < n_save) & ~jnp.all(c[2])

    init = (jnp.zeros((), jnp.int32), y0, jnp.zeros((n,), bool), jnp.full((n,), jnp.inf, dtype),
            jnp.zeros((n_save,) + y0.shape, dtype), jnp.zeros((n_save, n), bool))
    s_end, y, _, t_land, ys, ls = jax.lax.while_loop(cond, body, init)
    # saves from s_end on (only if all landed early): the frozen state, landed
    after = (jnp.arange(n_save) >= s_end)[:, None]
    ys = jnp.where(after[..., None], y[None], ys)
    ls = ls | after
    return _batch_trajectory(model, n_inner, n_save, axes, params, wind, release_times, ys, ls,
                             t_land, dt)


def _skipping_scan(static, params, wind, release_times, release, z_ground, dt) -> Trajectory:
    """`_until_landed`'s result as a `lax.scan` over saved intervals whose step is a
    `lax.cond` that skips the interval once every sonde has landed.

    Differentiable in both modes (a `while_loop` has no reverse mode), and under `jax.jvp` /
    `jacfwd` the skipped intervals cost no tangent work either: the predicate depends on the
    primal only, so it stays a real branch when `jacfwd` vmaps over tangent directions (a
    masked scan spends every step on every landed sonde, in every direction). When an outer
    `vmap` batches the predicate itself, `cond` becomes a select and this is the masked scan's
    cost again, no more. `checkpoint` rematerialises each interval in reverse mode."""
    model, n_inner, n_save, checkpoint, axes = static
    n = release_times.shape[0]
    y0, dt = _batch_start(model, axes, params, wind, release_times, release, dt)
    interval = _batch_interval(model, n_inner, axes, dt)

    def step(c, s):
        y, landed, _ = c
        go = lambda c_: interval(params, wind, release_times, release, z_ground,  # noqa: E731
                                 s * n_inner, *c_)
        return jax.lax.cond(jnp.all(landed), lambda c_: c_, go, c), (y, landed)

    if checkpoint:
        step = jax.checkpoint(step)
    init = (y0, jnp.zeros((n,), bool), jnp.full((n,), jnp.inf, y0.dtype))
    (_, _, t_land), (ys, ls) = jax.lax.scan(step, init, jnp.arange(n_save, dtype=jnp.int32))
    return _batch_trajectory(model, n_inner, n_save, axes, params, wind, release_times, ys, ls,
                             t_land, dt)


_until_landed_jvp = jax.custom_jvp(_until_landed, nondiff_argnums=(0,))


@_until_landed_jvp.defjvp
def _until_landed_rule(static, primals, tangents):
    return jax.jvp(partial(_skipping_scan, static), primals, tangents)


_STATIC = ("model", "n_inner", "n_save", "interp", "checkpoint", "early_exit")


@partial(jax.jit, static_argnames=_STATIC)
def simulate_ensemble(model, params, wind, release_times, release: Release, dt, n_inner: int,
                      n_save: int, interp: str = "cubic", checkpoint: bool = False,
                      early_exit: bool = True) -> Trajectory:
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
    - `early_exit`: stop integrating once every drop has landed (static, default True); the
      remaining saves hold the frozen state, as with `False` (every step taken, masked).
      Same results; derivatives (`jax.grad`, `jax.jvp`, `jacfwd`) go through a
      differentiable scan with the masked scan's numbers that skips the intervals after all
      have landed (`_skipping_scan`).

    **Returns:** `Trajectory` with a leading (n_drops,) axis.
    """
    p = dataclasses.replace(params, aero=aero_mod.prepare(params.aero, interp))
    return _ensemble(model, p, wind, release_times, release, 0.0, dt, n_inner, n_save,
                     checkpoint, (None, None, 0, None, None), early_exit)


def release_is_per_drop(release: Release) -> bool:
    """True when any leaf of `release` is an array with a drop axis (not a scalar)."""
    return any(jnp.ndim(x) > 0 for x in jax.tree_util.tree_leaves(release))


@partial(jax.jit, static_argnames=_STATIC)
def simulate_ensemble_per_drop(model, params, wind, release_times, release: Release, dt,
                               n_inner: int, n_save: int, interp: str = "cubic",
                               checkpoint: bool = False, early_exit: bool = True) -> Trajectory:
    """All drops in one jitted call, each with its own release: `simulate_drop` vmapped over
    (release time, release).

    **Arguments:** as `simulate_ensemble`; every leaf of `release` is a scalar (shared) or
    an (n_drops,) array (one value per drop, e.g. `alpha0`), broadcast to (n_drops,).

    **Returns:** `Trajectory` with a leading (n_drops,) axis.
    """
    p = dataclasses.replace(params, aero=aero_mod.prepare(params.aero, interp))
    n = release_times.shape[0]
    rel = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (n,)), release)
    return _ensemble(model, p, wind, release_times, rel, 0.0, dt, n_inner, n_save, checkpoint,
                     (None, None, 0, 0, None), early_exit)


@partial(jax.jit, static_argnames=_STATIC)
def simulate_batch(model, params, wind, release_times, release: Release, z_ground, dt,
                   n_inner: int, n_save: int, interp: str = "cubic",
                   checkpoint: bool = False, early_exit: bool = True) -> Trajectory:
    """Different sondes in one jitted call: each with its own parameters, air, drag law, wind,
    release and ground height (the replay of measured falls).

    **Arguments:** as `simulate_ensemble`, except that every leaf of `params`, `wind` and
    `release`, and `release_times` and `z_ground` (m, where each sonde lands), has a leading
    (n_sondes,) axis (pad per-sonde tables, e.g. soundings, to one length first). `dt` and
    the static sizes are shared.

    **Returns:** `Trajectory` with a leading (n_sondes,) axis.
    """
    p = dataclasses.replace(params, aero=jax.vmap(partial(aero_mod.prepare, interp=interp))(
        params.aero))
    return _ensemble(model, p, wind, release_times, release, z_ground, dt, n_inner, n_save,
                     checkpoint, (0, 0, 0, 0, 0), early_exit)
