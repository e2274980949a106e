"""The horizontal residual: the sonde's horizontal velocity against the point model's response
to the retrieved wind.

The point model, linearised about the terminal fall (|u - x'| << |w - z'|), relaxes the
sonde's horizontal velocity to the wind with the time constant tau = |w_s| / g:
dv/dt = (u - v) / tau. Given the retrieved wind ``u(t)`` (ASPEN's ``u``/``v`` in QC files),
the predicted sonde velocity is ``u`` passed through that first-order lag; the measured one is
``vx``/``vy`` where the file has them (AVAPS D: the raw GPS velocity) or the derivative of the
GPS track (lat/lon, a local linear fit over 2 s) otherwise. We report the RMS of measured
minus predicted for no lag (the sonde moving with the wind), for the lag with tau = |w_s|/g,
and for the lag with tau = k |w_s| / g, k fitted on a grid (k = 1 means the point model's lag
is what the data show).

Caveat (honest): ASPEN's QC wind is itself derived from the sonde's GPS motion (with its own
lag correction and a 10 s filter), so on QC files this tests the consistency of ASPEN's
correction with the track, not an independent wind.
"""
from __future__ import annotations

import numpy as np

from ..constants import G
from .features import smoothed_derivative

__all__ = ["horizontal_residual", "lagged_response", "sonde_horizontal_velocity"]

_R_EARTH = 6371000.0


def sonde_horizontal_velocity(ds, window_s: float = 2.0):
    """``(t, vx, vy, source)``: the sonde's measured horizontal velocity at the times where it is
    defined: ``vx``/``vy`` when present (D files), else from the GPS track."""
    t = np.asarray(ds["time"].values, float)
    vx = np.asarray(ds["vx"].values, float)
    vy = np.asarray(ds["vy"].values, float)
    if np.isfinite(vx).sum() > 0.5 * max(np.isfinite(ds["lat"].values).sum(), 1):
        ok = np.isfinite(vx) & np.isfinite(vy)
        return t[ok], vx[ok], vy[ok], "gps_velocity"
    lat = np.asarray(ds["lat"].values, float)
    lon = np.asarray(ds["lon"].values, float)
    ok = np.isfinite(lat) & np.isfinite(lon)
    if ok.sum() < 10:
        return t[:0], t[:0], t[:0], "none"
    t, lat, lon = t[ok], lat[ok], lon[ok]
    x = np.deg2rad(lon - lon[0]) * _R_EARTH * np.cos(np.deg2rad(lat[0]))
    y = np.deg2rad(lat - lat[0]) * _R_EARTH
    ux = smoothed_derivative(t, x, window_s)
    uy = smoothed_derivative(t, y, window_s)
    ok = np.isfinite(ux) & np.isfinite(uy)
    return t[ok], ux[ok], uy[ok], "gps_track"


def lagged_response(t, u, tau, v0):
    """First-order lag dv/dt = (u - v) / tau on the (irregular) times ``t``, exact for ``u``
    constant over each step; ``tau`` may be an array (n,) or (n, k) for k lag factors at once;
    starts from ``v0``."""
    t = np.asarray(t, float)
    u = np.asarray(u, float)
    tau = np.asarray(tau, float)
    shape = tau.shape[1:] if tau.ndim > 1 else ()
    out = np.empty((t.size,) + shape)
    v = np.broadcast_to(np.asarray(v0, float), shape).copy() if shape else float(v0)
    out[0] = v
    dt = np.diff(t)
    for i in range(1, t.size):
        a = np.exp(-dt[i - 1] / np.maximum(tau[i], 1e-6))
        v = u[i] + (v - u[i]) * a
        out[i] = v
    return out


def horizontal_residual(datasets, g: float = G, t_min_s: float = 20.0, k_grid=None) -> dict:
    """RMS of measured - predicted horizontal sonde velocity over the sondes (both components
    pooled): no lag, lag tau = |w_s|/g, and lag tau = k |w_s|/g with k fitted on ``k_grid``.
    Sondes without a retrieved wind or a measured velocity are skipped (counted)."""
    k_grid = np.linspace(0.0, 3.0, 61) if k_grid is None else np.asarray(k_grid, float)
    sse_k = np.zeros(k_grid.size)
    sse_none = 0.0
    n_tot = 0
    sources, used, skipped = {}, 0, 0
    per_sonde = []
    for ds in datasets:
        t = np.asarray(ds["time"].values, float)
        u = np.asarray(ds["u"].values, float)
        v = np.asarray(ds["v"].values, float)
        vz = np.asarray(ds["vz"].values, float)
        okw = np.isfinite(u) & np.isfinite(v) & (t >= t_min_s)
        okz = np.isfinite(vz)
        tm, mx, my, src = sonde_horizontal_velocity(ds)
        if okw.sum() < 50 or tm.size < 50 or okz.sum() < 10:
            skipped += 1
            continue
        tw = t[okw]
        tw = tw[(tw >= tm[0]) & (tw <= tm[-1])]
        if tw.size < 50:
            skipped += 1
            continue
        uu = np.interp(tw, t[okw], u[okw])
        vv = np.interp(tw, t[okw], v[okw])
        mxx, myy = np.interp(tw, tm, mx), np.interp(tw, tm, my)
        ws = np.abs(np.interp(tw, t[okz], vz[okz]))
        tau = ws[:, None] * k_grid[None, :] / g
        px = lagged_response(tw, uu, tau, mxx[0])
        py = lagged_response(tw, vv, tau, myy[0])
        e = (mxx[:, None] - px) ** 2 + (myy[:, None] - py) ** 2
        sse_k += e.sum(axis=0)
        s_none = float(np.sum((mxx - uu) ** 2 + (myy - vv) ** 2))
        sse_none += s_none
        n = 2 * tw.size
        n_tot += n
        used += 1
        sources[src] = sources.get(src, 0) + 1
        i1 = int(np.argmin(np.abs(k_grid - 1.0)))
        per_sonde.append({"source_file": str(ds.attrs.get("source_file", "")),
                          "rms_no_lag_ms": float(np.sqrt(s_none / n)),
                          "rms_lag_ms": float(np.sqrt(e[:, i1].sum() / n)),
                          "k_fit": float(k_grid[np.argmin(e.sum(axis=0))])})
    if n_tot == 0:
        return {"sondes_used": 0, "sondes_skipped": skipped,
                "note": "no sonde with both a retrieved wind and a measured horizontal velocity"}
    i1 = int(np.argmin(np.abs(k_grid - 1.0)))
    ib = int(np.argmin(sse_k))
    return {
        "method": "measured sonde velocity vs the retrieved wind through the lag "
                  "dv/dt = (u - v) / tau, tau = k |w_s| / g",
        "velocity_source": sources,
        "sondes_used": used, "sondes_skipped": skipped, "t_min_s": t_min_s,
        "rms_no_lag_ms": float(np.sqrt(sse_none / n_tot)),
        "rms_lag_ms": float(np.sqrt(sse_k[i1] / n_tot)),
        "k_fit": float(k_grid[ib]),
        "rms_lag_fit_ms": float(np.sqrt(sse_k[ib] / n_tot)),
        "k_grid": [float(k) for k in k_grid],
        "rms_vs_k_ms": [float(np.sqrt(s / n_tot)) for s in sse_k],
        "lag_consistent_with_ws_over_g": bool(abs(k_grid[ib] - 1.0) <= 0.25),
        "per_sonde": per_sonde,
    }
