"""Monte Carlo check of the stated uncertainty: synthetic sondes with known drag, w and noise.

`synthetic_batch(n, ...)` draws `n` sondes whose truth is known and whose errors are drawn from
exactly the distributions the retrieval states (`uncertainty.py`):

- each sonde's drag law is the stated law plus a draw from its covariance (cd_scale, beta) and
  ONE log-CD offset of SD `scatter_sd_log_cd` for its whole fall;
- its p and T sensors carry a bias of SD `p_sigma_pa`, `t_sigma_k` for the whole fall;
- it falls at its terminal speed through the synthetic tropical atmosphere
  (`io.synthetic.synthetic_atmosphere`) and a red vertical air motion (AR(1), `w_sd`,
  `w_tau_s`), all sondes integrated together (explicit steps vectorised over sondes);
- white noise of SD `vz_noise_ms` is added to its measured z' (the retrieval estimates it from
  the record, it is not told).

`coverage(rows, truths)` gives the share of retrieved w within 1 and 1.96 stated sigma of the
truth, per sample and per sonde 1 km band mean (`uncertainty.mean_sigma`), per method.
Samples of one sonde share its drag error, so the effective count is nearer the number of
sondes than of samples: `coverage` also reports the binomial SE for `n_sondes`.
"""
from __future__ import annotations

import numpy as np

from .. import fall
from ..atmosphere import R_DRY_ASPEN_QC, rho_dry, sutherland_mu
from ..constants import SONDES, G
from ..io.common import build_sonde_dataset
from ..io.synthetic import synthetic_atmosphere
from . import uncertainty as unc

__all__ = ["synthetic_batch", "coverage"]

RD41 = SONDES["RD41"]


def synthetic_batch(n: int, law: fall.DragLaw, cov, *, scatter_sd_log_cd: float,
                    vz_noise_ms: float = 0.3, p_sigma_pa: float = unc.P_SIGMA_PA,
                    t_sigma_k: float = unc.T_SIGMA_K, w_sd: float = 0.3, w_tau_s: float = 20.0,
                    z0_range=(3000.0, 8000.0), dt: float = 0.5, seed: int = 0):
    """`(datasets, truths)`: `n` synthetic sondes in the readers' layout and, per sonde, a dict
    of the truth at each sample (`t`, `w`, `log_cd_offset`). See the module docstring."""
    rng = np.random.default_rng(seed)
    zg, pg, Tg, rhg = synthetic_atmosphere(dT0=12.0, rh0=0.85)
    cov = np.zeros((2, 2)) if cov is None else np.asarray(cov, float)
    theta = rng.multivariate_normal([float(law.cd_scale), float(law.beta)], cov, size=n,
                                    method="eigh")
    dlog = rng.normal(0.0, scatter_sd_log_cd, n)
    bp = rng.normal(0.0, p_sigma_pa, n)
    bT = rng.normal(0.0, t_sigma_k, n)
    z0 = rng.uniform(*z0_range, n)
    m, a, cd = RD41["mass"], RD41["area"], RD41["cd"]
    true_law = fall.DragLaw(cd_scale=(theta[:, 0] * np.exp(dlog))[:, None],
                            beta=theta[:, 1][:, None], re_ref=float(law.re_ref), reynolds=True)
    rho_g = rho_dry(pg, Tg, R_DRY_ASPEN_QC)
    v_tab = fall.fall_speed(m, rho_g[None, :], a, cd, sutherland_mu(Tg)[None, :], true_law,
                            g=G)                                     # (n, nz)
    dzg = float(zg[1] - zg[0])
    n_t = int(np.ceil(z0_range[1] / 4.0 / dt)) + 2               # slower than 4 m/s never
    phi = np.exp(-dt / w_tau_s)
    w = rng.normal(0.0, w_sd, n)
    z = z0.copy()
    Z, VZ, W = np.full((n_t, n), np.nan), np.full((n_t, n), np.nan), np.full((n_t, n), np.nan)
    rows = np.arange(n)
    for k in range(n_t):
        alive = z > 0.0
        if not alive.any():
            break
        j = np.clip((z / dzg).astype(int), 0, zg.size - 2)
        f = np.clip(z / dzg - j, 0.0, 1.0)
        V = v_tab[rows, j] * (1.0 - f) + v_tab[rows, j + 1] * f
        vz = w - V
        Z[k], VZ[k], W[k] = np.where(alive, z, np.nan), np.where(alive, vz, np.nan), \
            np.where(alive, w, np.nan)
        z = np.where(alive, z + dt * vz, z)
        w = phi * w + np.sqrt(1.0 - phi * phi) * w_sd * rng.normal(0.0, 1.0, n)
    noise = rng.normal(0.0, vz_noise_ms, Z.shape)
    datasets, truths = [], []
    release = np.datetime64("2024-08-13T12:00:00", "ns")
    for s in range(n):
        ok = np.isfinite(Z[:, s])
        zs = Z[ok, s]
        t = np.arange(zs.size) * dt
        p = np.interp(zs, zg, pg) + bp[s]
        T = np.interp(zs, zg, Tg) + bT[s]
        data = {"z": zs, "z_geopotential": zs, "p": p, "T": T, "rh": np.interp(zs, zg, rhg),
                "vz": VZ[ok, s] + noise[ok, s], "u": np.full(zs.size, 5.0),
                "v": np.full(zs.size, -2.0), "lat": np.full(zs.size, 13.0),
                "lon": np.full(zs.size, -57.0)}
        attrs = {"sonde_id": f"MC{s:05d}", "source_file": f"montecarlo_{s:05d}",
                 "file_kind": "synthetic", "mass_kg": m, "chute_area_m2": a, "drag_coef": cd,
                 "sonde_type": "RD41"}
        datasets.append(build_sonde_dataset(release + (t * 1e9).astype("timedelta64[ns]"),
                                            release, data, attrs))
        truths.append({"t": t, "w": W[ok, s], "log_cd_offset": float(
            np.log(true_law.cd_scale[s, 0] / float(law.cd_scale)))})
    return datasets, truths


