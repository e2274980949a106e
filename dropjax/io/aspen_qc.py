"""ASPEN QC netCDF (``Level_1/D<date>_<time>QC.nc``): the reader (the writer of the same layout,
for tests and synthetic data, is :mod:`dropjax.io.aspen_qc_writer`).

What the files hold (as found in the pydropsonde example data, ASPEN V4.0.2 / V4.0.4):

* one dimension ``time`` (4 Hz), stored surface-first (time decreasing); ``time`` is float64
  "seconds since <launch second> UTC" and a scalar int32 ``launch_time`` in the same units
  (0 in every file here);
* float32 ``pres`` (hPa), ``tdry`` (degC), ``rh`` (percent), ``dp``, ``u_wind``, ``v_wind``,
  ``wspd``, ``wdir``, ``w_wind``, ``dz`` (m/s), ``mr``, ``vt``, ``theta*``, ``alt`` (ASPEN's
  hydrostatic altitude), ``gpsalt`` (GPS altitude), ``lat``, ``lon``; missing = -999
  (``_FillValue`` and ``missing_value``); the thermodynamics and ``dz`` are at 2 Hz (every
  other sample), the winds at 4 Hz;
* global attributes as strings: ``DropSondeMass`` (g), ``ChuteArea`` (cm^2), ``DragCoef``,
  ``SondeId``, ``SondeModel``, ``Comment``, ``AspenVersion``, ``DropsondeHitSfc`` and ASPEN's
  filter settings.
"""
from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import xarray as xr

from .common import (
    SondeFileError,
    build_sonde_dataset,
    check_fall,
    check_sonde_params,
    check_time_base,
    text_attr,
)
from .common import LAUNCH_YEARS, MAX_RECORD_S, SONDE_PARAM_RANGES
from .physical import check_consistency, mask_impossible

_PARAM_RANGE = {k: v[:2] for k, v in SONDE_PARAM_RANGES.items()}

__all__ = ["read_qc", "QC_REQUIRED", "QC_VARIABLES"]

# QC variable -> layout variable
QC_VARIABLES = {
    "gpsalt": "z",
    "alt": "z_geopotential",
    "pres": "p",
    "tdry": "T",
    "rh": "rh",
    "u_wind": "u",
    "v_wind": "v",
    "dz": "vz",
    "w_wind": "w_aspen",
    "lat": "lat",
    "lon": "lon",
}
QC_REQUIRED = ("time", "pres", "tdry", "gpsalt")

# Sentinels beyond the -999 _FillValue that xarray masks: physically impossible values, per
# QC variable, in the file's own units (other writers use the AVAPS 9999/999/99/99999 style).
_SENTINELS = {
    "pres": (-999.0, -9999.0, 9999.0, 99999.0),
    "tdry": (-999.0, 99.0, 999.0, -9999.0, 9999.0),
    "rh": (-999.0, 999.0, 9999.0, -9999.0),
    "u_wind": (-999.0, 999.0, 9999.0, -9999.0),
    "v_wind": (-999.0, 999.0, 9999.0, -9999.0),
    "dz": (-999.0, 99.0, 999.0, 9999.0, -9999.0),
    "w_wind": (-999.0, 99.0, 999.0, 9999.0, -9999.0),
    "alt": (-999.0, 99999.0, -9999.0, 9999.0),
    "gpsalt": (-999.0, 99999.0, -9999.0),
    "lat": (-999.0, 99.0, 999.0),
    "lon": (-999.0, 999.0, 9999.0),
}

_NC_MAGIC = (b"CDF\x01", b"CDF\x02", b"CDF\x05", b"\x89HDF\r\n\x1a\n")

_UNIT_CONVERSIONS = {
    "pres": {"hpa": (100.0, 0.0), "mb": (100.0, 0.0), "mbar": (100.0, 0.0), "pa": (1.0, 0.0)},
    "tdry": {"degc": (1.0, 273.15), "c": (1.0, 273.15), "celsius": (1.0, 273.15),
             "k": (1.0, 0.0), "kelvin": (1.0, 0.0)},
    "rh": {"percent": (0.01, 0.0), "%": (0.01, 0.0), "1": (1.0, 0.0), "fraction": (1.0, 0.0)},
}


