"""What `dropjax-retrieve` writes: one CF netCDF per sonde, the `retrieve.json` bands, figures.

Bands are 1 km in height (`BAND_M`); for each method: the mean w, its RMS, the mean of w minus
ASPEN's w of the file, and the standard error of the band mean (the white noise averaged over
the band's samples, the drag law's systematic part kept whole).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import xarray as xr

from .sonde import U_METHODS, W_METHODS

__all__ = ["BAND_M", "bands", "sonde_dataset", "figures"]

BAND_M = 1000.0

_W_LONG = {
    "conventional": "vertical wind, conventional (ASPEN): w = z' + sqrt(2 m g / (rho_dry CD A)) "
                    "with the file's m, A, CD",
    "eq19_no_accel": "vertical wind, Li & Miller Eq. 19 without z'': w = z' + V(rho, mu) under "
                     "the drag law",
    "eq19": "vertical wind, Li & Miller Eq. 19: w = z' + sqrt(2 m (z'' + g) / (rho A CD_eff)), "
            "CD_eff from the drag law",
}
_U_LONG = {"aspen": "retrieved by ASPEN (the file's wind)", "raw": "raw: the sonde's GPS "
           "velocity", "find1": "Find1 (Hock & Franklin): x' - x'' z' / g",
           "find2": "Find2 (Li & Miller Eq. 15): x' + x'' (w - z') / (z'' + g)"}


def bands(rows: list[dict], band_m: float = BAND_M) -> list[dict]:
    """The band table over the retrievals `rows` (outputs of `retrieve_sonde`)."""
    z = np.concatenate([r["z"] for r in rows])
    top = float(np.nanmax(z)) if z.size else 0.0
    edges = np.arange(0.0, band_m * (np.floor(top / band_m) + 2), band_m)
    cat = {k: np.concatenate([r[k] for r in rows]) for k in
           [f"w_{m}" for m in W_METHODS] + [f"w_sigma_{m}" for m in W_METHODS]
           + [f"w_sigma_law_{m}" for m in W_METHODS] + ["w_aspen_file"]}
    out = []
    for lo, hi in zip(edges[:-1], edges[1:]):
        sel = (z >= lo) & (z < hi)
        if not sel.any():
            continue
        row = {"z_bottom_m": float(lo), "z_top_m": float(hi), "n_samples": int(sel.sum()),
               "w_mean_ms": {}, "w_rms_ms": {}, "w_minus_aspen_mean_ms": {},
               "w_mean_se_ms": {}}
        for m in W_METHODS:
            w = cat[f"w_{m}"][sel]
            ok = np.isfinite(w)
            if not ok.any():
                continue
            row["w_mean_ms"][m] = float(np.mean(w[ok]))
            row["w_rms_ms"][m] = float(np.sqrt(np.mean(w[ok] ** 2)))
            d = (w - cat["w_aspen_file"][sel])[ok]
            d = d[np.isfinite(d)]
            row["w_minus_aspen_mean_ms"][m] = float(np.mean(d)) if d.size else None
            law = cat[f"w_sigma_law_{m}"][sel][ok]
            noise = np.sqrt(np.maximum(cat[f"w_sigma_{m}"][sel][ok] ** 2 - law ** 2, 0.0))
            row["w_mean_se_ms"][m] = float(np.sqrt(np.mean(law) ** 2
                                                   + np.mean(noise ** 2) / ok.sum()))
        out.append(row)
    return out


def sonde_dataset(r: dict, ds_in, meta: dict) -> xr.Dataset:
    """One sonde's retrievals as a CF dataset (dim `time`, coordinates height and time)."""
    launch = str(ds_in.attrs.get("launch_time", "")).rstrip("Z")
    t_units = f"seconds since {launch.replace('T', ' ')}" if launch else "s"
    data = {}
    for m in W_METHODS:
        data[f"w_{m}"] = ("time", r[f"w_{m}"], {
            "standard_name": "upward_air_velocity", "units": "m s-1", "long_name": _W_LONG[m],
            "comment": f"method: {m}", "ancillary_variables": f"w_sigma_{m}"})
        data[f"w_sigma_{m}"] = ("time", r[f"w_sigma_{m}"], {
            "standard_name": "upward_air_velocity standard_error", "units": "m s-1",
            "long_name": f"1-sigma uncertainty of w_{m} (GPS noise and drag-law covariance)"})
        data[f"w_sigma_law_{m}"] = ("time", r[f"w_sigma_law_{m}"], {
            "units": "m s-1", "long_name": f"drag-law (systematic) part of w_sigma_{m}"})
    for m in U_METHODS:
        if f"u_{m}" in r:
            data[f"u_{m}"] = ("time", r[f"u_{m}"], {"standard_name": "eastward_wind",
                                                   "units": "m s-1", "comment": f"method: {m}",
                                                   "long_name": "eastward wind, " + _U_LONG[m]})
            data[f"v_{m}"] = ("time", r[f"v_{m}"], {"standard_name": "northward_wind",
                                                   "units": "m s-1", "comment": f"method: {m}",
                                                   "long_name": "northward wind, " + _U_LONG[m]})
    data["w_aspen_file"] = ("time", r["w_aspen_file"], {
        "standard_name": "upward_air_velocity", "units": "m s-1",
        "long_name": "ASPEN's vertical wind as stored in the file"})
    data["vz"] = ("time", r["vz"], {"units": "m s-1", "long_name": "upward velocity of the "
                                    "sonde (negative when falling), z'"})
    data["az"] = ("time", r["az"], {"units": "m s-2", "long_name": "upward acceleration of the "
                                    "sonde z'' (derivative of the smoothing spline of vz)"})
    data["air_density"] = ("time", r["rho"], {"standard_name": "air_density",
                                              "units": "kg m-3", "long_name": "air density"})
    ds = xr.Dataset(data, coords={
        "time": ("time", r["t"], {"standard_name": "time", "units": t_units, "axis": "T",
                                  "long_name": "time since launch"}),
        "height": ("time", r["z"], {"standard_name": "altitude", "units": "m", "positive": "up",
                                    "axis": "Z", "long_name": "GPS altitude"}),
    })
    ds.attrs = {"Conventions": "CF-1.8", "featureType": "trajectory",
                "title": "dropjax-retrieve: vertical and horizontal wind of one dropsonde",
                "source_file": r["info"]["source_file"],
                **{k: (v if isinstance(v, (int, float)) else str(v)) for k, v in meta.items()}}
    ds = ds.assign_coords(sonde=((), Path(r["info"]["source_file"]).name,
                                 {"cf_role": "trajectory_id"}))
    return ds


