"""Replay of measured falls: recovery of a known drag law, gradients, no retrace, the app."""
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import xarray as xr

from dropjax.configs import compose
from dropjax import fall, integrate, io
from dropjax.io.synthetic import synthetic_fall
from dropjax.replay import build_batch, compare, fit_drag_law, fly, measured_profiles
from dropjax.replay import replay_loss
from dropjax.sounding import FallSettings


def _falls(n, effect=None, params=None, z0=5000.0, seed=0):
    return [synthetic_fall(effect, params, seed=seed + i, z0=z0 + 150.0 * i,
                           sonde_id=f"90000000{i}") for i in range(n)]


def test_replay_of_aspen_falls_with_aspen_law_has_no_bias():
    """Falls generated at ASPEN's terminal speed (plus red air motion) replayed with ASPEN's
    law: no mean residual beyond the air motion's, fall times within a fraction of a %."""
    b = build_batch(_falls(4))
    c = compare(b, fly(b))
    s = c["summary"]
    assert s["n_not_landed"] == 0
    assert abs(s["vz_mean_residual_ms"]) < 0.05
    assert s["fall_time_abs_err_pct_median"] < 1.0
    assert 0.05 < s["vz_rms_ms"] < 0.4          # the generator's 0.2 m/s AR(1) air motion


@pytest.mark.parametrize("effect, params, truth", [
    ("drag_vs_reynolds", {"beta": 0.25, "re_ref": 2.0e5}, (1.0, 0.25)),
    pytest.param("drag_scale", {"c": 1.12}, (1.0 / 1.12, 0.0), marks=pytest.mark.slow),
])   # the scale alone is the Reynolds case with beta = 0: slow (14 s), run by hand
def test_a_known_drag_law_is_recovered(effect, params, truth):
    """Synthetic falls (an independent NumPy generator: the closed-form steady fall, red air
    motion) with a known scale and Reynolds exponent: the fit through the replay recovers both
    within 3 of its (sonde-clustered) standard errors and within 1.5 % / 0.05."""
    b = build_batch(_falls(8, effect, params, seed=11))
    f = fit_drag_law(b, re_ref=2.0e5)
    se_s, se_b = f.se
    assert f.status == "converged"
    assert abs(f.cd_scale - truth[0]) < max(3 * se_s, 1e-3)
    assert abs(f.cd_scale / truth[0] - 1) < 0.015
    assert abs(f.beta - truth[1]) < max(3 * se_b, 5e-3) and abs(f.beta - truth[1]) < 0.05
    assert f.loss < f.loss_start


def test_replay_loss_gradient_matches_finite_differences():
    """The loss is piecewise smooth: its slope jumps (by ~1e-3 of itself) where a measured
    height crosses a simulated sample's height, so a central difference must not straddle
    such a crossing: h = 1e-7 (1e-6 happens to straddle one here; 1e-4..1e-8 otherwise agree
    to 1e-5)."""
    b = build_batch(_falls(3, "drag_vs_reynolds", z0=2500.0))
    meas = measured_profiles(b)
    log_q = jnp.zeros(b.n)

    def loss(theta):
        return replay_loss(theta, log_q, b, meas, re_ref=2e5, reynolds=True)

    th = jnp.asarray([np.log(0.95), 0.15])
    g = jax.grad(loss)(th)
    h = 1e-7
    for i in range(2):
        e = jnp.zeros(2).at[i].set(h)
        fd = (loss(th + e) - loss(th - e)) / (2 * h)
        assert float(g[i]) == pytest.approx(float(fd), rel=1e-5)
    # and through per-sonde factors
    gq = jax.grad(lambda q: replay_loss(th, q, b, meas, re_ref=2e5))(log_q)
    e = jnp.zeros(b.n).at[1].set(h)
    fd = (replay_loss(th, log_q + e, b, meas) - replay_loss(th, log_q - e, b, meas)) / (2 * h)
    assert float(gq[1]) == pytest.approx(float(fd), rel=1e-5)