def _sniff(path: Path) -> None:
    if not path.exists():
        raise SondeFileError(path, "file not found", "not_found")
    size = path.stat().st_size
    if size == 0:
        raise SondeFileError(path, "empty file (0 bytes)", "empty")
    with open(path, "rb") as fh:
        head = fh.read(8)
    if not any(head.startswith(m) for m in _NC_MAGIC):
        raise SondeFileError(
            path, f"not a netCDF file: starts with {head[:8]!r}, not 'CDF' or HDF5", "not_netcdf")


_TIME_UNITS = {"seconds": 1.0, "second": 1.0, "secs": 1.0, "sec": 1.0, "s": 1.0,
               "minutes": 60.0, "minute": 60.0, "mins": 60.0, "min": 60.0,
               "hours": 3600.0, "hour": 3600.0, "hrs": 3600.0, "hr": 3600.0, "h": 3600.0,
               "days": 86400.0, "day": 86400.0, "d": 86400.0}


def parse_time_units(units: str, path="time") -> tuple[np.datetime64, float]:
    """CF time units `<unit> since <date>[ <time>][ <zone>]` -> (reference as UTC, seconds per
    unit). Units: seconds, minutes, hours, days (CF's spellings); the zone: UTC, Z, or an
    offset such as -6:00, +0530, -6 (CF's own example: "hours since 1990-1-1 0:0:0 -6:00")."""
    units = text_attr(units, "'time' units", path, "bad_units")
    m = re.match(r"\s*([A-Za-z]+)\s+since\s+(.+?)\s*$", units or "")
    if not m or m.group(1).lower() not in _TIME_UNITS:
        raise SondeFileError(path, f"time units '{units}' are not '<seconds|minutes|hours|days> "
                             "since <date>'", "bad_units")
    scale = _TIME_UNITS[m.group(1).lower()]
    ref = m.group(2).strip()
    offset_s = 0.0
    z = re.match(r"(.+?)\s*(UTC|Z|GMT)$", ref, flags=re.IGNORECASE)
    if z:
        ref = z.group(1)
    else:
        o = re.match(r"(.+?\d)\s*([+-])(\d{1,2})(?::?(\d{2}))?$", ref)
        if o and (" " in ref or "T" in ref):  # an offset after a time, not a date's '-'
            ref = o.group(1)
            offset_s = (1 if o.group(2) == "+" else -1) * (
                int(o.group(3)) * 3600 + int(o.group(4) or 0) * 60)
    date, _, clock = ref.replace("T", " ").partition(" ")
    try:
        y, mo, d = (int(x) for x in date.split("-"))
        parts = [float(x) for x in clock.split(":")] if clock else []
        parts += [0.0] * (3 - len(parts))
        if len(parts) > 3 or not (0 <= parts[0] < 24 and 0 <= parts[1] < 60
                                  and 0 <= parts[2] < 61):
            raise SondeFileError(path, f"time units '{units}': the reference time {clock!r} is "
                                 "not a time of day (hours 0-23, minutes 0-59, seconds 0-60)",
                                 "bad_units")
        if not 1678 <= y <= 2261:  # datetime64[ns]; outside, numpy wraps silently
            raise SondeFileError(path, f"time units '{units}': reference year {y} is outside "
                                 "1678-2261 (no sounding there; it would not fit datetime64[ns])",
                                 "bad_units")
        base = np.datetime64(f"{y:04d}-{mo:02d}-{d:02d}", "ns")
        secs = parts[0] * 3600 + parts[1] * 60 + parts[2] - offset_s  # local -> UTC
        return base + np.timedelta64(int(round(secs * 1e9)), "ns"), scale
    except SondeFileError:
        raise
    except (ValueError, IndexError):
        raise SondeFileError(path, f"time units '{units}': cannot parse the reference date",
                             "bad_units") from None


# The other variables are used as they are: their units must say so (when they say anything).
_SPEED = {"m/s": (1.0, 0.0), "m s-1": (1.0, 0.0), "m.s-1": (1.0, 0.0), "meters/second": (1.0, 0.0),
          "km/h": (1 / 3.6, 0.0), "knots": (0.514444, 0.0), "kt": (0.514444, 0.0)}