def coverage(rows: list[dict], truths: list[dict], methods=("eq19", "eq19_no_accel"),
             band_m: float = 1000.0) -> dict:
    """Share of |w - w_true| within 1 and 1.96 stated sigma, per sample and per sonde band
    mean, per method (module docstring)."""
    out = {}
    n = len(rows)
    for m in methods:
        zs, zb = [], []
        for r, tr in zip(rows, truths):
            wt = np.interp(r["t"], tr["t"], tr["w"])
            e = r[f"w_{m}"] - wt
            ok = np.isfinite(e)
            zs.append(np.abs(e[ok]) / r[f"w_sigma_{m}"][ok])
            parts = {k: r[f"w_sigma_{k}_{m}"] for k in unc.PARTS}
            for lo in np.arange(0.0, float(np.nanmax(r["z"])), band_m):
                sel = ok & (r["z"] >= lo) & (r["z"] < lo + band_m)
                if sel.sum() < 10:
                    continue
                s = unc.mean_sigma(parts, sel, r["info"]["spacing_s"],
                                   r["info"]["vz_noise_corr_s"])
                zb.append(abs(float(np.mean(e[sel]))) / s["total"])
        zs, zb = np.concatenate(zs), np.asarray(zb)
        out[m] = {"n_samples": int(zs.size), "n_band_means": int(zb.size), "n_sondes": n,
                  "sample_inside_68": float(np.mean(zs <= 1.0)),
                  "sample_inside_95": float(np.mean(zs <= 1.96)),
                  "band_inside_68": float(np.mean(zb <= 1.0)),
                  "band_inside_95": float(np.mean(zb <= 1.96)),
                  "binomial_se_68_sondes": float(np.sqrt(0.68 * 0.32 / n)),
                  "binomial_se_95_sondes": float(np.sqrt(0.95 * 0.05 / n))}
    return out
