"""Differentiable calibration (issue 5): gradients vs finite differences, recovery, bad input,
divergence, m/(CD A) from fall rates, sensitivities, and the `dropjax-calibrate` app.

Small ensembles and short falls keep this module near a minute on two cores.
"""
import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dropjax import calibrate as cal
from dropjax import constants as C
from dropjax import simconfig

ROOT = Path(__file__).resolve().parents[1]
f64 = lambda x: jnp.asarray(x, jnp.float64)  # noqa: E731


def _sim(model="point", n_drops=3, duration=12.0, z=100.0, vz_offset=0.0, wind=None,
         spread_deg=0.0, t_last=20.0):
    """A short fall that starts with zero relative wind (vz_offset = 0) and lands inside
    the window, so gradients are exercised at release and at landing."""
    cfg = {"model": {"name": model}, "integrator": {"precision": "float64"},
           "ensemble": {"n_drops": n_drops, "duration": duration, "t_first": 0.0, "t_last": t_last},
           "release": {"z": z, "vz_offset": vz_offset},
           "wind": {"kind": "gridded"} if wind is not None else {"kind": "loglaw"}}
    sim = simconfig.build_simulation(cfg, gridded_wind=wind)
    if spread_deg:
        a0 = np.radians(np.linspace(-spread_deg, spread_deg, n_drops))
        sim = dataclasses.replace(sim, release=dataclasses.replace(sim.release, alpha0=f64(a0)))
    return sim


@pytest.fixture(scope="module")
def point_short():
    sim = _sim("point")
    truth = dataclasses.replace(sim.params, cd=f64(0.61))
    obs, traj = cal.synthetic_observations(sim, truth, 1.0, 0.2, seed=1)
    spec, prob = cal.build_problem(sim, obs, cal.ScalarCD())
    return sim, obs, traj, spec, prob


@pytest.fixture(scope="module")
def gusts_short():
    return cal.gust_wind(t_end=60.0, z_top=150.0, seed=3, dtype=jnp.float64)


@pytest.fixture(scope="module")
def alt_full():
    """Alternative model, 6 full falls from 600 m through gusts, tilted starts (+-40 deg),
    released with zero relative wind; every sonde lands inside the 60 s window."""
    wind = cal.gust_wind(t_end=320.0, seed=1, dtype=jnp.float64)
    sim = _sim("alternative", n_drops=6, duration=60.0, z=600.0, vz_offset=0.0, wind=wind,
               spread_deg=40.0, t_last=250.0)
    obs, traj = cal.synthetic_observations(sim, sim.params, 1.0, 0.2, seed=0)
    return sim, obs, traj


def test_scalar_gradient_equals_central_fd_and_is_finite_at_release_and_landing(point_short):
    sim, obs, traj, spec, prob = point_short
    # every sonde lands inside the window, after a release with zero relative wind
    t_land = np.asarray(traj.t_land)
    assert np.all(t_land < 12.0) and np.all(t_land > 5.0)
    assert np.asarray(traj.landed)[:, -1].all() and not np.asarray(traj.landed)[:, 0].any()
    f = lambda c: cal.loss_and_grad(c, prob, spec)[0]  # noqa: E731  (reuses the compiled pass)
    for cd in (0.58, 0.61, 0.64):
        val, g = cal.loss_and_grad(f64(cd), prob, spec)
        assert np.isfinite(float(val)) and np.isfinite(float(g))
        fd = float(cal.finite_difference(f, f64(cd), 1.0, 1e-6))
        assert float(g) == pytest.approx(fd, rel=1e-4), (cd, float(g), fd)
    assert abs(float(cal.loss_and_grad(f64(0.58), prob, spec)[1])) > 1.0


def test_checkpointed_loss_gradient_equals_plain(point_short):
    sim, obs, _, _, _ = point_short
    g = []
    for ck in (True, False):
        spec, prob = cal.build_problem(sim, obs, cal.ScalarCD(), checkpoint=ck)
        g.append(float(cal.loss_and_grad(f64(0.6), prob, spec)[1]))
    assert g[0] == pytest.approx(g[1], rel=1e-12)


