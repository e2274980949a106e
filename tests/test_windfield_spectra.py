"""The target model: log law, ESDU 85020, von Karman, u-w co-spectrum, Davenport coherence."""
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import quad

from dropjax.windfield import (COHERENCE_FLOOR, FieldConfig, davenport, esdu85020, heights,
                               mean_profile, normalized_blocks, params_from_config, profiles,
                               sigma_profiles, spectral_matrix, ti_profile, uw_profile,
                               von_karman_u, von_karman_vw)

CFG = FieldConfig()
P64 = params_from_config(CFG, dtype="float64")


@pytest.mark.parametrize("spectrum", [von_karman_u, von_karman_vw])
@pytest.mark.parametrize("sigma, length, speed", [(4.0, 50.0, 20.0), (1.5, 5.0, 30.0)])
def test_von_karman_spectra_integrate_to_the_variance(spectrum, sigma, length, speed):
    # integrate f S(f) in ln f over 32 e-folds around U / L. ESDU's constants are rounded
    # (70.8 for (2 pi 1.339)^2 = 70.78 ...), so the integral is sigma^2 (1 - 1.5e-4).
    def g(s):
        return float(np.exp(s) * spectrum(np.exp(s), sigma, length, speed))
    s0 = np.log(speed / length)
    total = quad(g, s0 - 16, s0 + 16, limit=400, epsabs=1e-12, epsrel=1e-10)[0]
    assert total == pytest.approx(sigma**2, rel=3e-4)


def test_esdu_limits_and_ratios():
    """ESDU 85020 structure: sigma_v/sigma_u -> 0.78 and sigma_w/sigma_u -> 0.55 near the
    ground, xL_v,w = 0.5 xL_u (sigma_v,w / sigma_u)^3, flux -> -u*^2 at the ground."""
    z = jnp.asarray([0.5, 5.0, 100.0, 600.0])
    e = esdu85020(z, P64.ustar, P64.z0, P64.coriolis)
    assert float(e["sigma_v"][0] / e["sigma_u"][0]) == pytest.approx(0.78, abs=1e-5)
    assert float(e["sigma_w"][0] / e["sigma_u"][0]) == pytest.approx(0.55, abs=1e-5)
    ratio_v = np.asarray(e["L_v"] / e["L_u"])
    assert np.allclose(ratio_v, 0.5 * np.asarray(e["sigma_v"] / e["sigma_u"]) ** 3)
    assert float(e["uw"][0]) == pytest.approx(-CFG.ustar**2, rel=1e-3)
    assert float(e["h"]) == pytest.approx(CFG.ustar / (6 * CFG.coriolis))
    assert np.all(np.diff(np.asarray(e["L_u"])) > 0)  # length scale grows with height
    # near-surface sigma_u / u* of ESDU for this Rossby number (7.5 (0.538 + 0.09 ln(z/z0))
    # / (1 + 0.156 ln Ro)) lies in the usual 2.2-2.6 range of neutral surface layers
    assert 2.2 < float(e["sigma_u"][1]) / CFG.ustar < 2.6


def test_profiles_look_like_paper_fig10():
    """Paper Fig. 10: U about 22-25 m/s near the ground and 43-45 m/s at 600 m; TI about
    22-24 % near the ground and 11-12 % at 600 m. Our z0 = 0.08 m, u* = 2.05 m/s, 15 deg N
    give each end within 5 % of those ranges (a pure log law cannot hit all four)."""
    z = np.array([5.0, 600.0])
    u, ti = mean_profile(CFG, z), ti_profile(CFG, z)
    assert 22.0 * 0.95 < u[0] < 25.0 and 43.0 < u[1] < 45.0 * 1.05
    assert 0.22 * 0.95 < ti[0] < 0.24 and 0.11 < ti[1] < 0.12
    assert np.all(np.diff(mean_profile(CFG, heights(CFG))) > 0)
    assert np.all(np.diff(ti_profile(CFG, heights(CFG))) < 0)


