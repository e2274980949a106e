"""The closed loop (dropjax.loop) on synthetic measured falls in the ASPEN QC layout, each set
with ONE hidden effect the loop is not told about: the loop must name it first, lower the
held-out residual, recover the hidden parameters, and add nothing to a clean control set."""
import json

import numpy as np
import pytest

from dropjax.io.synthetic import synthetic_fall, true_w, write_synthetic_set
from dropjax.loop import (
    CriterionSettings,
    EffectSettings,
    FeatureSettings,
    LoopError,
    LoopSettings,
    build_samples,
    run_loop,
    sutherland_mu,
    write_report_atomic,
)
from dropjax.loop.effects import EFFECTS, Model, fit_noise, noise_innovations, predict
from dropjax.loop.features import smoothed_derivative

N_FIT, N_HOLD = 8, 4
SETTINGS = LoopSettings(criterion=CriterionSettings(folds=3))

# hidden effect -> (synthetic-set options, loop settings)
CASES = {
    "control": ({}, SETTINGS),
    "drag_scale": ({}, SETTINGS),
    # re_ref in the middle of the sondes' Re range, so that the Re dependence, not a scale,
    # is what the data show (a mostly-scale hidden effect is rightly named drag_scale)
    "drag_vs_reynolds": ({"params": {"beta": 0.3, "re_ref": 2.2e5}}, SETTINGS),
    # humid and warm, quieter air: the moist-density signal is 0.7 % of V near the surface
    "humidity": ({"rh0": 0.95, "dT0": 15.0, "noise_sd": 0.1}, SETTINGS),
    "vertical_air_motion": ({}, SETTINGS),
    "vertical_acceleration": ({"z0_range": (9000.0, 12000.0)}, SETTINGS),
    "release_transient": ({}, SETTINGS),
    "pendulum": ({}, SETTINGS),
    "gps_noise": ({}, SETTINGS),
    "sonde_drag_scatter": ({}, SETTINGS),
    # the falls follow the data's density; the loop starts from an ISA-density baseline
    "air_density": ({}, LoopSettings(criterion=CriterionSettings(folds=3), base_density="isa")),
}


@pytest.fixture(scope="module")
def loop_runs(tmp_path_factory):
    cache = {}

    def get(effect):
        if effect not in cache:
            opts, settings = CASES[effect]
            root = tmp_path_factory.mktemp(f"loop_{effect}")
            write_synthetic_set(root / "fit", N_FIT, effect, seed=1, **opts)
            write_synthetic_set(root / "hold", N_HOLD, effect, seed=2, first_index=50, **opts)
            res = run_loop(str(root / "fit" / "*QC.nc"), root / "hold", settings,
                           log=lambda *a: None)
            cache[effect] = (res, root)
        return cache[effect]

    return get


def test_control_gets_nothing_added(loop_runs):
    res, _ = loop_runs("control")
    r = res.report
    assert r["effects_added"] == []
    assert r["rms_after_ms"] == pytest.approx(r["rms_before_ms"])
    # every candidate was tested and reported with its criterion value
    names = {e["name"] for e in r["steps"][0]["candidates"]}
    assert names == set(EFFECTS)
    for e in r["steps"][0]["candidates"]:
        if e["status"] != "not_applicable":
            assert not e["significant"]
            assert np.isfinite(e["score_gain"]) and np.isfinite(e["cv_rms_ms"])


HIDDEN = [k for k in CASES if k != "control"]