_LENGTH = {"m": (1.0, 0.0), "meters": (1.0, 0.0), "meter": (1.0, 0.0), "metres": (1.0, 0.0),
           "km": (1000.0, 0.0), "ft": (0.3048, 0.0), "feet": (0.3048, 0.0)}
_ANGLE = {"degree": (1.0, 0.0), "degrees": (1.0, 0.0), "deg": (1.0, 0.0),
          "degrees_north": (1.0, 0.0), "degrees_east": (1.0, 0.0), "degree_north": (1.0, 0.0),
          "degree_east": (1.0, 0.0)}
_UNIT_CONVERSIONS.update({"dz": _SPEED, "u_wind": _SPEED, "v_wind": _SPEED, "w_wind": _SPEED,
                          "gpsalt": _LENGTH, "alt": _LENGTH, "lat": _ANGLE, "lon": _ANGLE})
_OPTIONAL_UNITS = {"dz", "u_wind", "v_wind", "w_wind", "gpsalt", "alt", "lat", "lon"}


def _convert(name: str, values: np.ndarray, units: str | None, path) -> np.ndarray:
    """To SI by the variable's `units` (every variable of the layout; for the kinematic and
    position ones a missing units attribute means SI, as ASPEN writes them)."""
    table = _UNIT_CONVERSIONS.get(name)
    if table is None:
        return values
    units = text_attr(units, f"variable '{name}' units", path, "bad_units")
    if name in _OPTIONAL_UNITS and not units.strip():
        return values
    key = units.strip().lower()
    if key not in table:
        raise SondeFileError(path, f"variable '{name}' has units '{units}', expected one of "
                             f"{sorted(table)}", "bad_units")
    scale, offset = table[key]
    return values * scale + offset


def _attr(attrs: dict, key: str, default=None):
    v = attrs.get(key, default)
    if isinstance(v, bytes):
        v = v.decode("utf-8", "replace")
    if isinstance(v, np.ndarray) and v.size == 1:
        v = v.item()
    return v


def _num(v) -> float:
    try:
        return float(v)
    except (TypeError, ValueError):
        return float("nan")


def _numeric(raw, name: str, path) -> np.ndarray:
    """A variable's values as float64, or a SondeFileError naming its dtype and a value
    (a string or compound variable is not data)."""
    x = raw[name].values
    if x.dtype.kind not in "fiub":
        sample = x.ravel()[0] if x.size else ""
        sample = sample.item() if isinstance(sample, np.generic) else sample
        raise SondeFileError(path, f"variable '{name}' has dtype {x.dtype} (e.g. {sample!r}), "
                             "not numbers", "bad_attribute")
    return np.asarray(x, dtype=np.float64)


def _sonde_params(ga: dict, path) -> dict[str, float]:
    """DropSondeMass (g), ChuteArea (cm^2), DragCoef from the global attributes, in SI;
    missing or empty -> NaN; not a number or outside what sondes have -> SondeFileError."""
    out = {}
    for att, key, per in (("DropSondeMass", "mass_kg", 1e3), ("ChuteArea", "chute_area_m2", 1e4),
                          ("DragCoef", "drag_coef", 1.0)):
        v = _attr(ga, att)
        if v is None or (isinstance(v, str) and not v.strip()):
            out[key] = float("nan")
            continue
        try:
            x = float(v)
        except (TypeError, ValueError):
            raise SondeFileError(path, f"global attribute {att} = {v!r} is not a number",
                                 "bad_sonde_params") from None
        try:
            out.update(check_sonde_params({key: x / per}, att, allow_missing=True))
        except ValueError:
            lo, hi = (b * per for b in _PARAM_RANGE[key])
            raise SondeFileError(path, f"global attribute {att} = {v!r} is outside "
                                 f"[{lo:g}, {hi:g}]{_PARAM_UNIT[att]} (real sondes: 158 g / "
                                 "400 cm^2 mini to 430 g / 900 cm^2 NOAA-HRD, CD about 0.6)",
                                 "bad_sonde_params") from None
    return out


_PARAM_UNIT = {"DropSondeMass": " g", "ChuteArea": " cm^2", "DragCoef": ""}


