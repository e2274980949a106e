"""Streaming synthesis driver: frequency chunks -> Fourier coefficients -> inverse FFT.

Frequencies are the FFT bins f_k = k df, df = 1 / (nt dt), k = 1 ... nt/2 - 1; the mean (k = 0)
and Nyquist bins are zero. Every series is therefore periodic over the record with an exactly
zero time mean (the realised mean profile is the target to rounding). Amplitudes are
deterministic and phases random (the spectral representation), so a series' variance is the
resolved target sum_k S_ii(f_k) df plus random cross terms between modes that share a
frequency; those scatter the realised sigma by a few per cent over 1.8 h (~10 % over 14 min),
as any finite record of the target process would. With `match_power` (the default) each
series' power in each frequency band is then scaled to the resolved target (`matching.py`), so
the realised variance and TI are the target exactly.

The chunk kernels are jitted pure functions of the key and the `SpectralParams`; this driver
loops over chunks in Python, so only one chunk of factors exists at a time, and checks positive
definiteness between chunks.
"""
from __future__ import annotations

import math
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .fast import cholesky_chunk, interpolated_chunk
from .matching import match_band_power, power_bands, resolved_power
from .pod import pd_tolerance, pod_chunk
from .spectra import SpectralParams, profiles


class Grid(NamedTuple):
    """Static sampling of the field: `nz` heights dz apart (first at dz), `nt` steps of dt."""

    nz: int
    dz: float
    nt: int
    dt: float

    @property
    def nfreq(self) -> int:
        return self.nt // 2 - 1

    @property
    def df(self) -> float:
        return 1.0 / (self.nt * self.dt)

    def heights(self) -> np.ndarray:
        return self.dz * (np.arange(self.nz) + 1.0)


class NotPositiveDefiniteError(ValueError):
    """The cross-spectral matrix is not positive definite at some frequency."""


class _Progress:
    """Frequencies done so far on a `dropjax.progress` bar (absolute counts in, steps out)."""

    def __init__(self, label: str, total: int, enabled: bool):
        from .. import progress

        self.bar = progress.bar(total=total, desc=label, unit="freq", disable=not enabled)

    def update(self, done: int):
        self.bar.update(max(0, min(done, self.bar.total) - self.bar.n))
        if done >= self.bar.total:
            self.bar.close()


def _is_tracer(x) -> bool:
    return isinstance(x, jax.core.Tracer)


def _raise(k: int, df: float, detail: str):
    raise NotPositiveDefiniteError(
        f"cross-spectral matrix is not positive definite at f = {k * df:.6g} Hz (bin k={k}); "
        f"{detail}; check decay, decay_uw and cospec_a")


class _Ledger:
    """Positive-definiteness bookkeeping across chunks (skipped under tracing)."""

    def __init__(self, psd_tol: float, rounding: float, df: float):
        self.psd_tol, self.rounding, self.df = psd_tol, rounding, df
        self.info = {"psd_min_ratio": 1.0, "psd_clipped_bins": 0, "pod_fallback_bins": 0}

    def pod(self, ratio, k0: int, keep: int):
        """Record eigenvalue ratios of bins k0 ... k0 + keep - 1; raise beyond the tolerance."""
        if _is_tracer(ratio):
            return
        r = np.asarray(ratio)[:keep]
        self.info["psd_min_ratio"] = min(self.info["psd_min_ratio"], float(r.min()))
        self.info["psd_clipped_bins"] += int(np.sum(r < -self.rounding))
        bad = np.flatnonzero(r < -self.psd_tol)
        if bad.size:
            _raise(k0 + int(bad[0]), self.df,
                   f"lambda_min / lambda_max = {r[bad[0]]:.3g} < -psd_tol = {-self.psd_tol:g}")


