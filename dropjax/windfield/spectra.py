"""Target point statistics: log-law mean, ESDU 85020 turbulence, von Karman and u-w spectra.

All functions are pure `jax.numpy` (differentiable in every parameter, usable under `jit`);
they follow the dtype of their inputs. Heights `z` in m, frequencies `n` in Hz, one-sided
spectra in (m/s)^2 / Hz, so that the integral over 0 < n < infinity is the variance.

Formulas (ESDU 85020, neutral, strong winds; h = u*/(6 f), eta = 1 - z/h, Ro = u*/(f z0)):

- sigma_u = 7.5 eta u* (0.538 + 0.09 ln(z/z0))^(eta^16) / (1 + 0.156 ln Ro)   (eq. 4.2)
- sigma_v / sigma_u = 1 - 0.22 cos^4(pi z / 2h), sigma_w / sigma_u = 1 - 0.45 cos^4(pi z / 2h)
- xL_u = A^(3/2) (sigma_u/u*)^3 z / (2.5 K_z^(3/2) (1 - z/h)^2 (1 + 5.75 z/h)),
  A = 0.115 (1 + 0.315 (1 - z/h)^6)^(2/3), K_z = 0.19 - (0.19 - K_0) exp(-B (z/h)^N),
  K_0 = 0.39 Ro^-0.11, B = 24 Ro^0.155, N = 1.24 Ro^0.008                  (eqs. A2.14-A2.21)
- xL_v = 0.5 xL_u (sigma_v/sigma_u)^3, xL_w = 0.5 xL_u (sigma_w/sigma_u)^3
- <u'w'> = -u*^2 (1 - 2 z/h)                                              (eq. 4.7)

Von Karman (1948) spectra in ESDU's form, x = n xL / U:
n S_u / sigma_u^2 = 4 x / (1 + 70.8 x^2)^(5/6),
n S_v,w / sigma^2 = 4 x (1 + 755.2 x^2) / (1 + 283.2 x^2)^(11/6).

u-w co-spectrum, `FieldConfig.cospectrum` (S_uv = S_vw = 0: mean wind along x, lateral symmetry);
both are scaled at each height so that the integral of Co_uw over all frequencies is the ESDU
<u'w'>, so only the shape in frequency differs:

- `solari_piccardo` (default; an assumption: the form and a = 0.4 are from memory of Solari &
  Piccardo 2001, whose paper could not be checked here): a point coherence,
  Co_uw = Gamma sqrt(S_u S_w), Gamma = gamma0(z) / (1 + a (n xL_u / U)^2), gamma0(z) from the
  flux. Its tail falls as n^-11/3 (n^-5/3 of sqrt(S_u S_w) times n^-2).
- `kaimal`: Kaimal et al. (1972, QJRMS 98, 563), neutral surface layer,
  -n Co_uw / u*^2 = 14 f / (1 + 9.6 f)^2.4, f = n z / U, whose integral over all n is
  u*^2 14 / (9.6 x 1.4) = (25/24) u*^2; we use Co_uw = <u'w'>_ESDU (24/25) 14 (z/U) /
  (1 + 9.6 f)^2.4. Its tail falls as n^-2.4 (Kaimal's inertial-range law is n^-7/3). Form and
  constants as in public implementations, e.g. `Suw = -14*fr/(1+9.6*fr)**(2.4)` times u*^2/f,
  fr = f z/U (github.com/FM-Ahmed/Wind-and-waves, Wind/KaimalModel.py), and the reference curve
  `14 n (1 + 9.6 n)^-2.4` of n|Co_uw|/u*^2 in E. Cheynet's `fit_and_plot_spectra.m` (Cheynet et
  al. 2018, BLM 169, 429; the repository of that file was not identified here).
"""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

KAPPA = 0.4  # von Karman constant
KAIMAL_TOTAL = 14.0 / (9.6 * 1.4)  # integral of 14 f / (1 + 9.6 f)^2.4 over ln f (= 25/24)