def test_table_gradient_equals_central_fd_for_several_knots(alt_full):
    sim, obs, traj = alt_full
    t_land = np.asarray(traj.t_land)
    assert np.all(t_land < 60.0) and np.asarray(traj.landed)[:, -1].all()
    spec, prob = cal.build_problem(sim, obs, cal.TableCD())         # checkpointed
    truth = np.asarray(sim.params.aero.cd)
    c0 = truth * (1.0 + 0.03 * np.cos(np.arange(31)))             # off the optimum
    val, g = cal.loss_and_grad(f64(c0), prob, spec)
    g = np.asarray(g)
    assert np.isfinite(float(val)) and np.all(np.isfinite(g))
    f = lambda c: cal.loss_and_grad(c, prob, spec)[0]  # noqa: E731  (reuses the compiled pass)
    knots = np.degrees(np.asarray(sim.params.aero.alpha))
    for deg in (-15.0, 0.0, 5.0, 20.0):
        k = int(np.argmin(np.abs(knots - deg)))
        e = np.zeros(31)
        e[k] = 1.0
        fd = float(cal.finite_difference(f, f64(c0), f64(e), 1e-6))
        assert g[k] == pytest.approx(fd, rel=1e-4), (deg, g[k], fd)
        assert abs(g[k]) > 1e-3


@pytest.mark.slow   # 28 s; the table gradient against central differences stays in the default run
def test_table_recovered_over_visited_angles_and_constrained_knots_reported(alt_full):
    sim, obs, traj = alt_full
    truth = sim.params
    spec, prob = cal.build_problem(sim, obs, cal.TableCD(smooth_sigma=0.005), checkpoint=False)
    start = np.full(31, 0.61)
    res = cal.fit(prob, spec, start, cal.OptimizerSettings(name="gauss_newton", max_iter=30))
    assert res.status == "converged", res.message
    info = cal.information(f64(res.phys), prob, spec)
    d = cal.table_diagnostics(truth.aero, res.phys, start, cal.visited_alpha(traj), info)
    assert d["start_rms_visited"] > 0.05                   # the recovery is real
    assert d["rms_visited"] <= 0.01
    assert {-5.0, 0.0, 5.0} <= set(d["constrained_knots_deg"])
    res_diag = np.asarray(d["resolution"])
    knots = np.asarray(d["knots_deg"])
    visits = np.asarray(d["visits"])
    # knots no sonde comes near are the prior's alone
    assert np.all(visits[np.abs(knots) >= 55] == 0)
    assert np.all(res_diag[np.abs(knots) >= 55] < 0.01)
    assert d["alpha_visited_deg"]["p01"] < -10 and d["alpha_visited_deg"]["p99"] > 10


def test_bad_observations_are_refused_with_the_field_and_value(point_short):
    sim, obs, _, _, _ = point_short
    pos, vel = obs.pos.copy(), obs.vel.copy()
    vel[1, 3, 2] = np.nan
    msg = r"vz has 1 NaN values \(first at drop 1, sample 3\)"
    with pytest.raises(cal.ObservationError, match=msg):
        cal.make_observations(obs.t, pos, vel, obs.release_times, obs.valid)
    with pytest.raises(cal.ObservationError, match=r"pos has shape .* but vel has"):
        cal.make_observations(obs.t, obs.pos, obs.vel[:, :-1], obs.release_times, obs.valid)
    with pytest.raises(cal.ObservationError, match="release_times has shape"):
        cal.make_observations(obs.t, obs.pos, obs.vel, obs.release_times[:-1], obs.valid)
    with pytest.raises(cal.ObservationError, match="median vz"):    # upside down / wrong sign
        cal.make_observations(obs.t, obs.pos, -obs.vel, obs.release_times, obs.valid)
    with pytest.raises(cal.ObservationError, match="inconsistent units"):   # km/h velocities
        cal.make_observations(obs.t, obs.pos, 3.6 * obs.vel, obs.release_times, obs.valid)
    with pytest.raises(cal.ObservationError, match="sigma_pos"):
        cal.make_observations(obs.t, obs.pos, obs.vel, obs.release_times, obs.valid, sigma_pos=0)
    # positions in km: the first height is not the release height
    bad = dataclasses.replace(obs, pos=obs.pos / 1000.0)
    with pytest.raises(cal.ObservationError, match=r"first z = 0\.1\d* m .* release\.z = 100 m"):
        cal.build_problem(sim, bad, cal.ScalarCD())
    # samples at 1 Hz do not match the 2 Hz save grid
    one_hz = dataclasses.replace(obs, t=obs.t * 2.0)
    with pytest.raises(cal.ObservationError, match="not on the simulation's save grid"):
        cal.build_problem(sim, one_hz, cal.ScalarCD())
    with pytest.raises(cal.CalibrationError, match="calibrates the alternative model"):
        cal.build_problem(sim, obs, cal.TableCD())