def test_a_new_batch_of_the_same_shape_does_not_retrace():
    law = fall.DragLaw.make(0.9, 0.2)
    b1 = build_batch(_falls(3, z0=3000.0, seed=0))
    b2 = build_batch(_falls(3, "humidity", z0=3000.0, seed=5))
    # same padded shapes: pin the grid length and the number of saves
    b2 = type(b2)(**{**b2.__dict__, "n_save": b1.n_save})
    assert b1.params.air.log_rho.shape == b2.params.air.log_rho.shape  # same padded grids
    fly(b1, law)
    n0 = integrate.simulate_batch._cache_size()
    fly(b2, law)
    fly(b1, fall.DragLaw.make(0.8, 0.1))
    assert integrate.simulate_batch._cache_size() == n0


def test_vmapped_replay_equals_one_sonde_at_a_time():
    b = build_batch(_falls(3, z0=2000.0))
    law = fall.DragLaw.make(0.9, 0.2)
    tr = fly(b, law)
    for i in range(b.n):
        one = build_batch([_falls(3, z0=2000.0)[i]])
        one = type(one)(**{**one.__dict__, "n_save": b.n_save})
        t1 = fly(one, law)
        np.testing.assert_allclose(np.asarray(t1.y[0]), np.asarray(tr.y[i]), rtol=0, atol=1e-9)


# ----------------------------------------------------------------------------- the app

def _cfg(*overrides):
    return compose("replay", overrides)


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    d = tmp_path_factory.mktemp("replay")
    for i, ds in enumerate(_falls(3, "drag_scale", {"c": 1.12}, z0=3000.0)):
        io.write_aspen_qc_like(ds, d / f"D20240813_0{i}0000QC.nc")
    (d / "D20240813_090000QC.nc").write_bytes(b"")                 # empty
    bad = _falls(1, z0=3000.0)[0]
    io.write_aspen_qc_like(bad, d / "D20240813_100000QC.nc", attrs={"DropSondeMass": ""})
    return d


def test_app_writes_report_netcdf_and_figures_and_lists_bad_files(folder, tmp_path):
    from dropjax.apps.replay import run

    law = fall.DragLawFile(laws={"default": {"cd_scale": 1 / 1.12, "beta": 0.0}}).write(
        tmp_path / "drag_law.yaml")
    rep = run(_cfg(f"data={folder}", "drag_law=fitted", f"drag_law.file={law}"), tmp_path)
    on_disk = json.loads((tmp_path / "replay.json").read_text())
    assert on_disk["summary"] == rep["summary"]
    for k in ("vz_rms_ms", "vz_mean_residual_ms", "fall_time_abs_err_pct_median"):
        assert k in rep["summary"]
    assert rep["summary"]["n_sondes"] == 3
    codes = sorted(r["code"] for r in rep["rejected"])
    assert "empty" in codes and len(codes) == 2
    assert all(r["reason"] for r in rep["rejected"])
    # the fitted law removes the 12 % drag offset that ASPEN's law leaves: what remains is
    # the generator's red air motion (0.2 m/s, 20 s), whose mean over 3 falls of ~250 s has
    # a standard deviation of 0.2 sqrt(2 x 20 / (3 x 250)) = 0.046 m/s: 3 sigma
    assert abs(rep["summary"]["vz_mean_residual_ms"]) < 3 * 0.2 * np.sqrt(40.0 / 750.0)
    assert rep["baseline"]["summary"]["vz_mean_residual_ms"] < -0.3
    # one sign for the fall speed everywhere: measured minus model, + = falls faster (the
    # 12 % heavier sondes fall faster than ASPEN's law says, as the loop reports them)
    b = rep["baseline"]["summary"]
    assert b["fall_speed_mean_residual_ms"] == pytest.approx(-b["vz_mean_residual_ms"])
    assert b["fall_speed_mean_residual_ms"] > 0.3
    assert rep["summary"]["fall_time_abs_err_pct_median"] < \
        0.5 * rep["baseline"]["summary"]["fall_time_abs_err_pct_median"]
    for s in rep["sondes"]:
        assert s["fall_time_simulated_s"] == pytest.approx(s["fall_time_measured_s"], rel=0.01)
    ds = xr.open_dataset(tmp_path / "replay.nc")
    assert ds.attrs["featureType"] == "trajectory"
    assert ds["trajectory"].attrs["cf_role"] == "trajectory_id"
    one = ds.isel(trajectory=0)
    assert one["z_sim"].ndim == 1 and np.isfinite(one["vz_meas"]).sum() > 100
    # UTC from the file's launch time (the synthetic falls start on 2024-08-13)
    assert np.issubdtype(one["time"].dtype, np.datetime64)
    assert str(one["time"].values[0])[:10] == "2024-08-13"
    assert float(one["time_since_free_fall"][1] - one["time_since_free_fall"][0]) > 0
    assert (tmp_path / "figures" / "vz_profiles.png").stat().st_size > 1000
    assert (tmp_path / "figures" / "residual_by_height.png").stat().st_size > 1000


