"""Physically impossible data at the reader (issue 14, item 2): isolated values masked with a
count, implausible files refused with the variable, the values and the range. Each file is
built in the test from a real ASPEN QC file (or from a synthetic one where the real data are
absent)."""
import shutil
from pathlib import Path

import netCDF4
import numpy as np
import pytest

from dropjax import io
from dropjax.io.synthetic import synthetic_sonde

DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "real" / "pydropsonde_example"
REAL = DATA / "HALO" / "20240811" / "Level_1" / "D20240811_173334QC.nc"


@pytest.fixture
def qc(tmp_path):
    """A copy of a real QC file (or a synthetic one) and a function to mutate it in place."""
    path = tmp_path / "D20240811_173334QC.nc"
    if REAL.exists():
        shutil.copy(REAL, path)
    else:
        io.write_aspen_qc_like(synthetic_sonde(z0=12000.0), path)

    def mutate(var, fn):
        with netCDF4.Dataset(path, "a") as nc:
            v = nc.variables[var]
            v.set_auto_mask(False)
            x = np.array(v[:], dtype=float)
            v[:] = fn(x, x != v.getncattr("_FillValue"))
        return path

    return path, mutate


def _first_valid(mask):
    return int(np.flatnonzero(mask)[len(np.flatnonzero(mask)) // 2])


def test_the_real_file_reads_clean(qc):
    ds = io.read_qc(qc[0])
    assert ds.attrs["n_masked"] == 0 and ds.attrs["masked_outliers"] == ""


def test_one_absurd_altitude_is_masked_and_counted(qc):
    path, mutate = qc

    def one_huge(x, ok):
        x[_first_valid(ok)] = 1e12
        return x

    ds = io.read_qc(mutate("gpsalt", one_huge))
    assert ds.attrs["n_masked"] == 1 and "z: 1 sample" in ds.attrs["masked_outliers"]
    assert np.nanmax(ds["z"].values) < 20000.0


@pytest.mark.parametrize("var, fn, match", [
    ("pres", lambda x, ok: np.where(ok, x / 100.0, x), r"'p' implausible.*hPa labelled Pa"),
    ("tdry", lambda x, ok: np.where(ok, -61.0 - 273.15, x), r"'T' implausible"),
    ("tdry", lambda x, ok: np.where(ok, 300.0, x), r"'T' implausible.*\[150, 340\]"),
    ("pres", lambda x, ok: np.where(ok, -x, x), r"'p' implausible"),
    ("gpsalt", lambda x, ok: np.where(ok, x * 3.28084, x), r"'z' (implausible|disagrees)"),
    ("dz", lambda x, ok: np.where(ok, x * 3.6, x), r"'vz' disagrees.*3.6 = km/h"),
])
def test_an_implausible_file_is_refused_naming_variable_values_and_range(qc, var, fn, match):
    path, mutate = qc
    with pytest.raises(io.SondeFileError, match=match) as err:
        io.read_qc(mutate(var, fn))
    assert err.value.code == "implausible"


def test_a_fill_value_with_a_flipped_bit_and_a_negative_pressure_are_masked(qc):
    path, mutate = qc

    def flip(x, ok):
        bits = np.array([-999.0], np.float32).view(np.int32) ^ (1 << 19)  # a mantissa bit
        x[_first_valid(ok)] = float(bits.view(np.float32)[0])             # -967.0 degC
        return x

    def negative(x, ok):
        x[_first_valid(ok) + 2] = -500.0
        return x

    mutate("tdry", flip)
    ds = io.read_qc(mutate("pres", negative))
    assert ds.attrs["n_masked"] == 2
    assert np.nanmin(ds["T"].values) > 150.0 and np.nanmin(ds["p"].values) > 0.0


def test_inf_in_a_d_file_is_masked(tmp_path):
    from dropjax.io.synthetic import write_avaps_d_like

    path = write_avaps_d_like(synthetic_sonde(z0=6000.0), tmp_path / "D20240813_174218.1")
    lines = path.read_text().splitlines()
    data = [i for i, ln in enumerate(lines) if ln.startswith("AVAPS-D")]
    i = data[len(data) // 2]
    fields = lines[i].split()
    fields[10] = "inf"                                    # the vertical velocity column
    lines[i] = " ".join(fields)
    path.write_text("\n".join(lines) + "\n")
    out = io.read_avaps_d(path, sonde_params={"mass_kg": 0.32, "chute_area_m2": 0.09,
                                              "drag_coef": 0.61})
    assert not np.isinf(out["vz"].values).any()
    assert out.attrs["n_masked"] == 1 and "vz: 1 sample" in out.attrs["masked_outliers"]


def test_the_loop_on_a_batch_with_one_absurd_altitude_costs_what_the_clean_batch_costs(tmp_path):
    """Issue 14, item 1: one GPS altitude of 1e12 m in one file used to size the loop's
    vertical-air-motion layers without limit. Now the reader masks it: the loop on the batch
    finishes in < 2x the time and peak memory of the same batch without it, and adds the same
    effects."""
    import time
    import tracemalloc

    from dropjax.io.synthetic import write_synthetic_set
    from dropjax.loop import LoopSettings, run_loop

    clean, bad = tmp_path / "clean", tmp_path / "bad"
    paths = write_synthetic_set(clean, 6, "drag_scale", seed=4, z0_range=(3000.0, 4000.0))["paths"]
    bad.mkdir()
    for p in paths:
        shutil.copy(p, bad / p.name)
    with netCDF4.Dataset(bad / paths[0].name, "a") as nc:
        v = nc.variables["gpsalt"]
        v.set_auto_mask(False)
        x = np.array(v[:], float)
        x[np.flatnonzero(x != v.getncattr("_FillValue"))[50]] = 1e12
        v[:] = x

    def cost(folder):
        tracemalloc.start()
        t0 = time.perf_counter()
        res = run_loop(str(folder), settings=LoopSettings(), log=lambda *a: None)
        dt = time.perf_counter() - t0
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        return res.report, dt, peak

    rep_c, t_c, m_c = cost(clean)
    rep_b, t_b, m_b = cost(bad)
    assert rep_b["effects_added"] == rep_c["effects_added"]
    assert t_b < 2.0 * t_c + 1.0 and m_b < 2.0 * m_c


def test_reasons_that_used_to_mislead(tmp_path):
    """Issue 14, item 6: a QC file without mass is not 'a mixed sonde type'; a folder of .nc
    files not named *QC.nc is not silently empty."""
    d = tmp_path / "batch"
    d.mkdir()
    for i in range(3):
        io.write_aspen_qc_like(synthetic_sonde(z0=3000.0, sonde_id=f"9{i}"),
                               d / f"D2024081{i}_000000QC.nc")
    io.write_aspen_qc_like(synthetic_sonde(z0=3000.0), d / "D20240819_000000QC.nc",
                           attrs={"DropSondeMass": ""})
    res = io.read_batch(str(d))
    assert len(res.sondes) == 3
    assert [e.code for e in res.errors] == ["no_sonde_params"]
    assert "mass_kg=nan" in res.errors[0].reason
    other = tmp_path / "other"
    other.mkdir()
    shutil.copy(d / "D20240810_000000QC.nc", other / "sonde1.nc")
    res = io.read_batch(str(other))
    assert not res.sondes and res.errors[0].code == "no_files"
    assert "sonde1.nc" in res.errors[0].reason


@pytest.mark.parametrize("units, scale, shift_s", [
    ("minutes since 2024-08-11 17:33:34 UTC", 60.0, 0.0),
    ("hours since 2024-08-11 11:33:34 -6:00", 3600.0, 0.0),   # CF's own form of an offset
    ("seconds since 2024-08-11 23:03:34 +0530", 1.0, 0.0),
])
def test_cf_time_units_are_decoded(qc, units, scale, shift_s):
    """Issue 14, item 6: CF allows other units than seconds and a zone offset; the same
    instants come out."""
    if not REAL.exists():
        pytest.skip("the units below are written for the real file's launch second")
    path, _ = qc
    ref = io.read_qc(path)
    with netCDF4.Dataset(path, "a") as nc:
        v = nc.variables["time"]
        v.set_auto_mask(False)
        old = v.getncattr("units")
        t = np.array(v[:], float)
        v[:] = t / scale
        v.setncattr("units", units)
        if "launch_time" in nc.variables:
            lt = nc.variables["launch_time"]
            lt.set_auto_mask(False)
            lt[...] = np.array(lt[...], float) / scale
    assert "seconds since 2024-08-11 17:33:34" in old
    ds = io.read_qc(path)
    np.testing.assert_allclose(ds["time"].values, ref["time"].values, atol=1e-3)
    dt = (ds["time_utc"].values - ref["time_utc"].values) / np.timedelta64(1, "s")
    np.testing.assert_allclose(dt, shift_s, atol=1e-3)


def test_d_file_reasons_say_what_is_wrong(tmp_path):
    """Issue 14, item 6: junk after END is not 'truncated'; a bad status field is named."""
    from dropjax.io.synthetic import write_avaps_d_like

    path = write_avaps_d_like(synthetic_sonde(z0=3000.0), tmp_path / "D20240813_174218.1")
    text = path.read_text()
    junk = tmp_path / "D20240813_174219.1"
    junk.write_text(text + "some junk here\n")
    with pytest.raises(io.SondeFileError, match="junk after the END line") as err:
        io.read_avaps_d(junk)
    assert err.value.code == "corrupt"
    lines = text.splitlines()
    k = [i for i, ln in enumerate(lines) if ln.startswith("AVAPS-D")][10]
    f = lines[k].split()
    f[1] = "Q9x"
    lines[k] = " ".join(f)
    bad = tmp_path / "D20240813_174220.1"
    bad.write_text("\n".join(lines) + "\n")
    with pytest.raises(io.SondeFileError, match="status field 'Q9x' is not a letter"):
        io.read_avaps_d(bad)


def test_the_units_of_every_variable_are_read(qc):
    """Issue 14, item 2: not only p, T, RH - a fall rate in 'furlongs/fortnight' is refused,
    an altitude declared in feet is converted."""
    path, mutate = qc
    ref = io.read_qc(path)
    with netCDF4.Dataset(path, "a") as nc:
        nc.variables["gpsalt"].setncattr("units", "ft")
    mutate("gpsalt", lambda x, ok: np.where(ok, x * 3.28084, x))
    ds = io.read_qc(path)
    np.testing.assert_allclose(ds["z"].values, ref["z"].values, atol=0.01)
    with netCDF4.Dataset(path, "a") as nc:
        nc.variables["dz"].setncattr("units", "furlongs/fortnight")
    with pytest.raises(io.SondeFileError, match=r"'dz' has units 'furlongs/fortnight'") as err:
        io.read_qc(path)
    assert err.value.code == "bad_units"
