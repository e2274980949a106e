"""What `dropjax-retrieve` reports: the `retrieve.json` bands and coverage, figures (the files
are `layout.py`).

Bands are 1 km in height (`BAND_M`); for each method: the pooled mean w, its RMS, the mean of w
minus ASPEN's w of the file, and the mean over sondes of their band means with its 1-sigma by
part (`uncertainty.py`: the noise averaged over each band's samples, a sonde's scatter and
density bias over the sondes, the drag law's own part kept whole).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from . import uncertainty as unc
from .sonde import W_METHODS

__all__ = ["BAND_M", "bands", "band_coverage", "figures"]

BAND_M = 1000.0

def _band_table(r: dict, m: str, band_m: float) -> dict:
    """{band index: (mean w_<m>, sigma parts)} of one sonde, all bands at once (bincount; the
    same as `uncertainty.mean_sigma` per band), cached in `r`."""
    cache = r.setdefault("_bands", {})
    if (m, band_m) in cache:
        return cache[(m, band_m)]
    w = r[f"w_{m}"]
    parts = {k: r[f"w_sigma_{k}_{m}"] for k in unc.PARTS}
    ok = np.isfinite(w) & np.isfinite(r["z"]) & (r["z"] >= 0)
    for v in parts.values():
        ok &= np.isfinite(v)
    idx = (r["z"][ok] // band_m).astype(int)
    out = {}
    if idx.size:
        n = np.bincount(idx)
        h, corr = r["info"]["spacing_s"], r["info"]["vz_noise_corr_s"]
        n_eff = np.maximum(1.0, n * h / max(h, corr if np.isfinite(corr) else 0.0))
        sums = {k: np.bincount(idx, (v[ok] ** 2 if k == "noise" else v[ok]))
                for k, v in parts.items()}
        wsum = np.bincount(idx, w[ok])
        for b in np.flatnonzero(n):
            sig = {k: float(np.sqrt(sums[k][b] / n[b] / n_eff[b])) if k == "noise"
                   else float(sums[k][b] / n[b]) for k in unc.PARTS}
            sig["total"] = float(np.sqrt(sum(v * v for v in sig.values())))
            out[int(b)] = (float(wsum[b] / n[b]), sig)
    cache[(m, band_m)] = out
    return out


def _sonde_band(r: dict, m: str, lo: float, band_m: float) -> tuple[float, dict] | None:
    """One sonde's band mean of w_<m> over [lo, lo + band_m) and its sigma parts."""
    return _band_table(r, m, band_m).get(int(round(lo / band_m)))


def _batch_sigma(sig: list[dict]) -> dict:
    """The sigma of the mean over sondes of their band means: the law's part is common to all
    (kept whole), the others independent between sondes (sqrt(sum s_i^2) / N)."""
    n = len(sig)
    out = {"law": float(np.mean([s["law"] or 0.0 for s in sig]))}
    for k in ("noise", "scatter", "density"):
        out[k] = float(np.sqrt(np.sum([(s[k] or 0.0) ** 2 for s in sig])) / n)
    out["total"] = float(np.sqrt(sum(v ** 2 for v in out.values())))
    return out


