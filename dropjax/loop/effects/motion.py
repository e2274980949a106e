"""Additive shared effects: ``vertical_air_motion`` and ``release_transient``.

The measured fall speed is the drag fall speed minus the vertical air motion w (positive up)
plus a transient after release: -vz = V - w(z) + A exp(-max(t - t0, 0) / tau).
"""
from __future__ import annotations

from typing import final

import numpy as np

from .base import Effect, layer_index

__all__ = ["LayerProjection", "ReleaseTransient", "VerticalAirMotion", "layer_mean_scatter",
           "w_prior_covariance"]


#: m/s, the SD of one sonde's 500 m layer-mean residual where the loop has not estimated it
#: (the red background w of the synthetic falls, 0.2 m/s, plus a 2-3 % per-sonde drag scatter)
W_DATA_SD_DEFAULT = 0.3


def w_prior_covariance(st) -> np.ndarray:
    """The prior covariance (m^2/s^2) of the batch-mean layer w (``EffectSettings.w_prior_*``):
    Matern-3/2 correlation over ``w_prior_length_m`` between layer centres, SD
    ``w_prior_sd_ms / sqrt(w_prior_flights) (1 - exp(-z / w_prior_surface_m))``: zero at the
    sea surface, and smaller the more independent flights the batch averages over."""
    e = st.layer_edges()
    zc = 0.5 * (e[:-1] + e[1:])
    sd_batch = st.w_prior_sd_ms / np.sqrt(max(st.w_prior_flights, 1))
    sd = sd_batch * (1.0 - np.exp(-zc / max(st.w_prior_surface_m, 1e-9)))
    d = np.sqrt(3.0) * np.abs(zc[:, None] - zc[None, :]) / max(st.w_prior_length_m, 1e-9)
    return np.outer(sd, sd) * (1.0 + d) * np.exp(-d)


def layer_mean_scatter(S, resid, st) -> float:
    """The SD (m/s) of one sonde's layer-mean residual about the batch mean of its layer:
    the median over the layers that three or more sondes cross (``W_DATA_SD_DEFAULT`` where
    none does). The data's precision against the w prior (``EffectSettings.w_data_sd_ms``)."""
    li = layer_index(S.z, st)
    r = np.asarray(resid, float)
    sds = []
    for layer in np.unique(li):
        sel = (li == layer) & np.isfinite(r)
        sondes = S.sonde[sel]
        ids = np.unique(sondes)
        if ids.size < 3:
            continue
        means = np.array([r[sel][sondes == k].mean() for k in ids])
        sds.append(np.std(means, ddof=1))
    return float(np.median(sds)) if sds else W_DATA_SD_DEFAULT


class LayerProjection:
    """The layer w given the rest of the model: the posterior mean of the batch-mean layer w
    under its Gaussian-process prior (``w_prior_covariance``, and a column mean of SD
    ``w_prior_column_mean_sd_ms`` over the sampled layers) for the residual of the rest of
    the model (w enters linearly, so the nonlinear fit runs without it: variable projection).

    The least-squares loss is a sum over autocorrelated samples; it is put on the prior's
    scale by kappa = ``w_data_sd_ms``^2 x (mean samples per sonde and layer): a layer crossed
    by n sondes then weighs n / w_data_sd^2, one independent layer mean per sonde."""

    def __init__(self, name: str, model, S):
        import scipy.linalg as sla

        st = model.settings
        self.name, self.model = name, model
        self.li = layer_index(S.z, st)
        self.n_l = st.n_layers()
        self.cnt = np.bincount(self.li, minlength=self.n_l).astype(float)
        cells = np.unique(np.asarray(S.sonde, np.int64) * (self.n_l + 1) + self.li).size
        sd = st.w_data_sd_ms if st.w_data_sd_ms is not None else W_DATA_SD_DEFAULT
        self.kappa = sd ** 2 * S.n / max(cells, 1)
        K = w_prior_covariance(st)
        K[np.diag_indices_from(K)] += 1e-6 * st.w_prior_sd_ms ** 2 + 1e-12
        prec = np.linalg.inv(K)
        # the column mean (over the sampled layers, weighted as the data are) is small: a
        # batch-mean subsidence or ascent at every height is not meteorology (a few cm/s)
        u = self.cnt / max(self.cnt.sum(), 1.0)
        prec = 0.5 * (prec + prec.T) + np.outer(u, u) / st.w_prior_column_mean_sd_ms ** 2
        self.prior_root = np.linalg.cholesky(self.kappa * prec)   # L L' = kappa K^-1
        self.post = sla.cho_factor(np.diag(self.cnt) + self.kappa * prec)
        self.zero = np.zeros(self.n_l)

    def clear(self) -> None:
        """Layer w to zero (the residual is then that of the rest of the model)."""
        self.model.shared[self.name] = self.zero

    def solve(self, c):
        """Set the posterior-mean layer w for the residual ``c`` (model - measured, w
        cleared); returns ``(c - w[layer], [L' w])``, L' w the prior's rows of the loss."""
        import scipy.linalg as sla

        w = sla.cho_solve(self.post, np.bincount(self.li, c, minlength=self.n_l))
        self.model.shared[self.name] = w
        return c - w[self.li], [self.prior_root.T @ w]

    def posterior_sd(self) -> np.ndarray:
        """The posterior SD (m/s) of each layer's w, given the rest of the model."""
        import scipy.linalg as sla

        return np.sqrt(self.kappa * np.diag(sla.cho_solve(self.post, np.eye(self.n_l))))


