"""The spline smoothing filter of Franklin, Ooyama & Lord (1987), k = 2.

Two implementations of the same variational filter:

- `smooth_profile` (reference): the continuous cubic smoothing spline in height,
  via scipy (below).
- `smooth_series` (used by the pipeline, jit/vmap-able JAX): its discrete form on
  the 2 Hz time series, minimising sum_i w_i (y_i - f_i)^2 + lam sum_j (D2 f)_j^2
  with D2 the second difference (the Whittaker-Henderson smoother, whose continuous
  limit is the k = 2 spline). Its response to a sinusoid of period P is
  1 / (1 + lam (2 sin(pi dt / P))^4), so lam = (2 sin(pi dt / T))^-4 puts the half
  response at the filter period T; the pipeline sets T = L / |mean fall speed| of each
  profile, i.e. the spatial scale L (60 m at 12 m/s is the paper's "5 s" filter).
  Masked samples (weight 0: after landing, before the first difference) are filled
  by the penalty and ignored. Tested against the reference spline.

FOL87 fit a cubic spline to a profile while penalising its k-th derivative, so
that the fit acts as a low-pass filter of a chosen scale. With k = 2 that is the
cubic smoothing spline minimising

    sum_i (y_i - f(z_i))^2 + lam * integral f''(z)^2 dz,

which we solve with `scipy.interpolate.make_smoothing_spline` (a well-kept
implementation of exactly this problem). For samples spaced h apart the filter's
response to a sinusoid of wavenumber k is 1 / (1 + lam h k^4) (the sum over
samples is (1/h) times the integral); we define the filter scale L as the
wavelength of half response, so lam = (L / 2 pi)^4 / h,
with h the profile's mean sample spacing. The paper used L = 60 m (5 s at
12 m/s). Tested: a sinusoid of wavelength L keeps half its amplitude.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np


def lam_for_scale(scale: float, spacing: float) -> float:
    """The penalty weight whose half-response wavelength is `scale` (same units as `spacing`)."""
    return (scale / (2.0 * np.pi)) ** 4 / spacing


def smooth_profile(z: np.ndarray, y: np.ndarray, scale: float) -> np.ndarray:
    """Smooth one profile `y(z)` (any order of z; NaNs ignored) with filter scale `scale` (m).

    Returns the smoothed values at the input heights (NaN where the input was NaN or
    where fewer than 5 finite samples exist).
    """
    z = np.asarray(z, float)
    y = np.asarray(y, float)
    out = np.full_like(y, np.nan)
    ok = np.isfinite(z) & np.isfinite(y)
    if ok.sum() < 5 or scale <= 0:
        if scale <= 0:
            out[ok] = y[ok]
        return out
    order = np.argsort(z[ok])
    zs, ys = z[ok][order], y[ok][order]
    keep = np.concatenate([[True], np.diff(zs) > 1e-9])  # strictly increasing abscissae
    zs, ys = zs[keep], ys[keep]
    if zs.size < 5:
        return out
    h = (zs[-1] - zs[0]) / (zs.size - 1)
    from scipy.interpolate import make_smoothing_spline  # the reference only: not at import

    spl = make_smoothing_spline(zs, ys, lam=lam_for_scale(scale, h))
    out[ok] = spl(z[ok])
    return out


def lam_for_period(period, dt):
    """Discrete penalty weight whose half-response period is `period` (s) at spacing `dt`."""
    return (2.0 * jnp.sin(jnp.pi * dt / period)) ** -4


def smooth_series(y, weight, lam):
    """Whittaker-Henderson (discrete k = 2 spline) smoothing of one uniformly sampled
    series `y` (n,) with sample weights `weight` (n,; 0 = ignore) and penalty `lam`.
    Pure JAX (vmap over profiles). NaNs in ignored samples are harmless."""
    n = y.shape[-1]
    d2 = jnp.diff(jnp.eye(n, dtype=y.dtype), n=2, axis=0)  # (n-2, n)
    a = jnp.diag(weight) + lam * (d2.T @ d2)
    return jnp.linalg.solve(a, weight * jnp.where(weight > 0, y, 0.0))


def _second_difference_bands(n, dtype):
    """Diagonals 0, 1, 2 of D2^T D2 for the (n-2, n) second-difference matrix D2."""
    a0 = jnp.full((n,), 6.0, dtype).at[jnp.array([0, -1])].set(1.0).at[jnp.array([1, -2])].set(5.0)
    a1 = jnp.full((n - 1,), -4.0, dtype).at[jnp.array([0, -1])].set(-2.0)
    a2 = jnp.ones((n - 2,), dtype)
    return a0, a1, a2


def smooth_series_banded(y, weight, lam):
    """`smooth_series` for a batch (B, n) by a banded (pentadiagonal) Cholesky solve in
    `lax.scan`: O(n) per series instead of O(n^3), vectorised across the batch."""
    b_, n = y.shape
    a0, a1, a2 = _second_difference_bands(n, y.dtype)
    lam = lam[:, None]
    d0 = weight + lam * a0 + 1e-12  # tiny ridge: a series with < 2 valid samples stays finite
    d1 = jnp.pad(lam * a1, ((0, 0), (1, 0)))   # d1[:, i] = A[i-1, i]
    d2 = jnp.pad(lam * a2 * jnp.ones((b_, 1)), ((0, 0), (2, 0)))  # d2[:, i] = A[i-2, i]
    rhs = weight * jnp.where(weight > 0, y, 0.0)

    def fwd(carry, col):
        l0m1, l0m2, l1m1, xm1, xm2 = carry
        a0i, a1i, a2i, bi = col
        l2 = a2i / l0m2
        l1 = (a1i - l2 * l1m1) / l0m1
        l0 = jnp.sqrt(a0i - l1 * l1 - l2 * l2)
        x = (bi - l1 * xm1 - l2 * xm2) / l0
        return (l0, l0m1, l1, x, xm1), (l0, l1, l2, x)

    one, zero = jnp.ones((b_,), y.dtype), jnp.zeros((b_,), y.dtype)
    cols = (d0.T, d1.T, d2.T, rhs.T)
    _, (l0, l1, l2, x) = jax.lax.scan(fwd, (one, one, zero, zero, zero), cols)
    l1n = jnp.concatenate([l1[1:], jnp.zeros((1, b_), y.dtype)])      # L[i+1, i]
    l2n = jnp.concatenate([l2[2:], jnp.zeros((2, b_), y.dtype)])      # L[i+2, i]

    def bwd(carry, col):
        yp1, yp2 = carry
        l0i, l1i, l2i, xi = col
        yi = (xi - l1i * yp1 - l2i * yp2) / l0i
        return (yi, yp1), yi

    _, out = jax.lax.scan(bwd, (zero, zero), (l0, l1n, l2n, x), reverse=True)
    return out.T


@jax.jit
def smooth_profiles_time(y, valid, vz, dt, scale_m):
    """Filter every (drop, sample) profile with spatial scale `scale_m` (m): the period is
    `scale_m` / |mean fall speed| of that profile. Returns NaN where `valid` is False."""
    w = valid.astype(y.dtype)
    speed = jnp.abs(jnp.sum(jnp.where(valid, vz, 0.0), -1) / jnp.maximum(w.sum(-1), 1.0))
    lam = lam_for_period(scale_m / jnp.maximum(speed, 1e-3), dt)
    out = smooth_series_banded(y, w, lam)
    return jnp.where(valid, out, jnp.nan)
