"""Derivatives of height profiles with respect to the inertia or the CD knots.

`profile` interpolates a trajectory quantity to heights (samples after landing excluded);
`sensitivity` differentiates it by forward mode (a JVP for the inertia, `jacfwd` for the
table); `inertia_comparison` checks the JVP against finite differences between inertia
cases (own runs, or a dropjax-simulate sweep read by `read_sweep`).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from .ensemble import simulate
from .observations import CalibrationError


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


def compare_profiles(fd, pred) -> dict:
    """Finite differences `fd` against autodiff predictions `pred` (same shape, NaNs left
    out): max and RMS of each and of their difference, m/s."""
    ok = np.isfinite(fd) & np.isfinite(pred)
    d = (pred - fd)[ok]
    rms = lambda x: float(np.sqrt(np.mean(x**2)))  # noqa: E731
    return dict(max_abs_fd=float(np.max(np.abs(fd[ok]))),
                max_abs_pred=float(np.max(np.abs(pred[ok]))),
                max_abs_diff=float(np.max(np.abs(d))), rms_fd=rms(fd[ok]), rms_pred=rms(pred[ok]),
                rms_diff=rms(d), rel_rms_diff=rms(d) / max(rms(fd[ok]), 1e-300))


def read_sweep(folder: Path, zg, quantity):
    """The I-case profiles of a dropjax-simulate multirun folder, and its experiment config.

    **Returns:** `(config, profiles)`: the first run's `.hydra/config.yaml` as a dict, and
    {inertia case: (n_drops, n_z) profile of `quantity` at heights `zg`}.
    """
    import xarray as xr
    from omegaconf import OmegaConf

    from ..output import trajectories_layout
    from ..simconfig import ConfigError

    runs = sorted(p.parent for p in folder.glob("*/trajectories.nc"))
    if not runs:
        raise ConfigError(f"target.sweep_dir = {str(folder)!r}: no */trajectories.nc in it")
    profiles, cfg = {}, None
    for r in runs:
        with xr.open_dataset(r / "trajectories.nc") as ds:
            ds = trajectories_layout(ds)  # (trajectory, obs); a file with `drop` too
            case = str(ds.attrs.get("inertia_case"))
            z = ds["z"].values
            if quantity in ds:
                q = ds[quantity].values
            else:
                q = np.hypot(ds["vx"].values, ds["vy"].values)
            if quantity == "alpha":
                q = np.radians(q)
        prof = np.full((z.shape[0], zg.size), np.nan)
        for i in range(z.shape[0]):
            ok = np.isfinite(z[i]) & np.isfinite(q[i])
            prof[i] = np.interp(zg, z[i][ok][::-1], q[i][ok][::-1])
        profiles[case] = prof
        run_cfg = r / ".hydra" / "config.yaml"
        if cfg is None and run_cfg.is_file():
            cfg = OmegaConf.to_container(OmegaConf.load(run_cfg), resolve=True)
    if cfg is None:
        raise ConfigError(f"target.sweep_dir = {str(folder)!r}: no .hydra/config.yaml in its runs")
    return cfg, profiles


def inertia_comparison(sim, zg, quantity: str, ref: str, cases, linearity_steps, inertia,
                       sweep_profiles=None, log=None) -> dict:
    """d(profile)/d(inertia) by a JVP at the inertia case `ref`, compared with the finite
    differences to each of `cases` (own runs, and a sweep's profiles when given) and, for
    the linearity, with small relative steps `linearity_steps` of the inertia.

    **Arguments:**
    - `sim`: a `simconfig.Simulation` at the reference inertia; `zg`: heights (m);
      `quantity`: as `profile`; `inertia(case) -> kg m^2` of the sonde.
    - `sweep_profiles`: {case: profile} from `read_sweep`; `log`: progress callback.

    **Returns:** dict with `value` (the reference profile), `jac` (d/dI), `fd` ({case: FD}),
    `cases` ({case: comparison, with `by_layer`}), `linearity` (list) and `jvp_s` (time).
    """
    import time

    log = log or (lambda *a: None)
    sweep_profiles = sweep_profiles or {}
    dtype = sim.dt.dtype
    t0 = time.perf_counter()
    s_i = sensitivity(sim.model, sim.params, sim.wind, sim.release_times, sim.release, sim.dt,
                      sim.n_inner, sim.n_save, zg, wrt="inertia", quantity=quantity,
                      interp=sim.interp)
    t_jvp = time.perf_counter() - t0
    base = np.asarray(s_i["value"], float)
    d_i = np.asarray(s_i["jac"], float)
    i_ref = inertia(ref)

    def fd_at(i):
        p = dataclasses.replace(sim.params, inertia=jnp.asarray(i, dtype))
        tr = simulate(sim.model, p, sim.wind, sim.release_times, sim.release, sim.dt,
                      sim.n_inner, sim.n_save, sim.interp)
        return np.asarray(profile(tr, zg, quantity), float) - base

    comp, fds = {}, {}
    for case in cases:
        i_c = inertia(case)
        fd = fds[case] = fd_at(i_c)
        pred = d_i * (i_c - i_ref)
        row = compare_profiles(fd, pred)
        # the linearisation degrades with time since release (pitch phase drift): by layer
        edges = np.linspace(zg[0], zg[-1] + 1e-9, 4)
        layers = []
        for lo, hi in zip(edges[:-1], edges[1:], strict=True):
            sel = (zg >= lo) & (zg < hi)
            cmp_ = compare_profiles(fd[:, sel], pred[:, sel])
            layers.append(dict(z_m=[round(float(lo), 3), round(float(hi), 3)],
                               **{k: cmp_[k] for k in ("max_abs_fd", "rms_fd", "rel_rms_diff")}))
        row["by_layer"] = layers[::-1]
        row.update(inertia_kg_m2=i_c, delta_inertia=i_c - i_ref)
        if case in sweep_profiles and ref in sweep_profiles:
            sw = sweep_profiles[case] - sweep_profiles[ref]
            row["sweep"] = compare_profiles(sw, pred)
            row["sweep"]["max_abs_sweep_minus_own_fd"] = float(np.nanmax(np.abs(sw - fd)))
        comp[case] = row
        log("%s - %s: max |FD| %.4f m/s, max |autodiff - FD| %.2e m/s", case, ref,
            row["max_abs_fd"], row["max_abs_diff"])
    lin = []
    for step in linearity_steps:
        di = float(step) * i_ref
        row = compare_profiles(fd_at(i_ref + di), d_i * di)
        lin.append(dict(rel_step=float(step), max_abs_fd=row["max_abs_fd"],
                        max_abs_diff=row["max_abs_diff"], rel_rms_diff=row["rel_rms_diff"]))
        log("linearity: dI/I = %g: rel RMS (autodiff - FD) / FD = %.3g", step,
            row["rel_rms_diff"])
    return dict(value=base, jac=d_i, fd=fds, cases=comp, linearity=lin, jvp_s=t_jvp)


def table_jacobian_summary(sim, zg, quantity: str) -> dict:
    """RMS over drops and heights of d(profile)/d(CD knot), per knot (alternative model)."""
    s_t = sensitivity(sim.model, sim.params, sim.wind, sim.release_times, sim.release, sim.dt,
                      sim.n_inner, sim.n_save, zg, wrt="cd_table", quantity=quantity,
                      interp=sim.interp)
    jt = np.asarray(s_t["jac"], float)
    per_knot = np.sqrt(np.nanmean(jt**2, axis=(0, 1)))
    return dict(knots_deg=np.round(np.degrees(np.asarray(sim.params.aero.alpha, float)),
                                   6).tolist(),
                rms_per_knot=per_knot.tolist(), units="m s-1 per unit CD",
                note="RMS over drops and heights of d(profile)/d(CD knot)")