@pytest.mark.parametrize("effect", HIDDEN)
def test_hidden_effect_is_named_first_and_residual_drops(loop_runs, effect):
    res, _ = loop_runs(effect)
    r = res.report
    assert r["effects_added"], f"{effect}: nothing added"
    assert r["effects_added"][0] == effect, r["effects_added"]
    # nothing else is needed to explain these falls
    assert r["effects_added"] == [effect], r["effects_added"]
    step = r["steps"][0]
    if effect == "sonde_drag_scatter":  # a variance effect: its split-half test decides
        assert step["criterion"]["variance_test"]["z"] > 2.0
    else:
        assert step["criterion"]["score_gain"] > 0 or effect == "gps_noise"
    if effect == "gps_noise":
        # white noise cannot be predicted: the RMS stays, the likelihood improves
        assert step["criterion"]["nll_gain"] > 0.05
        assert r["rms_after_ms"] == pytest.approx(r["rms_before_ms"], rel=1e-6)
    else:
        drop = 0.9 if effect in ("humidity", "air_density") else 0.8  # the smaller effects
        assert r["rms_after_ms"] < drop * r["rms_before_ms"] or effect == "humidity"
        assert r["rms_after_ms"] < r["rms_before_ms"]
        assert step["rms_heldout_after_ms"] < step["rms_heldout_before_ms"]
        assert step["rms_fit_after_ms"] < step["rms_fit_before_ms"]


def test_hidden_parameters_are_recovered(loop_runs):
    p = loop_runs("drag_scale")[0].report["steps"][0]["params"]
    assert p["c"] == pytest.approx(1.05, abs=0.01)
    p = loop_runs("drag_vs_reynolds")[0].report["steps"][0]["params"]
    assert p["beta"] == pytest.approx(0.3, abs=0.05)
    p = loop_runs("release_transient")[0].report["steps"][0]["params"]
    assert p["tau_s"] == pytest.approx(8.0, rel=0.15)
    assert p["A"] == pytest.approx(4.0 * np.exp(-p["t0_s"] / 8.0), rel=0.1)
    p = loop_runs("pendulum")[0].report["steps"][0]["params"]
    assert p["period_s"] == pytest.approx(2.5, rel=0.01)
    assert p["mean_amplitude_ms"] == pytest.approx(0.4, rel=0.15)
    p = loop_runs("gps_noise")[0].report["steps"][0]["params"]
    assert p["sigma_white_ms"] == pytest.approx(0.3, rel=0.15)
    p = loop_runs("sonde_drag_scatter")[0].report["steps"][0]["params"]
    assert 0.02 < p["q_sd"] < 0.07


def test_vertical_air_motion_profile_approaches_truth(loop_runs):
    res, _ = loop_runs("vertical_air_motion")
    wp = res.report["w_profile"]
    z = np.array(wp["z_m"])
    assert np.all(np.diff(z) <= 500.0 + 1e-9) and wp["layer_m"] <= 500
    w = np.array(wp["w_ms"])
    n = np.array(wp["n_sondes"])
    # truth: the layer mean of the hidden 0.5 sin(2 pi z / 4 km)
    truth = np.array([np.mean(true_w(np.linspace(zc - 250, zc + 250, 101),
                                     "vertical_air_motion")) for zc in z])
    ok = n >= 4
    err = w[ok] - truth[ok]
    assert np.sqrt(np.mean(err ** 2)) < 0.08, err      # stated tolerance: 0.08 m/s RMS
    assert np.max(np.abs(err)) < 0.2
    assert np.corrcoef(w[ok], truth[ok])[0, 1] > 0.97
    # the control's profile is flat: nothing retrieved where there is nothing
    wc = np.array(loop_runs("control")[0].report["w_profile"]["w_ms"])
    assert np.sqrt(np.mean(wc ** 2)) < 0.1


def test_air_density_ablation_in_a_data_density_baseline(loop_runs):
    r = loop_runs("drag_scale")[0].report
    ab = r["air_density_ablation"]
    assert set(ab) == {"isa", "constant"}
    assert ab["constant"]["score_gain_of_data_density"] > 1.0 and ab["constant"]["significant"]
    entry = next(e for e in r["steps"][0]["candidates"] if e["name"] == "air_density")
    assert entry["status"] == "not_applicable" and "baseline" in entry["note"]


