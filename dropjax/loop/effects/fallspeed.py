"""The fall speed of a model (the stages of ``base.Effect`` in order): its own module so that
an effect can ask for the model's prediction without importing the model and its registry
(which import every effect: no import circle).

Fall speed of sample i of sonde s (m/s, positive down):

    V_i = q_s V_drag(rho_i, g_eff,i, K) + [shared additive terms] + [local additive terms]
"""
from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from ... import fall

if TYPE_CHECKING:
    from ..features import FallSamples
    from .model import Model

__all__ = ["predict", "predict_parts", "sonde_factor"]


def predict_parts(model: Model, S: FallSamples):
    """``(V, add, local)``: the drag fall speed before the per-sonde factor, the shared
    additive terms and the local additive terms (zeros where absent). The fall speed is
    ``factor[sonde] * V + add + local``."""
    st = model.settings
    effs = model.effect_objects()
    rho = S.rho(model.density)
    geff = np.full(S.n, st.g)
    log_k = np.log(fall.mass_ratio(S.mass, S.cd, S.area))
    law: dict = {}
    for e in effs:
        geff = e.gravity(model, S, geff)
        log_k = e.log_k(model, S, log_k)
        law.update(e.drag_law(model, S))
    V = fall.fall_speed_from_log_k(log_k, rho, geff, **law)
    add, local = np.zeros(S.n), np.zeros(S.n)
    for e in effs:
        a = e.additive(model, S)
        if a is not None:
            add += a
        if e.local_kind == "additive":
            lt = e.local_value(model, S)
            if lt is not None:
                local += lt
    return V, add, local


def sonde_factor(model: Model, S: FallSamples) -> np.ndarray | None:
    """The product of the per-sonde factors on the drag fall speed per sample (None: none)."""
    fac = None
    for e in model.effect_objects():
        f = e.local_value(model, S) if e.local_kind == "factor" else None
        if f is not None:
            fac = f if fac is None else fac * f
    return fac


def predict(model: Model, S: FallSamples) -> np.ndarray:
    """The model's fall speed (m/s, positive down) at every sample."""
    V, add, local = predict_parts(model, S)
    fac = sonde_factor(model, S)
    if fac is not None:
        V = V * fac
    return V + add + local
