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
  own rate of change (vz in km/h). The reason names the variable, the values and the range;
* (issue 26) masks isolated single-sample jumps of p, T, z and z_geopotential (`SPIKE_TOL`:
  a sample this far from the line between its two neighbours) and of the position (a step
  faster than `MAX_POSITION_SPEED` out and back), refusing them when widespread; checks the
  temperature against the ISA's at the same pressure (`T_ISA_BAND`) and its lapse (a
  temperature that rises with height over the troposphere is misaligned); checks
  z_geopotential against the pressure like z (a systematic offset masks the column: the GPS
  altitude is used); refuses altitude rates above `MAX_ALTITUDE_RATE` over 10 s (a fall
  squeezed in time, a misaligned altitude), a sonde that rises, and a sonde that falls before
  its release (a launch time after the samples).

Ranges are wide on purpose (any dropsonde, any atmosphere, the release from a 200 m/s
aircraft): they catch what cannot be, not what is unusual.
"""
from __future__ import annotations

import numpy as np

from ..atmosphere import standard_atmosphere
from .common import SondeFileError

__all__ = ["RANGES", "MAX_OUTLIER_FRACTION", "HYPSOMETRIC_TOL_M", "SPIKE_TOL", "T_ISA_BAND",
           "MAX_POSITION_SPEED", "POSITION_CHECK_FROM_S", "MAX_ALTITUDE_RATE", "check_physics",
           "mask_impossible", "check_consistency", "check_release", "position_speeds",
           "isa_temperature_offset"]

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

#: Isolated jumps: a sample farther than this from the straight line between its two
#: neighbours (both within `SPIKE_MAX_GAP_S`) is masked. The 63 real files reach at most
#: 2.5 hPa, 5.8 K, 248 m (a GPS altitude at release) and 42 m: these leave them untouched.
SPIKE_TOL = {"p": 500.0, "T": 15.0, "z": 400.0, "z_geopotential": 400.0}
SPIKE_MAX_GAP_S = 3.0
#: Temperature minus the ISA's at the same pressure (K): the coldest surface on record
#: (-89 degC at 3.5 km, Vostok) is -82 K, the hottest +35 K; the real files -9..+38 K (a
#: sensor still warm from the cabin at release).
T_ISA_BAND = (-85.0, 50.0)
#: A step between two GPS positions faster than this (m/s) cannot be flown (the aircraft's
#: 265 m/s at release is the fastest a sonde moves).
MAX_POSITION_SPEED = 1000.0
#: Positions in the first seconds after release are not judged: the GPS reacquires after the
#: sonde leaves the aircraft, and 9 of the 30 real D files jump there (1.1-54 km/s, all
#: before 10.5 s). Measured, kept as read (docs/real_data.md, section 4b).
POSITION_CHECK_FROM_S = 12.0
#: Altitude change over 10 s faster than this (m/s) is not a fall (real files: at most 109).
MAX_ALTITUDE_RATE = 400.0

_ISA_Z = np.linspace(-1000.0, 32000.0, 3301)
_ISA_P, _ISA_T = standard_atmosphere(_ISA_Z)
_ISA_LNP = np.log(_ISA_P)
_R_EARTH = 6371000.0


def _isa_height(p):
    """The ISA geometric height of pressure p (Pa)."""
    return np.interp(-np.log(p), -_ISA_LNP, _ISA_Z)


def _isa_temperature(z):
    return np.interp(z, _ISA_Z, _ISA_T)


def isa_temperature_offset(ds) -> np.ndarray:
    """T minus the ISA temperature at the ISA height of the sample's pressure (GPS altitude
    where the pressure is missing); NaN where neither is known."""
    p, z = ds["p"].values, ds["z"].values
    okp = np.isfinite(p) & (p > 0)
    h = np.where(okp, _isa_height(np.where(okp, p, 1.0)), z)
    return ds["T"].values - np.where(np.isfinite(h), _isa_temperature(h), np.nan)


def position_speeds(t, lat, lon) -> np.ndarray:
    """Speeds (m/s) of the steps between consecutive samples of a (lat, lon) track."""
    la, lo = np.radians(lat), np.radians(lon)
    d = _R_EARTH * np.hypot(np.diff(la), np.diff(lo) * np.cos(0.5 * (la[1:] + la[:-1])))
    return d / np.maximum(np.diff(t), 1e-6)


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
    check_release(ds, path)
    return ds


def check_consistency(ds, path):
    """Altitude against pressure, fall speed against the altitude's rate of change."""
    notes = [x for x in str(ds.attrs.get("masked_outliers", "")).split("; ") if x]
    n = _mask_spikes(ds, path, notes)
    _check_hypsometric(ds, path, notes)
    n += _check_geopotential(ds, path, notes)
    n += _check_temperature(ds, path, notes)
    n += _check_positions(ds, path, notes)
    n += _mask_spikes(ds, path, notes)  # masking above can make new neighbours
    _check_altitude_rates(ds, path)
    _check_fall_rate(ds, path)
    ds.attrs["n_masked"] = int(ds.attrs.get("n_masked", 0)) + int(
        ds.attrs.get("n_masked_hypsometric", 0)) + n
    ds.attrs["masked_outliers"] = "; ".join(notes)
    return ds


