"""The candidates of one step of the selection (``select``): each effect (and each pair of
drag effects) added to the current model and cross-validated, its entry in the step's report
(parameter counts, gain over the current model, its SE, significance), and the choice among
the significant ones (the one-standard-error rule by parameter count; shared mean effects
before per-sonde variance before noise). The rules are in ``select``'s docstring and
``docs/loop.md`` sec. 5.
"""
from __future__ import annotations

import numpy as np

from .. import progress
from .cv import CVResult, cross_validate, gain, score
from .effects import EFFECTS, Model, VarianceTested
from .features import FallSamples

__all__ = ["PAIR_ROLES", "PAIR_SEP", "candidate_entry", "choose", "cv_implausible",
           "implausible", "names_of", "pair_candidates", "score_candidates", "step_line",
           "z_of"]


def z_of(g: float, se: float):
    return g / se if se > 0 and np.isfinite(se) else None


def candidate_entry(name, model, cur: CVResult, cand: CVResult | None, crit, note="",
                     counts=(1, 1.0), S: FallSamples | None = None) -> dict:
    """One candidate's line of a step: its parameter counts and criterion values."""
    eff = EFFECTS[name]
    n_sh, n_loc = eff.param_counts(model, counts[1])
    e = {"name": name, "role": eff.role, "n_shared_params": n_sh,
         "n_local_params_per_sonde": n_loc, "n_params": n_sh + n_loc * counts[0]}
    if cand is None:
        e.update(status="not_applicable", note=note)
        return e
    g, se = gain(cur, cand, "mse")
    ng, nse = gain(cur, cand, "nll")
    e.update(cv_score=score(cand), score_gain=g, score_gain_se=se, z_score=z_of(g, se),
             cv_mse=cand.mse, cv_rms_ms=cand.rms, pooled_mse_gain=cur.mse - cand.mse,
             cv_nll=cand.mean_nll, nll_gain=ng, nll_gain_se=nse, nll_z=z_of(ng, nse))
    if eff.role == "noise":
        sig = bool(ng > crit.z * nse and ng > 0)
        e["criterion"] = "held-out log-likelihood of the innovations, mean over sondes"
    elif isinstance(eff, VarianceTested):  # role 'variance'
        test = eff.variance_test(model, S)
        e["variance_test"] = test
        z, share = test.get("z"), test.get("explained_share")
        sig = bool(z is not None and z > crit.z and share is not None
                   and share > crit.min_rel_gain)
        e["criterion"] = ("between-sonde variance on the fitting sondes (split halves), z SE "
                          "and min_rel_gain of the residual's mean square")
    else:
        sig = bool(g > crit.z * se and g > crit.min_rel_gain)
        e["criterion"] = "held-out mean over sondes of log MSE"
    e["significant"] = sig
    e["status"] = "significant" if sig else "not_significant"
    if note:
        e["note"] = note
    return e


def implausible(model: Model, S: FallSamples) -> str:
    """Why ``model``'s fitted values are not physical ('' when they are): the first
    ``Effect.implausible`` reason of its effects."""
    for e in model.effect_objects():
        why = e.implausible(model, S)
        if why:
            return f"{e.name}: {why}"
    return ""


def cv_implausible(cv: CVResult) -> str:
    """``implausible`` of a cross-validation's fold fits (each on its training sondes): the
    reason of the first fold whose fit is not physical, '' when none."""
    for (train, _, _), m in zip(cv.folds.items, cv.fits):
        why = implausible(m, train)
        if why:
            return why
    return ""


def choose(entries, cands: dict, crit) -> str | None:
    """The effect to add (one-SE rule among the significant mean effects, else the variance
    effect of the largest z, else the best significant noise effect), or None."""
    mean_sig = [e for e in entries if e.get("significant")
                and e["role"] not in ("noise", "variance")]
    if mean_sig:
        best = max(mean_sig, key=lambda e: e["score_gain"])
        if not crit.one_se:
            return best["name"]
        pool = []
        for e in mean_sig:
            # how much better the best is than this candidate, with its paired SE
            g, se = gain(cands[e["name"]], cands[best["name"]], "mse")
            if e is best or g <= se:
                pool.append(e)
        return min(pool, key=lambda e: (e["n_params"], "pair" in e, -e["score_gain"]))["name"]
    var_sig = [e for e in entries if e.get("significant") and e["role"] == "variance"]
    if var_sig:
        return max(var_sig, key=lambda e: e["variance_test"]["z"])["name"]
    noise_sig = [e for e in entries if e.get("significant") and e["role"] == "noise"]
    if noise_sig:
        return max(noise_sig, key=lambda e: e["nll_gain"])["name"]
    return None


