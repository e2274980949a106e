"""Effects on the drag fall speed: ``drag_scale``, ``drag_scale_by_type``,
``drag_vs_reynolds``, ``vertical_acceleration`` and ``sonde_drag_scatter``.

The drag fall speed is the law of ``dropjax.fall`` in log space (the fitted log-scales add):
K = m / (CD A) from the file, times exp(log_c) (``drag_scale``, or ``drag_vs_reynolds``'
own scale when it came first); with ``drag_vs_reynolds`` CD = CD_file exp(-log_c)
(Re / Re_ref)^beta, Re = rho V d / mu(T) (d = sqrt(4 A / pi), Sutherland's mu), solved in
closed form V^(2 + beta) = (2 g_eff K / rho) (rho d / (mu Re_ref))^(-beta)
(``dropjax.fall.fall_speed_from_log_k``; the ``DragLaw`` cd_scale = exp(-log_c), the sum of
the drag effects' log factors on K; one name, ``log_c``, see ``base``),
beta, re_ref); a further log-scale per sonde type beyond the most common one
(``drag_scale_by_type``: a drag law per type); g_eff = g, or g + z'' with
``vertical_acceleration`` (Eq. 19); and a factor q_s per sonde on V around the shared law
(``sonde_drag_scatter``: geometric mean 1 over the fitting sondes, so it nests no shared scale).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import final

import numpy as np

from ... import fall
from .base import Effect, LocalState
from .fallspeed import predict_parts, sonde_factor

__all__ = ["DragScale", "DragScaleByGroup", "DragScaleByType", "DragVsReynolds", "ScatterState",
           "SondeDragScatter", "VerticalAcceleration", "group_index", "halves", "n_sonde_slots",
           "sonde_factors", "split_half_variance", "type_index"]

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

    def log_k(self, model, S, log_k):
        return log_k + model.shared[self.name][0]

    def params_report(self, model) -> dict:
        out = self.shared_params_report(model)
        c = float(np.exp(model.shared[self.name][0]))
        out.update(c=c, fall_speed_factor=float(np.sqrt(c)), cd_effective_for_cd_0p61=0.61 / c)
        return out


@final
class DragVsReynolds(Effect):
    """CD = CD_file / c (Re / Re_ref)^beta; once ``drag_scale`` is in, only beta (the scale c
    is drag_scale's)."""

    name = "drag_vs_reynolds"
    role = "fall_speed"
    description = "CD = CD_file / c (Re/Re_ref)^beta, Re = rho V d / mu(T) (Sutherland)"
    simpler = "drag_scale"   # beta = 0

    def shared_names(self, model) -> list[str]:
        return ["beta"] if model.has(DragScale.name) else ["log_c", "beta"]

    def bounds(self, model):
        return _symmetric_bounds(len(self.shared_names(model)), LOG_SCALE_BOUND)

    def drag_law(self, model, S) -> dict:
        p = model.shared[self.name]
        return {"log_scale": p[0] if p.size == 2 else 0.0, "area": S.area, "mu": S.mu,
                "beta": p[-1], "re_ref": model.settings.re_ref}

    def params_report(self, model) -> dict:
        out = self.shared_params_report(model)
        out["re_ref"] = model.settings.re_ref
        if "log_c" in out:
            out["c"] = float(np.exp(out["log_c"]))
            out["cd_at_re_ref_for_cd_0p61"] = 0.61 / out["c"]
        return out


def type_index(S, types) -> np.ndarray:
    """The index into ``types`` of each sample's sonde type (``SondeInfo.type_label``); 0 (the
    reference type) for a type that is not in ``types``."""
    per_sonde = np.array([types.index(i.type_label) if i.type_label in types else 0
                          for i in S.sondes] or [0], dtype=int)
    return per_sonde[S.sonde]


@final
class DragScaleByType(Effect):
    """A drag law per sonde type: a log-scale on m / (CD A) for every sonde type of the fitting
    data but the most common (the reference, whose scale is ``drag_scale``'s or
    ``drag_vs_reynolds``' when one is in, 1 otherwise): the types' differences, so it nests
    no shared scale (a log-scale for every type would, and would be a candidate only once the
    shared scale is in). A held-out sonde of a type the fitting data lack gets the
    reference's law."""

    name = "drag_scale_by_type"
    role = "fall_speed"
    description = ("a log-scale on m/(CD A) per sonde type beyond the most common one (a drag "
                   "law per type)")

    def why_not(self, model) -> str:
        if len(model.settings.sonde_types) < 2:
            return "one sonde type in the fitting data"
        return ""

    def shared_names(self, model) -> list[str]:
        return [f"log_c_{t}" for t in model.settings.sonde_types[1:]]

    def bounds(self, model):
        return _symmetric_bounds(len(self.shared_names(model)), LOG_SCALE_BOUND)

    def log_k(self, model, S, log_k):
        offsets = np.concatenate([[0.0], model.shared[self.name]])
        return log_k + offsets[type_index(S, list(model.settings.sonde_types))]

    def params_report(self, model) -> dict:
        out = self.shared_params_report(model)
        types = model.settings.sonde_types
        out["reference_type"] = types[0] if types else None
        out["factor_on_m_over_cd_a"] = {t: float(np.exp(v)) for t, v in
                                        zip(types[1:], model.shared.get(self.name, []))}
        return out


def group_index(S, groups, key: str) -> np.ndarray:
    """The index into ``groups`` of each sample's sonde group (``SondeInfo.group_label``);
    -1 for a group that is not in ``groups`` (a flight the fitting data lack)."""
    per_sonde = np.array([groups.index(g) if (g := i.group_label(key)) in groups else -1
                          for i in S.sondes] or [-1], dtype=int)
    return per_sonde[S.sonde]


@final
class DragScaleByGroup(Effect):
    """A drag-law offset per group of sondes (``group_by``: flight, launch date, platform,
    project or sonde lot, read from the files): a log-scale on m / (CD A) for every group of
    the fitting data but the most common (the reference: the shared law is its law), so it
    nests no shared scale. A sonde of a group the fitting data lack (a new flight) gets the
    sonde-weighted mean offset of the fitted groups; the groups' scatter about it is reported
    (``between_group_sd_log``) for the prediction of a new flight."""

    name = "drag_scale_by_group"
    role = "fall_speed"
    description = ("a log-scale on m/(CD A) per group of sondes (flight, platform, lot) beyond "
                   "the most common one: the groups' offsets of the drag law")

    def why_not(self, model) -> str:
        st = model.settings
        if len(st.sonde_groups) < 2:
            return f"one {st.group_by} in the fitting data"
        return ""

    def shared_names(self, model) -> list[str]:
        return [f"log_c_{g}" for g in model.settings.sonde_groups[1:]]

    def bounds(self, model):
        return _symmetric_bounds(len(self.shared_names(model)), LOG_SCALE_BOUND)

    def offsets(self, model) -> np.ndarray:
        """The log-offset of every group (the reference's 0 first)."""
        return np.concatenate([[0.0], model.shared.get(self.name, np.zeros(0))])

    def new_group_offset(self, model) -> float:
        """The log-offset of a group never seen: the sonde-weighted mean of the groups'."""
        off = self.offsets(model)
        w = np.asarray(model.settings.sonde_group_counts or np.ones(off.size), float)
        return float(np.sum(w * off) / np.sum(w)) if off.size == w.size else 0.0

    def log_k(self, model, S, log_k):
        st = model.settings
        gi = group_index(S, list(st.sonde_groups), st.group_by)
        off = self.offsets(model)
        return log_k + np.where(gi >= 0, off[np.maximum(gi, 0)], self.new_group_offset(model))

    def params_report(self, model) -> dict:
        out = self.shared_params_report(model)
        st = model.settings
        off = self.offsets(model)
        w = np.asarray(st.sonde_group_counts or np.ones(off.size), float)
        mean = self.new_group_offset(model)
        out.update(group_by=st.group_by, reference_group=st.sonde_groups[0],
                   factor_on_m_over_cd_a={g: float(np.exp(v))
                                          for g, v in zip(st.sonde_groups, off)},
                   sondes_per_group=dict(zip(st.sonde_groups, (int(x) for x in w))),
                   new_group_log_offset=mean,
                   between_group_sd_log=float(np.sqrt(np.sum(w * (off - mean) ** 2)
                                                      / max(np.sum(w) - 1, 1)))
                   if off.size > 1 else 0.0)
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


def split_half_variance(a0, a1) -> dict:
    """The between-sonde variance of a per-sonde quantity estimated independently on two
    halves of each sonde (``a0[s]``, ``a1[s]``). Noise within a half does not correlate
    across halves; a true per-sonde value does. So tau^2 = the covariance over sondes of the
    two halves' values estimates the between-sonde variance (jackknife, leave-one-sonde-out
    standard error ``se``), and the test of "no per-sonde variance" is the test of zero
    correlation r of the halves: ``z`` = atanh(r) sqrt(n - 3) (Fisher), one-sided, N(0, 1)
    under that null whatever the noise within the sondes (their halves are independent).

    **Returns:** ``{"tau2", "se", "z", "r_halves", "n_sondes"}`` (None with fewer than 4
    sondes)."""
    a0, a1 = np.asarray(a0, float), np.asarray(a1, float)
    n = a0.size
    if n < 4:
        return {"tau2": None, "se": None, "z": None, "r_halves": None, "n_sondes": int(n)}

    def cov(x, y):
        return float(np.sum((x - x.mean()) * (y - y.mean())) / (x.size - 1))

    tau2 = cov(a0, a1)
    loo = np.array([cov(np.delete(a0, k), np.delete(a1, k)) for k in range(n)])
    se = float(np.sqrt((n - 1) / n * np.sum((loo - loo.mean()) ** 2)))
    den = float(np.std(a0, ddof=1) * np.std(a1, ddof=1))
    r = float(np.clip(tau2 / den, -0.999999, 0.999999)) if den > 0 else 0.0
    return {"tau2": tau2, "se": se, "z": float(np.arctanh(r) * np.sqrt(n - 3)),
            "r_halves": r, "n_sondes": int(n)}


@dataclass(frozen=True)
class ScatterState(LocalState):
    """``sonde_drag_scatter``'s values: the fall-speed factor q_s per sonde index."""

    q: np.ndarray


def sonde_factors(model) -> np.ndarray | None:
    """The per-sonde fall-speed factors q_s of ``sonde_drag_scatter`` held by ``model`` (per
    sonde index; kept as a warm start while the effect is out of the model), or None."""
    st = model.local.get(SondeDragScatter.name)
    return None if st is None else st.q


@final
class SondeDragScatter(Effect):
    """A fall-speed factor q_s per sonde (manufacturing / chute scatter) around the shared
    law: ridge towards 1 and geometric mean 1 over the fitting sondes (the shared scale is
    ``drag_scale``'s, so this effect nests none and a new sonde gets the shared law).

    Selection (role 'variance'): the effect is never scored by fitting q_s to part of a
    held-out sonde (which would give it an edge no shared effect has). :meth:`variance_test`
    estimates log q_s on each half of every fitting sonde's fall (in time) and tests the
    covariance of the two halves over sondes (:func:`split_half_variance`). For the report's
    held-out numbers "with per-sonde terms", q_s of a held-out sonde is fitted on one half of
    its fall and predicts the other half."""

    name = "sonde_drag_scatter"
    role = "variance"
    description = ("a fall-speed factor q_s per sonde (manufacturing/chute scatter) around "
                   "the shared law, tested by the split-half between-sonde variance")
    local_kind = "factor"

    def param_counts(self, model, n_windows_per_sonde: float = 1.0):
        return len(self.shared_names(model)), 1.0

    def prepare_fit(self, model, S, refit) -> None:
        """Nothing to prepare (q_s is linear given the shared law)."""

    def ensure_local(self, model, S) -> None:
        n = n_sonde_slots(S)
        old = sonde_factors(model)
        if old is None or old.size < n:
            q = np.ones(n)
            if old is not None:
                q[:old.size] = old
            model.local[self.name] = ScatterState(q)

    def local_ready(self, model) -> bool:
        return True

    def local_value(self, model, S):
        q = sonde_factors(model)
        return None if q is None else q[S.sonde]

    def fit_local(self, model, S, V, y, fit_mask, sondes):
        w = fit_mask.astype(float)
        q = sonde_factors(model)
        n_q = q.size
        n_s = np.bincount(S.sonde, w, minlength=n_q)
        svv = np.bincount(S.sonde, w * V * V, minlength=n_q)
        svy = np.bincount(S.sonde, w * V * y, minlength=n_q)
        lam = model.settings.scatter_ridge * svv
        ok = n_s >= 5
        q[ok] = (svy[ok] + lam[ok]) / (svv[ok] + lam[ok])

    def finish_local_fit(self, model, S, fit_mask, sondes) -> None:
        if fit_mask.all() and sondes.size:
            # geometric mean 1 over the fitting sondes: the shared scale stays shared
            q = sonde_factors(model)
            q[sondes] /= float(np.exp(np.mean(np.log(np.maximum(q[sondes], 1e-6)))))

    def heldout_value(self, model, S, V, add, base):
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
                q[pred] = (np.sum(vv * yy) + lam) / (np.sum(vv * vv) + lam)
        return q

    def variance_test(self, model, S) -> dict:
        V, add, local = predict_parts(model, S)
        fac = sonde_factor(model, S)
        Vf = V if fac is None else fac * V
        y = S.meas - add - local
        resid = y - Vf
        half = halves(S)
        a = []
        for idx in S.sonde_slices().values():
            parts = [idx[half[idx] == h] for h in (0, 1)]
            if min(p.size for p in parts) < 5:
                continue
            a.append([np.log(max(np.sum(Vf[p] * y[p]) / np.sum(Vf[p] ** 2), 1e-6))
                      for p in parts])
        a = np.asarray(a).reshape(-1, 2)
        out = split_half_variance(a[:, 0], a[:, 1])
        ms = float(np.mean(resid ** 2)) if resid.size else float("nan")
        tau2 = out["tau2"]
        out["q_sd"] = float(np.sqrt(max(tau2, 0.0))) if tau2 is not None else None
        out["explained_share"] = (float(max(tau2, 0.0) * np.mean(Vf ** 2) / ms)
                                  if tau2 is not None and ms > 0 else None)
        out["test"] = ("split-half: log q_s fitted on each half of every fitting sonde's fall; "
                       "tau^2 = their covariance over sondes (jackknife SE); z = Fisher's "
                       "atanh(r) sqrt(n - 3) of their correlation r")
        return out

    def to_new_sonde(self, model, S) -> None:
        model.local[self.name] = ScatterState(np.ones(n_sonde_slots(S)))

    def population_factor(self, model) -> float:
        return 1.0

    def params_report(self, model) -> dict:
        out = self.shared_params_report(model)
        q = sonde_factors(model)
        if q is None:
            return out
        q = q[np.isfinite(q)]
        out.update(q_population=1.0, q_sd=float(np.std(np.log(q))) if q.size else None,
                   q_min=float(np.min(q)), q_max=float(np.max(q)),
                   note="fall speed = q_s V around the shared law (geometric mean of q_s 1 "
                        "over the fitting sondes); a sonde without its own fit gets 1; q^2 "
                        "is the factor on m/(CD A)")
        return out
