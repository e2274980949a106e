"""Is the final model enough? What the loop says about its own answer (issue 22).

Selection names the best of the candidates; it cannot say that none of them is the mechanism.
Two checks that do not depend on which candidates exist:

* **held-out coverage** (``predictive.predictive_check``): the share of held-out 1 km band means
  inside the stated 68 % and 95 % intervals, tested against nominal with a sonde-clustered
  standard error (a sonde's bands are not independent): ``z`` < -2 at either level means the
  held-out sondes stray further from the model than its uncertainty allows;
* **residual scan**: the cross-validated residual of the final model against what a missing
  effect would leave it depending on, within height layers (so that a w profile or a law in
  height cannot explain it): time since release, each sonde's mean fall speed, its launch
  order; slope and sonde-clustered ``z`` (read as Student's t with sondes - 1 df), flagged
  at a family-wise 1 % (Bonferroni over the tests). A drag that changes along the fall (icing, a chute
  opening further) leaves the residual at a height depending on how long ago the sonde was
  released; sondes of another lot or a drifting calibration, on the launch order; air motion
  or a drag that differs between flights, on the flight (a one-way test of the sondes' mean
  residual across flights, ``EffectSettings.group_by``).

The ``verdict`` puts them together with the alternatives the data cannot tell apart: the
named effects, whether the model is adequate (True / False / None when untested), and one
plain sentence.
"""
from __future__ import annotations

import numpy as np
from scipy import stats

__all__ = ["coverage_test", "residual_scan", "verdict"]

FAMILY_P = 0.01         # the scan's family-wise false-alarm rate (Bonferroni over its tests;
                        # a trend's clustered z is read as Student's t with sondes - 1 df)
Z_COVERAGE = 2.0        # coverage this many SEs below nominal: the model under-covers
T_MIN_S = 60.0          # the scan leaves out the first minute (release transient)
SCAN_LAYER_M = 250.0    # the height layers within which the scan compares sondes


def coverage_test(per_sonde: dict, df: float | None = None) -> dict | None:
    """Held-out coverage tested against nominal with sonde clustering. ``per_sonde``:
    ``{sonde: [(inside 68 %, inside 95 %) per scored band mean]}``; ``df``: the degrees of
    freedom of the intervals' SDs (fitting sondes - 1), whose own error moves every held-out
    band together: its part of the share's SE, 2 k phi(k) / sqrt(2 df) (the normal share
    inside +-k s for s off by a relative 1 / sqrt(2 df)), is added. None when fewer than 3
    held-out sondes have a scored band."""
    per = {s: v for s, v in per_sonde.items() if v}
    if len(per) < 3:
        return None
    out = {"n_sondes": len(per), "n_band_means": sum(len(v) for v in per.values())}
    n = np.array([len(v) for v in per.values()], float)
    for j, (key, nominal) in enumerate((("68", 0.68), ("95", 0.95))):
        hits = np.array([sum(x[j] for x in v) for v in per.values()], float)
        share = hits.sum() / n.sum()
        # the ratio estimator's clustered SE; at least the binomial SE of the nominal share
        g = len(n)
        se = np.sqrt(g / (g - 1) * np.sum((hits - share * n) ** 2)) / n.sum()
        se = max(se, np.sqrt(nominal * (1 - nominal) / n.sum()))
        if df:
            k = stats.norm.isf(0.5 * (1.0 - nominal))
            se = float(np.hypot(se, 2.0 * k * stats.norm.pdf(k) / np.sqrt(2.0 * df)))
        out[f"z_{key}"] = float((share - nominal) / se)
    out["under_covered"] = bool(min(out["z_68"], out["z_95"]) < -Z_COVERAGE)
    return out


def _within_layer(x, key):
    """``x`` minus its mean over the samples of the same ``key`` (type and height layer)."""
    _, inv = np.unique(key, return_inverse=True)
    return x - (np.bincount(inv, x) / np.bincount(inv))[inv]


def _law_time(S, fall_speed) -> np.ndarray:
    """Time since release (s) as the shared law would have it: each sonde's first sample's
    time plus the integral of dz / V_law down its samples. Not the measured time: a sonde
    that falls faster than the law (its own q_s) reaches each height sooner, so the measured
    time would correlate with its own residual."""
    out = np.full(S.n, np.nan)
    v = np.asarray(fall_speed, float)
    for idx in S.sonde_slices().values():   # one pass over the samples, not one per sonde
        idx = idx[np.argsort(S.t[idx], kind="stable")]
        dz = np.maximum(-np.diff(S.z[idx]), 0.0)
        vm = np.maximum(0.5 * (v[idx][1:] + v[idx][:-1]), 0.1)
        out[idx] = S.t[idx[0]] + np.concatenate([[0.0], np.cumsum(dz / vm)])
    return out


