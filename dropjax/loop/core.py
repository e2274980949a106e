"""The closed loop: baseline, residuals, diagnosis by cross-validation, greedy forward selection.

Criterion (documented in docs/loop.md):

* K-fold cross-validation by sonde: a fold's sondes are held out whole, the model is fitted on
  the other sondes and predicts the held-out ones (local, per-sonde parameters of a held-out
  sonde are fitted on one parity of its interleaved ``block_s`` time blocks and scored on the
  other). Residuals at 2-4 Hz are strongly autocorrelated, so samples are not independent;
  sondes are, and the significance is judged across sondes.
* Mean effects are scored by the held-out mean squared fall-speed residual of each sonde,
  MSE_s. The CV score is the mean over sondes of log MSE_s (each sonde an independent replicate
  with equal weight, so a few sondes with large residuals do not decide alone); a candidate's
  gain is the mean over sondes of log(MSE_s current / MSE_s candidate) (0.01 = 1 % less
  squared error), its standard error the spread of the per-sonde log ratios / sqrt(n). It is
  *significant* when gain > z SE and gain > ``min_rel_gain``. Pooled MSE/RMS are reported too.
* Among the significant candidates, the one-standard-error rule picks the one with the fewest
  parameters whose gain is within one (paired, per-sonde) SE of the best one's.
* Noise effects (``gps_noise``) do not change the mean: they are scored by the held-out
  Gaussian log-likelihood of the residual's innovations (same paired rule), and are added only
  in a step where no mean effect is significant.
* Greedy forward selection: add the chosen effect, refit everything, repeat until no candidate
  is significant (or ``max_steps``).
"""
from __future__ import annotations

import dataclasses
import json
import os
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .. import fall
from .effects import (
    EFFECT_NAMES,
    EFFECTS,
    EffectSettings,
    Model,
    layer_index,
    predict,
    predict_parts,
)
from .features import FeatureSettings, Samples, build_samples
from .fit import fit_model, noise_nll, predict_heldout, residual_spectrum

__all__ = [
    "CriterionSettings",
    "LoopError",
    "LoopResult",
    "LoopSettings",
    "cross_validate",
    "make_folds",
    "run_loop",
    "run_loop_on_samples",
    "write_report_atomic",
]

DENSITIES = ("dry", "moist", "isa", "constant")


class LoopError(ValueError):
    """The loop cannot run (no usable sonde, a bad setting); the message says why."""


@dataclass(frozen=True)
class CriterionSettings:
    folds: int = 5
    z: float = 2.0
    min_rel_gain: float = 0.01   # minimum mean log MSE ratio (1 % less squared error)
    one_se: bool = True
    seed: int = 0
    max_steps: int = 10


@dataclass(frozen=True)
class LoopSettings:
    features: FeatureSettings = FeatureSettings()
    effects: EffectSettings = EffectSettings()
    criterion: CriterionSettings = CriterionSettings()
    base_density: str = "dry"
    candidates: tuple = EFFECT_NAMES
    horizontal: bool = True

    def validate(self) -> None:
        errs = []
        if self.base_density not in DENSITIES:
            errs.append(f"baseline.density = {self.base_density!r}: choose one of "
                        f"{list(DENSITIES)}")
        bad = [c for c in self.candidates if c not in EFFECTS]
        if bad:
            errs.append(f"candidates: unknown {bad}; known: {list(EFFECT_NAMES)}")
        if not 0 < self.effects.layer_m <= 500:
            errs.append(f"effects.layer_m = {self.effects.layer_m}: must be in (0, 500] m "
                        "(the w_profile grid is at most 500 m)")
        if self.criterion.folds < 2:
            errs.append(f"criterion.folds = {self.criterion.folds}: need at least 2")
        if self.criterion.z < 0:
            errs.append(f"criterion.z = {self.criterion.z}: must be >= 0")
        if self.effects.re_ref <= 0:
            errs.append(f"effects.re_ref = {self.effects.re_ref}: must be > 0")
        lo, hi = self.effects.pendulum_band_hz
        if not 0 < lo < hi:
            errs.append(f"effects.pendulum_band_hz = {self.effects.pendulum_band_hz}: need "
                        "0 < low < high")
        if self.features.block_s <= 0 or self.features.accel_window_s <= 0:
            errs.append("samples.block_s and samples.accel_window_s must be > 0")
        if self.effects.pendulum_window_s < 2 * self.features.block_s:
            errs.append(f"effects.pendulum_window_s = {self.effects.pendulum_window_s} must be "
                        f">= 2 * samples.block_s = {2 * self.features.block_s} (each window needs "
                        "samples of both block parities)")
        if errs:
            raise LoopError("; ".join(errs))


