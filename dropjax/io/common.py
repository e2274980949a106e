"""The common per-sonde layout shared by the dropsonde readers, and its checks.

Every reader returns one ``xarray.Dataset`` per sonde with

* dimension ``time``: seconds since release (float64, increasing);
* coordinate ``time_utc`` (datetime64[ns]);
* data variables in SI units (those the file has; absent ones are all-NaN):
  ``z`` GPS altitude (m), ``z_geopotential`` (m), ``p`` (Pa), ``T`` (K), ``rh`` (fraction
  0..1), ``u``/``v`` (retrieved wind, ASPEN QC only), ``vx``/``vy`` (GPS sonde horizontal
  velocity, AVAPS D only), ``vz`` (sonde vertical velocity, negative down), ``w_aspen``
  (ASPEN vertical wind, QC only), ``lat``, ``lon``;
* attributes ``sonde_id``, ``launch_time``, ``source_file``, ``file_kind``, ``mass_kg``,
  ``chute_area_m2``, ``drag_coef``, ``sonde_type``, ``SondeModel``, ``release_index`` (first
  sample at or after release, ``time`` 0 being the release), ``splash_index``, ``splash_time``
  and a few more (see ``docs/real_data.md``).

File-level problems raise :class:`SondeFileError` with a short machine-readable ``code`` and a
message that names the file, the field and the value.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import xarray as xr

from .. import cf
from ..atmosphere import standard_atmosphere
from ..constants import SONDES

__all__ = [
    "SondeFileError",
    "VARIABLE_ATTRS",
    "LAYOUT_VARIABLES",
    "SONDE_TYPES",
    "classify_sonde_type",
    "build_sonde_dataset",
    "check_fall",
    "SONDE_PARAM_RANGES",
    "check_sonde_params",
    "check_time_base",
    "text_attr",
    "LAUNCH_YEARS",
    "MAX_FALL_S",
]

# CF attributes of the common layout: one table for the whole project (dropjax.cf).
VARIABLE_ATTRS: dict[str, dict[str, str]] = cf.LAYOUT
LAYOUT_VARIABLES = tuple(VARIABLE_ATTRS)

# Columns a fall analysis cannot do without; all-NaN in any of them rejects the file.
REQUIRED_NONEMPTY = ("z", "p", "T")

# ASPEN's sonde settings (NOTES.md section 1; the presets of `dropjax.constants.SONDES`):
# label -> (mass kg, chute area m^2).
SONDE_TYPES = {name: (SONDES[name]["mass"], SONDES[name]["area"])
               for name in ("RD41", "mini", "NOAA-HRD")}


class SondeFileError(ValueError):
    """A dropsonde file that cannot give a usable fall.

    ``path`` is the file, ``reason`` the human-readable cause (names the field and the value),
    ``code`` a short stable tag: ``not_found``, ``empty``, ``not_netcdf``, ``corrupt``,
    ``truncated``, ``not_avaps_d``, ``missing_variables``, ``bad_units``,
    ``non_monotonic_time``, ``all_nan``, ``never_fell``, ``partial_fall``, ``no_release``,
    ``mixed_sonde_type``, ``unknown_kind``, ``implausible`` (a value or a relation between
    variables no falling sonde can give), ``bad_time`` (a launch date or time base no sounding
    can have), ``bad_sonde_params`` (a mass, chute area or CD no real sonde has),
    ``bad_attribute`` (an attribute or variable of the wrong type).
    """

    def __init__(self, path, reason: str, code: str = "invalid"):
        self.path = str(path)
        self.reason = reason
        self.code = code
        super().__init__(f"{Path(path).name}: {reason}")

    def __reduce__(self):  # keep it picklable (multiprocessing batch readers)
        return (type(self), (self.path, self.reason, self.code))


def classify_sonde_type(mass_kg: float, chute_area_m2: float) -> str:
    """ASPEN setting label for (mass, chute area): 'RD41', 'mini', 'NOAA-HRD', 'other' or
    'unknown' (NaN inputs)."""
    if not (np.isfinite(mass_kg) and np.isfinite(chute_area_m2)):
        return "unknown"
    for name, (m, a) in SONDE_TYPES.items():
        if abs(mass_kg - m) < 1e-3 and abs(chute_area_m2 - a) < 1e-4:
            return name
    return "other"


#: Sonde settings that real dropsondes have, SI (lowest, highest, unit, file unit, file scale):
#: ASPEN's presets are 158 g / 400 cm^2 (mini) to 430 g (NOAA-HRD), 900 cm^2, CD 0.61-0.63;
#: the ranges leave room for any sonde and parachute built, and refuse 0, negative, inf, 1e9.
SONDE_PARAM_RANGES: dict[str, tuple[float, float, str]] = {
    "mass_kg": (0.05, 2.0, "kg"),
    "chute_area_m2": (0.002, 1.0, "m^2"),
    "drag_coef": (0.1, 3.0, ""),
}
#: Launch years a real sounding can have (refuses a 1677 or 1900 time base, or a wrapped date).
LAUNCH_YEARS = (1990, 2100)
#: Longest record after release: a sonde from 25 km at 5 m/s lands in 1.4 h.
MAX_FALL_S = 4 * 3600.0
#: Longest whole record (pre-launch rows of a D file included).
MAX_RECORD_S = 86400.0


def check_sonde_params(params: dict, where: str = "sonde_params", *,
                       allow_missing: bool = False) -> dict[str, float]:
    """`params` (`mass_kg`, `chute_area_m2`, `drag_coef`, any of them) as floats inside
    `SONDE_PARAM_RANGES`; a ValueError naming `where`, the name, the value and the range
    otherwise. `allow_missing`: None / NaN / '' is kept as NaN (a file without its settings)."""
    out = {}
    for name, value in params.items():
        if name not in SONDE_PARAM_RANGES:
            raise ValueError(f"{where}: unknown setting {name!r} (known: "
                             f"{sorted(SONDE_PARAM_RANGES)})")
        lo, hi, unit = SONDE_PARAM_RANGES[name]
        missing = value is None or (isinstance(value, str) and not value.strip())
        try:
            x = float("nan") if missing else float(value)
        except (TypeError, ValueError):
            raise ValueError(f"{where}: {name} = {value!r} is not a number") from None
        if isinstance(value, bool):
            raise ValueError(f"{where}: {name} = {value!r} is not a number")
        if np.isnan(x) and allow_missing:
            out[name] = x
            continue
        if not lo <= x <= hi:
            raise ValueError(f"{where}: {name} = {value!r} is outside [{lo:g}, {hi:g}]"
                             f"{' ' + unit if unit else ''} (real sondes: 158 g / 400 cm^2 "
                             "mini to 430 g / 900 cm^2 NOAA-HRD, CD about 0.6)")
        out[name] = x
    return out


def text_attr(value, name: str, path, code: str = "bad_attribute") -> str:
    """An attribute that must be text (`units`, ...): str as is, bytes decoded, None -> '';
    anything else (a number, an array) -> SondeFileError naming the attribute and value."""
    if value is None:
        return ""
    if isinstance(value, (bytes, np.bytes_)):
        return bytes(value).decode("utf-8", "replace")
    if isinstance(value, str):
        return value
    if isinstance(value, np.ndarray) and value.size == 1 and value.dtype.kind in "SU":
        return text_attr(value.item(), name, path, code)
    shown = value.tolist() if isinstance(value, (np.ndarray, np.generic)) else value
    raise SondeFileError(path, f"{name} is {shown!r} (type {type(value).__name__}), not text",
                         code)


def check_time_base(time_utc: np.ndarray, release_utc, path) -> None:
    """A time base a sounding can have: no NaT, a launch date in `LAUNCH_YEARS`, at most
    `MAX_FALL_S` of record after the release and `MAX_RECORD_S` in all."""
    time_utc = np.asarray(time_utc, dtype="datetime64[ns]")
    release_utc = np.datetime64(release_utc, "ns")
    if np.isnat(release_utc):
        raise SondeFileError(path, "launch time is NaT (not a time)", "bad_time")
    nat = np.isnat(time_utc)
    if nat.any():
        raise SondeFileError(path, f"time: {int(nat.sum())} of {nat.size} sample times are NaT "
                             f"(first at index {int(np.argmax(nat))})", "bad_time")
    year = int(str(np.datetime_as_string(release_utc, unit="Y")))
    if not LAUNCH_YEARS[0] <= year <= LAUNCH_YEARS[1]:
        raise SondeFileError(path, f"launch time {np.datetime_as_string(release_utc, 's')} is "
                             f"outside the years {LAUNCH_YEARS[0]}-{LAUNCH_YEARS[1]} (a wrong "
                             "time base or reference date?)", "bad_time")
    if time_utc.size:
        span = float((time_utc.max() - time_utc.min()).astype(np.int64)) * 1e-9
        after = float((time_utc.max() - release_utc).astype(np.int64)) * 1e-9
        if span > MAX_RECORD_S or after > MAX_FALL_S:
            what = (f"{after / 3600:.3g} h after the release (at most {MAX_FALL_S / 3600:g} h)"
                    if after > MAX_FALL_S else
                    f"{span / 3600:.3g} h in all (at most {MAX_RECORD_S / 3600:g} h)")
            raise SondeFileError(path, f"time: the record spans {what}: a wrong time unit or "
                                 "time base?", "bad_time")


def _float(x) -> float:
    try:
        return float(x)
    except (TypeError, ValueError):
        return float("nan")


def build_sonde_dataset(
    time_utc: np.ndarray,
    release_utc: np.datetime64,
    data: dict[str, np.ndarray],
    attrs: dict,
) -> xr.Dataset:
    """Assemble the common layout: sorted by time, SI units already applied by the caller,
    every layout variable present (NaN when absent), release/splash indices set."""
    time_utc = np.asarray(time_utc, dtype="datetime64[ns]")
    release_utc = np.datetime64(release_utc, "ns")
    t = (time_utc - release_utc).astype("timedelta64[ns]").astype(np.int64) * 1e-9
    order = np.argsort(t, kind="stable")
    n = t.size
    variables = {}
    for name in LAYOUT_VARIABLES:
        arr = data.get(name)
        arr = np.full(n, np.nan) if arr is None else np.asarray(arr, dtype=np.float64)[order]
        variables[name] = ("time", arr, dict(VARIABLE_ATTRS[name]))
    t = t[order]
    ds = xr.Dataset(
        variables,
        coords={
            "time": ("time", t, {"long_name": "time since release", "units": "s",
                                 "axis": "T"}),
            "time_utc": ("time", time_utc[order], {"long_name": "UTC time"}),
        },
    )
    a = dict(attrs)
    a.setdefault("launch_time", str(np.datetime_as_string(release_utc, unit="ms")) + "Z")
    for key in ("mass_kg", "chute_area_m2", "drag_coef"):
        a[key] = _float(a.get(key))
    a.setdefault("sonde_type", classify_sonde_type(a["mass_kg"], a["chute_area_m2"]))
    release_index = int(np.searchsorted(t, 0.0, side="left")) if n else 0
    a["release_index"] = min(release_index, max(n - 1, 0))  # first sample at/after release
    splash = _splash_index(ds)
    a["splash_index"] = splash
    a["splash_time"] = float(t[splash]) if n else float("nan")
    ds.attrs = a
    return ds


def _splash_index(ds: xr.Dataset) -> int:
    """Index of the surface hit: the last sample with a valid GPS altitude (the sonde stops
    transmitting, or ASPEN stops the profile, at the surface); pressure if no GPS altitude."""
    for name in ("z", "p"):
        ok = np.flatnonzero(np.isfinite(ds[name].values))
        if ok.size:
            return int(ok[-1])
    return max(ds.sizes["time"] - 1, 0)


def check_fall(
    ds: xr.Dataset,
    path,
    *,
    min_fall_m: float = 1000.0,
    max_gap_s: float = 60.0,
    allow_partial: bool = False,
) -> xr.Dataset:
    """Reject what cannot give a fall; flag what gives only part of one.

    * all-NaN ``z``, ``p`` or ``T`` -> ``all_nan``;
    * GPS altitude 5-95 % range below ``min_fall_m`` -> ``never_fell``;
    * a gap of more than ``max_gap_s`` without valid p or z between release and splash, or
      valid data starting more than ``max_gap_s`` after release -> ``partial_fall`` (raised
      unless ``allow_partial``; then the attrs ``partial_fall=1``, ``partial_reason`` and
      ``valid_below_m`` say which part is continuous down to the splash).
    """
    n = ds.sizes["time"]
    for var in REQUIRED_NONEMPTY:
        if n == 0 or not np.isfinite(ds[var].values).any():
            raise SondeFileError(
                path, f"all-NaN column '{var}' ({n} samples, none valid)", "all_nan")
    z = ds["z"].values
    zf = z[np.isfinite(z)]
    z_lo, z_hi = np.percentile(zf, [5.0, 95.0])
    if z_hi - z_lo < min_fall_m:
        p = ds["p"].values
        p_med = float(np.nanmedian(p)) / 100.0
        note = f"median pressure {p_med:.0f} hPa"
        z_med = float(np.median(zf))
        if z_med > 5000.0 and p_med * 100.0 > 2.0 * float(standard_atmosphere(z_med)[0]):
            note += (f", a cabin pressure at {z_med / 1000:.1f} km: most of the record comes "
                     "from inside the aircraft")
        raise SondeFileError(
            path,
            f"sonde never fell: GPS altitude range (5-95 %) {z_hi:.0f}-{z_lo:.0f} m spans "
            f"{z_hi - z_lo:.0f} m < {min_fall_m:.0f} m ({note})",
            "never_fell",
        )
    t = ds["time"].values
    valid = np.isfinite(ds["p"].values) | np.isfinite(z)
    in_fall = valid & (t >= 0.0)
    height = np.where(np.isfinite(z), z, ds["z_geopotential"].values)
    tv = t[in_fall]
    zv = height[in_fall]
    ds.attrs["partial_fall"] = 0
    ds.attrs["partial_reason"] = ""
    if tv.size == 0:
        raise SondeFileError(path, "no sample after release has a valid 'p' or 'z'",
                             "all_nan")
    gaps = np.diff(np.concatenate([[0.0], tv]))
    i = int(np.argmax(gaps))
    if gaps[i] > max_gap_s:
        after = zv[i:i + 20][np.isfinite(zv[i:i + 20])]
        below = float(after.max()) if after.size else float("nan")
        if i == 0:
            what = f"valid p/z start only {tv[0]:.0f} s after release, at z = {below:.0f} m"
        else:
            above = zv[:i][np.isfinite(zv[:i])]
            top = f"{above[-1]:.0f} m" if above.size else "unknown height"
            what = (f"no valid p or z for {gaps[i]:.0f} s (t = {tv[i - 1]:.0f}-{tv[i]:.0f} s, "
                    f"from {top} down to {below:.0f} m)")
        reason = (f"partial fall: {what}; the continuous profile covers only "
                  f"{below:.0f}-{np.nanmin(zv[i:]):.0f} m")
        comment = str(ds.attrs.get("aspen_comment", ""))
        if comment and comment.lower() not in ("none", "none, none", "none, good drop"):
            reason += f" (operator comment: '{comment}')"
        if not allow_partial:
            raise SondeFileError(path, reason, "partial_fall")
        ds.attrs["partial_fall"] = 1
        ds.attrs["partial_reason"] = reason
        ds.attrs["valid_below_m"] = below
        ds.attrs["valid_from_time"] = float(tv[i])
    return ds
