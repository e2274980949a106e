"""Stepwise selection of effects by cross-validation (``docs/loop.md`` sec. 4b and 5).

* Mean effects are *significant* when their CV gain (``cv.gain``: mean over sondes of the log
  MSE ratio) exceeds z SE and ``min_rel_gain``. Among the significant candidates, the
  one-standard-error rule picks the one with the fewest parameters whose gain is within one
  (paired, per-sonde) SE of the best one's.
* Per-sonde departures from the shared model (role 'variance': ``sonde_drag_scatter``) are
  never scored by fitting them to part of a held-out sonde, which would give them an edge no
  shared effect can have: their between-sonde variance is tested on the fitting sondes
  (``base.VarianceTested``: the split-half covariance over sondes, z SE and
  ``min_rel_gain`` of the residual's mean square), and they are added only in a step where no
  shared mean effect is significant: the shared part first, the scatter around it after.
* Noise effects (role 'noise') do not change the mean: they are scored by the held-out
  Gaussian log-likelihood of the residual's innovations (same paired rule), and are added only
  in a step where no mean or variance effect is significant.
* An effect that another nests is not a candidate once the other is in (``drag_scale`` after
  ``drag_vs_reynolds``, which has its own scale: ``Effect.why_not``); ``drag_scale_by_type``
  fits the types' differences only and ``sonde_drag_scatter`` has geometric mean 1, so
  neither nests the shared scale.
* Pairs of drag effects (``PAIR_ROLES``) are candidates too (an interaction: each may fail
  alone and win together); a candidate whose fitted values are not physical
  (``Effect.implausible``: a w profile that is a drag error in disguise) is not accepted.
* Add the chosen effect(s), refit everything jointly, then the backward step: each earlier
  mean effect refitted out (or replaced by its nested simpler effect, ``Effect.simpler``) is
  removed when keeping it gains no more than ``z_remove`` SE, unless what is left is
  implausible. Repeat until no candidate is significant (or ``max_steps``).
* Then: ablations of baseline effects (``Effect.has_ablation``), the alternatives the data
  cannot tell from the final model's effects, and the predictive check.
"""
from __future__ import annotations

import dataclasses
import time

import numpy as np

from .adequacy import residual_scan, verdict
from .candidates import (
    PAIR_SEP,
    choose,
    cv_implausible,
    names_of,
    score_candidates,
    step_line,
    z_of,
)
from .cv import CVResult, Folds, cross_validate, gain, make_folds, score
from .effects import EFFECTS, Ablated, Model, predict
from .effects.motion import layer_mean_scatter
from .features import FallSamples
from .fit import fit_model, predict_heldout, shared_covariance
from .laplace import laplace_summary
from .local import predict_shared_only
from .predictive import predictive_check
from .report import drag_by_height, mean_finite, rms_finite, w_profile
from .settings import LoopError, LoopSettings
from .split import split_check

__all__ = ["run_loop_on_samples"]






def eval_rms(model: Model, H: FallSamples | None, shared_only=False) -> float:
    """Held-out RMS (m/s) of ``model`` on ``H`` (NaN without a held-out set)."""
    if H is None or H.n == 0:
        return float("nan")
    if shared_only and model.has_local:
        return rms_finite(H.meas - predict_shared_only(model, H))
    return rms_finite(H.meas - predict_heldout(model, H))


def _setup(S: FallSamples, H: FallSamples | None, settings: LoopSettings):
    """The effect settings of this data (layer grid top, transient t0), the baseline, the
    folds and the parameter-count context ``(n_sondes, median windows per sonde)``."""
    z_top = max(float(np.max(S.z)), float(np.max(H.z)) if H is not None and H.n else 0.0)
    t_first = float(np.median([i.t_first_s for i in S.sondes if i.index in set(S.sonde_ids)]))
    groups = S.group_counts(settings.effects.group_by)
    est = dataclasses.replace(settings.effects, z_top_m=float(
        np.ceil((z_top + 1.0) / settings.effects.layer_m) * settings.effects.layer_m),
        transient_t0_s=t_first, sonde_types=tuple(S.type_counts()),
        sonde_groups=tuple(groups), sonde_group_counts=tuple(groups.values()),
        w_prior_flights=max(1, len(S.group_counts("flight"))))
    baseline = Model(settings=est, base_density=settings.base_density,
                     density=settings.base_density)
    if est.w_data_sd_ms is None:  # the data's precision against the w prior, from the baseline
        sd = layer_mean_scatter(S, S.meas - predict(baseline, S), est)
        baseline.settings = est = dataclasses.replace(est, w_data_sd_ms=sd)
    crit = settings.criterion
    folds = Folds(S, make_folds(S, crit.folds, crit.seed))
    counts = (len(S.sonde_ids), float(np.median([
        np.ceil((S.t[idx].max() + 1e-9) / est.pendulum_window_s)
        for idx in S.sonde_slices().values()])))
    return baseline, folds, counts




