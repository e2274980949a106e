"""Effects on the drag fall speed: ``drag_scale``, ``drag_vs_reynolds``,
``vertical_acceleration`` and ``sonde_drag_scatter``.

The drag fall speed is the law of ``dropjax.fall`` in log space (the fitted log-scales add):
K = m / (CD A) from the file, times exp(log_c) (``drag_scale``) and exp(log_k)
(``drag_vs_reynolds``' own scale); with ``drag_vs_reynolds`` CD = CD_file exp(-log_k)
(Re / Re_ref)^beta, Re = rho V d / mu(T) (d = sqrt(4 A / pi), Sutherland's mu), solved in
closed form V^(2 + beta) = (2 g_eff K / rho) (rho d / (mu Re_ref))^(-beta)
(``dropjax.fall.fall_speed_from_log_k``; the ``DragLaw`` cd_scale = exp(-(log_c + log_k)),
beta, re_ref); g_eff = g, or g + z'' with ``vertical_acceleration`` (Eq. 19); and a factor q_s
per sonde on V (``sonde_drag_scatter``).
"""
from __future__ import annotations

from typing import final

import numpy as np

from ... import fall
from .base import Effect

__all__ = ["DragScale", "DragVsReynolds", "SondeDragScatter", "VerticalAcceleration",
           "n_sonde_slots"]

LOG_SCALE_BOUND = 1.5  # |log c|, |log k|, |beta| <= 1.5


def n_sonde_slots(S) -> int:
    """The length of a per-sonde parameter array that covers every sonde index of ``S``."""
    return max(len(S.sondes), int(S.sonde.max()) + 1 if S.n else 0)


def _symmetric_bounds(n: int, bound: float):
    return np.full(n, -bound), np.full(n, bound)


@final
class DragScale(Effect):
    """One factor c on m / (CD A), shared by the sondes (V -> sqrt(c) V); nested in
    ``drag_vs_reynolds`` (which has its own scale) when that came first."""

    name = "drag_scale"
    role = "fall_speed"
    description = "one factor c on m/(CD A), shared by the sondes: V -> sqrt(c) V"

    def why_not(self, model) -> str:
        if model.has(DragVsReynolds.name):
            return "nested in drag_vs_reynolds (which has its own scale)"
        return ""

    def shared_names(self, model) -> list[str]:
        return ["log_c"]

    def bounds(self, model):
        return _symmetric_bounds(1, LOG_SCALE_BOUND)

    def log_k(self, model, log_k):
        return log_k + model.shared[self.name][0]

    def params_report(self, model) -> dict:
        out = self.shared_params_report(model)
        c = float(np.exp(model.shared[self.name][0]))
        out.update(c=c, fall_speed_factor=float(np.sqrt(c)), cd_effective_for_cd_0p61=0.61 / c)
        return out


@final
class DragVsReynolds(Effect):
    """CD = CD_file / k (Re / Re_ref)^beta; once ``drag_scale`` is in, only beta (the scale is
    drag_scale's)."""

    name = "drag_vs_reynolds"
    role = "fall_speed"
    description = "CD = CD_file / k (Re/Re_ref)^beta, Re = rho V d / mu(T) (Sutherland)"

    def shared_names(self, model) -> list[str]:
        return ["beta"] if model.has(DragScale.name) else ["log_k", "beta"]

    def bounds(self, model):
        return _symmetric_bounds(len(self.shared_names(model)), LOG_SCALE_BOUND)

    def drag_law(self, model, S) -> dict:
        p = model.shared[self.name]
        return {"log_scale": p[0] if p.size == 2 else 0.0, "area": S.area, "mu": S.mu,
                "beta": p[-1], "re_ref": model.settings.re_ref}

    def params_report(self, model) -> dict:
        out = self.shared_params_report(model)
        out["re_ref"] = model.settings.re_ref
        if "log_k" in out:
            out["k"] = float(np.exp(out["log_k"]))
            out["cd_at_re_ref_for_cd_0p61"] = 0.61 / out["k"]
        return out


