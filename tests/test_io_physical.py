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
