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
from . import fall, models, sanity
from . import environment as env
from . import wind as wind_mod
from .integrate import Release
from .validate import Checker, ConfigError, check_writable, lookup, plain  # noqa: F401

WIND_KINDS = ("loglaw", "uniform", "shear", "gridded", "sounding", "gusts")
DRAG_LAWS = env.DRAG_LAWS
PRECISIONS = ("float32", "float64")
#: RK4's stability region reaches about 2.8 on the real and imaginary axes; we
#: keep dt * (fastest rate) below this, with the fastest rate evaluated at twice
#: the terminal speed to leave room for gusts.
RK4_STABILITY = 2.5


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


def build_simulation(cfg, gridded_wind: wind_mod.GriddedWind | None = None) -> Simulation:
    """Validate `cfg` and build the simulation inputs (see module docstring).

    `gridded_wind` supplies the field when `wind.kind` is 'gridded'.
    """
    # Long on purpose: every setting is read and checked here, in one place and in order,
    # so that one ConfigError names all bad values before anything is built or compiled.
    cfg = plain(cfg)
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
    gusts = env.gust_settings(ck) if wind_kind == "gusts" else None

    case = lookup(cfg, "inertia.case", "I1")
    inertia_value = lookup(cfg, "inertia.value")
    if inertia_value is not None:
        inertia = ck.number("inertia.value")
    elif case in C.INERTIA_CASES:
        inertia = C.inertia(case, mass, diameter, height) if mass > 0 else math.nan
    else:
        ck.errors.append(f"inertia.case = {case!r}: unknown; choose one of {list(C.INERTIA_CASES)}"
                         " or set inertia.value")
        inertia = math.nan

    if isinstance(lookup(cfg, "ensemble.n_drops"), bool):  # float(True) is 1: not a count
        ck.errors.append(f"ensemble.n_drops = {lookup(cfg, 'ensemble.n_drops')!r}: must be a "
                         "whole number of drops, not true/false")
    elif n_drops == n_drops and n_drops != int(n_drops):
        ck.errors.append(f"ensemble.n_drops = {n_drops!r}: must be a whole number")
    for key, x, (lo, hi), u in (("sonde.mass", mass, sanity.SONDE_MASS_RANGE, "kg"),
                                ("sonde.area", area, sanity.SONDE_AREA_RANGE, "m2")):
        if x > 0 and (err := sanity.out_of_range(key, x, lo, hi, u, " (real sondes: mini "
                                                  "0.158 kg, 0.04 m2; RD41 0.32 kg, 0.09 m2)")):
            ck.errors.append(err)
    table = None
    member = lookup(cfg, "aero.table_ensemble")
    if member is not None and (isinstance(member, bool) or not isinstance(member, int)):
        ck.errors.append(f"aero.table_ensemble = {member!r}: must be a whole number (a member "
                         "of dropjax.aero_ensemble.table_ensemble) or null")
        member = None
    try:
        table_file = lookup(cfg, "aero.table")
        if flow in aero_mod.FLOWS or table_file:
            table = aero_mod.load_table(flow if flow in aero_mod.FLOWS else "smooth",
                                        path=table_file, ensemble=member,
                                        dtype=dtype if dtype in PRECISIONS else None)
    except ValueError as err:
        ck.errors.append(f"aero.table: {err}")
    measured_release = None
    if wind_kind == "sounding" and lookup(cfg, "wind.release_from_file", True):
        measured_release = env.measured_release(ck, cfg)
        if measured_release is not None:  # the file's first free-fall height, its measured vz
            z_rel = measured_release.z_start
            duration = max(duration, 1.3 * measured_release.duration)
    air = env.build_air(ck, cfg, air_kind, dtype if dtype in PRECISIONS else None)
    drag = env.build_drag_law(ck, cfg, dtype if dtype in PRECISIONS else None)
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
        rho = float(np.max(env.density_at(air, np.linspace(0.0, max(z_rel, 0.0), 64))))
        rho_rel = float(env.density_at(air, np.asarray([z_rel]))[0])
        mu_rel = float(env.viscosity_at(air, np.asarray([z_rel]))[0])
    scale = float(drag.cd_scale) if drag is not None else 1.0
    vt = float(fall.terminal_speed(mass, rho, area, scale * min(cd, float(np.min(table.cd)))))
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
        gridded_wind = env.gust_field(ck, cfg, gusts, duration, z_rel, dtype)
    wind, t_range = env.build_wind(ck, cfg, wind_kind, gridded_wind, arr)
    t_first = ck.number("ensemble.t_first", t_range[0] if math.isfinite(t_range[0]) else 0.0,
                        positive=False)
    default_last = t_range[1] - duration if math.isfinite(t_range[1]) else t_first + 3600.0
    t_last = lookup(cfg, "ensemble.t_last")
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
    vz_off = lookup(cfg, "release.vz_offset")
    if measured_release is not None and wind is not None:
        vz_off = measured_release.vz_start - float(wind(0.0, jnp.asarray(z_rel))[2])
    elif vz_off is None:
        cd0 = cd if model_name == "point" else float(aero_mod.coefficients(
            aero_mod.prepare(table, interp), jnp.asarray(0.0, table.alpha.dtype))[0])
        vz_off = -float(fall.fall_speed(mass, rho_rel, area, cd0, mu_rel, drag, g))
    else:
        vz_off = ck.number("release.vz_offset", positive=False)
        if err := sanity.out_of_range("release.vz_offset", vz_off, -sanity.RELEASE_SPEED_MAX,
                                      sanity.RELEASE_SPEED_MAX, "m/s", " (a fall speed; null "
                                      "releases the sonde at its terminal speed)"):
            ck.errors.append(err)
    ck.fail_if_any()

    n = int(n_drops)
    check_memory(ck, n, n_save, 8 if model_name == "alternative" else 6,
                 4 if dtype == "float32" else 8)
    sanity.check_work(ck.errors, f"integrator.dt = {dt:g}, ensemble.n_drops = {n}, "
                      f"ensemble.duration = {duration:g}", n, duration / dt, n_save, 0,
                      "use a larger integrator.dt (0.05 s is converged), fewer drops or a "
                      "shorter ensemble.duration")
    ck.fail_if_any()
    release_times = np.linspace(t_first, t_last, n) if n > 1 else np.array([t_first])
    a0 = math.radians(alpha0)
    if spread:  # one tilt per drop, evenly over alpha0 +- spread
        a0 = np.radians(np.linspace(alpha0 - spread, alpha0 + spread, n) if n > 1 else [alpha0])
    params = models.SondeParams(mass=arr(mass), area=arr(area), air=air, g=arr(g), cd=arr(cd),
                                inertia=arr(inertia), half_length=arr(half_length), aero=table,
                                drag=drag)
    meta = dict(model=model_name, inertia_case=case if inertia_value is None else "custom",
                inertia_kg_m2=inertia, aero_flow=flow, aero_table_ensemble=-1 if member is None else member, interp=interp, wind=wind_kind, dt_s=dt,
                save_dt_s=save_dt, precision=dtype, mass_kg=mass, area_m2=area,
                rho_kg_m3=rho_rel, air=air_kind, cd_point=cd, release_z_m=z_rel,
                vz_offset_ms=vz_off, drag_law=lookup(cfg, "drag_law.kind", "paper"),
                drag_cd_scale=scale, drag_beta=float(drag.beta) if drag is not None else 0.0)
    return Simulation(model=models.get_model(model_name), params=params, wind=wind,
                      release_times=arr(release_times),
                      release=Release(z=arr(z_rel), vz_offset=arr(vz_off),
                                      alpha0=arr(a0)),
                      dt=arr(dt), n_inner=n_inner, n_save=n_save, interp=interp, dtype=dtype,
                      meta=meta)