def figures(rows: list[dict], table: list[dict], out_dir) -> list[str]:
    """w(z) per method with its 1-sigma band for each sonde, and the batch's mean w(z)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..output import save_figure

    fig_dir = Path(out_dir) / "figures"
    fig_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    for r in rows:
        fig, ax = plt.subplots(figsize=(4.5, 6))
        zk = r["z"] / 1000.0
        for k, m in enumerate(W_METHODS):
            w, s = r[f"w_{m}"], r[f"w_sigma_{m}"]
            ax.fill_betweenx(zk, w - s, w + s, color=f"C{k}", alpha=0.15, lw=0)
            ax.plot(w, zk, f"C{k}-", lw=0.7, label=m)
        ax.axvline(0, color="k", lw=0.6)
        ax.set_xlabel("w (m/s)")
        ax.set_ylabel("height (km)")
        name = Path(r["info"]["source_file"]).name
        ax.set_title(name, fontsize=8)
        ax.legend(fontsize=7)
        ax.grid(alpha=0.3)
        fig.tight_layout()
        p = fig_dir / f"w_{name.replace('.nc', '').replace('.', '_')}.png"
        paths.append(save_figure(fig, p, dpi=100))
    fig, ax = plt.subplots(figsize=(4.5, 6))
    zc = np.array([0.5 * (b["z_bottom_m"] + b["z_top_m"]) for b in table]) / 1000.0
    for k, m in enumerate(W_METHODS):
        mean = np.array([b["w_mean_ms"].get(m, np.nan) for b in table])
        se = np.array([b["w_mean_se_ms"].get(m, np.nan) for b in table])
        ax.fill_betweenx(zc, mean - se, mean + se, color=f"C{k}", alpha=0.2, lw=0)
        ax.plot(mean, zc, f"C{k}o-", ms=3, label=m)
    ax.axvline(0, color="k", lw=0.6)
    ax.set_xlabel("batch mean w per 1 km band (m/s), +- its standard error")
    ax.set_ylabel("height (km)")
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    p = fig_dir / "w_batch_mean.png"
    paths.append(save_figure(fig, p))
    return paths
