"""Hostile input at the readers (issue 26): each case of the issue built from a real file, as a
user would meet it. A file is refused with a code and a reason that names the variable (or
attribute), the value and the range, or it reads with the bad samples masked and counted -
never an "unexpected" exception, never an impossible number handed on."""
import errno
import os
import shutil
import time
from pathlib import Path

import netCDF4
import numpy as np
import pytest
import xarray as xr
from test_io_fuzz import assert_physical

from dropjax import io
from dropjax.output import atomic_write

DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "real" / "pydropsonde_example"
QC = DATA / "HALO" / "20240811" / "Level_1" / "D20240811_173334QC.nc"
D = DATA / "HALO" / "20240811" / "Level_0" / "D20240811_173334.4"
D_GEOPOT = DATA / "HALO" / "20240813" / "Level_0" / "D20240813_175648.7.txt"
pytestmark = pytest.mark.skipif(not (QC.exists() and D.exists()),
                                reason="shared real data not present")
SONDE = {"mass_kg": 0.32, "chute_area_m2": 0.09, "drag_coef": 0.61}


def _edit(path, fn):
    with netCDF4.Dataset(path, "a") as nc:
        fn(nc)


def _values(nc, name, fn):
    v = nc.variables[name]
    v.set_auto_mask(False)
    x = np.array(v[:], dtype=float)
    ok = x != -999.0
    v[:] = fn(x, ok)


def _gattr(**kw):
    return lambda nc: nc.setncatts(kw)


def _vattr(var, **kw):
    return lambda nc: nc.variables[var].setncatts(kw)


def _spike_near_surface(x, ok):
    i = int(np.flatnonzero(ok)[3])  # stored surface-first: the 4th valid p, about 27 m
    x[i] += 6.0
    return x


