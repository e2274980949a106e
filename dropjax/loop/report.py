"""The loop's report: the retrieved w profile, the drag by height, residual tables, and
``loop_report.json`` itself (assembled by :func:`build_report`, written atomically by
:func:`write_report_atomic`)."""
from __future__ import annotations

import dataclasses
import json
import os
import time
from pathlib import Path

import numpy as np

from .. import fall
from ..output import atomic_write, json_ready
from .effects import EFFECTS, VerticalAirMotion, layer_index, predict, predict_parts
from .features import FallSamples
from .spectra import peak_prominence
from .split import data_w

__all__ = ["band_table", "build_report", "drag_by_height", "mean_finite", "rms_finite",
           "w_profile", "write_report_atomic"]

BANDS_KM = (0, 2, 5, 10, 15)


def rms_finite(x) -> float:
    """RMS of the finite values (NaN when there are none)."""
    x = np.asarray(x, float)
    x = x[np.isfinite(x)]
    return float(np.sqrt(np.mean(x * x))) if x.size else float("nan")


def mean_finite(x) -> float:
    """Mean of the finite values (NaN when there are none)."""
    x = np.asarray(x, float)
    x = x[np.isfinite(x)]
    return float(np.mean(x)) if x.size else float("nan")


def w_profile(model, S: FallSamples, law_cov=None, laplace_sd=None, laplace_mean=None) -> dict:
    """The retrieved mean vertical air motion on the layer grid: the fitted layer w (when the
    model has ``vertical_air_motion``) minus the final residual's layer mean (w = -(measured -
    model) for a model without w).

    Two standard errors: ``se_ms`` from the spread of the sondes' layer means (the drag law
    held at its fit), and ``se_total_ms``, which adds the drag law's part: a w layer is the
    layer's mean fall speed minus the law's, so the law's covariance ``law_cov = (names,
    cov)`` (``fit.shared_covariance``, sonde-clustered) enters through J_k = d(layer-k mean
    of the model's fall speed) / d(law parameters), J_k C J_k'. That part is one error for the
    whole column (a drag scale shifts every layer together), so ``se_law_ms`` is stated
    apart; a w layer off its truth by 3 ``se_ms`` but 1 ``se_total_ms`` is the law's
    uncertainty, not the air's. ``laplace_sd``: the layers' posterior SDs of the Laplace
    approximation (``laplace.laplace_summary``, per layer of the grid; w beside a drag scale),
    which include the w prior's shrinkage that the sum above leaves out: ``se_total_ms`` is the
    larger of the two, ``se_laplace_ms`` the Laplace SD. With ``laplace_mean`` (the layers'
    posterior means, same grid) ``w_ms`` is the posterior mean, the estimate those SDs belong
    to, and ``w_data_ms`` the layer mean above (docs/loop.md 7.5e: over 8 seeds of a Reynolds
    law beside w layers aloft, RMS error 0.049 against 0.055 m/s, in the layers 3-7 sondes
    cross 0.065 against 0.086 m/s)."""
    st = model.settings
    r = S.meas - predict(model, S)
    li = layer_index(S.z, st)
    edges = st.layer_edges()
    w_layer = data_w(model, S, r)
    law_var = _law_part_of_w(model, S, li, law_cov)
    z_m, w_ms, se, se_law, se_tot, n_s, n_samp, se_lap = [], [], [], [], [], [], [], []
    w_data = []
    for k in range(st.n_layers()):
        sel = li == k
        if sel.sum() < 5:
            continue
        per = []
        for s in np.unique(S.sonde[sel]):
            m = sel & (S.sonde == s)
            if m.sum() >= 5:
                per.append(np.mean(r[m]))
        z_m.append(0.5 * (edges[k] + edges[k + 1]))
        w_data.append(float(w_layer[k]))
        w_ms.append(w_data[-1] if laplace_mean is None else float(laplace_mean[k]))
        sd = float(np.std(per, ddof=1) / np.sqrt(len(per))) if len(per) > 1 else None
        se.append(sd)
        se_law.append(float(np.sqrt(law_var[k])))
        tot = None if sd is None else float(np.sqrt(sd * sd + law_var[k]))
        lap = None if laplace_sd is None else float(laplace_sd[k])
        se_lap.append(lap)
        se_tot.append(tot if lap is None or tot is None else max(tot, lap))
        n_s.append(len(per))
        n_samp.append(int(sel.sum()))
    extra = {"se_laplace_ms": se_lap} if laplace_sd is not None else {}
    if laplace_mean is not None:
        extra["w_data_ms"] = w_data
    return {"z_m": z_m, "w_ms": w_ms, "se_ms": se, "se_law_ms": se_law, "se_total_ms": se_tot,
            **extra, "n_sondes": n_s, "n_samples": n_samp, "layer_m": st.layer_m,
            "from": ("the Laplace posterior mean of the vertical_air_motion layers (w_data_ms: "
                     "the fitted layers minus the final residual's layer mean)"
                     if laplace_mean is not None else
                     "fitted vertical_air_motion layers minus the final residual's layer mean"
                     if model.has(VerticalAirMotion.name) else
                     "minus the final model's residual layer mean (vertical_air_motion was "
                     "not added: not significant)"),
            "se": ("se_ms: sondes' spread of layer means / sqrt(n), the law held; se_law_ms: "
                   "the drag law's covariance through each layer's mean fall speed (one error "
                   "for the whole column); se_total_ms: both (or the Laplace posterior SD "
                   "se_laplace_ms where that is larger)"),
            "sign": "w positive up; measured fall speed = model fall speed - w"}