def _scan_arrays(parts, group_by: str = "flight"):
    """The pooled samples of ``parts`` (``[(S, resid, fall_speed)]``, distinct sondes): residual,
    time, layer-and-type key, sonde cluster, sonde mean fall speed and launch order."""
    types = sorted({i.type_label for S, _, _ in parts for i in S.sondes})
    infos = [(k, i) for k, (S, _, _) in enumerate(parts) for i in S.sondes]
    rank = {(k, i.index): n for n, (k, i) in enumerate(
        sorted(infos, key=lambda ki: (ki[1].meta.get("date", ""), ki[1].source_file)))}
    cols = {c: [] for c in ("r", "t", "key", "cl", "v", "order", "group")}
    labels = sorted({i.group_label(group_by) for S, _, _ in parts for i in S.sondes})
    base = 0
    for k, (S, resid, fs) in enumerate(parts):
        r = np.asarray(resid, float)
        fs = np.asarray(fs, float)
        n_s = len(S.sondes) or 1
        typ = np.zeros(n_s, np.int64)
        vm, order, grp = np.full(n_s, np.nan), np.zeros(n_s), np.zeros(n_s, np.int64)
        slices = S.sonde_slices()
        for i in S.sondes:
            typ[i.index] = types.index(i.type_label)
            grp[i.index] = labels.index(i.group_label(group_by))
            sel = slices.get(i.index)
            vm[i.index] = np.nanmean(fs[sel]) if sel is not None else np.nan
            order[i.index] = rank[(k, i.index)]
        ok = np.isfinite(r) & (S.t >= T_MIN_S) & np.isfinite(vm[S.sonde])
        cols["r"].append(r[ok])
        cols["t"].append(_law_time(S, fs)[ok])
        cols["key"].append(np.floor(S.z[ok] / SCAN_LAYER_M).astype(np.int64)
                           * (len(types) + 1) + typ[S.sonde[ok]])
        cols["cl"].append(base + S.sonde[ok])
        cols["v"].append(vm[S.sonde[ok]])
        cols["order"].append(order[S.sonde[ok]])
        cols["group"].append(grp[S.sonde[ok]])
        base += n_s
    return {c: np.concatenate(v) for c, v in cols.items()}


def _group_test(rr, cl, group) -> dict | None:
    """One-way ANOVA of the sondes' mean within-layer residual across groups (flights): the
    F test as a z (the normal quantile of its p-value); None with fewer than 2 groups of 2
    or more sondes."""
    ids, inv = np.unique(cl, return_inverse=True)
    m = np.bincount(inv, rr) / np.bincount(inv)
    g = np.zeros(ids.size, np.int64)
    g[inv] = group
    keep = np.isin(g, [k for k in np.unique(g) if np.sum(g == k) >= 2])
    if np.unique(g[keep]).size < 2:
        return None
    samples = [m[keep & (g == k)] for k in np.unique(g[keep])]
    _, p = stats.f_oneway(*samples)
    if not np.isfinite(p):
        return None
    spread = float(np.std([x.mean() for x in samples], ddof=1))
    z = float(stats.norm.isf(max(p, 1e-300)))
    return {"covariate": "flight (group of sondes)", "slope_ms": spread, "unit":
            "SD of the groups' mean residual", "se_ms": None, "z": z,
            "p_value": float(p), "n_sondes": int(keep.sum()),
            "n_groups": len(samples)}


def residual_scan(parts, group_by: str = "flight") -> list:
    """Slopes of the residual (measured - model, m/s) against covariates within height layers
    and sonde types, each with its sonde-clustered ``z`` (a sonde is one cluster).
    ``parts``: ``[(samples, residual, model fall speed)]``, e.g. the fitting sondes' cross-
    validated residual and the held-out sondes' (distinct sondes: pooled)."""
    a = _scan_arrays(parts, group_by)
    if a["r"].size < 100 or np.unique(a["cl"]).size < 4:
        return []
    covs = {"time since release (s, as the shared law has it)": (a["t"], 100.0, "per 100 s"),
            "sonde's mean fall speed (m/s)": (a["v"], 1.0, "per m/s"),
            "launch order (sondes)": (a["order"], 10.0, "per 10 sondes")}
    rr = _within_layer(a["r"], a["key"])
    cl = np.unique(a["cl"], return_inverse=True)[1]
    out = []
    for name, (x, unit, label) in covs.items():
        xx = _within_layer(np.asarray(x, float), a["key"])
        sxx = float(xx @ xx)
        if not np.isfinite(sxx) or sxx <= 1e-12 * max(xx.size, 1):
            continue
        b = float(xx @ rr) / sxx
        g = np.bincount(cl, xx * (rr - b * xx))
        G = g.size
        se = float(np.sqrt(G / (G - 1) * np.sum(g * g)) / sxx)
        z = b / se if se > 0 else 0.0
        out.append({"covariate": name, "slope_ms": b * unit, "unit": label,
                    "se_ms": se * unit, "z": z,
                    "p_value": float(2.0 * stats.t.sf(abs(z), G - 1)), "n_sondes": int(G)})
    grp = _group_test(rr, a["cl"], a["group"])
    if grp is not None:
        out.append(grp)
    for s in out:   # Bonferroni over the tests made
        s["flagged"] = bool(s["p_value"] < FAMILY_P / len(out))
    return out