def _lat_shift(x, ok):
    i = int(np.flatnonzero(ok)[len(np.flatnonzero(ok)) // 2])
    x[i] += 0.01
    return x


def _alt_block(x, ok):
    i = np.flatnonzero(ok)
    x[i[: i.size // 2]] += 5000.0   # the lower half 5 km higher, and it stays
    return x


# (name, edit of the netCDF file, expected code or None for "reads, masked", words in the reason)
QC_CASES = [
    ("mass 0", _gattr(DropSondeMass="0"), "bad_sonde_params", ["DropSondeMass", "'0'", "[50,"]),
    ("mass -320 g", _gattr(DropSondeMass="-320"), "bad_sonde_params", ["-320"]),
    ("mass inf", _gattr(DropSondeMass="inf"), "bad_sonde_params", ["inf"]),
    ("CD 0", _gattr(DragCoef="0"), "bad_sonde_params", ["DragCoef", "[0.1, 3]"]),
    ("CD 1e9", _gattr(DragCoef="1e9"), "bad_sonde_params", ["1e9"]),
    ("CD -inf", _gattr(DragCoef="-inf"), "bad_sonde_params", ["-inf"]),
    ("area 1e9 cm2", _gattr(ChuteArea="1e9"), "bad_sonde_params", ["ChuteArea", "cm^2"]),
    ("mass text", _gattr(DropSondeMass="heavy"), "bad_sonde_params", ["'heavy'", "not a number"]),
    ("time since 1677", _vattr("time", units="seconds since 1677-09-21 00:00:00 UTC"),
     "bad_units", ["1677", "1678-2261"]),
    ("time since 1900", _vattr("time", units="seconds since 1900-01-01 00:00:00 UTC"),
     "bad_time", ["1900", "1990-2100"]),
    ("year 9999", _vattr("time", units="seconds since 9999-01-01 00:00:00 UTC"), "bad_units",
     ["9999"]),
    ("hour 25 minute 61", _vattr("time", units="seconds since 2024-08-11 25:61:00 UTC"),
     "bad_units", ["25:61:00", "time of day"]),
    ("numeric time units", _vattr("time", units=np.int32(5)), "bad_units", ["'time' units", "5"]),
    ("numeric pres units", _vattr("pres", units=np.int32(7)), "bad_units", ["'pres' units"]),
    ("numeric lat units", _vattr("lat", units=np.float32(1.5)), "bad_units", ["'lat' units"]),
    ("time in minutes", _vattr("time", units="minutes since 2024-08-11 17:33:34 UTC"),
     "bad_time", ["h after the release"]),
    ("record over 3 years", lambda nc: _values(nc, "time", lambda x, ok: x * 1e5), "bad_time",
     ["h from the launch time"]),
    ("launch after the samples", lambda nc: _values(nc, "launch_time", lambda x, ok: x + 1000),
     "bad_time", ["launch time after the samples", "falls"]),
    ("sonde rises", lambda nc: _values(nc, "time", lambda x, ok: x.max() - x), "implausible",
     ["rises"]),
    ("fall squeezed into 1 s", lambda nc: _values(nc, "time", lambda x, ok: x * 1e-3),
     "implausible", ["'z'", "m/s"]),
    ("fall squeezed, duplicate times", lambda nc: _values(nc, "time", lambda x, ok: np.round(
        x * 1e-3, 1)), "non_monotonic_time", ["duplicated"]),
    ("constant -120 degC", lambda nc: _values(nc, "tdry", lambda x, ok: np.where(ok, -120.0, x)),
     "implausible", ["'T'", "ISA", "[-85, +50]"]),
    ("T reversed in height", lambda nc: _values(nc, "tdry", lambda x, ok: x[::-1]),
     "implausible", ["'T'"]),
    ("p misaligned by 300 s", lambda nc: _values(nc, "pres", lambda x, ok: np.roll(x, 1200)),
     "implausible", ["'z' disagrees with 'p'"]),
    ("altitude jumps 5 km and stays", lambda nc: _values(nc, "gpsalt", _alt_block),
     "implausible", ["'z'"]),
    ("6 hPa pressure spike at 27 m", lambda nc: _values(nc, "pres", _spike_near_surface), None,
     ["p: 1 isolated jump"]),
    ("latitude +0.01 deg at one sample", lambda nc: _values(nc, "lat", _lat_shift), None,
     ["lat/lon: 1 isolated position"]),
]


@pytest.mark.parametrize("name,edit,code,words", QC_CASES, ids=[c[0] for c in QC_CASES])
def test_hostile_qc_file(tmp_path, name, edit, code, words):
    path = tmp_path / QC.name
    shutil.copy(QC, path)
    _edit(path, edit)
    if code is None:
        ds = io.read_qc(path)
        assert ds.attrs["n_masked"] >= 1
        for w in words:
            assert w in ds.attrs["masked_outliers"], ds.attrs["masked_outliers"]
        assert_physical(ds)
        return
    with pytest.raises(io.SondeFileError) as exc:
        io.read_qc(path)
    assert exc.value.code == code, str(exc.value)
    for w in words:
        assert w in exc.value.reason, exc.value.reason


@pytest.mark.parametrize("what", ["lat", "launch_time", "time"])
def test_string_variables_are_refused_with_their_dtype(tmp_path, what):
    raw = xr.open_dataset(QC, decode_times=False, mask_and_scale=False).load()
    if what == "time":  # a string coordinate: rebuild the dataset around it
        raw = raw.assign_coords(time=raw["time"].values.astype(str))
    else:
        raw[what] = raw[what].astype(str)
        raw[what].attrs = {}  # a float _FillValue on strings: xarray warns, not our case
    path = tmp_path / QC.name
    raw.to_netcdf(path)
    with pytest.raises(io.SondeFileError) as exc:
        io.read_qc(path)
    assert exc.value.code == "bad_attribute"
    assert f"'{what}'" in exc.value.reason and "not numbers" in exc.value.reason


def test_batch_says_reasons_not_internal_errors(tmp_path):
    """A batch of hostile files: every rejection has its code; none is 'unexpected'."""
    for k, (_, edit, _, _) in enumerate(QC_CASES[:12]):
        path = tmp_path / f"D20240811_17333{k:02d}QC.nc"
        shutil.copy(QC, path)
        _edit(path, edit)
    res = io.read_batch(tmp_path)
    assert len(res.errors) == 12 and not res.sondes
    assert not [str(e) for e in res.errors if "unexpected" in str(e)]


@pytest.mark.parametrize("params,word", [
    ({"mass_kg": 0.0}, "mass_kg = 0.0"), ({"mass_kg": -0.32}, "-0.32"),
    ({"mass_kg": float("inf")}, "inf"), ({"drag_coef": 1e9}, "1000000000.0"),
    ({"chute_area_m2": float("-inf")}, "-inf"), ({"mass_kg": "heavy"}, "not a number"),
    ({"mass_kg": float("nan")}, "nan")])
def test_sonde_params_by_hand_are_checked(tmp_path, params, word):
    sp = {**SONDE, **params}
    for call in (lambda: io.apply_sonde_params([xr.Dataset(attrs={})], sp),
                 lambda: io.read_avaps_d(D, sonde_params=sp),
                 lambda: io.read_batch(D, kind="avaps_d", d_kwargs={"sonde_params": sp})):
        with pytest.raises(ValueError) as exc:
            call()
        assert "sonde_params" in str(exc.value) and word in str(exc.value), str(exc.value)


def _d_edit(tmp_path, fn):
    lines = D.read_text(errors="replace").splitlines()
    rows = [k for k, ln in enumerate(lines) if ln.startswith("AVAPS-D") and " S00 " in ln]
    fn(lines, rows)
    path = tmp_path / D.name
    path.write_text("\n".join(lines) + "\n")
    return path


def _set_field(lines, k, j, value):
    f = lines[k].split()
    f[j] = value
    lines[k] = " ".join(f)


@pytest.mark.parametrize("field,value", [(8, "725.00"), (9, "-12.00")])
def test_d_file_direction_or_speed_impossible_is_masked(tmp_path, field, value):
    path = _d_edit(tmp_path, lambda lines, rows: _set_field(lines, rows[len(rows) // 2], field,
                                                            value))
    ds = io.read_avaps_d(path, sonde_params=SONDE)
    assert "vx/vy: 1 sample(s) with a direction outside [0, 360] deg" in ds.attrs[
        "masked_outliers"]
    assert_physical(ds)


def test_d_file_direction_impossible_throughout_is_refused(tmp_path):
    def edit(lines, rows):
        for k in rows[::2]:
            _set_field(lines, k, 8, "725.00")
    with pytest.raises(io.SondeFileError) as exc:
        io.read_avaps_d(_d_edit(tmp_path, edit), sonde_params=SONDE)
    assert exc.value.code == "implausible" and "725" in exc.value.reason


@pytest.mark.skipif(not D_GEOPOT.exists(), reason="shared real data not present")
def test_real_geopotential_altitude_off_its_pressure_is_masked():
    """D20240813_175648 (real, unmodified): the D file's geopotential altitude is 3.4-4.0 km
    above its pressure's height, its GPS altitude agrees: z_geopotential is masked, z kept."""
    ds = io.read_avaps_d(D_GEOPOT)
    assert not np.isfinite(ds["z_geopotential"].values).any()
    assert "z_geopotential: all 1574 samples masked" in ds.attrs["masked_outliers"]
    assert np.isfinite(ds["z"].values).sum() > 1500
    assert_physical(ds)


def test_atomic_write_leaves_and_keeps_no_tmp(tmp_path):
    """Our own temporary files older than a day (a SIGKILLed run) are removed by the next
    write; a young one (a run still writing) and other people's files are kept; a failure
    leaves none."""
    stale = tmp_path / f".out.nc.{os.getpid()}.abcdef12.tmp"
    young = tmp_path / ".out.nc.1.abcdef12.tmp"
    other = tmp_path / ".out.nc.mine.tmp"
    for f in (stale, young, other):
        f.write_text("x")
    old = time.time() - 2 * 86400
    os.utime(stale, (old, old))
    os.utime(other, (old, old))
    atomic_write(tmp_path / "out.nc", lambda tmp: Path(tmp).write_text("ok"))
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([young.name, other.name,
                                                                 "out.nc"])

    def fails(tmp):
        Path(tmp).write_text("half")
        raise RuntimeError("boom")
    with pytest.raises(RuntimeError):
        atomic_write(tmp_path / "b.nc", fails)
    assert not list(tmp_path.glob(".b.nc.*"))


def test_full_disk_is_said(tmp_path, monkeypatch):
    """netCDF's "NetCDF: HDF error" on a full disk becomes OSError(ENOSPC) naming the file."""
    import dropjax.output as out

    monkeypatch.setattr(out.shutil, "disk_usage", lambda p: shutil._ntuple_diskusage(1, 1, 0))

    def hdf_error(tmp):
        raise RuntimeError("NetCDF: HDF error")
    with pytest.raises(OSError) as exc:
        atomic_write(tmp_path / "t.nc", hdf_error)
    assert exc.value.errno == errno.ENOSPC
    assert "no space left" in str(exc.value) and "t.nc" in str(exc.value)
    assert not list(tmp_path.iterdir())