def test_uw_cospectrum_integrates_to_the_esdu_flux():
    z = jnp.asarray([5.0, 50.0, 300.0, 600.0])
    prof = profiles(P64, z)
    for i in range(z.shape[0]):
        pick = {k: float(v[i]) if np.ndim(v) else float(v) for k, v in prof.items()}
        def co(s):
            f = np.exp(s)
            su = von_karman_u(f, pick["sigma_u"], pick["L_u"], pick["U"])
            sw = von_karman_vw(f, pick["sigma_w"], pick["L_w"], pick["U"])
            x = f * pick["L_u"] / pick["U"]
            return float(f * pick["gamma0"] * np.sqrt(su * sw) / (1 + CFG.cospec_a * x**2))
        s0 = np.log(pick["U"] / pick["L_w"])
        total = quad(co, s0 - 20, s0 + 14, limit=400, epsrel=1e-10)[0]
        assert total == pytest.approx(pick["uw"], rel=1e-5)
        assert -1.0 < pick["gamma0"] < 0.0  # a valid (and negative) point coherence


def test_resolved_targets_are_the_band_limited_model():
    z = heights(CFG)
    for full, res in zip(sigma_profiles(CFG, z), sigma_profiles(CFG, z, resolved=True)):
        assert np.all(res < full) and np.all(res > 0.85 * full)
    su_full, su_res = sigma_profiles(CFG, z)[0], sigma_profiles(CFG, z, resolved=True)[0]
    assert np.all(su_res > 0.97 * su_full)  # u loses < 3 % of sigma outside 1/T ... 5 Hz
    uw_full, uw_res = uw_profile(CFG, z), uw_profile(CFG, z, resolved=True)
    assert np.all(np.abs(uw_res) < np.abs(uw_full))
    assert np.all(np.abs(uw_res) > 0.9 * np.abs(uw_full))


def test_davenport_coherence():
    z = jnp.asarray([5.0, 10.0, 30.0, 105.0])
    speed = profiles(P64, z)["U"]
    f = jnp.asarray([0.01, 0.1, 1.0])
    coh = np.asarray(davenport(f, z, speed, 10.0))
    assert np.allclose(np.diagonal(coh, axis1=1, axis2=2), 1.0)
    assert np.allclose(coh, np.swapaxes(coh, 1, 2))
    ubar = 0.5 * (float(speed[0]) + float(speed[3]))
    assert coh[1, 0, 3] == pytest.approx(np.exp(-10.0 * 0.1 * 100.0 / ubar), rel=1e-12)


@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_no_subnormal_reaches_lapack(dtype):
    p = params_from_config(CFG, dtype=dtype)
    z = jnp.asarray(heights(CFG), dtype=dtype)
    f = jnp.asarray([2.0, 4.99], dtype=dtype)  # high frequencies: coherence underflows
    for m in normalized_blocks(p, z, f)[1::2]:
        m = np.asarray(m)
        tiny = np.finfo(m.dtype).tiny
        assert not np.any((m != 0) & (np.abs(m) < tiny))
        assert np.any(m == 0) and np.all((m == 0) | (np.abs(m) >= COHERENCE_FLOOR))


def test_spectral_matrix_structure():
    z = jnp.asarray(heights(CFG)[:10])
    f = jnp.asarray([0.05, 0.5])
    s = np.asarray(spectral_matrix(P64, z, f))
    from dropjax.windfield import point_spectra
    suu, svv, sww, co = (np.asarray(x) for x in point_spectra(P64, z, f))
    n = 10
    assert np.allclose(s, np.swapaxes(s, 1, 2))
    assert np.allclose(np.diagonal(s, axis1=1, axis2=2), np.concatenate([suu, svv, sww], 1))
    assert np.allclose(np.diagonal(s[:, :n, 2 * n:], axis1=1, axis2=2), co)  # point u-w
    assert np.all(s[:, :n, n:2 * n] == 0) and np.all(s[:, n:2 * n, 2 * n:] == 0)  # no u-v, v-w


def test_low_frequency_indefiniteness_is_within_psd_tol():
    """Davenport coherence -> 1 while the u-w point coherence varies with height: the target
    matrix is slightly indefinite at the lowest frequencies (documented in coherence.py) and
    positive definite above ~0.035 Hz."""
    z = jnp.asarray(heights(CFG))
    df = 1.0 / (CFG.nt * CFG.dt)
    ratios = []
    for f in (1 * df, 3 * df, 30 * df, 0.05, 0.5, 4.0):
        s = np.asarray(spectral_matrix(P64, z, jnp.asarray([f])))[0]
        lam = np.linalg.eigvalsh(s)
        ratios.append(lam[0] / lam[-1])
    ratios = np.array(ratios)
    assert np.all(ratios > -CFG.psd_tol / 10)
    assert ratios[0] < 0 and np.all(ratios[3:] > 0)