def _law_part_of_w(model, S: FallSamples, li, law_cov) -> np.ndarray:
    """Per layer, the variance of its w from the drag law's parameters (``law_cov``: names
    ``"effect.parameter"`` and covariance): forward differences of the layer-mean model fall
    speed, the other parameters (w, per-sonde terms) held."""
    n_l = model.settings.n_layers()
    if law_cov is None or not law_cov[0]:
        return np.zeros(n_l)
    names, cov = law_cov
    m = model.copy()
    base = predict(m, S)
    cnt = np.maximum(np.bincount(li, minlength=n_l), 1)
    J = np.zeros((n_l, len(names)))
    for j, name in enumerate(names):
        eff, par = name.split(".", 1)
        i = EFFECTS[eff].shared_names(m).index(par)
        x = m.shared[eff][i]
        h = 1e-6 * max(1.0, abs(x))
        m.shared[eff][i] = x + h
        d = (predict(m, S) - base) / h
        m.shared[eff][i] = x
        d = np.where(np.isfinite(d), d, 0.0)
        J[:, j] = np.bincount(li, d, minlength=n_l) / cnt
    return np.maximum(np.einsum("kj,jl,kl->k", J, np.asarray(cov, float), J), 0.0)


def drag_by_height(model, S: FallSamples, bands_km=BANDS_KM) -> list:
    """The drag the model implies, by height band: median Reynolds number Re = rho V d / mu
    and effective CD = 2 m g / (rho A V^2) of the model's shared fall speed V (a new sonde:
    per-sonde factors at their population value, no additive terms, only the steady effects:
    g without z'')."""
    m = model.copy()
    m.effects = [e for e in m.effects if EFFECTS[e].steady]
    V, _, _ = predict_parts(m, S)
    for e in m.effect_objects():
        f = e.population_factor(m) if e.local else None
        if f is not None:
            V = V * f
    rho = S.rho(m.density)
    re = fall.reynolds_number(rho, V, S.diam, S.mu)
    cd = fall.cd_from_fall_speed(V, S.mass, rho, S.area, m.settings.g)
    out = []
    for lo, hi in zip(bands_km[:-1], bands_km[1:]):
        sel = (S.z >= lo * 1e3) & (S.z < hi * 1e3)
        if sel.sum() < 10:
            continue
        out.append({"band_km": [lo, hi], "n": int(sel.sum()),
                    "re_median": float(np.median(re[sel])),
                    "cd_effective_median": float(np.median(cd[sel])),
                    "cd_file_median": float(np.median(S.cd[sel]))})
    return out