def test_observations_from_trajectories_file_layout(point_short, tmp_path):
    from dropjax.output import trajectory_dataset

    sim, obs, traj, _, _ = point_short
    ds = trajectory_dataset(traj, sim.model.state_names, sim.release_times, sim.meta)
    o = cal.observations_from_dataset(ds, 1.0, 0.2)
    assert np.array_equal(o.valid, ~np.asarray(traj.landed))
    spec, prob = cal.build_problem(sim, o, cal.ScalarCD())
    # noise-free observations of the truth: zero misfit and a stationary point at CD = 0.61
    val, g = cal.loss_and_grad(f64(C.CD_POINT), prob, spec)
    assert float(val) < 1e-20 and abs(float(g)) < 1e-8
    assert float(cal.loss_and_grad(f64(0.6), prob, spec)[0]) > 0.1
    ds2 = ds.copy()
    ds2["vz"].attrs["units"] = "km h-1"
    with pytest.raises(cal.ObservationError, match=r"vz has units 'km h-1'; expected 'm s-1'"):
        cal.observations_from_dataset(ds2)
    ds3 = ds.copy(deep=True)
    ds3["z"][0, 4] = np.nan                                  # a hole inside the fall
    msg = r"z has 1 NaN values \(first at drop 0, sample 4\)"
    with pytest.raises(cal.ObservationError, match=msg):
        cal.observations_from_dataset(ds3)


def test_divergence_stops_with_the_last_finite_iterate(point_short):
    _, _, _, spec, prob = point_short
    res = cal.fit(prob, spec, 0.5, cal.OptimizerSettings(name="sgd", learning_rate=10.0,
                                                         max_iter=50))
    assert res.status == "diverged", res.message
    assert np.isfinite(res.phys).all() and np.isfinite(res.loss)
    assert "diverge_factor" in res.message or "became" in res.message
    with pytest.raises(cal.CalibrationError, match="optimizer.name"):
        cal.fit(prob, spec, 0.5, cal.OptimizerSettings(name="newton"))
    with pytest.raises(cal.CalibrationError, match="target.start"):
        cal.fit(prob, spec, -0.5, cal.OptimizerSettings())


def test_mass_ratio_least_squares_recovers_k_and_is_stationary():
    ds = cal.synthetic_fall_profile(true_drag_coef=0.55, w_sigma=0.3, w_scale_s=0.25, seed=4)
    r = cal.mass_ratio_from_dataset(ds)
    assert r["K_fit"] == pytest.approx(ds.attrs["K_true"], rel=0.005)
    assert r["K_nominal"] == pytest.approx(0.32 / (0.61 * 0.09))
    assert r["cd_effective"] == pytest.approx(0.55, rel=0.005)
    assert abs(r["K_fit"] - ds.attrs["K_true"]) < 4 * r["K_std"]
    # the closed form is the minimum of the speed misfit (jax.grad = 0 there)
    from dropjax import atmosphere

    vz = f64(ds.vz.values)
    rho = atmosphere.rho_moist(f64(ds.p.values), f64(ds.T.values), f64(ds.rh.values))
    k = jax.jit(lambda v, r: cal.fit_mass_ratio(v, r)["K"])(vz, rho)
    misfit = jax.jit(lambda kk: jnp.sum((-vz - jnp.sqrt(2 * 9.8 * kk / rho)) ** 2))
    assert abs(float(jax.jit(jax.grad(misfit))(k))) < 1e-6 * float(misfit(k))
    # differentiable in the data
    dk = jax.jit(jax.grad(lambda v: cal.fit_mass_ratio(v, rho)["K"]))(vz)
    assert np.all(np.isfinite(np.asarray(dk))) and float(jnp.sum(dk)) < 0  # faster fall, larger K