# --------------------------------------------------------------------------- CV
def make_folds(S: Samples, k: int, seed: int = 0):
    """Sonde folds: a seeded permutation of the sondes dealt round-robin into ``k`` folds
    (leave-one-sonde-out when there are no more sondes than folds)."""
    ids = np.array(sorted(int(s) for s in S.sonde_ids))
    k = min(k, ids.size)
    perm = np.random.default_rng(seed).permutation(ids)
    return [sorted(perm[i::k].tolist()) for i in range(k)]


@dataclass
class CVResult:
    pred: np.ndarray
    nll: np.ndarray
    fits: list
    sse: dict
    n: dict
    nll_sum: dict
    nll_n: dict

    @property
    def mse(self) -> float:
        return float(sum(self.sse.values()) / max(sum(self.n.values()), 1))

    @property
    def rms(self) -> float:
        return float(np.sqrt(self.mse))

    @property
    def mean_nll(self) -> float:
        return float(sum(self.nll_sum.values()) / max(sum(self.nll_n.values()), 1))


class _Folds:
    def __init__(self, S: Samples, folds):
        self.S = S
        self.folds = folds
        self.items = []
        for f in folds:
            test_mask = np.isin(S.sonde, f)
            self.items.append((S.mask(~test_mask), S.mask(test_mask), test_mask))


def cross_validate(folds: _Folds, inits: list) -> CVResult:
    """Fit ``inits[k]`` (a model, warm start) on fold k's training sondes and predict its
    held-out sondes; per-sonde held-out SSE and noise log-likelihood."""
    S = folds.S
    pred = np.full(S.n, np.nan)
    nll = np.full(S.n, np.nan)
    fits = []
    for (train, test, mask), init in zip(folds.items, inits):
        m = fit_model(init, train)
        p = predict_heldout(m, test)
        pred[mask] = p
        nll[mask] = noise_nll(test.meas - p, test, m.noise)
        fits.append(m)
    r = S.meas - pred
    sse, n, ns, nn = {}, {}, {}, {}
    for s, idx in S.sonde_slices().items():
        rr = r[idx]
        ok = np.isfinite(rr)
        sse[s], n[s] = float(np.sum(rr[ok] ** 2)), int(ok.sum())
        ll = nll[idx]
        okl = np.isfinite(ll)
        ns[s], nn[s] = float(np.sum(ll[okl])), int(okl.sum())
    return CVResult(pred, nll, fits, sse, n, ns, nn)


def _per_sonde(res: CVResult, what: str) -> dict:
    if what == "mse":
        return {s: res.sse[s] / res.n[s] for s in res.sse if res.n.get(s, 0) > 0}
    return {s: res.nll_sum[s] / res.nll_n[s] for s in res.nll_sum if res.nll_n.get(s, 0) > 0}


def _mean_se(d: np.ndarray) -> tuple[float, float]:
    if d.size == 0:
        return 0.0, float("inf")
    mean = float(np.mean(d))
    if d.size < 2:
        return mean, float("inf")
    return mean, float(np.std(d, ddof=1) / np.sqrt(d.size))