def band_table(S: FallSamples, resid, bands_km=BANDS_KM) -> list:
    """Mean and RMS of the residual per height band."""
    out = []
    for lo, hi in zip(bands_km[:-1], bands_km[1:]):
        sel = (S.z >= lo * 1e3) & (S.z < hi * 1e3)
        out.append({"band_km": [lo, hi], "n": int(sel.sum()), "mean_ms": mean_finite(resid[sel]),
                    "rms_ms": rms_finite(resid[sel])})
    return out


def _per_sonde(sets) -> list:
    """One line per sonde of each ``(samples, resid_before, resid_after, label)`` set."""
    out = []
    for SS, rb, ra, label in sets:
        if SS is None:
            continue
        for s, idx in SS.sonde_slices().items():
            info = SS.sondes[s]
            out.append({"set": label, "source_file": Path(info.source_file).name,
                        "sonde_id": info.sonde_id, "n": int(idx.size), "z_top_m": info.z_top_m,
                        "rms_before_ms": rms_finite(rb[idx]), "rms_after_ms": rms_finite(ra[idx]),
                        "mean_before_ms": mean_finite(rb[idx]),
                        "mean_after_ms": mean_finite(ra[idx])})
    return out


def _spectrum_peaks(spectra: dict, band) -> dict:
    peak = {}
    for key in ("fit_before", "fit_after"):
        f, p, n = spectra[key]
        if p is not None:
            fpk, prom = peak_prominence(f, p, band)
            peak[key] = {"f_peak_hz": fpk, "prominence": prom, "n_sondes": n}
    return peak


def _criterion(settings, S: FallSamples, n_folds: int) -> dict:
    return {"kind": "K-fold cross-validation by sonde", "folds": n_folds,
            "mean_effects": "held-out fall-speed residual: score = mean over sondes of "
                            "log MSE_s; gain = mean log(MSE_s before / MSE_s after); "
                            "significant when gain > z SE (over sondes) and gain > "
                            "min_rel_gain; one-SE rule by parameter count",
            "variance_effects": "per-sonde departures from the shared model "
                                "(sonde_drag_scatter): the split-half between-sonde "
                                "variance on the fitting sondes (Fisher z of the halves' "
                                "correlation > z, and > min_rel_gain of the residual's "
                                "mean square); added only when no mean effect is "
                                "significant; never fitted to a held-out sonde to score it",
            "noise_effects": "held-out Gaussian log-likelihood of the residual's "
                             "innovations (AR(1) vs ARMA(1,1)); added only when no mean "
                             "or variance effect is significant",
            "z": settings.criterion.z, "min_rel_gain": settings.criterion.min_rel_gain,
            "local_parameters": f"fitted on one parity of {settings.features.block_s:g}"
                                " s interleaved blocks of the held-out sonde, scored on "
                                "the other"}


def heldout_by_band(S: FallSamples, resid: dict, band_km: float = 2.0) -> list:
    """Per ``band_km`` height band (from the surface to the top sample) of the evaluation
    sondes: the mean and RMS residual (measured - model,
    m/s) of the baseline (``before``), of the final model with its shared part only (no fit
    to the held-out sondes: ``shared_only``) and with its per-sonde terms fitted on other
    samples of each held-out sonde (``with_per_sonde_terms``), and the sondes in the band."""
    out = []
    top = float(np.max(S.z)) / 1e3 if S.n else 0.0
    edges = np.arange(0.0, top + band_km, band_km)
    for lo, hi in zip(edges[:-1], edges[1:]):
        sel = (S.z >= lo * 1e3) & (S.z < hi * 1e3)
        if not sel.any():
            continue
        row = {"band_km": [float(lo), float(hi)], "n": int(sel.sum()),
               "n_sondes": int(np.unique(S.sonde[sel]).size)}
        for key in ("before", "shared_only", "with_per_sonde_terms"):
            row[f"{key}_mean_ms"] = mean_finite(resid[key][sel])
            row[f"{key}_rms_ms"] = rms_finite(resid[key][sel])
        out.append(row)
    return out


