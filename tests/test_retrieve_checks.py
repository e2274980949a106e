"""Issue 23: the independent checks of a retrieval (fall-time closure, surface w, height
trend) against what a known drag error must give, and the fall-speed source."""
from pathlib import Path

import numpy as np
import pytest

from dropjax import fall, io
from dropjax.io.synthetic import synthetic_fall
from dropjax.retrieve import RetrieveSettings, retrieve_sonde
from dropjax.retrieve import checks as chk
from dropjax.sounding import FallSettings

DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "real" / "pydropsonde_example"
C = 1.10     # the sondes are 10 % heavier than their files say: they fall sqrt(1.1) x faster
ST = RetrieveSettings(min_samples=10, p_sigma_pa=0.0, t_sigma_k=0.0)


@pytest.fixture(scope="module")
def heavy():
    """Three still-air sondes (no air motion, no noise) 10 % heavier than their files."""
    return [synthetic_fall("drag_scale", {"c": C}, seed=s, z0=3000.0 + 500 * s, noise_sd=0.0)
            for s in range(3)]


def test_fall_time_quadrature_sees_the_drag_error_and_vanishes_for_the_right_law(heavy):
    """ASPEN's law makes them fall sqrt(1.1) x slower than they do: its fall time is
    100 (sqrt(1.1) - 1) = +4.88 % too long; the law with cd_scale 1/1.1 closes to 0. The
    generator steps z explicitly (z_i+1 = z_i + dt vz_i, the left point), the quadrature takes
    the trapezoid: they differ by at most 100 x 1/2 max|dz| max|d ln V / dz| per cent."""
    right = fall.DragLaw.make(1 / C, 0.0, reynolds=True)
    for d in heavy:
        ra = retrieve_sonde(d, fall.DragLaw.paper(), None, ST)
        a = chk.fall_time_quadrature(ra, "conventional")
        r = chk.fall_time_quadrature(retrieve_sonde(d, right, None, ST), "eq19_no_accel")
        lnv = np.log(ra["w_conventional"] - ra["vz"])
        dz = np.abs(np.diff(ra["z"]))
        bound = 100 * 0.5 * dz.max() * np.max(np.abs(np.diff(lnv)) / dz) * np.sqrt(C)
        assert bound < 0.05
        assert a == pytest.approx(100 * (np.sqrt(C) - 1), abs=bound)
        assert r == pytest.approx(0.0, abs=bound)


@pytest.mark.slow   # the replay's compile: ~10 s on the shared machine
def test_fall_time_closure_sees_the_drag_error_and_vanishes_for_the_right_law(heavy):
    """The same flown by the replay's RK4 from release at the measured speed (0.1 point for
    the release transient): the quadrature's terminal-speed fall is the replay's."""
    fs = FallSettings(min_samples=10)
    ft = chk.fall_times(heavy, {"right": fall.DragLaw.make(1 / C, 0.0, reynolds=False),
                                "aspen": None}, fs)
    aspen = np.array(list(ft["aspen"].values()))
    right = np.array(list(ft["right"].values()))
    assert aspen.size == 3
    np.testing.assert_allclose(aspen, 100 * (np.sqrt(C) - 1), atol=0.1)
    np.testing.assert_allclose(right, 0.0, atol=0.1)


def test_fall_time_sigma_is_half_the_log_cd_scatter(heavy):
    """V ~ CD^(-1/2) without a Re effect, so a log-CD error of SD s gives a fall time error of
    SD s / 2 whatever the profile: 100 x 0.064 / 2 = 3.2 %."""
    r = retrieve_sonde(heavy[0], fall.DragLaw.paper(), None, ST, scatter_sd_log_cd=0.064)
    assert chk.fall_time_sigma_pct(r, "conventional") == pytest.approx(3.2, rel=1e-9)
    assert chk.fall_time_sigma_pct(r, "eq19_no_accel") == pytest.approx(3.2, rel=1e-6)