def score_candidates(settings, current, cur_cv, folds, counts, step=0):
    """Cross-validate every candidate added to ``current``: ``(entries, cv by name)``."""
    crit = settings.criterion
    entries, cands = [], {}
    for name in progress.track(settings.candidates, desc=f"loop step {step}", unit="effect"):
        ok, why = EFFECTS[name].applicable(current)
        if not ok:
            entries.append(candidate_entry(name, current, cur_cv, None, crit, why, counts))
            continue
        cv = cross_validate(folds, [f.with_effect(name) for f in cur_cv.fits])
        cands[name] = cv
        entry = candidate_entry(name, current, cur_cv, cv, crit, counts=counts, S=folds.S)
        why = cv_implausible(cv)
        if why:
            entry.update(significant=False, status="implausible", implausible=why)
        entries.append(entry)
    if crit.pairs:
        pair_candidates(settings, current, cur_cv, folds, counts, entries, cands, step)
    return entries, cands


#: The roles of the effects that are also tried two at a time (``CriterionSettings.pairs``).
PAIR_ROLES = ("fall_speed",)
PAIR_SEP = "+"


def names_of(chosen: str) -> list[str]:
    """The effects of a chosen candidate (one name, or a pair ``'a+b'``)."""
    return chosen.split(PAIR_SEP)


def pair_candidates(settings, current, cur_cv, folds, counts, entries, cands, step):
    """Two drag effects added at once, for the pairs that apply (each on its own first, the
    second to the model with the first): their entries (role 'fall_speed', the parameters of
    both) and CVs, added to ``entries`` and ``cands``."""
    crit = settings.criterion
    names = [n for n in settings.candidates if EFFECTS[n].role in PAIR_ROLES
             and EFFECTS[n].applicable(current)[0]]
    def n_shared(m, n):
        return EFFECTS[n].param_counts(m, counts[1])[0]

    pairs = []
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            with_a = current.with_effect(a)
            if not EFFECTS[b].applicable(with_a)[0]:
                continue
            # a pair that one of its effects nests (drag_scale + drag_vs_reynolds is the
            # Reynolds law with its own scale) is that effect, not a pair
            n_pair = n_shared(current, a) + n_shared(with_a, b)
            if n_pair > max(n_shared(current, a), n_shared(current, b)):
                pairs.append((a, b))
    for a, b in progress.track(pairs, desc=f"loop step {step} (pairs)", unit="pair"):
        name = f"{a}{PAIR_SEP}{b}"
        cv = cross_validate(folds, [f.with_effect(a).with_effect(b) for f in cur_cv.fits])
        cands[name] = cv
        g, se = gain(cur_cv, cv, "mse")
        ng, nse = gain(cur_cv, cv, "nll")
        both = current.with_effect(a).with_effect(b)
        n_sh = sum(EFFECTS[n].param_counts(both, counts[1])[0] for n in (a, b))
        sig = bool(g > crit.z * se and g > crit.min_rel_gain)
        e = {"name": name, "role": "fall_speed", "pair": [a, b], "n_shared_params": n_sh,
             "n_local_params_per_sonde": 0.0, "n_params": n_sh, "cv_score": score(cv),
             "score_gain": g, "score_gain_se": se, "z_score": z_of(g, se), "cv_mse": cv.mse,
             "cv_rms_ms": cv.rms, "criterion": "held-out mean over sondes of log MSE",
             "cv_nll": cv.mean_nll, "nll_gain": ng, "nll_gain_se": nse,
             "significant": sig, "status": "significant" if sig else "not_significant"}
        why = cv_implausible(cv)
        if why:
            e.update(significant=False, status="implausible", implausible=why)
        entries.append(e)


def step_line(step, cur_cv: CVResult, entries) -> str:
    """The log line of a step: every candidate's gain and status."""
    parts = []
    for e in entries:
        g = e.get("score_gain")
        parts.append(f"{e['name']} {f'{g:+.4f}' if g is not None else '-'} ({e.get('status')})")
    return f"step {step}: current CV RMS {cur_cv.rms:.4f} m/s; candidates " + ", ".join(parts)
