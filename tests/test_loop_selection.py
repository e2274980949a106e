"""The loop names the simplest true effect on synthetic batches with known effects
(``dropjax.loop.scenarios``): each effect alone when it is the only one, the right pair when two
are present, sonde types kept and told apart, and the final model written as a drag law that
the fall module, the replay and the retrieval load."""
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from dropjax import fall
from dropjax.loop import CriterionSettings, EffectSettings, LoopSettings, run_loop
from dropjax.loop.effects import split_half_variance
from dropjax.loop.scenarios import SCENARIOS, recovered, write_scenario

SETTINGS = LoopSettings(criterion=CriterionSettings(folds=3))


@pytest.fixture(scope="module")
def scenario_runs(tmp_path_factory):
    cache = {}

    def get(name, settings=SETTINGS, edit=None):
        key = (name, settings, edit)
        if key not in cache:
            fit, hold = write_scenario(name, tmp_path_factory.mktemp(name), seed=1)
            if edit is not None:
                edit(fit)
            cache[key] = run_loop(str(fit / "*QC.nc"), hold, settings, log=lambda *a: None)
        return cache[key]

    return get


@pytest.mark.parametrize("name", [pytest.param(n, marks=pytest.mark.slow) if n.endswith("_24")
                                  else n for n in SCENARIOS])   # 24-sonde batches: slow
def test_scenario_effects_are_named(scenario_runs, name):
    sc = SCENARIOS[name]
    res = scenario_runs(name)
    added, final = res.report["effects_added"], res.report["final_effects"]
    assert set(sc.expected) <= set(final) <= set(sc.expected) | set(sc.allowed), (name, final)
    assert not set(sc.forbidden) & set(final)
    if added:  # the held-out residual with the final model is lower
        assert res.report["rms_after_ms"] < 0.8 * res.report["rms_before_ms"]


def test_w_layers_profile_is_within_0p3(scenario_runs):
    rec = recovered("vertical_air_motion", scenario_runs("vertical_air_motion"))
    assert rec["w_max_abs_err_ms"] < 0.3


def test_a_reynolds_law_and_w_layers_are_both_named_and_split(scenario_runs):
    """Issue 22: two mechanisms at once (mixed RD41 + mini batch): the law and the w layers
    both in the final model; the law's beta within 2 SE of the truth."""
    res = scenario_runs("reynolds_plus_w")
    assert {"drag_vs_reynolds", "vertical_air_motion"} <= set(res.report["final_effects"])
    law = res.drag_law.entry("RD41")
    assert abs(law["beta"] - 0.3) < 2 * law["se_beta"] + 0.02
    assert recovered("reynolds_plus_w", res)["w_max_abs_err_ms"] < 0.35


def test_w_layers_aloft_beside_a_reynolds_law_the_law_within_2se_and_w_within_0p2(
        scenario_runs):
    """Issue 22, with air motion a meteorologist expects (none near the sea surface): both
    named; cd_scale and beta within 2 SE of the truth; the w profile within 0.2 m/s wherever
    its stated 2 SE allow it; and the verdict does not say the split leans on the prior."""
    res = scenario_runs("reynolds_plus_w_aloft")
    assert {"drag_vs_reynolds", "vertical_air_motion"} <= set(res.report["final_effects"])
    rec = recovered("reynolds_plus_w_aloft", res)
    assert abs(rec["law_z"]) < 2.0
    law = res.drag_law.entry("RD41")
    assert abs(law["beta"] - 0.3) < 2 * law["se_beta"]
    assert rec["w_max_abs_err_tight_ms"] < 0.2
    assert not res.report["verdict"]["split_leans_on_prior"]


def test_w_rising_steeply_from_the_sea_surface_is_said_to_lean_on_the_prior(scenario_runs):
    """The sinusoidal w layers reach 0.45 m/s at 750 m, ~3 SD of the surface prior: the
    drag / w split there is the prior's (docs/loop.md 7.5e), and the verdict says so."""
    v = scenario_runs("reynolds_plus_w").report["verdict"]
    assert v["split_leans_on_prior"]
    assert "told apart by the prior alone" in v["statement"]
    assert not scenario_runs("vertical_air_motion").report["verdict"]["split_leans_on_prior"]


