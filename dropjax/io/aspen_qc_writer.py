"""A writer of ASPEN-QC-like netCDF files (the layout :func:`dropjax.io.read_qc` reads).

Used by the tests and the synthetic generator (:mod:`dropjax.io.synthetic`) to make files that
go through the same reader as real ones. Kept apart from the reader: nothing that reads a real
file needs it, and the reader's module stays about the format's quirks.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import xarray as xr

__all__ = ["write_aspen_qc_like"]

_FILL = -999.0


def write_aspen_qc_like(ds: xr.Dataset, path, attrs: dict | None = None, *,
                        dtype: str = "float32", fill_value: float = _FILL,
                        aspen_time_labels: bool = False) -> Path:
    """Write a sonde in the common layout as an ASPEN-QC-like netCDF file.

    Same variable names and units as ASPEN (``pres`` hPa, ``tdry`` degC, ``rh`` percent,
    ``u_wind``, ``v_wind``, ``wspd``, ``wdir``, ``w_wind``, ``dz``, ``alt``, ``gpsalt``,
    ``lat``, ``lon``), surface-first order, NaN written as ``fill_value`` (-999, declared as
    ``_FillValue`` and ``missing_value``), time as "seconds since <launch second> UTC" with a
    scalar ``launch_time``, and ASPEN's global attributes as strings (``DropSondeMass`` g,
    ``ChuteArea`` cm^2, ``DragCoef``, ``SondeId``, ``SondeModel``, ``Comment``, ...).

    ``ds`` needs ``time`` (s since release) and any of the layout variables; missing ones are
    written all-missing. ``attrs`` overrides/extends the global attributes (values are written
    as strings, like ASPEN). ``ds.attrs['launch_time']`` (ISO string) sets the time reference;
    default 2000-01-01T00:00:00; the units carry its milliseconds, so that ``read_qc`` gives
    back the same ``time`` and ``time_utc``. ``aspen_time_labels=True`` reproduces ASPEN's
    labelling instead: reference truncated to the launch second while ``time`` still counts
    from the launch instant (``time_utc`` then lags by the launch's fraction of a second, as in
    real QC files). ``dtype`` float32 as ASPEN (about 1 mm in altitude, 0.01 Pa in pressure);
    float64 for exact round trips. Returns the path.
    """
    path = Path(path)
    t_rel = np.asarray(ds["time"].values, dtype=np.float64)
    units = f"seconds since {_time_reference(ds, aspen_time_labels).replace('T', ' ')} UTC"
    out, encoding = _qc_dataset(_qc_fields(ds, t_rel), t_rel, units, dtype, fill_value)
    out.attrs = _qc_global_attrs(ds, attrs)
    path.parent.mkdir(parents=True, exist_ok=True)
    out.to_netcdf(path, encoding=encoding, format="NETCDF4")
    return path


def _time_reference(ds: xr.Dataset, aspen_time_labels: bool) -> str:
    """The units' reference time: the launch to the millisecond (exact round trip), or, as
    ASPEN labels it, truncated to the launch second."""
    launch = str(ds.attrs.get("launch_time", "2000-01-01T00:00:00")).rstrip("Z")
    launch64 = np.datetime64(launch, "ns")
    if aspen_time_labels:
        return np.datetime_as_string(launch64.astype("datetime64[s]"), unit="s")
    return np.datetime_as_string(launch64, unit="ms")


def _qc_fields(ds: xr.Dataset, t_rel: np.ndarray) -> dict:
    """ASPEN's variables (name -> (values in ASPEN's units, attributes)) from the layout's SI
    ones; a layout variable the dataset lacks is written all-missing."""

    def col(name, scale=1.0, shift=0.0):
        if name in ds:
            return (np.asarray(ds[name].values, dtype=np.float64) - shift) * scale
        return np.full(t_rel.shape, np.nan)

    u, v = col("u"), col("v")
    wspd = np.hypot(u, v)
    wdir = np.mod(np.degrees(np.arctan2(-u, -v)), 360.0)  # direction the wind comes FROM
    return {
        "pres": (col("p", 0.01), {"long_name": "pressure", "units": "hPa",
                                  "standard_name": "air_pressure"}),
        "tdry": (col("T", 1.0, 273.15), {"long_name": "dry bulb temperature", "units": "degC",
                                         "standard_name": "air_temperature"}),
        "rh": (col("rh", 100.0), {"long_name": "relative humidity", "units": "percent",
                                  "standard_name": "relative_humidity"}),
        "u_wind": (u, {"long_name": "u component of winds", "units": "m/s",
                       "standard_name": "eastward_wind"}),
        "v_wind": (v, {"long_name": "v component of winds", "units": "m/s",
                       "standard_name": "northward_wind"}),
        "w_wind": (col("w_aspen"), {"long_name": "vertical component of winds", "units": "m/s",
                                    "standard_name": "upward_air_velocity"}),
        "wspd": (wspd, {"long_name": "wind speed", "units": "m/s",
                        "standard_name": "wind_speed"}),
        "wdir": (wdir, {"long_name": "wind direction", "units": "degree",
                        "standard_name": "wind_from_direction"}),
        "dz": (col("vz"), {"long_name": "vertical velocity", "units": "m/s"}),
        "alt": (col("z_geopotential"), {"long_name": "altitude above MSL", "units": "meters",
                                        "positive": "up"}),
        "gpsalt": (col("z"), {"long_name": "gps reported altitude above MSL", "units": "meters",
                              "positive": "up"}),
        "lat": (col("lat"), {"long_name": "north latitude", "units": "degree",
                             "standard_name": "latitude"}),
        "lon": (col("lon"), {"long_name": "east longitude", "units": "degree",
                             "standard_name": "longitude"}),
    }


def _qc_dataset(fields: dict, t_rel: np.ndarray, units: str, dtype: str,
                fill_value: float) -> tuple[xr.Dataset, dict]:
    """The file's dataset and encoding: surface first (time decreasing, as ASPEN stores it),
    NaN as ``fill_value`` declared twice (``_FillValue`` and ``missing_value``), time counted
    from the launch instant with ``launch_time = 0`` as in ASPEN's files."""
    t_file = t_rel  # ASPEN: time counted from the launch instant, launch_time = 0
    order = np.argsort(t_file)[::-1]  # surface first: time decreasing
    data_vars = {}
    encoding = {}
    for name, (values, vattrs) in fields.items():
        data_vars[name] = ("time", values[order].astype(dtype), vattrs)
        encoding[name] = {"_FillValue": np.array(fill_value, dtype=dtype),
                          "missing_value": np.array(fill_value, dtype=dtype)}
    data_vars["launch_time"] = ((), np.int32(0),
                                {"long_name": "sounding launch time", "units": units})
    out = xr.Dataset(data_vars, coords={
        "time": ("time", t_file[order], {"long_name": "time since launch time", "units": units,
                                         "calendar": "standard", "axis": "T"})})
    encoding["time"] = {"dtype": "float64", "_FillValue": None}
    encoding["launch_time"] = {"dtype": "int32"}
    return out, encoding


