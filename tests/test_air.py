"""The atmosphere inside the simulator and the drag law: the paper's setup to the bit, the ISA
terminal speed at every height, the sounding's ISA limit, no retrace, gradients."""
import dataclasses
import importlib.util
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dropjax import aero, air, atmosphere as atm, constants as C, fall, integrate, models, wind

ROOT = Path(__file__).resolve().parents[1]


def _reference_script():
    spec = importlib.util.spec_from_file_location(
        "make_reference", ROOT / "scripts" / "make_reference_trajectories.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _reference_run(drag):
    mod = _reference_script()
    kw = mod.params_kwargs()
    law = None if drag is None else fall.DragLaw.paper()
    return mod.run(lambda: models.SondeParams(
        air=air.ConstantAir(rho=jnp.asarray(C.RHO_TUNNEL), mu=jnp.asarray(1.8e-5)), drag=law,
        **kw))


@pytest.mark.parametrize("drag", [None, "paper"])
def test_constant_air_reproduces_the_pre_air_code_bit_for_bit(drag, monkeypatch):
    """tests/data/reference_trajectories.npz was written by the code before air profiles and
    drag laws existed (commit 977f5ab, `rho` a scalar leaf); constant air and the paper's
    law must give the same bits. That code took `jnp.arctan2` for the in-plane wind direction
    (now `models.atan2`, issue 16), so it is put back for this comparison; jit's trace cache is
    cleared so that the substitution is traced."""
    monkeypatch.setattr(models, "atan2", jnp.arctan2)
    jax.clear_caches()
    try:
        new = _reference_run(drag)
    finally:
        jax.clear_caches()
    ref = np.load(ROOT / "tests" / "data" / "reference_trajectories.npz")
    assert sorted(new) == sorted(ref.files)
    for k in ref.files:
        np.testing.assert_array_equal(new[k], ref[k], err_msg=k)


def test_the_vectorised_atan2_moves_the_reference_by_rounding_only():
    """With `models.atan2` (within 2 ulp of arctan2) the reference trajectories change by
    rounding only: the point model not at all; the alternative model's state components, CD
    and landing times by < 1e-13 of each one's largest value (measured: <= 2e-15, on omega)."""
    new = _reference_run(None)
    ref = np.load(ROOT / "tests" / "data" / "reference_trajectories.npz")
    for k in ref.files:
        if k.startswith("point"):
            np.testing.assert_array_equal(new[k], ref[k], err_msg=k)
            continue
        per = tuple(range(ref[k].ndim - 1)) if k.endswith("_y") else None  # y: per component
        scale = np.broadcast_to(np.max(np.abs(ref[k]), axis=per), ref[k].shape)
        assert np.all(np.abs(new[k] - ref[k]) <= 1e-13 * scale), k


def _still(z):
    return wind.UniformWind(uvw=jnp.zeros(3))


def _params(the_air, drag=None, mass=0.32, area=0.09, cd=0.61):
    f = jnp.asarray
    return models.SondeParams(mass=f(mass), area=f(area), air=the_air, g=f(C.G), cd=f(cd),
                              inertia=f(C.inertia("I1")), half_length=f(C.HALF_LENGTH),
                              aero=aero.load_table(), drag=drag)


def _fall(params, z0=12000.0, n_save=1400, model="point", vz_offset=None):
    if vz_offset is None:
        rho0 = float(params.air.density(jnp.asarray(z0)))
        mu0 = float(params.air.viscosity(jnp.asarray(z0)))
        vz_offset = -float(fall.fall_speed(float(params.mass), rho0, float(params.area),
                                           float(params.cd), mu0, params.drag))
    rel = integrate.Release(z=jnp.asarray(z0), vz_offset=jnp.asarray(vz_offset),
                            alpha0=jnp.asarray(0.0))
    return integrate.simulate_ensemble(models.get_model(model), params, _still(0),
                                       jnp.asarray([0.0]), rel, jnp.asarray(0.05), 10, n_save)


@pytest.mark.parametrize("drag", [None, fall.DragLaw.make(0.9, 0.2)])
def test_isa_fall_speed_is_the_local_terminal_speed_at_every_height(drag):
    """In the ISA the sonde falls at the local terminal speed V_t(z) (with the drag law's
    closed form for CD(Re)), plus the quasi-steady lag eps = V_t^2 (dV_t/dz) / (2 g): the sonde
    keeps part of the speed of the thinner air above (first order in the relaxation time)."""
    p = _params(air.StandardAir(), drag)
    tr = _fall(p)
    z = np.asarray(tr.y[0, :, 2])
    v = -np.asarray(tr.y[0, :, 5])
    ok = (~np.asarray(tr.landed[0])) & (z > 200) & (np.arange(z.size) > 20)
    # the lag adjusts over ~2 relaxation times (|w|/g ~ 2 s, ~40 m) to the jump of dV_t/dz at
    # the tropopause kink of the ISA (11 km): there the quasi-steady lag does not hold yet
    steady = ok & (np.abs(z - 11000.0) > 300.0)

    def vt(zz):
        T = atm.standard_atmosphere(zz)[1]
        return fall.fall_speed(0.32, atm.standard_atmosphere_rho(zz), 0.09, 0.61,
                               atm.sutherland_mu(T), drag)

    h = 1.0
    dvdz = (vt(z + h) - vt(z - h)) / (2 * h)
    eps = vt(z) ** 2 * dvdz / (2 * C.G)
    rel = (v - vt(z)) / vt(z)
    assert np.max(np.abs(rel[ok])) < 2e-3          # the terminal speed at every height...
    np.testing.assert_allclose((v - vt(z))[steady], eps[steady], rtol=0.1, atol=2e-4)  # + lag
    assert v[ok][0] > 1.6 * v[ok][-1]               # 12 km: ~19 m/s; near the ground: ~10


def test_sounding_in_the_isa_limit_matches_isa():
    """A 'measured' sounding made of ISA p, T (dry, ISA gas constant) gives the ISA's density
    and viscosity, and the same fall."""
    zs = np.linspace(0.0, 14000.0, 561)  # a 25 m sounding
    p, T = atm.standard_atmosphere(zs)
    prof = air.ProfileAir.from_sounding(zs, p, T, np.zeros_like(zs), humidity="dry",
                                        r_dry=atm.R_DRY_ISA, dz=10.0)
    zq = np.random.default_rng(1).uniform(0.0, 14000.0, 500)
    isa = air.StandardAir()
    # T has a kink at the tropopause (11 km geopotential = 11,019 m geometric), which a
    # sounding resolves only to its level spacing: 1e-4 within one 25 m layer of it
    smooth = np.abs(zq - 11019.0) > 25.0
    rho_p, rho_i = np.asarray(prof.density(jnp.asarray(zq))), atm.standard_atmosphere_rho(zq)
    np.testing.assert_allclose(rho_p[smooth], rho_i[smooth], rtol=2e-6)
    np.testing.assert_allclose(rho_p, rho_i, rtol=2e-4)
    np.testing.assert_allclose(np.asarray(prof.viscosity(jnp.asarray(zq)))[smooth],
                               atm.sutherland_mu(atm.standard_atmosphere(zq)[1])[smooth],
                               rtol=2e-6)
    law = fall.DragLaw.make(0.9, 0.2)
    a = _fall(_params(isa, law))
    b = _fall(_params(prof, law))
    assert float(a.t_land[0]) == pytest.approx(float(b.t_land[0]), abs=2e-3)
    # the largest difference (4e-5 of the speed) comes as the sonde crosses the kink
    np.testing.assert_allclose(np.asarray(b.y[0, :, 5]), np.asarray(a.y[0, :, 5]), rtol=5e-5)


def test_a_new_sounding_does_not_retrace():
    zs = np.linspace(0.0, 8000.0, 100)
    p, T = atm.standard_atmosphere(zs)
    a1 = air.ProfileAir.from_sounding(zs, p, T, n=900)
    a2 = air.ProfileAir.from_sounding(zs, 0.97 * p, T + 5.0, np.full_like(zs, 0.6), n=900)
    _fall(_params(a1), z0=7000.0, n_save=800)
    n0 = integrate.simulate_ensemble._cache_size()
    _fall(_params(a2), z0=7000.0, n_save=800)
    _fall(_params(a2, fall.DragLaw.make(0.8, 0.0, reynolds=False)), z0=7000.0, n_save=800)
    assert integrate.simulate_ensemble._cache_size() == n0 + 1  # only the new law's structure
    law = fall.DragLaw.make(0.8, 0.0, reynolds=False)
    _fall(_params(a1, dataclasses.replace(law, cd_scale=jnp.asarray(0.7))), z0=7000.0, n_save=800)
    assert integrate.simulate_ensemble._cache_size() == n0 + 1


def test_drag_law_terminal_speed_in_constant_air_is_the_closed_form():
    law = fall.DragLaw.make(0.85, 0.3, 1.5e5)
    ca = air.ConstantAir(rho=jnp.asarray(0.6), mu=jnp.asarray(1.5e-5))
    tr = _fall(_params(ca, law), z0=3000.0, n_save=200, vz_offset=-5.0)
    v_end = -float(tr.y[0, -1, 5])
    v_cf = float(fall.fall_speed(0.32, 0.6, 0.09, 0.61, 1.5e-5, law))
    assert v_end == pytest.approx(v_cf, rel=1e-9)
    # and it solves m g = 1/2 rho A CD_eff(Re(V)) V^2
    re = fall.reynolds_number(0.6, v_cf, fall.chute_diameter(0.09), 1.5e-5)
    cd = float(law.cd(0.61, re))
    assert 0.32 * C.G == pytest.approx(0.5 * 0.6 * 0.09 * cd * v_cf**2, rel=1e-12)


# the alternative model's case is slow (22 s); the point model's checks the same chain rule
@pytest.mark.parametrize("model", ["point", pytest.param("alternative", marks=pytest.mark.slow)])
def test_gradient_in_the_drag_law_and_the_sounding_matches_finite_differences(model):
    zs = np.linspace(0.0, 3000.0, 60)
    p, T = atm.standard_atmosphere(zs)
    prof = air.ProfileAir.from_sounding(zs, p, T, np.full_like(zs, 0.5))

    def loss(scale, beta, dlogrho):
        law = fall.DragLaw(cd_scale=scale, beta=beta, re_ref=jnp.asarray(2e5), reynolds=True)
        a = dataclasses.replace(prof, log_rho=prof.log_rho + dlogrho)
        tr = _fall(_params(a, law), z0=2500.0, n_save=120, model=model, vz_offset=-12.0)
        return jnp.sum(tr.y[0, :, 2] ** 2) * 1e-6

    x0 = (jnp.asarray(0.9), jnp.asarray(0.2), jnp.asarray(0.0))
    g = jax.grad(loss, argnums=(0, 1, 2))(*x0)
    for i, h in enumerate((1e-6, 1e-6, 1e-7)):
        xp = list(x0)
        xm = list(x0)
        xp[i] = xp[i] + h
        xm[i] = xm[i] - h
        fd = (loss(*xp) - loss(*xm)) / (2 * h)
        assert float(g[i]) == pytest.approx(float(fd), rel=1e-5), i


def test_the_simulator_flies_a_measured_file_from_its_own_release(tmp_path):
    """wind=sounding air=sounding: release at the file's first free-fall height with its
    measured vz, through its own air and wind; a synthetic RD41 fall at ASPEN's terminal
    speed (no drag offset) lands when the file says, and falls at its speed at every height."""
    from dropjax import io
    from dropjax.configs import compose
    from dropjax.io.synthetic import synthetic_fall
    from dropjax.simconfig import build_simulation
    from dropjax.sounding import measured_fall

    ds = synthetic_fall(None, seed=3, z0=6000.0, noise_sd=0.0)
    path = io.write_aspen_qc_like(ds, tmp_path / "D20240813_120000QC.nc", dtype="float64")
    cfg = compose("simulate", [
        "model=point", "sonde=RD41", "wind=sounding", f"wind.file={path}",
        "air=sounding", f"air.file={path}", "ensemble.n_drops=1"])
    sim = build_simulation(cfg)
    mf = measured_fall(io.read_qc(path))
    assert float(sim.release.z) == pytest.approx(mf.z_start)
    assert sim.n_save * 0.5 >= 1.3 * mf.duration - 0.5
    tr = integrate.simulate_ensemble(sim.model, sim.params, sim.wind, sim.release_times,
                                     sim.release, sim.dt, sim.n_inner, sim.n_save)
    # the file falls from z_start to ~0 m in mf.duration (its last sample is just above 0)
    t_to_end = float(np.interp(-mf.z_end, -np.asarray(tr.y[0, :, 2]), np.asarray(tr.t[0])))
    assert t_to_end == pytest.approx(mf.duration, rel=2e-3)
    z, vz = np.asarray(tr.y[0, :, 2]), np.asarray(tr.y[0, :, 5])
    keep = (z > mf.z_end + 50) & (np.asarray(tr.t[0]) > 5.0)
    v_file = np.interp(z[keep], mf.z[::-1], mf.vz[::-1])
    np.testing.assert_allclose(vz[keep], v_file, atol=0.03)  # the relaxation lag, ~1 cm/s
