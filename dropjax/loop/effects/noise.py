"""The residual's noise model and the ``gps_noise`` effect.

The fall-speed residual is AR(1) (red: air motion and model error) in the baseline; with
``gps_noise`` it is AR(1) + white measurement noise, an ARMA(1,1) (1 - phi B) y =
(1 - theta B) u with sigma_white^2 = theta sigma_u^2 / phi. Both are fitted by conditional
least squares of the innovations, per contiguous segment of a sonde (the first sample of a
segment has no predecessor). The noise model changes the likelihood, not the mean.
"""
from __future__ import annotations

from typing import final

import numpy as np
from scipy import optimize, signal

from .base import Effect

__all__ = ["GpsNoise", "fit_noise", "noise_innovations", "noise_nll"]


def noise_innovations(resid, S, noise: dict):
    """Innovations of the residual under the noise model, per sample (NaN for the first sample
    of each segment, where the conditional likelihood has no predecessor). The ARMA recursion
    (1 - theta B) u = (1 - phi B) y runs once over all segments (``lfilter``); what leaks
    from one segment into the next is removed exactly (theta^k times the state before it)."""
    resid = np.asarray(resid, float)
    phi = float(noise.get("phi", 0.0))
    theta = float(noise.get("theta", 0.0)) if noise.get("kind") == "arma11" else 0.0
    ix = S.segment_index
    y = resid[ix.order]
    y_prev = np.concatenate([[0.0], y[:-1]])
    y_prev[ix.first] = 0.0
    x = y - phi * y_prev
    if theta > 0.0:
        u = signal.lfilter([1.0], [1.0, -theta], x)
        before = np.where(ix.start_of > 0, u[np.maximum(ix.start_of - 1, 0)], 0.0)
        u = u - theta ** ix.k * before
    else:
        u = x
    u[ix.first] = np.nan
    out = np.full(resid.size, np.nan)
    out[ix.order] = u
    return out


def fit_noise(resid, S, kind: str = "ar1", init: dict | None = None) -> dict:
    """AR(1) (``kind='ar1'``) or AR(1) + white noise as an ARMA(1,1) (``'arma11'``) fitted to
    the residual by conditional least squares (0 <= theta <= phi < 1; ``init``: a previous
    ARMA fit to start from; L-BFGS-B over (phi, theta / phi)). For the ARMA form the
    white-noise standard deviation is sigma_white = sqrt(theta sigma_u^2 / phi)."""
    resid = np.asarray(resid, float)
    if S.n < 3:
        return {"kind": kind, "phi": 0.0, "theta": 0.0, "sigma_u": float(np.nanstd(resid))}
    ix = S.segment_index
    y = resid[ix.order]
    keep = ~ix.first
    x1 = y[keep]
    x0 = np.concatenate([[0.0], y[:-1]])[keep]
    phi = float(np.clip(np.sum(x0 * x1) / max(np.sum(x0 * x0), 1e-300), 0.0, 0.9999))
    if kind == "ar1":
        u = x1 - phi * x0
        return {"kind": "ar1", "phi": phi, "theta": 0.0, "sigma_u": float(np.sqrt(np.mean(u * u)))}

    def cost(p):
        ph, th_frac = p
        m = {"kind": "arma11", "phi": ph, "theta": th_frac * ph}
        u = noise_innovations(resid, S, m)
        return float(np.log(np.nanmean(u * u)))

    best = None
    starts = [(phi, 0.3), (min(0.999, phi + 0.5 * (1 - phi)), 0.7)]
    if init and init.get("kind") == "arma11" and init.get("phi", 0) > 0:
        starts = [(init["phi"], min(init["theta"] / init["phi"], 0.99))]  # warm start
    for start in starts:
        r = optimize.minimize(cost, np.array(start), method="L-BFGS-B",
                              bounds=[(0.0, 0.9999), (0.0, 0.999)])
        if best is None or r.fun < best.fun:
            best = r
    ph, th = float(best.x[0]), float(best.x[0] * best.x[1])
    m = {"kind": "arma11", "phi": ph, "theta": th}
    u = noise_innovations(resid, S, m)
    su2 = float(np.nanmean(u * u))
    m["sigma_u"] = float(np.sqrt(su2))
    m["sigma_white_ms"] = float(np.sqrt(th * su2 / ph)) if ph > 0 else 0.0
    return m


def noise_nll(resid, S, noise: dict):
    """Per-sample Gaussian negative log-likelihood of the residual's innovations (NaN where
    undefined), with the noise model's fitted innovation variance."""
    u = noise_innovations(resid, S, noise)
    s2 = max(float(noise.get("sigma_u", 1.0)) ** 2, 1e-12)
    return 0.5 * np.log(2.0 * np.pi * s2) + 0.5 * u * u / s2


@final
class GpsNoise(Effect):
    """White measurement noise on vz: the noise model AR(1) -> ARMA(1,1) (parameter theta);
    scored by the held-out log-likelihood of the innovations, not by the mean."""

    name = "gps_noise"
    role = "noise"
    description = ("white measurement noise on vz: the residual's noise model AR(1) -> "
                   "AR(1) + white (ARMA(1,1)); changes the likelihood, not the mean")

    def add_to(self, model) -> None:
        model.noise = {"kind": "arma11"}

    def param_counts(self, model, n_windows_per_sonde: float = 1.0):
        return len(self.shared_names(model)) + 1, 0.0  # the MA term (white-noise variance)

    def params_report(self, model) -> dict:
        return {k: v for k, v in model.noise.items() if k != "kind"}