def _qc_global_attrs(ds: xr.Dataset, attrs: dict | None) -> dict:
    """ASPEN's global attributes, all strings as ASPEN writes them (the fall-model settings in
    ASPEN's units: g, cm^2; a missing or non-finite one as ''), then ``attrs`` on top."""

    def g(key, scale):
        x = ds.attrs.get(key, np.nan)
        try:
            x = float(x) * scale
        except (TypeError, ValueError):
            return ""
        return "" if not np.isfinite(x) else f"{x:g}"

    gattrs = {
        "Conventions": "CF-1.6",
        "featureType": "trajectory",
        "AspenVersion": "dropjax write_aspen_qc_like (synthetic, ASPEN QC layout)",
        "DropSondeMass": g("mass_kg", 1000.0),
        "ChuteArea": g("chute_area_m2", 1.0e4),
        "DragCoef": g("drag_coef", 1.0),
        "SondeId": str(ds.attrs.get("sonde_id", "")),
        "SondeModel": str(ds.attrs.get("SondeModel", "RSS421")),
        "Comment": str(ds.attrs.get("aspen_comment", "synthetic")),
        "DropsondeHitSfc": "1",
        "PlatformType": str(ds.attrs.get("platform", "")),
        "Project": str(ds.attrs.get("project", "")),
        "Flight": str(ds.attrs.get("flight", "")),
    }
    for k, val in (attrs or {}).items():
        gattrs[str(k)] = str(val)
    return gattrs