def _gain(cur: CVResult, cand: CVResult, what: str = "mse") -> tuple[float, float]:
    """Mean over sondes of the gain of ``cand`` over ``cur`` and its standard error:
    log(MSE_s cur / MSE_s cand) for ``what='mse'``, the mean NLL difference for ``'nll'``."""
    a, b = _per_sonde(cur, what), _per_sonde(cand, what)
    keys = [s for s in a if s in b]
    if what == "mse":
        d = np.array([np.log(max(a[s], 1e-300) / max(b[s], 1e-300)) for s in keys])
    else:
        d = np.array([a[s] - b[s] for s in keys])
    return _mean_se(d)


def _score(res: CVResult) -> float:
    """The CV score: mean over sondes of log MSE_s (lower is better)."""
    v = list(_per_sonde(res, "mse").values())
    return float(np.mean(np.log(np.maximum(v, 1e-300)))) if v else float("nan")


# --------------------------------------------------------------------------- results
@dataclass
class LoopResult:
    report: dict
    model: Model
    baseline: Model
    fit_samples: Samples
    holdout_samples: Samples | None
    resid_before_fit: np.ndarray
    resid_after_fit: np.ndarray
    resid_before_eval: np.ndarray
    resid_after_eval: np.ndarray
    eval_samples: Samples
    spectra: dict = field(default_factory=dict)


def _rms(x) -> float:
    x = np.asarray(x, float)
    x = x[np.isfinite(x)]
    return float(np.sqrt(np.mean(x * x))) if x.size else float("nan")


def _mean(x) -> float:
    x = np.asarray(x, float)
    x = x[np.isfinite(x)]
    return float(np.mean(x)) if x.size else float("nan")


def _jsonable(x):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (np.floating, float)):
        x = float(x)
        return x if np.isfinite(x) else None
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, Path):
        return str(x)
    if x is None or isinstance(x, (str, bool, int)):
        return x
    return str(x)


def w_profile(model: Model, S: Samples) -> dict:
    """The retrieved mean vertical air motion on the layer grid: the fitted layer w (when the
    model has ``vertical_air_motion``) minus the final residual's layer mean (w = -(measured -
    model) for a model without w), with the standard error from the spread of the sondes'
    layer means."""
    st = model.settings
    r = S.meas - predict(model, S)
    li = layer_index(S.z, st)
    edges = st.layer_edges()
    w_fit = model.shared.get("vertical_air_motion", np.zeros(st.n_layers()))
    z_m, w_ms, se, n_s, n_samp = [], [], [], [], []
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
        w_ms.append(float(w_fit[k] - np.mean(r[sel])))
        se.append(float(np.std(per, ddof=1) / np.sqrt(len(per))) if len(per) > 1 else None)
        n_s.append(len(per))
        n_samp.append(int(sel.sum()))
    return {"z_m": z_m, "w_ms": w_ms, "se_ms": se, "n_sondes": n_s, "n_samples": n_samp,
            "layer_m": st.layer_m,
            "from": ("fitted vertical_air_motion layers minus the final residual's layer mean"
                     if model.has("vertical_air_motion") else
                     "minus the final model's residual layer mean (vertical_air_motion was "
                     "not added: not significant)"),
            "sign": "w positive up; measured fall speed = model fall speed - w"}


def drag_by_height(model: Model, S: Samples, bands_km=(0, 2, 5, 10, 15)) -> list:
    """The drag the model implies, by height band: median Reynolds number Re = rho V d / mu
    and effective CD = 2 m g / (rho A V^2) of the model's shared fall speed V (a new sonde:
    per-sonde factors at their population value, no additive terms, g without z'')."""
    m = model.copy()
    m.effects = [e for e in m.effects if e not in ("vertical_acceleration",)]
    V, _, _ = predict_parts(m, S)
    if m.has("sonde_drag_scatter"):
        V = V * m.q_pop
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