def _too_many(n_bad: int, n_all: int) -> bool:
    return n_bad > max(MAX_OUTLIER_FRACTION * n_all, 2)


def _spikes(t, x, tol: float, limit: int) -> np.ndarray:
    """Indices of isolated jumps (out and back: a peak above both neighbours, or a dip),
    worst first, masked one at a time (a big spike also pulls its neighbours' residuals); at
    most `limit` + 1 (more: widespread)."""
    idx = np.flatnonzero(np.isfinite(x))
    found = []
    while idx.size >= 3 and len(found) <= limit:
        tt, xx = t[idx], x[idx]
        span = tt[2:] - tt[:-2]
        w = (tt[1:-1] - tt[:-2]) / np.where(span > 0, span, 1.0)
        r = np.abs(xx[1:-1] - (xx[:-2] + w * (xx[2:] - xx[:-2])))
        d_in, d_out = xx[1:-1] - xx[:-2], xx[1:-1] - xx[2:]
        peak = (d_in * d_out > 0) & (np.minimum(np.abs(d_in), np.abs(d_out)) > 0.5 * tol)
        r[(span > SPIKE_MAX_GAP_S) | ~np.isfinite(r) | ~peak] = 0.0  # a step is no spike
        k = int(np.argmax(r))
        if r[k] <= tol:
            break
        found.append(int(idx[k + 1]))
        idx = np.delete(idx, k + 1)
    return np.array(found, dtype=int)


def _mask_spikes(ds, path, notes: list) -> int:
    """Mask isolated single-sample jumps of p, T, z, z_geopotential; refuse widespread ones."""
    t = ds["time"].values
    total = 0
    for name, tol in SPIKE_TOL.items():
        x = ds[name].values
        n_all = int(np.isfinite(x).sum())
        limit = int(max(MAX_OUTLIER_FRACTION * n_all, 2))
        bad = _spikes(t, x, tol, limit)
        if not bad.size:
            continue
        units = ds[name].attrs.get("units", "")
        if bad.size > limit:
            raise SondeFileError(path, f"'{name}' implausible: more than {limit} of {n_all} "
                                       f"samples jump by more than {_fmt(tol)} {units} from "
                                       f"their neighbours (e.g. {_fmt(x[bad[0]])} {units} at t "
                                       f"= {t[bad[0]]:.1f} s): noise or a garbled column",
                                 "implausible")
        x[bad] = np.nan
        total += bad.size
        notes.append(f"{name}: {bad.size} isolated jump(s) of more than {_fmt(tol)} {units} "
                     "from the neighbours masked")
    return total


def _check_geopotential(ds, path, notes: list) -> int:
    """z_geopotential against the ISA height of the pressure, as z: isolated disagreements
    masked; a systematic one masks the whole column (AVAPS's hydrostatic integration started
    from a wrong reference: D20240813_175648 reads 3.4-4.1 km above its pressure's height
    while its GPS altitude agrees), the GPS altitude is the sonde's height."""
    zg, p = ds["z_geopotential"].values, _pressure_at(ds["time"].values, ds["p"].values)
    both = np.isfinite(zg) & np.isfinite(p) & (p > 0)
    if both.sum() < 10:
        return 0
    off_m = zg - _isa_height(np.where(both, p, 1.0))
    off = both & (np.abs(off_m) > HYPSOMETRIC_TOL_M)
    n_off, n_all = int(off.sum()), int(both.sum())
    if not n_off:
        return 0
    if _too_many(n_off, n_all):
        lo, med, hi = np.percentile(off_m[both], [5, 50, 95])
        n = int(np.isfinite(zg).sum())
        zg[:] = np.nan
        notes.append(f"z_geopotential: all {n} samples masked: {lo:.0f} to {hi:.0f} m (median "
                     f"{med:+.0f} m) from the pressure's hypsometric height at {n_off} of "
                     f"{n_all}, more than {HYPSOMETRIC_TOL_M:.0f} m (the GPS altitude z is the "
                     "height)")
        return n
    zg[off] = np.nan
    notes.append(f"z_geopotential: {n_off} sample(s) off the pressure's hypsometric height by "
                 f"more than {HYPSOMETRIC_TOL_M:.0f} m masked")
    return n_off


