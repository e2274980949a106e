"""Build validated simulation inputs from a (Hydra) config, before any compilation.

`build_simulation(cfg)` turns a plain mapping (a Hydra DictConfig is converted
first) into the model, `SondeParams`, the wind, the release times and the
static sizes, checking every physical value. A bad value raises `ConfigError`
with one message naming each offending setting and its value; nothing is
compiled or written before that. Config objects never enter jitted code.

Besides dropjax-simulate's settings it knows `wind.kind = gusts` (`wind.gust_wind`: a
log-law mean plus smooth random gusts, wind.ustar z0 sigma_u sigma_v sigma_w seed, covering
the release times plus the fall) and `release.alpha0_spread_deg` (initial tilts spread evenly
over alpha0_deg +- spread, one per drop: the release then holds (n_drops,) arrays, flown by
`integrate.simulate_ensemble_per_drop`).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from . import aero as aero_mod
from . import air as air_mod
from . import atmosphere as atm
from . import constants as C
from . import fall, models
from . import wind as wind_mod
from .integrate import Release

WIND_KINDS = ("loglaw", "uniform", "shear", "gridded", "sounding", "gusts")
DRAG_LAWS = ("paper", "aspen", "fitted")
PRECISIONS = ("float32", "float64")
#: RK4's stability region reaches about 2.8 on the real and imaginary axes; we
#: keep dt * (fastest rate) below this, with the fastest rate evaluated at twice
#: the terminal speed to leave room for gusts.
RK4_STABILITY = 2.5


class ConfigError(ValueError):
    """A setting with a non-physical or unknown value."""


@dataclasses.dataclass(frozen=True)
class Simulation:
    """Everything `integrate.simulate_ensemble` needs, plus metadata for output."""

    model: Any
    params: models.SondeParams
    wind: Any
    release_times: jnp.ndarray
    release: Release
    dt: jnp.ndarray
    n_inner: int
    n_save: int
    interp: str
    dtype: str
    meta: dict


def _plain(cfg) -> dict:
    try:
        from omegaconf import OmegaConf

        if OmegaConf.is_config(cfg):
            return OmegaConf.to_container(cfg, resolve=True)
    except ImportError:  # pragma: no cover
        pass
    return dict(cfg)


def _get(d: dict, dotted: str, default=None):
    cur: Any = d
    for k in dotted.split("."):
        if not isinstance(cur, dict) or k not in cur:
            return default
        cur = cur[k]
    return cur


class Checker:
    """Collects every bad setting (named with its value) before any work; `fail_if_any`
    raises one `ConfigError` listing them all. The validation idiom of every app."""

    def __init__(self, cfg: dict):
        self.cfg = cfg
        self.errors: list[str] = []

    def number(self, key, default=None, positive=True, allow_zero=False):
        v = _get(self.cfg, key, default)
        try:
            x = float(v)
        except (TypeError, ValueError):
            self.errors.append(f"{key} = {v!r}: must be a number")
            return math.nan
        if not math.isfinite(x):
            self.errors.append(f"{key} = {v!r}: must be finite")
        elif positive and (x < 0 or (x == 0 and not allow_zero)):
            self.errors.append(f"{key} = {v!r}: must be {'>= 0' if allow_zero else '> 0'}")
        return x

    def choice(self, key, choices, default=None):
        v = _get(self.cfg, key, default)
        if v not in choices:
            self.errors.append(f"{key} = {v!r}: unknown; choose one of {list(choices)}")
        return v

    def fail_if_any(self):
        if self.errors:
            raise ConfigError("invalid configuration:\n  " + "\n  ".join(self.errors))


def check_writable(out_dir) -> None:
    """The run directory can be created and written, or `ConfigError` naming it (before any
    work: nothing is computed for a run that could not be saved)."""
    from pathlib import Path

    out_dir = Path(out_dir)
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
        probe = out_dir / ".write_probe"
        probe.write_text("")
        probe.unlink()
    except OSError as err:
        raise ConfigError(f"output directory {out_dir} cannot be written: {err.strerror}") from None


def build_simulation(cfg, gridded_wind: wind_mod.GriddedWind | None = None) -> Simulation:
    """Validate `cfg` and build the simulation inputs (see module docstring).

    `gridded_wind` supplies the field when `wind.kind` is 'gridded'.
    """
    # Long on purpose: every setting is read and checked here, in one place and in order,
    # so that one ConfigError names all bad values before anything is built or compiled.
    cfg = _plain(cfg)
    ck = Checker(cfg)
    model_name = ck.choice("model.name", models.MODELS)
    dtype = ck.choice("integrator.precision", PRECISIONS, "float64")
    mass = ck.number("sonde.mass", C.MASS)
    area = ck.number("sonde.area", C.AREA)
    half_length = ck.number("sonde.half_length", C.HALF_LENGTH)
    diameter = ck.number("sonde.diameter", C.BODY_DIAMETER)
    height = ck.number("sonde.height", C.BODY_HEIGHT)
    air_kind = ck.choice("air.kind", air_mod.AIR_KINDS, "constant")
    g = ck.number("air.g", C.G)
    cd = ck.number("model.cd", C.CD_POINT)
    dt = ck.number("integrator.dt", 0.05)
    save_dt = ck.number("integrator.save_dt", 0.5)
    n_drops = ck.number("ensemble.n_drops", 10)
    duration = ck.number("ensemble.duration", 80.0)
    z_rel = ck.number("release.z", 600.0)
    alpha0 = ck.number("release.alpha0_deg", 0.0, positive=False)
    spread = ck.number("release.alpha0_spread_deg", 0.0, allow_zero=True)
    interp = ck.choice("aero.interp", aero_mod.INTERPOLATIONS, "cubic")
    flow = ck.choice("aero.flow", aero_mod.FLOWS, "smooth")
    wind_kind = ck.choice("wind.kind", WIND_KINDS, "loglaw")
    gusts = _gust_settings(ck) if wind_kind == "gusts" else None

    case = _get(cfg, "inertia.case", "I1")
    inertia_value = _get(cfg, "inertia.value")
    if inertia_value is not None:
        inertia = ck.number("inertia.value")
    elif case in C.INERTIA_CASES:
        inertia = C.inertia(case, mass, diameter, height) if mass > 0 else math.nan
    else:
        ck.errors.append(f"inertia.case = {case!r}: unknown; choose one of {list(C.INERTIA_CASES)}"
                         " or set inertia.value")
        inertia = math.nan

    if n_drops == n_drops and n_drops != int(n_drops):
        ck.errors.append(f"ensemble.n_drops = {n_drops!r}: must be a whole number")
    table = None
    try:
        table_file = _get(cfg, "aero.table")
        if flow in aero_mod.FLOWS or table_file:
            table = aero_mod.load_table(flow if flow in aero_mod.FLOWS else "smooth",
                                        path=table_file, dtype=dtype if dtype in PRECISIONS else None)
    except ValueError as err:
        ck.errors.append(f"aero.table: {err}")
    measured_release = None
    if wind_kind == "sounding" and _get(cfg, "wind.release_from_file", True):
        measured_release = _measured_release(ck, cfg)
        if measured_release is not None:  # the file's first free-fall height, its measured vz
            z_rel = measured_release.z_start
            duration = max(duration, 1.3 * measured_release.duration)
    air = _build_air(ck, cfg, air_kind, dtype if dtype in PRECISIONS else None)
    drag = build_drag_law(ck, cfg, dtype if dtype in PRECISIONS else None)
    if dtype == "float64" and not jax.config.jax_enable_x64:
        ck.errors.append("integrator.precision = 'float64' needs jax_enable_x64 (the entry points "
                         "set it; call jax.config.update('jax_enable_x64', True) first)")
    ck.fail_if_any()

    # static sizes and the stability of the explicit step
    ratio = save_dt / dt
    n_inner = int(round(ratio))
    if abs(ratio - n_inner) > 1e-9 * max(1.0, ratio) or n_inner < 1:
        ck.errors.append(f"integrator.save_dt = {save_dt} is not a whole multiple of "
                         f"integrator.dt = {dt}")
    # the densest air the sonde meets sets the fastest drag relaxation and pitch rate
    if air_kind == "constant":  # the configured numbers themselves (as before air profiles)
        rho = rho_rel = ck.number("air.rho", C.RHO_TUNNEL)
        mu_rel = ck.number("air.mu", float(atm.sutherland_mu(288.15)))
    else:
        rho = float(np.max(air_mod_density(air, np.linspace(0.0, max(z_rel, 0.0), 64))))
        rho_rel = float(air_mod_density(air, np.asarray([z_rel]))[0])
        mu_rel = float(air_mod_viscosity(air, np.asarray([z_rel]))[0])
    scale = float(drag.cd_scale) if drag is not None else 1.0
    vt = C.terminal_speed(mass, rho, area, scale * min(cd, float(np.min(table.cd))))
    rates = {"drag relaxation 2g/V_t": 2 * g / vt}
    if model_name == "alternative":
        a = np.asarray(table.alpha, float)
        slope = np.max(np.abs(np.diff(np.asarray(table.ct, float)) / np.diff(a)))
        v = 2 * vt
        rates["pitch frequency"] = math.sqrt(0.5 * rho * area * half_length * v * v * slope / inertia)
    fastest = max(rates, key=rates.get)
    if dt * rates[fastest] > RK4_STABILITY:
        ck.errors.append(f"integrator.dt = {dt}: too large for a stable RK4 step; the {fastest} "
                         f"is {rates[fastest]:.3g} 1/s, so dt must be <= "
                         f"{RK4_STABILITY / rates[fastest]:.3g} s")
    n_save = int(math.floor(duration / save_dt)) + 1

    arr = lambda x: jnp.asarray(x, dtype=dtype)  # noqa: E731
    if wind_kind == "gusts":
        gridded_wind = _gust_field(ck, cfg, gusts, duration, z_rel, dtype)
    wind, t_range = _build_wind(ck, cfg, wind_kind, gridded_wind, arr)
    t_first = ck.number("ensemble.t_first", t_range[0] if math.isfinite(t_range[0]) else 0.0,
                        positive=False)
    default_last = t_range[1] - duration if math.isfinite(t_range[1]) else t_first + 3600.0
    t_last = _get(cfg, "ensemble.t_last")
    t_last = ck.number("ensemble.t_last", positive=False) if t_last is not None else default_last
    if wind_kind in ("gridded", "gusts") and gridded_wind is not None:
        if t_first < t_range[0] or t_last + duration > t_range[1]:
            ck.errors.append(
                f"ensemble release times [{t_first}, {t_last}] s plus ensemble.duration = "
                f"{duration} s leave the wind field's time range [{t_range[0]}, {t_range[1]}] s")
        if z_rel > gridded_wind.height_range[1] + 1e-9:
            ck.errors.append(f"release.z = {z_rel}: above the wind field's top "
                             f"{gridded_wind.height_range[1]} m")
    if t_last < t_first:
        ck.errors.append(f"ensemble.t_last = {t_last} < ensemble.t_first = {t_first}")
    vz_off = _get(cfg, "release.vz_offset")
    if measured_release is not None and wind is not None:
        vz_off = measured_release.vz_start - float(wind(0.0, jnp.asarray(z_rel))[2])
    elif vz_off is None:
        cd0 = cd if model_name == "point" else float(aero_mod.coefficients(
            aero_mod.prepare(table, interp), jnp.asarray(0.0, table.alpha.dtype))[0])
        vz_off = -float(fall.fall_speed(mass, rho_rel, area, cd0, mu_rel, drag, g))
    else:
        vz_off = ck.number("release.vz_offset", positive=False)
    ck.fail_if_any()

    n = int(n_drops)
    release_times = np.linspace(t_first, t_last, n) if n > 1 else np.array([t_first])
    a0 = math.radians(alpha0)
    if spread:  # one tilt per drop, evenly over alpha0 +- spread
        a0 = np.radians(np.linspace(alpha0 - spread, alpha0 + spread, n) if n > 1 else [alpha0])
    params = models.SondeParams(mass=arr(mass), area=arr(area), air=air, g=arr(g), cd=arr(cd),
                                inertia=arr(inertia), half_length=arr(half_length), aero=table,
                                drag=drag)
    meta = dict(model=model_name, inertia_case=case if inertia_value is None else "custom",
                inertia_kg_m2=inertia, aero_flow=flow, interp=interp, wind=wind_kind, dt_s=dt,
                save_dt_s=save_dt, precision=dtype, mass_kg=mass, area_m2=area,
                rho_kg_m3=rho_rel, air=air_kind, cd_point=cd, release_z_m=z_rel,
                vz_offset_ms=vz_off, drag_law=_get(cfg, "drag_law.kind", "paper"),
                drag_cd_scale=scale, drag_beta=float(drag.beta) if drag is not None else 0.0)
    return Simulation(model=models.get_model(model_name), params=params, wind=wind,
                      release_times=arr(release_times),
                      release=Release(z=arr(z_rel), vz_offset=arr(vz_off),
                                      alpha0=arr(a0)),
                      dt=arr(dt), n_inner=n_inner, n_save=n_save, interp=interp, dtype=dtype,
                      meta=meta)


def air_mod_density(air, z):
    """rho of any air at NumPy heights z (outside jit, for checks and metadata)."""
    return np.asarray(air.density(jnp.asarray(z)) + 0.0 * jnp.asarray(z))


def air_mod_viscosity(air, z):
    """mu of any air at NumPy heights z (outside jit)."""
    return np.asarray(air.viscosity(jnp.asarray(z)) + 0.0 * jnp.asarray(z))


def _read_sounding(ck: Checker, key: str, path):
    """The measured file of `air.file` / `wind.file`, through the readers, or None (error
    recorded, naming the setting)."""
    from . import io

    if path in (None, "", "???"):
        ck.errors.append(f"{key} = {path!r}: give the measured sonde file (ASPEN QC or AVAPS D)")
        return None
    try:
        return _read_one(path)
    except (io.SondeFileError, ValueError, IndexError) as err:
        ck.errors.append(f"{key} = {path}: {getattr(err, 'reason', err)}")
        return None


def _read_one(path):
    from . import io

    res = io.read_batch(str(path), mixed="keep")
    if res.errors:
        raise res.errors[0]
    if not res.sondes:
        raise ValueError("no sonde file found there")
    return res.sondes[0]


def _measured_release(ck: Checker, cfg: dict):
    """The free fall of `wind.file` (`sounding.measured_fall`): where and how fast the
    measured sonde starts, and how long it falls."""
    from .sounding import SoundingError, measured_fall

    ds = _read_sounding(ck, "wind.file", _get(cfg, "wind.file"))
    if ds is None:
        return None
    try:
        return measured_fall(ds)
    except SoundingError as err:
        ck.errors.append(f"wind.file = {_get(cfg, 'wind.file')}: {err.reason}")
        return None


def _build_air(ck: Checker, cfg: dict, kind: str, dtype):
    """`air.kind`: 'constant' (air.rho, air.mu), 'isa', or 'sounding' (air.file, air.humidity,
    air.dz)."""
    f = lambda x: jnp.asarray(x, dtype=dtype)  # noqa: E731
    if kind == "constant":
        rho = ck.number("air.rho", C.RHO_TUNNEL)
        mu = ck.number("air.mu", float(atm.sutherland_mu(288.15)))
        return air_mod.ConstantAir(rho=f(rho), mu=f(mu))
    if kind == "isa":
        return air_mod.StandardAir()
    if kind == "sounding":
        from .sounding import FallSettings, profile_air

        hum = ck.choice("air.humidity", ("dry", "moist"), "dry")
        dz = ck.number("air.dz", 10.0)
        ds = _read_sounding(ck, "air.file", _get(cfg, "air.file"))
        if ds is None or hum not in ("dry", "moist") or not dz > 0:
            return air_mod.ConstantAir(rho=f(C.RHO_TUNNEL), mu=f(1.8e-5))
        try:
            return profile_air(ds, FallSettings(dz=dz, humidity=hum), dtype=dtype)
        except ValueError as err:
            ck.errors.append(f"air.file = {_get(cfg, 'air.file')}: {err}")
    return air_mod.ConstantAir(rho=f(C.RHO_TUNNEL), mu=f(1.8e-5))


def build_drag_law(ck: Checker, cfg: dict, dtype):
    """`drag_law.kind`: 'paper' / 'aspen' (constant CD: drag_law.cd_scale, drag_law.beta = 0
    by default), or 'fitted' (drag_law.file, a `drag_law.yaml`; drag_law.sonde_type picks the
    law of one type). None when the group is absent (the paper's law)."""
    kind = _get(cfg, "drag_law.kind")
    if kind is None:
        return None
    kind = ck.choice("drag_law.kind", DRAG_LAWS)
    re_ref = ck.number("drag_law.re_ref", fall.RE_REF)
    if kind in ("paper", "aspen"):
        scale = ck.number("drag_law.cd_scale", 1.0)
        beta = ck.number("drag_law.beta", 0.0, positive=False)
        return fall.DragLaw.make(scale, beta, re_ref, dtype=dtype)
    if kind == "fitted":
        path = _get(cfg, "drag_law.file")
        if path in (None, "", "???"):
            ck.errors.append("drag_law.file = None: drag_law=fitted needs the drag_law.yaml "
                             "that dropjax-loop or dropjax-calibrate target=drag_law wrote")
            return None
        try:
            return fall.DragLawFile.read(path).law(_get(cfg, "drag_law.sonde_type"), dtype=dtype)
        except fall.DragLawError as err:
            ck.errors.append(str(err))
    return None


def _build_wind(ck: Checker, cfg: dict, kind: str, gridded, arr):
    inf = (-math.inf, math.inf)
    if kind == "loglaw":
        return wind_mod.LogLawWind(ustar=arr(ck.number("wind.ustar", 1.7)),
                                   z0=arr(ck.number("wind.z0", 0.03))), inf
    if kind == "uniform":
        uvw = [ck.number(f"wind.{c}", 0.0, positive=False) for c in "uvw"]
        return wind_mod.UniformWind(uvw=arr(uvw)), inf
    if kind == "shear":
        return wind_mod.LinearShearWind(u0=arr(ck.number("wind.u0", 10.0, positive=False)),
                                        shear=arr(ck.number("wind.shear", 0.05, positive=False))), inf
    if kind == "sounding":
        from .sounding import FallSettings, profile_wind

        ds = _read_sounding(ck, "wind.file", _get(cfg, "wind.file"))
        w = ck.choice("wind.w", ("none", "aspen"), "none")
        if ds is None or w not in ("none", "aspen"):
            return None, inf
        wz = _get(cfg, "wind.dz", 10.0)
        return profile_wind(ds, FallSettings(dz=float(wz)), w=w, dtype=arr(0.0).dtype), inf
    if kind in ("gridded", "gusts"):
        if gridded is None:
            ck.errors.append("wind.kind = 'gridded': no wind field was given")
            return None, inf
        g = jax_tree_cast(gridded, arr)
        return g, g.time_range
    return None, inf


def _gust_settings(ck: Checker) -> dict:
    """The settings of `wind.kind = gusts` (`wind.gust_wind`'s), checked with the others."""
    out = {k: ck.number(f"wind.{k}", d, allow_zero=True) for k, d in
           (("ustar", 1.7), ("z0", 0.03), ("sigma_u", 3.0), ("sigma_v", 2.0), ("sigma_w", 1.5))}
    out["seed"] = ck.number("wind.seed", 0, allow_zero=True)
    return out


def _gust_field(ck: Checker, cfg: dict, settings: dict, duration: float, z_rel: float, dtype):
    """`wind.gust_wind` from t = 0 to the last release plus the fall (+10 s), up to the
    release height (whole 5 m levels)."""
    t_last = _get(cfg, "ensemble.t_last")
    t_hi = (ck.number("ensemble.t_last", positive=False) if t_last is not None else
            ck.number("ensemble.t_first", 0.0, positive=False) + 3600.0) + duration
    if not math.isfinite(t_hi):
        return None  # the error is recorded
    kw = {k: v for k, v in settings.items() if k != "seed"}
    return wind_mod.gust_wind(t_end=math.ceil(t_hi + 10.0), z_top=5.0 * math.ceil(z_rel / 5.0),
                              seed=int(settings["seed"]), dtype=jnp.dtype(dtype), **kw)


def jax_tree_cast(tree, arr):
    """Cast every leaf of a pytree with `arr` (dtype conversion)."""
    import jax

    return jax.tree_util.tree_map(arr, tree)