@final
class VerticalAirMotion(Effect):
    """Mean vertical air motion w per height layer (``layer_m``, the w_profile grid), shared by
    the sondes: -vz = V - w(z). Linear: projected out of the nonlinear fit, with the prior of
    ``w_prior_covariance`` (zero at the sea surface, smooth, small aloft)."""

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

    def implausible(self, model, S) -> str:
        st = model.settings
        z = self.prior_z(model, S)
        if z["column_mean_z"] > st.w_prior_max_z:
            return (f"its column-mean w {z['column_mean_ms']:+.2f} m/s is "
                    f"{z['column_mean_z']:.1f} prior SDs ({st.w_prior_column_mean_sd_ms} m/s) "
                    "from 0: a batch-mean subsidence or ascent at every height is a drag "
                    "error in disguise, not air motion")
        if z["surface_z"] > st.w_prior_max_z:
            return (f"its w {z['surface_ms']:+.2f} m/s in the lowest layer is "
                    f"{z['surface_z']:.1f} prior SDs from 0: w vanishes at the sea surface")
        return ""

    def prior_z(self, model, S, w=None) -> dict:
        """The fitted w (or the layer w ``w`` given) against its prior: the column mean
        (weighted as the data are), the lowest layer, and the layer below
        ``w_prior_surface_m`` farthest from 0 (``near_*``: where the prior alone tells w from
        a drag error), in m/s and in prior SDs."""
        st = model.settings
        w = self.fitted_w(model) if w is None else np.asarray(w, float)
        cnt = np.bincount(layer_index(S.z, st), minlength=st.n_layers()).astype(float)
        col = float(np.sum(cnt * w) / max(cnt.sum(), 1.0))
        sd = np.sqrt(np.diag(w_prior_covariance(st)))
        e = st.layer_edges()
        zc = 0.5 * (e[:-1] + e[1:])
        near = np.flatnonzero((zc < st.w_prior_surface_m) & (cnt > 0))
        k = int(near[np.argmax(np.abs(w[near]) / np.maximum(sd[near], 1e-9))]) \
            if len(near) else 0
        return {"column_mean_ms": col, "column_mean_z": abs(col) / st.w_prior_column_mean_sd_ms,
                "surface_ms": float(w[0]), "surface_z": abs(float(w[0])) / max(sd[0], 1e-9),
                "near_z_m": float(zc[k]), "near_ms": float(w[k]),
                "near_prior_sd_ms": float(sd[k]),
                "near_surface_z": abs(float(w[k])) / max(float(sd[k]), 1e-9)}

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

    def implausible(self, model, S) -> str:
        tau = float(np.exp(model.shared[self.name][1]))
        cap = model.settings.transient_tau_max_s
        if tau >= 0.95 * cap:
            return (f"its time scale {tau:.0f} s runs into the bound {cap:g} s: not a transient "
                    "after release but a trend along the fall that it stands in for")
        return ""

    def params_report(self, model) -> dict:
        out = self.shared_params_report(model)
        out["tau_s"] = float(np.exp(out.pop("log_tau")))
        out["t0_s"] = model.settings.transient_t0_s
        out["form"] = ("A exp(-max(t - t0, 0) / tau) added to the fall speed (A > 0: "
                       "faster); t0 = median first usable sample time of the fitting sondes")
        return out