def _check_temperature(ds, path, notes: list) -> int:
    """T against the ISA's temperature at the same pressure (`T_ISA_BAND`), and its lapse:
    over 4 km or more of the troposphere, temperature falls with height in every real
    atmosphere (by 6.5 K/km in the ISA; inversions are shallower): a fitted slope above
    -1 K/km is a misaligned, reversed or constant column."""
    dT = isa_temperature_offset(ds)
    T = ds["T"].values
    ok = np.isfinite(dT)
    lo, hi = T_ISA_BAND
    off = ok & ((dT < lo) | (dT > hi))
    n_off, n_all = int(off.sum()), int(ok.sum())
    if n_off and _too_many(n_off, n_all):
        raise SondeFileError(path, f"'T' implausible at its pressure: {n_off} of {n_all} values "
                                   f"({_fmt(T[off].min())} to {_fmt(T[off].max())} K) are "
                                   f"{_fmt(dT[off].min())} to {_fmt(dT[off].max())} K from the "
                                   f"ISA's temperature at the same pressure, outside "
                                   f"[{lo:+g}, {hi:+g}] K (no atmosphere is that cold or warm; "
                                   "T misaligned with p, or a constant column?)", "implausible")
    if n_off:
        T[off] = np.nan
        notes.append(f"T: {n_off} sample(s) outside [{lo:+g}, {hi:+g}] K of the ISA at their "
                     "pressure masked")
    p = ds["p"].values
    okp = np.isfinite(p) & (p > 0) & np.isfinite(T)
    h = _isa_height(np.where(okp, p, 1.0))
    trop = okp & (h >= 0.0) & (h <= 12000.0)
    if trop.sum() >= 20 and np.ptp(h[trop]) >= 4000.0:
        slope = float(np.polyfit(h[trop], T[trop], 1)[0]) * 1000.0
        if slope > -1.0:
            raise SondeFileError(path, f"'T' implausible: it does not cool with height "
                                       f"({slope:+.2g} K/km over {np.ptp(h[trop]) / 1000:.0f} "
                                       "km of the troposphere; every real atmosphere cools there by "
                                       "several K/km: T misaligned with p, reversed or "
                                       "constant?)", "implausible")
    return n_off


def _check_positions(ds, path, notes: list) -> int:
    """GPS position steps faster than `MAX_POSITION_SPEED`: an isolated sample (out and back,
    or the first/last) is masked; a jump that stays refuses the file."""
    t, lat, lon = ds["time"].values, ds["lat"].values, ds["lon"].values
    idx = np.flatnonzero(np.isfinite(lat) & np.isfinite(lon) & (t >= POSITION_CHECK_FROM_S))
    limit = int(max(MAX_OUTLIER_FRACTION * idx.size, 2))
    masked = []
    while idx.size >= 3 and len(masked) <= limit:
        v = position_speeds(t[idx], lat[idx], lon[idx])
        fast = v > MAX_POSITION_SPEED
        if not fast.any():
            break
        cand = np.flatnonzero(fast[:-1] & fast[1:]) + 1          # out and back
        if cand.size:
            j_prev, j_next = idx[cand - 1], idx[cand + 1]
            la, lo = np.radians(lat), np.radians(lon)
            d = _R_EARTH * np.hypot(la[j_next] - la[j_prev],
                                    (lo[j_next] - lo[j_prev]) * np.cos(la[j_prev]))
            over = d / np.maximum(t[j_next] - t[j_prev], 1e-6) <= MAX_POSITION_SPEED
            cand = cand[over]
        if not cand.size:
            ends = [k for k, f in ((0, fast[0]), (idx.size - 1, fast[-1])) if f]
            if not ends:
                break
            cand = np.array(ends[:1])
        k = int(cand[np.argmax(np.minimum(v[np.maximum(cand - 1, 0)],
                                          v[np.minimum(cand, v.size - 1)]))])
        masked.append(int(idx[k]))
        idx = np.delete(idx, k)
    if idx.size >= 2:
        v = position_speeds(t[idx], lat[idx], lon[idx])
        if (v > MAX_POSITION_SPEED).any() or len(masked) > limit:
            k = int(np.argmax(v))
            raise SondeFileError(path, f"'lat'/'lon' implausible: the GPS position moves "
                                       f"{v[k] * (t[idx[k + 1]] - t[idx[k]]) / 1000:.3g} km in "
                                       f"{t[idx[k + 1]] - t[idx[k]]:.3g} s ({v[k]:.3g} m/s, a "
                                       f"sonde moves < {MAX_POSITION_SPEED:.0f}) at t = "
                                       f"{t[idx[k]]:.1f} s and stays (positions misaligned or "
                                       "from two tracks?)", "implausible")
    if masked:
        lat[masked] = np.nan
        lon[masked] = np.nan
        notes.append(f"lat/lon: {len(masked)} isolated position(s) reached faster than "
                     f"{MAX_POSITION_SPEED:.0f} m/s masked")
    return len(masked)