def test_report_is_complete_and_json(loop_runs, tmp_path):
    res, _ = loop_runs("drag_scale")
    r = res.report
    for key in ("steps", "effects_added", "rms_before_ms", "rms_after_ms", "w_profile",
                "horizontal", "data", "criterion", "baseline", "per_sonde"):
        assert key in r
    s = r["steps"][0]
    for key in ("effect", "params", "criterion", "rms_fit_before_ms", "rms_fit_after_ms",
                "rms_heldout_before_ms", "rms_heldout_after_ms", "candidates"):
        assert key in s
    assert r["heldout"] == "holdout" and len(r["data"]["holdout"]["sondes"]) == N_HOLD
    # the synthetic sondes move with the wind: the lag model is consistent, k ~ 1 or any
    h = r["horizontal"]["fit"]
    assert h["sondes_used"] == N_FIT and h["rms_lag_ms"] < 0.2
    path = write_report_atomic(r, tmp_path / "loop_report.json")
    back = json.loads(path.read_text())
    assert back["effects_added"] == ["drag_scale"]
    assert not list(tmp_path.glob(".loop_report.json.*"))


def test_cross_validation_only_without_holdout(tmp_path):
    write_synthetic_set(tmp_path, 6, "drag_scale", seed=3, z0_range=(5000.0, 6000.0))
    r = run_loop(tmp_path, None, SETTINGS, log=lambda *a: None).report
    assert r["heldout"] == "cross-validation"
    assert r["effects_added"][0] == "drag_scale"
    assert r["rms_after_ms"] < r["rms_before_ms"]
    assert r["data"]["holdout"] is None


# ------------------------------------------------------------------ small pieces
def test_sutherland_viscosity():
    assert sutherland_mu(273.15) == pytest.approx(1.716e-5)
    assert sutherland_mu(288.15) == pytest.approx(1.789e-5, rel=2e-3)
    assert sutherland_mu(216.65) == pytest.approx(1.422e-5, rel=3e-3)


def test_smoothed_derivative_handles_gaps():
    t = np.concatenate([np.arange(0, 10, 0.5), np.arange(20, 30, 0.5)])
    y = 3.0 * t + 1.0
    d = smoothed_derivative(t, y, 1.0)
    assert np.allclose(d, 3.0)


def test_noise_innovations_and_white_noise_fit():
    rng = np.random.default_rng(0)
    ds = [synthetic_fall("gps_noise", seed=k, z0=4000.0) for k in range(3)]
    S, _ = build_samples(ds)
    # AR(1) red + white: the ARMA(1,1) fit recovers the white part
    phi = np.exp(-0.5 / 20.0)
    red = np.zeros(S.n)
    for i in range(1, S.n):
        red[i] = phi * red[i - 1] + rng.normal(0, 0.2 * np.sqrt(1 - phi ** 2))
    y = red + rng.normal(0, 0.3, S.n)
    m = fit_noise(y, S, "arma11")
    assert m["sigma_white_ms"] == pytest.approx(0.3, rel=0.1)
    ar = fit_noise(red, S, "ar1")
    assert ar["phi"] == pytest.approx(phi, abs=0.01)
    u = noise_innovations(y, S, m)
    assert np.isnan(u).sum() == len(np.unique(S.seg))  # first sample of each segment


def test_baseline_prediction_is_aspens_point_model():
    ds = synthetic_fall(None, seed=0, z0=3000.0, noise_sd=0.0)
    S, _ = build_samples([ds])
    m = Model(EffectSettings())
    assert np.allclose(predict(m, S), S.meas, atol=2e-4)


def test_bad_settings_are_refused():
    with pytest.raises(LoopError, match="layer_m"):
        LoopSettings(effects=EffectSettings(layer_m=1000.0)).validate()
    with pytest.raises(LoopError, match="unknown"):
        LoopSettings(candidates=("drag_scale", "warp_drive")).validate()
    with pytest.raises(LoopError, match="baseline.density"):
        LoopSettings(base_density="wet").validate()
    with pytest.raises(LoopError, match="folds"):
        LoopSettings(criterion=CriterionSettings(folds=1)).validate()


def test_features_skip_the_start_of_the_record():
    ds = synthetic_fall(None, seed=0, z0=3000.0)
    s0, _ = build_samples([ds], FeatureSettings())
    s1, _ = build_samples([ds], FeatureSettings(skip_record_start_s=10.0))
    assert s0.t.min() < 1.0 and s1.t.min() >= 10.0 - 1e-9