@pytest.mark.parametrize("override, message", [
    ("model.name=rocket", r"model\.name = 'rocket'"),
    ("integrator.dt=0", r"integrator\.dt = 0"),
    ("integrator.time_margin=0.5", r"time_margin = 0\.5"),
    ("fall.humidity=wet", r"fall\.humidity = 'wet'"),
    ("drag_law=fitted", r"drag_law\.file"),
])
def test_app_refuses_bad_settings_before_any_work(folder, tmp_path, override, message):
    from dropjax.apps.replay import run
    from dropjax.simconfig import ConfigError

    out = tmp_path / "out"
    with pytest.raises(ConfigError, match=message):
        run(_cfg(f"data={folder}", override), out)
    assert not out.exists()


def test_app_with_no_flyable_sonde_says_why(tmp_path):
    from dropjax.apps.replay import run
    from dropjax.simconfig import ConfigError

    (tmp_path / "D20240813_090000QC.nc").write_bytes(b"")
    with pytest.raises(ConfigError, match="empty"):
        run(_cfg(f"data={tmp_path}"), tmp_path / "out")
    assert not (tmp_path / "out" / "replay.json").exists()


def test_fall_settings_refuse_a_sonde_without_enough_fall():
    ds = _falls(1, z0=300.0)[0]
    b = build_batch([ds, _falls(1, z0=3000.0)[0]], settings=FallSettings(min_samples=100))
    assert b.n == 1 and b.rejected[0][2] == "too_few_samples"


