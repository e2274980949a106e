"""The loop's final model as a loadable drag law (``drag_law.yaml``).

What the loop learns about the drag goes back into the model through one file, read by the
simulator, the replay and the retrieval (``drag_law=fitted drag_law.file=PATH``): the law of
``dropjax.fall`` per sonde type, CD_eff = CD x cd_scale x (Re / re_ref)^beta, with

    cd_scale = exp(-(log_c + log_k + log_c_type))

from the loop's ``drag_scale`` (log_c), ``drag_vs_reynolds`` (its own scale log_c and beta)
and ``drag_scale_by_type`` (log_c_type, zero for the reference type). Their covariance is the
sonde-clustered sandwich of the loop's fit (``fit.shared_covariance``) with the clusters'
scores taken from the shared-only residual, so a law's uncertainty includes the sondes'
scatter about it; it is carried to (cd_scale, beta) by the delta method. The rest of the
final model (effects, density source, w profile with its standard error, per-sonde scatter,
noise model) is written under ``model`` for people and checks; the fall law does not use it.
"""
from __future__ import annotations

import numpy as np

from .. import fall
from ..output import json_ready
from .effects import (
    DragScale,
    DragScaleByGroup,
    DragScaleByType,
    DragVsReynolds,
    Model,
    SondeDragScatter,
    sonde_factors,
)
from .features import FallSamples
from .fit import shared_covariance
from .local import predict_shared_only

__all__ = ["loop_drag_law"]


def _type_law(t: str, ref: str, values: dict, names: list, cov: np.ndarray,
              group_weights: dict | None = None) -> dict:
    """The law of sonde type ``t`` and its 2 x 2 covariance of (cd_scale, beta).
    ``group_weights``: ``{parameter name: weight}`` of ``drag_scale_by_group``'s offsets in
    the law of a new flight (their sonde-weighted mean), or None."""
    logs = {f"{DragScale.name}.log_c": 1.0, f"{DragVsReynolds.name}.log_c": 1.0}
    if t != ref:
        logs[f"{DragScaleByType.name}.log_c_{t}"] = 1.0
    logs.update(group_weights or {})
    total = sum(w * values.get(k, 0.0) for k, w in logs.items())
    cd_scale = float(np.exp(-total))
    beta_key = f"{DragVsReynolds.name}.beta"
    beta = float(values.get(beta_key, 0.0))
    D = np.zeros((2, len(names)))
    for j, nm in enumerate(names):
        if nm in logs:
            D[0, j] = -cd_scale * logs[nm]
        if nm == beta_key:
            D[1, j] = 1.0
    c2 = D @ cov @ D.T if len(names) else np.zeros((2, 2))
    return {"cd_scale": cd_scale, "beta": beta, "cov": c2.tolist(),
            "se_cd_scale": float(np.sqrt(max(c2[0, 0], 0.0))),
            "se_beta": float(np.sqrt(max(c2[1, 1], 0.0)))}


def _groups(model: Model, values: dict, names: list, cov: np.ndarray):
    """``drag_scale_by_group``'s offsets: the weights of a new flight's law (the groups'
    sonde-weighted mean offset) and the ``groups`` section of the file (each group's factor on
    CD with its SE, the between-group SD)."""
    st = model.settings
    rep = model.params_report(DragScaleByGroup.name)
    w = np.asarray(st.sonde_group_counts, float)
    w = w / w.sum()
    keys = [f"{DragScaleByGroup.name}.log_c_{g}" for g in st.sonde_groups[1:]]
    weights = dict(zip(keys, w[1:]))
    idx = {n: i for i, n in enumerate(names)}
    per = {}
    for g, lc in zip(st.sonde_groups, DragScaleByGroup().offsets(model)):
        k = f"{DragScaleByGroup.name}.log_c_{g}"
        var = float(cov[idx[k], idx[k]]) if k in idx else 0.0
        per[g] = {"cd_factor_vs_reference": float(np.exp(-lc)),
                  "se_cd_factor": float(np.exp(-lc) * np.sqrt(max(var, 0.0))),
                  "n_sondes": int(rep["sondes_per_group"][g])}
    sd = float(rep["between_group_sd_log"])
    return weights, {
        "group_by": st.group_by, "reference": st.sonde_groups[0], "groups": per,
        "between_group_sd_log_cd": sd,
        "note": ("the laws above are a new group's (the groups' sonde-weighted mean offset); "
                 "a sonde of a listed group falls with CD x cd_factor_vs_reference x the "
                 "reference's law; a new group scatters about the mean by "
                 "between_group_sd_log_cd in log CD")}