def _step_record(step, chosen, entries, current, new, cur_cv, new_cv, S, crit, heldout,
                 eval_name):
    """The report of a step that added ``chosen`` (``heldout(model, cv)``: held-out RMS)."""
    e_ch = next(e for e in entries if e["name"] == chosen)
    return {
        "step": step, "effect": chosen,
        "params": (new.params_report(chosen) if PAIR_SEP not in chosen else
                   {n: new.params_report(n) for n in names_of(chosen)}),
        "criterion": {"kind": e_ch["criterion"], "cv_score_before": score(cur_cv),
                      "cv_score_after": score(new_cv), "score_gain": e_ch["score_gain"],
                      "score_gain_se": e_ch["score_gain_se"], "z_score": e_ch["z_score"],
                      "cv_mse_before": cur_cv.mse, "cv_mse_after": new_cv.mse,
                      "cv_nll_before": cur_cv.mean_nll, "cv_nll_after": new_cv.mean_nll,
                      "nll_gain": e_ch["nll_gain"], "z": crit.z,
                      **({"variance_test": e_ch["variance_test"]}
                         if "variance_test" in e_ch else {})},
        "rms_fit_before_ms": rms_finite(S.meas - predict(current, S)),
        "rms_fit_after_ms": rms_finite(S.meas - predict(new, S)),
        "rms_cv_before_ms": cur_cv.rms, "rms_cv_after_ms": new_cv.rms,
        "rms_heldout_before_ms": heldout(current, cur_cv),
        "rms_heldout_after_ms": heldout(new, new_cv),
        "heldout": eval_name,
        "candidates": entries,
    }


def _simpler_test(name: str, simpler: str, cur_cv: CVResult, folds, crit) -> dict:
    """Whether ``name`` earns its place over the nested, simpler ``simpler`` (the Reynolds law
    over a plain scale: beta = 0), by the backward step's rule."""
    alt_cv = cross_validate(folds, [f.rebuilt(swap=(name, simpler)) for f in cur_cv.fits])
    g, se = gain(alt_cv, cur_cv, "mse")
    why = cv_implausible(alt_cv)
    keep = bool(g > crit.z_remove * se and g > crit.min_rel_gain) or bool(why)
    return {"name": name, "replace_by": simpler, "score_gain_of_keeping": g, "se": se,
            "z": z_of(g, se), "earns_its_place": keep, "cv": alt_cv,
            **({"without_it_implausible": why} if why else {})}