def test_calibrate_target_drag_law_fits_writes_a_loadable_law_and_scores_held_out(tmp_path):
    """dropjax-calibrate target=drag_law on synthetic files with a 12 % heavier sonde than
    its file says: the law found (1/1.12), written as drag_law.yaml, loaded by the replay and
    the simulator, agrees with the closed-form fit; held-out sondes are scored, not fitted."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    from dropjax.simconfig import build_simulation

    fit_dir, hold_dir = tmp_path / "fit", tmp_path / "hold"
    for d, seed, n in ((fit_dir, 30, 6), (hold_dir, 60, 2)):
        d.mkdir()
        for i, ds in enumerate(_falls(n, "drag_scale", {"c": 1.12}, z0=2500.0, seed=seed)):
            io.write_aspen_qc_like(ds, d / f"D20240813_0{i}0000QC.nc")
    out = tmp_path / "run"
    root = Path(__file__).resolve().parents[1]
    r = subprocess.run([sys.executable, "-m", "dropjax.apps.calibrate", "target=drag_law",
                        "data=files", f"data.path={fit_dir}", f"target.holdout={hold_dir}",
                        f"hydra.run.dir={out}"], cwd=tmp_path, capture_output=True, text=True,
                       env=dict(os.environ, PYTHONPATH=str(root)), timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    rep = json.loads((out / "calibration.json").read_text())
    t = rep["types"]["RD41"]
    assert t["n_sondes"] == 6 and rep["status"] == "converged"
    f = t["replay_fit"]
    assert abs(f["cd_scale"] - 1 / 1.12) < 3 * f["se_cd_scale"] + 2e-3
    assert t["agreement"]["agree_within_2se"]
    assert t["fit_sondes_fitted"]["vz_rms_ms"] < t["fit_sondes_aspen"]["vz_rms_ms"]
    h = rep["heldout"]
    assert len(h["files"]) == 2
    assert h["fitted"]["summary"]["vz_rms_ms"] < h["aspen"]["summary"]["vz_rms_ms"]
    law = fall.DragLawFile.read(out / "drag_law.yaml")
    assert law.law("RD41").cd_scale == pytest.approx(f["cd_scale"])
    cfg = compose("simulate", [
        "wind=loglaw", "model=point", "sonde=RD41", "air=isa", "drag_law=fitted",
        f"drag_law.file={out / 'drag_law.yaml'}", "drag_law.sonde_type=RD41"])
    sim = build_simulation(cfg)
    assert float(sim.params.drag.cd_scale) == pytest.approx(f["cd_scale"])


@pytest.mark.slow   # 23 s; the loss gradient against finite differences stays in the default run
def test_per_sonde_drag_factors_are_recovered_by_lbfgs_on_jax_grad():
    """Three sondes, each with its own drag offset (c = 1, 1.06, 1.12 on m/(CD A)): with a
    weak prior (sd 1) the shared scale times each q_s recovers 1/c_s; a tight prior (sd 0.2)
    shrinks the factors toward the shared scale (the geometric mean), never past it."""
    cs = (1.0, 1.06, 1.12)
    b = build_batch([synthetic_fall("drag_scale", {"c": c}, seed=40 + i, z0=2500.0,
                                    noise_sd=0.05) for i, c in enumerate(cs)])
    truth = np.array([1.0 / c for c in cs])
    f = fit_drag_law(b, reynolds=False, per_sonde=True, sonde_sd=1.0)
    np.testing.assert_allclose(f.cd_scale * f.q, truth, rtol=2e-3)
    assert f.status == "converged" and f.loss < 0.05 * f.loss_start
    tight = fit_drag_law(b, reynolds=False, per_sonde=True, sonde_sd=0.2)
    dev_w = np.log(f.cd_scale * f.q / f.cd_scale)
    dev_t = np.log(tight.cd_scale * tight.q / tight.cd_scale)
    assert np.all(np.abs(dev_t) < np.abs(dev_w)) and np.all(np.sign(dev_t) == np.sign(dev_w))


def test_app_replays_d_files_found_by_a_glob_of_folders_with_sonde_params(tmp_path):
    """A glob that matches folders gives their files; D files (no m, A, CD inside) fly with
    `sonde_params` and get the type those imply."""
    from dropjax.apps.replay import run
    from dropjax.io.synthetic import synthetic_sonde, write_avaps_d_like

    for k in range(2):
        d = tmp_path / f"flight{k}" / "Level_0"
        d.mkdir(parents=True)
        write_avaps_d_like(synthetic_sonde(z0=2500.0 + 300 * k), d / f"D20240813_17421{k}.1")
    rep = run(_cfg(f"data={tmp_path}/flight*/Level_0", "kind=avaps_d",
                   "sonde_params={mass_kg: 0.32, chute_area_m2: 0.09, drag_coef: 0.61}"),
              tmp_path / "out")
    assert rep["summary"]["n_sondes"] == 2 and not rep["rejected"]
    assert {s["sonde_type"] for s in rep["sondes"]} == {"RD41"}
    assert rep["summary"]["fall_time_abs_err_pct_median"] < 1.0


def test_the_log_says_which_cd_the_alternative_model_flies():
    """`model=alternative drag_law=aspen` flies the tunnel's CD(alpha) scaled by 1, not the
    files' DragCoef 0.61: the log must not just say 'aspen'."""
    from dropjax.replay.run import law_name

    alt = law_name("aspen", None, "alternative")
    assert "tunnel" in alt and "not the files' DragCoef" in alt
    assert law_name("aspen", None, "point") == "aspen"
