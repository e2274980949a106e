"""A measured sonde as the simulator's world: its air, its wind, its release, its fall.

Takes one dataset in the readers' layout (`dropjax.io`: ASPEN QC or AVAPS D; SI, `time` in
seconds since release) and builds, outside jit, what `dropjax.integrate` flies:

- `measured_fall(ds)`: the part of the record that is a free fall at terminal speed (finite
  height and vertical velocity, after the first `skip_start_s` of the vz record, faster than
  `min_fall_speed`): times, heights, vz, horizontal position, and where it starts and ends;
- `profile_air(ds)` -> `air.ProfileAir`: rho(z), mu(z) from the file's p, T, RH;
- `profile_wind(ds)` -> `wind.ProfileWind`: u, v (ASPEN's retrieved wind in QC files, the GPS
  sonde velocity in D files) and optionally w against height.

Heights are GPS altitudes (the geopotential altitude where GPS is missing). The sonde's own
record maps height to time one to one, so a height profile is the wind along its own path.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from . import air as air_mod
from . import atmosphere as atm
from . import wind as wind_mod

__all__ = ["FallSettings", "MeasuredFall", "measured_fall", "free_fall_mask",
           "fall_model_settings", "profile_air", "profile_wind", "local_xy", "SoundingError"]

EARTH_RADIUS = 6371000.0  # m, mean radius (local east/north offsets from lat/lon)


class SoundingError(ValueError):
    """A sonde whose record cannot be flown (names the file, the field and the value)."""

    def __init__(self, source: str, reason: str, code: str = "unusable"):
        self.source, self.reason, self.code = str(source), reason, code
        super().__init__(f"{source}: {reason}")


@dataclasses.dataclass(frozen=True)
class FallSettings:
    """Which samples are a free fall, and the grids the sounding is resampled to."""

    skip_start_s: float = 10.0     # first seconds of the vz record left out (ASPEN's dz filter
    #                                edge, the release transient of raw D files; docs/loop.md)
    min_fall_speed: float = 2.0    # m/s: slower samples (the splash, on the surface) left out
    min_samples: int = 100         # fewer usable fall samples: the sonde is refused
    dz: float = 10.0               # m, the regular height grid of air and wind
    humidity: str = "dry"          # density from p, T ('dry', ASPEN's) or p, T, RH ('moist')
    r_dry: float = atm.R_DRY_ASPEN_QC  # J/kg/K; 287.0 reproduces ASPEN's w_wind
    release_window_s: float = 2.0  # median of vz over this window sets the release speed


@dataclasses.dataclass
class MeasuredFall:
    """The free-fall part of one record. `t` s since the first usable sample, `z` m, `vz` m/s
    (negative down), `x`, `y` m east/north of the first usable sample (NaN without lat/lon)."""

    source: str
    sonde_type: str
    mass: float
    area: float
    cd: float
    t0: float          # time of the first usable sample, s since release
    t: np.ndarray
    z: np.ndarray
    vz: np.ndarray
    x: np.ndarray
    y: np.ndarray
    z_start: float
    z_end: float
    vz_start: float
    launch_time: str = ""  # the record's release time, ISO 8601 UTC ('' when the file has none)

    @property
    def duration(self) -> float:
        return float(self.t[-1])


def _col(ds, name):
    if name in ds:
        return np.asarray(ds[name].values, dtype=np.float64)
    return np.full(ds.sizes["time"], np.nan)


def heights(ds) -> np.ndarray:
    """GPS altitude, the geopotential altitude where GPS is missing."""
    z = _col(ds, "z")
    return np.where(np.isfinite(z), z, _col(ds, "z_geopotential"))


def local_xy(lat, lon, lat0, lon0):
    """East/north offsets (m) from (lat0, lon0), equirectangular (good to 1e-4 over 50 km)."""
    x = np.radians(lon - lon0) * EARTH_RADIUS * np.cos(np.radians(lat0))
    y = np.radians(lat - lat0) * EARTH_RADIUS
    return x, y


def fall_model_settings(ds, error=None):
    """`(source, mass, area, cd)` of a sonde dataset; `error` (default `SoundingError`) is
    raised, naming the values, when the file has none (D files: give `sonde_params`)."""
    a = ds.attrs
    src = str(a.get("source_file", "") or a.get("sonde_id", "?"))
    m, area, cd = (float(a.get(k, np.nan)) for k in ("mass_kg", "chute_area_m2", "drag_coef"))
    if not all(np.isfinite(v) and v > 0 for v in (m, area, cd)):
        raise (error or SoundingError)(
            src, f"no fall-model settings: mass_kg={m}, chute_area_m2={area}, drag_coef={cd} "
                 "(D files: give sonde_params)", "no_sonde_params")
    return src, m, area, cd


def free_fall_mask(t, vz, attrs, skip_start_s: float, min_fall_speed: float,
                   usable=None) -> np.ndarray:
    """The free-fall samples of one record (bool mask): the one selector of the replay
    (`measured_fall`), the measured-sonde retrieval (`retrieve.sonde`) and the loop's features
    (`loop.features`).

    **Arguments:**
    - `t`, `vz`: the record's times (s since release, increasing) and vertical velocity.
    - `attrs`: the dataset's attributes (a reader's `partial_fall` / `valid_from_time`).
    - `skip_start_s`: seconds after the first finite vz left out (ASPEN's dz filter edge, the
      release transient of raw D files: docs/loop.md).
    - `min_fall_speed`: m/s; slower samples (the splash, on the surface) are left out.
    - `usable`: the caller's own needs (finite height, p, T, ...), or None.

    **Returns:** True where vz is finite, `usable` holds, the sample is `skip_start_s` after
    the first finite vz, it falls faster than `min_fall_speed`, and (in a record its reader
    marked `partial_fall`) at or after `valid_from_time`.
    """
    okv = np.isfinite(vz)
    ok = okv if usable is None else okv & usable
    if okv.any():
        ok = ok & (t >= t[okv][0] + skip_start_s)
    ok = ok & (-vz > min_fall_speed)
    if int(attrs.get("partial_fall", 0) or 0):
        ok = ok & (t >= float(attrs.get("valid_from_time", -np.inf)))
    return ok


def measured_fall(ds, settings: FallSettings = FallSettings()) -> MeasuredFall:
    """The free-fall samples of one sonde dataset; raises `SoundingError` when there are too
    few, or when the file has no fall-model settings (m, A, CD)."""
    a = ds.attrs
    src, m, area, cd = fall_model_settings(ds)
    t = np.asarray(ds["time"].values, dtype=np.float64)
    z = heights(ds)
    vz = _col(ds, "vz")
    if not np.isfinite(vz).any():
        raise SoundingError(src, "vz: no finite vertical velocity", "all_nan")
    ok = free_fall_mask(t, vz, a, settings.skip_start_s, settings.min_fall_speed,
                        usable=np.isfinite(z))
    idx = np.flatnonzero(ok)
    if idx.size < settings.min_samples:
        raise SoundingError(src, f"{idx.size} free-fall samples (finite z and vz, "
                                 f"{settings.skip_start_s:g} s after the first vz, falling faster "
                                 f"than {settings.min_fall_speed:g} m/s) < {settings.min_samples}",
                            "too_few_samples")
    tt, zz, vv = t[idx], z[idx], vz[idx]
    lat, lon = _col(ds, "lat")[idx], _col(ds, "lon")[idx]
    okl = np.isfinite(lat) & np.isfinite(lon)
    if okl.any():
        j = int(np.flatnonzero(okl)[0])
        x, y = local_xy(lat, lon, lat[j], lon[j])
        x, y = x - x[0] if np.isfinite(x[0]) else x, y - y[0] if np.isfinite(y[0]) else y
    else:
        x = y = np.full(tt.shape, np.nan)
    w = (tt - tt[0]) <= settings.release_window_s
    return MeasuredFall(source=src, sonde_type=str(a.get("sonde_type", "")), mass=m, area=area,
                        cd=cd, t0=float(tt[0]), t=tt - tt[0], z=zz, vz=vv, x=x, y=y,
                        z_start=float(zz[0]), z_end=float(zz[-1]),
                        vz_start=float(np.median(vv[w])),
                        launch_time=str(a.get("launch_time", "") or ""))


def profile_air(ds, settings: FallSettings = FallSettings(), n: int | None = None,
                z_top: float | None = None, dtype=None) -> air_mod.ProfileAir:
    """The sonde's measured air (p, T, RH against height) on a regular grid of `settings.dz`
    (exactly `n` points when given, to pad a batch to one shape)."""
    src = str(ds.attrs.get("source_file", "sounding"))
    return air_mod.ProfileAir.from_sounding(
        heights(ds), _col(ds, "p"), _col(ds, "T"), _col(ds, "rh"), humidity=settings.humidity,
        r_dry=settings.r_dry, dz=settings.dz, z_top=z_top, n=n, dtype=dtype, name=src)


def profile_wind(ds, settings: FallSettings = FallSettings(), n: int | None = None,
                 z_top: float | None = None, w: str = "none", dtype=None
                 ) -> wind_mod.ProfileWind:
    """The sonde's measured horizontal wind against height on the grid of `profile_air`:
    `u`/`v` where the file has them (ASPEN QC), else the sonde's GPS velocity `vx`/`vy` (D
    files: the wind lagged by ~1-2 s); zero where neither exists. `w`: 'none' (0) or 'aspen'
    (the file's `w_aspen`)."""
    import jax.numpy as jnp

    z = heights(ds)
    comps = []
    for a, b in (("u", "vx"), ("v", "vy")):
        c = _col(ds, a)
        comps.append(c if np.isfinite(c).sum() >= 2 else _col(ds, b))
    if w == "aspen":
        comps.append(_col(ds, "w_aspen"))
    elif w == "none":
        comps.append(np.zeros_like(z))
    else:
        raise ValueError(f"wind.w = {w!r}: choose 'none' or 'aspen'")
    z0 = min(0.0, float(np.nanmin(z)))
    top = float(np.nanmax(z)) if z_top is None else float(z_top)
    if n is None:
        n = max(2, int(np.ceil((top - z0) / settings.dz)) + 1)
    grid = z0 + settings.dz * np.arange(n)
    cols = []
    for c in comps:
        ok = np.isfinite(z) & np.isfinite(c)
        if ok.sum() < 2:
            cols.append(np.zeros(n))
            continue
        order = np.argsort(z[ok], kind="stable")
        cols.append(np.interp(grid, z[ok][order], c[ok][order]))
    f = lambda x: jnp.asarray(x, dtype=dtype)  # noqa: E731
    return wind_mod.ProfileWind(z0=f(z0), dz=f(settings.dz), uvw=f(np.stack(cols, axis=-1)))
