"""The paper's experiment on a reduced ensemble: qualitative results pinned, files written,
bad requests refused before the expensive work."""
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

ROOT = Path(__file__).resolve().parents[1]
SMALL = ["field.nt=2048", "ensemble.n_drops=60", "figures=false"]


def _simulate(tmp_path, *overrides, cache=None):
    env = dict(os.environ, PYTHONPATH=str(ROOT), DROPJAX_CACHE_DIR=str(cache or tmp_path / "cache"))
    return subprocess.run([sys.executable, "-m", "dropjax.apps.simulate", *overrides,
                           f"hydra.run.dir={tmp_path / 'run'}"], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=600)


@pytest.fixture(scope="module")
def experiment(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("experiment")
    r = _simulate(tmp, *SMALL, "compare_models=true", "figures=true")
    assert r.returncode == 0, r.stderr[-3000:]
    return tmp / "run"


def test_summary_keys_and_qualitative_results(experiment):
    s = json.loads((experiment / "summary.json").read_text())
    for k in ("n_drops", "model", "inertia", "mean_rmse_ms", "ti_rmse_pct", "w_rmse_ms",
              "flux_rmse_m2s2", "vertical_accel_within_2_frac", "max_model_difference_ms",
              "timing_s"):
        assert k in s, k
    assert set(s["mean_rmse_ms"]) >= {"raw", "find1", "find2"}
    assert set(s["w_rmse_ms"]) >= {"conventional", "eq19", "eq19_fd", "eq19_const_cd"}
    assert set(s["flux_rmse_m2s2"]) >= {"conventional", "eq19"}
    assert s["n_drops"] == 60 and s["model"] == "alternative"
    # wind finding corrects the lag: its composited mean is closer to the wind the sondes
    # sampled than raw is (against the field's own mean, 60 drops are dominated by sampling
    # error; the full-size comparison is in the README from scripts/reproduce_paper.py)
    m = s["mean_rmse_vs_sampled_ms"]
    assert m["find1"] < 0.5 * m["raw"]
    assert abs(m["find2"] - m["find1"]) < 0.1
    # Eq. 19 with true z'' and CD(alpha) retrieves w far better than the conventional method,
    # and most of the gain needs the true CD (paper Figs. 17, 19)
    assert s["w_rmse_ms"]["eq19"] < 0.5 * s["w_rmse_ms"]["conventional"]
    assert s["w_rmse_ms"]["eq19"] < s["w_rmse_ms"]["eq19_const_cd"]
    assert 0.3 < s["vertical_accel_within_2_frac"] <= 1.0
    assert s["max_model_difference_ms"] > 0.1
    assert set(s["timing_s"]) >= {"field_s", "compile_s", "integrate_s", "retrieve_s"}


def test_profiles_file_and_figures(experiment):
    ds = xr.open_dataset(experiment / "profiles.nc")
    assert ds.sizes["height"] == 100
    np.testing.assert_allclose(ds.height.values[:2], [3.0, 9.0])
    for k in ("truth_mean", "truth_ti", "truth_flux", "mean_find1", "ti_find1", "flux_eq19"):
        assert k in ds and np.isfinite(ds[k].values[10:95]).all(), k
    # a retrieval, not the truth: a long name and the method, no CF standard name (issue 15)
    assert ds["u"].dims == ("trajectory", "obs") and "standard_name" not in ds["u"].attrs
    assert "find1" in ds["u"].attrs["long_name"] and "Hock" in ds["u"].attrs["comment"]
    assert ds["truth_mean"].attrs["standard_name"] == "eastward_wind"
    # about 60 drops x 1 sample per 6 m bin
    assert 40 < np.median(ds["count"].values) < 80
    for f in ("mean_ti.png", "w_error.png", "flux_error.png", "vertical_accel.png"):
        assert (experiment / "figures" / f).stat().st_size > 1000


def _cfg(*overrides, cache):
    from dropjax.configs import compose

    return compose("simulate", [*SMALL, f"cache_dir={cache}", *overrides])


def test_field_is_cached_and_reused(tmp_path):
    from dropjax.apps.simulate import run

    cache = tmp_path / "cache"
    run(_cfg("ensemble.n_drops=4", cache=cache), tmp_path / "r1")
    files = list(cache.rglob("*.nc"))
    assert len(files) == 1
    s2 = run(_cfg("ensemble.n_drops=4", "model=point", cache=cache), tmp_path / "r2")
    assert list(cache.rglob("*.nc")) == files
    assert s2["timing_s"]["field_s"] < 5.0  # loaded, not generated
    run(_cfg("ensemble.n_drops=4", "field.seed=7", cache=cache), tmp_path / "r3")
    assert len(list(cache.rglob("*.nc"))) == 2


@pytest.mark.parametrize("overrides, message", [
    (["observations.positions_only=true"],
     "retrieval.derivatives = 'simulated' needs the simulated velocities"),
    (["observations.positions_only=true", "retrieval.derivatives=fd", "vertical.derivatives=fd"],
     "vertical.cd = 'alpha' needs the simulated CD"),
    (["retrieval.method=find3"], "retrieval.method = 'find3': unknown"),
    (["field.dz=-5"], "dz"),
    (["ensemble.t_last=1000"], "leave the wind field's time range"),
])
def test_bad_requests_fail_before_the_work(tmp_path, overrides, message):
    from dropjax.apps.simulate import run
    from dropjax.simconfig import ConfigError

    with pytest.raises(ConfigError, match=message.replace("(", r"\(").replace(")", r"\)")):
        run(_cfg(*overrides, cache=tmp_path / "cache"), tmp_path / "run")
    assert not (tmp_path / "cache").exists() or not list((tmp_path / "cache").rglob("*.nc"))
    assert not (tmp_path / "run" / "summary.json").exists()


def test_unknown_sweep_value_is_named(tmp_path):
    r = _simulate(tmp_path, "-m", "inertia=I1,I7", "wind=loglaw")
    assert r.returncode == 2  # one line naming the job, the group and its options
    assert ("sweep job 1 (inertia=I7 wind=loglaw): inertia = 'I7': unknown; choose one of "
            "['I1', 'I2', 'I3']") in r.stderr and "Traceback" not in r.stderr


def test_unwritable_output_directory_is_one_clear_message(tmp_path):
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    r = subprocess.run([sys.executable, "-c", "from dropjax.apps.simulate import main; main()",
                        "wind=loglaw", f"hydra.run.dir={blocker / 'sub'}"], cwd=tmp_path, env=env,
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2
    assert "hydra.run.dir" in r.stderr and "is not a directory" in r.stderr
    assert "Traceback" not in r.stderr