#: Refuse an ensemble whose outputs alone would take more than this share of the memory.
MEMORY_FRACTION = 0.5


def available_memory_bytes() -> int:
    """Physical memory of this machine (bytes; 0 where the system does not say)."""
    import os

    try:
        return int(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))
    except (ValueError, OSError, AttributeError):
        return 0


def check_memory(ck: Checker, n_drops: int, n_save: int, n_state: int, itemsize: int) -> None:
    """Refuse, before compiling, an ensemble whose saved trajectories (state, acceleration,
    wind, CD, alpha, landed flag per sample; XLA keeps the vmapped outputs and about as much
    again while integrating) exceed `MEMORY_FRACTION` of the machine, with the way out."""
    per = n_save * ((n_state + 3 + 3 + 3) * itemsize + 1)
    need = 2 * n_drops * per
    have = available_memory_bytes()
    if have and need > MEMORY_FRACTION * have:
        fit = max(1, int(MEMORY_FRACTION * have // (2 * per)))
        ck.errors.append(
            f"ensemble.n_drops = {n_drops}: the trajectories need about {need / 2**30:.1f} GiB, "
            f"more than {MEMORY_FRACTION:.0%} of this machine's {have / 2**30:.1f} GiB; run at "
            f"most ~{fit} drops at once, or in chunks with dropjax.sharding.simulate_chunked "
            "(bounded memory, the same results)")

