"""Derivatives of a measured GPS track: the smoothing spline of FOL87 in time (NumPy/SciPy).

A measured record is irregular (2 or 4 Hz, dropouts). Each contiguous segment (no gap longer
than `max_gap_s`) gets the cubic smoothing spline minimising
sum_i (y_i - f(t_i))^2 + lam integral f''(t)^2 dt (`scipy.interpolate.make_smoothing_spline`,
the k = 2 filter of Franklin, Ooyama & Lord 1987, as `dropjax.smoothing` uses in height), with
lam set so that its half response is at the period `period_s` (`smoothing.lam_for_scale`);
its first derivative is the velocity, the derivative of the smoothed velocity the
acceleration. Segments too short for a spline (< 8 samples) give NaN. The spline is solved by Reinsch's
algorithm (Green & Silverman 1994, section 2.3: (R + lam Q^T Q) gamma = Q^T y, a banded
system, O(n)); it is `scipy.interpolate.make_smoothing_spline`'s criterion exactly (to 1e-9,
`tests/test_retrieve_uncertainty.py`), at a tenth of its time (SciPy builds its basis in a
Python loop per sample, most of a 1,000-sonde retrieval).

The white-noise gain of the derivative, for noise sigma at spacing h and the spline's response
H(w) = 1 / (1 + (w / w_c)^4), w_c = 2 pi / period: sigma_d^2 = sigma^2 (h / pi) integral_0^inf
w^2 H^2 dw = sigma^2 (h / pi) (pi / (8 sqrt 2)) w_c^3 (`derivative_noise_gain`).
"""
from __future__ import annotations

import numpy as np
from scipy.linalg import solve_banded

from ..smoothing import lam_for_scale

__all__ = ["segments", "smooth_and_derivative", "derivative_noise_gain", "reinsch"]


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
        f[seg], d[seg] = reinsch(ts, ys, lam_for_scale(period_s, h))
    return f, d


def reinsch(t: np.ndarray, y: np.ndarray, lam: float) -> tuple[np.ndarray, np.ndarray]:
    """The natural cubic smoothing spline minimising sum (y_i - f(t_i))^2 + lam int f''^2,
    and its first derivative, at the knots `t` (increasing, n >= 4). Reinsch: with
    h = diff(t), Q (n x n-2) and R (n-2 x n-2, tridiagonal) of Green & Silverman, the second
    derivatives gamma at the interior knots solve (R + lam Q^T Q) gamma = Q^T y and
    f = y - lam Q gamma."""
    n = t.size
    h = np.diff(t)
    a, c = 1.0 / h[:-1], 1.0 / h[1:]
    b = -a - c
    ab = np.zeros((5, n - 2))
    ab[2] = (h[:-1] + h[1:]) / 3.0 + lam * (a * a + b * b + c * c)
    off1 = h[1:-1] / 6.0 + lam * (b[:-1] * a[1:] + c[:-1] * b[1:])
    off2 = lam * c[:-2] * a[2:]
    ab[1, 1:], ab[3, :-1] = off1, off1
    ab[0, 2:], ab[4, :-2] = off2, off2
    gamma = solve_banded((2, 2), ab, a * y[:-2] + b * y[1:-1] + c * y[2:])
    qg = np.zeros(n)
    qg[:-2] += a * gamma
    qg[1:-1] += b * gamma
    qg[2:] += c * gamma
    f = y - lam * qg
    g2 = np.concatenate([[0.0], gamma, [0.0]])
    df = np.empty(n)
    df[:-1] = np.diff(f) / h - h * (2.0 * g2[:-1] + g2[1:]) / 6.0
    df[-1] = (f[-1] - f[-2]) / h[-1] + h[-1] * (g2[-2] + 2.0 * g2[-1]) / 6.0
    return f, df


def derivative_noise_gain(period_s: float, spacing_s: float) -> float:
    """sigma(df/dt) / sigma(y) for white noise on samples `spacing_s` apart (module docstring)."""
    wc = 2.0 * np.pi / period_s
    return float(np.sqrt(spacing_s / np.pi * np.pi / (8.0 * np.sqrt(2.0)) * wc**3))