def test_mass_ratio_of_a_simulated_point_sonde_is_m_over_cd_a():
    cfg = {"model": {"name": "point", "cd": 0.61}, "integrator": {"precision": "float64"},
           "ensemble": {"n_drops": 1, "duration": 40.0}, "wind": {"kind": "uniform"},
           "release": {"z": 600.0, "vz_offset": 0.0}}
    sim = simconfig.build_simulation(cfg)
    tr = cal.simulate(sim.model, sim.params, sim.wind, sim.release_times, sim.release, sim.dt,
                      sim.n_inner, sim.n_save)
    t = np.asarray(tr.t[0])
    vz = np.asarray(tr.y[0, :, 5])
    mask = (t > 10.0) & ~np.asarray(tr.landed[0])
    r = cal.fit_mass_ratio(f64(vz), f64(np.full_like(vz, C.RHO_TUNNEL)), mask=jnp.asarray(mask))
    assert float(r["K"]) == pytest.approx(C.MASS / (0.61 * C.AREA), rel=1e-6)


def test_mass_ratio_refuses_wrong_units():
    ds = cal.synthetic_fall_profile(z_top=2000.0)
    cases = [("p", 0.01, "looks like hPa"), ("T", None, "looks like degC"),
             ("rh", 100.0, "looks like percent"), ("vz", -1.0, "median vz")]
    for var, scale, msg in cases:
        bad = ds.copy(deep=True)
        bad[var] = bad[var] - 273.15 if scale is None else bad[var] * scale
        with pytest.raises(cal.ObservationError, match=msg):
            cal.mass_ratio_from_dataset(bad)


@pytest.mark.skipif(not list(Path("/work/shared/data/real/pydropsonde_example").glob(
    "HALO/20200119/Level_1/*QC.nc")), reason="real example data not present")
def test_mass_ratio_of_a_real_rd41_sonde():
    io = pytest.importorskip("dropjax.io")
    path = next(Path("/work/shared/data/real/pydropsonde_example").glob(
        "HALO/20200119/Level_1/*QC.nc"))
    r = cal.mass_ratio_from_dataset(io.read_qc(path))
    assert r["K_nominal"] == pytest.approx(0.32 / (0.61 * 0.09), rel=1e-6)
    # measured: the sonde falls faster than ASPEN's nominal setting (K about 6.5, not 5.83)
    assert 1.0 < r["ratio"] < 1.25 and r["n"] > 1000
    assert 0.45 < r["cd_effective"] < 0.61


def test_inertia_jvp_equals_small_finite_difference(gusts_short):
    sim = _sim("alternative", n_drops=2, duration=12.0, wind=gusts_short, spread_deg=10.0)
    zg = np.arange(15.0, 90.0, 6.0)
    s = cal.sensitivity(sim.model, sim.params, sim.wind, sim.release_times, sim.release, sim.dt,
                        sim.n_inner, sim.n_save, zg, wrt="inertia")
    i0 = float(sim.params.inertia)
    h = 1e-6 * i0
    prof = lambda i: np.asarray(cal.profile(cal.simulate(  # noqa: E731
        sim.model, dataclasses.replace(sim.params, inertia=f64(i)), sim.wind, sim.release_times,
        sim.release, sim.dt, sim.n_inner, sim.n_save), zg))
    fd = (prof(i0 + h) - prof(i0 - h)) / (2 * h)
    jac = np.asarray(s["jac"])
    assert np.all(np.isfinite(jac)) and np.abs(fd).max() > 0
    assert np.abs(jac - fd).max() < 1e-3 * np.abs(fd).max()


