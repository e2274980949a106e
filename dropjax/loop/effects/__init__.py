"""Candidate effects of the fall model: one final class per effect behind :class:`Effect`, the
registry :data:`EFFECTS`, and the :class:`Model` they compose (see ``docs/loop.md`` sec. 4).

Adding an effect: write its class (one of the family modules, or a new one), overriding the
hooks of :class:`Effect` it needs, and list an instance in :data:`EFFECTS` (``model.py``).
"""
from .base import Effect, EffectSettings, layer_index, window_index
from .density import AirDensity, Humidity
from .drag import (
    DragScale,
    DragScaleByGroup,
    DragScaleByType,
    DragVsReynolds,
    SondeDragScatter,
    VerticalAcceleration,
    split_half_variance,
)
from .model import EFFECT_NAMES, EFFECTS, Model, predict, predict_parts, sonde_factor
from .motion import ReleaseTransient, VerticalAirMotion
from .noise import GpsNoise, fit_noise, noise_innovations, noise_nll
from .pendulum import Pendulum, pendulum_frequency

__all__ = [
    "EFFECTS",
    "EFFECT_NAMES",
    "AirDensity",
    "DragScale",
    "DragScaleByGroup",
    "DragScaleByType",
    "DragVsReynolds",
    "Effect",
    "EffectSettings",
    "GpsNoise",
    "Humidity",
    "Model",
    "Pendulum",
    "ReleaseTransient",
    "SondeDragScatter",
    "VerticalAcceleration",
    "VerticalAirMotion",
    "fit_noise",
    "layer_index",
    "noise_innovations",
    "noise_nll",
    "pendulum_frequency",
    "predict",
    "predict_parts",
    "sonde_factor",
    "split_half_variance",
    "window_index",
]