def bands(rows: list[dict], band_m: float = BAND_M) -> list[dict]:
    """The band table over the retrievals `rows` (outputs of `retrieve_sonde`): per band and
    method the pooled mean, RMS and mean difference from ASPEN's w of the samples, and the
    mean over sondes of each sonde's band mean (`w_batch_mean_ms`) with its 1-sigma and parts
    (`w_batch_mean_sigma_ms`; `w_mean_se_ms` is its total). For one sonde, its band means."""
    z = np.concatenate([r["z"] for r in rows])
    top = float(np.nanmax(z)) if z.size else 0.0
    edges = np.arange(0.0, band_m * (np.floor(top / band_m) + 2), band_m)
    cat = {k: np.concatenate([r[k] for r in rows]) for k in
           [f"w_{m}" for m in W_METHODS] + ["w_aspen_file"]}
    out = []
    for lo, hi in zip(edges[:-1], edges[1:]):
        sel = (z >= lo) & (z < hi)
        if not sel.any():
            continue
        row = {"z_bottom_m": float(lo), "z_top_m": float(hi), "n_samples": int(sel.sum()),
               "w_mean_ms": {}, "w_rms_ms": {}, "w_minus_aspen_mean_ms": {},
               "w_mean_se_ms": {}, "n_sondes": {}, "w_batch_mean_ms": {},
               "w_batch_mean_sigma_ms": {}}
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
            each = [b for b in (_sonde_band(r, m, lo, band_m) for r in rows)
                    if b is not None]
            sig = _batch_sigma([s for _, s in each])
            row["n_sondes"][m] = len(each)
            row["w_batch_mean_ms"][m] = float(np.mean([w_ for w_, _ in each]))
            row["w_batch_mean_sigma_ms"][m] = sig
            row["w_mean_se_ms"][m] = sig["total"]
        out.append(row)
    return out


def band_coverage(rows: list[dict], band_m: float = BAND_M) -> dict:
    """The share of per-sonde band means inside their own 68 % and 95 % intervals about 0
    (|mean w| <= 1 and 1.96 sigma), per method: near 0.68 / 0.95 when the sigma is honest and
    the band-mean air motion small against it. Band means of one sonde share its drag error,
    so the effective count is nearer the number of sondes than `n_band_means`."""
    out = {}
    for m in W_METHODS:
        zs = []
        for r in rows:
            top = float(np.nanmax(r["z"]))
            for lo in np.arange(0.0, top, band_m):
                b = _sonde_band(r, m, lo, band_m)
                if b is not None and b[1]["total"]:
                    zs.append(b[0] / b[1]["total"])
        zs = np.abs(np.asarray(zs))
        out[m] = {"n_band_means": int(zs.size), "n_sondes": len(rows),
                  "inside_68": float(np.mean(zs <= 1.0)) if zs.size else None,
                  "inside_95": float(np.mean(zs <= 1.96)) if zs.size else None}
    return out


def _wrap(law_label: str) -> str:
    import textwrap

    return "\n".join(textwrap.wrap(f"drag law (eq19*): {law_label}; conventional: ASPEN's "
                                    "constant CD", 70))


def figures(rows: list[dict], table: list[dict], out_dir, law_label: str = "",
            max_sondes: int | None = None) -> list[str]:
    """w(z) per method with its 1-sigma band for each sonde, and the batch's mean w(z); every
    figure names the drag law (`law_label`); per-sonde figures for the first `max_sondes`."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..output import save_figure

    fig_dir = Path(out_dir) / "figures"
    fig_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    for r in rows[:max_sondes]:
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
        ax.set_title(name + "\n" + _wrap(law_label), fontsize=6)
        ax.legend(fontsize=7)
        ax.grid(alpha=0.3)
        fig.tight_layout()
        p = fig_dir / f"w_{name.replace('.nc', '').replace('.', '_')}.png"
        paths.append(save_figure(fig, p, dpi=100))
    fig, ax = plt.subplots(figsize=(4.5, 6))
    zc = np.array([0.5 * (b["z_bottom_m"] + b["z_top_m"]) for b in table]) / 1000.0
    for k, m in enumerate(W_METHODS):
        mean = np.array([b["w_batch_mean_ms"].get(m, np.nan) for b in table])
        se = np.array([b["w_mean_se_ms"].get(m, np.nan) for b in table])
        ax.fill_betweenx(zc, mean - se, mean + se, color=f"C{k}", alpha=0.2, lw=0)
        ax.plot(mean, zc, f"C{k}o-", ms=3, label=m)
    ax.axvline(0, color="k", lw=0.6)
    ax.set_xlabel("batch mean w per 1 km band (m/s), +- its total 1-sigma")
    ax.set_title(_wrap(law_label), fontsize=6)
    ax.set_ylabel("height (km)")
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    p = fig_dir / "w_batch_mean.png"
    paths.append(save_figure(fig, p))
    return paths