def test_a_drag_offset_in_one_flight_is_a_group_effect(scenario_runs):
    """Issue 22: one of two flights 8 % heavier: the group effect, named by the files'
    Flight attribute, with its factor within 2 SE (+1 %) of the truth; no w layers."""
    res = scenario_runs("flight_offset")
    fm = res.report["final_model"]["effects"]
    assert "drag_scale_by_group" in fm and "vertical_air_motion" not in fm
    groups = res.drag_law.model["groups"]
    assert groups["group_by"] == "flight" and set(groups["groups"]) == {"F1", "F2"}
    f1, f2 = (groups["groups"][g]["cd_factor_vs_reference"] for g in ("F1", "F2"))
    se = groups["groups"]["F2" if groups["reference"] == "F1" else "F1"]["se_cd_factor"]
    assert abs(f2 / f1 - 1 / 1.08) < 2 * se + 0.01


def test_a_drag_error_in_a_mixed_batch_is_not_taken_for_air_motion(scenario_runs):
    res = scenario_runs("mixed_drag_no_w")
    assert "vertical_air_motion" not in res.report["final_effects"]
    assert recovered("mixed_drag_no_w", res)["w_max_abs_ms"] < 0.2


def test_a_shared_offset_is_one_scale_with_no_scatter(scenario_runs):
    res = scenario_runs("heavier_12pct")
    step = res.report["steps"][-1]  # the step that stopped: scatter was tested and refused
    scat = next(c for c in step["candidates"] if c["name"] == "sonde_drag_scatter")
    assert scat["status"] == "not_significant" and scat["variance_test"]["z"] < 2.0
    law = res.drag_law.entry("RD41")
    # the law is the truth (1 / 1.12 on CD) within 3 of its own standard errors
    assert abs(law["cd_scale"] - 1 / 1.12) < 3 * law["se_cd_scale"]
    assert law["beta"] == 0.0


def test_pair_scale_then_scatter_in_that_order(scenario_runs):
    res = scenario_runs("heavier_plus_scatter")
    assert res.report["effects_added"] == ["drag_scale", "sonde_drag_scatter"]
    q = res.report["final_model"]["effects"]["sonde_drag_scatter"]
    assert q["q_population"] == 1.0 and 0.015 < q["q_sd"] < 0.04  # truth 0.025
    assert res.drag_law.entry("RD41")["cd_scale"] == pytest.approx(1 / 1.12, rel=0.02)
    # the shared model alone predicts held-out sondes worse than with their own factors
    r = res.report
    assert r["rms_after_ms"] < r["rms_after_shared_only_ms"] < r["rms_before_ms"]


def test_mixed_batch_gives_a_law_per_type(scenario_runs):
    res = scenario_runs("mixed_type_scale")
    assert res.report["data"]["fit"]["types"] == {"RD41": 6, "mini": 6}
    laws = res.drag_law
    assert laws.entry("RD41")["cd_scale"] == pytest.approx(1.0, abs=0.02)
    mini = laws.entry("mini")
    assert abs(mini["cd_scale"] - 1 / 1.15) < max(3 * mini["se_cd_scale"], 0.01)


def test_mixed_reynolds_is_not_w_layers(scenario_runs):
    res = scenario_runs("mixed_reynolds")
    law = res.drag_law
    # one law for both types (no type effect), beta recovered
    assert law.entry("RD41")["beta"] == law.entry("mini")["beta"]
    assert abs(law.entry("RD41")["beta"] - 0.3) < max(3 * law.entry("RD41")["se_beta"], 0.05)


def test_drag_law_file_round_trip_and_the_fall_module_reads_it(scenario_runs, tmp_path):
    res = scenario_runs("drag_vs_reynolds")
    path = res.drag_law.write(tmp_path / "drag_law.yaml")
    back = fall.DragLawFile.read(path)
    assert back.laws["RD41"]["cd_scale"] == pytest.approx(res.drag_law.laws["RD41"]["cd_scale"])
    assert back.model["effects"] == ["drag_vs_reynolds"]
    assert len(back.model["w_profile"]["z_m"]) == len(back.model["w_profile"]["se_ms"])
    cov = back.covariance("RD41")
    assert np.all(np.linalg.eigvalsh(cov) >= -1e-15) and cov[1, 1] > 0
    # the law the file gives is the loop's fall speed: dropjax.fall at the loop's samples
    S = res.fit_samples
    law = back.law("RD41")
    v_file = np.asarray(fall.fall_speed(S.mass, S.rho_dry, S.area, S.cd, S.mu, law))
    from dropjax.loop.effects import predict
    assert np.allclose(v_file, predict(res.model, S), rtol=1e-9)


