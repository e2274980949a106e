"""Fuzz (issue 14): seeded mutations of a real ASPEN QC file (values) and a real AVAPS D file
(text). Every mutated file is either refused with a code or read with all values inside
their physical ranges - never a traceback, never an impossible number."""
import shutil
from pathlib import Path

import netCDF4
import numpy as np
import pytest

from dropjax import io
from dropjax.io.physical import RANGES

DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "real" / "pydropsonde_example"
QC = DATA / "HALO" / "20240811" / "Level_1" / "D20240811_173334QC.nc"
D = DATA / "HALO" / "20240811" / "Level_0" / "D20240811_173334.4"
pytestmark = pytest.mark.skipif(not (QC.exists() and D.exists()),
                                reason="shared real data not present")
SONDE = {"mass_kg": 0.32, "chute_area_m2": 0.09, "drag_coef": 0.61}
QC_VARS = ("pres", "tdry", "rh", "gpsalt", "alt", "dz", "u_wind", "v_wind", "lat", "lon",
           "w_wind")


def _assert_physical(ds):
    for name, (lo, hi, _) in RANGES.items():
        x = ds[name].values
        x = x[~np.isnan(x)]
        assert np.all((x >= lo) & (x <= hi)), (name, x.min(), x.max())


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