def _band_table(S: Samples, resid, bands_km=(0, 2, 5, 10, 15)) -> list:
    out = []
    for lo, hi in zip(bands_km[:-1], bands_km[1:]):
        sel = (S.z >= lo * 1e3) & (S.z < hi * 1e3)
        out.append({"band_km": [lo, hi], "n": int(sel.sum()), "mean_ms": _mean(resid[sel]),
                    "rms_ms": _rms(resid[sel])})
    return out


# --------------------------------------------------------------------------- the loop
def _candidate_entry(name, model, cur: CVResult, cand: CVResult | None, crit, note="",
                     counts=(1, 1.0)):
    eff = EFFECTS[name]
    n_sh, n_loc = eff.param_counts(model, counts[1])
    e = {"name": name, "role": eff.role, "n_shared_params": n_sh,
         "n_local_params_per_sonde": n_loc, "n_params": n_sh + n_loc * counts[0]}
    if cand is None:
        e.update(status="not_applicable", note=note)
        return e
    gain, se = _gain(cur, cand, "mse")
    ngain, nse = _gain(cur, cand, "nll")
    e.update(cv_score=_score(cand), score_gain=gain, score_gain_se=se,
             z_score=(gain / se if se > 0 and np.isfinite(se) else None),
             cv_mse=cand.mse, cv_rms_ms=cand.rms, pooled_mse_gain=cur.mse - cand.mse,
             cv_nll=cand.mean_nll, nll_gain=ngain, nll_gain_se=nse,
             nll_z=(ngain / nse if nse > 0 and np.isfinite(nse) else None))
    if eff.role == "noise":
        sig = bool(ngain > crit.z * nse and ngain > 0)
        e["criterion"] = "held-out log-likelihood of the innovations, mean over sondes"
    else:
        sig = bool(gain > crit.z * se and gain > crit.min_rel_gain)
        e["criterion"] = "held-out mean over sondes of log MSE"
    e["significant"] = sig
    e["status"] = "significant" if sig else "not_significant"
    if note:
        e["note"] = note
    return e


def _choose(entries, cands: dict, cur: CVResult, crit) -> str | None:
    mean_sig = [e for e in entries if e.get("significant") and e["role"] != "noise"]
    if mean_sig:
        best = max(mean_sig, key=lambda e: e["score_gain"])
        if not crit.one_se:
            return best["name"]
        pool = []
        for e in mean_sig:
            # how much better the best is than this candidate, with its paired SE
            g, se = _gain(cands[e["name"]], cands[best["name"]], "mse")
            if e is best or g <= se:
                pool.append(e)
        return min(pool, key=lambda e: (e["n_params"], -e["score_gain"]))["name"]
    noise_sig = [e for e in entries if e.get("significant") and e["role"] == "noise"]
    if noise_sig:
        return max(noise_sig, key=lambda e: e["nll_gain"])["name"]
    return None


def _eval_rms(model: Model, H: Samples | None, shared_only=False) -> float:
    if H is None or H.n == 0:
        return float("nan")
    if shared_only and model.has_local:
        return _rms(H.meas - predict_shared_only(model, H))
    return _rms(H.meas - predict_heldout(model, H))


def predict_shared_only(model: Model, S: Samples) -> np.ndarray:
    """The model without any fit to the sondes it predicts: per-sonde factors at the fitting
    sondes' population value, no pendulum."""
    m = model.copy()
    m.effects = [e for e in m.effects if e != "pendulum"]
    if m.has("sonde_drag_scatter"):
        n = max(len(S.sondes), int(S.sonde.max()) + 1 if S.n else 0)
        m.q = np.full(n, model.q_pop)
    return predict(m, S)


