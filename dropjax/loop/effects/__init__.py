"""Candidate effects of the fall model: one final class per effect behind :class:`Effect`, the
registry :data:`EFFECTS`, and the :class:`Model` they compose (see ``docs/loop.md`` sec. 4).

Adding an effect: write its class (one of the family modules, or a new one), overriding the
hooks of :class:`Effect` it needs and implementing the protocol of what only some effects do
(:class:`LocalEffect` for per-sonde parameters, with a :class:`LocalState` of its own;
:class:`Projected`, :class:`MultiStart`, :class:`Ablated`, :class:`VarianceTested`), and list
an instance in :data:`EFFECTS` (``model.py``).
"""
from .base import (
    Ablated,
    Effect,
    EffectSettings,
    LocalEffect,
    LocalState,
    MultiStart,
    Projected,
    VarianceTested,
    layer_index,
    window_index,
)
from .density import AirDensity, Humidity
from .drag import (
    DragScale,
    DragScaleByGroup,
    DragScaleByType,
    DragVsReynolds,
    ScatterState,
    SondeDragScatter,
    VerticalAcceleration,
    sonde_factors,
    split_half_variance,
)
from .model import EFFECT_NAMES, EFFECTS, Model, predict, predict_parts, sonde_factor
from .motion import ReleaseTransient, VerticalAirMotion
from .noise import GpsNoise, fit_noise, noise_innovations, noise_nll
from .pendulum import Pendulum, PendulumState, pendulum_frequency, pendulum_state

__all__ = [
    "EFFECTS",
    "EFFECT_NAMES",
    "Ablated",
    "AirDensity",
    "DragScale",
    "DragScaleByGroup",
    "DragScaleByType",
    "DragVsReynolds",
    "Effect",
    "EffectSettings",
    "GpsNoise",
    "Humidity",
    "LocalEffect",
    "LocalState",
    "Model",
    "MultiStart",
    "Pendulum",
    "PendulumState",
    "Projected",
    "ReleaseTransient",
    "ScatterState",
    "SondeDragScatter",
    "VarianceTested",
    "VerticalAcceleration",
    "VerticalAirMotion",
    "fit_noise",
    "layer_index",
    "noise_innovations",
    "noise_nll",
    "pendulum_frequency",
    "pendulum_state",
    "predict",
    "predict_parts",
    "sonde_factor",
    "sonde_factors",
    "split_half_variance",
    "window_index",
]