class SpectralParams(NamedTuple):
    """The differentiable parameters of the target model (a pytree of scalars / arrays).

    - `ustar`: friction velocity, m/s.   - `z0`: roughness length, m.
    - `coriolis`: Coriolis parameter f, 1/s.   - `decay`: (3,) Davenport decays C_u, C_v, C_w.
    - `decay_uw`: decay of the u-w cross-coherence.   - `cospec_a`: u-w point-coherence coefficient.
    - `kaimal`: 1.0 selects Kaimal's u-w co-spectrum, 0.0 (default) the Solari-Piccardo type
      (a switch, not a weight: values other than 0 and 1 mean 0 below 0.5 and 1 above).
    """

    ustar: jnp.ndarray
    z0: jnp.ndarray
    coriolis: jnp.ndarray
    decay: jnp.ndarray
    decay_uw: jnp.ndarray
    cospec_a: jnp.ndarray
    kaimal: jnp.ndarray | float = 0.0


def params_from_config(cfg, dtype=None) -> SpectralParams:
    """`SpectralParams` from a `FieldConfig` (arrays of `dtype`, default the config's)."""
    dtype = dtype or cfg.dtype
    duw = cfg.decay_uw if cfg.decay_uw is not None else 0.5 * (cfg.decay[0] + cfg.decay[2])
    def a(x):
        return jnp.asarray(x, dtype=dtype)
    kaimal = 1.0 if getattr(cfg, "cospectrum", "solari_piccardo") == "kaimal" else 0.0
    return SpectralParams(a(cfg.ustar), a(cfg.z0), a(cfg.coriolis), a(cfg.decay), a(duw),
                          a(cfg.cospec_a), a(kaimal))


def log_law(z, ustar, z0):
    """Logarithmic mean wind U(z) = (u*/kappa) ln(z / z0), m/s."""
    return ustar / KAPPA * jnp.log(z / z0)


@jax.jit
def esdu85020(z, ustar, z0, coriolis) -> dict:
    """ESDU 85020 standard deviations, length scales and momentum flux at heights `z`.

    **Returns:** dict with `sigma_u, sigma_v, sigma_w` (m/s), `L_u, L_v, L_w` (m, longitudinal
    integral scales xL), `uw` (m^2/s^2) and `h` (m).
    """
    h = ustar / (6.0 * coriolis)
    zh = z / h
    eta = 1.0 - zh
    ro = ustar / (coriolis * z0)
    s_u = (ustar * 7.5 * eta * (0.538 + 0.09 * jnp.log(z / z0)) ** (eta**16)
           / (1.0 + 0.156 * jnp.log(ro)))
    c4 = jnp.cos(0.5 * jnp.pi * zh) ** 4
    rv, rw = 1.0 - 0.22 * c4, 1.0 - 0.45 * c4
    a = 0.115 * (1.0 + 0.315 * eta**6) ** (2.0 / 3.0)
    k0, b, n = 0.39 * ro**-0.11, 24.0 * ro**0.155, 1.24 * ro**0.008
    kz = 0.19 - (0.19 - k0) * jnp.exp(-b * zh**n)
    l_u = a**1.5 * (s_u / ustar) ** 3 * z / (2.5 * kz**1.5 * eta**2 * (1.0 + 5.75 * zh))
    return dict(sigma_u=s_u, sigma_v=s_u * rv, sigma_w=s_u * rw, L_u=l_u, L_v=0.5 * l_u * rv**3,
                L_w=0.5 * l_u * rw**3, uw=-(ustar**2) * (1.0 - 2.0 * zh), h=h)


def von_karman_u(n, sigma, length, speed):
    """Longitudinal von Karman spectrum S_u(n), (m/s)^2/Hz."""
    x = n * length / speed
    return 4.0 * sigma**2 * (length / speed) / (1.0 + 70.8 * x**2) ** (5.0 / 6.0)