# --- the u-w co-spectrum's shape: Solari-Piccardo type (default) or Kaimal et al. (1972) ---

KAIMAL = FieldConfig(cospectrum="kaimal")
PK64 = params_from_config(KAIMAL, dtype="float64")


def _kaimal_form(f):
    return 14.0 * f / (1.0 + 9.6 * f) ** 2.4


def test_kaimal_form_integrates_to_its_closed_form_and_has_its_slopes():
    total = quad(lambda s: _kaimal_form(np.exp(s)), -40, 40, limit=400, epsrel=1e-12)[0]
    assert total == pytest.approx(14.0 / (9.6 * 1.4), rel=1e-9)  # = 25/24
    from dropjax.windfield.spectra import KAIMAL_TOTAL
    assert KAIMAL_TOTAL == pytest.approx(25.0 / 24.0, rel=1e-14)
    def slope(f):
        return (np.log(_kaimal_form(f * 1.01)) - np.log(_kaimal_form(f))) / np.log(1.01)
    assert slope(1e-6) == pytest.approx(1.0, abs=1e-4)
    # f Co -> f^(1 - 2.4) = f^-1.4, i.e. Co ~ n^-2.4: the fit's asymptote, within 0.07 of
    # Kaimal's inertial-range -4/3 (Co ~ n^-7/3)
    assert slope(1e6) == pytest.approx(-1.4, abs=1e-4)
    assert abs(slope(1e6) - (-4.0 / 3.0)) < 0.07
    # the solari_piccardo tail: f Co ~ f^-8/3 (Co ~ n^-11/3)
    prof = profiles(P64, jnp.asarray([50.0]))
    from dropjax.windfield import point_spectra
    def co(n):
        return float(point_spectra(P64, jnp.asarray([50.0]), jnp.asarray([n]), prof)[3][0, 0])
    sp = (np.log(-1.01e3 * co(1.01e3)) - np.log(-1e3 * co(1e3))) / np.log(1.01)
    assert sp == pytest.approx(-8.0 / 3.0, abs=1e-3)


def _co(p, z, n):
    from dropjax.windfield import point_spectra
    zz = jnp.asarray([z])
    return float(point_spectra(p, zz, jnp.asarray([n]), profiles(p, zz))[3][0, 0])


def _flux(p, z, lo=-25.0, hi=14.0):
    return quad(lambda s: np.exp(s) * _co(p, z, np.exp(s)), lo, hi, limit=800, epsrel=1e-10)[0]


@pytest.mark.parametrize("z", [5.0, 50.0, 600.0])
def test_both_cospectra_integrate_to_the_esdu_flux(z):
    uw = float(profiles(P64, jnp.asarray([z]))["uw"][0])
    assert _flux(P64, z) == pytest.approx(uw, rel=1e-5)
    assert _flux(PK64, z) == pytest.approx(uw, rel=1e-6)
    # Kaimal's shape: -n Co / u*^2 = 14 f / (1 + 9.6 f)^2.4 up to the ESDU flux factor
    speed = float(profiles(P64, jnp.asarray([z]))["U"][0])
    for f in (0.01, 0.1, 1.0):
        n = f * speed / z
        got = -n * _co(PK64, z, n) / (-uw * 24.0 / 25.0)
        assert got == pytest.approx(_kaimal_form(f), rel=1e-9)


def _public_kaimal_suw(f, speed, z, u_star):
    """Transcribed from github.com/FM-Ahmed/Wind-and-waves, Wind/KaimalModel.py (commit
    447425775c675ba4082e4a6c362dcd0c96045eb2), found with the search tool: `fr = f*z/U;
    coeff = u_star**2/f; Suw = -14*fr/(1+9.6*fr)**(2.4); Suw = Suw*coeff`."""
    fr = f * z / speed
    return -14.0 * fr / (1.0 + 9.6 * fr) ** 2.4 * u_star**2 / f


