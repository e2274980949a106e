"""Issue 23: dropjax-retrieve in the community's layout: a real pydropsonde Level 2 file read
through the app, the per-sonde files and gridded.nc with pydropsonde's names and CF
attributes, the independent checks in retrieve.json, one sonde counted once with kind=both."""
import json
from pathlib import Path

import numpy as np
import pytest
import xarray as xr
from dropjax.configs import compose

from dropjax import fall, io

DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "real" / "pydropsonde_example"
RD41 = "sonde_params={mass_kg: 0.32, chute_area_m2: 0.09, drag_coef: 0.61}"
L2_NAMES = ("u", "v", "ta", "p", "rh", "lat", "lon", "alt", "gpsalt", "time", "sonde_id")


def _need_data():
    if not DATA.exists():
        pytest.skip("shared real data not present")


@pytest.fixture(scope="module")
def l2_run(tmp_path_factory):
    """The HALO 2020-01-19 sonde from its pydropsonde Level 2 file and from its ASPEN QC file."""
    _need_data()
    from dropjax.apps.retrieve import run

    tmp = tmp_path_factory.mktemp("l2")
    l2 = DATA / "HALO" / "20200119" / "Level_2"    # a folder: its names need no quoting
    qc = sorted(DATA.glob("HALO/20200119/Level_1/*QC.nc"))[0]
    rep_l2 = run(compose("retrieve", [f"data={l2}", "kind=level2", RD41, "figures=false"]),
                 tmp / "l2")
    rep_qc = run(compose("retrieve", [f"data={qc}", "figures=false", "checks.fall_time=none"]),
                 tmp / "qc")
    return rep_l2, rep_qc, tmp


def test_a_real_level2_file_gives_the_w_of_its_qc_file(l2_run):
    """pydropsonde drops dz and w: from its p and T the hydrostatic fall speed
    -(R T_v / g) d ln p / dt is ASPEN's dz again, so the band means of w agree with those
    from the QC file to a few mm/s."""
    rep_l2, rep_qc, _ = l2_run
    s = rep_l2["sondes"][0]
    assert s["file_kind"] == "pydropsonde_l2" and s["fall_source"] == "hydrostatic"
    for b2, bq in zip(rep_l2["bands"], rep_qc["bands"]):
        assert b2["z_bottom_m"] == bq["z_bottom_m"]
        for m in ("conventional", "eq19"):
            assert b2["w_mean_ms"][m] == pytest.approx(bq["w_mean_ms"][m], abs=0.02), (b2, m)


def test_checks_and_uncertainty_parts_in_retrieve_json(l2_run):
    _, _, tmp = l2_run
    saved = json.loads((tmp / "l2" / "retrieve.json").read_text())
    for key in ("checks", "checks_aspen"):
        assert {"surface_w_z_rms", "w_trend_ms_per_km", "w_trend_sigma_ms_per_km"} <= set(
            saved[key])
        c = saved["sondes"][0][key]
        assert set(c) == {"surface_w_ms", "surface_w_sigma_ms", "fall_time_err_pct",
                          "fall_time_err_sigma_pct"}
        assert all(v is not None for v in c.values())   # it reached the sea
    # ASPEN's constant CD is slow for an RD41: its fall lasts longer than the sonde's
    assert saved["sondes"][0]["checks_aspen"]["fall_time_err_pct"] > 0
    assert saved["fall_time_method"] == "quadrature"
    assert saved["drag_law"].startswith("aspen") and saved["fall_source"] == "hydrostatic"
    assert set(saved["uncertainty"]["correlation"]) == {"noise", "law", "scatter", "density"}
    b = saved["bands"][0]["w_batch_mean_sigma_ms"]["eq19"]
    assert b["total"] == pytest.approx(np.sqrt(sum(b[k] ** 2 for k in
                                                   ("noise", "law", "scatter", "density"))))


def test_per_sonde_file_has_pydropsonde_names_and_asp_en_w_beside_the_corrected(l2_run):
    rep, _, _ = l2_run
    with xr.open_dataset(rep["sondes"][0]["file"]) as ds:
        for v in L2_NAMES:
            assert v in ds.variables, v
        assert ds["ta"].attrs["standard_name"] == "air_temperature"
        assert ds["p"].attrs["units"] == "Pa"
        assert np.issubdtype(ds["time"].dtype, np.datetime64)
        assert ds["sonde_id"].attrs["cf_role"] == "trajectory_id"
        assert ds["w"].attrs["ancillary_variables"] == "w_sigma"
        assert ds["w_aspen"].attrs["ancillary_variables"] == "w_aspen_sigma"
        np.testing.assert_allclose(ds["w_sigma"] ** 2, sum(
            ds[f"w_sigma_{k}"] ** 2 for k in ("noise", "law", "scatter", "density")))
        assert "aspen" in ds.attrs["drag_law"] and ds.attrs["fall_source"] == "hydrostatic"


