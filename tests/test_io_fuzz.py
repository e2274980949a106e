"""Fuzz (issues 14 and 26): seeded mutations of real ASPEN QC files (values, attributes, time
bases, dtypes, misalignment between variables, single-sample jumps) and real AVAPS D files
(text: bad fields, cut, repeated or garbled lines, jumps, impossible directions, dates,
shifted columns). Every mutated file is either refused with a code and a reason or read with
every value physical (`assert_physical`: ranges, the relations between p, T and the altitudes,
positions, rates, sonde settings, time base) - never a traceback, never an impossible number.
Issue 26's mutations are also built from a file the readers were not tuned on (P3 2020)."""
import shutil
from pathlib import Path

import netCDF4
import numpy as np
import pytest
import xarray as xr

from dropjax import io
from dropjax.io.common import LAUNCH_YEARS, MAX_FALL_S, SONDE_PARAM_RANGES
from dropjax.io.physical import (
    HYPSOMETRIC_TOL_M,
    MAX_ALTITUDE_RATE,
    MAX_POSITION_SPEED,
    POSITION_CHECK_FROM_S,
    RANGES,
    SPIKE_MAX_GAP_S,
    SPIKE_TOL,
    T_ISA_BAND,
    _isa_height,
    isa_temperature_offset,
    position_speeds,
)

DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "real" / "pydropsonde_example"
QC = DATA / "HALO" / "20240811" / "Level_1" / "D20240811_173334QC.nc"
D = DATA / "HALO" / "20240811" / "Level_0" / "D20240811_173334.4"
# issue 26: a campaign and aircraft the readers were not tuned on (WP-3D, ATOMIC 2020)
QC_NEW = DATA / "P3" / "20200117" / "Level_1" / "D20200117_143249QC.nc"
D_NEW = DATA / "P3" / "20200117" / "Level_0" / "D20200117_143249.1"
pytestmark = pytest.mark.skipif(not (QC.exists() and D.exists()),
                                reason="shared real data not present")
SONDE = {"mass_kg": 0.32, "chute_area_m2": 0.09, "drag_coef": 0.61}
QC_VARS = ("pres", "tdry", "rh", "gpsalt", "alt", "dz", "u_wind", "v_wind", "lat", "lon",
           "w_wind")


def _isolated_jumps(t, x, tol):
    """Samples farther than tol from the line between their two neighbours, above or below
    both (the readers' definition of a single-sample jump)."""
    ok = np.isfinite(x)
    tt, xx = t[ok], x[ok]
    if xx.size < 3:
        return 0
    span = tt[2:] - tt[:-2]
    pred = xx[:-2] + (tt[1:-1] - tt[:-2]) / span * (xx[2:] - xx[:-2])
    d_in, d_out = xx[1:-1] - xx[:-2], xx[1:-1] - xx[2:]
    peak = (d_in * d_out > 0) & (np.minimum(abs(d_in), abs(d_out)) > 0.5 * tol)
    return int(((abs(xx[1:-1] - pred) > tol) & peak & (span <= SPIKE_MAX_GAP_S)).sum())


