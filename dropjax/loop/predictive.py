"""Held-out predictive checks of the loop's final model (issue 22).

A user of the shared law wants to know how far a NEW sonde's fall may stray from it. The
intervals here are empirical: per 1 km band, the RMS over the fitting sondes of their
band-mean residual when they were held out, shared part only (no per-sonde fit):

* **new sonde** (a sonde of a flight the fit has seen): the cross-validation by sonde that
  selected the effects;
* **new flight**: a leave-one-group-out cross-validation (``EffectSettings.group_by``, the
  flight by default) of the final model, where a group's sondes are held out together and
  the model has never seen their group (``drag_scale_by_group`` gives them the groups' mean).

The held-out set is then scored against them: the share of its sondes' band means inside the
68 % (1 x RMS) and 95 % (1.96 x RMS) intervals (a held-out sonde of a group the fit has seen
is scored against the new-sonde interval, one of an unseen group against the new-flight one).
Band means of residuals at 2-4 Hz are one number per sonde and band, not per sample.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from .adequacy import coverage_test
from .cv import CVResult, Folds, cross_validate
from .features import FallSamples

__all__ = ["BAND_M", "band_means", "predictive_check"]

BAND_M = 1000.0     # m, the bands of the check
MIN_SAMPLES = 10    # samples of a sonde in a band for its band mean
MIN_SONDES = 3      # fitting sondes in a band for its interval


def band_means(S: FallSamples, resid, band_m: float = BAND_M) -> dict:
    """``{(sonde, band): mean residual}`` over the sonde-band cells with ``MIN_SAMPLES``."""
    r = np.asarray(resid, float)
    b = np.floor(S.z / band_m).astype(int)
    out = {}
    for s, idx in S.sonde_slices().items():
        for k in np.unique(b[idx]):
            sel = idx[(b[idx] == k) & np.isfinite(r[idx])]
            if sel.size >= MIN_SAMPLES:
                out[(int(s), int(k))] = float(np.mean(r[sel]))
    return out


def _interval(bm: dict) -> dict:
    """``{band: RMS over sondes}`` of band means, for bands with ``MIN_SONDES`` sondes."""
    by: dict = {}
    for (_, k), v in bm.items():
        by.setdefault(k, []).append(v)
    return {k: float(np.sqrt(np.mean(np.square(v)))) for k, v in sorted(by.items())
            if len(v) >= MIN_SONDES}


def _leave_one_group_out(model, S: FallSamples):
    """Shared-only residuals of every fitting sonde with its whole group held out, the model
    refitted without that group (and not knowing it); None with fewer than 3 groups."""
    st = model.settings
    groups = S.group_counts(st.group_by)
    if len(groups) < 3:
        return None
    label = {i.index: i.group_label(st.group_by) for i in S.sondes}
    folds, inits = [], []
    for g in groups:
        folds.append(sorted(int(s) for s in S.sonde_ids if label.get(int(s)) == g))
        rest = {k: v for k, v in groups.items() if k != g}
        m = model.rebuilt(dataclasses.replace(st, sonde_groups=tuple(rest),
                                              sonde_group_counts=tuple(rest.values())))
        if m is None:
            return None
        inits.append(m)
    cv = cross_validate(Folds(S, folds), inits)
    return S.meas - cv.pred


def _counts(bm: dict) -> dict:
    """``{band: number of sondes}`` behind each interval of :func:`_interval`."""
    out: dict = {}
    for (_, k) in bm:
        out[k] = out.get(k, 0) + 1
    return out


def multipliers(n: int) -> tuple[float, float]:
    """The 68 % and 95 % half-widths in units of an SD estimated from ``n`` sondes: Student's
    t with n - 1 degrees of freedom (1 and 1.96 for many sondes; 1.08 and 2.36 for 8)."""
    from scipy import stats

    df = max(n - 1, 1)
    return float(stats.t.ppf(0.84, df)), float(stats.t.ppf(0.975, df))


def _band_rows(sd_sonde: dict, sd_flight: dict | None, n_sonde: dict, n_flight: dict,
               band_m: float) -> list:
    keys = sorted(set(sd_sonde) | set(sd_flight or {}))
    return [{"z_lo_m": k * band_m, "z_hi_m": (k + 1) * band_m,
             "sd_new_sonde_ms": sd_sonde.get(k), "n_sondes_new_sonde": n_sonde.get(k),
             "sd_new_flight_ms": (sd_flight or {}).get(k),
             "n_sondes_new_flight": n_flight.get(k)} for k in keys]


def predictive_check(model, S: FallSamples, cv: CVResult, H: FallSamples | None,
                     shared_only_pred=None, band_m: float = BAND_M) -> dict:
    """The predictive intervals of the final ``model`` (fitted to ``S``; ``cv``: its
    cross-validation by sonde) per band, and their coverage on the held-out set ``H``
    (``shared_only_pred``: the model's shared-only prediction of ``H``)."""
    bm_sonde = band_means(S, S.meas - cv.pred, band_m)
    sd_sonde, n_sonde = _interval(bm_sonde), _counts(bm_sonde)
    r_lofo = _leave_one_group_out(model, S)
    bm_flight = band_means(S, r_lofo, band_m) if r_lofo is not None else {}
    sd_flight = _interval(bm_flight) if r_lofo is not None else None
    n_flight = _counts(bm_flight)
    st = model.settings
    out = {"band_m": band_m, "group_by": st.group_by,
           "bands": _band_rows(sd_sonde, sd_flight, n_sonde, n_flight, band_m),
           "method": ("RMS over the fitting sondes of their held-out band-mean residual "
                      "(shared part): cross-validation by sonde (new sonde), leave one "
                      f"{st.group_by} out (new flight; needs 3 or more); the 68 % and 95 % "
                      "intervals are that SD times Student's t with (sondes - 1) df, as an "
                      "SD estimated from few sondes asks")}
    if H is None or H.n == 0 or shared_only_pred is None:
        return out
    seen = set(st.sonde_groups)
    label = {i.index: i.group_label(st.group_by) for i in H.sondes}
    n = in68 = in95 = 0
    kinds = set()
    per_sonde: dict = {}
    dfs = []
    for (s, k), v in band_means(H, H.meas - np.asarray(shared_only_pred), band_m).items():
        new_group = label.get(s, "") not in seen
        flight = bool(new_group and sd_flight)
        sd = (sd_flight if flight else sd_sonde).get(k)
        if sd is None:
            continue
        cnt = (n_flight if flight else n_sonde)[k]
        k68, k95 = multipliers(cnt)
        kinds.add("new flight" if flight else "new sonde")
        n += 1
        in68 += abs(v) <= k68 * sd
        in95 += abs(v) <= k95 * sd
        dfs.append(cnt - 1)
        per_sonde.setdefault(s, []).append((abs(v) <= k68 * sd, abs(v) <= k95 * sd))
    out["heldout"] = {"n_band_means": n, "share_inside_68": in68 / n if n else None,
                      "share_inside_95": in95 / n if n else None,
                      "intervals_used": sorted(kinds)}
    test = coverage_test(per_sonde, float(np.median(dfs)) if dfs else None)
    if test is not None:
        out["heldout"].update(z_68=test["z_68"], z_95=test["z_95"], n_sondes=test["n_sondes"],
                              under_covered=test["under_covered"])
    return out
