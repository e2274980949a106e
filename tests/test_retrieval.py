"""Sampling, wind finding, vertical wind, the spline filter, and compositing."""
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import release, run

from dropjax import composite, constants as C, fall, sampling, smoothing, wind
from dropjax import experiment_retrieval as ret

f = lambda x: jnp.asarray(x, jnp.float64)  # noqa: E731


def test_backward_difference_of_a_quadratic():
    t = jnp.arange(10) * 0.5
    d = sampling.backward_difference(t**2, 0.5)
    assert np.isnan(d[0])
    np.testing.assert_allclose(d[1:], 2 * t[1:] - 0.5, atol=1e-12)  # first order: lags by dt/2


def test_conventional_vertical_wind_exact_in_uniform_updraft():
    vt = float(fall.terminal_speed(C.MASS, C.RHO_TUNNEL, C.AREA, C.CD_POINT))
    tr = run("point", wind.UniformWind(f([5.0, 0.0, 2.0])), n_save=81,
             rel=release(z=1500.0, vz_offset=-vt))
    s = sampling.sample(tr)
    w = ret.vertical("conventional", s.vz, s.az, s.cd, C.MASS, C.RHO_TUNNEL, C.AREA, C.G)
    np.testing.assert_allclose(np.asarray(w)[np.asarray(s.valid)], 2.0, atol=1e-4)


def test_wind_finding_corrects_the_lag_in_shear():
    tr = run("point", wind.LogLawWind(f(1.7), f(0.03)), n_save=161)
    s = sampling.sample(tr)
    ok = np.asarray(s.valid) & (np.asarray(s.t) > 5) & (np.asarray(s.z) > 20)
    err = {}
    for m in ret.HORIZONTAL:
        u = ret.horizontal(m, s.vx, s.ax, s.vz, s.az, C.G)
        err[m] = np.sqrt(np.mean((np.asarray(u - s.u)[ok]) ** 2))
    # the raw sonde lags the sheared wind by about |w_s|/g * du/dt; wind finding removes it
    assert err["find1"] < 0.2 * err["raw"]
    assert err["find2"] <= err["find1"] * 1.01
    assert err["raw"] > 0.05


def test_eq19_uses_vertical_acceleration():
    # a gusty vertical wind: the sonde accelerates, so eq19 (with z'') beats the conventional one
    t = np.arange(0, 120, 0.1)
    z = 5.0 + 5.0 * np.arange(121)
    T, Z = np.meshgrid(t, z, indexing="ij")
    uvw = np.stack([0 * T + 10, 0 * T, 2.0 * np.sin(2 * np.pi * T / 6.0)], -1)
    g = wind.GriddedWind(uvw=f(uvw), t0=f(0.0), dt=f(0.1), z0=f(5.0), dz=f(5.0))
    tr = run("point", g, n_save=161)
    s = sampling.sample(tr)
    ok = np.asarray(s.valid) & (np.asarray(s.t) > 3)
    rms = {}
    for m in ret.VERTICAL:
        w = ret.vertical(m, s.vz, s.az, s.cd, C.MASS, C.RHO_TUNNEL, C.AREA, C.G)
        rms[m] = np.sqrt(np.mean(np.asarray(w - s.w)[ok] ** 2))
    assert rms["eq19"] < 0.3 * rms["conventional"]


def test_fd_samples_are_masked_where_undefined():
    tr = run("point", wind.LogLawWind(f(1.7), f(0.03)), n_save=161)
    s = sampling.sample(tr, "fd")
    v = np.asarray(s.valid)
    assert not v[:, :2].any() and v[:, 2:50].all()
    last = np.asarray(~tr.landed).sum(axis=1)
    assert not v[0, last[0] - 1:].any()  # the sample whose next is frozen is dropped
    np.testing.assert_allclose(np.asarray(s.vz)[v], np.asarray(tr.y[..., 5])[v], atol=0.05)


@pytest.mark.parametrize("wavelength, lo, hi", [(60.0, 0.45, 0.55), (240.0, 0.97, 1.01),
                                                (20.0, 0.0, 0.02)])
