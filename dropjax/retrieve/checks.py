"""Independent checks of a retrieval: what the drag law did not see when it was fitted.

A law fitted to zero mean w makes in-sample w near zero by construction; these say whether it
is right for the sondes at hand (issue 23):

- `surface_w`: the mean w over the lowest `SURFACE_LAYER_M` of a sonde that reached the sea
  (its lowest sample below `SURFACE_REACH_M`), with its 1-sigma (`uncertainty.mean_sigma`: the
  correlated parts whole, the noise averaged down). w vanishes at the sea, so over sondes
  `surface_w_z_rms` = RMS(surface_w / sigma) is near 1 when the stated uncertainty is honest.
- `fall_time`: the law's still-air fall from the first retrieved sample to the last against
  the measured duration: `fall_time_err_pct` = 100 (law - measured) / measured (positive: the
  law falls too slowly). `fall_time_quadrature` (default): at its terminal speed, the time to
  fall the sonde's GPS heights, T = sum dz / V_law(z), with the V of the retrieval (no second
  integrator; O(n) per sonde, so 1,000 sondes cost nothing); `fall_times`: flown by the
  replay (`dropjax.replay.fly`, RK4 with the release dynamics; they agree to 0.1 point on
  synthetic sondes, `tests/test_retrieve_checks.py`, but the replay takes minutes for 1,000
  sondes). Its sigma from the drag and density parts (dT / T = -<dV / V>_t; the noise averages
  out; a sonde's fall-mean air motion, a few cm/s, is left out).
- `w_trend`: the height trend of the batch-mean w (m/s per km): the mean over sondes of each
  sonde's least-squares slope of w(z); its sigma from the law's covariance (the slope of its
  w error profile, common to all sondes) and the sondes' spread (SD / sqrt(N), or, with fewer
  than 3 sondes, their stated scatter, density and noise slopes).

Every check is computed for the chosen method (`eq19`) and for ASPEN's law (`conventional`):
`checks` and `checks_aspen` in `retrieve.json`.
"""
from __future__ import annotations

import numpy as np

from . import uncertainty as unc

__all__ = ["SURFACE_LAYER_M", "SURFACE_REACH_M", "surface_w", "fall_time_sigma_pct",
           "fall_time_quadrature", "sonde_slope", "batch_checks", "fall_times"]

SURFACE_LAYER_M = 200.0   # the lowest layer whose mean w is compared with 0
SURFACE_REACH_M = 50.0    # a sonde whose lowest retrieved sample is higher did not reach the sea
MIN_SURFACE_SAMPLES = 10


def _parts(r: dict, m: str) -> dict:
    return {k: r[f"w_sigma_{k}_{m}"] for k in unc.PARTS}


def surface_w(r: dict, m: str) -> tuple[float | None, float | None]:
    """`(mean w, its 1-sigma)` over the lowest `SURFACE_LAYER_M`, or `(None, None)` where the
    sonde did not reach the sea."""
    z, w = r["z"], r[f"w_{m}"]
    sel = (z < SURFACE_LAYER_M) & np.isfinite(w)
    if np.nanmin(z) > SURFACE_REACH_M or sel.sum() < MIN_SURFACE_SAMPLES:
        return None, None
    s = unc.mean_sigma(_parts(r, m), sel, r["info"]["spacing_s"], r["info"]["vz_noise_corr_s"])
    return float(np.mean(w[sel])), s["total"]


def fall_time_quadrature(r: dict, m: str) -> float | None:
    """100 (T_law - T_measured) / T_measured over the retrieved samples of one sonde:
    T_law = sum_i (z_i - z_i+1) / V_i+1/2, V = w_<m> - z' the law's still-air fall speed at
    each sample (trapezoid), T_measured = t_last - t_first. None without a fall of 100 m."""
    z, t = r["z"], r["t"]
    V = r[f"w_{m}"] - r["vz"]
    ok = np.isfinite(V) & (V > 0) & np.isfinite(z)
    if ok.sum() < 2 or np.ptp(z[ok]) < 100.0:
        return None
    zs, ts, vs = z[ok], t[ok], V[ok]
    t_law = float(np.sum(-np.diff(zs) * 0.5 * (1.0 / vs[1:] + 1.0 / vs[:-1])))
    t_meas = float(ts[-1] - ts[0])
    return 100.0 * (t_law - t_meas) / t_meas


def fall_time_sigma_pct(r: dict, m: str, law_cov=None) -> float:
    """1-sigma of the fall-time error (%) from the drag law, the sonde's scatter and its
    density bias: dT / T = -(1 / T) sum_i (dV_i / V_i) dt_i, each part fully correlated along
    the fall. `law_cov`: (cd_scale, beta) covariance with r's `dV_dtheta_<m>`."""
    t = r["t"]
    dt = np.gradient(t)
    V = r[f"w_{m}"] - r["vz"]
    ok = np.isfinite(V) & (V > 0)
    if ok.sum() < 2:
        return float("nan")
    wt = dt[ok] / V[ok] / np.sum(dt[ok])
    var = 0.0
    for k in ("scatter", "density", "law"):
        var += float(np.sum(wt * r[f"w_sigma_{k}_{m}"][ok])) ** 2
    return 100.0 * float(np.sqrt(var))