def test_heldout_bands_report_shared_only_and_per_sonde(scenario_runs):
    rows = scenario_runs("sonde_drag_scatter").report["heldout_by_band"]
    assert rows and all(r["band_km"][1] - r["band_km"][0] == 2.0 for r in rows)
    n = sum(r["n"] for r in rows)
    rms2 = {k: sum(r["n"] * r[f"{k}_rms_ms"] ** 2 for r in rows) / n
            for k in ("before", "shared_only", "with_per_sonde_terms")}
    # scatter is per sonde: the shared model cannot predict it, the per-sonde terms can
    assert rms2["with_per_sonde_terms"] < 0.5 * rms2["shared_only"]
    assert rms2["shared_only"] == pytest.approx(rms2["before"], rel=0.05)


def test_split_half_test_is_calibrated_under_the_null():
    """No per-sonde variance: the halves are independent and z is N(0, 1) (Fisher); the
    false-positive rate at z > 2 is the normal tail, 2.3 %."""
    rng = np.random.default_rng(0)
    z = np.array([split_half_variance(rng.normal(0.05, 0.01, 12),
                                      rng.normal(-0.02, 0.03, 12))["z"] for _ in range(4000)])
    assert abs(z.mean()) < 0.06 and abs(z.std() - 1.0) < 0.06
    assert abs(np.mean(z > 2.0) - 0.0228) < 0.01
    # with a true between-sonde SD of 0.02 over noise 0.01 per half: tau^2 recovered
    u = rng.normal(0.0, 0.02, (4000, 12))
    est = [split_half_variance(u[k] + rng.normal(0, 0.01, 12),
                               u[k] + rng.normal(0, 0.01, 12))["tau2"] for k in range(4000)]
    assert np.mean(est) == pytest.approx(0.02 ** 2, rel=0.05)


def _add_gps_spikes(folder):
    """5 % of each file's samples 3 m/s faster (one-sided GPS spikes the reader keeps)."""
    rng = np.random.default_rng(0)
    for p in sorted(folder.glob("*QC.nc")):
        with xr.open_dataset(p, mask_and_scale=False, decode_times=False) as ds:
            ds = ds.load()
        dz = ds["dz"].values
        ok = np.flatnonzero(dz > -900)
        k = rng.choice(ok, size=ok.size // 20, replace=False)
        dz[k] -= 3.0
        ds["dz"].values[:] = dz
        ds.to_netcdf(p)


def test_huber_loss_resists_gps_spikes(scenario_runs):
    clean = scenario_runs("heavier_12pct").drag_law.entry("RD41")["cd_scale"]
    l2 = scenario_runs("heavier_12pct", edit=_add_gps_spikes).drag_law.entry("RD41")["cd_scale"]
    huber_settings = LoopSettings(criterion=CriterionSettings(folds=3),
                                  effects=EffectSettings(loss="huber"))
    hub = scenario_runs("heavier_12pct", huber_settings,
                        edit=_add_gps_spikes).drag_law.entry("RD41")["cd_scale"]
    assert abs(l2 - clean) > 0.015        # least squares is pulled by the spikes
    assert abs(hub - clean) < 0.005       # Huber's estimate stays with the clean fit


def test_the_loops_law_flies_in_the_replay_and_the_simulator(scenario_runs, tmp_path):
    """drag_law.yaml of a mixed batch: the replay flies each held-out sonde with its own type's
    law (better than ASPEN's), and a simulation of a mini sonde picks the mini law."""
    from dropjax import io
    from dropjax.replay import build_batch, compare, fly
    from dropjax.simconfig import build_simulation

    res = scenario_runs("mixed_type_scale")
    path = res.drag_law.write(tmp_path / "drag_law.yaml")
    law = fall.DragLawFile.read(path)
    hold = {Path(i.source_file).parent for i in res.holdout_samples.sondes}
    ds = io.read_batch(hold.pop(), mixed="keep").sondes
    assert {d.attrs["sonde_type"] for d in ds} == {"RD41", "mini"}
    b = build_batch(ds)
    fitted = compare(b, fly(b, law))["summary"]
    aspen = compare(b, fly(b))["summary"]
    assert fitted["vz_rms_ms"] < 0.6 * aspen["vz_rms_ms"]
    assert abs(fitted["vz_mean_residual_ms"]) < 0.1
    sim = build_simulation({"model": {"name": "point"}, "sonde": {"preset": "mini"},
                            "drag_law": {"kind": "fitted", "file": str(path),
                                         "sonde_type": None}})
    assert float(sim.params.drag.cd_scale) == pytest.approx(law.entry("mini")["cd_scale"])