def _check_altitude_rates(ds, path) -> None:
    """The GPS altitude's change over 10 s (or the whole record, if shorter) against what a
    sonde can do; a sonde that rises over its record is not falling."""
    t, z = ds["time"].values, ds["z"].values
    ok = np.isfinite(z)
    tt, zz = t[ok], z[ok]
    if tt.size < 2:
        return
    window = min(10.0, float(tt[-1] - tt[0]))
    j = np.searchsorted(tt, tt + window, side="left")
    i = np.flatnonzero(j < tt.size)
    if window > 0 and i.size:
        dt = tt[j[i]] - tt[i]
        rate = (zz[j[i]] - zz[i]) / np.where(dt > 0, dt, np.inf)
        k = int(np.argmax(np.abs(rate)))
        if abs(rate[k]) > MAX_ALTITUDE_RATE:
            raise SondeFileError(path, f"'z' implausible: the altitude changes by "
                                       f"{zz[j[i[k]]] - zz[i[k]]:+.0f} m in {dt[k]:.3g} s "
                                       f"({rate[k]:+.3g} m/s, at most {MAX_ALTITUDE_RATE:.0f}) at "
                                       f"t = {tt[i[k]]:.1f} s (a fall squeezed in time, or the "
                                       "altitude misaligned?)", "implausible")
    fall = tt >= 0.0
    if fall.sum() >= 20:
        z0, z1 = np.median(zz[fall][:10]), np.median(zz[fall][-10:])
        if z1 - z0 > 1000.0:
            raise SondeFileError(path, f"'z' implausible: the sonde rises from {z0:.0f} m to "
                                       f"{z1:.0f} m after its release (a dropsonde falls: time "
                                       "reversed?)", "implausible")


def check_release(ds, path, min_fall_m: float = 1000.0) -> None:
    """A sonde that falls before its release: the launch time is after the samples."""
    t, z = ds["time"].values, ds["z"].values
    pre = np.isfinite(z) & (t < 0.0)
    if pre.sum() < 10:
        return
    tz, zz = t[pre], z[pre]
    drop = float(zz[0] - zz[-1])
    if drop > min_fall_m and drop / max(float(tz[-1] - tz[0]), 1e-9) > 5.0:
        raise SondeFileError(path, f"launch time after the samples: the sonde falls {drop:.0f} m "
                                   f"({zz[0]:.0f} to {zz[-1]:.0f} m) in the {-tz[0]:.0f} s before "
                                   f"its release at {ds.attrs.get('launch_time', '?')}",
                             "bad_time")


def _pressure_at(t, p, max_gap_s: float = 1.5) -> np.ndarray:
    """p where measured; between two measured samples no more than `max_gap_s` away on each
    side, interpolated in ln p; NaN elsewhere."""
    ok = np.isfinite(p) & (p > 0)
    if ok.sum() < 2 or ok.all():
        return p
    tv = t[ok]
    k = np.clip(np.searchsorted(tv, t), 1, tv.size - 1)
    near = (t - tv[k - 1] <= max_gap_s) & (tv[k] - t <= max_gap_s) & (t >= tv[0]) & (
        t <= tv[-1])
    lnp = np.interp(t, tv, np.log(p[ok]))
    return np.where(ok, p, np.where(near, np.exp(lnp), np.nan))


def _check_hypsometric(ds, path, notes: list) -> None:
    """GPS altitude against the ISA height of the pressure; isolated disagreements are
    masked in z, a systematic one refuses the file. A GPS-only sample (a D file's S10 row)
    is checked against the pressure interpolated from its neighbours."""
    z, p = ds["z"].values, _pressure_at(ds["time"].values, ds["p"].values)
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
