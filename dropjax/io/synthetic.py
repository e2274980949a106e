"""Synthetic sondes in the common layout, for tests and closed-loop checks (one generator).

* :func:`synthetic_sonde`: a steady point-model fall through the ISA atmosphere (optional
  constant vertical air motion ``w_air`` and ``fall_speed_factor``);
* :func:`synthetic_fall`: a fall through a tropical-like atmosphere with a red (AR(1))
  vertical air motion, different in every sonde, and ONE hidden effect of the loop's
  candidates (the table below); :func:`write_synthetic_set` writes a set of them as
  ASPEN-QC-like files;
* :func:`write_avaps_d_like`: a sonde as an AVAPS D text file;
* the building blocks :func:`ar1_series` (a red series from a seeded generator) and
  :func:`euler_fall` (the explicit fall z_{i+1} = z_i + dt vz_i to the surface).

Hidden effects of :func:`synthetic_fall` (ASPEN's RD41 settings in the attributes: 320 g,
900 cm^2, CD 0.61; sampled at 2 Hz):

==========================  =============================================================
``None`` / ``"control"``    nothing: the sonde falls at ASPEN's dry-density terminal speed
``drag_scale``              m/(CD A) times ``c`` (default 1.05)
``drag_vs_reynolds``        CD = 0.61 (Re / re_ref)^beta (default beta 0.25, re_ref 1.5e5)
``humidity``                the terminal speed of the moist density
``vertical_air_motion``     a shared w(z) (default 0.5 sin(2 pi z / 4000 m))
``vertical_acceleration``   dynamics: released at rest, integrated with the point model
                            (m dv/dt = D - m g), so the sonde is not at its terminal speed
``release_transient``       falls faster by ``A exp(-t / tau)`` (default 4 m/s, 8 s)
``pendulum``                ``A sin(2 pi t / P + phase)`` in vz (default 0.4 m/s, 2.5 s)
``gps_noise``               white noise on the measured vz (default 0.3 m/s)
``sonde_drag_scatter``      a fall-speed factor per sonde, N(1, 0.04)
``air_density``             nothing extra: the falls follow the data's density; fit them
                            with a baseline that does not (``base_density='isa'``)
==========================  =============================================================

Why its own fall integrators (:func:`euler_fall`, ``_fall_from_rest``) and not the simulator's
(`dropjax.integrate`, RK4 at fine steps): this generator is the truth of the loop's scenarios
and of the replay and calibration tests, and its records are defined by these recursions (a
measured vz sample, the height it moves the sonde by in one 0.5 s step). Another integrator of
the same physics gives other records: ten times finer steps of the same dynamics move the
``vertical_acceleration`` fall by up to 0.17 m and 0.008 m/s, and the exact integral of the
kinematic fall moves a height by up to 0.9 m (8 km falls, measured for issue 24), which would
change every scenario number in the README. The generator is also NumPy outside jit, so the
tests' truth does not depend on the code they test.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import xarray as xr

from .. import fall
from ..atmosphere import (
    R_DRY_ASPEN_QC,
    rho_dry,
    rho_moist,
    standard_atmosphere,
    sutherland_mu,
)
from ..constants import SONDES, G
from .common import build_sonde_dataset

__all__ = [
    "HIDDEN_EFFECTS",
    "ar1_series",
    "euler_fall",
    "point_model_fall_speed",
    "synthetic_atmosphere",
    "synthetic_fall",
    "synthetic_sonde",
    "true_w",
    "write_avaps_d_like",
    "write_synthetic_set",
]

HIDDEN_EFFECTS = ("control", "drag_scale", "drag_vs_reynolds", "humidity",
                  "vertical_air_motion", "vertical_acceleration", "release_transient",
                  "pendulum", "gps_noise", "sonde_drag_scatter", "air_density")

_DEFAULTS = {
    "drag_scale": {"c": 1.05},
    "drag_vs_reynolds": {"beta": 0.25, "re_ref": 1.5e5},
    "vertical_air_motion": {"amplitude": 0.5, "wavelength_m": 4000.0},
    "release_transient": {"A": 4.0, "tau_s": 8.0},
    "pendulum": {"A": 0.4, "period_s": 2.5},
    "gps_noise": {"sigma": 0.3},
    "sonde_drag_scatter": {"sd": 0.04},
}
R_SYN = R_DRY_ASPEN_QC  # 287.0: the synthetic dry density's gas constant (the loop's default)
M_PER_DEG = 111_195.0   # metres per degree of latitude (the drift of the synthetic tracks)


# --------------------------------------------------------------------------- building blocks
def ar1_series(rng: np.random.Generator, n: int, sd: float, tau_s: float, dt: float,
               start: float | None = None) -> np.ndarray:
    """A red (AR(1)) series x_i = phi x_{i-1} + e_i, phi = exp(-dt / tau_s), stationary
    standard deviation ``sd``.

    **Arguments:**

    - `rng`: the generator (its draws: with `start=None`, x_0 ~ N(0, sd) and then `n`
      innovations of which the first is unused; with a `start` value, `n - 1` innovations).
    - `n`: length; `sd`: standard deviation (m/s); `tau_s`, `dt`: time scale and step (s).
    - `start`: x_0 (default: drawn from the stationary distribution).

    **Returns:** the series, shape `(n,)`. With `start=0.0` it is the recursion
    `w = a w + sqrt(1 - a^2) sd rng.standard_normal()` drawn once per step.
    """
    phi = np.exp(-dt / tau_s)
    scale = sd * np.sqrt(1.0 - phi * phi)
    x = np.empty(n)
    if start is None:
        x[0] = rng.normal(0.0, sd)
        innov = rng.normal(0.0, scale, n)
    else:
        x[0] = start
        innov = np.concatenate([[0.0], rng.normal(0.0, scale, max(n - 1, 0))])
    for i in range(1, n):
        x[i] = phi * x[i - 1] + innov[i]
    return x


def euler_fall(z0: float, dt: float, vz_at, n_max: int | None = None):
    """The explicit fall z_{i+1} = z_i + dt vz_i from `z0` to the surface (the synthetic
    record's definition, not an approximation to be refined: module docstring).

    **Arguments:** `z0` (m), `dt` (s), `vz_at(z, i)` (the vertical velocity at height `z`,
    step `i`; m/s, negative down), `n_max` (at most `n_max - 1` samples; default no limit).

    **Returns:** `(z, vz)`: the heights above the surface and the velocities used there.
    """
    zs, vzs = [z0], []
    z = z0
    while z > 0.0 and (n_max is None or len(vzs) < n_max - 1):
        vz = vz_at(z, len(vzs))
        vzs.append(vz)
        z = z + dt * vz
        zs.append(z)
    return np.asarray(zs[:len(vzs)]), np.asarray(vzs)


def _drifting_sonde(t, dt, z, p, T, rh, vz, w_aspen, u, v, lat0, lon0, launch_time, attrs):
    """The dataset of a sonde carried by a constant wind (u, v) from (lat0, lon0)."""
    n = t.size
    lat = lat0 + np.cumsum(np.full(n, v * dt)) / M_PER_DEG
    lon = lon0 + np.cumsum(np.full(n, u * dt)) / (M_PER_DEG * np.cos(np.deg2rad(lat0)))
    release = np.datetime64(launch_time, "ns")
    time_utc = release + (t * 1e9).round().astype("timedelta64[ns]")
    data = {"z": z, "z_geopotential": z, "p": p, "T": T, "rh": rh, "u": np.full(n, u),
            "v": np.full(n, v), "vz": vz, "w_aspen": w_aspen, "lat": lat, "lon": lon}
    return build_sonde_dataset(time_utc, release, data, attrs)


def _attrs(sonde_id, mass_kg, chute_area_m2, drag_coef, comment) -> dict:
    return {"sonde_id": sonde_id, "source_file": "", "file_kind": "synthetic",
            "mass_kg": mass_kg, "chute_area_m2": chute_area_m2, "drag_coef": drag_coef,
            "SondeModel": "RSS421", "aspen_comment": comment}


# --------------------------------------------------------------------------- steady ISA fall
def point_model_fall_speed(rho, mass_kg: float, chute_area_m2: float, drag_coef: float,
                           g: float = G):
    """Terminal fall speed of ASPEN's constant-CD point model, sqrt(2 m g / (rho CD A)):
    `dropjax.fall.terminal_speed` with the arguments in this order (rho first)."""
    return fall.terminal_speed(mass_kg, rho, chute_area_m2, drag_coef, g)


def synthetic_sonde(
    *,
    z0: float = 10000.0,
    dt: float = 0.25,
    mass_kg: float = SONDES["RD41"]["mass"],
    chute_area_m2: float = SONDES["RD41"]["area"],
    drag_coef: float = SONDES["RD41"]["cd"],
    fall_speed_factor: float = 1.0,
    w_air: float = 0.0,
    rh: float = 0.5,
    u: float = 5.0,
    v: float = -3.0,
    launch_time: str = "2024-08-13T17:42:18.750",
    sonde_id: str = "999999999",
    lat0: float = 13.0,
    lon0: float = -57.0,
) -> xr.Dataset:
    """A fall from ``z0`` to the surface at ASPEN's point-model terminal speed (ISA p, T; dry
    density), times ``fall_speed_factor``, plus a constant vertical air motion ``w_air``;
    constant wind (u, v) carries the sonde. ``w_aspen`` is what ASPEN would retrieve from it:
    vz + V_t(rho_dry) (= w_air when ``fall_speed_factor`` is 1)."""
    def vt(z):
        p, T = standard_atmosphere(z)
        return point_model_fall_speed(rho_dry(p, T), mass_kg, chute_area_m2, drag_coef)

    z, _ = euler_fall(z0, dt, lambda z, i: w_air - fall_speed_factor * vt(z))
    z = np.asarray(z, dtype=np.float64)
    n = z.size
    p, T = standard_atmosphere(z)
    v_t = vt(z)
    vz = w_air - fall_speed_factor * v_t
    return _drifting_sonde(np.arange(n) * dt, dt, z, p, T, np.full(n, rh), vz, vz + v_t, u, v,
                           lat0, lon0, launch_time,
                           _attrs(sonde_id, mass_kg, chute_area_m2, drag_coef, "synthetic"))


# --------------------------------------------------------------------------- one hidden effect
def true_w(z, effect=None, params=None):
    """The hidden shared vertical air motion w(z) (zero unless ``vertical_air_motion``)."""
    z = np.asarray(z, float)
    if effect != "vertical_air_motion":
        return np.zeros_like(z)
    p = {**_DEFAULTS["vertical_air_motion"], **(params or {})}
    if "layers" in p:  # layers of air motion aloft: (bottom m, top m, w m/s), smooth edges
        edge = p.get("edge_m", 150.0)
        return sum(w * 0.5 * (np.tanh((z - z0) / edge) - np.tanh((z - z1) / edge))
                   for z0, z1, w in p["layers"]) + np.zeros_like(z)
    return p["amplitude"] * np.sin(2.0 * np.pi * z / p["wavelength_m"])


def synthetic_atmosphere(dT0: float = 12.0, rh0: float = 0.85, z_max: float = 20000.0,
                         dz: float = 10.0):
    """Heights (m) and p (Pa), T (K), rh (0-1) on a grid: ISA T + ``dT0`` fading linearly to 0
    at 16 km, hydrostatic dry pressure from 1010 hPa, RH ``rh0`` exp(-z / 4 km) + 0.05."""
    z = np.arange(0.0, z_max + dz, dz)
    _, t_isa = standard_atmosphere(z)
    T = t_isa + dT0 * np.clip(1.0 - z / 16000.0, 0.0, 1.0)
    lnp = np.log(101000.0) - np.concatenate(
        [[0.0], np.cumsum(G / (R_SYN * 0.5 * (T[1:] + T[:-1])) * dz)])
    rh = np.clip(rh0 * np.exp(-z / 4000.0) + 0.05, 0.0, 1.0)
    return z, np.exp(lnp), T, rh


def _terminal(z, atm, effect, prm, mass, area, cd, q=1.0):
    zg, pg, Tg, rhg = atm
    p, T, rh = np.interp(z, zg, pg), np.interp(z, zg, Tg), np.interp(z, zg, rhg)
    rho = rho_moist(p, T, rh) if effect == "humidity" else rho_dry(p, T, R_SYN)
    if effect == "drag_vs_reynolds":
        law = fall.DragLaw(cd_scale=1.0, beta=prm["beta"], re_ref=prm["re_ref"], reynolds=True)
        V = fall.fall_speed(mass, rho, area, cd, sutherland_mu(T), law, g=G)
    else:
        K = fall.mass_ratio(mass, cd, area)
        if effect == "drag_scale":
            K = K * prm["c"]
        V = fall.terminal_speed_k(K, rho, G)
    return q * V, rho, p, T, rh


def _fall_from_rest(z0, dt, n_max, w_air, atm, prm, mass, area, cd):
    """Point-model dynamics in the vertical, released at rest: m dv/dt = D - m g, RK2 at
    dt / 5; the drag per unit mass is g (rel / V_t(z))^2, V_t tabulated on the grid. Returns
    the lists of heights (one more than velocities) and velocities. Kept apart from the
    simulator's RK4 on purpose: its steps define the scenario's data (module docstring)."""
    sub = 5
    h = dt / sub
    zg = atm[0]
    dzg = float(zg[1] - zg[0])
    k_tab = (G / _terminal(zg, atm, None, prm, mass, area, cd)[0] ** 2).tolist()
    zs, vzs = [z0], []
    z, vz = z0, 0.0
    while z > 0.0 and len(vzs) < n_max - 1:
        i = len(vzs)
        vzs.append(vz)
        w_i = float(w_air(z, i))
        for _ in range(sub):
            j = min(max(int(z / dzg), 0), len(k_tab) - 2)
            fr = z / dzg - j
            k = k_tab[j] + (k_tab[j + 1] - k_tab[j]) * fr
            rel = w_i - vz
            a1 = -G + k * rel * abs(rel)
            rel2 = w_i - (vz + h * a1)
            a2 = -G + k * rel2 * abs(rel2)
            z += h * (vz + 0.5 * h * a1)
            vz += 0.5 * h * (a1 + a2)
        zs.append(z)
    return np.asarray(zs[:len(vzs)]), np.asarray(vzs)


def synthetic_fall(effect=None, params=None, *, seed: int = 0, z0: float = 8000.0,
                   dt: float = 0.5, noise_sd: float = 0.2, noise_tau_s: float = 20.0,
                   dT0: float | None = None, rh0: float = 0.85,
                   mass_kg: float = SONDES["RD41"]["mass"],
                   chute_area_m2: float = SONDES["RD41"]["area"],
                   drag_coef: float = SONDES["RD41"]["cd"],
                   launch_time: str = "2024-08-13T12:00:00.000", sonde_id: str = "900000000",
                   u: float = 6.0, v: float = -2.0,
                   declared_mass_kg: float | None = None, w_layers: dict | None = None,
                   flight: str = "", cd_growth_per_s: float = 0.0) -> xr.Dataset:
    """One synthetic measured fall (the readers' layout, ``file_kind='synthetic'``) with the
    hidden ``effect`` (see the module docstring); ``params`` override its defaults. The
    generator's draws, in order: the warm offset (when ``dT0`` is None), the sonde's factor
    (``sonde_drag_scatter``), the red w (:func:`ar1_series`), the pendulum phase, the white
    noise (``gps_noise``). ``declared_mass_kg``: the mass the file's attributes (and ASPEN's
    w_wind) say, when it is not the one the sonde falls with (default: the same)."""
    effect = None if effect in (None, "control", "air_density") else effect
    if effect is not None and effect not in HIDDEN_EFFECTS:
        raise ValueError(f"effect = {effect!r}: choose one of {HIDDEN_EFFECTS}")
    prm = {**_DEFAULTS.get(effect, {}), **(params or {})}
    rng = np.random.default_rng(seed)
    atm = synthetic_atmosphere(dT0=12.0 + rng.normal(0, 1.5) if dT0 is None else dT0, rh0=rh0)
    q = 1.0 + rng.normal(0.0, prm["sd"]) if effect == "sonde_drag_scatter" else 1.0
    n_max = int(4.0 * z0 / 8.0 / dt) + 10
    red = ar1_series(rng, n_max, noise_sd, noise_tau_s, dt)
    phase = rng.uniform(0, 2 * np.pi)
    white = rng.normal(0.0, prm.get("sigma", 0.0), n_max) if effect == "gps_noise" \
        else np.zeros(n_max)

    def w_air(z, i):
        extra = true_w(z, "vertical_air_motion", w_layers) if w_layers is not None else 0.0
        return true_w(z, effect, prm) + extra + red[min(i, n_max - 1)]

    def vz_at(z, i):
        t = i * dt
        V, *_ = _terminal(z, atm, effect, prm, mass_kg, chute_area_m2, drag_coef, q)
        V = V / np.sqrt(1.0 + cd_growth_per_s * t)
        vz = w_air(z, i) - V
        if effect == "release_transient":
            vz -= prm["A"] * np.exp(-t / prm["tau_s"])
        if effect == "pendulum":
            vz += prm["A"] * np.sin(2.0 * np.pi * t / prm["period_s"] + phase)
        return vz

    if effect == "vertical_acceleration":
        z, vz = _fall_from_rest(z0, dt, n_max, w_air, atm, prm, mass_kg, chute_area_m2,
                                drag_coef)
    else:
        z, vz = euler_fall(z0, dt, vz_at, n_max)
    n = vz.size
    vz = vz + white[:n]
    _, _, p, T, rh = _terminal(z, atm, None, prm, mass_kg, chute_area_m2, drag_coef)
    m_file = mass_kg if declared_mass_kg is None else declared_mass_kg
    V_aspen = fall.terminal_speed(m_file, rho_dry(p, T, R_SYN), chute_area_m2, drag_coef, G)
    return _drifting_sonde(np.arange(n) * dt, dt, z, p, T, rh, vz, vz + V_aspen, u, v, 13.0,
                           -57.0, launch_time,
                           {**_attrs(sonde_id, m_file, chute_area_m2, drag_coef,
                                     f"synthetic, hidden effect {effect}"), "flight": flight})


def write_synthetic_set(folder, n: int, effect=None, params=None, *, seed: int = 0,
                        z0_range=(6000.0, 9000.0), first_index: int = 0, **kw) -> dict:
    """Write ``n`` synthetic falls with the hidden ``effect`` as ASPEN-QC-like files
    ``D20240813_HHMMSSQC.nc`` in ``folder`` (:func:`dropjax.io.write_aspen_qc_like`: QC
    layout, float32, surface first). Returns ``{"paths", "effect", "params"}``."""
    from . import write_aspen_qc_like

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    paths = []
    for k in range(n):
        i = first_index + k
        hh, mm = 8 + (i * 7) // 60, (i * 7) % 60
        stamp = f"{hh:02d}{mm:02d}00"
        ds = synthetic_fall(effect, params, seed=int(rng.integers(2**31)),
                            z0=float(rng.uniform(*z0_range)),
                            launch_time=f"2024-08-13T{hh:02d}:{mm:02d}:00.000",
                            sonde_id=f"9{i:08d}", **kw)
        paths.append(write_aspen_qc_like(ds, folder / f"D20240813_{stamp}QC.nc"))
    return {"paths": paths, "effect": effect, "params": {**_DEFAULTS.get(effect, {}),
                                                         **(params or {})}}


# --------------------------------------------------------------------------- AVAPS D writer
def _fmt(x, fmt: str, sentinel: float) -> str:
    return format(sentinel if not np.isfinite(x) else x, fmt)


def write_avaps_d_like(ds: xr.Dataset, path, *, channel: int = 1) -> Path:
    """Write a sonde in the common layout as an AVAPS D text file (NOAA 1.7 layout, 4 Hz:
    ``S00`` rows with PTU and GPS alternate with ``S10`` GPS-only rows). The sonde velocity
    comes from ``vx``/``vy`` (else ``u``/``v``) as a 'from' direction and a speed; NaN become
    the AVAPS sentinels. The launch (``LAU``) is at ``time == 0``. ``read_avaps_d`` reads it
    back. Returns the path."""
    from pathlib import Path

    path = Path(path)
    ch = f"{channel:02d}"
    sid = str(ds.attrs.get("sonde_id", "999999999"))
    t = np.asarray(ds["time"].values, dtype=np.float64)
    utc = np.asarray(ds["time_utc"].values, dtype="datetime64[ns]")

    def col(name, alt=None):
        if name in ds and np.isfinite(ds[name].values).any():
            return np.asarray(ds[name].values, dtype=np.float64)
        if alt is not None and alt in ds:
            return np.asarray(ds[alt].values, dtype=np.float64)
        return np.full(t.shape, np.nan)

    vx, vy = col("vx", "u"), col("vy", "v")
    spd = np.hypot(vx, vy)
    wdir = np.mod(np.degrees(np.arctan2(-vx, -vy)), 360.0)
    p, T, rh = col("p") / 100.0, col("T") - 273.15, col("rh") * 100.0
    vz, lat, lon, z, zg = col("vz"), col("lat"), col("lon"), col("z"), col("z_geopotential")

    def stamp(u):
        s = str(np.datetime_as_string(u, unit="ms"))  # YYYY-MM-DDTHH:MM:SS.mmm
        return f"{s[2:4]}{s[5:7]}{s[8:10]}", f"{s[11:13]}{s[14:16]}{s[17:19]}.{s[20:22]}"

    lines = []
    d0, h0 = stamp(utc[0])
    lines.append(f"AVAPS-T{ch} STA {sid} {d0} {h0}")
    lines += [
        f"AVAPS-T{ch} COM            UTC     UTC       Air    Air     Rel   Wind   Wind   Vert"
        "      GPS        GPS     Geopoten GPS  Sonde  Sonde GPS Wind    GPS",
        f"AVAPS-T{ch} COM   Sonde    Date    Time     Press   Temp   Humid  Dir    Spd    Veloc"
        "  Longitude   Latitude  Altitude Wnd   RH1    RH2  Snd Error Altitude",
        f"AVAPS-T{ch} COM    ID     yymmdd hhmmss.ss   (mb)  (degC)   (%)   (deg)  (m/s)  (m/s)"
        "    (deg)       (deg)      (m)   Sat   (%)    (%)  Sat (m/s)    (m)",
    ]
    launched = False
    for k in range(t.size):
        if not launched and t[k] >= 0.0:
            dl, hl = stamp(utc[k])
            lines.append(f"AVAPS-T{ch} LAU {sid} {dl} {hl}")
            launched = True
        full = k % 2 == 0
        tag = ("S" if t[k] >= 0.0 else "P") + ("00" if full else "10")
        dk, hk = stamp(utc[k])
        if full:
            ptu = (f"{_fmt(p[k], '7.2f', 9999.0)} {_fmt(T[k], '6.2f', 99.0)} "
                   f"{_fmt(rh[k], '6.2f', 999.0)}")
            pos = f"{_fmt(lon[k], '11.6f', 999.0)} {_fmt(lat[k], '10.6f', 99.0)}"
            geo, galt, rh1 = (_fmt(zg[k], "8.2f", 99999.0), _fmt(z[k], "8.2f", 99999.0),
                              _fmt(rh[k], "6.2f", 999.0))
        else:
            ptu = "9999.00  99.00 999.00"
            pos = " 999.000000  99.000000"
            geo, galt, rh1 = "99999.00", "99999.00", "999.00"
        lines.append(
            f"AVAPS-D{ch} {tag} {sid} {dk} {hk} {ptu} {_fmt(wdir[k], '6.2f', 999.0)} "
            f"{_fmt(spd[k], '6.2f', 999.0)} {_fmt(vz[k], '6.2f', 99.0)} {pos} {geo}  10 "
            f"{rh1} 999.00  10  0.20 {galt}")
    lines += [
        f"AVAPS-T{ch} COM Sonde ID/Type/Rev/Built/Sensors:   {sid}, 3, A2, 20240101T000000Z, "
        "RSS421,NEO-M8Q-0-10",
        f"AVAPS-T{ch} COM Standard Comments:                 synthetic",
        f"AVAPS-T{ch} FMT NOAA 1.7                           Format Version NOAA 1.7",
    ]
    de, he = stamp(utc[-1])
    lines.append(f"AVAPS-T{ch} END {sid} {de} {he}")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\r\n".join(lines) + "\r\n", encoding="ascii")
    return path
