"""Wind retrieval from measured sondes: ASPEN reproduced, a known w recovered within its
stated uncertainty, the drag error seen exactly, bad input refused with a reason."""
import json
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from dropjax.configs import compose
from dropjax import fall, io
from dropjax.atmosphere import R_DRY_ASPEN_QC, rho_dry
from dropjax.io.synthetic import synthetic_sonde
from dropjax.io.synthetic import synthetic_fall
from dropjax.retrieve import (RetrievalError, RetrieveSettings, derivative_noise_gain,
                              retrieve_sonde, smooth_and_derivative)

DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "real" / "pydropsonde_example"
ASPEN = fall.DragLaw.paper()


def test_conventional_reproduces_aspen_w_wind_on_real_files():
    files = sorted(DATA.glob("*/*/Level_1/*QC.nc"))
    if not files:
        pytest.skip("shared real data not present")
    worst = 0.0
    for f in files[:8]:
        try:
            ds = io.read_qc(f)
        except io.SondeFileError:
            continue
        r = retrieve_sonde(ds, ASPEN)
        d = r["w_conventional"] - r["w_aspen_file"]
        worst = max(worst, float(np.nanmax(np.abs(d))))
    assert worst < 1e-3


def test_conventional_is_biased_by_exactly_the_drag_error_put_in():
    """Sondes 12 % heavier than the file says fall sqrt(1.12) x faster: ASPEN's w is off by
    -(sqrt(1.12) - 1) V_t(rho_dry) at every sample; the law with cd_scale 1/1.12 removes it."""
    c = 1.12
    noisy = synthetic_fall("drag_scale", {"c": c}, seed=5, z0=6000.0, noise_sd=0.2)
    r = retrieve_sonde(noisy, ASPEN, settings=RetrieveSettings(min_samples=10))
    truth = synthetic_fall("drag_scale", {"c": c}, seed=5, z0=6000.0, noise_sd=0.2)
    w_true = np.interp(r["t"], truth["time"].values,
                       truth["vz"].values + np.sqrt(c) * fall.terminal_speed(
                           0.32, rho_dry(truth["p"].values, truth["T"].values, R_DRY_ASPEN_QC),
                           0.09, 0.61))
    v_aspen = fall.terminal_speed(0.32, rho_dry(r["p"], r["T"], R_DRY_ASPEN_QC), 0.09, 0.61)
    np.testing.assert_allclose(r["w_conventional"] - w_true, -(np.sqrt(c) - 1) * v_aspen,
                               atol=1e-9)
    fixed = retrieve_sonde(noisy, fall.DragLaw.make(1 / c, 0.0, reynolds=True))
    np.testing.assert_allclose(fixed["w_eq19_no_accel"], w_true, atol=1e-9)


def test_a_known_w_is_recovered_within_its_stated_uncertainty():
    """GPS noise of 0.3 m/s on a fall through a known vertical air motion (shared layers plus
    red noise): the 1-sigma band of the retrieved w covers the truth ~68 % of the time, for
    Eq. 19 with and without z'' (whose noise the spline's gain predicts)."""
    st = RetrieveSettings(vz_sigma_ms=0.3, min_samples=10)
    cover = {"eq19_no_accel": [], "eq19": []}
    for seed in range(6):
        kw = dict(seed=seed, z0=8000.0, noise_sd=0.2)
        noisy = synthetic_fall("gps_noise", {"sigma": 0.3}, **kw)
        clean = synthetic_fall(None, **kw)           # the same air motion, without the noise
        r = retrieve_sonde(noisy, ASPEN, settings=st)
        w_true = np.interp(r["t"], clean["time"].values, clean["w_aspen"].values)
        for m in cover:
            ok = np.isfinite(r[f"w_{m}"])
            cover[m].append(np.abs(r[f"w_{m}"] - w_true)[ok] <= r[f"w_sigma_{m}"][ok])
    for m, c in cover.items():
        frac = float(np.mean(np.concatenate(c)))
        assert 0.63 < frac < 0.73, (m, frac)


def test_the_derivative_noise_gain_matches_monte_carlo():
    rng = np.random.default_rng(0)
    t = np.arange(4000) * 0.5
    d = np.concatenate([smooth_and_derivative(t, rng.normal(0, 1, t.size), 5.0)[1][200:-200]
                        for _ in range(5)])
    assert np.std(d) == pytest.approx(derivative_noise_gain(5.0, 0.5), rel=0.05)