def run_loop_on_samples(S: Samples, H: Samples | None, settings: LoopSettings,
                        log=print) -> tuple[dict, Model, Model, CVResult]:
    """The loop on prepared samples (fitting set ``S``, optional held-out set ``H``).
    Returns ``(report_core, final_model, baseline, final_cv)``."""
    settings.validate()
    crit = settings.criterion
    if S.n == 0 or len(S.sonde_ids) < 2:
        raise LoopError(f"need at least 2 usable sondes to fit and cross-validate, got "
                        f"{len(S.sonde_ids)}")
    z_top = max(float(np.max(S.z)), float(np.max(H.z)) if H is not None and H.n else 0.0)
    t_first = float(np.median([i.t_first_s for i in S.sondes if i.index in set(S.sonde_ids)]))
    est = dataclasses.replace(settings.effects, z_top_m=float(
        np.ceil((z_top + 1.0) / settings.effects.layer_m) * settings.effects.layer_m),
        transient_t0_s=t_first)
    baseline = Model(settings=est, base_density=settings.base_density,
                     density=settings.base_density)
    folds = _Folds(S, make_folds(S, crit.folds, crit.seed))
    t0 = time.perf_counter()
    cur_cv = cross_validate(folds, [baseline] * len(folds.items))
    current = fit_model(baseline, S)
    steps = []
    eval_name = "holdout" if H is not None and H.n else "cross-validation"

    def eval_rms(model, cv: CVResult):
        return _eval_rms(model, H) if eval_name == "holdout" else cv.rms

    counts = (len(S.sonde_ids), float(np.median([
        np.ceil((S.t[idx].max() + 1e-9) / est.pendulum_window_s)
        for idx in S.sonde_slices().values()])))
    for step in range(1, crit.max_steps + 1):
        entries, cands = [], {}
        for name in settings.candidates:
            ok, why = EFFECTS[name].applicable(current)
            if not ok:
                entries.append(_candidate_entry(name, current, cur_cv, None, crit, why, counts))
                continue
            inits = [f.with_effect(name) for f in cur_cv.fits]
            cv = cross_validate(folds, inits)
            cands[name] = cv
            entries.append(_candidate_entry(name, current, cur_cv, cv, crit, counts=counts))
        chosen = _choose(entries, cands, cur_cv, crit)
        summary = {e["name"]: (e.get("score_gain"), e.get("status")) for e in entries}
        log(f"step {step}: current CV RMS {cur_cv.rms:.4f} m/s; candidates "
            + ", ".join(f"{k} {f'{v[0]:+.4f}' if v[0] is not None else '-'} ({v[1]})"
                        for k, v in summary.items()))
        if chosen is None:
            steps.append({"step": step, "effect": None, "candidates": entries,
                          "cv_score_current": _score(cur_cv), "cv_mse_current": cur_cv.mse,
                          "stopped": "no candidate is significant"})
            break
        new_cv = cands[chosen]
        before_fit = _rms(S.meas - predict(current, S))
        before_eval = eval_rms(current, cur_cv)
        new = fit_model(current.with_effect(chosen), S)
        e_ch = next(e for e in entries if e["name"] == chosen)
        rec = {
            "step": step, "effect": chosen, "params": new.params_report(chosen),
            "criterion": {"kind": e_ch["criterion"], "cv_score_before": _score(cur_cv),
                          "cv_score_after": _score(new_cv), "score_gain": e_ch["score_gain"],
                          "score_gain_se": e_ch["score_gain_se"], "z_score": e_ch["z_score"],
                          "cv_mse_before": cur_cv.mse, "cv_mse_after": new_cv.mse,
                          "cv_nll_before": cur_cv.mean_nll, "cv_nll_after": new_cv.mean_nll,
                          "nll_gain": e_ch["nll_gain"], "z": crit.z},
            "rms_fit_before_ms": before_fit,
            "rms_fit_after_ms": _rms(S.meas - predict(new, S)),
            "rms_cv_before_ms": cur_cv.rms, "rms_cv_after_ms": new_cv.rms,
            "rms_heldout_before_ms": before_eval, "rms_heldout_after_ms": eval_rms(new, new_cv),
            "heldout": eval_name,
            "candidates": entries,
        }
        steps.append(rec)
        log(f"  added {chosen}: {rec['params']}")
        current, cur_cv = new, new_cv
    else:
        steps.append({"step": crit.max_steps + 1, "effect": None, "candidates": [],
                      "stopped": f"max_steps = {crit.max_steps} reached"})
    # air_density with the data's density in the baseline: the ablation of the final model
    # (its density replaced by the ISA's or a constant, refitted and cross-validated)
    ablation = {}
    if current.density in ("dry", "moist"):
        for alt in ("isa", "constant"):
            inits = []
            for f in cur_cv.fits:
                m = f.copy()
                m.density = alt
                inits.append(m)
            alt_cv = cross_validate(folds, inits)
            g, se = _gain(alt_cv, cur_cv, "mse")
            ablation[alt] = {"density": alt, "cv_score": _score(alt_cv), "cv_mse": alt_cv.mse,
                             "cv_rms_ms": alt_cv.rms, "score_gain_of_data_density": g,
                             "se": se, "significant": bool(g > crit.z * se)}
        log("air_density ablation (final model, density replaced): "
            + ", ".join(f"{k}: gain of the data's density {v['score_gain_of_data_density']:+.3f}"
                        f" +- {v['se']:.3f}" for k, v in ablation.items()))
    elapsed = time.perf_counter() - t0
    added = [s["effect"] for s in steps if s.get("effect")]
    base_cv_rms = steps[0].get("rms_cv_before_ms") if added else cur_cv.rms
    core = {
        "steps": steps,
        "effects_added": added,
        "final_model": {"density": current.density, "effects": {
            n: current.params_report(n) for n in current.effects},
            "noise": current.noise, "n_params": current.n_params(*counts)},
        "heldout": eval_name,
        "rms_before_ms": (_eval_rms(baseline, H) if eval_name == "holdout"
                          else (base_cv_rms if added else cur_cv.rms)),
        "rms_after_ms": (_eval_rms(current, H) if eval_name == "holdout" else cur_cv.rms),
        "rms_after_shared_only_ms": (_eval_rms(current, H, shared_only=True)
                                     if eval_name == "holdout" else None),
        "rms_fit_before_ms": _rms(S.meas - predict(baseline, S)),
        "rms_fit_after_ms": _rms(S.meas - predict(current, S)),
        "rms_cv_before_ms": (steps[0]["rms_cv_before_ms"] if added else cur_cv.rms),
        "rms_cv_after_ms": cur_cv.rms,
        "mean_residual_before_ms": (_mean(H.meas - predict(baseline, H)) if eval_name == "holdout"
                                    else _mean(S.meas - predict(baseline, S))),
        "mean_residual_after_ms": (_mean(H.meas - predict_heldout(current, H))
                                   if eval_name == "holdout" else _mean(S.meas - cur_cv.pred)),
        "w_profile": w_profile(current, S),
        "drag_by_height": drag_by_height(current, S),
        "air_density_ablation": ablation or None,
        "loop_seconds": elapsed,
    }
    return core, current, baseline, cur_cv


