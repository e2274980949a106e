"""Residual spectra of measured falls and the prominence of a spectral peak."""
from __future__ import annotations

import numpy as np
from scipy import signal
from scipy.ndimage import median_filter

from .features import FallSamples

__all__ = ["peak_prominence", "residual_spectrum"]


def residual_spectrum(S: FallSamples, resid, nperseg: int = 128, sondes=None):
    """Mean Welch spectrum (m^2 s^-2 Hz^-1) of the residual over sondes, each resampled on a
    regular grid at its median sampling interval (short gaps interpolated).

    **Arguments:**

    - `S`: the samples; `resid`: one residual per sample (NaN: left out).
    - `nperseg`: Welch segment length (a sonde with fewer finite samples is left out).
    - `sondes`: sonde indices to use (default all).

    **Returns:** `(f_hz, psd, n_sondes)`; `psd` is None when no sonde is long enough. Sondes
    sampled at another rate than the first are not averaged in.
    """
    resid = np.asarray(resid, float)
    specs, f_out, fs_ref = [], None, None
    for s, idx in S.sonde_slices().items():
        if sondes is not None and s not in sondes:
            continue
        t, r = S.t[idx], resid[idx]
        ok = np.isfinite(r)
        t, r = t[ok], r[ok]
        if t.size < nperseg:
            continue
        dt = float(np.median(np.diff(t)))
        if fs_ref is None:
            fs_ref = 1.0 / dt
        elif abs(1.0 / dt - fs_ref) > 1e-6 * fs_ref:
            continue  # a different sampling rate: not averaged together
        grid = np.arange(t[0], t[-1], dt)
        rr = np.interp(grid, t, r)
        f, p = signal.welch(rr, fs=1.0 / dt, nperseg=nperseg, detrend="linear")
        specs.append(p)
        f_out = f
    if not specs:
        return None, None, 0
    return f_out, np.mean(specs, axis=0), len(specs)


def peak_prominence(f, psd, band):
    """The most prominent peak of a spectrum in ``band`` (Hz): prominence is the ratio of the
    PSD to its running median (9 bins, in log). Returns ``(f_peak_hz, prominence)``, or
    ``(None, 0.0)`` when the band holds no frequency of ``f``."""
    logp = np.log(np.maximum(psd, 1e-300))
    background = median_filter(logp, size=9, mode="nearest")
    prom = logp - background
    sel = (f >= band[0]) & (f <= band[1])
    if not sel.any():
        return None, 0.0
    i = np.flatnonzero(sel)[np.argmax(prom[sel])]
    return float(f[i]), float(np.exp(prom[i]))