def _backward(current: Model, cur_cv: CVResult, folds, crit, S, just_added: str, step: int,
              log) -> tuple[dict | None, Model, CVResult]:
    """The backward half of a stepwise step: every earlier mean effect of ``current`` (not
    ``just_added``, not per-sonde or noise effects) refitted out of the model and
    cross-validated; the one that earns its place least is removed when keeping it is no
    longer significant (gain of keeping it <= ``z_remove`` SE or <= ``min_rel_gain``), unless
    what is left without it is not physical (``implausible``). Returns
    ``(record or None, model, cv)``."""
    tests = []
    for name in current.effects:
        eff = EFFECTS[name]
        if eff.role in ("noise", "variance") or eff.local:
            continue
        if eff.simpler and eff.simpler not in current.effects:
            tests.append(_simpler_test(name, eff.simpler, cur_cv, folds, crit))
        if name in names_of(just_added):  # not taken out again at once
            continue
        inits = [f.without_effect(name) for f in cur_cv.fits]
        if any(m is None for m in inits):
            continue
        alt_cv = cross_validate(folds, inits)
        g, se = gain(alt_cv, cur_cv, "mse")    # > 0: the model with it is better
        why = cv_implausible(alt_cv)           # without it, what is left is not physical
        keep = bool(g > crit.z_remove * se and g > crit.min_rel_gain) or bool(why)
        tests.append({"name": name, "score_gain_of_keeping": g, "se": se, "z": z_of(g, se),
                      "earns_its_place": keep, "cv": alt_cv,
                      **({"without_it_implausible": why} if why else {})})
    drop = [t for t in tests if not t["earns_its_place"]]
    entries = [{k: v for k, v in t.items() if k != "cv"} for t in tests]
    for t in tests:
        if t.get("without_it_implausible"):
            log(f"  kept {t['name']}: without it, {t['without_it_implausible']}")
    if not drop:
        return None, current, cur_cv
    worst = min(drop, key=lambda t: t["score_gain_of_keeping"])
    reduced = current.without_effect(worst["name"])
    if worst.get("replace_by"):
        reduced = current.rebuilt(swap=(worst["name"], worst["replace_by"]))
    reduced = fit_model(reduced, S)
    how = f" (by {worst['replace_by']}, nested and simpler)" if worst.get("replace_by") else ""
    log(f"  removed {worst['name']}{how}: keeping it gains "
        f"{worst['score_gain_of_keeping']:+.4f} +- {worst['se']:.4f} once {just_added} is in")
    rec = {"step": step, "effect": None, "removed": worst["name"],
           "replaced_by": worst.get("replace_by"),
           "reason": f"no longer earns its place once {just_added} is in (gain of keeping it "
                     f"{worst['score_gain_of_keeping']:+.4f} +- {worst['se']:.4f})",
           "backward_tests": entries,
           "rms_fit_before_ms": rms_finite(S.meas - predict(current, S)),
           "rms_fit_after_ms": rms_finite(S.meas - predict(reduced, S)),
           "rms_cv_before_ms": cur_cv.rms, "rms_cv_after_ms": worst["cv"].rms}
    return rec, reduced, worst["cv"]


def _alternatives(history, current: Model, cur_cv: CVResult, folds, crit, S, log) -> list:
    """Explanations the data cannot tell from the final model's. For each effect X of the
    final model, every candidate Y of the step that added X which X did not beat by 2 paired
    SEs there, and which is not in the final model: the final model with X replaced by Y,
    refitted and cross-validated. Kept (and logged) when it is physical (``implausible``)
    and the final model does not beat it by 2 paired SEs either: the data cannot tell X from
    Y, and the report says so with both."""
    out = []
    for chosen, entries, cands in history:
        if chosen not in current.effects or chosen not in cands or \
                EFFECTS[chosen].role in ("noise", "variance"):
            continue
        for e in entries:
            y = e["name"]
            if PAIR_SEP in y or y == chosen or y in current.effects or y not in cands or \
                    e.get("status") == "implausible" or EFFECTS[y].role in ("noise", "variance"):
                continue
            g, se = gain(cands[y], cands[chosen], "mse")   # > 0: X was better there
            if not (g <= 2.0 * se) or not (e.get("score_gain") or 0.0) > crit.min_rel_gain:
                continue
            inits = []
            for f in cur_cv.fits:
                m = f.without_effect(chosen)
                ok = m is not None and EFFECTS[y].applicable(m)[0]
                inits.append(m.with_effect(y) if ok else None)
            if any(m is None for m in inits):
                continue
            alt_cv = cross_validate(folds, inits)
            why = cv_implausible(alt_cv)
            g2, se2 = gain(alt_cv, cur_cv, "mse")          # > 0: the final model is better
            if why or g2 > 2.0 * se2:
                continue
            alt = fit_model(current.without_effect(chosen).with_effect(y), S)
            out.append({"replace": chosen, "by": y, "score_gain_of_final": g2, "se": se2,
                        "cv_rms_ms": alt_cv.rms, "final_cv_rms_ms": cur_cv.rms,
                        "effects": list(alt.effects), "params": alt.params_report(y)})
            log(f"the data cannot tell {chosen} from {y}: the final model with {y} instead "
                f"scores {-g2:+.4f} +- {se2:.4f} against it (CV RMS {alt_cv.rms:.3f} vs "
                f"{cur_cv.rms:.3f} m/s); both are in the report (alternatives)")
    return out


