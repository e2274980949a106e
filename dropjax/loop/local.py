"""The per-sonde (local) parameters of a model: their closed-form fit, backfitted with the
shared fit of :mod:`.fit`, and the prediction for held-out sondes, which fits them on other
samples of each sonde than it scores.

The local effects are the ones that implement ``effects.base.LocalEffect`` (today
``sonde_drag_scatter``: a factor q_s on the drag fall speed; ``pendulum``: an additive
sinusoid per sonde and window); their values are their own state in ``model.local``.
"""
from __future__ import annotations

import numpy as np

from .effects import LocalEffect, Model, predict, predict_parts, sonde_factor
from .features import FallSamples

__all__ = ["fit_local", "local_effects", "predict_heldout", "predict_shared_only"]


def local_effects(model: Model, ready_only: bool = False, in_order: bool = False
                  ) -> list[LocalEffect]:
    """The model's local effects (``base.LocalEffect``), factors first (they are solved before
    additive terms) unless ``in_order`` (the order added)."""
    effs = [e for e in model.effect_objects() if e.local
            and (not ready_only or e.local_ready(model))]
    return effs if in_order else sorted(effs, key=lambda e: e.local_kind != "factor")


def fit_local(model: Model, S: FallSamples, fit_mask=None, rounds: int = 2) -> Model:
    """Per-sonde parameters by linear least squares, shared parameters held; in place.

    **Arguments:**

    - `model`, `S`: the model and the samples.
    - `fit_mask`: the samples to fit on (default all).
    - `rounds`: alternations between the local effects when there are several (each solved
      with the others' current terms subtracted: per-sonde factors first).

    **Returns:** `model`. With all samples, population values are updated at the end (the
    geometric mean of q_s).
    """
    if not model.has_local:
        return model
    for e in local_effects(model):
        e.ensure_local(model, S)
    V, add, _ = predict_parts(model, S)
    meas = S.meas
    fit_mask = np.ones(S.n, bool) if fit_mask is None else np.asarray(fit_mask, bool)
    active = local_effects(model, ready_only=True)
    terms = {e.name: e.local_value(model, S) for e in active if e.local_kind == "additive"}
    sondes = np.unique(S.sonde[fit_mask])
    for _ in range(rounds if len(active) > 1 else 1):
        for e in active:
            if e.local_kind == "factor":
                y = meas - add
                for term in terms.values():
                    y = y - term
                e.fit_local(model, S, V, y, fit_mask, sondes)
            else:
                fac = sonde_factor(model, S)
                y = meas - (V if fac is None else fac * V) - add
                terms[e.name] = e.fit_local(model, S, V, y, fit_mask, sondes)
    for e in active:
        e.finish_local_fit(model, S, fit_mask, sondes)
    return model


def predict_heldout(model: Model, S: FallSamples, factors: bool = True) -> np.ndarray:
    """Fall speed predicted for held-out sondes ``S``.

    Shared parameters as fitted. Local ones are never fitted on the samples they predict:
    each local effect fits itself on other samples of the held-out sonde than it scores
    (a factor q_s: on the other half of the fall in time; pendulum amplitudes: on the other
    parity of the interleaved time blocks). With ``factors=False`` (the cross-validation) the
    per-sonde factors are not fitted at all (1: the shared law), so the shared part is what
    is scored; the factors' own test is their split-half variance (``base.VarianceTested``).
    **Returns:** one fall speed per sample (m/s).
    """
    V, add, _ = predict_parts(model, S)
    if not model.has_local:
        return predict(model, S)
    fac = None
    for e in local_effects(model):
        if e.local_kind == "factor" and factors:
            f = e.heldout_value(model, S, V, add, None)
            fac = f if fac is None else fac * f
    base = V + add if fac is None else fac * V + add
    for e in local_effects(model):
        if e.local_kind == "additive":
            term = e.heldout_value(model, S, V, add, base)
            if term is not None:
                base = base + term
    return base


def predict_shared_only(model: Model, S: FallSamples) -> np.ndarray:
    """The model without any fit to the sondes it predicts (each local effect as for a sonde
    never seen: per-sonde factors at the population value, no pendulum)."""
    m = model.copy()
    for e in model.effect_objects():
        if e.local:
            e.to_new_sonde(m, S)
    return predict(m, S)