@final
class VerticalAcceleration(Effect):
    """The z'' term of Eq. 19: g_eff = g + smoothed measured d vz / dt (>= ``g_eff_min`` g).
    Not part of a new sonde's steady drag law."""

    name = "vertical_acceleration"
    role = "fall_speed"
    description = "the z'' term of Eq. 19: V = sqrt(2 m (g + z'') / (rho CD A))"
    steady = False

    def gravity(self, model, S, g_eff):
        st = model.settings
        return fall.effective_gravity(st.g, S.az, st.g_eff_min)

    def params_report(self, model) -> dict:
        return {"g_eff": "g + smoothed d vz / dt"}


def halves(S) -> np.ndarray:
    """0 for the first half of each sonde's samples in time (the upper part of the fall), 1 for
    the second."""
    out = np.zeros(S.n, dtype=int)
    for idx in S.sonde_slices().values():
        order = idx[np.argsort(S.t[idx], kind="stable")]
        out[order[order.size // 2:]] = 1
    return out


@final
class SondeDragScatter(Effect):
    """A fall-speed factor q_s per sonde (manufacturing / chute scatter), ridge towards the
    population value q_pop (the geometric mean of the fitted q_s: the factor of a new sonde).
    On a held-out sonde q_s is fitted on one half of its fall (in time) and predicts the other
    half (interleaved short blocks would leak the red residual's slow part into it)."""

    name = "sonde_drag_scatter"
    role = "fall_speed"
    description = ("a fall-speed factor q_s per sonde (manufacturing/chute scatter), "
                   "fitted on part of each sonde")
    local_kind = "factor"

    def param_counts(self, model, n_windows_per_sonde: float = 1.0):
        return len(self.shared_names(model)), 1.0

    def ensure_local(self, model, S) -> None:
        n = n_sonde_slots(S)
        if model.q is None or model.q.size < n:
            q = np.full(n, model.q_pop)
            if model.q is not None:
                q[:model.q.size] = model.q
            model.q = q

    def factor(self, model, S):
        return None if model.q is None else model.q[S.sonde]

    def fit_local(self, model, S, V, y, fit_mask, sondes):
        w = fit_mask.astype(float)
        n_q = model.q.size
        n_s = np.bincount(S.sonde, w, minlength=n_q)
        svv = np.bincount(S.sonde, w * V * V, minlength=n_q)
        svy = np.bincount(S.sonde, w * V * y, minlength=n_q)
        lam = model.settings.scatter_ridge * svv
        ok = n_s >= 5
        model.q[ok] = (svy[ok] + lam[ok] * model.q_pop) / (svv[ok] + lam[ok])

    def finish_local_fit(self, model, S, fit_mask, sondes) -> None:
        if fit_mask.all() and sondes.size:
            model.q_pop = float(np.exp(np.mean(np.log(np.maximum(model.q[sondes], 1e-6)))))

    def heldout_factor(self, model, S, V, add):
        half = halves(S)
        meas = S.meas
        q = np.ones(S.n)
        lam_frac = model.settings.scatter_ridge
        for h in (0, 1):
            for idx in S.sonde_slices().values():
                fit = idx[half[idx] == h]
                pred = idx[half[idx] != h]
                if fit.size < 5 or pred.size == 0:
                    continue
                vv, yy = V[fit], meas[fit] - add[fit]
                lam = lam_frac * fit.size * float(np.mean(vv * vv))
                q[pred] = (np.sum(vv * yy) + lam * model.q_pop) / (np.sum(vv * vv) + lam)
        return q

    def to_new_sonde(self, model, S) -> None:
        model.q = np.full(n_sonde_slots(S), model.q_pop)

    def population_factor(self, model) -> float:
        return model.q_pop

    def params_report(self, model) -> dict:
        out = self.shared_params_report(model)
        if model.q is None:
            return out
        q = model.q[np.isfinite(model.q)]
        out.update(q_population=float(model.q_pop), k_population=float(model.q_pop ** 2),
                   q_sd=float(np.std(np.log(q))) if q.size else None,
                   q_min=float(np.min(q)), q_max=float(np.max(q)),
                   note="fall speed = q_s V; a sonde without its own fit gets q_population; "
                        "k = q^2 is the factor on m/(CD A) (where V ~ sqrt(m/(CD A)))")
        return out
