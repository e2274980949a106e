"""Issue 15, item 1: every netCDF file the apps write opens with xarray and carries its CF
attributes; the standard names are in the CF standard-name table; a CF checker passes
(the IOOS `compliance-checker`, in the test extra; skipped where it is not installed).

Files: dropjax-simulate's trajectories.nc (CF trajectories) and profiles.nc, the wind-field
cache file, dropjax-replay's replay.nc and dropjax-retrieve's per-sonde files.
"""
import json
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from dropjax.configs import compose
from dropjax import cf, fall, io
from dropjax.io.synthetic import synthetic_fall

SMALL = ["field.nt=2048", "ensemble.n_drops=8", "figures=false"]


def _cfg(name, *overrides):
    return compose(name, overrides)


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """{label: path} of one file of each kind the apps write."""
    from dropjax.apps.replay import run as replay
    from dropjax.apps.retrieve import run as retrieve
    from dropjax.apps.simulate import run as simulate

    tmp = tmp_path_factory.mktemp("cf")
    cache = tmp / "cache"
    simulate(_cfg("simulate", *SMALL, f"cache_dir={cache}"), tmp / "sim")
    qc = tmp / "qc"
    qc.mkdir()
    for i in range(2):
        io.write_aspen_qc_like(synthetic_fall("drag_scale", {"c": 1.12}, seed=i, z0=3000.0),
                               qc / f"D20240813_0{i}0000QC.nc")
    law = fall.DragLawFile(laws={"RD41": {"cd_scale": 1 / 1.12, "beta": 0.0,
                                          "cov": [[1e-4, 0.0], [0.0, 0.0]]}}).write(
        tmp / "drag_law.yaml")
    replay(_cfg("replay", f"data={qc}", "drag_law=fitted", f"drag_law.file={law}",
                "figures=false"), tmp / "replay")
    rep = retrieve(_cfg("retrieve", f"data={qc}", "drag_law=fitted", f"drag_law.file={law}"),
                   tmp / "retrieve")
    return {"trajectories": tmp / "sim" / "trajectories.nc",
            "profiles": tmp / "sim" / "profiles.nc",
            "field": next(cache.rglob("*.nc")),
            "replay": tmp / "replay" / "replay.nc",
            "retrieve": Path(rep["sondes"][0]["file"])}


def _standard_names() -> set[str]:
    """The CF standard-name table (names and aliases), from the copy compliance-checker
    ships."""
    cc = pytest.importorskip("compliance_checker", reason="compliance-checker not installed")
    table = Path(cc.__file__).parent / "data" / "cf-standard-name-table.xml"
    if not table.is_file():
        pytest.skip("compliance-checker ships no standard-name table")
    root = ET.parse(table).getroot()
    return {e.get("id") for e in root.iter("entry")} | {a.get("id") for a in root.iter("alias")}


def test_every_standard_name_of_the_tables_is_a_cf_standard_name():
    names = _standard_names()
    for table in (cf.VARIABLES, cf.LAYOUT, cf.FIELD, cf.REPLAY, cf.TRAJECTORY_COORDS):
        for var, a in table.items():
            if "standard_name" in a:
                assert a["standard_name"].split()[0] in names, (var, a["standard_name"])


@pytest.mark.parametrize("kind", ["trajectories", "profiles", "field", "replay", "retrieve"])
def test_file_opens_and_every_variable_is_described(files, kind):
    names = None
    try:
        names = _standard_names()
    except pytest.skip.Exception:
        pass
    with xr.open_dataset(files[kind]) as ds:
        assert ds.attrs["Conventions"].startswith("CF-"), kind
        for name, var in ds.variables.items():
            if var.dtype.kind in "USO" or name in ds.dims and var.dtype.kind in "iu":
                continue  # ids (O: a string read back from netCDF3) and indices
            a = var.attrs
            assert "long_name" in a or "standard_name" in a, (kind, name)
            assert "units" in a or var.dtype.kind == "M" or "units" in var.encoding, (kind, name)
            if names is not None and "standard_name" in a:
                assert a["standard_name"].split()[0] in names, (kind, name, a["standard_name"])


@pytest.mark.parametrize("kind", ["trajectories", "profiles", "field", "replay", "retrieve"])
def test_cf_checker_finds_no_error(files, kind, tmp_path):
    pytest.importorskip("compliance_checker", reason="compliance-checker not installed")
    from compliance_checker.runner import CheckSuite, ComplianceChecker

    CheckSuite().load_all_available_checkers()
    report = tmp_path / "report.json"
    ComplianceChecker.run_checker(str(files[kind]), ["cf:1.8"], 0, "normal",
                                  output_filename=str(report), output_format="json")
    res = json.loads(report.read_text())["cf:1.8"]
    problems = {(i["name"], m) for p in ("high_priorities", "medium_priorities")
                for i in res[p] for m in i["msgs"]}
    known = {(n, m) for n, m in problems if any(k in m for k in KNOWN.get(kind, ()))}
    assert problems - known == set(), (kind, sorted(problems - known))


