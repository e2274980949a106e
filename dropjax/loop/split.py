"""The split between a drag error and air motion: how far it rests on the w prior (issue 22).

At a given height every sonde of a type falls at nearly the same V(z), so a drag error,
(sqrt(c) - 1) V(z), and a batch-mean w(z) fit the fall speeds alike; near the sea surface
only the prior tells them apart (w vanishes there, ``EffectSettings.w_prior_surface_m``). A
w profile that the data pull far out in that prior (a w of 0.45 m/s at 750 m, ~3 prior SDs)
means the split, and so the drag law and the w profile at every height, is the prior's
(docs/loop.md 7.5e: cd_scale +1.7 SE off the truth over 12 seeds, w -0.08 m/s at every
height). :func:`split_check` says so, and how far w moves at each height per 1 % of cd_scale
along the direction the data cannot see (0.5 % of the model's fall speed there).
"""
from __future__ import annotations

import numpy as np

from .adequacy import SCALE_EFFECTS
from .effects import EFFECTS, Model, VerticalAirMotion, predict
from .effects.base import layer_index
from .features import FallSamples

__all__ = ["Z_NEAR_SURFACE", "data_w", "split_check"]

Z_NEAR_SURFACE = 2.0    # a data w this many prior SDs from 0 below the prior's surface
                        # height: the drag / w split leans on the prior


def data_w(model: Model, S: FallSamples, resid=None) -> np.ndarray:
    """The layer w as the data give it: the fitted layer w minus the final residual's layer
    mean (the report's ``w_profile.w_data_ms``, before the prior's shrinkage); ``resid``:
    that residual, measured - model, when the caller has it."""
    st = model.settings
    li = layer_index(S.z, st)
    r = S.meas - predict(model, S) if resid is None else resid
    n = np.bincount(li, minlength=st.n_layers())
    mean_r = np.bincount(li, r, minlength=st.n_layers())
    return VerticalAirMotion.fitted_w(model) - mean_r / np.maximum(n, 1)


def split_check(model: Model, S: FallSamples) -> dict | None:
    """Whether a final model with w layers beside a drag effect has its split from the prior:
    ``prior_z`` (``VerticalAirMotion.prior_z`` of the data w), ``leans`` (its largest z
    below the surface height > ``Z_NEAR_SURFACE``), and ``w_per_pct_cd_ms``: the smallest
    and largest shift of a layer's w per 1 % of cd_scale (0.5 % of the layer's mean model
    fall speed), the direction along which the data cannot tell w from the drag. None
    without w or without a drag effect."""
    if not model.has(VerticalAirMotion.name) or not any(model.has(n) for n in SCALE_EFFECTS):
        return None
    pred = predict(model, S)
    wz = EFFECTS[VerticalAirMotion.name].prior_z(model, S, data_w(model, S, S.meas - pred))
    st = model.settings
    li = layer_index(S.z, st)
    n = np.bincount(li, minlength=st.n_layers())
    v = np.bincount(li, pred, minlength=st.n_layers())[n > 0] / n[n > 0]
    return {"prior_z": wz, "leans": bool(wz["near_surface_z"] > Z_NEAR_SURFACE),
            "w_per_pct_cd_ms": [float(0.005 * np.min(v)), float(0.005 * np.max(v))]}
