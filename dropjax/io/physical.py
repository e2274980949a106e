"""Physical plausibility of a sonde record, checked at the reader (after units are applied).

`mask_impossible(ds, path)` (before the fall checks) and `check_consistency(ds, path)` (after
them: a sonde that never left the aircraft is called that, not inconsistent) take a dataset in
the common layout (SI); `check_physics` does both. Together they

* mask isolated impossible values (outside `RANGES`: a GPS spike, a fill value with a bit
  flipped, an ``inf``) to NaN, with a count and the reason per variable in the attributes
  (`masked_outliers`, `n_masked`);
* refuses the file (`SondeFileError`, code ``implausible``) when a variable is impossible as a
  whole (more than `MAX_OUTLIER_FRACTION` of its samples out of range: pressure in hPa
  labelled Pa, temperature in the wrong unit, altitude in feet...), when the GPS altitude
  does not agree with the pressure through the hypsometric relation (the ISA's height of each
  pressure, within `HYPSOMETRIC_TOL_M`), or when the fall speed disagrees with the altitude's
  own rate of change (vz in km/h). The reason names the variable, the values and the range.

Ranges are wide on purpose (any dropsonde, any atmosphere, the release from a 200 m/s
aircraft): they catch what cannot be, not what is unusual.
"""
from __future__ import annotations

import numpy as np

from ..atmosphere import standard_atmosphere
from .common import SondeFileError

__all__ = ["RANGES", "MAX_OUTLIER_FRACTION", "HYPSOMETRIC_TOL_M", "check_physics",
           "mask_impossible", "check_consistency"]

#: variable -> (lowest, highest) physically possible value in the layout's SI units, and the
#: most likely unit mistake to name when a whole column is outside.
RANGES: dict[str, tuple[float, float, str]] = {
    "z": (-500.0, 25000.0, "altitude in feet or km?"),
    "z_geopotential": (-500.0, 25000.0, "altitude in feet or km?"),
    "p": (500.0, 110000.0, "pressure in hPa labelled Pa, or in kPa?"),
    "T": (150.0, 340.0, "temperature in degC labelled K, or in F?"),
    "rh": (0.0, 1.1, "relative humidity in percent labelled as a fraction?"),
    "u": (-150.0, 150.0, "wind in knots or km/h?"),
    "v": (-150.0, 150.0, "wind in knots or km/h?"),
    "vx": (-350.0, 350.0, "velocity in knots or km/h?"),   # the aircraft's 200 m/s at release
    "vy": (-350.0, 350.0, "velocity in knots or km/h?"),
    "vz": (-150.0, 50.0, "vertical velocity in km/h or ft/s?"),
    "w_aspen": (-60.0, 60.0, "vertical wind in the wrong unit?"),
    "lat": (-90.0, 90.0, "latitude in radians or swapped with longitude?"),
    "lon": (-180.0, 360.0, "longitude out of range"),
}
#: More out-of-range samples than this fraction of a variable's finite ones: the column is
#: implausible as a whole (a unit or format error), not a few spikes.
MAX_OUTLIER_FRACTION = 0.02
#: GPS altitude vs the ISA height of the measured pressure: real atmospheres stay within
#: ~700 m of the ISA below 20 km (tropics to polar winter); this leaves room for GPS offsets.
HYPSOMETRIC_TOL_M = 2000.0

_ISA_Z = np.linspace(-1000.0, 32000.0, 3301)
_ISA_LNP = np.log(standard_atmosphere(_ISA_Z)[0])


def _isa_height(p):
    """The ISA geometric height of pressure p (Pa)."""
    return np.interp(-np.log(p), -_ISA_LNP, _ISA_Z)


def _fmt(x: float) -> str:
    return f"{x:.4g}"


def check_physics(ds, path):
    """`mask_impossible` then `check_consistency`. Returns `ds` (modified in place)."""
    return check_consistency(mask_impossible(ds, path), path)