def assert_physical(ds):
    """Every value a falling sonde can give: each variable in its range, T near some
    atmosphere at its pressure, both altitudes near the pressure's height, no isolated jumps,
    positions and altitudes moving as a sonde can, sonde settings and time base real."""
    for name, (lo, hi, _) in RANGES.items():
        x = ds[name].values
        x = x[~np.isnan(x)]
        assert np.all((x >= lo) & (x <= hi)), (name, x.min(), x.max())
    dT = isa_temperature_offset(ds)
    dT = dT[np.isfinite(dT)]
    assert np.all((dT >= T_ISA_BAND[0]) & (dT <= T_ISA_BAND[1])), (dT.min(), dT.max())
    p, t = ds["p"].values, ds["time"].values
    for name in ("z", "z_geopotential"):
        z = ds[name].values
        both = np.isfinite(z) & np.isfinite(p)
        assert np.all(abs(z[both] - _isa_height(p[both])) <= HYPSOMETRIC_TOL_M), name
    for name, tol in SPIKE_TOL.items():
        assert _isolated_jumps(t, ds[name].values, tol) == 0, name
    lat, lon = ds["lat"].values, ds["lon"].values
    ok = np.isfinite(lat) & np.isfinite(lon) & (t >= POSITION_CHECK_FROM_S)
    if ok.sum() >= 2:
        assert position_speeds(t[ok], lat[ok], lon[ok]).max() <= MAX_POSITION_SPEED
    z = ds["z"].values
    okz = np.isfinite(z)
    if okz.sum() >= 2 and t[okz][-1] - t[okz][0] >= 10.0:
        later = np.interp(t[okz] + 10.0, t[okz], z[okz])
        inside = t[okz] + 10.0 <= t[okz][-1]
        assert np.all(abs(later - z[okz])[inside] <= 10.0 * MAX_ALTITUDE_RATE * 1.5)
    for key, (lo, hi, _) in SONDE_PARAM_RANGES.items():
        x = float(ds.attrs.get(key, np.nan))
        assert np.isnan(x) or lo <= x <= hi, (key, x)
    assert LAUNCH_YEARS[0] <= int(ds.attrs["launch_time"][:4]) <= LAUNCH_YEARS[1]
    assert t.max() <= MAX_FALL_S


_assert_physical = assert_physical


def _mutate_qc(path, rng):
    with netCDF4.Dataset(path, "a") as nc:
        for _ in range(int(rng.integers(1, 4))):
            var = nc.variables[str(rng.choice(QC_VARS))]
            var.set_auto_mask(False)
            x = np.array(var[:], dtype=float)
            kind = int(rng.integers(0, 5))
            i = int(rng.integers(0, x.size))
            if kind == 0:
                x[i] = rng.choice([1e12, -1e12, np.inf, -np.inf, 1e30])
            elif kind == 1:  # a unit error on the whole column
                x = np.where(x != -999.0, x * rng.choice([0.01, 100.0, 3.28084, 3.6, -1.0]), x)
            elif kind == 2:  # a bit flip in one value
                f = np.array([x[i]], np.float32).view(np.int32) ^ (1 << int(rng.integers(0, 31)))
                x[i] = float(f.view(np.float32)[0])
            elif kind == 3:  # a run of garbage
                j = min(x.size, i + int(rng.integers(1, 50)))
                x[i:j] = rng.normal(0, 1e4, j - i)
            else:  # a constant column
                x[:] = rng.normal(0, 100)
            var[:] = x


def _mutate_d(text, rng):
    lines = text.splitlines()
    data = [k for k, ln in enumerate(lines) if ln.startswith("AVAPS-D")]
    for _ in range(int(rng.integers(1, 4))):
        k = int(rng.choice(data))
        fields = lines[k].split()
        kind = int(rng.integers(0, 4))
        if kind == 0 and len(fields) > 5:
            j = int(rng.integers(5, len(fields)))
            fields[j] = str(rng.choice(["inf", "nan", "1e12", "-1e12", "abc", "99999.0"]))
            lines[k] = " ".join(fields)
        elif kind == 1:
            lines[k] = lines[k][: int(rng.integers(0, len(lines[k])))]
        elif kind == 2:
            lines.insert(k, lines[k])
        else:
            lines[k] = lines[k].replace(".", ",", 1)
    return "\n".join(lines) + "\n"


@pytest.mark.parametrize("seed", range(0, 120, 10))
def test_mutated_qc_files_are_refused_or_read_physically(tmp_path, seed):
    rng = np.random.default_rng(seed)
    for k in range(10):
        path = tmp_path / f"D20240811_17333{k}QC.nc"
        shutil.copy(QC, path)
        _mutate_qc(path, rng)
        try:
            ds = io.read_qc(path)
        except io.SondeFileError as err:
            assert err.code and err.reason
            continue
        _assert_physical(ds)


