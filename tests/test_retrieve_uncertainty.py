"""Issue 23: the retrieved w's stated uncertainty is honest. Monte Carlo on synthetic sondes
whose drag, sensor bias, air motion and GPS noise are drawn from known distributions
(`dropjax.retrieve.coverage`; scripts/retrieve_coverage.py runs it at 2,000 sondes)."""
import numpy as np
import pytest

from dropjax import fall
from dropjax.retrieve import RetrieveSettings, retrieve_sonde, smooth_and_derivative
from dropjax.retrieve import uncertainty as unc
from dropjax.retrieve.coverage import coverage, synthetic_batch

LAW = fall.DragLaw.make(0.91, 0.22, reynolds=True)
COV = [[2.5e-4, 4.1e-4], [4.1e-4, 2.7e-3]]


def _run(n, cov, seed, **kw):
    dss, truths = synthetic_batch(n, LAW, cov, seed=seed, z0_range=(1500.0, 3000.0), **kw)
    st = RetrieveSettings(p_sigma_pa=kw.get("p_sigma_pa", 40.0), t_sigma_k=kw.get("t_sigma_k", 0.2))
    rows = [retrieve_sonde(d, LAW, cov, st, scatter_sd_log_cd=kw["scatter_sd_log_cd"])
            for d in dss]
    return rows, truths


def test_residual_fraction_and_noise_estimate_match_monte_carlo():
    """White noise of known SD on a smooth signal: the share of its variance left about the
    spline is `residual_fraction`, and `estimate_noise` returns the SD (4 Hz and 2 Hz; 8,000
    or more samples: the variance is measured to 1.6 %, the tolerance is 3 of that)."""
    rng = np.random.default_rng(3)
    for h, sd in ((0.25, 0.3), (0.5, 0.1)):
        t = np.arange(0.0, 4000.0, h)
        y = -15.0 + 2.0 * np.sin(2 * np.pi * t / 120.0) + rng.normal(0.0, sd, t.size)
        f, _ = smooth_and_derivative(t, y, 5.0)
        r = (y - f)[40:-40]
        assert np.var(r) / sd ** 2 == pytest.approx(unc.residual_fraction(5.0, h), rel=0.05)
        est, corr = unc.estimate_noise(t, y - f, 5.0)
        assert est == pytest.approx(sd, rel=0.05)
        assert corr == pytest.approx(h, rel=0.3)   # white: one spacing


def test_noise_dominated_coverage_is_nominal_per_sample():
    """GPS noise 0.6 m/s, no drag or density error: samples are nearly independent, so the
    per-sample coverage is measured to ~0.4 points: within 3 points of 68.3 % and 95 %."""
    rows, truths = _run(30, None, 1, scatter_sd_log_cd=0.0, vz_noise_ms=0.6, p_sigma_pa=0.0,
                        t_sigma_k=0.0)
    c = coverage(rows, truths, methods=("eq19",))["eq19"]
    assert abs(c["sample_inside_68"] - 0.683) < 0.03, c
    assert abs(c["sample_inside_95"] - 0.95) < 0.03, c
    est = np.median([r["info"]["vz_sigma_ms"] for r in rows])
    assert est == pytest.approx(0.6, rel=0.05)


def test_drag_scatter_error_is_one_number_per_fall_with_the_stated_sd():
    """Drag law covariance and one sonde's scatter (SD 0.064 in log CD), little noise: each
    sonde's w error is its own drag error times dV/dlog CD, the same draw for the whole fall
    (correlation along the fall ~1), and the standardised per-sonde error has SD 1 (chi-square:
    the SD of 120 draws is within 3 x 1/sqrt(2 x 120) = 0.19 of 1)."""
    rows, truths = _run(120, COV, 2, scatter_sd_log_cd=0.064, vz_noise_ms=0.02)
    zs, corr = [], []
    for r, tr in zip(rows, truths):
        e = r["w_eq19_no_accel"] - np.interp(r["t"], tr["t"], tr["w"])
        s = r["w_sigma_eq19_no_accel"]
        zs.append(float(np.mean(e / s)))
        half = r["t"].size // 2
        corr.append(np.sign(np.mean(e[:half])) == np.sign(np.mean(e[half:])))
    zs = np.asarray(zs)
    assert abs(np.std(zs) - 1.0) < 0.19, np.std(zs)
    assert np.mean(corr) > 0.95        # one error for the fall: both halves share its sign


def test_reinsch_spline_is_scipys_smoothing_spline():
    """The banded Reinsch solve minimises the same criterion as SciPy's
    make_smoothing_spline: the same values and derivatives on an irregular noisy record."""
    from scipy.interpolate import make_smoothing_spline

    from dropjax.retrieve.derivatives import reinsch
    from dropjax.smoothing import lam_for_scale

    rng = np.random.default_rng(0)
    t = np.cumsum(rng.uniform(0.2, 0.3, 1500))
    y = np.sin(t / 20.0) + rng.normal(0.0, 0.3, t.size)
    lam = lam_for_scale(5.0, 0.25)
    spl = make_smoothing_spline(t, y, lam=lam)
    f, d = reinsch(t, y, lam)
    np.testing.assert_allclose(f, spl(t), atol=1e-9)
    np.testing.assert_allclose(d, spl.derivative()(t), atol=1e-9)


def test_gps_spikes_are_removed_and_the_rest_keeps_its_coverage():
    """10 isolated spikes of +-6 m/s on a record with 0.3 m/s white noise: exactly those 10
    leave (the 6-sigma rule has a Gaussian false rate of 2e-9; a spike keeps ~3/4 of itself in
    the residual, 4.3 m/s against a threshold of 1.8), and the per-sample coverage of the rest
    stays nominal within 3 points."""
    dss, truths = synthetic_batch(6, LAW, None, seed=5, z0_range=(3000.0, 4000.0),
                                  scatter_sd_log_cd=0.0, vz_noise_ms=0.3, p_sigma_pa=0.0,
                                  t_sigma_k=0.0)
    rng = np.random.default_rng(9)
    st = RetrieveSettings(p_sigma_pa=0.0, t_sigma_k=0.0)
    rows = []
    for ds in dss:
        vz = ds["vz"].values.copy()
        k = 100 + 40 * np.arange(10) + rng.integers(0, 20, 10)    # isolated, as GPS spikes
        vz[k] += rng.choice([-6.0, 6.0], 10)
        ds["vz"] = (("time",), vz, dict(ds["vz"].attrs))
        r = retrieve_sonde(ds, LAW, None, st, scatter_sd_log_cd=0.0)
        assert r["info"]["n_spikes_removed"] == 10
        rows.append(r)
    c = coverage(rows, truths, methods=("eq19",))["eq19"]
    assert abs(c["sample_inside_68"] - 0.683) < 0.03, c
