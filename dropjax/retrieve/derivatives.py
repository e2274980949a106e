"""Derivatives of a measured GPS track: the smoothing spline of FOL87 in time (NumPy/SciPy).

A measured record is irregular (2 or 4 Hz, dropouts). Each contiguous segment (no gap longer
than `max_gap_s`) gets the cubic smoothing spline minimising
sum_i (y_i - f(t_i))^2 + lam integral f''(t)^2 dt (`scipy.interpolate.make_smoothing_spline`,
the k = 2 filter of Franklin, Ooyama & Lord 1987, as `dropjax.smoothing` uses in height), with
lam set so that its half response is at the period `period_s` (`smoothing.lam_for_scale`);
its first derivative is the velocity, the derivative of the smoothed velocity the
acceleration. Segments too short for a spline (< 8 samples) give NaN.

The white-noise gain of the derivative, for noise sigma at spacing h and the spline's response
H(w) = 1 / (1 + (w / w_c)^4), w_c = 2 pi / period: sigma_d^2 = sigma^2 (h / pi) integral_0^inf
w^2 H^2 dw = sigma^2 (h / pi) (pi / (8 sqrt 2)) w_c^3 (`derivative_noise_gain`).
"""
from __future__ import annotations

import numpy as np
from scipy.interpolate import make_smoothing_spline

from ..smoothing import lam_for_scale

__all__ = ["segments", "smooth_and_derivative", "derivative_noise_gain"]


def segments(t: np.ndarray, ok: np.ndarray, max_gap_s: float) -> list[np.ndarray]:
    """Index arrays of the contiguous runs of `ok` samples with no time gap > `max_gap_s`."""
    idx = np.flatnonzero(ok)
    if idx.size == 0:
        return []
    breaks = np.flatnonzero(np.diff(t[idx]) > max_gap_s) + 1
    return [s for s in np.split(idx, breaks) if s.size]


def smooth_and_derivative(t, y, period_s: float, max_gap_s: float = 2.0):
    """`(f, df/dt)` of `y(t)` at every sample (NaN where `y` is NaN or its segment is too
    short), through the smoothing spline of half-response period `period_s` per segment."""
    t = np.asarray(t, float)
    y = np.asarray(y, float)
    f = np.full(y.shape, np.nan)
    d = np.full(y.shape, np.nan)
    for seg in segments(t, np.isfinite(y) & np.isfinite(t), max_gap_s):
        ts, ys = t[seg], y[seg]
        keep = np.concatenate([[True], np.diff(ts) > 1e-9])
        seg, ts, ys = seg[keep], ts[keep], ys[keep]
        if seg.size < 8:
            continue
        h = (ts[-1] - ts[0]) / (ts.size - 1)
        spl = make_smoothing_spline(ts, ys, lam=lam_for_scale(period_s, h))
        f[seg] = spl(ts)
        d[seg] = spl.derivative()(ts)
    return f, d


def derivative_noise_gain(period_s: float, spacing_s: float) -> float:
    """sigma(df/dt) / sigma(y) for white noise on samples `spacing_s` apart (module docstring)."""
    wc = 2.0 * np.pi / period_s
    return float(np.sqrt(spacing_s / np.pi * np.pi / (8.0 * np.sqrt(2.0)) * wc**3))
