"""Synthetic measured falls with one hidden effect, for closed-loop tests.

Each fall goes from ``z0`` to the surface through a tropical-like atmosphere (ISA temperature
plus a warm offset that fades out by 16 km, hydrostatic pressure, RH decreasing with height)
with ASPEN's RD41 settings in the attributes (320 g, 900 cm^2, CD 0.61), sampled at 2 Hz,
and carries a red (AR(1)) vertical air motion, different in every sonde, as the background
that the baseline noise model expects. On top of it ``effect`` adds ONE hidden effect:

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

:func:`write_synthetic_set` writes them with :func:`dropjax.io.write_aspen_qc_like` (ASPEN QC
layout, float32, surface first) and returns the paths and the truth.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import xarray as xr

from .. import fall
from ..atmosphere import R_DRY_ASPEN_QC, rho_dry, rho_moist, standard_atmosphere, sutherland_mu
from ..constants import G, SONDES
from ..io.common import build_sonde_dataset

__all__ = [
    "HIDDEN_EFFECTS",
    "synthetic_atmosphere",
    "synthetic_fall",
    "true_w",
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


def true_w(z, effect=None, params=None):
    """The hidden shared vertical air motion w(z) (zero unless ``vertical_air_motion``)."""
    z = np.asarray(z, float)
    if effect != "vertical_air_motion":
        return np.zeros_like(z)
    p = {**_DEFAULTS["vertical_air_motion"], **(params or {})}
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


def synthetic_fall(effect=None, params=None, *, seed: int = 0, z0: float = 8000.0,
                   dt: float = 0.5, noise_sd: float = 0.2, noise_tau_s: float = 20.0,
                   dT0: float | None = None, rh0: float = 0.85,
                   mass_kg: float = SONDES["RD41"]["mass"],
                   chute_area_m2: float = SONDES["RD41"]["area"],
                   drag_coef: float = SONDES["RD41"]["cd"],
                   launch_time: str = "2024-08-13T12:00:00.000", sonde_id: str = "900000000",
                   u: float = 6.0, v: float = -2.0) -> xr.Dataset:
    """One synthetic measured fall (the readers' layout, ``file_kind='synthetic'``) with the
    hidden ``effect`` (see the module docstring); ``params`` override its defaults."""
    effect = None if effect in (None, "control", "air_density") else effect
    if effect is not None and effect not in HIDDEN_EFFECTS:
        raise ValueError(f"effect = {effect!r}: choose one of {HIDDEN_EFFECTS}")
    prm = {**_DEFAULTS.get(effect, {}), **(params or {})}
    rng = np.random.default_rng(seed)
    atm = synthetic_atmosphere(dT0=12.0 + rng.normal(0, 1.5) if dT0 is None else dT0, rh0=rh0)
    q = 1.0 + rng.normal(0.0, prm["sd"]) if effect == "sonde_drag_scatter" else 1.0
    n_max = int(4.0 * z0 / 8.0 / dt) + 10
    phi = np.exp(-dt / noise_tau_s)
    red = np.empty(n_max)
    red[0] = rng.normal(0.0, noise_sd)
    innov = rng.normal(0.0, noise_sd * np.sqrt(1.0 - phi * phi), n_max)
    for i in range(1, n_max):
        red[i] = phi * red[i - 1] + innov[i]
    phase = rng.uniform(0, 2 * np.pi)
    white = rng.normal(0.0, prm.get("sigma", 0.0), n_max) if effect == "gps_noise" \
        else np.zeros(n_max)

    def w_air(z, i):
        return true_w(z, effect, prm) + red[min(i, n_max - 1)]

    zs, vzs = [z0], []
    if effect == "vertical_acceleration":
        # point-model dynamics in the vertical, released at rest: m dv/dt = D - m g, RK2 at
        # dt / 5; the drag per unit mass is g (rel / V_t(z))^2, V_t tabulated on the grid
        sub = 5
        h = dt / sub
        zg = atm[0]
        dzg = float(zg[1] - zg[0])
        k_tab = (G / _terminal(zg, atm, None, prm, mass_kg, chute_area_m2, drag_coef)[0] ** 2
                 ).tolist()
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
    else:
        z = z0
        while z > 0.0 and len(vzs) < n_max - 1:
            i = len(vzs)
            t = i * dt
            V, *_ = _terminal(z, atm, effect, prm, mass_kg, chute_area_m2, drag_coef, q)
            vz = w_air(z, i) - V
            if effect == "release_transient":
                vz -= prm["A"] * np.exp(-t / prm["tau_s"])
            if effect == "pendulum":
                vz += prm["A"] * np.sin(2.0 * np.pi * t / prm["period_s"] + phase)
            vzs.append(vz)
            z = z + dt * vz
            zs.append(z)
    n = len(vzs)
    z = np.asarray(zs[:n])
    vz = np.asarray(vzs) + white[:n]
    t = np.arange(n) * dt
    _, _, p, T, rh = _terminal(z, atm, None, prm, mass_kg, chute_area_m2, drag_coef)
    V_aspen = fall.terminal_speed(mass_kg, rho_dry(p, T, R_SYN), chute_area_m2, drag_coef, G)
    m_per_deg = 111_195.0
    lat = 13.0 + np.cumsum(np.full(n, v * dt)) / m_per_deg
    lon = -57.0 + np.cumsum(np.full(n, u * dt)) / (m_per_deg * np.cos(np.deg2rad(13.0)))
    release = np.datetime64(launch_time, "ns")
    time_utc = release + (t * 1e9).round().astype("timedelta64[ns]")
    data = {"z": z, "z_geopotential": z, "p": p, "T": T, "rh": rh, "u": np.full(n, u),
            "v": np.full(n, v), "vz": vz, "w_aspen": vz + V_aspen, "lat": lat, "lon": lon}
    attrs = {"sonde_id": sonde_id, "source_file": "", "file_kind": "synthetic",
             "mass_kg": mass_kg, "chute_area_m2": chute_area_m2, "drag_coef": drag_coef,
             "SondeModel": "RSS421", "aspen_comment": f"synthetic, hidden effect {effect}"}
    return build_sonde_dataset(time_utc, release, data, attrs)


def write_synthetic_set(folder, n: int, effect=None, params=None, *, seed: int = 0,
                        z0_range=(6000.0, 9000.0), first_index: int = 0, **kw) -> dict:
    """Write ``n`` synthetic falls with the hidden ``effect`` as ASPEN-QC-like files
    ``D20240813_HHMMSSQC.nc`` in ``folder``. Returns ``{"paths", "effect", "params"}``."""
    from ..io import write_aspen_qc_like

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