@pytest.mark.parametrize("z", [5.0, 100.0, 600.0])
def test_kaimal_matches_a_public_implementation(z):
    """Ours with <u'w'> = -(25/24) u*^2 (Kaimal's own total) is that implementation's Suw."""
    from dropjax.windfield.spectra import kaimal_uw
    speed, u_star = 30.0, 2.05
    n = np.logspace(-4, 1, 11)
    ours = np.asarray(kaimal_uw(jnp.asarray(n), z, speed, -(25.0 / 24.0) * u_star**2))
    np.testing.assert_allclose(ours, _public_kaimal_suw(n, speed, z, u_star), rtol=1e-12)
    # a variant in the wild: a public MATLAB Mann-model script (found with the search tool; the
    # index did not name its repository) plots the two-sided 7 k (1 + 9.6 k)^(-7/3), i.e. 14 f
    # (1 + 9.6 f)^(-7/3) one-sided, Kaimal's inertial-range exponent instead of the fit's 2.4:
    # the shapes differ by the factor (1 + 9.6 f)^(1/15), under 20 % up to f = 1
    f = np.logspace(-3, 0, 7)
    ratio = (14 * f * (1 + 9.6 * f) ** (-7 / 3)) / _kaimal_form(f)
    np.testing.assert_allclose(ratio, (1 + 9.6 * f) ** (2.4 - 7 / 3), rtol=1e-12)
    assert ratio.max() < 1.2


def test_kaimal_puts_more_flux_above_0p2_hz():
    fr = {}
    for name, p in (("solari_piccardo", P64), ("kaimal", PK64)):
        fr[name] = _flux(p, 50.0, lo=np.log(0.2)) / _flux(p, 50.0)
    # 1.4 % vs 14.8 % of <u'w'> at 50 m lies above 0.2 Hz
    assert fr["solari_piccardo"] == pytest.approx(0.0138, abs=0.001)
    assert fr["kaimal"] == pytest.approx(0.148, abs=0.002)
    assert fr["kaimal"] > 5 * fr["solari_piccardo"]


def test_kaimal_point_coherence_is_valid_and_autospectra_unchanged():
    from dropjax.windfield import point_spectra
    z = jnp.asarray(heights(KAIMAL))
    n = jnp.asarray(np.logspace(-5, np.log10(5.0), 400))
    sk = point_spectra(PK64, z, n)
    ss = point_spectra(P64, z, n)
    for a, b in zip(sk[:3], ss[:3]):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    gamma = np.abs(np.asarray(sk[3])) / np.sqrt(np.asarray(sk[0] * sk[2]))
    assert gamma.max() < 0.96 and np.all(np.asarray(sk[3]) < 0)


def test_cospectrum_setting_validates_composes_and_keeps_default_cache_keys():
    import dataclasses
    import hashlib
    import json
    from pathlib import Path

    from hydra import compose, initialize_config_dir
    from hydra.utils import instantiate

    from dropjax.windfield import config_key
    from dropjax.windfield.cache import _NOT_IN_KEY
    from dropjax.windfield.generate import ALGORITHM_VERSION
    with pytest.raises(ValueError, match=r"FieldConfig\.cospectrum.*cospectrum='von_karman'"):
        FieldConfig(nt=1024, cospectrum="von_karman")
    base = FieldConfig(nt=1024)
    assert "cospectrum" not in base.to_dict() and FieldConfig(**base.to_dict()) == base
    # the key of a default config is the one computed before the option existed
    d = {k: v for k, v in dataclasses.asdict(base).items()
         if k not in _NOT_IN_KEY and k != "cospectrum"}
    d["decay"] = list(base.decay)
    d["algorithm_version"] = ALGORITHM_VERSION
    assert config_key(base) == hashlib.sha256(json.dumps(d, sort_keys=True).encode()).hexdigest()
    kai = base.replace(cospectrum="kaimal")
    assert config_key(kai) != config_key(base) and FieldConfig(**kai.to_dict()) == kai
    configs = Path(__file__).resolve().parents[1] / "configs"
    with initialize_config_dir(config_dir=str(configs), version_base=None):
        node = compose(overrides=["+field=small", "++field.cospectrum=kaimal"])
    cfg = instantiate(node.field, _convert_="all")
    assert cfg.cospectrum == "kaimal" and params_from_config(cfg).kaimal == 1.0
    assert params_from_config(base).kaimal == 0.0
