"""AVAPS raw "D" text files (``Level_0/D<yyyymmdd>_<hhmmss>.<channel>[.txt]``).

Format as found in the pydropsonde example data (AVAPS software 4.1.0, "Format Version NOAA 1.7
- 2010 Apr 17; Adds: 0.25 second winds"; CRLF or LF line ends; one stray non-ASCII byte seen
in a header):

* text lines start with ``AVAPS-Tnn`` (nn = receiver channel): ``STA`` (sonde id, yymmdd,
  hhmmss.ss of the start of the record), five ``COM`` column-header lines, ``LAU`` (launch
  detect time), ``COM key: value`` metadata (sonde id/type/rev, launch obs, operator
  comments), ``VER``, ``FMT``, ``TOF``, ``END``; the metadata may come after the data;
* data lines start with ``AVAPS-Dnn`` and hold 20 whitespace-separated fields, one line every
  0.25 s (see ``D_COLUMNS``): status, sonde id, yymmdd, hhmmss.ss, pressure (mb), temperature
  (degC), RH (%), "wind" direction (deg) and speed (m/s), vertical velocity (m/s), GPS
  longitude, latitude, geopotential altitude (m), GPS satellites used for the wind, RH1, RH2
  (%), GPS satellites (sounding), wind error (m/s), GPS altitude (m);
* the status field is a letter and two digits ``Xpw``: X = ``A`` aircraft data at launch (one
  row: the aircraft's own p, T, wind and position, not the sonde's), ``P`` pre-launch (sonde
  still in the aircraft, or not yet detected as launched), ``S`` sounding; p = 1 marks the
  PTU (pressure, temperature, humidity) of the row bad or absent, w = 1 the GPS/wind part
  (eolsonde's readDFile, NCAR/EOL: "p=1 bad PTU checksum, w=1 bad wind checksum"). PTU comes
  at 2 Hz: ``S00`` rows (full) alternate with ``S10`` rows (GPS/wind only);
* missing values are per-column sentinels: 9999.0 (pressure), 99.0 (temperature, vertical
  velocity, latitude, wind error), 999.0 (RH, direction, speed, longitude), 99999.0
  (altitudes);
* the "wind" direction and speed are the GPS-derived horizontal motion of the SONDE (raw, no
  dynamic correction), in the meteorological convention: the direction it moves FROM. Before
  release they are the aircraft's ground velocity (about 200 m/s). Components:
  ``vx = -spd sin(dir)``, ``vy = -spd cos(dir)``.
* no sonde mass, parachute area or drag coefficient appears anywhere in the D file (nor in the
  A file); the ``Sonde ID/Type/Rev`` line gives a revision (A1/A2 for RD41s here; N1 for the
  two sondes that ASPEN processed with its mini-sonde setting, 158 g / 400 cm^2).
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
    classify_sonde_type,
)
from .physical import MAX_OUTLIER_FRACTION, check_consistency, mask_impossible

__all__ = ["read_avaps_d", "D_COLUMNS", "find_release"]

# (field name, units, missing-value sentinels) for the 20 fields of a data line.
D_COLUMNS = (
    ("channel", "", ()),
    ("status", "", ()),
    ("sonde_id", "", ()),
    ("date", "yymmdd", ()),
    ("time", "hhmmss.ss", ()),
    ("pressure", "mb", (9999.0,)),
    ("temperature", "degC", (99.0,)),
    ("rh", "%", (999.0,)),
    ("wind_dir", "deg", (999.0,)),
    ("wind_spd", "m/s", (999.0,)),
    ("vert_veloc", "m/s", (99.0,)),
    ("longitude", "deg", (999.0,)),
    ("latitude", "deg", (99.0,)),
    ("geopot_alt", "m", (99999.0, 9999.0)),
    ("gps_wind_sats", "", (999.0,)),
    ("rh1", "%", (999.0,)),
    ("rh2", "%", (999.0,)),
    ("gps_sats", "", (999.0,)),
    ("wind_error", "m/s", (99.0,)),
    ("gps_alt", "m", (99999.0,)),
)
_NFIELDS = len(D_COLUMNS)
_PTU_FIELDS = ("pressure", "temperature", "rh", "rh1", "rh2", "geopot_alt")
_GPS_FIELDS = ("wind_dir", "wind_spd", "vert_veloc", "longitude", "latitude", "gps_alt",
               "wind_error")
_STATUS_RE = re.compile(r"^[APS][01][01]$")
_NAME_RE = re.compile(r"^D\d{8}_\d{6}(\.\d+)?(\.txt)?$")


def is_avaps_d_name(path) -> bool:
    """True for AVAPS D file names (``D20240813_174219.4.txt``; not the ``_P`` copies)."""
    return bool(_NAME_RE.match(Path(path).name))


def _utc(date: str, hms: str) -> np.datetime64:
    # yymmdd hhmmss.ss -> datetime64[ns]
    s = (f"20{date[0:2]}-{date[2:4]}-{date[4:6]}T{hms[0:2]}:{hms[2:4]}:{hms[4:6]}"
         f"{hms[6:] if len(hms) > 6 else ''}")
    return np.datetime64(s, "ns")


def _parse(path: Path):
    if not path.exists():
        raise SondeFileError(path, "file not found", "not_found")
    raw = path.read_bytes()
    if len(raw) == 0:
        raise SondeFileError(path, "empty file (0 bytes)", "empty")
    if raw.startswith(b"CDF") or raw.startswith(b"\x89HDF"):
        raise SondeFileError(path, "not an AVAPS D text file: it is netCDF/HDF5", "not_avaps_d")
    text = raw.decode("ascii", errors="replace")
    lines = text.splitlines()
    header: dict[str, str] = {}
    tags: dict[str, list[str]] = {}
    rows: list[list[str]] = []
    row_lines: list[int] = []
    for k, line in enumerate(lines):
        if line.startswith("AVAPS-T"):
            parts = line.split(None, 2)
            tag = parts[1] if len(parts) > 1 else ""
            rest = parts[2] if len(parts) > 2 else ""
            tags.setdefault(tag, []).append(rest)
            if tag == "COM" and ":" in rest:
                key, _, val = rest.partition(":")
                if key.strip() and not key.strip().startswith("-"):
                    header.setdefault(key.strip(), val.strip())
        elif line.startswith("AVAPS-D"):
            rows.append(line.split())
            row_lines.append(k + 1)
        elif line.strip():
            if not rows and not tags:
                raise SondeFileError(
                    path, f"not an AVAPS D file: line 1 starts {line[:20]!r}, not 'AVAPS-'",
                    "not_avaps_d")
            if "END" in tags:
                raise SondeFileError(path, f"junk after the END line: line {k + 1} is "
                                     f"{line[:40]!r}", "corrupt")
            if not any(rest.strip() for rest in lines[k + 1:]):
                raise SondeFileError(path, f"truncated file: last line {k + 1} is "
                                     f"{line[:40]!r}", "truncated")
            raise SondeFileError(path, f"corrupt line {k + 1}: {line[:40]!r}", "corrupt")
    if not rows:
        if not tags:
            raise SondeFileError(path, "not an AVAPS D file: no 'AVAPS-' lines", "not_avaps_d")
        raise SondeFileError(path, "no data lines ('AVAPS-D...')", "empty")
    return header, tags, rows, row_lines


def find_release(t: np.ndarray, spd: np.ndarray, vz: np.ndarray, t_lau: float, *,
                 window_s: float = 10.0, lau_tol_s: float = 10.0) -> tuple[float, str]:
    """Release time (same clock as ``t``) and how it was found, from the sonde's GPS motion.

    A sonde on its own falls (``vz < -8 m/s``) and moves at about the wind's speed
    (``spd < 80 m/s``); an aircraft does neither for long. The first sample from which that
    holds for 80 % of the next ``window_s`` seconds is the start of the free fall. If it comes
    no more than ``lau_tol_s`` before AVAPS's launch detect ``t_lau``, ``t_lau`` is kept.
    Otherwise AVAPS detected the launch late (it happens: in-fall rows then carry ``P``
    status) and the release is the start of the speed decay from the aircraft's ground speed
    (last sample within 3 % of it, in the 30 s before the fall), or, when the data show no
    aircraft phase (fewer than 4 samples at >= 80 m/s), the first valid sample in the 30 s
    before the fall, or the first in-fall sample (the true release is then a little earlier).
    """
    ok = np.isfinite(spd) & np.isfinite(vz)
    ts, ss, vs = t[ok], spd[ok], vz[ok]
    n = ts.size
    lau_ok = bool(np.isfinite(t_lau))
    if n == 0:
        return (float(t_lau), "AVAPS launch detect (LAU)") if lau_ok else (np.nan, "none")
    falling = (vs < -8.0) & (ss < 80.0)
    cs = np.concatenate([[0], np.cumsum(falling)])
    idx = np.arange(n)
    hi = np.searchsorted(ts, ts + window_s, side="right")
    cnt = hi - idx
    frac = (cs[hi] - cs[idx]) / np.maximum(cnt, 1)
    sustained = falling & (cnt >= 8) & (frac >= 0.8)
    if not sustained.any():
        return (float(t_lau), "AVAPS launch detect (LAU)") if lau_ok else (np.nan, "none")
    jf = int(np.argmax(sustained))
    t_fall = float(ts[jf])
    if lau_ok and t_fall >= t_lau - lau_tol_s:
        return float(t_lau), "AVAPS launch detect (LAU)"
    late = f", {t_lau - t_fall:.0f} s before AVAPS's LAU" if lau_ok else ""
    prior = np.flatnonzero((ts < t_fall) & (ts >= t_fall - 30.0) & (ss >= 80.0))
    if prior.size >= 4:
        k = prior[-1]
        ac = float(np.median(ss[prior]))
        near = np.flatnonzero((ts <= ts[k]) & (ts >= ts[k] - 30.0) & (ss >= 0.97 * ac))
        t_rel = float(ts[near[-1]]) if near.size else float(ts[k])
        return t_rel, f"GPS: end of the aircraft ground speed ({ac:.0f} m/s){late}"
    first = np.flatnonzero((ts < t_fall) & (ts >= t_fall - 30.0))
    if first.size:
        return (float(ts[first[0]]),
                f"GPS: first valid sample before the free fall, no aircraft phase recorded{late}")
    return t_fall, f"GPS: first in-fall sample, no aircraft phase recorded{late}"


def _mask_motion(cols: dict, path):
    """The sonde's GPS "wind" direction outside 0..360 degrees or a negative speed give no
    velocity (`vx`, `vy`): masked when isolated, the file refused when widespread.
    Returns (count, note) or None."""
    d, s = cols["wind_dir"], cols["wind_spd"]
    present = np.isfinite(d) | np.isfinite(s)
    bad = (np.isfinite(d) & ((d < 0.0) | (d > 360.0))) | (np.isfinite(s) & (s < 0.0))
    n_bad, n_all = int(bad.sum()), int(present.sum())
    if not n_bad:
        return None
    if n_bad > max(MAX_OUTLIER_FRACTION * n_all, 2):
        raise SondeFileError(path, f"'wind_dir'/'wind_spd' implausible: {n_bad} of {n_all} rows "
                             f"have a direction outside [0, 360] deg or a negative speed "
                             f"(direction {np.nanmin(d[bad]):g} to {np.nanmax(d[bad]):g} deg, "
                             f"speed {np.nanmin(s[bad]):g} to {np.nanmax(s[bad]):g} m/s)",
                             "implausible")
    d[bad] = np.nan
    s[bad] = np.nan
    return n_bad, (f"vx/vy: {n_bad} sample(s) with a direction outside [0, 360] deg or a "
                   "negative speed masked")


def read_avaps_d(
    path,
    *,
    sonde_params: dict | None = None,
    include_prelaunch: bool = False,
    detect_release: bool = True,
    min_fall_m: float = 1000.0,
    max_gap_s: float = 60.0,
    allow_partial: bool = False,
) -> xr.Dataset:
    """Read an AVAPS D text file into the common layout (see ``dropjax.io.common``).

    Rows with bad/absent PTU or GPS status are masked field-group-wise (see module doc);
    sentinels become NaN; the aircraft row (``A``) goes to attributes (``launch_obs_*``).
    ``time`` is seconds since release: the AVAPS launch-detect time (``LAU``) unless
    ``detect_release`` finds from the sonde's GPS motion that the real release was more than
    10 s earlier (AVAPS sometimes detects the launch late, leaving in-fall rows tagged ``P``);
    ``release_source`` says which. Rows before release are dropped unless
    ``include_prelaunch`` (then they have negative time). ``sonde_params`` (``mass_kg``,
    ``chute_area_m2``, ``drag_coef``) fills the fall-model attributes, which the D file does
    not hold (NaN otherwise).
    """
    path = Path(path)
    sp = check_sonde_params(dict(sonde_params or {}), "sonde_params")
    header, tags, rows, row_lines = _parse(path)
    _check_rows(path, tags, rows, row_lines)
    utc, kind, num, cols = _columns(path, rows)
    launch_obs = _aircraft_row(num, kind)
    keep = kind != "A"
    utc, kind = utc[keep], kind[keep]
    cols = {k: v[keep] for k, v in cols.items()}
    _check_times(path, utc)
    t0 = utc[0]
    tsec = (utc - t0).astype(np.int64) * 1e-9
    t_lau, t_rel, release_source = _release(path, tags, t0, tsec, kind, cols, detect_release)
    release_utc = t0 + np.timedelta64(int(round(t_rel * 1e9)), "ns")
    if not include_prelaunch:
        sel = tsec >= t_rel - 1e-6
        utc = utc[sel]
        cols = {k: v[sel] for k, v in cols.items()}
    ids = np.array([r[2] for r, k in zip(rows, keep) if k])
    check_time_base(utc, release_utc, path)
    masked_motion = _mask_motion(cols, path)
    attrs = _d_attrs(path, header, tags, rows, ids, tsec >= t_rel - 1e-6,
                     _fall_model_attrs(sp, bool(sonde_params)),
                     {"release_source": release_source,
                      "avaps_launch_detect_time": float(t_lau - t_rel)})
    attrs.update(launch_obs)
    ds = mask_impossible(build_sonde_dataset(utc, release_utc, _layout_data(cols), attrs), path)
    if masked_motion:
        ds.attrs["n_masked"] += masked_motion[0]
        ds.attrs["masked_outliers"] = "; ".join(
            x for x in (ds.attrs["masked_outliers"], masked_motion[1]) if x)
    ds = check_fall(ds, path, min_fall_m=min_fall_m, max_gap_s=max_gap_s,
                    allow_partial=allow_partial)
    return check_consistency(ds, path)


def _check_rows(path, tags: dict, rows: list, row_lines: list) -> None:
    """Every data line complete (20 fields, a status like ``S00``) and an END line: a short
    last line or a missing END means a truncated file, a bad line inside a complete one a
    corrupt file; the first such line is named."""
    truncated_end = "END" not in tags
    bad = [i for i, r in enumerate(rows) if len(r) != _NFIELDS or not _STATUS_RE.match(r[1])]
    if bad:
        i = bad[0]
        ln = row_lines[i]
        r = rows[i]
        if len(r) == _NFIELDS:  # all fields there: the status field itself is bad
            raise SondeFileError(path, f"corrupt data line {ln}: status field {r[1]!r} is not "
                                 "a letter and two digits (e.g. 'S00')", "corrupt")
        if i == len(rows) - 1 or truncated_end:
            raise SondeFileError(
                path, f"truncated file: data line {ln} has {len(r)} of {_NFIELDS} fields"
                + ("; no END line" if truncated_end else ""), "truncated")
        raise SondeFileError(path, f"corrupt data line {ln}: {len(r)} of {_NFIELDS} fields, "
                             f"status {r[1] if len(r) > 1 else '?'!r}", "corrupt")
    if truncated_end:
        raise SondeFileError(path, f"truncated file: no END line after {len(rows)} data lines "
                             f"(last at line {row_lines[-1]})", "truncated")


def _columns(path, rows: list) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict]:
    """(UTC of each row, its status letter, the numeric fields as read, the numeric columns by
    name with sentinels and the status's bad PTU / bad GPS groups as NaN). The raw numbers are
    kept for the aircraft row, whose values are observations, not sonde data."""
    status = np.array([r[1] for r in rows])
    kind = np.array([s[0] for s in status])
    try:
        utc = np.array([_utc(r[3], r[4]) for r in rows], dtype="datetime64[ns]")
        num = np.array([[float(x) for x in r[5:]] for r in rows], dtype=np.float64)
    except ValueError as exc:
        raise SondeFileError(path, f"corrupt data value ({exc})", "corrupt") from None
    cols = {name: num[:, k - 5].copy() for k, (name, _, _) in enumerate(D_COLUMNS) if k >= 5}
    for k, (name, _, sentinels) in enumerate(D_COLUMNS):
        if k >= 5:
            for s in sentinels:
                cols[name][np.isclose(cols[name], s, rtol=0.0, atol=1e-6)] = np.nan
    bad_ptu = np.array([s[1] == "1" for s in status])
    bad_gps = np.array([s[2] == "1" for s in status])
    for name in _PTU_FIELDS:
        cols[name][bad_ptu] = np.nan
    for name in _GPS_FIELDS:
        cols[name][bad_gps] = np.nan
    return utc, kind, num, cols


def _aircraft_row(num: np.ndarray, kind: np.ndarray) -> dict:
    """The aircraft row (status ``A``): the aircraft's own p, T, wind and position at launch,
    kept as ``launch_obs_*`` attributes (not sonde data); {} when the file has none."""
    attrs_extra = {}
    a_rows = np.flatnonzero(kind == "A")
    if a_rows.size:
        a = a_rows[0]
        for key, name in (("p_hPa", "pressure"), ("T_degC", "temperature"),
                          ("wind_dir_deg", "wind_dir"), ("wind_spd_ms", "wind_spd"),
                          ("lat", "latitude"), ("lon", "longitude"), ("alt_m", "gps_alt")):
            attrs_extra[f"launch_obs_{key}"] = float(num[a, [c[0] for c in D_COLUMNS].index(
                name) - 5])
    return attrs_extra


def _check_times(path, utc: np.ndarray) -> None:
    """At least two sonde rows, strictly increasing in time (the rows are the time base: a
    duplicated or backward step is refused, naming the first one)."""
    if utc.size < 2:
        raise SondeFileError(path, f"only {utc.size} sonde data lines", "empty")
    dt = np.diff(utc).astype(np.int64)
    if (dt <= 0).any():
        k = int(np.flatnonzero(dt <= 0)[0])
        what = "duplicated" if dt[k] == 0 else "non-monotonic"
        raise SondeFileError(
            path, f"{what} times: data row {k + 2} at {np.datetime_as_string(utc[k + 1], 'ms')} "
            f"after row {k + 1} at {np.datetime_as_string(utc[k], 'ms')} "
            f"({int((dt <= 0).sum())} such steps)", "non_monotonic_time")


def _release(path, tags: dict, t0, tsec: np.ndarray, kind: np.ndarray, cols: dict,
             detect_release: bool) -> tuple[float, float, str]:
    """(AVAPS's launch detect, the release, how the release was found), in seconds after the
    first sonde row. The launch detect is the ``LAU`` line, else the first ``S`` row; the
    release is that or, with ``detect_release``, what :func:`find_release` sees in the GPS
    motion. No release at all is an error: the time axis would have no zero."""
    lau = tags.get("LAU", [])
    if lau:
        f = lau[0].split()
        try:
            t_lau = float((_utc(f[1], f[2]) - t0).astype(np.int64) * 1e-9)
        except (IndexError, ValueError):
            t_lau = np.nan
    else:
        t_lau = np.nan
    if not np.isfinite(t_lau):
        s_rows = np.flatnonzero(kind == "S")
        t_lau = float(tsec[s_rows[0]]) if s_rows.size else np.nan
    if detect_release:
        t_rel, release_source = find_release(tsec, cols["wind_spd"], cols["vert_veloc"], t_lau)
    else:
        t_rel, release_source = t_lau, "AVAPS launch detect (LAU)"
    if not lau and release_source.startswith("AVAPS"):
        release_source = "first S row (no LAU line)"
    if not np.isfinite(t_rel):
        raise SondeFileError(path, "no release: no LAU line, no S rows and no fall in the GPS "
                             "data", "no_release")
    return t_lau, t_rel, release_source


def _layout_data(cols: dict) -> dict:
    """The layout's SI variables from the D columns; the GPS "wind" (the sonde's own motion,
    direction it moves FROM) becomes the velocity components ``vx``, ``vy``."""
    d = np.deg2rad(cols["wind_dir"])
    return {
        "z": cols["gps_alt"],
        "z_geopotential": cols["geopot_alt"],
        "p": cols["pressure"] * 100.0,
        "T": cols["temperature"] + 273.15,
        "rh": cols["rh"] / 100.0,
        "vx": -cols["wind_spd"] * np.sin(d),
        "vy": -cols["wind_spd"] * np.cos(d),
        "vz": cols["vert_veloc"],
        "lat": cols["latitude"],
        "lon": cols["longitude"],
    }


def _d_attrs(path, header: dict, tags: dict, rows: list, ids: np.ndarray,
             in_fall: np.ndarray, fall_model: dict, release: dict) -> dict:
    """The layout's attributes: identification and provenance from the header and the rows,
    with the fall-model settings and the release (found elsewhere) in their places. The sonde
    id is the most common one among the in-fall rows (a stray id from the aircraft's receiver
    does not win), the others are listed; model and revision come from the
    ``Sonde ID/Type/Rev`` line."""
    ids_fall = ids[in_fall]
    vals, counts = np.unique(ids_fall if ids_fall.size else ids, return_counts=True)
    sta = tags.get("STA", [""])[0].split()
    parts = [p.strip() for p in header.get("Sonde ID/Type/Rev/Built/Sensors", "").split(",")]
    return {
        "sonde_id": str(vals[np.argmax(counts)]),
        "sonde_id_header": sta[0] if sta else "",
        "sonde_ids_in_file": ",".join(dict.fromkeys(ids.tolist())),
        "source_file": str(path),
        "file_kind": "avaps_d",
        **fall_model,
        "SondeModel": parts[4] if len(parts) > 4 else "",
        "sonde_rev": parts[2] if len(parts) > 2 else "",
        # like the QC 'Comment': the operator's comment (without the name) + standard comments
        "aspen_comment": ", ".join(x for x in (
            header.get("Operator Name/Comments", "").partition(",")[2].strip(),
            header.get("Standard Comments", "")) if x),
        **release,
        "avaps_channel": rows[0][0].replace("AVAPS-D", ""),
        "project": header.get("Project Name/Mission ID", ""),
        "platform": header.get("Aircraft Type/ID", ""),
        "format": (tags.get("FMT", [""])[0].split("  ")[0]).strip(),
    }


def _fall_model_attrs(sp: dict, given: bool) -> dict:
    """The fall-model settings, which a D file never holds: the user's ``sonde_params`` or NaN,
    and the sonde type they imply."""
    mass = sp.get("mass_kg", np.nan)
    area = sp.get("chute_area_m2", np.nan)
    return {
        "mass_kg": mass,
        "chute_area_m2": area,
        "drag_coef": sp.get("drag_coef", np.nan),
        "sonde_params_source": "user (sonde_params)" if given else
        "not in the D file header (no mass, chute area or drag coefficient there)",
        "sonde_type": classify_sonde_type(float(mass), float(area)),
    }