def test_simconfig_knows_the_gusts_wind_and_the_tilt_spread():
    """wind.kind = gusts and release.alpha0_spread_deg are simconfig settings (checked with
    the others); a per-drop release flies through integrate.simulate_ensemble_per_drop."""
    from dropjax import integrate

    cfg = {"model": {"name": "alternative"}, "integrator": {"precision": "float64"},
           "ensemble": {"n_drops": 3, "duration": 12.0, "t_first": 0.0, "t_last": 30.0},
           "release": {"z": 100.0, "alpha0_deg": 5.0, "alpha0_spread_deg": 10.0},
           "wind": {"kind": "gusts", "seed": 1}}
    sim = simconfig.build_simulation(cfg)
    np.testing.assert_allclose(np.degrees(np.asarray(sim.release.alpha0)), [-5.0, 5.0, 15.0])
    assert sim.meta["wind"] == "gusts" and float(sim.wind.time_range[1]) >= 30.0 + 12.0
    assert integrate.release_is_per_drop(sim.release)
    tr = cal.simulate(sim.model, sim.params, sim.wind, sim.release_times, sim.release, sim.dt,
                      sim.n_inner, sim.n_save)
    assert tr.y.shape[0] == 3 and np.all(np.isfinite(np.asarray(tr.y)))
    bad = dict(cfg, wind={"kind": "gusts", "sigma_u": -1.0},
               release={"z": 100.0, "alpha0_spread_deg": -2.0})
    with pytest.raises(simconfig.ConfigError) as err:
        simconfig.build_simulation(bad)
    assert "wind.sigma_u = -1.0" in str(err.value)
    assert "release.alpha0_spread_deg = -2.0" in str(err.value)


# --------------------------------------------------------------------------- the app
def _calibrate(tmp_path, *overrides, timeout=300):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.run([sys.executable, "-m", "dropjax.apps.calibrate", *overrides,
                           f"hydra.run.dir={tmp_path}"], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=timeout)


def test_app_default_scalar_recovers_cd_and_writes_calibration_json(tmp_path):
    r = _calibrate(tmp_path, "target=scalar")
    assert r.returncode == 0, r.stderr[-2000:]
    out = json.loads((tmp_path / "calibration.json").read_text())
    for key in ("target", "fitted", "true", "rel_err", "iterations", "final_loss", "status"):
        assert key in out
    assert out["target"] == "scalar" and out["status"] == "converged"
    assert abs(out["rel_err"]) < 0.005 and out["true"] == 0.61
    # within a few posterior standard deviations of the truth, from far away
    assert abs(out["fitted"] - 0.61) < 4 * out["posterior_std"]
    assert out["loss_history"][0] > 100 * out["final_loss"]
    assert (tmp_path / "loss_curve.csv").read_text().startswith("iteration,loss")
    assert (tmp_path / "loss_curve.png").stat().st_size > 1000


def test_app_divergence_exits_nonzero_with_a_report(tmp_path):
    r = _calibrate(tmp_path, "optimizer=sgd", "optimizer.learning_rate=10.0",
                   "sim.ensemble.n_drops=2", "sim.ensemble.duration=20", "sim.release.z=150")
    assert r.returncode == 3, r.stderr[-2000:]
    assert "diverged" in r.stderr and "Traceback" not in r.stderr
    out = json.loads((tmp_path / "calibration.json").read_text())
    assert out["status"] == "diverged" and np.isfinite(out["fitted"])


def test_app_bad_setting_is_one_clear_message(tmp_path):
    r = _calibrate(tmp_path, "optimizer.max_iter=0")
    assert r.returncode == 2 and "optimizer.max_iter = 0" in r.stderr
    assert "Traceback" not in r.stderr and not (tmp_path / "calibration.json").exists()
    r = _calibrate(tmp_path, "data=files", f"data.path={tmp_path / 'missing.nc'}")
    assert r.returncode == 2 and "no such file" in r.stderr


@pytest.mark.slow
def test_app_table_default(tmp_path):
    r = _calibrate(tmp_path, "target=table", timeout=900)
    assert r.returncode == 0, r.stderr[-2000:]
    out = json.loads((tmp_path / "calibration.json").read_text())
    assert out["rms_visited"] <= 0.01 and 0.0 in out["table"]["constrained_knots_deg"]
    assert (tmp_path / "table_fit.png").exists()


