"""What a replay writes: `replay.nc` (CF trajectories, simulated and measured side by side),
the `replay.json` report, and the figures. NumPy only (never traced values)."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import xarray as xr

from .. import cf
from .compare import BAND_M

__all__ = ["replay_dataset", "report", "figures"]

def _start_utc(fall) -> float:
    """Seconds since 1970-01-01 UTC of a fall's first free-fall sample (NaN without a launch
    time in the file)."""
    try:
        t = np.datetime64(fall.launch_time.rstrip("Z"), "ms")
    except (ValueError, TypeError):
        return float("nan")
    if np.isnat(t):
        return float("nan")
    return float((t - np.datetime64("1970-01-01T00:00:00", "ms")) / np.timedelta64(1, "s")) \
        + float(fall.t0)


def replay_dataset(batch, result: dict, meta: dict) -> xr.Dataset:
    """CF discrete-sampling-geometry trajectories (dims `trajectory`, `obs`): the simulated
    series on the replay's 0.5 s grid and the measured ones interpolated onto it (NaN outside
    the measured span or after landing). `time(trajectory, obs)` is UTC (seconds since
    1970-01-01, from each file's launch time; NaN where a file has none), `time_since_free_fall
    (obs)` the common grid."""
    n = batch.n
    nt = int(batch.n_save)
    save_dt = float(batch.dt) * batch.n_inner
    t = np.arange(nt) * save_dt
    cols = {k: np.full((n, nt), np.nan) for k in cf.REPLAY}
    for i, s in enumerate(result["series"]):
        sim = s["sim"]
        k = sim["t"].size
        cols["z_sim"][i, :k], cols["vz_sim"][i, :k] = sim["z"], sim["vz"]
        cols["x_sim"][i, :k], cols["y_sim"][i, :k] = sim["x"], sim["y"]
        inside = t <= s["t"][-1]
        for name, v in (("z_meas", s["z"]), ("vz_meas", s["vz"]), ("x_meas", s["x"]),
                        ("y_meas", s["y"]), ("vz_sim_at_measured_height", s["vz_sim_at_z"]),
                        ("vz_residual", s["vz"] - s["vz_sim_at_z"])):
            ok = np.isfinite(v)
            if ok.sum() >= 2:
                col = np.interp(t, s["t"][ok], v[ok])
                col[~inside] = np.nan
                cols[name][i] = col
    data = {name: (("trajectory", "obs"), cols[name], cf.attrs(name, cf.REPLAY))
            for name in cf.REPLAY}
    sondes = result["sondes"]
    start = np.array([_start_utc(f) for f in batch.falls])
    ds = xr.Dataset(data, coords={
        "time": (("trajectory", "obs"), start[:, None] + t[None, :],
                 {"standard_name": "time", "units": "seconds since 1970-01-01 00:00:00",
                  "calendar": "standard", "axis": "T",
                  "long_name": "time (UTC) of the replay sample"}),
        "time_since_free_fall": ("obs", t, {"units": "s",
                                            "long_name": "time since the first free-fall sample"}),
        "trajectory": ("trajectory", np.array([Path(s["source_file"]).name for s in sondes]),
                       {"cf_role": "trajectory_id", "long_name": "measured sonde file"}),
    })
    for key, units, long in (("fall_time_measured_s", "s", "measured free-fall time"),
                             ("fall_time_simulated_s", "s", "simulated free-fall time"),
                             ("vz_rms_ms", "m s-1", "RMS vz residual at the same height"),
                             ("vz_mean_residual_ms", "m s-1",
                              "mean vz residual, measured minus model vz (vz positive up)"),
                             ("fall_speed_mean_residual_ms", "m s-1",
                              "mean fall-speed residual, measured minus model fall speed "
                              "(positive down: + falls faster than the model; the loop's sign)")):
        vals = np.array([np.nan if s[key] is None else s[key] for s in sondes], float)
        ds[key] = ("trajectory", vals, {"units": units, "long_name": long})
    ds["sonde_type"] = ("trajectory", np.array([s["sonde_type"] for s in sondes]),
                        {"long_name": "ASPEN fall-model setting of the sonde"})
    ds.attrs = {"Conventions": "CF-1.8", "featureType": "trajectory",
                "title": "dropjax replay: measured sondes flown through their own air and wind",
                **{k: (v if isinstance(v, (int, float)) else str(v)) for k, v in meta.items()}}
    return ds


def report(result: dict, batch, meta: dict, rejected: list, timing: dict,
           baseline: dict | None = None) -> dict:
    """The `replay.json` content."""
    out = {"summary": result["summary"], "bands": result["bands"], "band_m": BAND_M,
           "sondes": result["sondes"], "drag_law": meta.get("drag_law"),
           "model": meta.get("model"), "density": meta.get("density"),
           "rejected": [{"source_file": s, "reason": r, "code": c} for s, r, c in rejected],
           "timing_s": timing}
    if baseline is not None:
        out["baseline"] = baseline
    return out


#: At most this many per-sonde panels in `figures/vz_profiles.png`.
MAX_PANELS = 24


def figures(result: dict, out_dir, title: str, baseline: dict | None = None) -> list[str]:
    """vz(z) measured vs simulated per sonde (one panel each), and the batch's residual by
    height (with the baseline law's, when given). Returns the paths written."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..output import save_figure

    out_dir = Path(out_dir) / "figures"
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    series, sondes = result["series"], result["sondes"]
    n_all = len(series)
    # a panel per sonde up to MAX_PANELS; a campaign shows that many, evenly spaced through the
    # batch (1,000 panels took minutes to lay out and drew a 500-inch figure no one can read)
    shown = (np.arange(n_all) if n_all <= MAX_PANELS else
             np.unique(np.linspace(0, n_all - 1, MAX_PANELS).round().astype(int)))
    series, sondes = [series[i] for i in shown], [sondes[i] for i in shown]
    n = len(series)
    ncol = min(6, n)
    nrow = int(np.ceil(n / ncol))
    fig, axes = plt.subplots(nrow, ncol, figsize=(2.4 * ncol, 3.0 * nrow), sharey=True,
                             squeeze=False)
    for ax, s, rec in zip(axes.ravel(), series, sondes):
        ax.plot(-s["vz"], s["z"] / 1000.0, ".", ms=1, color="0.5", label="measured")
        ax.plot(-s["sim"]["vz"], s["sim"]["z"] / 1000.0, "C1-", lw=1.2, label="simulated")
        ax.set_title(Path(rec["source_file"]).name.replace("QC.nc", ""), fontsize=7)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
    for ax in axes.ravel()[n:]:
        ax.axis("off")
    axes[0, 0].legend(fontsize=6)
    for ax in axes[:, 0]:
        ax.set_ylabel("height (km)", fontsize=8)
    for ax in axes[-1]:
        ax.set_xlabel("fall speed (m/s)", fontsize=8)
    fig.suptitle(f"measured vs simulated fall speed: {title}" + (
        f" ({n} of {n_all} sondes, evenly spaced through the batch)" if n < n_all else ""),
        fontsize=9)
    fig.tight_layout()
    p = out_dir / "vz_profiles.png"
    paths.append(save_figure(fig, p))

    fig, ax = plt.subplots(figsize=(4.5, 5.5))
    runs = [(title, result)] + ([(baseline["drag_law"], baseline)] if baseline else [])
    for k, (label, res) in enumerate(runs):
        z = np.concatenate([s["z"] for s in res["series"]])
        r = np.concatenate([s["vz"] - s["vz_sim_at_z"] for s in res["series"]])
        ok = np.isfinite(r)
        edges = np.arange(0.0, np.nanmax(z[ok]) + 500.0, 500.0)
        idx = np.digitize(z[ok], edges) - 1
        mid, mean, sd = [], [], []
        for j in range(edges.size - 1):
            m = idx == j
            if m.sum() > 10:
                mid.append(0.5 * (edges[j] + edges[j + 1]))
                mean.append(r[ok][m].mean())
                sd.append(r[ok][m].std())
        mid, mean, sd = map(np.asarray, (mid, mean, sd))
        ax.fill_betweenx(mid / 1000.0, mean - sd, mean + sd, color=f"C{k}", alpha=0.2)
        ax.plot(mean, mid / 1000.0, f"C{k}-", label=f"{label}: RMS "
                f"{res['summary']['vz_rms_ms']:.2f} m/s")
    ax.axvline(0.0, color="k", lw=0.8)
    ax.set_xlabel("vz residual, measured - simulated (m/s)\n(< 0: falls faster than the model)")
    ax.set_ylabel("height (km)")
    ax.set_title("residual by height (mean +- sd, 500 m bands)", fontsize=9)
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    p = out_dir / "residual_by_height.png"
    paths.append(save_figure(fig, p))
    return paths
