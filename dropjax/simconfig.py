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
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from . import environment as env
from . import fall, models, sanity
from . import wind as wind_mod
from .defaults import default
from .integrate import Release
from .sanity import MEMORY_FRACTION, available_memory_bytes
from .simsettings import PRECISIONS, WIND_KINDS, SimSettings  # noqa: F401
from .validate import Checker, ConfigError, check_writable, lookup, plain  # noqa: F401

DRAG_LAWS = env.DRAG_LAWS
#: RK4's stability region reaches about 2.8 on the real and imaginary axes; we
#: keep dt * (fastest rate) below this, with the fastest rate evaluated at twice
#: the terminal speed to leave room for gusts.
RK4_STABILITY = 2.5


@dataclasses.dataclass(frozen=True)
class SimInfo:
    """What a simulation flies, as typed values (trajectories.nc's attributes: `as_dict`)."""

    model: str
    inertia_case: str
    inertia_kg_m2: float
    aero_flow: str
    aero_table_ensemble: int
    interp: str
    wind: str
    dt_s: float
    save_dt_s: float
    precision: str
    mass_kg: float
    area_m2: float
    rho_kg_m3: float
    air: str
    cd_point: float
    release_z_m: float
    vz_offset_ms: float
    drag_law: str
    drag_cd_scale: float
    drag_beta: float

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


@dataclasses.dataclass(frozen=True)
class Simulation:
    """Everything `integrate.simulate_ensemble` needs, plus metadata for output: `info`
    typed, `meta` the same as a dict (trajectories.nc's attributes; a caller may add to it)."""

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
    info: SimInfo | None = None


def build_simulation(cfg, gridded_wind: wind_mod.GriddedWind | None = None) -> Simulation:
    """Validate `cfg` and build the simulation inputs (see module docstring).

    `gridded_wind` supplies the field when `wind.kind` is 'gridded'. Three passes of checks,
    each ending in one `ConfigError` naming every bad setting: the settings themselves, then
    what the built world makes of them (the RK4 step's stability, the wind's extent, the
    release speed), then the size of the work.
    """
    cfg = plain(cfg)
    ck = Checker(cfg)
    s = SimSettings.read(ck)
    gusts = env.gust_settings(ck) if s.wind_kind == "gusts" else None
    dtype = s.integrator.dtype
    table = s.aero.load(ck, dtype)
    z_rel, duration, measured = s.release.z, s.ensemble.duration, None
    if s.wind_kind == "sounding" and lookup(cfg, "wind.release_from_file", True):
        measured = env.measured_release(ck)
        if measured is not None:  # the file's first free-fall height, its measured vz
            z_rel, duration = measured.z_start, max(duration, 1.3 * measured.duration)
    air = env.build_air(ck, s.air_kind, dtype)
    drag = env.read_drag_law(ck, view="one", dtype=dtype)
    if s.integrator.precision == "float64" and not jax.config.jax_enable_x64:
        ck.errors.append("integrator.precision = 'float64' needs jax_enable_x64 (the entry points "
                         "set it; call jax.config.update('jax_enable_x64', True) first)")
    ck.fail_if_any()

    n_inner = s.integrator.n_inner(ck)
    rho, rho_rel, mu_rel = _air_numbers(ck, s.air_kind, air, z_rel)
    scale = float(drag.cd_scale) if drag is not None else 1.0
    check_stability(ck, s, table, rho, scale)
    n_save = s.integrator.n_save(duration)
    arr = lambda x: jnp.asarray(x, dtype=dtype)  # noqa: E731
    if gusts is not None:
        gridded_wind = env.gust_field(ck, gusts, duration, z_rel, dtype)
    wind, t_range = env.build_wind(ck, s.wind_kind, gridded_wind, arr)
    t_first, t_last = s.ensemble.release_span(ck, t_range)
    _check_span(ck, s.wind_kind, gridded_wind, t_range, (t_first, t_last), duration, z_rel)
    vz_off = _release_vz(ck, s, measured, wind, z_rel, table, rho_rel, mu_rel, drag)
    ck.fail_if_any()

    n = int(s.ensemble.n_drops)
    _check_size(ck, s, n, n_save, duration)
    ck.fail_if_any()
    release_times = np.linspace(t_first, t_last, n) if n > 1 else np.array([t_first])
    sd = s.sonde
    params = models.SondeParams(mass=arr(sd.mass), area=arr(sd.area), air=air, g=arr(s.g),
                                cd=arr(s.cd), inertia=arr(s.inertia.value),
                                half_length=arr(sd.half_length), aero=table, drag=drag)
    info = _sim_info(s, lookup(cfg, "drag_law.kind", "paper"), drag, z_rel, vz_off, rho_rel)
    return Simulation(model=s.model, params=params, wind=wind, release_times=arr(release_times),
                      release=Release(z=arr(z_rel), vz_offset=arr(vz_off),
                                      alpha0=arr(s.release.alpha0(n))),
                      dt=arr(s.integrator.dt), n_inner=n_inner, n_save=n_save,
                      interp=s.aero.interp, dtype=dtype, meta=info.as_dict(), info=info)