def test_a_file_without_fall_model_settings_is_refused_with_the_reason():
    ds = synthetic_fall(None, seed=1, z0=3000.0)
    ds.attrs["mass_kg"] = float("nan")
    with pytest.raises(RetrievalError, match="mass_kg=nan") as err:
        retrieve_sonde(ds, ASPEN)
    assert err.value.code == "no_sonde_params"


def test_a_sonde_with_a_gap_and_a_partial_fall():
    """A 60 s dropout splits the spline (no samples invented in the gap, none lost around it
    but the spline's edges); a partial fall uses only its valid part."""
    ds = synthetic_fall(None, seed=2, z0=5000.0, noise_sd=0.1)
    t = ds["time"].values
    gap = (t > 100) & (t < 160)
    for v in ("vz", "p", "T", "z", "z_geopotential"):
        ds[v].values[gap] = np.nan
    r = retrieve_sonde(ds, ASPEN)
    assert not np.any((r["t"] > 100) & (r["t"] < 160))
    assert np.isfinite(r["w_eq19"][(r["t"] > 170) & (r["t"] < 200)]).all()
    assert np.isfinite(r["w_conventional"]).all()
    ds.attrs.update(partial_fall=1, valid_from_time=200.0)
    r2 = retrieve_sonde(ds, ASPEN)
    assert r2["t"].min() >= 200.0


def _cfg(*overrides):
    return compose("retrieve", overrides)


def test_app_writes_cf_files_bands_and_lists_bad_files(tmp_path):
    from dropjax.apps.retrieve import run

    d = tmp_path / "in"
    d.mkdir()
    for i in range(2):
        io.write_aspen_qc_like(synthetic_fall("drag_scale", {"c": 1.12}, seed=i, z0=3000.0),
                               d / f"D20240813_0{i}0000QC.nc")
    io.write_aspen_qc_like(synthetic_sonde(z0=3000.0), d / "D20240813_050000QC.nc",
                           attrs={"DropSondeMass": ""})
    (d / "D20240813_060000QC.nc").write_bytes(b"junk")
    law = fall.DragLawFile(laws={"RD41": {"cd_scale": 1 / 1.12, "beta": 0.0,
                                          "cov": [[1e-4, 0.0], [0.0, 0.0]]}}).write(
        tmp_path / "drag_law.yaml")
    out = tmp_path / "out"
    rep = run(_cfg(f"data={d}", "drag_law=fitted", f"drag_law.file={law}"), out)
    assert json.loads((out / "retrieve.json").read_text())["bands"] == rep["bands"]
    assert len(rep["sondes"]) == 2 and len(rep["rejected"]) == 2
    assert all(x["reason"] for x in rep["rejected"])
    b = rep["bands"][1]
    assert set(b) >= {"z_bottom_m", "z_top_m", "n_samples", "w_mean_ms", "w_rms_ms",
                      "w_minus_aspen_mean_ms"}
    assert set(b["w_mean_ms"]) == {"conventional", "eq19_no_accel", "eq19"}
    # the fitted law moves w away from ASPEN's by the drag error: +(sqrt(1.12) - 1) V_t
    assert 0.4 < b["w_minus_aspen_mean_ms"]["eq19_no_accel"] < 0.8
    assert abs(b["w_minus_aspen_mean_ms"]["conventional"]) < 1e-3
    ds = xr.open_dataset(Path(rep["sondes"][0]["file"]))
    assert ds["w"].attrs["standard_name"] == "upward_air_velocity"    # eq19
    assert ds["w"].attrs["ancillary_variables"] == "w_sigma"
    assert ds["w_eq19_no_accel"].attrs["ancillary_variables"] == "w_sigma_eq19_no_accel"
    assert ds["height"].attrs["units"] == "m" and ds.attrs["Conventions"] == "CF-1.8"
    assert (out / "figures" / "w_batch_mean.png").stat().st_size > 1000


def test_app_refuses_bad_settings_before_any_work(tmp_path):
    from dropjax.apps.retrieve import run
    from dropjax.simconfig import ConfigError

    with pytest.raises(ConfigError, match=r"derivatives\.period_s = 0\.2"):
        run(_cfg("data=x", "derivatives.period_s=0.2"), tmp_path / "out")
    with pytest.raises(ConfigError, match=r"drag_law\.file"):
        run(_cfg("data=x", "drag_law=fitted"), tmp_path / "out")
    assert not (tmp_path / "out").exists()