def sonde_slope(r: dict, m: str) -> dict:
    """Least-squares slope of w(z) of one sonde (m/s per km) and the slopes of its correlated
    sigma parts (the error profile a one-number drag or density error gives), and the noise's
    regression SE (with n_eff)."""
    z, w = r["z"] / 1000.0, r[f"w_{m}"]
    ok = np.isfinite(w)
    if ok.sum() < 10 or np.ptp(z[ok]) < 0.5:
        return {"slope": None}
    zc = z[ok] - z[ok].mean()
    sxx = float(np.sum(zc * zc))
    slope = lambda y: float(np.sum(zc * (y[ok] - y[ok].mean())) / sxx)  # noqa: E731
    n_eff = max(2.0, ok.sum() * r["info"]["spacing_s"]
                / max(r["info"]["spacing_s"], r["info"]["vz_noise_corr_s"]))
    noise = float(np.sqrt(np.mean(r[f"w_sigma_noise_{m}"][ok] ** 2) * ok.sum() / n_eff / sxx))
    return {"slope": slope(w), "scatter": abs(slope(r[f"w_sigma_scatter_{m}"])),
            "density": abs(slope(r[f"w_sigma_density_{m}"])),
            "law": abs(slope(r[f"w_sigma_law_{m}"])), "noise": noise}


def batch_checks(rows: list[dict], m: str, per_sonde: list[dict]) -> dict:
    """The batch's `checks` for method `m`: `surface_w_z_rms`, `w_trend_ms_per_km`,
    `w_trend_sigma_ms_per_km` (with its parts), counts, and per sonde type the fall-time
    closure. `per_sonde`: each sonde's `checks` (same order as `rows`)."""
    zs = [c["surface_w_ms"] / c["surface_w_sigma_ms"] for c in per_sonde
          if c["surface_w_ms"] is not None and c["surface_w_sigma_ms"]]
    sl = [sonde_slope(r, m) for r in rows]
    sl = [s for s in sl if s["slope"] is not None]
    out = {"method": m, "n_sondes": len(rows), "n_surface": len(zs),
           "surface_w_z_rms": float(np.sqrt(np.mean(np.square(zs)))) if zs else None,
           "surface_w_mean_ms": (float(np.mean([c["surface_w_ms"] for c in per_sonde
                                                if c["surface_w_ms"] is not None]))
                                 if zs else None),
           "w_trend_ms_per_km": None, "w_trend_sigma_ms_per_km": None}
    if sl:
        n = len(sl)
        slopes = np.array([s["slope"] for s in sl])
        law = float(np.mean([s["law"] for s in sl]))
        stated = float(np.sqrt(np.sum([s["scatter"] ** 2 + s["density"] ** 2 + s["noise"] ** 2
                                       for s in sl])) / n)
        spread = float(np.std(slopes, ddof=1) / np.sqrt(n)) if n >= 3 else None
        between = spread if spread is not None else stated
        out.update(w_trend_ms_per_km=float(np.mean(slopes)),
                   w_trend_sigma_ms_per_km=float(np.hypot(law, between)),
                   w_trend_sigma_parts_ms_per_km={"law": law, "between_sondes": between,
                                                  "between_sondes_from": "spread of the sondes' "
                                                  "slopes" if spread is not None else
                                                  "their stated scatter, density, noise"})
    by_type: dict = {}
    for r, c in zip(rows, per_sonde):
        by_type.setdefault(r["info"]["sonde_type"] or "unknown", []).append(c)
    out["by_type"] = {}
    for typ, cs in by_type.items():
        ft = [c["fall_time_err_pct"] for c in cs if c["fall_time_err_pct"] is not None]
        fs = [c["fall_time_err_sigma_pct"] for c in cs if c["fall_time_err_pct"] is not None]
        out["by_type"][typ] = {
            "n_sondes": len(cs), "n_fall_time": len(ft),
            "fall_time_err_pct_mean": float(np.mean(ft)) if ft else None,
            "fall_time_err_pct_sd": float(np.std(ft, ddof=1)) if len(ft) > 1 else None,
            "fall_time_err_sigma_pct_mean": float(np.mean(fs)) if fs else None}
    return out


def fall_times(datasets, laws: dict, fall_settings, vz=None) -> dict:
    """`{label: {i: fall_time_err_pct}}` (i: the position in `datasets`) of the still-air
    replay of `datasets` under each of `laws` (label -> a `DragLaw`, a `DragLawFile`, or None
    for each file's constant CD): one batch (`dropjax.replay.build_batch`), one jitted flight
    per law. Sondes the replay cannot fly are absent. `vz`: per dataset, the fall speed the
    retrieval used (`sonde.fall_velocity`; a Level 2 file stores none), or None for the file's."""
    from ..replay import build_batch, compare, fly
    from ..sounding import SoundingError

    tagged = []
    for i, ds in enumerate(datasets):   # a key that survives the batch's rejections
        c = ds.copy(deep=False)
        c.attrs = {**ds.attrs, "source_file": f"#{i}"}
        if vz is not None:
            c["vz"] = (("time",), np.asarray(vz[i], float), dict(ds["vz"].attrs))
        tagged.append(c)
    try:
        batch = build_batch(tagged, settings=fall_settings, wind_w="none")
    except SoundingError:
        return {k: {} for k in laws}
    out = {}
    for label, law in laws.items():
        res = compare(batch, fly(batch, law))
        out[label] = {int(s["source_file"][1:]): s["fall_time_err_pct"] for s in res["sondes"]}
    return out
