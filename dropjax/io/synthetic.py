"""A synthetic sonde in the common layout (for tests and closed-loop checks).

:func:`synthetic_sonde` makes a steady point-model fall through the ISA atmosphere; write it
with :func:`dropjax.io.write_aspen_qc_like` to get an ASPEN-QC-like file.
"""
from __future__ import annotations

import numpy as np
import xarray as xr

from .. import fall
from ..atmosphere import rho_dry, standard_atmosphere
from ..constants import G, SONDES
from .common import build_sonde_dataset

__all__ = ["synthetic_sonde", "point_model_fall_speed", "write_avaps_d_like"]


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
    zs = [z0]
    while zs[-1] > 0.0:
        p, T = standard_atmosphere(zs[-1])
        vt = point_model_fall_speed(rho_dry(p, T), mass_kg, chute_area_m2, drag_coef)
        zs.append(zs[-1] + dt * (w_air - fall_speed_factor * vt))
    z = np.asarray(zs[:-1], dtype=np.float64)
    n = z.size
    t = np.arange(n) * dt
    p, T = standard_atmosphere(z)
    vt = point_model_fall_speed(rho_dry(p, T), mass_kg, chute_area_m2, drag_coef)
    vz = w_air - fall_speed_factor * vt
    m_per_deg = 111_195.0
    lat = lat0 + np.cumsum(np.full(n, v * dt)) / m_per_deg
    lon = lon0 + np.cumsum(np.full(n, u * dt)) / (m_per_deg * np.cos(np.deg2rad(lat0)))
    release = np.datetime64(launch_time, "ns")
    time_utc = release + (t * 1e9).round().astype("timedelta64[ns]")
    data = {
        "z": z, "z_geopotential": z, "p": p, "T": T, "rh": np.full(n, rh),
        "u": np.full(n, u), "v": np.full(n, v), "vz": vz, "w_aspen": vz + vt,
        "lat": lat, "lon": lon,
    }
    attrs = {
        "sonde_id": sonde_id, "source_file": "", "file_kind": "synthetic",
        "mass_kg": mass_kg, "chute_area_m2": chute_area_m2, "drag_coef": drag_coef,
        "SondeModel": "RSS421", "aspen_comment": "synthetic",
    }
    return build_sonde_dataset(time_utc, release, data, attrs)


def _fmt(x, fmt: str, sentinel: float) -> str:
    return format(sentinel if not np.isfinite(x) else x, fmt)


def write_avaps_d_like(ds: xr.Dataset, path, *, channel: int = 1) -> "Path":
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