def _release_vz(ck: Checker, s: SimSettings, measured, wind, z_rel, table, rho_rel, mu_rel,
                drag) -> float:
    """The release's vertical speed relative to the air: a measured sonde's first free-fall
    vz (less the wind's w there), else the terminal speed of the model's reference CD, else
    the setting."""
    if measured is not None and wind is not None:
        return measured.vz_start - float(wind(0.0, jnp.asarray(z_rel))[2])
    if s.release.vz_offset is None:
        cd0 = s.model.reference_cd(s.cd, table, s.aero.interp)
        return -float(fall.fall_speed(s.sonde.mass, rho_rel, s.sonde.area, cd0, mu_rel, drag,
                                      s.g))
    return s.release.checked_vz_offset(ck)


def _check_size(ck: Checker, s: SimSettings, n: int, n_save: int, duration: float) -> None:
    """The memory of the saved samples and the integration steps of the run, refused with the
    estimate and the way out when too large."""
    dtype = s.integrator.dtype
    check_memory(ck, n, n_save, s.model.n_state, 4 if dtype == "float32" else 8)
    sanity.check_work(ck.errors, f"integrator.dt = {s.integrator.dt:g}, ensemble.n_drops = {n}, "
                      f"ensemble.duration = {duration:g}", n, duration / s.integrator.dt, n_save,
                      0, "use a larger integrator.dt (0.05 s is converged), fewer drops or a "
                      "shorter ensemble.duration")


def _sim_info(s: SimSettings, law_kind: str, drag, z_rel, vz_off, rho_rel) -> SimInfo:
    """What the run's files and log say about the simulation (typed, JSON-ready)."""
    sd = s.sonde
    return SimInfo(model=s.model.name, inertia_case=s.inertia.case,
                   inertia_kg_m2=s.inertia.value, aero_flow=s.aero.flow,
                   aero_table_ensemble=s.aero.member, interp=s.aero.interp, wind=s.wind_kind,
                   dt_s=s.integrator.dt, save_dt_s=s.integrator.save_dt,
                   precision=s.integrator.dtype, mass_kg=sd.mass, area_m2=sd.area,
                   rho_kg_m3=rho_rel, air=s.air_kind, cd_point=s.cd, release_z_m=z_rel,
                   vz_offset_ms=vz_off, drag_law=law_kind,
                   drag_cd_scale=float(drag.cd_scale) if drag is not None else 1.0,
                   drag_beta=float(drag.beta) if drag is not None else 0.0)

def _air_numbers(ck: Checker, air_kind: str, air, z_rel: float) -> tuple[float, float, float]:
    """(the densest air the sonde meets, the density and viscosity at the release): the
    first sets the fastest drag relaxation and pitch rate."""
    if air_kind == "constant":  # the configured numbers themselves (as before air profiles)
        rho = ck.number("air.rho", default(ck.cfg, "air.rho"))
        return rho, rho, ck.number("air.mu", env.SUTHERLAND_MU_15C)
    rho = float(np.max(env.density_at(air, np.linspace(0.0, max(z_rel, 0.0), 64))))
    return (rho, float(env.density_at(air, np.asarray([z_rel]))[0]),
            float(env.viscosity_at(air, np.asarray([z_rel]))[0]))


def check_stability(ck: Checker, s: SimSettings, table, rho: float, scale: float) -> None:
    """The explicit RK4 step resolves the fastest rate: the drag relaxation 2 g / V_t and,
    for a model that pitches, its pitch frequency at twice the terminal speed."""
    sd = s.sonde
    vt = float(fall.terminal_speed(sd.mass, rho, sd.area,
                                   scale * min(s.cd, float(np.min(table.cd)))))
    rates = {"drag relaxation 2g/V_t": 2 * s.g / vt}
    pitch = s.model.pitch_frequency(table, rho, sd.area, sd.half_length, 2 * vt, s.inertia.value)
    if pitch is not None:
        rates["pitch frequency"] = pitch
    fastest = max(rates, key=rates.get)
    dt = s.integrator.dt
    if dt * rates[fastest] > RK4_STABILITY:
        ck.errors.append(f"integrator.dt = {dt}: too large for a stable RK4 step; the {fastest} "
                         f"is {rates[fastest]:.3g} 1/s, so dt must be <= "
                         f"{RK4_STABILITY / rates[fastest]:.3g} s")


def _check_span(ck: Checker, wind_kind: str, gridded, t_range, span, duration, z_rel) -> None:
    """The releases and falls inside a gridded wind's time range and below its top."""
    t_first, t_last = span
    if wind_kind in ("gridded", "gusts") and gridded is not None:
        if t_first < t_range[0] or t_last + duration > t_range[1]:
            ck.errors.append(
                f"ensemble release times [{t_first}, {t_last}] s plus ensemble.duration = "
                f"{duration} s leave the wind field's time range [{t_range[0]}, {t_range[1]}] s")
        if z_rel > gridded.height_range[1] + 1e-9:
            ck.errors.append(f"release.z = {z_rel}: above the wind field's top "
                             f"{gridded.height_range[1]} m")
    if t_last < t_first:
        ck.errors.append(f"ensemble.t_last = {t_last} < ensemble.t_first = {t_first}")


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