@pytest.mark.slow
def test_app_mass_ratio_synthetic(tmp_path):
    r = _calibrate(tmp_path, "target=mass_ratio", "data.profile.n_sondes=3")
    assert r.returncode == 0, r.stderr[-2000:]
    out = json.loads((tmp_path / "calibration.json").read_text())
    assert out["target"] == "mass_ratio" and len(out["fitted"]) == 3
    (comb,) = out["combined"].values()
    assert comb["K_true"] == pytest.approx(0.32 / (0.55 * 0.09))
    assert abs(comb["rel_err"]) < 0.05    # correlated vertical air motion: ~2 % per fall
    assert comb["K_nominal"] == pytest.approx(0.32 / (0.61 * 0.09))


@pytest.mark.slow
def test_app_sensitivity_small(tmp_path):
    r = _calibrate(tmp_path, "target=sensitivity", "sim.ensemble.n_drops=2",
                   "sim.ensemble.duration=15", "sim.release.z=150", "target.z_top=140",
                   "target.z_bottom=20", "target.linearity_steps=[1e-6]")
    assert r.returncode == 0, r.stderr[-2000:]
    out = json.loads((tmp_path / "sensitivity.json").read_text())
    assert out["linearity"][0]["rel_rms_diff"] < 1e-2
    assert set(out["cases"]) == {"I2", "I3"}
    assert len(out["d_profile_d_cd_knots"]["rms_per_knot"]) == 31


def test_console_script_finds_its_groups_from_another_directory(tmp_path):
    """The groups target, data and optimizer come through `hydra.searchpath` in
    configs/calibrate.yaml (pkg://dropjax.configs.calibrate), the experiment's from
    dropjax-simulate's groups: composed from a directory that holds no configs."""
    import yaml

    script = Path(sys.executable).parent / "dropjax-calibrate"
    cmd = [str(script)] if script.is_file() else [sys.executable, "-m", "dropjax.apps.calibrate"]
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    run = lambda *a: subprocess.run([*cmd, *a], cwd=tmp_path, env=env,  # noqa: E731
                                    capture_output=True, text=True, timeout=120)
    r = run("target=table", "optimizer=adam", "sonde@sim.sonde=RD41", "--cfg", "job")
    assert r.returncode == 0, r.stderr[-2000:]
    cfg = yaml.safe_load(r.stdout)
    assert cfg["target"]["kind"] == "table" and cfg["optimizer"]["name"] == "adam"
    assert cfg["data"]["kind"] == "synthetic" and cfg["sim"]["model"]["name"] == "alternative"
    assert cfg["sim"]["wind"]["kind"] == "gusts" and cfg["sim"]["air"]["kind"] == "constant"
    assert cfg["sim"]["sonde"]["preset"] == "RD41"
    r = run("--info", "searchpath")
    assert r.returncode == 0 and "pkg://dropjax.configs.calibrate" in r.stdout


def test_app_divergence_from_the_first_iteration_still_writes_the_report(tmp_path):
    """Issue 14, item 5: a start so far off that the loss is NaN at once used to end in
    "zero-size array" and exit 2 without calibration.json."""
    r = _calibrate(tmp_path, "target.start=1e6", "sim.ensemble.n_drops=2",
                   "sim.ensemble.duration=20", "sim.release.z=150")
    assert r.returncode == 3, r.stderr[-2000:]
    assert "diverged" in r.stderr and "zero-size" not in r.stderr
    out = json.loads((tmp_path / "calibration.json").read_text())
    assert out["status"] == "diverged"


def test_app_refuses_a_zero_sample_stride(tmp_path):
    """Issue 14, item 3: `data.sample_stride=0` is named, not a traceback."""
    (tmp_path / "t.nc").write_bytes(b"")
    r = _calibrate(tmp_path, "data=files", f"data.path={tmp_path / 't.nc'}",
                   "data.sample_stride=0")
    assert r.returncode == 2 and "data.sample_stride = 0" in r.stderr, r.stderr[-1500:]
    assert "Traceback" not in r.stderr