def _int(v) -> int:
    x = _num(v)
    return int(x) if np.isfinite(x) else -1


def _check_time_range(t, launch_offset: float, base, units, path) -> None:
    """In float seconds, before any datetime64[ns] arithmetic (which wraps silently past
    2262): the launch date in `LAUNCH_YEARS`, the record within `MAX_RECORD_S` of it."""
    epoch = float(base.astype("datetime64[ms]").astype(np.int64)) * 1e-3 + launch_offset
    lo, hi = (float(np.datetime64(f"{y:04d}-01-01", "s").astype(np.int64)) for y in
              (LAUNCH_YEARS[0], LAUNCH_YEARS[1] + 1))
    if not lo <= epoch < hi:
        year = 1970 + epoch / (365.2425 * 86400.0)
        raise SondeFileError(path, f"launch time in the year {year:.0f} (time units "
                             f"{units!r}, launch_time {launch_offset:g} s after it) is outside "
                             f"{LAUNCH_YEARS[0]}-{LAUNCH_YEARS[1]}: a wrong reference date?",
                             "bad_time")
    far = float(np.max(np.abs(t - launch_offset)))
    if far > MAX_RECORD_S:
        raise SondeFileError(path, f"time: a sample {far / 3600:.4g} h from the launch time "
                             f"(at most {MAX_RECORD_S / 3600:g} h; time units {units!r}): a "
                             "wrong time unit or launch_time?", "bad_time")


def read_qc(
    path,
    *,
    min_fall_m: float = 1000.0,
    max_gap_s: float = 60.0,
    allow_partial: bool = False,
) -> xr.Dataset:
    """Read an ASPEN QC netCDF file into the common layout (see ``dropjax.io.common``).

    The file is stored surface-first; the result is sorted by time (seconds since ASPEN's
    launch time). Raises :class:`SondeFileError` for empty, non-netCDF, corrupt or truncated
    files, missing required variables (``pres``, ``tdry``, ``gpsalt``), non-monotonic or
    duplicated times, all-NaN required columns, a sonde that never fell, and (unless
    ``allow_partial``) a partial fall.
    """
    path = Path(path)
    raw = _open_qc(path)
    t, time_utc, release_utc = _qc_times(raw, path)
    data, absent = _qc_variables(raw, t, path)
    check_time_base(time_utc, release_utc, path)
    attrs = _qc_attrs(raw.attrs, path, release_utc, absent)
    ds = mask_impossible(build_sonde_dataset(time_utc, release_utc, data, attrs), path)
    ds = check_fall(ds, path, min_fall_m=min_fall_m, max_gap_s=max_gap_s,
                    allow_partial=allow_partial)
    return check_consistency(ds, path)


def _open_qc(path: Path) -> xr.Dataset:
    """The file loaded into memory (and closed), after a sniff of its first bytes: a missing,
    empty or non-netCDF file, one netCDF cannot open, or one without the required variables
    is refused here with its own reason, before any value is looked at."""
    _sniff(path)
    try:
        with xr.open_dataset(path, decode_times=False, mask_and_scale=True) as raw:
            raw = raw.load()
    except Exception as exc:  # netCDF4/HDF5 raise OSError, RuntimeError, ValueError...
        raise SondeFileError(
            path, f"corrupt or truncated netCDF ({type(exc).__name__}: {exc})", "corrupt"
        ) from None
    missing = [v for v in QC_REQUIRED if v not in raw.variables]
    if missing:
        raise SondeFileError(
            path, f"missing variables {missing} (required: {list(QC_REQUIRED)})",
            "missing_variables")
    return raw


