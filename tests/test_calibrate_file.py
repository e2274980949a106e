"""Issue 15, item 3: `dropjax-calibrate data=files data.path=trajectories.nc` flies the
experiment the file was simulated in (its attributes: the config, the release height and
speed), so it recovers the CD the file was made with; a file without them is refused with a
message naming the file and the attribute."""
import json

import pytest
import xarray as xr

from dropjax.configs import compose
from dropjax.simconfig import ConfigError

CD_TRUE = 0.55


def _cfg(name, *overrides):
    return compose(name, overrides)


@pytest.fixture(scope="module")
def trajectories(tmp_path_factory):
    from dropjax.apps.simulate import run

    out = tmp_path_factory.mktemp("sim")
    # not the calibration's own experiment: another wind, release height and ensemble
    run(_cfg("simulate", "wind=loglaw", "wind.ustar=1.2", "model=point", f"model.cd={CD_TRUE}",
             "ensemble.n_drops=6", "release.z=400"), out)
    return out / "trajectories.nc"


def _calibrate(tmp_path, path, *overrides):
    from dropjax.apps.calibrate import run

    return run(_cfg("calibrate", "data=files", f"data.path={path}", "target.truth=null",
                    "output.figures=false", *overrides), tmp_path)


def test_calibrating_from_a_simulated_file_recovers_its_cd(trajectories, tmp_path):
    out = _calibrate(tmp_path, trajectories)
    assert out["status"] == "converged"
    std = out["posterior_std"]
    assert 0 < std < 0.01
    assert abs(out["fitted"] - CD_TRUE) <= std, (out["fitted"], std)
    assert json.loads((tmp_path / "calibration.json").read_text())["fitted"] == out["fitted"]


def test_the_calibrations_own_experiment_would_bias_the_fit(trajectories, tmp_path):
    # what issue 15 saw: the sim node's release speed (the terminal speed of CD 0.61) and
    # wind instead of the file's give a CD many standard deviations off
    out = _calibrate(tmp_path, trajectories, "data.experiment=config", "sim.release.z=400")
    assert abs(out["fitted"] - CD_TRUE) > 5 * out["posterior_std"]


def test_a_file_without_the_experiment_is_refused_naming_file_and_attribute(trajectories,
                                                                             tmp_path):
    with xr.open_dataset(trajectories) as ds:
        bare = ds.load()
    del bare.attrs["vz_offset_ms"]
    path = tmp_path / "bare.nc"
    bare.to_netcdf(path)
    with pytest.raises(ConfigError, match=r"bare\.nc.*'vz_offset_ms'.*data\.experiment=config"):
        _calibrate(tmp_path / "run", path)
    assert not (tmp_path / "run" / "calibration.json").exists()