def _rejected_list(batch_rejected, errors, loop_rejected):
    out = []
    codes = {e.path: e.code for e in errors}
    for path, reason in batch_rejected:
        out.append({"path": str(path), "reason": reason, "code": codes.get(str(path), "")})
    for path, reason, code in loop_rejected:
        out.append({"path": str(path), "reason": reason, "code": code})
    return out


def _read(source, kind, mixed, sonde_params, settings: LoopSettings):
    from ..io import read_batch

    d_kwargs = {"sonde_params": dict(sonde_params)} if sonde_params else None
    res = read_batch(source, kind=kind, mixed=mixed, d_kwargs=d_kwargs)
    S, rej = build_samples(res.sondes, settings.features)
    kept = {i.source_file for i in S.sondes}
    datasets = [ds for ds in res.sondes if str(ds.attrs.get("source_file", "")
                                               or ds.attrs.get("sonde_id", "?")) in kept]
    return res, S, rej, datasets


def run_loop(data, holdout=None, settings: LoopSettings = LoopSettings(), *, kind: str = "qc",
             mixed: str = "reject", sonde_params: dict | None = None, log=print) -> LoopResult:
    """Read the fitting set ``data`` (file, folder, glob or list) and optionally a held-out set
    ``holdout``; run the loop; return a :class:`LoopResult` (``.report`` is what
    ``loop_report.json`` holds). Bad files are listed, never fatal; no usable fitting sonde
    raises :class:`LoopError`."""
    settings.validate()
    t0 = time.perf_counter()
    res, S, rej, ds_fit = _read(data, kind, mixed, sonde_params, settings)
    rejected = _rejected_list(res.rejected, res.errors, rej)
    warnings = []
    if kind == "both":
        warnings.append("kind = 'both': the D and QC files of one sonde count as two sondes "
                        "(not independent in the cross-validation)")
    if S.n == 0 or len(S.sondes) < 2:
        lines = "; ".join(f"{Path(r['path']).name}: {r['code']}" for r in rejected) or "none"
        raise LoopError(f"data = {data!r}: {len(S.sondes)} usable sonde(s) of "
                        f"{len(res.sondes) + len(res.rejected)} file(s) (need >= 2); "
                        f"rejected: {lines}")
    H, ds_hold, rejected_h = None, [], []
    if holdout not in (None, "", []):
        # the held-out set must be of the fitting set's sonde type when mixed types are rejected
        from ..io import read_batch

        ref = None
        if mixed == "reject":
            from collections import Counter

            keys = Counter((i.mass_kg, i.chute_area_m2, i.drag_coef) for i in S.sondes)
            m_, a_, c_ = keys.most_common(1)[0][0]
            ref = {"mass_kg": m_, "chute_area_m2": a_, "drag_coef": c_}
        d_kwargs = {"sonde_params": dict(sonde_params)} if sonde_params else None
        res_h = read_batch(holdout, kind=kind, mixed=mixed, reference_type=ref, d_kwargs=d_kwargs)
        H, rej_h = build_samples(res_h.sondes, settings.features)
        kept = {i.source_file for i in H.sondes}
        ds_hold = [ds for ds in res_h.sondes if str(ds.attrs.get("source_file", "")) in kept]
        rejected_h = _rejected_list(res_h.rejected, res_h.errors, rej_h)
        if H.n == 0:
            warnings.append(f"holdout = {holdout!r}: no usable sonde; evaluated by "
                            "cross-validation instead")
            H = None
    t_read = time.perf_counter() - t0
    core, model, baseline, cv = run_loop_on_samples(S, H, settings, log=log)
    eval_S = H if H is not None else S
    before_eval = eval_S.meas - predict(baseline, eval_S)
    after_eval = (eval_S.meas - predict_heldout(model, eval_S)) if H is not None \
        else S.meas - cv.pred
    before_fit = S.meas - predict(baseline, S)
    after_fit = S.meas - predict(model, S)
    spectra = {}
    for key, SS, rr in (("fit_before", S, before_fit), ("fit_after", S, after_fit),
                        ("heldout_before", eval_S, before_eval),
                        ("heldout_after", eval_S, after_eval)):
        f, p, n = residual_spectrum(SS, rr)
        spectra[key] = (f, p, n)
    horiz = {}
    if settings.horizontal:
        from .horizontal import horizontal_residual

        horiz = {"fit": horizontal_residual(ds_fit, g=settings.effects.g)}
        if ds_hold:
            horiz["heldout"] = horizontal_residual(ds_hold, g=settings.effects.g)
    peak = {}
    for key in ("fit_before", "fit_after"):
        f, p, n = spectra[key]
        if p is not None:
            from .fit import _peak_prominence

            fpk, prom = _peak_prominence(f, p, settings.effects.pendulum_band_hz)
            peak[key] = {"f_peak_hz": fpk, "prominence": prom, "n_sondes": n}
    per_sonde = []
    for SS, rb, ra, label in ((S, before_fit, S.meas - cv.pred, "fit (cross-validated)"),
                              (H, before_eval if H is not None else None,
                               after_eval if H is not None else None, "holdout")):
        if SS is None:
            continue
        for s, idx in SS.sonde_slices().items():
            info = SS.sondes[s]
            per_sonde.append({"set": label, "source_file": Path(info.source_file).name,
                              "sonde_id": info.sonde_id, "n": int(idx.size),
                              "z_top_m": info.z_top_m,
                              "rms_before_ms": _rms(rb[idx]), "rms_after_ms": _rms(ra[idx]),
                              "mean_before_ms": _mean(rb[idx]), "mean_after_ms": _mean(ra[idx])})
    report = {
        "dropjax_loop_report": 1,
        "created_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "data": {"fit": {"source": _jsonable(data), "sondes": [i.as_dict() for i in S.sondes],
                         "n_samples": S.n, "rejected": rejected},
                 "holdout": ({"source": _jsonable(holdout),
                              "sondes": [i.as_dict() for i in H.sondes] if H is not None else [],
                              "n_samples": H.n if H is not None else 0,
                              "rejected": rejected_h} if holdout not in (None, "", []) else None),
                 "kind": kind, "mixed": mixed},
        "settings": _jsonable(dataclasses.asdict(settings)),
        "baseline": {"description": "ASPEN's point model V_t = sqrt(2 m g / (rho CD A)) "
                                    "(dropjax.fall.terminal_speed), m, A, CD from the file "
                                    "attributes, no vertical air motion",
                     "density": settings.base_density, "r_dry": settings.features.r_dry,
                     "g": settings.effects.g,
                     "bands_fit": _band_table(S, before_fit),
                     "bands_heldout": _band_table(eval_S, before_eval)},
        "criterion": {"kind": "K-fold cross-validation by sonde", "folds":
                      len(make_folds(S, settings.criterion.folds, settings.criterion.seed)),
                      "mean_effects": "held-out fall-speed residual: score = mean over sondes of "
                                      "log MSE_s; gain = mean log(MSE_s before / MSE_s after); "
                                      "significant when gain > z SE (over sondes) and gain > "
                                      "min_rel_gain; one-SE rule by parameter count",
                      "noise_effects": "held-out Gaussian log-likelihood of the residual's "
                                       "innovations (AR(1) vs ARMA(1,1)); added only when no mean "
                                       "effect is significant",
                      "z": settings.criterion.z, "min_rel_gain": settings.criterion.min_rel_gain,
                      "local_parameters": f"fitted on one parity of {settings.features.block_s:g}"
                                          " s interleaved blocks of the held-out sonde, scored on "
                                          "the other"},
        **core,
        "bands_after_heldout": _band_table(eval_S, after_eval),
        "per_sonde": per_sonde,
        "horizontal": horiz,
        "spectrum_peaks": peak,
        "warnings": warnings,
        "timings_s": {"read": t_read, "loop": core.pop("loop_seconds"),
                      "total": time.perf_counter() - t0},
    }
    report.pop("loop_seconds", None)
    return LoopResult(report=_jsonable(report), model=model, baseline=baseline, fit_samples=S,
                      holdout_samples=H, resid_before_fit=before_fit, resid_after_fit=after_fit,
                      resid_before_eval=before_eval, resid_after_eval=after_eval,
                      eval_samples=eval_S, spectra=spectra)


def write_report_atomic(report: dict, path) -> Path:
    """Write JSON to a temporary file in the same folder, then rename it over ``path`` (a
    reader never sees a half-written report)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w") as fh:
            json.dump(_jsonable(report), fh, indent=1, allow_nan=False)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, 0o644)  # mkstemp makes it private; a report is meant to be read
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    return path
