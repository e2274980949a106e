"""The air a simulated sonde falls through: density rho(z) and viscosity mu(z) as pytrees.

Each air is a small frozen dataclass registered as a pytree whose leaves are arrays, evaluated
inside the right-hand side at every RK4 stage (`air.rho(z)`, `air.mu(z)`), so a new sounding
is a new value, never a recompilation, and gradients flow through it. The formulas live in
`dropjax.atmosphere`; this module only puts them where the simulator can call them.

- `ConstantAir(rho, mu)`: the paper's setup (rho = 1.235 kg m^-3 everywhere). `rho(z)` returns
  the leaf itself, so the paper's results are reproduced bit for bit.
- `StandardAir()`: the ISA / US Standard Atmosphere 1976 (`atmosphere.standard_atmosphere`),
  mu from Sutherland's law at the ISA temperature.
- `ProfileAir(z0, dz, log_rho, mu)`: a measured sounding (p, T, RH against height) resampled
  once, outside jit, onto a regular height grid (`from_sounding`); linear in height for ln rho
  and mu, held at the end values outside the grid.

Heights z are geometric (GPS) metres above the surface the sonde lands on.
"""
from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from . import atmosphere as atm

__all__ = ["AIR_KINDS", "ConstantAir", "StandardAir", "ProfileAir", "regular_profile"]

AIR_KINDS = ("constant", "isa", "sounding")


def _pytree(cls):
    return jax.tree_util.register_dataclass(dataclasses.dataclass(frozen=True)(cls))


@_pytree
class ConstantAir:
    """One density `rho` (kg m^-3) and viscosity `mu` (Pa s) at every height."""

    rho: jax.Array
    mu: jax.Array

    def density(self, z):
        return self.rho

    def viscosity(self, z):
        return self.mu


@_pytree
class StandardAir:
    """The ISA (geometric heights): rho = p / (R T) with the ISA's R, mu = Sutherland(T)."""

    def density(self, z):
        return atm.standard_atmosphere_rho(z)

    def viscosity(self, z):
        return atm.sutherland_mu(atm.standard_atmosphere(z)[1])


def _lookup(values, z0, dz, z):
    """Linear interpolation on a regular grid, held at the end values."""
    n = values.shape[0]
    f = jnp.clip((z - z0) / dz, 0.0, n - 1.0)
    i = jnp.clip(f.astype(jnp.int32), 0, n - 2)
    a = f - i
    lo = values[i]
    return lo + a * (values[i + 1] - lo)


@_pytree
class ProfileAir:
    """A sounding on a regular height grid: `z0`, `dz` (m), `log_rho` (n,) ln(kg m^-3),
    `mu` (n,) Pa s. Build it with `ProfileAir.from_sounding` (or `regular_profile`)."""

    z0: jax.Array
    dz: jax.Array
    log_rho: jax.Array
    mu: jax.Array

    def density(self, z):
        return jnp.exp(_lookup(self.log_rho, self.z0, self.dz, z))

    def viscosity(self, z):
        return _lookup(self.mu, self.z0, self.dz, z)

    @classmethod
    def from_sounding(cls, z, p, T, rh=None, *, humidity: str = "moist",
                      r_dry: float = atm.R_DRY_ASPEN, dz: float = 10.0, z_top=None,
                      n: int | None = None, dtype=None, name: str = "sounding") -> ProfileAir:
        """Resample a measured (z, p, T, rh) record (any order, NaNs allowed) onto a regular
        grid from 0 m (or the lowest level, if below 0) in steps of `dz` up to `z_top` (default
        the highest level), or exactly `n` points (to pad soundings of a batch to one shape).
        `humidity` is 'moist' (rho from p, T, RH) or 'dry' (p / (r_dry T), ASPEN's density).
        Raises ValueError naming `name` when fewer than 2 usable levels remain."""
        g = regular_profile(z, p, T, rh, humidity=humidity, r_dry=r_dry, dz=dz, z_top=z_top,
                            n=n, name=name)
        f = lambda x: jnp.asarray(x, dtype=dtype)  # noqa: E731
        return cls(z0=f(g["z0"]), dz=f(g["dz"]), log_rho=f(np.log(g["rho"])), mu=f(g["mu"]))


def regular_profile(z, p, T, rh=None, *, humidity: str = "moist", r_dry: float = atm.R_DRY_ASPEN,
                    dz: float = 10.0, z_top=None, n: int | None = None,
                    name: str = "sounding") -> dict:
    """NumPy side of `ProfileAir.from_sounding`: dict with z0, dz, z (grid), p, T, rh, rho, mu.
    ln p, T and rh are interpolated linearly in height between the measured levels (ln p is
    what the hydrostatic equation makes close to linear) and held beyond them."""
    z = np.asarray(z, float).ravel()
    p = np.asarray(p, float).ravel()
    T = np.asarray(T, float).ravel()
    rh = np.zeros_like(z) if rh is None else np.asarray(rh, float).ravel()
    if humidity not in ("moist", "dry"):
        raise ValueError(f"{name}: humidity = {humidity!r}: choose 'moist' or 'dry'")
    ok = np.isfinite(z) & np.isfinite(p) & np.isfinite(T) & (p > 0) & (T > 0)
    if ok.sum() < 2:
        raise ValueError(f"{name}: {int(ok.sum())} levels with finite height, pressure and "
                         "temperature; at least 2 are needed")
    order = np.argsort(z[ok], kind="stable")
    zs, ps, ts = z[ok][order], p[ok][order], T[ok][order]
    rs = rh[ok][order]
    rs = np.clip(np.where(np.isfinite(rs), rs, 0.0), 0.0, 1.0)
    # average duplicate heights (4 Hz records repeat a height at the top and in gaps)
    zu, inv = np.unique(zs, return_inverse=True)
    cnt = np.bincount(inv)
    mean = lambda v: np.bincount(inv, weights=v) / cnt  # noqa: E731
    lp, ts, rs = mean(np.log(ps)), mean(ts), mean(rs)
    if zu.size < 2:
        raise ValueError(f"{name}: all levels at one height {zu[0]} m")
    z0 = min(0.0, float(zu[0]))
    top = float(zu[-1]) if z_top is None else float(z_top)
    if n is None:
        n = max(2, int(np.ceil((top - z0) / dz)) + 1)
    grid = z0 + dz * np.arange(n)
    pg = np.exp(np.interp(grid, zu, lp))
    tg = np.interp(grid, zu, ts)
    rg = np.interp(grid, zu, rs)
    rho = atm.rho_moist(pg, tg, rg) if humidity == "moist" else atm.rho_dry(pg, tg, r_dry)
    return {"z0": z0, "dz": float(dz), "z": grid, "p": pg, "T": tg, "rh": rg, "rho": rho,
            "mu": atm.sutherland_mu(tg)}
