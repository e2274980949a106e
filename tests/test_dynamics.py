"""Motion models and the RK4 integrator: analytic limits, convergence, invariants."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import params, release, run

from dropjax import aero, constants as C, fall, integrate, models, wind

f = lambda x: jnp.asarray(x, jnp.float64)  # noqa: E731
STILL = wind.UniformWind(f([0.0, 0.0, 0.0]))
LOGLAW = wind.LogLawWind(f(1.7), f(0.03))


def test_point_model_terminal_speed_in_still_air():
    # falls 40 s from a slow start: the speed approaches sqrt(2 m g / (rho A CD)) = 11.61 m/s
    tr = run("point", STILL, n_save=81, rel=release(z=2000.0, vz_offset=-5.0))
    vt = float(fall.terminal_speed(C.MASS, C.RHO_TUNNEL, C.AREA, C.CD_POINT))
    assert -float(tr.y[0, -1, 5]) == pytest.approx(vt, rel=1e-6)
    assert -float(tr.y[0, -1, 5]) == pytest.approx(11.61, rel=3e-3)


def test_alternative_model_aligned_falls_at_cd0_speed():
    tr = run("alternative", STILL, n_save=161, rel=release(z=3000.0, vz_offset=-12.0))
    v_end = -float(tr.y[0, -1, 5])
    # alpha settles near the CT = 0 trim (0.7 deg: the tables' small asymmetry); at that alpha
    # the fall speed is the point-object formula with CD(alpha)
    alpha_end = float(tr.alpha[0, -40:].mean())
    cd_end = float(aero.coefficients(aero.prepare(aero.load_table()), f(alpha_end))[0])
    assert v_end == pytest.approx(float(fall.terminal_speed(C.MASS, C.RHO_TUNNEL, C.AREA, cd_end)),
                                  rel=2e-3)
    cd0 = float(aero.load_table().cd[15])
    assert cd0 == pytest.approx(0.51, abs=1e-3)
    assert v_end == pytest.approx(float(fall.terminal_speed(C.MASS, C.RHO_TUNNEL, C.AREA, cd0)),
                                  rel=3e-3)
    assert v_end == pytest.approx(12.7, abs=0.05)


def _final_error(name, dts, ref_inner=256, alpha0=np.radians(10.0)):
    rel = release(alpha0=alpha0)
    ref = run(name, LOGLAW, dt=0.5 / ref_inner, n_inner=ref_inner, n_save=41, rel=rel)
    errs = []
    for dt in dts:
        tr = run(name, LOGLAW, dt=dt, n_inner=int(round(0.5 / dt)), n_save=41, rel=rel)
        errs.append(float(jnp.abs(tr.y[0, -1] - ref.y[0, -1]).max()))
    return np.asarray(errs)


@pytest.mark.parametrize("name, dts", [("point", [0.25, 0.125, 0.0625]),
                                       ("alternative", [0.05, 0.025, 0.0125])])
def test_rk4_convergence_order(name, dts):
    errs = _final_error(name, dts)
    order = np.polyfit(np.log(dts), np.log(errs), 1)[0]
    assert 3.6 < order < 4.7, (errs, order)


def test_alternative_reduces_to_planar_model_without_lateral_wind():
    tr = run("alternative", LOGLAW, rel=release(alpha0=np.radians(15.0)))
    assert float(jnp.abs(tr.y[0, :, 1]).max()) == 0.0
    assert float(jnp.abs(tr.y[0, :, 4]).max()) == 0.0


def _pitch(rel, wnd, n_save=15001, dt=0.01):
    tr = run("alternative", wnd, dt=dt, n_inner=2, n_save=n_save, rel=rel)
    return np.asarray(tr.t[0]), np.degrees(np.asarray(tr.alpha[0]))


def test_pitch_bounded_in_steady_shear_and_tilted_start_relaxes():
    # a steady sheared wind, a 20 deg tilt at release, 300 s of fall from 4 km
    shear = wind.LinearShearWind(f(5.0), f(0.005))
    t, a = _pitch(release(z=4000.0, vz_offset=-12.7, alpha0=np.radians(20.0)), shear, n_save=15001,
                  dt=0.01)
    first, late = np.abs(a[t < 2]).max(), a[(t > 250) & (t < 300)]
    assert first == pytest.approx(20.0, abs=0.5)
    assert np.abs(a).max() <= 20.0 + 1e-6          # bounded by the initial tilt
    assert np.ptp(late) < 0.05 * 2 * first          # relaxed to < 5 % of the initial swing
    # the period of the pitch oscillation against the small-oscillation estimate
    # T = 2 pi sqrt(I / (q A l V^2 |dCT/dalpha|)) at the terminal speed
    x = a[(t > 20) & (t < 60)] - a[(t > 20) & (t < 60)].mean()
    up = np.where((x[:-1] < 0) & (x[1:] >= 0))[0]
    period = np.diff(up).mean() * (t[1] - t[0])
    itp = aero.prepare(aero.load_table())
    slope = jax.grad(lambda al: aero.coefficients(itp, al)[2])(f(np.radians(0.7)))
    v = 12.7
    omega = np.sqrt(0.5 * C.RHO_TUNNEL * C.AREA * C.HALF_LENGTH * v * v * abs(float(slope))
                    / C.inertia("I1"))
    assert period == pytest.approx(2 * np.pi / omega, rel=0.05)
    assert 0.6 < period < 0.85  # measured 0.72 s


def test_horizontal_response_to_wind_step_has_efolding_time_ws_over_g():
    # point object: linearised, du_s/dt = (g / |w_s|) (u - u_s), e-folding time |w_s|/g (~1.18 s)
    step = wind.StepWind(f(0.0), f(0.5), f(10.0))
    tr = run("point", step, dt=0.01, n_inner=1, n_save=2501, rel=release(z=5000.0))
    t, vx, vz = (np.asarray(a) for a in (tr.t[0], tr.y[0, :, 3], tr.y[0, :, 5]))
    after = t >= 10.0
    lag = 0.5 - vx[after]
    tau = np.interp(1.0, -np.log(lag / lag[0]), t[after] - 10.0)
    assert tau == pytest.approx(-vz[after][0] / C.G, rel=1e-2)


def test_landed_sonde_is_frozen_and_landing_time_interpolated():
    tr = run("point", STILL, n_save=161, rel=release(z=100.0, vz_offset=-11.607))
    t_land = float(tr.t_land[0])
    assert t_land == pytest.approx(100.0 / 11.607, rel=1e-3)
    landed = np.asarray(tr.landed[0])
    assert landed[np.asarray(tr.t[0]) > t_land + 0.05].all()
    y = np.asarray(tr.y[0])
    assert (y[landed] == y[landed][0]).all()


def test_vmap_equals_loop_of_single_drops():
    times = jnp.asarray([0.0, 7.3, 20.0, 33.3])
    g = wind.StepWind(f(3.0), f(8.0), f(25.0))
    p = params()
    m = models.get_model("alternative")
    ens = run("alternative", g, times=times, n_save=81)
    p1 = jax.tree_util.tree_map(lambda x: x, p)
    import dataclasses
    p1 = dataclasses.replace(p1, aero=aero.prepare(p.aero))
    one = jax.jit(lambda tr: integrate.simulate_drop(m, p1, g, tr, release(), f(0.05), 10, 81))
    for i, tr in enumerate(times):
        single = one(tr)
        np.testing.assert_allclose(ens.y[i], single.y, rtol=0, atol=1e-10)
        np.testing.assert_allclose(ens.t_land[i], single.t_land, rtol=1e-12)


def test_changing_values_does_not_retrace():
    import dataclasses
    p = params()
    run("alternative", LOGLAW, p=p, n_save=21)
    n0 = integrate.simulate_ensemble._cache_size()
    p2 = dataclasses.replace(p, cd=f(0.7), inertia=f(0.006),
                             aero=dataclasses.replace(p.aero, cd=p.aero.cd * 1.1))
    run("alternative", wind.LogLawWind(f(2.0), f(0.01)), p=p2, n_save=21,
        rel=release(z=500.0, vz_offset=-3.0))
    run("point", LOGLAW, p=p, n_save=21)
    n1 = integrate.simulate_ensemble._cache_size()
    run("point", LOGLAW, p=p2, n_save=21)
    assert integrate.simulate_ensemble._cache_size() == n1 == n0 + 1  # only the new model traced


@pytest.mark.parametrize("name", ["point", "alternative"])
def test_float32_agrees_with_float64(name):
    # 1,600 RK4 steps each rounding |v| ~ 40 m/s at eps32 = 1.2e-7 bound the drift at about
    # 1600 * 40 * 1.2e-7 = 8e-3 m/s; we allow 2e-2 m/s and 5e-2 m.
    w32 = wind.LogLawWind(jnp.float32(1.7), jnp.float32(0.03))
    a = run(name, LOGLAW)
    b = run(name, w32, dtype=jnp.float32)
    assert b.y.dtype == jnp.float32
    d = np.abs(np.asarray(a.y, float) - np.asarray(b.y, float))
    assert d[..., :3].max() < 5e-2 and d[..., 3:6].max() < 2e-2


def test_no_nan_gradient_at_zero_relative_wind_release():
    # released moving with the air (zero relative wind): norms and angles use the double where
    p = params()
    rel = release(vz_offset=0.0)

    def loss(cd, inertia):
        import dataclasses
        q = dataclasses.replace(p, cd=cd, inertia=inertia)
        tr = integrate.simulate_ensemble(models.get_model("alternative"), q, LOGLAW,
                                         f([0.0]), rel, f(0.05), 10, 9)
        tr2 = integrate.simulate_ensemble(models.get_model("point"), q, LOGLAW,
                                          f([0.0]), rel, f(0.05), 10, 9)
        return jnp.sum(tr.y[..., 2]) + jnp.sum(tr2.y[..., 2]) + jnp.sum(tr.y[..., 6])

    g = jax.grad(loss, argnums=(0, 1))(f(0.61), f(0.005))
    assert all(np.isfinite(float(x)) for x in g)
    assert float(g[0]) != 0.0


def test_checkpointed_gradient_equals_plain_gradient():
    p = params()

    def loss(cd, ckpt):
        import dataclasses
        q = dataclasses.replace(p, cd=cd)
        tr = integrate.simulate_ensemble(models.get_model("point"), q, LOGLAW, f([0.0, 5.0]),
                                         release(), f(0.05), 10, 21, checkpoint=ckpt)
        return jnp.sum(tr.y[..., 3] ** 2)

    g0 = jax.grad(loss)(f(0.61), False)
    g1 = jax.grad(loss)(f(0.61), True)
    assert float(g1) == pytest.approx(float(g0), rel=1e-12)