def _ablations(current: Model, cur_cv: CVResult, folds, crit, log) -> dict:
    """``{'<effect>_ablation': {...} or None}`` for the effects with ablations: each way of
    removing the effect from the final model, refitted and cross-validated, against it."""
    out = {}
    for eff in EFFECTS.values():
        if not isinstance(eff, Ablated):
            continue
        res = {}
        for label, edit in eff.ablations(current).items():
            inits = []
            for f in cur_cv.fits:
                m = f.copy()
                edit(m)
                inits.append(m)
            alt_cv = cross_validate(folds, inits)
            g, se = gain(alt_cv, cur_cv, "mse")
            res[label] = {eff.ablation_label_key: label, "cv_score": score(alt_cv),
                          "cv_mse": alt_cv.mse, "cv_rms_ms": alt_cv.rms,
                          eff.ablation_gain_key: g, "se": se,
                          "significant": bool(g > crit.z * se)}
        if res:
            log(f"{eff.name} ablation (final model, {eff.ablation_label_key} replaced): "
                + ", ".join(f"{k}: {eff.ablation_gain_key} {v[eff.ablation_gain_key]:+.3f}"
                            f" +- {v['se']:.3f}" for k, v in res.items()))
        out[f"{eff.name}_ablation"] = res or None
    return out


def run_loop_on_samples(S: FallSamples, H: FallSamples | None, settings: LoopSettings,
                        log=print) -> tuple[dict, Model, Model, CVResult]:
    """The loop on prepared samples.

    **Arguments:**

    - `S`: the fitting samples (at least 2 sondes); `H`: an optional held-out set.
    - `settings`: the :class:`LoopSettings`; `log`: a callable for progress lines.

    **Returns:** `(report_core, final_model, baseline, final_cv)`: the steps, the final model
    and the summary numbers of the report (``loop_seconds`` included), the models and the
    final model's cross-validation.
    """
    settings.validate()
    if S.n == 0 or len(S.sonde_ids) < 2:
        raise LoopError(f"need at least 2 usable sondes to fit and cross-validate, got "
                        f"{len(S.sonde_ids)}")
    baseline, folds, counts = _setup(S, H, settings)
    t0 = time.perf_counter()
    eval_name = "holdout" if H is not None and H.n else "cross-validation"

    def heldout(model, cv: CVResult):
        return eval_rms(model, H) if eval_name == "holdout" else cv.rms

    steps, history, current, cur_cv = _stepwise(baseline, folds, counts, S, settings, heldout,
                                                eval_name, log)
    ablation = _ablations(current, cur_cv, folds, settings.criterion, log)
    core = _summary(steps, current, baseline, cur_cv, S, H, eval_name, counts)
    core.update(ablation)
    core["alternatives"] = _alternatives(history, current, cur_cv, folds, settings.criterion,
                                         S, log)
    _checks(core, current, cur_cv, S, H, settings, log)
    core["loop_seconds"] = time.perf_counter() - t0
    return core, current, baseline, cur_cv


def _stepwise(baseline: Model, folds, counts, S: FallSamples, settings: LoopSettings,
              heldout, eval_name: str, log):
    """The forward steps, each followed by the backward step, from the baseline until no
    candidate is significant: ``(steps, history, final model, its CV)``; ``history`` holds the
    ``(chosen, entries, candidate CVs)`` of every step that added an effect."""
    crit = settings.criterion
    cur_cv = cross_validate(folds, [baseline] * len(folds.items))
    current = fit_model(baseline, S)
    steps, history = [], []
    removed: set[str] = set()
    for step in range(1, crit.max_steps + 1):
        entries, cands = score_candidates(settings, current, cur_cv, folds, counts, step)
        for e in entries:  # a removed effect does not come back (no cycling)
            if e["name"] in removed and e.get("significant"):
                e.update(significant=False, status="not_applicable",
                         note="removed in a backward step")
        chosen = choose(entries, cands, crit)
        log(step_line(step, cur_cv, entries))
        if chosen is None:
            steps.append({"step": step, "effect": None, "candidates": entries,
                          "cv_score_current": score(cur_cv), "cv_mse_current": cur_cv.mse,
                          "stopped": "no candidate is significant"})
            break
        new_cv = cands[chosen]
        history.append((chosen, entries, cands))
        grown = current
        for n in names_of(chosen):
            grown = grown.with_effect(n)
        new = fit_model(grown, S)
        rec = _step_record(step, chosen, entries, current, new, cur_cv, new_cv, S, crit,
                           heldout, eval_name)
        steps.append(rec)
        log(f"  added {chosen}: {rec['params']}")
        current, cur_cv = new, new_cv
        back, current, cur_cv = _backward(current, cur_cv, folds, crit, S, chosen, step, log)
        if back is not None:
            back["rms_heldout_after_ms"] = heldout(current, cur_cv)
            rec["backward"] = back
            removed.add(back["removed"])
        elif EFFECTS[names_of(chosen)[0]].role not in ("noise", "variance"):
            rec["backward"] = {"removed": None, "note": "every earlier effect still earns its "
                               "place"}
    else:
        steps.append({"step": crit.max_steps + 1, "effect": None, "candidates": [],
                      "stopped": f"max_steps = {crit.max_steps} reached"})
    return steps, history, current, cur_cv