def test_surface_w_and_trend_of_a_wrong_and_a_right_law(heavy):
    """Still air: under ASPEN's law the surface w is -(sqrt(1.1) - 1) V_t near the sea and w
    falls with height (V_t grows with height), beyond 3 sigma of the trend; under the right
    law both vanish."""
    right = fall.DragLaw.make(1 / C, 0.0, reynolds=True)
    for law, wrong in ((fall.DragLaw.paper(), True), (right, False)):
        rows = [retrieve_sonde(d, law, None, ST, scatter_sd_log_cd=0.01) for d in heavy]
        per = []
        for r in rows:
            sw, ss = chk.surface_w(r, "eq19_no_accel")
            low = r["z"] < chk.SURFACE_LAYER_M
            v_file = r["w_eq19_no_accel"][low] - r["vz"][low]
            expect = -(np.sqrt(C) - 1) * np.mean(v_file) if wrong else 0.0
            assert sw == pytest.approx(expect, abs=1e-6)
            per.append({"surface_w_ms": sw, "surface_w_sigma_ms": ss,
                        "fall_time_err_pct": None, "fall_time_err_sigma_pct": None})
        b = chk.batch_checks(rows, "eq19_no_accel", per)
        if wrong:
            assert b["w_trend_ms_per_km"] < -3 * b["w_trend_sigma_ms_per_km"]
        else:
            assert abs(b["w_trend_ms_per_km"]) < 1e-6
            assert b["surface_w_z_rms"] < 1e-4


def test_a_sonde_that_did_not_reach_the_sea_has_no_surface_check(heavy):
    ds = heavy[0]
    ds = ds.where(ds["z"] > 800.0, drop=True)
    r = retrieve_sonde(ds, fall.DragLaw.paper(), None, ST)
    assert chk.surface_w(r, "eq19") == (None, None)


def test_gps_fall_source_gives_a_more_negative_w_on_real_qc_files():
    """ASPEN's dz follows the hydrostatic alt (fall_source=hydrostatic reproduces it); the GPS
    altitude's rate is faster down by a few cm/s on the EUREC4A files (issue 23: ~0.07)."""
    files = sorted(DATA.glob("HALO/2020*/Level_1/*QC.nc"))
    if not files:
        pytest.skip("shared real data not present")
    ds = io.read_qc(files[0])
    law = fall.DragLaw.paper()
    hyd = retrieve_sonde(ds, law, settings=RetrieveSettings(fall_source="hydrostatic"))
    gps = retrieve_sonde(ds, law, settings=RetrieveSettings(fall_source="gps"))
    np.testing.assert_allclose(hyd["vz"], ds["vz"].values[np.isin(ds["time"].values,
                                                                    hyd["t"])])
    d = np.nanmean(np.interp(hyd["t"], gps["t"], gps["w_conventional"])
                   - hyd["w_conventional"])
    assert -0.12 < d < -0.02, d
    assert gps["info"]["fall_source"] == "gps"


def test_the_new_settings_are_checked_before_any_work(tmp_path):
    """auto or a number >= 0; a choice among the named ones; nothing written."""
    from dropjax.apps.retrieve import run
    from dropjax.configs import compose
    from dropjax.simconfig import ConfigError

    for bad, msg in (("noise.vz_sigma_ms=fast", r"noise\.vz_sigma_ms = 'fast'"),
                     ("uncertainty.scatter_sd_log_cd=-0.1",
                      r"uncertainty\.scatter_sd_log_cd = -0\.1: must be >= 0"),
                     ("fall_source=radar", r"fall_source = 'radar': unknown"),
                     ("checks.fall_time=yes", r"checks\.fall_time = 'yes': unknown"),
                     ("prefer=d", r"prefer = 'd': unknown")):
        with pytest.raises(ConfigError, match=msg):
            run(compose("retrieve", ["data=x", bad]), tmp_path / "out")
    assert not (tmp_path / "out").exists()