@pytest.mark.parametrize("seed", range(0, 120, 10))
def test_mutated_d_files_are_refused_or_read_physically(tmp_path, seed):
    rng = np.random.default_rng(seed)
    text = D.read_text(errors="replace")
    for k in range(10):
        path = tmp_path / f"D20240811_17333{k}.4"
        path.write_text(_mutate_d(text, rng))
        try:
            ds = io.read_avaps_d(path, sonde_params=SONDE)
        except io.SondeFileError as err:
            assert err.code and err.reason
            continue
        _assert_physical(ds)


# ------------------------------------------------------------- issue 26: hostile mutations
_PARAM_VALUES = ["0", "-320", "inf", "-inf", "1e9", "nan", "abc", "", "0.32", "1e-9"]
_TIME_UNITS = ["seconds since 1677-09-21 00:00:00 UTC", "seconds since 1900-01-01 00:00:00 UTC",
               "seconds since 9999-01-01 00:00:00 UTC", "seconds since 2024-08-11 25:61:00 UTC",
               "minutes since 2024-08-11 17:33:34 UTC", "hours since 2024-08-11 17:33:34 UTC",
               "seconds since 2024-08-11T17:33:34 -6:00", "seconds since garbage",
               "days since 2024-08-11", "seconds since 2024-13-45 00:00:00"]
_JUMPS = {"pres": (1.0, 60.0), "tdry": (3.0, 150.0), "gpsalt": (100.0, 20000.0),
          "alt": (100.0, 20000.0), "lat": (0.001, 1.0), "lon": (0.001, 1.0),
          "dz": (5.0, 100.0)}


def _hostile_qc(path, rng):
    """One of issue 26's kinds: sonde settings, attribute types, time bases, single-sample
    jumps, misalignment between variables, a string dtype."""
    kind = int(rng.integers(0, 6))
    if kind == 5:  # a variable as strings
        raw = xr.open_dataset(path, decode_times=False, mask_and_scale=False).load()
        name = str(rng.choice(["lat", "lon", "pres", "gpsalt", "launch_time"]))
        raw[name] = raw[name].astype(str)
        raw[name].attrs = {}
        path.unlink()
        raw.to_netcdf(path)
        return
    with netCDF4.Dataset(path, "a") as nc:
        if kind == 0:
            att = str(rng.choice(["DropSondeMass", "ChuteArea", "DragCoef"]))
            nc.setncattr(att, str(rng.choice(_PARAM_VALUES)))
            return
        if kind == 1:
            var = nc.variables[str(rng.choice(QC_VARS + ("time",)))]
            var.setncattr("units", rng.choice([np.int32(5), np.float64(1.5), "furlongs"]))
            return
        if kind == 2:
            which = int(rng.integers(0, 3))
            if which == 0:
                nc.variables["time"].setncattr("units", str(rng.choice(_TIME_UNITS)))
                return
            name = "time" if which == 1 else "launch_time"
            v = nc.variables[name]
            v.set_auto_mask(False)
            x = np.array(v[:], dtype=float)
            with np.errstate(invalid="ignore"):  # launch_time is int32: 1e12 wraps, on purpose
                v[:] = (x * rng.choice([1e-3, 1e5, -1.0, 60.0]) if which == 1 else
                        x + rng.choice([1000.0, -1000.0, 1e12, 300.0]))
            return
        name = str(rng.choice(list(_JUMPS)))
        v = nc.variables[name]
        v.set_auto_mask(False)
        x = np.array(v[:], dtype=float)
        ok = np.flatnonzero(x != -999.0)
        if kind == 3:  # a single-sample jump
            lo, hi = _JUMPS[name]
            x[int(rng.choice(ok))] += rng.choice([-1, 1]) * np.exp(rng.uniform(np.log(lo),
                                                                               np.log(hi)))
        else:  # misaligned with the others: shifted, or reversed
            x[ok] = x[ok][::-1] if rng.random() < 0.3 else np.roll(x[ok],
                                                                  int(rng.integers(4, 2000)))
        v[:] = x