def _checks(core: dict, current: Model, cur_cv: CVResult, S: FallSamples,
            H: FallSamples | None, settings: LoopSettings, log) -> None:
    """The final model's checks into ``core``: the held-out predictive check and the verdict
    (coverage, the residual scan, the alternatives)."""
    core["predictive_check"] = predictive_check(
        current, S, cur_cv, H, predict_shared_only(current, H) if H is not None and H.n
        else None)
    pc = core["predictive_check"].get("heldout")
    if pc and pc["n_band_means"]:
        log(f"predictive check ({', '.join(pc['intervals_used'])} intervals, 1 km band means "
            f"of {pc['n_band_means']} held-out sonde-bands): {pc['share_inside_68']:.0%} "
            f"inside 68 %, {pc['share_inside_95']:.0%} inside 95 %")
    # the covariates from the shared law only: a fitting sonde's own q_s is not in its
    # cross-validated residual, and must not be in its mean fall speed either
    scan_parts = [(S, S.meas - cur_cv.pred, predict_shared_only(current, S))]
    if H is not None and H.n:
        shared_h = predict_shared_only(current, H)
        scan_parts.append((H, H.meas - shared_h, shared_h))
    hold = core["predictive_check"].get("heldout") or {}
    coverage = hold if "z_68" in hold else None
    core["verdict"] = verdict(current.effects, core["alternatives"], coverage,
                              residual_scan(scan_parts, current.settings.group_by),
                              se_with_shrinkage=settings.posterior_samples > 0
                              or core.get("laplace") is not None,
                              split=split_check(current, S))
    log(f"verdict: {core['verdict']['statement']}")


def _summary(steps, current, baseline, cur_cv, S, H, eval_name, counts) -> dict:
    """The report's summary of a finished selection (before/after numbers, final model)."""
    added = [n for s in steps if s.get("effect") for n in names_of(s["effect"])]
    removed = [s["backward"]["removed"] for s in steps
               if (s.get("backward") or {}).get("removed")]
    base_cv_rms = steps[0].get("rms_cv_before_ms") if added else cur_cv.rms
    hold = eval_name == "holdout"
    # the law's sonde-clustered covariance, once: the w profile's law part and drag_law.yaml
    names, cov = shared_covariance(current, S, S.meas - predict_shared_only(current, S))
    # w beside a drag scale: the Laplace posterior, whose SDs include the w prior's shrinkage
    lap = laplace_summary(current, S)
    return {
        "steps": steps,
        "effects_added": added,
        "effects_removed": removed,
        "final_effects": list(current.effects),
        "final_model": {"density": current.density, "effects": {
            n: current.params_report(n) for n in current.effects},
            "noise": current.noise, "n_params": current.n_params(*counts)},
        "heldout": eval_name,
        "rms_before_ms": eval_rms(baseline, H) if hold else base_cv_rms,
        "rms_after_ms": eval_rms(current, H) if hold else cur_cv.rms,
        "rms_after_shared_only_ms": eval_rms(current, H, shared_only=True) if hold else None,
        "rms_fit_before_ms": rms_finite(S.meas - predict(baseline, S)),
        "rms_fit_after_ms": rms_finite(S.meas - predict(current, S)),
        "rms_cv_before_ms": (steps[0]["rms_cv_before_ms"] if added else cur_cv.rms),
        "rms_cv_after_ms": cur_cv.rms,
        "mean_residual_before_ms": (mean_finite(H.meas - predict(baseline, H)) if hold
                                    else mean_finite(S.meas - predict(baseline, S))),
        "mean_residual_after_ms": (mean_finite(H.meas - predict_heldout(current, H)) if hold
                                   else mean_finite(S.meas - cur_cv.pred)),
        "w_profile": w_profile(current, S, (names, cov),
                               lap["w_sd_ms"] if lap is not None else None,
                               lap["w_mean_ms"] if lap is not None else None),
        "laplace": lap,
        "shared_covariance": {"names": names, "cov": np.asarray(cov).tolist()},
        "drag_by_height": drag_by_height(current, S),
    }
