"""What a retrieved w is uncertain by, part by part, and how each part is correlated.

w = z' + V(rho, mu, g + z''; drag law) has four independent error sources (`PARTS`):

- `noise`: the GPS (or hydrostatic) fall-speed noise on z', white or filter-correlated, and
  its effect through z'' (the spline's noise gain, `derivatives.derivative_noise_gain`).
  Estimated per file (`estimate_noise`) from the high-frequency residual of the vz record
  about its smoothing spline, deflated by the share of white noise such a residual keeps
  (`residual_fraction`); correlated over `corr_s` (the residual's integral time scale), so a
  band mean averages it down by sqrt(n_eff), n_eff = n h / corr_s.
- `law`: the drag law's own parameter covariance (cd_scale, beta): the same error for every
  sonde of a type, so it never averages down, not even over a batch.
- `scatter`: ONE sonde's drag about the law (the loop's between-sonde and between-flight SD
  in log CD, `DragLawFile.scatter_sd_log_cd`): one number for the whole fall, fully
  correlated along it; it averages down over sondes (the between-flight part over flights).
- `density`: the sensor's p and T calibration error (Vaisala RD41 data sheet: combined
  uncertainty 0.4 hPa above 100 hPa, 0.2 K), a bias of the sonde's density profile:
  correlated along the fall, independent between sondes.

The total 1-sigma of a sample is the root sum of squares of the parts. The mean of a set of
samples of ONE sonde (a band, the lowest 200 m) keeps `law`, `scatter` and `density` whole
(their mean sigma: fully correlated) and averages `noise` down (`mean_sigma`).
"""
from __future__ import annotations

import numpy as np

__all__ = ["PARTS", "CORRELATION", "residual_fraction", "estimate_noise", "mean_sigma",
           "P_SIGMA_PA", "T_SIGMA_K", "SCATTER_SD_LOG_CD"]

PARTS = ("noise", "law", "scatter", "density")

#: What each part's correlation is, said in every output (retrieve.json, the netCDF files).
CORRELATION = {
    "noise": "white at the record's spacing (or correlated over vz_noise_corr_s): averages "
             "down as 1/sqrt(n_eff) over samples",
    "law": "fully correlated along the fall and between all sondes of a type (the drag "
           "law's own parameter covariance): never averages down",
    "scatter": "fully correlated along the fall (ONE drag error per sonde, the loop's "
               "between-sonde and between-flight scatter in log CD); independent between "
               "sondes (the between-flight part shared by a flight's sondes)",
    "density": "fully correlated along the fall (the sonde's p and T calibration bias); "
               "independent between sondes",
}

#: Sensor calibration uncertainty (Vaisala RD41 data sheet, combined uncertainty in sounding:
#: pressure 0.4 hPa above 100 hPa, temperature 0.2 degC), 1 sigma.
P_SIGMA_PA = 40.0
T_SIGMA_K = 0.2
#: One sonde's scatter about a drag law that states none (ASPEN's, the paper's): the
#: between-sonde and between-flight SD in log CD the loop measured on HALO 2024 (27 sondes,
#: `model.prediction` of its drag_law.yaml; docs/retrieve.md).
SCATTER_SD_LOG_CD = 0.064


def residual_fraction(period_s: float, spacing_s: float) -> float:
    """The share of white-noise variance left in the residual about the smoothing spline of
    half-response period `period_s`: (h / pi) int_0^(pi/h) (1 - H(w))^2 dw,
    H = 1 / (1 + (w / w_c)^4), w_c = 2 pi / period (the spline's response, `derivatives`)."""
    wc = 2.0 * np.pi / period_s
    w = np.linspace(0.0, np.pi / spacing_s, 4001)
    hp = 1.0 - 1.0 / (1.0 + (w / wc) ** 4)
    return float(np.trapezoid(hp ** 2, w) * spacing_s / np.pi)


def estimate_noise(t, resid, period_s: float, use=None) -> tuple[float, float]:
    """`(sigma, corr_s)`: the white-noise SD of a vz record and its correlation time, from the
    residual about its smoothing spline (robust: 1.4826 x MAD, spikes do not inflate it),
    divided by sqrt(`residual_fraction`); `corr_s` the residual's integral time scale (the
    sum of its autocorrelation up to the first negative lag, at least the spacing).
    Real air motion at periods under `period_s` counts as noise: the estimate errs large.
    `resid`: vz minus its spline (`smooth_and_derivative`); `use`: a mask of the samples to
    estimate from (the retrieved ones)."""
    t = np.asarray(t, float)
    r = np.asarray(resid, float)
    ok = np.isfinite(r) & (np.ones_like(r, bool) if use is None else np.asarray(use, bool))
    if ok.sum() < 20:
        return float("nan"), float("nan")
    h = float(np.median(np.diff(t[ok])))
    rr = r[ok] - np.median(r[ok])
    sd = 1.4826 * float(np.median(np.abs(rr)))
    sigma = sd / np.sqrt(residual_fraction(period_s, h))
    # integral time scale of the (gap-free runs of the) residual
    var = float(np.mean(rr * rr))
    tau = h
    if var > 0:
        for k in range(1, min(200, rr.size // 4)):
            rho_k = float(np.mean(rr[k:] * rr[:-k])) / var
            if rho_k <= 0:
                break
            tau += 2.0 * h * rho_k
    return float(sigma), float(max(tau, h))


def mean_sigma(parts: dict, sel, spacing_s: float, corr_s: float) -> dict:
    """The 1-sigma of the mean w over the samples `sel` of ONE sonde, per part and total:
    the correlated parts (law, scatter, density) as their mean sigma, the noise as its RMS over
    sqrt(n_eff), n_eff = n spacing / max(spacing, corr_s). `parts`: part -> per-sample sigma."""
    sel = np.asarray(sel, bool)
    n = int(sel.sum())
    out = {}
    if n == 0:
        return {k: None for k in (*PARTS, "total")}
    n_eff = max(1.0, n * spacing_s / max(spacing_s, corr_s if np.isfinite(corr_s) else 0.0))
    for k in PARTS:
        s = np.asarray(parts[k], float)[sel]
        s = s[np.isfinite(s)]
        if not s.size:
            out[k] = None
        elif k == "noise":
            out[k] = float(np.sqrt(np.mean(s * s) / n_eff))
        else:
            out[k] = float(np.mean(s))
    out["total"] = float(np.sqrt(sum((v or 0.0) ** 2 for v in out.values())))
    return out