def _hostile_d(text, rng):
    """Jumps in one field, impossible directions or speeds, dates and LAU, a shifted column,
    text in a numeric field."""
    lines = text.splitlines()
    data = [k for k, ln in enumerate(lines) if ln.startswith("AVAPS-D") and " S00 " in ln]
    kind = int(rng.integers(0, 5))
    mid = data[len(data) // 10: -len(data) // 10]

    def setf(k, j, fn):
        f = lines[k].split()
        f[j] = fn(f[j])
        lines[k] = " ".join(f)

    if kind == 0:  # one jump: p, T, lon, lat, geopotential or GPS altitude
        j, (lo, hi) = [(5, (2, 80)), (6, (5, 100)), (11, (0.005, 1)), (12, (0.005, 1)),
                       (13, (300, 20000)), (19, (300, 20000))][int(rng.integers(0, 6))]
        dx = rng.choice([-1, 1]) * np.exp(rng.uniform(np.log(lo), np.log(hi)))
        setf(int(rng.choice(mid)), j, lambda v: f"{float(v) + dx:.6f}")
    elif kind == 1:  # direction outside 0..360 or a negative speed, at 1 or many rows
        j, val = (8, "725.00") if rng.random() < 0.5 else (9, "-7.50")
        rows = [int(rng.choice(mid))] if rng.random() < 0.6 else mid[:: int(rng.integers(2, 9))]
        for k in rows:
            setf(k, j, lambda v: val)
    elif kind == 2:  # dates: one row's year, every row's, or the LAU line
        which = int(rng.integers(0, 3))
        if which == 0:
            setf(int(rng.choice(mid)), 3, lambda v: "99" + v[2:])
        elif which == 1:
            for k in data:
                setf(k, 3, lambda v: "00" + v[2:])
        else:
            lau = [k for k, ln in enumerate(lines) if " LAU " in ln]
            for k in lau:
                lines[k] = lines[k][:-6] + rng.choice(["2x.5 ", "999999", "99.99"])
    elif kind == 3:  # a column shifted by k rows against the others
        j = int(rng.choice([5, 6, 12, 19]))
        shift = int(rng.integers(5, 400))
        vals = [lines[k].split()[j] for k in data]
        vals = vals[-shift:] + vals[:-shift]
        for k, v in zip(data, vals):
            setf(k, j, lambda _, v=v: v)
    else:  # text in a numeric field
        setf(int(rng.choice(mid)), int(rng.integers(5, 20)),
             lambda v: str(rng.choice(["1.2.3", "0x1F", "1e", "--5", "NaN", "+inf"])))
    return "\n".join(lines) + "\n"


_QC_FILES = {"tuned": QC, "new": QC_NEW}
_D_FILES = {"tuned": D, "new": D_NEW}


@pytest.mark.parametrize("which", ["tuned", "new"])
@pytest.mark.parametrize("seed", range(1000, 1040, 8))
def test_hostile_qc_mutants_are_refused_or_read_physically(tmp_path, seed, which):
    src = _QC_FILES[which]
    if not src.exists():
        pytest.skip("shared real data not present")
    rng = np.random.default_rng(seed)
    for k in range(8):
        path = tmp_path / f"D20200117_14324{k}QC.nc"
        shutil.copy(src, path)
        _hostile_qc(path, rng)
        try:
            ds = io.read_qc(path)
        except io.SondeFileError as err:
            assert err.code and err.reason and "unexpected" not in err.reason
            continue
        assert_physical(ds)


@pytest.mark.parametrize("which", ["tuned", "new"])
@pytest.mark.parametrize("seed", range(2000, 2024, 8))
def test_hostile_d_mutants_are_refused_or_read_physically(tmp_path, seed, which):
    src = _D_FILES[which]
    if not src.exists():
        pytest.skip("shared real data not present")
    rng = np.random.default_rng(seed)
    text = src.read_text(errors="replace")
    for k in range(8):
        path = tmp_path / f"D20200117_14324{k}.1"
        path.write_text(_hostile_d(text, rng))
        try:
            ds = io.read_avaps_d(path, sonde_params=SONDE)
        except io.SondeFileError as err:
            assert err.code and err.reason
            continue
        assert_physical(ds)