#: drag effects whose scale trades off against the w layers' column (docs/loop.md 7.5c)
SCALE_EFFECTS = ("drag_scale", "drag_vs_reynolds", "drag_scale_by_type", "drag_scale_by_group")


def verdict(final_effects, alternatives, coverage, scan, se_with_shrinkage: bool = False,
            split: dict | None = None) -> dict:
    """The loop's statement about its own answer (see the module docstring).
    ``se_with_shrinkage``: whether the stated SEs include the w prior's shrinkage (the final
    model's posterior sampled, ``posterior.samples``, or its Laplace approximation, the
    default beside w); ``split``: ``split.split_check`` of the final model (w beside a drag
    effect: whether the split between them rests on the w prior)."""
    named = list(final_effects)
    flagged = [s for s in scan if s["flagged"]]
    bits = [("named: " + ", ".join(named)) if named else "nothing beyond the file's model"]
    for a in alternatives:
        bits.append(f"the data cannot tell {a['replace']} from {a['by']}: both fit equally, "
                    "both are in the report")
    adequate = None
    if coverage is not None:
        adequate = not coverage["under_covered"]
        if coverage["under_covered"]:
            bits.append(f"the held-out sondes stray further than the stated intervals allow "
                        f"({coverage['share_inside_68']:.0%} inside 68 %, z = "
                        f"{coverage['z_68']:+.1f}; {coverage['share_inside_95']:.0%} inside "
                        f"95 %, z = {coverage['z_95']:+.1f}): an effect no "
                        "candidate has is likely, and the named effects are the nearest "
                        "candidates, not an established mechanism")
    else:
        bits.append("no held-out test of the stated intervals (fewer than 3 held-out sondes)")
    if scan and not flagged:
        top = max(scan, key=lambda s: abs(s["z"]))
        bits.append(f"no residual trend within height layers at a family-wise "
                    f"{FAMILY_P:.0%} (largest: {top['covariate']}, z = {top['z']:+.1f}, "
                    f"{top['n_sondes']} sondes); a "
                    "mechanism outside the candidates that mimics the named ones is not "
                    "excluded at this batch size")
    for s in flagged:
        adequate = False
        if s["se_ms"] is None:   # the group test
            bits.append(f"the residual at a given height differs between the "
                        f"{s['n_groups']} flights (SD of their means {s['slope_ms']:.3f} m/s, "
                        f"z = {s['z']:+.1f}), which no effect of the model explains")
        else:
            bits.append(f"the residual at a given height still depends on {s['covariate']} "
                        f"({s['slope_ms']:+.3f} m/s {s['unit']}, z = {s['z']:+.1f}), which no "
                        "effect of the model explains")
    if "vertical_air_motion" in named and set(named) & set(SCALE_EFFECTS) and not se_with_shrinkage:
        bits.append("the drag law's SEs and the w profile's leave out the w prior's shrinkage, "
                    "which a drag scale beside w layers takes up (3x too small in the sampling "
                    "check of docs/loop.md 7.5c): posterior.samples=600 gives SEs that "
                    "include it")
    if split and split["leans"]:
        bits.append(_leans_on_prior(split))
    return {"named": named, "model_adequate": adequate,
            "split_leans_on_prior": bool(split and split["leans"]), "split": split,
            "alternatives": [(a["replace"], a["by"]) for a in alternatives],
            "coverage": coverage, "residual_scan": scan, "statement": "; ".join(bits) + "."}


def _leans_on_prior(split: dict) -> str:
    """The sentence saying that the drag / w split rests on the surface prior
    (``split.split_check``)."""
    wz, (lo, hi) = split["prior_z"], split["w_per_pct_cd_ms"]
    return (f"the w profile near the sea surface is {wz['near_surface_z']:.1f} prior SDs from "
            f"0 ({wz['near_ms']:+.2f} m/s at {wz['near_z_m']:.0f} m, prior SD "
            f"{wz['near_prior_sd_ms']:.2f}): there a drag error and air motion are told apart "
            "by the prior alone, so the drag law may be off by about its SE and the w profile "
            f"shifted with it at every height (each 1 % of cd_scale moves w by {lo:.2f}-"
            f"{hi:.2f} m/s, the same sign at every height, and effects.w_prior.surface_m "
            "sets the prior there)")