def _prediction(model: Model, S: FallSamples, core: dict, groups: dict | None) -> dict:
    """What a prediction for a new sonde must carry besides the law's own uncertainty: the
    sonde-to-sonde and group-to-group scatter (log CD), and the loop's predictive check."""
    out = {"between_sonde_sd_log_cd": None, "between_group_sd_log_cd":
           (groups or {}).get("between_group_sd_log_cd"),
           "note": ("fall speed V ~ CD^(-1/2): a sonde's fall-speed factor has SD "
                    "between_sonde_sd_log_cd / 2; add these to the law's covariance for a new "
                    "sonde (and a new flight)")}
    if model.has(SondeDragScatter.name):
        q = sonde_factors(model)[np.unique(S.sonde)]
        out["between_sonde_sd_log_cd"] = float(2.0 * np.std(np.log(q), ddof=1))
    pc = core.get("predictive_check")
    if pc:
        out["predictive_check"] = pc
    return out


def loop_drag_law(model: Model, S: FallSamples, core: dict, source: str = "") -> fall.DragLawFile:
    """The drag law of a fitted loop model, per sonde type of the fitting sondes.

    **Arguments:**

    - `model`: the loop's final model, fitted to `S`.
    - `S`: the fitting samples.
    - `core`: the selection's summary (``select.run_loop_on_samples``: its w profile, held-out
      numbers and effects are copied into the file's ``model`` section).
    - `source`: free text (what was fitted).

    **Returns:** a :class:`dropjax.fall.DragLawFile` (``.write(path)`` writes the YAML).
    """
    sc = core.get("shared_covariance")   # the selection's (select._summary), else computed
    names, cov = ((sc["names"], np.asarray(sc["cov"], float)) if sc else
                  shared_covariance(model, S, S.meas - predict_shared_only(model, S)))
    values = {f"{n}.{nm}": float(v) for n, nms in model.shared_layout()
              for nm, v in zip(nms, model.shared[n])}
    counts = S.type_counts()
    types = list(model.settings.sonde_types) or list(counts)
    ref = types[0]
    gw, groups = None, None
    if model.has(DragScaleByGroup.name):
        gw, groups = _groups(model, values, names, cov)
    laws = {}
    for t in types:
        law = _type_law(t, ref, values, names, cov, gw)
        law["n_sondes"] = int(counts.get(t, 0))
        if t != ref and not model.has(DragScaleByType.name):
            law["note"] = f"the law of {ref}: drag_scale_by_type was not significant"
        laws[t] = law
    wp = core.get("w_profile", {})
    extra = {"effects": list(model.effects), "g": float(model.settings.g),
             "reference_type": ref,
             "effective_gravity": ("g + z'' (vertical_acceleration)" if
                                   model.has("vertical_acceleration") else "g"),
             "w_profile": {k: wp.get(k) for k in ("z_m", "w_ms", "w_data_ms", "se_ms",
                                                   "se_law_ms", "se_total_ms", "se_laplace_ms",
                                                   "layer_m", "sign", "from")
                           if k in wp or k not in ("se_laplace_ms", "w_data_ms")},
             "noise": {k: (float(v) if isinstance(v, (int, float, np.floating)) else v)
                       for k, v in model.noise.items()},
             "heldout": core.get("heldout"),
             "rms_before_ms": core.get("rms_before_ms"),
             "rms_after_ms": core.get("rms_after_ms"),
             "rms_after_shared_only_ms": core.get("rms_after_shared_only_ms"),
             "shared_parameters": values,
             "shared_covariance": {"names": names, "cov": np.asarray(cov).tolist()}}
    if groups is not None:
        extra["groups"] = groups
    extra["prediction"] = _prediction(model, S, core, groups)
    if model.has(SondeDragScatter.name):
        q = sonde_factors(model)[np.unique(S.sonde)]
        extra["sonde_drag_scatter"] = {
            "q_sd": float(np.std(np.log(q))),
            "note": "fall speed = q_s x the law's; q_s is per sonde (geometric mean 1), not "
                    "part of a new sonde's law"}
    return fall.DragLawFile(laws=json_ready(laws), re_ref=float(model.settings.re_ref),
                            density=str(model.density), source=source, model=json_ready(extra))