def test_spline_filter_response(wavelength, lo, hi):
    z = np.arange(0, 1200, 6.0)
    y = np.sin(2 * np.pi * z / wavelength)
    ys = smoothing.smooth_profile(z, y, scale=60.0)
    inner = (z > 200) & (z < 1000)
    gain = np.sqrt(2 * np.mean(ys[inner] ** 2))
    assert lo <= gain <= hi


def test_triangular_weights_and_exact_mean_of_a_linear_profile():
    bins = composite.Bins.regular(100, 6.0)
    idx, w = composite.weights(bins, np.array([3.0, 6.0 - 1e-9, 4.5, 600.5]))
    np.testing.assert_allclose(w[:3], [1.0, 0.0, 0.5], atol=1e-6)
    assert idx[3] == -1
    rng = np.random.default_rng(1)
    z = rng.uniform(0, 600, (200, 100))
    mean, sw, cnt = composite.weighted_mean(bins, z, 3.0 + 0.05 * z)
    # within a bin the triangular weights are symmetric about the centre, so a linear
    # profile averages to its centre value up to sampling asymmetry
    np.testing.assert_allclose(mean, 3.0 + 0.05 * bins.centres, atol=0.02)
    assert cnt.sum() == z.size


def test_composite_statistics_match_generating_distribution():
    bins = composite.Bins.regular(20, 30.0)
    rng = np.random.default_rng(2)
    n = 4000
    z = rng.uniform(0, 600, (n, 50))
    mean = 20 + 0.02 * z
    cov = np.array([[4.0, -1.2], [-1.2, 1.0]])
    e = rng.multivariate_normal([0, 0], cov, size=z.shape)
    st = composite.composite(bins, z, mean + e[..., 0], w=e[..., 1])
    ne = st["count"] / 1.8  # effective samples with triangular weights (1/E[w^2] * E[w]^2 = 3/4)
    np.testing.assert_allclose(st["mean"], 20 + 0.02 * bins.centres, atol=5 * 2 / np.sqrt(ne).min())
    np.testing.assert_allclose(st["rms"], 2.0, rtol=5 / np.sqrt(2 * ne.min()))
    np.testing.assert_allclose(st["flux"], -1.2, atol=5 * np.sqrt(4 * 1 + 1.2**2) / np.sqrt(ne.min()))
    np.testing.assert_allclose(st["ti"], st["rms"] / st["mean"])


def test_field_truth_statistics():
    bins = composite.Bins.regular(10, 6.0)
    rng = np.random.default_rng(3)
    heights = np.arange(5.0, 70.0, 5.0)
    u = 10 + rng.normal(0, 1.5, (20000, heights.size))
    w = -0.3 * (u - 10) + rng.normal(0, 0.5, u.shape)
    tr = composite.field_truth(bins, heights, u, w)
    np.testing.assert_allclose(tr["mean"], 10, atol=0.05)
    np.testing.assert_allclose(tr["rms"], 1.5, rtol=0.03)
    np.testing.assert_allclose(tr["flux"], -0.3 * 1.5**2, atol=0.06)


@pytest.mark.parametrize("period, lo, hi", [(5.0, 0.47, 0.53), (20.0, 0.97, 1.01), (1.6, 0.0, 0.02)])
def test_discrete_spline_filter_response(period, lo, hi):
    t = np.arange(400) * 0.5
    y = jnp.asarray(np.sin(2 * np.pi * t / period))
    ys = np.asarray(smoothing.smooth_series(y, jnp.ones_like(y), smoothing.lam_for_period(5.0, 0.5)))
    gain = np.sqrt(2 * np.mean(ys[100:300] ** 2))
    assert lo <= gain <= hi


def test_time_filter_agrees_with_height_spline_and_ignores_masked_samples():
    # a sonde falling at 12 m/s sampled at 2 Hz: the 5 s time filter is the 60 m spatial spline
    rng = np.random.default_rng(4)
    t = np.arange(100) * 0.5
    z = 600 - 12.0 * t
    y = np.sin(2 * np.pi * z / 90.0) + 0.3 * rng.standard_normal(t.size)
    ref = smoothing.smooth_profile(z, y, scale=60.0)
    valid = np.ones(t.size, bool)
    valid[-10:] = False  # landed
    yy = np.where(valid, y, np.nan)
    got = np.asarray(smoothing.smooth_profiles_time(jnp.asarray(yy[None]), jnp.asarray(valid[None]),
                                                    jnp.full((1, t.size), -12.0), 0.5, 60.0))[0]
    inner = slice(10, 80)
    assert np.isnan(got[~valid]).all()
    assert np.sqrt(np.mean((got[inner] - ref[inner]) ** 2)) < 0.05 * np.std(ref[inner])