def _check_time_order(t: np.ndarray, path) -> None:
    """``time`` must be one strictly monotonic run of finite values (either direction: ASPEN
    stores surface first); the first offending step is named, in the run's own direction."""
    if t.ndim != 1 or t.size < 2:
        raise SondeFileError(path, f"'time' has shape {t.shape}, need >= 2 samples", "corrupt")
    if not np.isfinite(t).all():
        k = int(np.flatnonzero(~np.isfinite(t))[0])
        raise SondeFileError(path, f"'time' has a missing value at index {k}",
                             "non_monotonic_time")
    dt = np.diff(t)
    if not ((dt > 0).all() or (dt < 0).all()):
        direction = 1.0 if np.sum(dt > 0) >= np.sum(dt < 0) else -1.0
        k = int(np.flatnonzero(dt * direction <= 0)[0])
        kind = "duplicated" if dt[k] == 0 else "non-monotonic"
        raise SondeFileError(
            path, f"{kind} times: 'time'[{k + 1}] = {t[k + 1]:.3f} s after 'time'[{k}] = "
            f"{t[k]:.3f} s ({int(np.sum(dt * direction <= 0))} such steps)",
            "non_monotonic_time")


def _qc_times(raw: xr.Dataset, path) -> tuple[np.ndarray, np.ndarray, np.datetime64]:
    """(``time`` in seconds, its UTC instants, the release instant): the order checked in the
    file's units, then the units parsed and the launch offset applied; the range is checked in
    float seconds before any datetime64[ns] arithmetic (which would wrap silently)."""
    t = _numeric(raw, "time", path)
    _check_time_order(t, path)
    base, scale = parse_time_units(raw["time"].attrs.get("units", ""), path)
    t = t * scale  # seconds from here on
    launch_offset = 0.0
    if "launch_time" in raw.variables:
        lt = _numeric(raw, "launch_time", path).ravel()
        if lt.size and np.isfinite(lt[0]):
            launch_offset = float(lt[0]) * scale
    _check_time_range(t, launch_offset, base, raw["time"].attrs.get("units", ""), path)
    to_ns = lambda s: (np.asarray(s) * 1e9).round().astype("timedelta64[ns]")  # noqa: E731
    return t, base + to_ns(t), base + to_ns(launch_offset)


def _qc_variables(raw: xr.Dataset, t: np.ndarray, path) -> tuple[dict, list[str]]:
    """The layout's variables in SI (``QC_VARIABLES``), with the sentinels beyond the
    ``_FillValue`` as NaN, and the QC names the file lacks (reported, not an error: only
    ``QC_REQUIRED`` must be there)."""
    data = {}
    absent = []
    for qc_name, name in QC_VARIABLES.items():
        if qc_name not in raw.variables:
            absent.append(qc_name)
            continue
        values = _numeric(raw, qc_name, path).copy()
        if values.shape != t.shape:
            raise SondeFileError(path, f"variable '{qc_name}' has shape {values.shape}, "
                                 f"'time' has {t.shape}", "corrupt")
        for s in _SENTINELS.get(qc_name, ()):
            values[np.isclose(values, s, rtol=0.0, atol=1e-3)] = np.nan
        data[name] = _convert(qc_name, values, raw[qc_name].attrs.get("units"), path)
    return data, absent


def _qc_attrs(ga: dict, path, release_utc, absent: list[str]) -> dict:
    """The layout's attributes from ASPEN's global ones: the fall-model settings in SI
    (checked), ASPEN's identification and comments as strings, and what the reader knows about
    ASPEN's time labels."""
    params = _sonde_params(ga, path)
    return {
        "sonde_id": str(_attr(ga, "SondeId", "") or ""),
        "launch_time": str(np.datetime_as_string(release_utc, unit="ms")) + "Z",
        "source_file": str(path),
        "file_kind": "aspen_qc",
        **params,
        "sonde_params_source": "ASPEN QC global attributes (DropSondeMass g, ChuteArea cm^2, "
                               "DragCoef)",
        "SondeModel": str(_attr(ga, "SondeModel", "") or ""),
        "aspen_comment": str(_attr(ga, "Comment", "") or ""),
        "aspen_version": str(_attr(ga, "AspenVersion", "") or ""),
        "platform": str(_attr(ga, "PlatformType", "") or ""),
        "project": str(_attr(ga, "Project", "") or ""),
        "flight": str(_attr(ga, "Flight", "") or ""),
        "hit_surface": _int(_attr(ga, "DropsondeHitSfc")),
        "time_utc_note": "ASPEN counts 'time' from the launch-detect instant but labels it "
                         "from the launch second: time_utc lags GPS UTC by the launch "
                         "instant's fraction of a second (0-0.97 s in the example data)",
        "absent_variables": ",".join(absent),
    }
