"""Wind fields as pure functions (t, z) -> (u, v, w).

Every wind here is a frozen dataclass registered as a pytree whose leaves are
arrays, so a wind is passed into jitted code as an argument (its values never
recompile) and can be differentiated. Call it as `wind(t, z)` with scalar `t`
(s) and `z` (m, height above ground); it returns an array (3,) of u (east,
along the mean wind), v (north) and w (up), m/s.

- `UniformWind`: constant (u, v, w).
- `LinearShearWind`: u = u0 + shear * z.
- `StepWind`: u jumps from `u_before` to `u_after` at time `t_step` (the response test).
- `LogLawWind`: u = u*/kappa ln(z / z0), neutral log law (0 below z0).
- `ProfileWind`: u, v, w against height only, on a regular grid, linear in height (a
  measured sounding: `dropjax.sounding.profile_wind`); held at the end values outside it.
- `gust_wind`: a log-law mean plus smooth random gusts on a `GriddedWind` (a deterministic,
  differentiable test field for a wide range of angles of attack; `wind.kind = gusts`).
- `GriddedWind`: a field on a regular (time, height) grid, nt x nz x 3,
  bilinear in (t, z) (stored height-major for a fast lookup). Outside the grid it is
  held at the nearest edge (so below the lowest level, e.g. under 5 m, the sonde sees the
  lowest level's wind);
  callers check release times against `time_range` before integrating.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from .constants import KARMAN


def _pytree(cls):
    return jax.tree_util.register_dataclass(dataclasses.dataclass(frozen=True)(cls))


@_pytree
class UniformWind:
    """Constant wind (u, v, w) [m/s]."""

    uvw: jax.Array

    def __call__(self, t, z):
        return jnp.asarray(self.uvw) + 0.0 * z


@_pytree
class LinearShearWind:
    """u = u0 + shear z, v = w = 0."""

    u0: jax.Array
    shear: jax.Array

    def __call__(self, t, z):
        u = self.u0 + self.shear * z
        return jnp.stack([u, 0.0 * u, 0.0 * u])


@_pytree
class StepWind:
    """u = u_before for t < t_step, u_after after; v = w = 0."""

    u_before: jax.Array
    u_after: jax.Array
    t_step: jax.Array

    def __call__(self, t, z):
        u = jnp.where(t < self.t_step, self.u_before, self.u_after) + 0.0 * z
        return jnp.stack([u, 0.0 * u, 0.0 * u])


@_pytree
class LogLawWind:
    """Neutral logarithmic profile u = (u*/kappa) ln(z/z0), zero at and below z0."""

    ustar: jax.Array
    z0: jax.Array

    def __call__(self, t, z):
        zz = jnp.maximum(z, self.z0)
        u = self.ustar / KARMAN * jnp.log(zz / self.z0)
        return jnp.stack([u, 0.0 * u, 0.0 * u])


@_pytree
class ProfileWind:
    """Wind against height on a regular grid: `z0`, `dz` (m), `uvw` (nz, 3) m/s; linear in
    height, held at the end values outside the grid, the same at every time."""

    z0: jax.Array
    dz: jax.Array
    uvw: jax.Array

    def __call__(self, t, z):
        n = self.uvw.shape[0]
        f = jnp.clip((z - self.z0) / self.dz, 0.0, n - 1.0)
        i = jnp.clip(f.astype(jnp.int32), 0, n - 2)
        a = f - i
        lo = self.uvw[i]
        return lo + a * (self.uvw[i + 1] - lo)


@jax.tree_util.register_pytree_node_class
class GriddedWind:
    """Wind on a regular grid, bilinear in time and height.

    - `uvw`: (nt, nz, 3) m/s.
    - `t0`, `dt`: first time and spacing, s.  `z0`, `dz`: first height and spacing, m.

    Internally the field is stored height-major, `field` (nz, nt, 3), so that the
    two time samples a lookup needs are adjacent in memory and a sonde, which
    advances in time every step but changes height cell only every ~8 steps,
    walks through memory contiguously (cache and prefetcher friendly). A lookup
    is two contiguous 6-value windows (u, v, w at it and it + 1, for heights iz
    and iz + 1) of the flattened field: two small gathers instead of four, with
    the index arithmetic done once. On the paper's 65,536 x 120 field this is
    about 1.3-2x faster than the (nt, nz, 3) four-gather lookup under XLA on CPU
    (docs/performance.md). `uvw` is still available as a (nt, nz, 3) view.

    A pytree with leaves (field, t0, dt, z0, dz): values are traced (changing
    them never recompiles) and differentiable, including with respect to the
    field values (a cotangent comes back as a `GriddedWind` in the same layout;
    read it with `.uvw`).
    """

    __slots__ = ("field", "t0", "dt", "z0", "dz")

    def __init__(self, uvw, t0, dt, z0, dz):
        uvw = jnp.asarray(uvw)
        if uvw.ndim != 3 or uvw.shape[-1] != 3:
            raise ValueError(f"GriddedWind: uvw must have shape (nt, nz, 3); got {uvw.shape}")
        self._set(jnp.swapaxes(uvw, 0, 1), t0, dt, z0, dz)

    def _set(self, field, t0, dt, z0, dz):
        for k, v in zip(self.__slots__, (field, t0, dt, z0, dz)):
            object.__setattr__(self, k, v)

    def __setattr__(self, name, value):
        raise dataclasses.FrozenInstanceError(f"cannot assign to field {name!r}")

    @classmethod
    def from_height_major(cls, field, t0, dt, z0, dz) -> "GriddedWind":
        """Build from a field already in the internal (nz, nt, 3) layout (no copy)."""
        obj = object.__new__(cls)
        obj._set(field, t0, dt, z0, dz)
        return obj

    def tree_flatten(self):
        return (self.field, self.t0, self.dt, self.z0, self.dz), None

    @classmethod
    def tree_unflatten(cls, aux, children):
        return cls.from_height_major(*children)

    def __repr__(self):
        return (f"GriddedWind(nt={self.shape[0]}, nz={self.shape[1]}, t0={self.t0}, dt={self.dt}, "
                f"z0={self.z0}, dz={self.dz})")

    @property
    def shape(self) -> tuple[int, int]:
        """(nt, nz)."""
        return self.field.shape[1], self.field.shape[0]

    @property
    def uvw(self):
        """The field as (nt, nz, 3) (a transposed view of `field`)."""
        return jnp.swapaxes(self.field, 0, 1)

    @property
    def time_range(self):
        nt = self.shape[0]
        return float(self.t0), float(self.t0 + (nt - 1) * self.dt)

    @property
    def height_range(self):
        nz = self.shape[1]
        return float(self.z0), float(self.z0 + (nz - 1) * self.dz)

    def __call__(self, t, z):
        nz, nt, _ = self.field.shape
        ft = jnp.clip((t - self.t0) / self.dt, 0.0, nt - 1.0)
        fz = jnp.clip((z - self.z0) / self.dz, 0.0, nz - 1.0)
        # ft, fz >= 0, so truncation is floor; the clip also keeps a NaN's index in range
        it = jnp.clip(ft.astype(jnp.int32), 0, nt - 2)
        iz = jnp.clip(fz.astype(jnp.int32), 0, nz - 2)
        a = ft - it
        b = fz - iz
        if nz * nt * 3 < 2**31:
            # flat: (u, v, w) at (iz, it) and (iz, it + 1) are 6 contiguous values
            flat = self.field.reshape(-1)
            base = (iz * nt + it) * 3
            r0 = jax.lax.dynamic_slice(flat, (base,), (6,))
            r1 = jax.lax.dynamic_slice(flat, (base + 3 * nt,), (6,))
        else:  # flat offsets would overflow int32: one (2, 6) window of the (nz, nt * 3) view
            w = jax.lax.dynamic_slice(self.field.reshape(nz, nt * 3), (iz, 3 * it), (2, 6))
            r0, r1 = w[0], w[1]
        lo = r0[:3] + a * (r0[3:] - r0[:3])   # height iz, linear in time
        hi = r1[:3] + a * (r1[3:] - r1[:3])   # height iz + 1
        return lo + b * (hi - lo)


def gridded_from_dataset(ds, dtype=None) -> GriddedWind:
    """A `GriddedWind` from an xarray Dataset with u, v, w on (time, height)
    coordinates (regular spacing), as written by `dropjax.windfield`."""
    import numpy as np

    t = np.asarray(ds["time"].values, dtype=float)
    z = np.asarray(ds["height"].values, dtype=float)
    for name, c in (("time", t), ("height", z)):
        d = np.diff(c)
        if c.size < 2 or not np.allclose(d, d[0], rtol=1e-6):
            raise ValueError(f"wind field: coordinate {name} must be regular with >= 2 points")
    # straight into the internal height-major layout (nz, nt, 3), already in the dtype JAX
    # will hold (what `jnp.asarray(stacked, dtype)` gives): one copy of the field (a 180 MB
    # field was copied twice, by np.stack and by the conversion); jnp.asarray then takes it
    # without converting.
    names = ("u", "v", "w")
    like = np.empty((0,), np.result_type(*(ds[k].dtype for k in names)))
    field = np.empty((z.size, t.size, 3), jnp.asarray(like, dtype=dtype).dtype)
    for i, k in enumerate(names):
        field[..., i] = ds[k].transpose("height", "time").values
    arr = lambda x: jnp.asarray(x, dtype=dtype)  # noqa: E731
    return GriddedWind.from_height_major(arr(field), t0=arr(t[0]), dt=arr(t[1] - t[0]),
                                         z0=arr(z[0]), dz=arr(z[1] - z[0]))


def gust_wind(ustar: float = 1.7, z0: float = 0.03, sigma_u: float = 3.0, sigma_v: float = 2.0,
              sigma_w: float = 1.5, t_end: float = 600.0, z_top: float = 600.0, seed: int = 0,
              n_modes: int = 48, period_range=(2.0, 60.0), wavelength_range=(30.0, 600.0),
              dt: float = 0.1, dz: float = 5.0, dtype=None) -> GriddedWind:
    """A log-law mean wind plus smooth random gusts on a (time, height) grid.

    Each component is a sum of `n_modes` travelling cosines with random periods
    (log-uniform in `period_range`, s), vertical wavelengths (`wavelength_range`, m)
    and phases, amplitudes falling as period^(1/3) (a -5/3-like spectrum), scaled to
    the std `sigma_u`, `sigma_v`, `sigma_w` (m/s). Not a turbulence model (that is
    `dropjax.windfield`): a deterministic, differentiable test field that makes the
    relative wind, and so the angle of attack, vary.

    **Returns:** `GriddedWind` from t = 0 to `t_end` s, z = 0 to `z_top` m.
    """
    import numpy as np

    rng = np.random.default_rng(seed)
    t = np.arange(0.0, t_end + 0.5 * dt, dt)
    z = np.arange(0.0, z_top + 0.5 * dz, dz)
    tt, zz = np.meshgrid(t, z, indexing="ij")
    u_mean = ustar / KARMAN * np.log(np.maximum(zz, z0) / z0)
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
    return GriddedWind(uvw=arr(uvw), t0=arr(0.0), dt=arr(dt), z0=arr(0.0), dz=arr(dz))
