"""The model: the baseline (ASPEN's point model) plus effects, and its fall speed.

Fall speed of sample i of sonde s (m/s, positive down):

    V_i = q_s V_drag(rho_i, g_eff,i, K) + [shared additive terms] + [local additive terms]

built by the effects' stages (``base.Effect``): the density source (``model.density``), the
effective gravity, log K = log(m / (CD A)), the drag law, the per-sonde factor, the additive
terms. :data:`EFFECTS` is the registry of the candidates, in their report order.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from ..features import FallSamples
from .base import Effect, EffectSettings
from .density import AirDensity, Humidity
from .drag import (
    DragScale,
    DragScaleByGroup,
    DragScaleByType,
    DragVsReynolds,
    SondeDragScatter,
    VerticalAcceleration,
)
from .fallspeed import predict, predict_parts, sonde_factor
from .motion import ReleaseTransient, VerticalAirMotion
from .noise import GpsNoise
from .pendulum import Pendulum

__all__ = ["EFFECTS", "EFFECT_NAMES", "Model", "predict", "predict_parts", "sonde_factor"]

EFFECTS: dict[str, Effect] = {e.name: e for e in (
    AirDensity(), Humidity(), DragScale(), DragVsReynolds(), DragScaleByType(),
    DragScaleByGroup(),
    VerticalAirMotion(),
    VerticalAcceleration(), Pendulum(), ReleaseTransient(), GpsNoise(), SondeDragScatter())}
EFFECT_NAMES = tuple(EFFECTS)


@dataclass
class Model:
    """Baseline plus effects (names, in the order added). ``shared`` maps effect -> its shared
    parameter array; ``local`` maps a local effect (``base.LocalEffect``) -> its per-sonde
    values, a frozen ``base.LocalState`` the effect owns (``drag.ScatterState``,
    ``pendulum.PendulumState``; kept as a warm start when the effect leaves the model);
    ``noise`` the residual noise model."""

    settings: EffectSettings
    base_density: str = "dry"
    density: str = "dry"
    effects: list = field(default_factory=list)
    shared: dict = field(default_factory=dict)
    local: dict = field(default_factory=dict)
    noise: dict = field(default_factory=lambda: {"kind": "ar1"})

    def copy(self) -> Model:
        """A copy whose arrays and lists can be changed without touching this model."""
        c = dataclasses.replace(self)
        c.effects = list(self.effects)
        c.shared = {k: np.array(v, float) for k, v in self.shared.items()}
        c.local = {k: v.copy() for k, v in self.local.items()}
        c.noise = dict(self.noise)
        return c

    def with_effect(self, name: str) -> Model:
        """A copy with ``name`` added (parameters at their initial values)."""
        eff = EFFECTS[name]
        c = self.copy()
        shared = eff.init(c)
        eff.add_to(c)
        c.effects.append(name)
        if shared.size:
            c.shared[name] = shared
        return c

    def without_effect(self, name: str) -> Model | None:
        """A copy without ``name``, the other effects kept in order with their fitted values
        (a warm start), or None when another effect needs it (``Effect.why_not``: the
        Reynolds law's scale once ``drag_scale`` is out)."""
        return self.rebuilt(drop=name)

    def rebuilt(self, settings: EffectSettings | None = None, drop: str | None = None,
                swap: tuple[str, str] | None = None) -> Model | None:
        """The model's effects (but ``drop``; ``swap = (a, b)``: b in a's place) added again
        in order to a fresh baseline with ``settings`` (default: the model's), fitted values
        kept where their shape still fits (a warm start); None when an effect no longer
        applies."""
        m = Model(settings=settings or self.settings, base_density=self.base_density,
                  density=self.base_density)
        for n in self.effects:
            if swap is not None and n == swap[0]:
                n = swap[1]
            if n == drop:
                continue
            ok, _ = EFFECTS[n].applicable(m)
            if not ok:
                return None
            m = m.with_effect(n)
            if n in self.shared and m.shared.get(n, np.zeros(0)).shape == self.shared[n].shape:
                m.shared[n] = np.array(self.shared[n], float)
        m.local = {k: v.copy() for k, v in self.local.items()}
        m.noise = dict(self.noise)
        return m

    def has(self, name: str) -> bool:
        """Whether the effect ``name`` is in the model."""
        return name in self.effects

    def effect_objects(self) -> list[Effect]:
        """The model's effects, in the order added."""
        return [EFFECTS[n] for n in self.effects]

    @property
    def has_local(self) -> bool:
        """Whether any effect has per-sonde parameters."""
        return any(e.local for e in self.effect_objects())

    def shared_layout(self) -> list[tuple[str, list[str]]]:
        """``[(effect, parameter names)]`` of the effects with shared parameters."""
        return [(e.name, e.shared_names(self)) for e in self.effect_objects()
                if e.shared_names(self)]

    def pack(self) -> np.ndarray:
        """The shared parameters as one vector (``shared_layout`` order)."""
        parts = [np.asarray(self.shared[n], float) for n, _ in self.shared_layout()]
        return np.concatenate(parts) if parts else np.zeros(0)

    def unpack(self, x) -> None:
        """Set the shared parameters from one vector (``shared_layout`` order)."""
        i = 0
        for n, names in self.shared_layout():
            self.shared[n] = np.array(x[i:i + len(names)], float)
            i += len(names)

    def bounds(self):
        """``(lower, upper)`` bounds of :meth:`pack`'s vector."""
        lo, hi = [], []
        for n, _ in self.shared_layout():
            a, b = EFFECTS[n].bounds(self)
            lo.append(a), hi.append(b)
        if not lo:
            return np.zeros(0), np.zeros(0)
        return np.concatenate(lo), np.concatenate(hi)

    def n_params(self, n_sondes: int = 1, n_windows_per_sonde: float = 1.0) -> float:
        """Effective parameter count of the effects (shared + local x sondes)."""
        return sum(e.n_params(self, n_sondes, n_windows_per_sonde)
                   for e in self.effect_objects())

    def params_report(self, name: str) -> dict:
        """Human-readable fitted parameters of the effect ``name``."""
        return EFFECTS[name].params_report(self)

    def predict(self, S: FallSamples) -> np.ndarray:
        """The model's fall speed at every sample (:func:`predict`)."""
        return predict(self, S)