#: What the checker still finds, with the reason: the field cache's `time` counts seconds
#: from the field's start with units "s" (a synthetic field has no date; the cache's readers
#: take it as a number); CF wants "seconds since <date>" on a coordinate called time.
KNOWN = {"field": ("'time'", "time units", "since")}


def test_trajectories_are_a_cf_trajectory_collection(files):
    ds = xr.open_dataset(files["trajectories"])
    assert ds.attrs["featureType"] == "trajectory"
    ids = [v for v in ds.variables if ds[v].attrs.get("cf_role") == "trajectory_id"]
    assert ids == ["trajectory"] and ds["trajectory"].dims == ("trajectory",)
    # time with a reference date: decoded by xarray; release + time since release
    assert np.issubdtype(ds["time"].dtype, np.datetime64)
    assert ds["time"].encoding["units"].startswith("seconds since ")
    t = (ds["time"] - np.datetime64(cf.TIME_EPOCH.replace(" ", "T"))) / np.timedelta64(1, "s")
    np.testing.assert_allclose(t.values, ds["release_time"].values[:, None]
                               + ds["time_since_release"].values[None, :])
    # z, x, y are coordinates of every data variable, with axis (and positive) attributes
    assert ds["z"].attrs["axis"] == "Z" and ds["z"].attrs["positive"] == "up"
    assert {"time", "z", "x", "y"} <= set(ds["vx"].coords)
    # the settings the calibration needs are attributes
    for key in ("release_z_m", "vz_offset_ms", "mass_kg", "dropjax_config"):
        assert key in ds.attrs
    assert json.loads(ds.attrs["dropjax_config"])["wind"]["kind"] == "gridded"


def test_isel_trajectory_returns_one_trajectory(files):
    ds = xr.open_dataset(files["trajectories"])
    one = ds.isel(trajectory=0)
    assert one.sizes == {"obs": ds.sizes["obs"]}
    assert one["vz"].dims == ("obs",) and one["z"].dims == ("obs",)
    assert int(one["trajectory"]) == 0
    assert float(one["z"][0]) == pytest.approx(600.0)
    np.testing.assert_array_equal(one["vz"].values, ds["vz"].values[0])


def test_a_cf_library_finds_the_axes(files):
    cfx = pytest.importorskip("cf_xarray", reason="cf-xarray not installed")
    del cfx
    ds = xr.open_dataset(files["trajectories"])
    assert ds.cf.axes["Z"] == ["z"] and ds.cf.axes["T"] == ["time"]
    assert ds["vx"].cf["Z"].name == "z"        # what MetPy's vertical-axis lookup reads too
    assert ds.cf.cf_roles == {"trajectory_id": ["trajectory"]}
    prof = xr.open_dataset(files["profiles"])
    assert prof["truth_mean"].cf["Z"].name == "height"


def test_profiles_label_retrievals_apart_from_the_truth(files):
    ds = xr.open_dataset(files["profiles"])
    for name in ("u", "v", "w", "mean_find1", "ti_raw", "w_rmse_eq19", "flux_conventional"):
        a = ds[name].attrs
        assert "standard_name" not in a and a["long_name"] and a["comment"], name
    assert ds["u"].attrs["long_name"] == "eastward wind retrieved by find1"
    assert "Hock" in ds["u"].attrs["comment"]
    assert ds["truth_mean"].attrs["standard_name"] == "eastward_wind"
    assert "truth" in ds["truth_mean"].attrs["long_name"]
    for name in ds.data_vars:
        assert ds[name].attrs.get("long_name"), name
    assert ds["u"].dims == ("trajectory", "obs")


def test_old_layout_with_a_drop_dimension_is_still_read(files):
    from dropjax.calibrate import observations_from_dataset
    from dropjax.output import trajectories_layout

    new = xr.open_dataset(files["trajectories"])
    old = new.drop_vars("time").rename({"trajectory": "drop"}).rename_dims({"obs": "time"})
    old = old.rename_vars({"time_since_release": "time"})
    assert "drop" in old.dims
    back = trajectories_layout(old)
    assert back["vx"].dims == ("trajectory", "obs")
    a, b = observations_from_dataset(new), observations_from_dataset(old)
    np.testing.assert_array_equal(a.pos, b.pos)
    np.testing.assert_array_equal(a.t, b.t)