def _pod_fallback(c_v, c_uw, ok, k0: int, ledger: _Ledger, pod, width: int = 32):
    """Replace the bins of a chunk where Cholesky failed by POD, in windows of `width` bins."""
    failed = np.flatnonzero(~ok)
    covered = -1
    for i in failed:
        if i <= covered:
            continue
        p_v, p_uw, ratio = pod(k0 + int(i), width)
        n = min(width, ok.size - int(i))
        ledger.pod(ratio, k0 + int(i), n)
        sel = ~ok[i:i + n]
        idx = int(i) + np.flatnonzero(sel)
        c_v = c_v.at[idx].set(p_v[:n][sel])
        c_uw = c_uw.at[idx].set(p_uw[:n][sel])
        ledger.info["pod_fallback_bins"] += int(sel.sum())
        covered = int(i) + n - 1
    return c_v, c_uw


def synthesize(key, params: SpectralParams, grid: Grid, method: str = "pod", *, chunk: int = 256,
               anchor_every: int = 64, anchor_dlogf: float = 0.05, psd_tol: float = 1e-3,
               match_power: bool = True, progress: bool = False, info: dict | None = None):
    """Fluctuations u', v', w' of one field realisation.

    **Arguments:** `key` a JAX PRNG key; `params` spectral parameters (their dtype sets the
    arithmetic); `grid`; `method` "pod" or "fast"; `chunk` bins per factorisation batch;
    `anchor_every`, `anchor_dlogf` the fast method's anchor spacing; `psd_tol` the accepted
    negative-eigenvalue ratio (clipped to 0); `match_power` match each series' power per
    frequency band to the resolved target (`matching.py`); `progress` to stderr; `info` an
    optional dict that receives `psd_min_ratio`, `psd_clipped_bins`, `pod_fallback_bins` and
    `power_factor_min` / `_max` (the band factors applied).

    The fast method factorises bins 1 ... ceil(anchor_every / anchor_dlogf) exactly by
    Cholesky; bins where Cholesky fails (the slightly indefinite lowest frequencies) get the POD
    factor with clipping instead. Anchors start above that band; the field does not depend on
    `chunk`.

    **Returns:** array (3, nz, nt): u', v', w' at heights dz*(k+1) and times dt*n.
    Differentiable in `params` (checked against finite differences; eigh's derivative needs
    distinct eigenvalues, which these matrices have). Raises `NotPositiveDefiniteError` (a
    `ValueError`) naming the frequency.
    """
    dtype = params.ustar.dtype
    z = jnp.asarray(grid.heights(), dtype=dtype)
    df = jnp.asarray(grid.df, dtype=dtype)
    nz, kmax = grid.nz, grid.nfreq
    key_v, key_uw = jax.random.fold_in(key, 1), jax.random.fold_in(key, 2)
    prof = profiles(params, z)  # per-height targets, once (kept out of the chunk kernels)
    ledger = _Ledger(psd_tol, pd_tolerance(2 * nz, dtype), grid.df)
    bar = _Progress(f"windfield[{method}]", kmax, progress)
    traced = any(_is_tracer(leaf) for leaf in jax.tree_util.tree_leaves(params))
    k_exact = kmax if method == "pod" else min(kmax, math.ceil(anchor_every / anchor_dlogf))
    size = min(chunk, k_exact)
    groups = max(1, chunk // anchor_every)
    pad = max(size, groups * anchor_every)  # room for the last chunk's overhang
    cdt = jnp.result_type(dtype, jnp.complex64)
    c_v = jnp.zeros((kmax + pad, nz), dtype=cdt)
    c_uw = jnp.zeros((kmax + pad, 2 * nz), dtype=cdt)
    for k0 in range(1, k_exact + 1, size):
        keep = min(size, k_exact + 1 - k0)
        if method == "pod":
            x_v, x_uw, ratio = pod_chunk(params, prof, z, df, k0, key_v, key_uw, size=size)
            ledger.pod(ratio, k0, keep)
        else:
            x_v, x_uw, ok = cholesky_chunk(params, prof, z, df, k0, key_v, key_uw, size=size,
                                           safe=traced)
            if traced:  # unknown which bins fail: carry the POD factor for all of them
                p_v, p_uw, _ = pod_chunk(params, prof, z, df, k0, key_v, key_uw, size=size)
                x_v = jnp.where(ok[:, None], x_v, p_v)
                x_uw = jnp.where(ok[:, None], x_uw, p_uw)
            else:
                pod = partial(pod_chunk, params, prof, z, df, key_v=key_v, key_uw=key_uw)
                x_v, x_uw = _pod_fallback(x_v, x_uw, np.asarray(ok)[:keep], k0, ledger,
                                          lambda k, n: pod(k, size=n))
        c_v, c_uw = _write(c_v, c_uw, x_v, x_uw, k0 - 1)  # overhang is overwritten or trimmed
        bar.update(k0 + keep - 1)
    k_start = k_exact + 1
    for j0 in range(0, math.ceil((kmax + 1 - k_start) / anchor_every), groups):
        x_v, x_uw, ok = interpolated_chunk(params, prof, z, df, k_start, j0, key_v, key_uw,
                                           width=anchor_every, groups=groups)
        first = k_start + j0 * anchor_every
        if not traced and not bool(np.all(np.asarray(ok))):
            k_bad = first + int(np.flatnonzero(~np.asarray(ok))[0]) * anchor_every
            _, _, ratio = pod_chunk(params, prof, z, df, k_bad, key_v, key_uw, size=1)
            ledger.pod(ratio, k_bad, 1)
            _raise(k_bad, grid.df, "Cholesky failed at an interpolation anchor (indefinite "
                   "within psd_tol); use method='pod' or raise anchor_every / anchor_dlogf")
        c_v, c_uw = _write(c_v, c_uw, x_v, x_uw, first - 1)
        bar.update(min(kmax, first + groups * anchor_every - 1))
    bar.update(kmax)  # done (closes the bar)
    x, g_v, g_uw = _finish(c_v, c_uw, params, prof, z, df, nt=grid.nt, kmax=kmax,
                           match=match_power)
    if match_power and not traced:
        g = np.concatenate([np.asarray(g_v).ravel(), np.asarray(g_uw).ravel()])
        ledger.info.update(power_factor_min=float(g.min()), power_factor_max=float(g.max()))
    if info is not None:
        info.update(ledger.info)
    return x


def _write_impl(c_v, c_uw, x_v, x_uw, start):
    put = jax.lax.dynamic_update_slice_in_dim
    return put(c_v, x_v, start, axis=0), put(c_uw, x_uw, start, axis=0)


# In place (donated buffers): a copying update of the whole coefficient array per chunk cost
# ~4 s of memory traffic for the paper field. Under tracing (gradients) nothing is donated.
_write_inplace = jax.jit(_write_impl, donate_argnums=(0, 1))
_write_traced = jax.jit(_write_impl)


def _write(c_v, c_uw, x_v, x_uw, start):
    """Write chunk coefficients into the preallocated arrays at row `start`."""
    traced = any(_is_tracer(a) for a in (c_v, c_uw, x_v, x_uw))
    return (_write_traced if traced else _write_inplace)(c_v, c_uw, x_v, x_uw, start)


@partial(jax.jit, static_argnames=("nt", "kmax", "match"))
def _finish(c_v, c_uw, params, prof, z, df, *, nt: int, kmax: int, match: bool):
    """Trim, optionally match band power, and inverse-FFT to (3, N, nt) series."""
    c_v, c_uw = c_v[:kmax], c_uw[:kmax]
    g_v = g_uw = jnp.ones((1,), dtype=z.dtype)
    if match:
        p_v, p_uw = resolved_power(params, z, df, prof, kmax=kmax)
        bands = power_bands(kmax)
        c_v, g_v = match_band_power(c_v, p_v, bands)
        c_uw, g_uw = match_band_power(c_uw, p_uw, bands)
    nz = z.shape[0]
    coeffs = jnp.stack([c_uw[:, :nz].T, c_v.T, c_uw[:, nz:].T])  # (3, N, K)
    zero = jnp.zeros((3, nz, 1), dtype=coeffs.dtype)
    spec = jnp.concatenate([zero, coeffs, zero], axis=2)  # bins 0 ... nt/2
    scale = jnp.sqrt(2.0 * df) * (nt / 2)
    return jnp.fft.irfft(spec * scale, n=nt, axis=-1), g_v, g_uw