def test_banded_filter_equals_dense_solve():
    rng = np.random.default_rng(5)
    y = jnp.asarray(rng.standard_normal((4, 37)))
    w = jnp.asarray((rng.uniform(size=(4, 37)) > 0.2).astype(float))
    lam = jnp.asarray([0.1, 3.0, 50.0, 800.0])
    dense = np.stack([np.asarray(smoothing.smooth_series(y[i], w[i], lam[i])) for i in range(4)])
    np.testing.assert_allclose(smoothing.smooth_series_banded(y, w, lam), dense, rtol=1e-8, atol=1e-9)


def test_spline_derivatives_of_2hz_positions_recover_velocity_and_acceleration():
    """Positions z(t) = a sin(2 pi t / P) sampled at 2 Hz: the position spline's central
    differences give z' and z'' with the filter's response at P (1 / (1 + lam (2 sin(pi dt /
    P))^4) for the smoothing, times the central differences' sin(w dt)/(w dt) and
    sinc^2(w dt / 2)), while backward differences lag by half a step."""
    dt, period, p_fil = 0.5, 20.0, 1.0
    t = jnp.arange(400) * dt
    w = 2 * np.pi / period
    x = (3.0 * jnp.sin(w * t))[None, :]
    valid = jnp.ones_like(x, bool)
    v, a = sampling.spline_derivatives(x, valid, dt, p_fil)
    h_s = 1.0 / (1.0 + (2 * np.sin(np.pi * dt / p_fil)) ** -4 * (2 * np.sin(np.pi * dt / period)) ** 4)
    g1 = h_s * np.sin(w * dt) / (w * dt)
    g2 = h_s * (np.sin(w * dt / 2) / (w * dt / 2)) ** 2
    mid = slice(40, 360)  # away from the ends (the smoother's edge)
    np.testing.assert_allclose(np.asarray(v[0, mid]), g1 * 3.0 * w * np.cos(w * t[mid]),
                               atol=2e-4)
    np.testing.assert_allclose(np.asarray(a[0, mid]), -g2 * 3.0 * w * w * np.sin(w * t[mid]),
                               atol=2e-4)
    assert np.isnan(np.asarray(v[0, 0])) and np.isnan(np.asarray(a[0, -1]))


def test_eq19_with_spline_derivatives_keeps_most_of_the_gain_in_a_turbulent_field():
    """In a gusty field sampled at 2 Hz, Eq. 19 with the position spline's z', z'' beats both
    the conventional retrieval and Eq. 19 with backward differences (measured here: RMS
    0.12 m/s against 0.48 conventional and 0.33 with backward differences; 0.06 with the
    simulated z', z'')."""
    rng = np.random.default_rng(3)
    nt, nz = 3000, 13
    uvw = rng.normal(size=(nt, nz, 3)).cumsum(axis=0) * 0.15
    uvw -= uvw.mean(axis=0)
    uvw[..., 0] += np.linspace(5.0, 20.0, nz)
    g = wind.GriddedWind(jnp.asarray(uvw), jnp.asarray(0.0), jnp.asarray(0.1),
                         jnp.asarray(0.0), jnp.asarray(50.0))
    tr = run("point", g, times=np.linspace(0, 200, 12), n_save=140)
    st = sampling.sample(tr, "true")

    def rms(der):
        s = sampling.sample(tr, der)
        w_ = ret.vertical("eq19", s.vz, s.az, 0.61, C.MASS, C.RHO_TUNNEL, C.AREA, C.G)
        ok = np.asarray(s.valid & st.valid)
        return float(np.sqrt(np.mean(np.asarray(w_ - st.w)[ok] ** 2)))

    wc = ret.vertical("conventional", st.vz, st.az, 0.61, C.MASS, C.RHO_TUNNEL, C.AREA, C.G)
    conv = float(np.sqrt(np.mean(np.asarray(wc - st.w)[np.asarray(st.valid)] ** 2)))
    assert rms("spline") < 0.4 * conv
    assert rms("spline") < 0.5 * rms("fd")
