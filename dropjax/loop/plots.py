"""Figures of a loop run: residual against height before/after, residual spectra, w profile."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..output import atomic_write
from .effects import pendulum_state

__all__ = ["make_figures"]


def _save(fig, path: Path):
    """Save via a temporary file renamed over ``path`` (never a half-written figure)."""
    def write(tmp):
        fig.savefig(tmp, dpi=120, format=path.suffix.lstrip("."))

    atomic_write(path, write)


def _layer_means(z, r, dz=500.0):
    edges = np.arange(0.0, np.nanmax(z) + dz, dz)
    idx = np.digitize(z, edges) - 1
    zc, m = [], []
    for k in range(edges.size - 1):
        sel = idx == k
        if sel.sum() >= 5:
            zc.append(0.5 * (edges[k] + edges[k + 1]))
            m.append(np.mean(r[sel]))
    return np.array(zc), np.array(m)


def make_figures(result, out_dir) -> list[str]:
    """Write ``residual_vs_height.png``, ``residual_spectra.png`` and ``w_profile.png`` into
    ``out_dir``; returns the file names."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    names = []
    rep = result.report
    S, E = result.fit_samples, result.eval_samples
    sets = [("fitting sondes (in-sample)", S, result.resid_before_fit, result.resid_after_fit),
            (f"held-out sondes ({rep.get('heldout')})", E, result.resid_before_eval,
             result.resid_after_eval)]
    fig, axes = plt.subplots(1, 2, figsize=(11, 6), sharey=True)
    for ax, (title, SS, rb, ra) in zip(axes, sets):
        ax.plot(rb, SS.z / 1e3, ".", ms=1, alpha=0.15, color="0.5", label="before (baseline)")
        ax.plot(ra, SS.z / 1e3, ".", ms=1, alpha=0.15, color="tab:blue", label="after")
        for r, col, lab in ((rb, "k", "before, 500 m mean"), (ra, "tab:red", "after, 500 m mean")):
            zc, m = _layer_means(SS.z, r)
            ax.plot(m, zc / 1e3, "-", color=col, lw=2, label=lab)
        ax.axvline(0.0, color="b", lw=0.7)
        ax.set_xlim(-4, 5)
        ax.set_title(f"{title}\nRMS {np.sqrt(np.nanmean(rb ** 2)):.3f} -> "
                     f"{np.sqrt(np.nanmean(ra ** 2)):.3f} m/s", fontsize=9)
        ax.set_xlabel("measured - model fall speed (m/s)")
    axes[0].set_ylabel("height (km)")
    axes[0].legend(fontsize=7, markerscale=8, loc="upper left")
    fig.suptitle("dropjax-loop: fall-speed residual; effects added: "
                 + (", ".join(rep.get("effects_added", [])) or "none"), fontsize=10)
    fig.tight_layout()
    _save(fig, out_dir / "residual_vs_height.png")
    plt.close(fig)
    names.append("residual_vs_height.png")

    fig, ax = plt.subplots(figsize=(7, 5))
    styles = {"fit_before": ("0.6", "-", 3.0, "fitting, before"),
              "fit_after": ("tab:red", "-", 1.2, "fitting, after"),
              "heldout_before": ("0.3", "--", 3.0, "held-out, before"),
              "heldout_after": ("tab:blue", "--", 1.2, "held-out, after")}
    for key, (f, p, n) in result.spectra.items():
        if p is None:
            continue
        col, ls, lw, lab = styles[key]
        ax.loglog(f[1:], p[1:], ls, color=col, lw=lw, label=f"{lab} ({n} sondes)")
    band = result.model.settings.pendulum_band_hz
    ax.axvspan(band[0], band[1], color="y", alpha=0.1, label="pendulum search band")
    f_pend = pendulum_state(result.model).f_hz
    if f_pend:
        ax.axvline(f_pend, color="tab:green", lw=1, label="pendulum f")
    ax.set_xlabel("frequency (Hz)")
    ax.set_ylabel("residual PSD (m^2 s^-2 Hz^-1)")
    ax.set_title("fall-speed residual spectra (mean over sondes)", fontsize=10)
    ax.legend(fontsize=7)
    fig.tight_layout()
    _save(fig, out_dir / "residual_spectra.png")
    plt.close(fig)
    names.append("residual_spectra.png")

    wp = rep.get("w_profile") or {}
    if wp.get("z_m"):
        fig, ax = plt.subplots(figsize=(5, 6))
        z = np.array(wp["z_m"]) / 1e3
        w = np.array(wp["w_ms"], float)
        se = np.array([np.nan if s is None else s for s in wp["se_ms"]], float)
        ax.errorbar(w, z, xerr=se, fmt="o-", ms=3, color="tab:blue", capsize=2)
        ax.axvline(0.0, color="k", lw=0.7)
        ax.set_xlabel("retrieved mean vertical air motion w (m/s)")
        ax.set_ylabel("height (km)")
        ax.set_title(f"w profile ({wp.get('layer_m', 500):g} m layers, +- 1 SE over sondes)",
                     fontsize=9)
        fig.tight_layout()
        _save(fig, out_dir / "w_profile.png")
        plt.close(fig)
        names.append("w_profile.png")
    return names