def build_report(*, core: dict, settings, data, holdout, kind: str, mixed: str, S, H,
                 eval_S, rejected, rejected_h, resid: dict, spectra: dict, horizontal: dict,
                 warnings: list, n_folds: int, t_read: float, t_total: float) -> dict:
    """``loop_report.json`` (JSON-ready) from the selection's ``core`` and the run's pieces.

    **Arguments:** the selection's `core` (``select.run_loop_on_samples``), the `settings`, the
    sources `data`/`holdout` and reader options `kind`/`mixed`, the fitting / held-out /
    evaluation samples `S`/`H`/`eval_S`, the rejected-file lists, the residuals `resid`
    (``before_fit``, ``after_fit``, ``before_eval``, ``after_eval``, ``after_cv``), the
    `spectra` (``residual_spectrum`` per key), the `horizontal` residual, `warnings`, the
    number of folds and the timings.

    **Returns:** the report dict (``docs/loop.md`` sec. 6).
    """
    core = dict(core)
    loop_seconds = core.pop("loop_seconds")
    has_h = holdout not in (None, "", [])
    report = {
        "dropjax_loop_report": 1,
        "residual_sign": ("measured minus model fall speed (positive down): + falls faster "
                          "than the model, the sign of replay's fall_speed_* keys"),
        "created_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "data": {"fit": {"source": json_ready(data), "sondes": [i.as_dict() for i in S.sondes],
                         "n_samples": S.n, "rejected": rejected, "types": S.type_counts()},
                 "holdout": ({"source": json_ready(holdout),
                              "sondes": [i.as_dict() for i in H.sondes] if H is not None else [],
                              "n_samples": H.n if H is not None else 0,
                              "types": H.type_counts() if H is not None else {},
                              "rejected": rejected_h} if has_h else None),
                 "kind": kind, "mixed": mixed},
        "settings": json_ready(dataclasses.asdict(settings)),
        "baseline": {"description": "ASPEN's point model V_t = sqrt(2 m g / (rho CD A)) "
                                    "(dropjax.fall.terminal_speed), m, A, CD from the file "
                                    "attributes, no vertical air motion",
                     "density": settings.base_density, "r_dry": settings.features.r_dry,
                     "g": settings.effects.g,
                     "bands_fit": band_table(S, resid["before_fit"]),
                     "bands_heldout": band_table(eval_S, resid["before_eval"])},
        "criterion": _criterion(settings, S, n_folds),
        **core,
        "bands_after_heldout": band_table(eval_S, resid["after_eval"]),
        "heldout_by_band": heldout_by_band(eval_S, {
            "before": resid["before_eval"], "shared_only": resid["shared_only_eval"],
            "with_per_sonde_terms": resid["after_eval"]}),
        "per_sonde": _per_sonde([
            (S, resid["before_fit"], resid["after_cv"], "fit (cross-validated)"),
            (H, resid["before_eval"], resid["after_eval"], "holdout")]),
        "horizontal": horizontal,
        "spectrum_peaks": _spectrum_peaks(spectra, settings.effects.pendulum_band_hz),
        "warnings": warnings,
        "timings_s": {"read": t_read, "loop": loop_seconds, "total": t_total},
    }
    return json_ready(report)


def write_report_atomic(report: dict, path) -> Path:
    """Write the report as JSON (``dropjax.output.json_ready``: NaN -> null) to a temporary
    file in the same folder, then rename it over ``path`` (``dropjax.output.atomic_write``: a
    reader never sees a half-written report, a failure leaves the old one whole and no
    temporary file). **Returns:** the path."""
    def write(tmp):
        with open(tmp, "w") as fh:
            json.dump(json_ready(report), fh, indent=1, allow_nan=False)
            fh.flush()
            os.fsync(fh.fileno())

    return atomic_write(path, write)