def mask_impossible(ds, path):
    """Mask isolated values outside `RANGES`; refuse a variable outside as a whole."""
    n_masked, notes = 0, []
    for name, (lo, hi, hint) in RANGES.items():
        if name not in ds:
            continue
        x = ds[name].values
        present = ~np.isnan(x)            # inf counts as present (and out of range)
        bad = present & ~((x >= lo) & (x <= hi))
        n_bad, n_all = int(bad.sum()), int(present.sum())
        if not n_bad:
            continue
        if n_bad > max(MAX_OUTLIER_FRACTION * n_all, 2):
            vals = x[bad & np.isfinite(x)]
            span = (f"{_fmt(vals.min())} to {_fmt(vals.max())}" if vals.size else "inf")
            raise SondeFileError(path, f"'{name}' implausible: {n_bad} of {n_all} values "
                                       f"({span} {ds[name].attrs.get('units', '')}) outside "
                                       f"the physical range [{_fmt(lo)}, {_fmt(hi)}] ({hint})",
                                 "implausible")
        x[bad] = np.nan
        n_masked += n_bad
        notes.append(f"{name}: {n_bad} sample(s) outside [{_fmt(lo)}, {_fmt(hi)}] masked")
    ds.attrs["n_masked"] = n_masked
    ds.attrs["masked_outliers"] = "; ".join(notes)
    return ds


def check_consistency(ds, path):
    """Altitude against pressure, fall speed against the altitude's rate of change."""
    notes = [x for x in str(ds.attrs.get("masked_outliers", "")).split("; ") if x]
    _check_hypsometric(ds, path, notes)
    _check_fall_rate(ds, path)
    ds.attrs["n_masked"] = int(ds.attrs.get("n_masked", 0)) + int(
        ds.attrs.get("n_masked_hypsometric", 0))
    ds.attrs["masked_outliers"] = "; ".join(notes)
    return ds


def _check_hypsometric(ds, path, notes: list) -> None:
    """GPS altitude against the ISA height of the pressure; isolated disagreements are
    masked in z, a systematic one refuses the file."""
    z, p = ds["z"].values, ds["p"].values
    both = np.isfinite(z) & np.isfinite(p) & (p > 0)
    if both.sum() < 10:
        return
    dz = z - _isa_height(np.where(both, p, 1.0))
    off = both & (np.abs(dz) > HYPSOMETRIC_TOL_M)
    n_off = int(off.sum())
    ds.attrs["n_masked_hypsometric"] = 0
    if not n_off:
        return
    if n_off > max(MAX_OUTLIER_FRACTION * both.sum(), 2):
        med = float(np.median(z[both] / np.maximum(_isa_height(p[both]), 1.0)))
        raise SondeFileError(path, f"'z' disagrees with 'p': {n_off} of {int(both.sum())} GPS "
                                   f"altitudes differ from the pressure's hypsometric height by "
                                   f"more than {HYPSOMETRIC_TOL_M:.0f} m (median ratio "
                                   f"{med:.3g}; 3.28 = feet, 0.001 = km)", "implausible")
    z[off] = np.nan
    ds.attrs["n_masked_hypsometric"] = n_off
    notes.append(f"z: {n_off} sample(s) off the pressure's hypsometric height by more than "
                 f"{HYPSOMETRIC_TOL_M:.0f} m masked")


def _check_fall_rate(ds, path) -> None:
    """The sonde's vz against the rate of change of its own altitude (over >= 10 s): a
    different unit shows as a constant ratio."""
    t, z, vz = ds["time"].values, ds["z"].values, ds["vz"].values
    ok = np.isfinite(z) & np.isfinite(t)
    if ok.sum() < 40 or not np.isfinite(vz).any():
        return
    tt, zz = t[ok], z[ok]
    k = max(1, int(np.searchsorted(tt, tt[0] + 10.0)))
    rate = (zz[k:] - zz[:-k]) / (tt[k:] - tt[:-k])
    tm = 0.5 * (tt[k:] + tt[:-k])
    vm = np.interp(tm, t[np.isfinite(vz)], vz[np.isfinite(vz)])
    falling = rate < -2.0
    if falling.sum() < 20:
        return
    ratio = float(np.median(vm[falling] / rate[falling]))
    if not 0.6 <= ratio <= 1.6:
        raise SondeFileError(path, f"'vz' disagrees with the altitude's rate of change: median "
                                   f"ratio {ratio:.3g} (1 expected; 3.6 = km/h, 3.28 = ft/s)",
                             "implausible")
