"""pydropsonde Level 2 netCDF (``Level_2/<...>_Level_2.nc``): reader into the common layout.

The layout followed is that of pydropsonde's ``helper.l2_variables`` (the tmieslinger/pydropsonde
repository, 2024; the files of the shared data were written by it on 2024-08-15 from ASPEN
V4.0.2 QC files): one dimension ``time`` (datetime64, UTC), coordinates ``lat``
(degrees_north), ``lon`` (degrees_east), ``gpsalt`` (m, GPS altitude) and, in later versions,
``alt`` (ASPEN's hydrostatic altitude, m); data ``u``, ``v`` (m s-1, ASPEN's retrieved wind),
``ta`` (K), ``p`` (Pa), ``rh`` (fraction, units ''), a scalar string ``sonde_id``
(``cf_role = trajectory_id``); global ``launch_time_(UTC)`` (ISO string) and the aircraft's
state at launch. pydropsonde drops ASPEN's ``dz``, ``w_wind`` and its m, A, CD, so the fall
speed comes from the pressure record (``fall_source=hydrostatic``) or the GPS altitude
(``gps``), and the sonde settings from ``sonde_params`` (as for D files).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import xarray as xr

from .common import SondeFileError, build_sonde_dataset, check_fall, check_time_base
from .physical import mask_impossible

__all__ = ["read_level2", "is_level2_name", "L2_VARIABLES", "L2_REQUIRED"]

# Level 2 variable -> layout variable, with the units pydropsonde writes
L2_VARIABLES = {"gpsalt": ("z", "m"), "alt": ("z_geopotential", "m"), "p": ("p", "Pa"),
                "ta": ("T", "K"), "rh": ("rh", ""), "u": ("u", "m s-1"), "v": ("v", "m s-1"),
                "lat": ("lat", "degrees_north"), "lon": ("lon", "degrees_east")}
L2_REQUIRED = ("time", "p", "ta", "gpsalt")
_UNITS_OK = {"m": {"m", "meters", "metre", "meter"}, "Pa": {"pa"}, "K": {"k", "kelvin"},
             "": {"", "1", "fraction"}, "m s-1": {"m s-1", "m/s"},
             "degrees_north": {"degrees_north", "degree_north", "degree_n"},
             "degrees_east": {"degrees_east", "degree_east", "degree_e"}}


def is_level2_name(path) -> bool:
    """pydropsonde's Level 2 names end in ``_Level_2.nc`` (``l2_filename_template``)."""
    return Path(path).name.endswith("_Level_2.nc")


def read_level2(path, *, min_fall_m: float = 1000.0, max_gap_s: float = 60.0) -> xr.Dataset:
    """One pydropsonde Level 2 file -> the common layout (``file_kind='pydropsonde_l2'``).
    Raises `SondeFileError` naming the field and value for a file that is not one (missing
    variables, units other than pydropsonde's, no launch time) or gives no fall."""
    path = Path(path)
    try:
        raw = xr.open_dataset(path, decode_times=True)
    except FileNotFoundError:
        raise SondeFileError(path, "file not found", "not_found") from None
    except Exception as exc:  # not netCDF, truncated, ...
        raise SondeFileError(path, f"not a readable netCDF file ({type(exc).__name__}: "
                             f"{exc})", "not_netcdf") from None
    with raw:
        missing = [v for v in L2_REQUIRED if v not in raw.variables]
        if missing:
            raise SondeFileError(path, f"not a pydropsonde Level 2 file: no {missing} "
                                 f"(has {sorted(raw.variables)[:12]})", "missing_variables")
        if not np.issubdtype(raw["time"].dtype, np.datetime64):
            raise SondeFileError(path, f"time: dtype {raw['time'].dtype}, expected UTC "
                                 "datetimes (CF 'seconds since ...')", "bad_time")
        launch = raw.attrs.get("launch_time_(UTC)") or raw.attrs.get("launch_time")
        try:
            release_utc = np.datetime64(str(launch).rstrip("Z"), "ns")
        except ValueError:
            raise SondeFileError(path, f"launch_time_(UTC) = {launch!r}: not an ISO time",
                                 "bad_time") from None
        time_utc = np.asarray(raw["time"].values, "datetime64[ns]")
        data, absent = {}, []
        for name, (key, units) in L2_VARIABLES.items():
            if name not in raw.variables:
                absent.append(name)
                continue
            u = str(raw[name].attrs.get("units", units)).strip().lower()
            if u not in _UNITS_OK[units]:
                raise SondeFileError(path, f"{name}: units {u!r}, pydropsonde writes "
                                     f"{units!r}", "bad_units")
            vals = np.asarray(raw[name].values, np.float64)
            if vals.shape != time_utc.shape:
                raise SondeFileError(path, f"{name}: shape {vals.shape}, time has "
                                     f"{time_utc.shape}", "corrupt")
            data[key] = vals
        sid = raw["sonde_id"].values.item() if "sonde_id" in raw.variables else ""
        ga = dict(raw.attrs)
    check_time_base(time_utc, release_utc, path)
    attrs = {"sonde_id": str(sid), "source_file": str(path), "file_kind": "pydropsonde_l2",
             "launch_time": str(np.datetime_as_string(release_utc, unit="ms")) + "Z",
             "mass_kg": np.nan, "chute_area_m2": np.nan, "drag_coef": np.nan,
             "sonde_type": "", "sonde_params_source": "none in the file (pydropsonde drops "
             "ASPEN's m, A, CD): give sonde_params",
             "platform": str(ga.get("platform_id", "")),
             "project": str(ga.get("campaign_id", "")),
             "aspen_version": str(ga.get("ASPEN_version", "")),
             "level2_layout": "pydropsonde helper.l2_variables (2024)",
             "absent_variables": ",".join(absent)}
    ds = mask_impossible(build_sonde_dataset(time_utc, release_utc, data, attrs), path)
    return check_fall(ds, path, min_fall_m=min_fall_m, max_gap_s=max_gap_s)
