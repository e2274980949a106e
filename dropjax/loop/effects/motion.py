"""Additive shared effects: ``vertical_air_motion`` and ``release_transient``.

The measured fall speed is the drag fall speed minus the vertical air motion w (positive up)
plus a transient after release: -vz = V - w(z) + A exp(-max(t - t0, 0) / tau).
"""
from __future__ import annotations

from typing import final

import numpy as np

from .base import Effect, layer_index

__all__ = ["LayerProjection", "ReleaseTransient", "VerticalAirMotion"]


class LayerProjection:
    """The layer w given the rest of the model: ridge-regularised layer means of the residual
    (they enter linearly, so the nonlinear fit runs without them: variable projection)."""

    def __init__(self, name: str, model, S):
        st = model.settings
        self.name, self.model = name, model
        self.li = layer_index(S.z, st)
        self.n_l = st.n_layers()
        self.cnt = np.bincount(self.li, minlength=self.n_l).astype(float)
        self.lam = st.w_ridge * S.n
        self.zero = np.zeros(self.n_l)

    def clear(self) -> None:
        """Layer w to zero (the residual is then that of the rest of the model)."""
        self.model.shared[self.name] = self.zero

    def solve(self, c):
        """Set the optimal layer w for the residual ``c`` (model - measured, w cleared);
        returns ``(c - w[layer], [sqrt(ridge) w])``."""
        w = np.bincount(self.li, c, minlength=self.n_l) / (self.cnt + self.lam)
        self.model.shared[self.name] = w
        return c - w[self.li], [np.sqrt(self.lam) * w]


@final
class VerticalAirMotion(Effect):
    """Mean vertical air motion w per height layer (``layer_m``, the w_profile grid), shared by
    the sondes: -vz = V - w(z). Linear: projected out of the nonlinear fit, ridge ``w_ridge``."""

    name = "vertical_air_motion"
    role = "residual"
    description = ("mean vertical air motion w in height layers, shared by the sondes: "
                   "-vz = V - w(z)")

    def shared_names(self, model) -> list[str]:
        return [f"w_{k}" for k in range(model.settings.n_layers())]

    def bounds(self, model):
        n = len(self.shared_names(model))
        return np.full(n, -15.0), np.full(n, 15.0)

    def additive(self, model, S):
        return -model.shared[self.name][layer_index(S.z, model.settings)]

    def projector(self, model, S) -> LayerProjection:
        return LayerProjection(self.name, model, S)

    @classmethod
    def fitted_w(cls, model) -> np.ndarray:
        """The model's layer w (zeros when it has no ``vertical_air_motion``)."""
        return model.shared.get(cls.name, np.zeros(model.settings.n_layers()))

    def params_report(self, model) -> dict:
        st = model.settings
        e = st.layer_edges()
        return {"layer_m": st.layer_m, "z_m": [float(x) for x in 0.5 * (e[:-1] + e[1:])],
                "w_ms": [float(x) for x in model.shared[self.name]]}


@final
class ReleaseTransient(Effect):
    """A exp(-max(t - t0, 0) / tau), shared; t0 = ``transient_t0_s`` (the median first usable
    sample time: held at A before it, no extrapolation into the unobserved start); tau in
    0.3 s - ``transient_tau_max_s`` (a transient, not a height trend); multi-start in tau."""

    name = "release_transient"
    role = "residual"
    description = "A exp(-(t - t0) / tau) after release, shared by the sondes"

    def shared_names(self, model) -> list[str]:
        return ["A", "log_tau"]

    def init(self, model) -> np.ndarray:
        return np.array([0.0, np.log(8.0)])

    def bounds(self, model):
        return (np.array([-60.0, np.log(0.3)]),
                np.array([60.0, np.log(model.settings.transient_tau_max_s)]))

    def additive(self, model, S):
        A, log_tau = model.shared[self.name]
        t0 = model.settings.transient_t0_s
        return A * np.exp(-np.maximum(S.t - t0, 0.0) / np.exp(log_tau))

    def extra_starts(self, model, x) -> list[np.ndarray]:
        if model.shared[self.name][0] != 0.0:
            return []  # a fitted transient: warm start only (a fresh one is not convex in tau)
        st = model.settings
        out = []
        for tau in st.transient_taus_s:
            xs = np.array(x, float)
            xs[1] = np.log(min(tau, st.transient_tau_max_s * 0.99))
            out.append(xs)
        return out

    def params_report(self, model) -> dict:
        out = self.shared_params_report(model)
        out["tau_s"] = float(np.exp(out.pop("log_tau")))
        out["t0_s"] = model.settings.transient_t0_s
        out["form"] = ("A exp(-max(t - t0, 0) / tau) added to the fall speed (A > 0: "
                       "faster); t0 = median first usable sample time of the fitting sondes")
        return out
