"""Simulated against measured falls: per sonde, by height band, and over the batch (NumPy).

The fall speed is compared at the same HEIGHT (the simulated vz interpolated to each measured
sample's height): the drag law is a function of the air the sonde is in, so a height match
keeps a fall-speed error from turning into a time shift. Positions are compared at the same
TIME since the first usable sample. Residuals are measured minus simulated: ``vz_*`` of vz
(positive up: a negative vz residual means the real sonde falls faster than the model), and
``fall_speed_*`` of the fall speed (positive down), the sign the loop and the retrieval use
(+ = falls faster than the model).
"""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np

__all__ = ["sonde_series", "on_host", "compare", "band_table", "BAND_M"]

BAND_M = 2000.0  # m, the height bands of the summary


def sonde_series(traj, i: int) -> dict:
    """Simulated series of sonde i before landing: tau, z, vz, x, y (NumPy) and t_land."""
    y = np.asarray(traj.y[i], float)
    tau = np.asarray(traj.t[i], float)
    landed = np.asarray(traj.landed[i])
    keep = ~landed
    return {"t": tau[keep], "z": y[keep, 2], "vz": y[keep, 5], "x": y[keep, 0],
            "y": y[keep, 1], "t_land": float(np.asarray(traj.t_land[i]))}


def on_host(traj) -> SimpleNamespace:
    """The trajectory's t, y, landed and t_land as NumPy arrays (copied from the device once:
    `sonde_series` of a device array ran four indexing programs and transfers per sonde,
    ~20 ms a sonde)."""
    return SimpleNamespace(**{k: np.asarray(getattr(traj, k)) for k in ("t", "y", "landed",
                                                                       "t_land")})


def _at_heights(z_sim, v_sim, zq):
    """Simulated v at heights zq (z_sim decreasing in time); NaN outside the simulated span."""
    order = np.argsort(z_sim, kind="stable")
    zs, vs = z_sim[order], v_sim[order]
    out = np.interp(zq, zs, vs)
    out[(zq < zs[0]) | (zq > zs[-1])] = np.nan
    return out


def _band_edges(z_max: float, band_m: float = BAND_M) -> np.ndarray:
    return np.arange(0.0, band_m * (np.floor(max(z_max, 0.0) / band_m) + 2), band_m)


def band_table(z, resid, band_m: float = BAND_M, z_max: float | None = None) -> list[dict]:
    """Mean, RMS and count of `resid` in height bands of `band_m` (empty bands left out)."""
    z = np.asarray(z, float)
    resid = np.asarray(resid, float)
    ok = np.isfinite(z) & np.isfinite(resid)
    edges = _band_edges(np.nanmax(z[ok]) if z_max is None and ok.any() else (z_max or 0.0),
                        band_m)
    rows = []
    for lo, hi in zip(edges[:-1], edges[1:]):
        m = ok & (z >= lo) & (z < hi)
        if not m.any():
            continue
        r = resid[m]
        rows.append({"z_bottom_m": float(lo), "z_top_m": float(hi), "n_samples": int(m.sum()),
                     "vz_mean_residual_ms": float(np.mean(r)),
                     "fall_speed_mean_residual_ms": float(-np.mean(r)),
                     "vz_rms_ms": float(np.sqrt(np.mean(r * r)))})
    return rows


def compare(batch, traj) -> dict:
    """Per-sonde and batch scores of a replay. Returns a dict with `summary`, `sondes`,
    `bands` (the batch's residual by 2 km band) and `series` (per sonde, for files and
    figures)."""
    sondes, series = [], []
    all_z, all_r = [], []
    traj = on_host(traj)   # indexed per sonde below: NumPy slices, not a device op each
    for i, f in enumerate(batch.falls):
        s = sonde_series(traj, i)
        v_at = _at_heights(s["z"], s["vz"], f.z)
        resid = f.vz - v_at
        ok = np.isfinite(resid)
        z_t = np.interp(f.t, s["t"], s["z"], right=np.nan)
        dz = z_t - f.z
        x_t = np.interp(f.t, s["t"], s["x"], right=np.nan)
        y_t = np.interp(f.t, s["t"], s["y"], right=np.nan)
        dh = np.hypot(x_t - f.x, y_t - f.y)
        oz, oh = np.isfinite(dz), np.isfinite(dh)
        t_sim = s["t_land"]
        rec = {
            "source_file": f.source, "sonde_type": f.sonde_type,
            "mass_kg": f.mass, "chute_area_m2": f.area, "drag_coef": f.cd,
            "z_start_m": f.z_start, "z_end_m": f.z_end, "vz_start_ms": f.vz_start,
            "n_samples": int(ok.sum()),
            "fall_time_measured_s": f.duration,
            "fall_time_simulated_s": t_sim if np.isfinite(t_sim) else None,
            "fall_time_err_pct": (100.0 * (t_sim - f.duration) / f.duration
                                  if np.isfinite(t_sim) else None),
            "vz_rms_ms": float(np.sqrt(np.mean(resid[ok] ** 2))) if ok.any() else None,
            "vz_mean_residual_ms": float(np.mean(resid[ok])) if ok.any() else None,
            # the loop's sign: measured minus model FALL SPEED (positive down), + = falls faster
            "fall_speed_mean_residual_ms": float(-np.mean(resid[ok])) if ok.any() else None,
            "z_rms_err_m": float(np.sqrt(np.mean(dz[oz] ** 2))) if oz.any() else None,
            "drift_rms_err_m": float(np.sqrt(np.mean(dh[oh] ** 2))) if oh.any() else None,
            "drift_final_err_m": float(dh[oh][-1]) if oh.any() else None,
            "landed": bool(np.isfinite(t_sim)),
            "bands": band_table(f.z, resid),
        }
        sondes.append(rec)
        series.append({"t": f.t, "z": f.z, "vz": f.vz, "vz_sim_at_z": v_at, "x": f.x, "y": f.y,
                       "sim": s})
        all_z.append(f.z[ok])
        all_r.append(resid[ok])
    z_all, r_all = np.concatenate(all_z), np.concatenate(all_r)
    errs = [abs(s["fall_time_err_pct"]) for s in sondes if s["fall_time_err_pct"] is not None]
    summary = {
        "n_sondes": len(sondes),
        "n_not_landed": int(sum(not s["landed"] for s in sondes)),
        "vz_rms_ms": float(np.sqrt(np.mean(r_all ** 2))),
        "residual_sign": ("measured minus model: vz_* of vz (positive up), fall_speed_* of "
                          "the fall speed (positive down: + falls faster than the model)"),
        "vz_mean_residual_ms": float(np.mean(r_all)),
        "fall_speed_mean_residual_ms": float(-np.mean(r_all)),
        "vz_rms_median_of_sondes_ms": float(np.median([s["vz_rms_ms"] for s in sondes
                                                       if s["vz_rms_ms"] is not None])),
        "fall_time_abs_err_pct_median": float(np.median(errs)) if errs else None,
        "fall_time_abs_err_s_median": float(np.median(
            [abs(s["fall_time_simulated_s"] - s["fall_time_measured_s"]) for s in sondes
             if s["fall_time_simulated_s"] is not None])) if errs else None,
        "drift_final_err_m_median": float(np.median(
            [s["drift_final_err_m"] for s in sondes if s["drift_final_err_m"] is not None]))
        if any(s["drift_final_err_m"] is not None for s in sondes) else None,
    }
    return {"summary": summary, "sondes": sondes, "bands": band_table(z_all, r_all),
            "series": series}