def von_karman_vw(n, sigma, length, speed):
    """Lateral / vertical von Karman spectrum S_v(n) or S_w(n), (m/s)^2/Hz."""
    x = n * length / speed
    shape = (1.0 + 755.2 * x**2) / (1.0 + 283.2 * x**2) ** (11.0 / 6.0)
    return 4.0 * sigma**2 * (length / speed) * shape


def _uw_shape(n, prof, a):
    """sqrt(S_u S_w) / (1 + a (n L_u/U)^2): the co-spectrum before the gamma0 factor."""
    su = von_karman_u(n, prof["sigma_u"], prof["L_u"], prof["U"])
    sw = von_karman_vw(n, prof["sigma_w"], prof["L_w"], prof["U"])
    return jnp.sqrt(su * sw) / (1.0 + a * (n * prof["L_u"] / prof["U"]) ** 2)


def kaimal_uw(n, z, speed, uw):
    """Kaimal et al. (1972) u-w co-spectrum scaled to the flux `uw`, (m/s)^2/Hz.

    **Arguments:** `n` frequencies (Hz), `z` heights (m), `speed` mean wind U(z) (m/s), `uw` the
    flux <u'w'> (m^2/s^2) it integrates to over 0 < n < infinity.

    **Returns:** Co_uw = uw 14 (z/U) / (1 + 9.6 n z/U)^2.4 / (25/24), i.e. -n Co_uw / u*^2 =
    14 f / (1 + 9.6 f)^2.4 when uw = -(25/24) u*^2.
    """
    tz = z / speed
    return uw * (14.0 / KAIMAL_TOTAL) * tz / (1.0 + 9.6 * n * tz) ** 2.4


@jax.jit
def profiles(params: SpectralParams, z) -> dict:
    """Mean speed, ESDU statistics and the u-w normalisation gamma0 at heights `z`.

    gamma0(z) = <u'w'>_ESDU / integral of sqrt(S_u S_w) / (1 + a (n L_u/U)^2) dn, integrated by
    the trapezoid rule in ln(n) over 12 decades around U / L_w (relative error < 1e-6); the
    Solari-Piccardo normalisation (`kaimal_uw` is normalised in closed form).

    **Returns:** the dict of `esdu85020` plus `U` and `gamma0`.
    """
    prof = esdu85020(z, params.ustar, params.z0, params.coriolis)
    prof["U"] = log_law(z, params.ustar, params.z0)
    s = jnp.linspace(-7.0, 5.0, 1201, dtype=jnp.result_type(z))
    n = (prof["U"] / prof["L_w"])[None, :] * 10.0 ** s[:, None]
    integrand = n * _uw_shape(n, prof, params.cospec_a) * jnp.log(10.0)
    integral = jnp.sum(0.5 * (integrand[1:] + integrand[:-1]) * jnp.diff(s)[:, None], axis=0)
    prof["gamma0"] = prof["uw"] / integral
    return prof


@jax.jit
def point_spectra(params: SpectralParams, z, n, prof=None):
    """Auto-spectra and u-w co-spectrum at frequencies `n` (nf,) and heights `z` (nz,).

    `params.kaimal` selects the co-spectrum's shape (see the module docstring); both integrate
    to the ESDU <u'w'>.

    **Returns:** `(S_uu, S_vv, S_ww, Co_uw)`, each (nf, nz).
    """
    prof = profiles(params, z) if prof is None else prof
    nn = n[:, None]
    suu = von_karman_u(nn, prof["sigma_u"], prof["L_u"], prof["U"])
    svv = von_karman_vw(nn, prof["sigma_v"], prof["L_v"], prof["U"])
    sww = von_karman_vw(nn, prof["sigma_w"], prof["L_w"], prof["U"])
    co = prof["gamma0"] * _uw_shape(nn, prof, params.cospec_a)
    co_k = kaimal_uw(nn, z[None, :], prof["U"], prof["uw"])
    co = jnp.where(jnp.asarray(params.kaimal) > 0.5, co_k, co)
    return suu, svv, sww, co
