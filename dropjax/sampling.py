"""Pseudo-observations from simulated trajectories: 2 Hz samples and derivatives.

A sonde measures its position (GPS) at 2 Hz; velocities and accelerations are
the simulation's true values (`true`), first-order backward differences of the
sampled positions (`fd`), or the derivatives of a smoothing spline through the
sampled positions (`spline`: the discrete k = 2 spline of `dropjax.smoothing`, the
Whittaker-Henderson smoother, with a half-response period `spline_period` s, then
central differences; what ASPEN-like processing of a GPS track does). Samples after
landing, and the samples a difference cannot serve, are masked out.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

DERIVATIVES = ("true", "fd", "spline")
#: Half-response period (s) of the position spline of `derivatives='spline'`.
SPLINE_PERIOD_S = 1.0


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Samples:
    """2 Hz observations of an ensemble, arrays of shape (n_drops, n_samples).

    - `t`: time since release, s; `z`: height, m.
    - `vx, vy, vz`: sonde velocity (true or differenced), m/s.
    - `ax, ay, az`: sonde acceleration (true or differenced), m/s^2.
    - `cd`: the drag coefficient acting on the sonde (simulation truth).
    - `u, v, w`: the true wind at the sonde, m/s.
    - `valid`: True where the sample is usable.
    """

    t: jax.Array
    z: jax.Array
    vx: jax.Array
    vy: jax.Array
    vz: jax.Array
    ax: jax.Array
    ay: jax.Array
    az: jax.Array
    cd: jax.Array
    u: jax.Array
    v: jax.Array
    w: jax.Array
    valid: jax.Array


def backward_difference(x: jax.Array, dt) -> jax.Array:
    """First-order backward difference along the last axis, (x_k - x_{k-1}) / dt;
    the first entry is NaN (no previous sample)."""
    d = (x[..., 1:] - x[..., :-1]) / dt
    return jnp.concatenate([jnp.full(x.shape[:-1] + (1,), jnp.nan, x.dtype), d], axis=-1)


def central_difference(x: jax.Array, dt, order: int = 1) -> jax.Array:
    """Central first ((x_{k+1} - x_{k-1}) / 2 dt) or second ((x_{k+1} - 2 x_k + x_{k-1}) /
    dt^2) difference along the last axis; NaN at both ends."""
    if order == 1:
        d = (x[..., 2:] - x[..., :-2]) / (2.0 * dt)
    else:
        d = (x[..., 2:] - 2.0 * x[..., 1:-1] + x[..., :-2]) / (dt * dt)
    pad = jnp.full(x.shape[:-1] + (1,), jnp.nan, x.dtype)
    return jnp.concatenate([pad, d, pad], axis=-1)


def spline_derivatives(x: jax.Array, valid: jax.Array, dt, period):
    """Velocity and acceleration of uniformly sampled positions `x` (B, n) through the
    discrete smoothing spline (half-response period `period` s; samples with `valid` False
    ignored), by central differences. Returns `(v, a)`; NaN at the ends."""
    from .smoothing import lam_for_period, smooth_series_banded

    lam = jnp.full(x.shape[:-1], lam_for_period(period, dt), x.dtype)
    f = smooth_series_banded(jnp.where(valid, x, 0.0), valid.astype(x.dtype), lam)
    return central_difference(f, dt, 1), central_difference(f, dt, 2)


def sample(traj, derivatives: str = "true", spline_period: float = SPLINE_PERIOD_S) -> Samples:
    """Observations from an ensemble `Trajectory` (already at the save rate).

    **Arguments:**
    - `traj`: `dropjax.integrate.Trajectory` with a leading drop axis.
    - `derivatives`: 'true' uses the simulated velocities and accelerations;
      'fd' differences the sampled positions once (velocity) and twice
      (acceleration) with first-order backward differences; 'spline' takes them from
      the smoothing spline of the positions (`spline_derivatives`, `spline_period` s).

    **Returns:** `Samples`.
    """
    if derivatives not in DERIVATIVES:
        raise ValueError(f"derivatives = {derivatives!r}: choose one of {DERIVATIVES}")
    y = traj.y
    valid = ~traj.landed
    if derivatives == "true":
        vel = [y[..., 3], y[..., 4], y[..., 5]]
        acc = [traj.accel[..., 0], traj.accel[..., 1], traj.accel[..., 2]]
    elif derivatives == "spline":
        dt = traj.t[0, 1] - traj.t[0, 0]
        va = [spline_derivatives(y[..., i], valid, dt, spline_period) for i in range(3)]
        vel, acc = [v for v, _ in va], [a for _, a in va]
        valid = valid & jnp.isfinite(acc[2])
        # a central difference reaching past the landing uses a frozen position: drop it
        valid = valid & jnp.concatenate([valid[..., 1:], jnp.zeros_like(valid[..., :1])], -1)
    else:
        dt = traj.t[..., 1:2] - traj.t[..., 0:1]
        vel = [backward_difference(y[..., i], dt) for i in range(3)]
        acc = [backward_difference(v, dt) for v in vel]
        valid = valid & jnp.isfinite(acc[2])
        # a differenced sample straddling the landing uses a frozen position: drop it too
        valid = valid & jnp.concatenate([valid[..., 1:], jnp.zeros_like(valid[..., :1])], -1)
    return Samples(t=traj.t, z=y[..., 2], vx=vel[0], vy=vel[1], vz=vel[2], ax=acc[0], ay=acc[1],
                   az=acc[2], cd=traj.cd, u=traj.wind[..., 0], v=traj.wind[..., 1],
                   w=traj.wind[..., 2], valid=valid)
