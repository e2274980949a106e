"""The paper's experiment end to end (Li & Miller 2013, Sections 3.2-4).

    field -> ensemble -> 2 Hz samples -> retrievals -> (filter) -> composite -> scores

`evaluate` does everything after the integration on host arrays: every
horizontal retrieval (raw, find1, find2), every vertical-wind variant the paper
compares (conventional; Eq. 19 with true z', z'' and CD(alpha); with backward
differences; with CD = 0.61), the FOL87 spline filter, compositing in height
bins, and scores against the field's own statistics ("truth").

Scores (all over the composited bins that hold samples):
- `mean_rmse_ms[m]`: RMS over bins of (composited mean u - field mean u).
- `ti_rmse_pct[m]`: RMS over bins of (composited TI - field TI), in percent points.
- `w_rmse_ms[v]`: per bin, the triangular-weighted RMS of (w_retrieved - w_true) over
  the samples; then the RMS over bins. `w_mae_ms[v]`: the same with the mean absolute
  error (the paper's Figs. 17 and 19 "mean estimation error").
- `flux_rmse_m2s2[v]`: RMS over bins of (composited <u'w'> - field <u'w'>), u from
  the chosen horizontal retrieval, w from the vertical variant v.
- `vertical_accel_within_2_frac`: fraction of valid samples with |z''| <= 2 m/s^2.
- `mean_rmse_vs_sampled_ms`, `ti_rmse_vs_sampled_pct`: the same against the true wind
  at the sonde samples composited alike: the retrieval error alone, without the
  sampling error of a finite ensemble (which dominates the field-truth scores of
  small ensembles).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from . import composite as comp
from . import experiment_retrieval as ret
from . import smoothing
from .sampling import sample

VERTICAL_VARIANTS = {
    # name: (method, derivatives, cd)
    "conventional": ("conventional", "true", "const"),
    "conventional_fd": ("conventional", "fd", "const"),
    "eq19": ("eq19", "true", "true"),
    "eq19_fd": ("eq19", "fd", "true"),
    "eq19_const_cd": ("eq19", "true", "const"),
    "eq19_fd_const_cd": ("eq19", "fd", "const"),
    # z', z'' of a smoothing spline through the 2 Hz positions (sampling.spline_derivatives)
    "eq19_spline": ("eq19", "spline", "true"),
    "eq19_spline_const_cd": ("eq19", "spline", "const"),
}


def _np(x):
    return np.asarray(x, dtype=float)


def _rms(x):
    x = np.asarray(x, float)
    x = x[np.isfinite(x)]
    return float(np.sqrt(np.mean(x * x))) if x.size else float("nan")


def _retrieval_arrays(traj, phys: dict, horizontal_derivatives: str):
    """The retrievals of `retrieve_all` before any filter, as JAX arrays: one program (jit
    below), not one dispatch per operation (~700 small programs, each compiled once per
    process: most of the pipeline's retrieval time). The same operations in the same order."""
    s_true = sample(traj, "true")
    s_fd = sample(traj, "fd")
    s_spl = sample(traj, "spline")
    by_der = {"true": s_true, "fd": s_fd, "spline": s_spl}
    sh = by_der[horizontal_derivatives]
    g = phys["g"]
    out = {"z": s_true.z, "t": s_true.t, "valid": s_true.valid, "valid_fd": s_fd.valid,
           "valid_spline": s_spl.valid, "u_true": s_true.u, "v_true": s_true.v,
           "w_true": s_true.w, "az": s_true.az, "vx": s_true.vx, "_vz_true": s_true.vz,
           "_valid_h": sh.valid}
    for m in ret.HORIZONTAL:
        out[f"u_{m}"] = ret.horizontal(m, sh.vx, sh.ax, sh.vz, sh.az, g)
        out[f"v_{m}"] = ret.horizontal(m, sh.vy, sh.ay, sh.vz, sh.az, g)
    for name, (method, der, cd) in VERTICAL_VARIANTS.items():
        s = by_der[der]
        cdv = s.cd if cd == "true" else phys["cd_const"]
        out[f"w_{name}"] = ret.vertical(method, s.vz, s.az, cdv, phys["mass"], phys["rho"],
                                        phys["area"], g, phys["cd_const"])
    return out


_retrieval_arrays_jit = jax.jit(_retrieval_arrays, static_argnames="horizontal_derivatives")


def retrieve_all(traj, phys: dict, horizontal_derivatives: str = "true", filter_scale_m: float = 0.0):
    """All retrievals of an ensemble, as numpy arrays (n_drops, n_samples).

    **Arguments:**
    - `traj`: ensemble `Trajectory`.
    - `phys`: dict with mass, rho, area, g, cd_const (floats; rho may be an array of the
      samples' shape).
    - `horizontal_derivatives`: 'true', 'fd' or 'spline' x', x'' for wind finding.
    - `filter_scale_m`: if > 0, also return FOL87-filtered horizontal retrievals.

    **Returns:** dict with `z`, `valid`, `valid_fd`, true winds `u_true, v_true, w_true`,
    `az`, and `u_<m>`, `v_<m>` for m in raw/find1/find2 (plus `_filt` versions),
    `w_<variant>` for every vertical variant.
    """
    if horizontal_derivatives not in ("true", "fd", "spline"):
        raise ValueError(f"derivatives = {horizontal_derivatives!r}: choose one of "
                         "('true', 'fd', 'spline')")
    # phys as given: Python floats are weakly typed inside jit as they were eagerly (a float32
    # ensemble is retrieved in float32), and a new value is an argument, not a new program
    arrays = jax.device_get(_retrieval_arrays_jit(traj, phys, horizontal_derivatives))
    out = {k: (np.asarray(v) if k.startswith("valid") else _np(v)) for k, v in arrays.items()
           if not k.startswith("_")}
    if filter_scale_m > 0:
        hv = arrays["_valid_h"]
        dt = float(traj.t[0, 1] - traj.t[0, 0])
        for m in ret.HORIZONTAL:
            out[f"u_{m}_filt"] = _np(smoothing.smooth_profiles_time(
                jnp.asarray(out[f"u_{m}"]), hv, arrays["_vz_true"], dt, filter_scale_m))
    return out


def sonde_velocities(traj) -> dict:
    """What `profiles_on_bins(r, bins, "vx")` reads of `retrieve_all`'s result (`z`, `valid`,
    `vx`), without the retrievals: the model comparison needs only the sondes' own motion."""
    s = sample(traj, "true")
    return {"z": _np(s.z), "valid": np.asarray(s.valid), "vx": _np(s.vx)}


def evaluate(r: dict, truth: dict, bins: comp.Bins, horizontal: str = "find1",
             horizontal_derivatives: str = "true") -> tuple[dict, dict]:
    """Composite the retrievals `r` (from `retrieve_all`) and score them against `truth`
    (from `composite.field_truth`). Returns (scores, profiles): scores for summary.json
    and composited profiles (arrays over bins) for profiles.nc and the figures."""
    valid_h = {"true": r["valid"], "fd": r["valid_fd"], "spline": r["valid_spline"]}[
        horizontal_derivatives]
    z = r["z"]
    prof = {"truth_" + k: v for k, v in truth.items()}
    scores = {"mean_rmse_ms": {}, "ti_rmse_pct": {}, "w_rmse_ms": {}, "w_mae_ms": {},
              "flux_rmse_m2s2": {}, "mean_rmse_vs_sampled_ms": {}, "ti_rmse_vs_sampled_pct": {}}
    # the true wind at the sonde samples, composited the same way: the retrieval error
    # without the sampling error of a finite ensemble
    st_true = comp.composite(bins, z, r["u_true"], w=r["w_true"], valid=valid_h)
    prof["sampled_mean"], prof["sampled_ti"] = st_true["mean"], st_true["ti"]
    prof["sampled_flux"] = st_true["flux"]
    has = st_true["count"] > 0
    for m in ret.HORIZONTAL:
        st = comp.composite(bins, z, r[f"u_{m}"], valid=valid_h)
        prof[f"mean_{m}"], prof[f"ti_{m}"], prof["count"] = st["mean"], st["ti"], st["count"]
        scores["mean_rmse_ms"][m] = _rms((st["mean"] - truth["mean"])[has])
        scores["ti_rmse_pct"][m] = 100 * _rms((st["ti"] - truth["ti"])[has])
        scores["mean_rmse_vs_sampled_ms"][m] = _rms((st["mean"] - st_true["mean"])[has])
        scores["ti_rmse_vs_sampled_pct"][m] = 100 * _rms((st["ti"] - st_true["ti"])[has])
        if f"u_{m}_filt" in r:
            sf = comp.composite(bins, z, r[f"u_{m}_filt"], valid=valid_h)
            prof[f"ti_{m}_filt"] = sf["ti"]
            scores.setdefault("ti_rmse_pct_filtered", {})[m] = 100 * _rms((sf["ti"] - truth["ti"])[has])
    u_h = r[f"u_{horizontal}"]
    valid_by = {"true": r["valid"], "fd": r["valid_fd"], "spline": r["valid_spline"]}
    for name, (method, der, cd) in VERTICAL_VARIANTS.items():
        valid = valid_by[der] & valid_h
        err = r[f"w_{name}"] - r["w_true"]
        ms, _, _ = comp.weighted_mean(bins, z, err * err, valid)
        mae, _, _ = comp.weighted_mean(bins, z, np.abs(err), valid)
        prof[f"w_rmse_{name}"], prof[f"w_mae_{name}"] = np.sqrt(ms), mae
        scores["w_rmse_ms"][name] = _rms(np.sqrt(ms)[has])
        scores["w_mae_ms"][name] = float(np.nanmean(mae[has]))
        st = comp.composite(bins, z, u_h, w=r[f"w_{name}"], valid=valid)
        prof[f"flux_{name}"] = st["flux"]
        scores["flux_rmse_m2s2"][name] = _rms((st["flux"] - truth["flux"])[has])
    az = r["az"][r["valid"]]
    scores["vertical_accel_within_2_frac"] = float(np.mean(np.abs(az) <= 2.0))
    scores["w_error_reduction_eq19_pct"] = 100 * (1 - scores["w_mae_ms"]["eq19"]
                                                 / scores["w_mae_ms"]["conventional"])
    return scores, prof


def profiles_on_bins(r: dict, bins: comp.Bins, key: str = "vx") -> np.ndarray:
    """Each drop's `key` profile linearly interpolated to the bin centres, (n_drops, n_bins);
    NaN outside the heights the drop sampled. Used to compare single profiles across runs
    (model and inertia differences, paper Figs. 9 and 12)."""
    out = np.full((r["z"].shape[0], bins.centres.size), np.nan)
    for i in range(out.shape[0]):
        ok = r["valid"][i] & np.isfinite(r[key][i])
        if ok.sum() < 2:
            continue
        zz, vv = r["z"][i][ok][::-1], r[key][i][ok][::-1]  # increasing height
        inside = (bins.centres >= zz[0]) & (bins.centres <= zz[-1])
        out[i, inside] = np.interp(bins.centres[inside], zz, vv)
    return out