def test_gridded_file_is_pydropsonde_level3_like_and_cf(l2_run):
    rep, _, tmp = l2_run
    path = tmp / "l2" / "gridded.nc"
    with xr.open_dataset(path) as ds:
        assert ds["w"].dims == ("sonde_id", "altitude")
        assert np.allclose(np.diff(ds["altitude"].values), 10.0)
        assert ds.sizes["sonde_id"] == len(rep["sondes"])
        for name, var in ds.variables.items():
            if var.dtype.kind in "OUS":
                continue
            assert "standard_name" in var.attrs or "long_name" in var.attrs, name
            assert "units" in var.attrs or np.issubdtype(var.dtype, np.datetime64), name
        # the gridded w is the sonde's w at those heights
        r = rep["sondes"][0]
        assert np.isfinite(ds["w"].values).sum() > 0.8 * (r["z_top_m"] - r["z_bottom_m"]) / 10
        import cf_xarray  # noqa: F401

        assert ds.cf["altitude"].name == "altitude"
    pytest.importorskip("compliance_checker")
    from compliance_checker.runner import CheckSuite, ComplianceChecker

    CheckSuite().load_all_available_checkers()
    out = tmp / "cf.json"
    ComplianceChecker.run_checker(str(path), ["cf:1.8"], 0, "normal", output_filename=str(out),
                                  output_format="json")
    res = json.loads(out.read_text())["cf:1.8"]
    problems = [(i["name"], m) for p in ("high_priorities", "medium_priorities")
                for i in res[p] for m in i["msgs"]]
    assert problems == [], problems


def test_kind_both_counts_one_sonde_once(tmp_path):
    """A folder with the QC and the D file of one sonde: one sonde, the QC file used, the
    choice reported."""
    _need_data()
    from dropjax.apps.retrieve import run

    folder = DATA / "HALO" / "20200119"
    rep = run(compose("retrieve", [f"data={folder}", "kind=both", RD41, "figures=false",
                                   "checks.fall_time=none"]), tmp_path / "out")
    assert len(rep["sondes"]) == 1
    assert rep["sondes"][0]["file_kind"] == "aspen_qc"
    (d,) = rep["duplicates"]
    assert d["used"].endswith("QC.nc") and Path(d["dropped"][0]).name.startswith("D20200119")


def test_level2_reader_refuses_a_qc_file_with_the_reason():
    _need_data()
    qc = sorted(DATA.glob("HALO/20200119/Level_1/*QC.nc"))[0]
    with pytest.raises(io.SondeFileError, match="not a pydropsonde Level 2 file"):
        from dropjax.io.pydropsonde_l2 import read_level2

        read_level2(qc)


def test_aspen_law_uses_each_files_drag_coef(tmp_path):
    """drag_law=aspen is each file's own CD: a file saying CD 0.70 gets 0.70, and the
    conventional w reproduces ASPEN's w_wind computed with it."""
    from dropjax.io.synthetic import synthetic_fall

    ds = synthetic_fall(None, seed=4, z0=3000.0, drag_coef=0.70)
    from dropjax.retrieve import RetrieveSettings, retrieve_sonde

    r = retrieve_sonde(ds, fall.DragLaw.paper(), settings=RetrieveSettings(min_samples=10))
    assert r["info"]["drag_coef"] == 0.70
    np.testing.assert_allclose(r["w_conventional"], r["w_aspen_file"], atol=1e-9)


@pytest.mark.slow   # the replay's compile: ~10-20 s on the shared machine
def test_the_app_reports_the_fall_time_closure_of_a_level2_sonde(tmp_path):
    """ASPEN's constant CD is slow for an RD41 (its fall lasts longer than the sonde's), the
    Level 2 file's fall speed (from its pressure) flown by the replay."""
    _need_data()
    from dropjax.apps.retrieve import run

    rep = run(compose("retrieve", [f"data={DATA / 'HALO' / '20200119' / 'Level_2'}",
                                   "kind=level2", RD41, "figures=false",
                                   "checks.fall_time=replay"]), tmp_path / "out")
    c = rep["sondes"][0]["checks_aspen"]
    assert c["fall_time_err_pct"] > 0 and c["fall_time_err_sigma_pct"] > 0
