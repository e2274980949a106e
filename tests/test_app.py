"""The `dropjax-simulate` Hydra app end to end, and packaging."""
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

ROOT = Path(__file__).resolve().parents[1]


def _simulate(tmp_path, *overrides):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.run([sys.executable, "-m", "dropjax.apps.simulate", *overrides,
                           f"hydra.run.dir={tmp_path}"], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=300)


def test_simulate_writes_cf_trajectories(tmp_path):
    r = _simulate(tmp_path, "wind=loglaw", "ensemble.n_drops=6")
    assert r.returncode == 0, r.stderr
    ds = xr.open_dataset(tmp_path / "trajectories.nc")
    assert dict(ds.sizes) == {"trajectory": 6, "obs": 161}  # 80 s at 2 Hz
    for v in ("x", "y", "z", "vx", "vy", "vz", "theta", "alpha", "omega"):
        assert v in ds and ds[v].dims == ("trajectory", "obs") and "units" in ds[v].attrs
    assert ds.z.attrs["units"] == "m" and ds.vz.attrs["units"] == "m s-1"
    assert ds.alpha.attrs["units"] == "degree"
    # CF has no standard name for a platform's velocity components (dropjax/cf.py): long names
    assert "standard_name" not in ds.vx.attrs and ds.vx.attrs["units"] == "m s-1"
    assert ds.vx.attrs["long_name"] == "eastward velocity of the sonde"
    assert ds.attrs["model"] == "alternative" and ds.attrs["Conventions"].startswith("CF")
    # every sonde fell from 600 m and landed; samples after landing are NaN
    assert np.allclose(ds.z.isel(obs=0), 600.0)
    assert np.isfinite(ds.landing_time).all() and (ds.landing_time < 80).all()
    assert np.isnan(ds.z.isel(obs=-1)).all()
    assert np.nanmin(ds.z.values) >= 0.0
    assert not list(tmp_path.glob(".trajectories.nc.*"))  # no temporary left behind


def test_point_model_has_no_pitch_variables(tmp_path):
    r = _simulate(tmp_path, "wind=loglaw", "model=point", "ensemble.n_drops=2")
    assert r.returncode == 0, r.stderr
    ds = xr.open_dataset(tmp_path / "trajectories.nc")
    assert "theta" not in ds and ds.attrs["model"] == "point"
    one = ds.isel(trajectory=0)  # issue 15: one trajectory (the dim is no isel keyword)
    assert one.vz.dims == ("obs",) and one.sizes == {"obs": ds.sizes["obs"]}
    assert float(one.vz.isel(obs=20)) == pytest.approx(-11.6, abs=0.2)


def test_bad_value_gives_one_clear_message_and_no_file(tmp_path):
    r = _simulate(tmp_path, "wind=loglaw", "sonde.mass=-1")
    assert r.returncode == 2
    assert "sonde.mass = -1" in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "trajectories.nc").exists()


def test_every_app_refuses_a_run_directory_that_cannot_be_created(tmp_path):
    """Issue 14, item 3: a run directory under /proc (or any unwritable place) is one line and
    exit 2 for every app, before Hydra makes a folder."""
    from dropjax.validate import preflight_output

    assert "cannot be created" in preflight_output(["hydra.run.dir=/proc/dropjax_x"])
    f = tmp_path / "a_file"
    f.write_text("")
    assert "is not a directory" in preflight_output([f"hydra.run.dir={f}/sub"])
    assert preflight_output([f"hydra.run.dir={tmp_path}/new/run"]) is None
    for app in ("loop", "replay", "retrieve", "calibrate"):
        r = subprocess.run([sys.executable, "-c", f"from dropjax.apps.{app} import main; main()",
                            "hydra.run.dir=/proc/dropjax_x"], capture_output=True, text=True,
                           timeout=120)
        assert r.returncode == 2 and "cannot be created" in r.stderr, (app, r.stderr[-500:])
        assert "Traceback" not in r.stderr
