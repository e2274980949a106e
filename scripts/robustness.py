"""Which Li & Miller (2013) conclusions survive what we could not know (issue 17).

    python scripts/robustness.py --out docs/robustness         # 30 tables x 2 co-spectra, ~5 min
    python scripts/robustness.py --out /tmp/rob --size small   # smoke: 5 tables, 50 drops, ~1 min

Two inputs of the paper are ours by construction: the coefficient tables (only their
statistics are printed; `dropjax.aero_ensemble.table_ensemble` draws shapes that meet them all)
and the u-w co-spectrum (`field.cospectrum=solari_piccardo|kaimal`). This script runs the
experiment of `scripts/reproduce_paper.py` (the README's "Reproducing Li & Miller (2013)" table)
for every member table K (`aero.table_ensemble=K`) on the field of each co-spectrum, and reports
for every row of that table the spread (min / median / max over the members) and whether the
paper's conclusion holds in every member (`ROWS`: each row's numbers and its test, stated).

Per co-spectrum the field is generated once (cached, `dropjax.windfield.load_or_generate`; the
full-size Kaimal field needs `field.psd_tol=0.01`, set here) and the point model runs once (it
has no table). Per member: the alternative model with I1, I2 and I3, and the point model on the
I1 releases (as `compare_models=true` does). The tables are arrays of the parameter pytree, so
every member runs through the one compiled integrator of each model: the script counts the jit
cache entries and records them (`compiles` in results.json).

Writes to --out: `results.json` (every member's numbers, the spreads, the verdicts),
`results.md` (the table), `members.csv`, `profiles.npz` (per-member profiles) and figures
(`fig_scalars.png`: each result per member with the paper's value; `fig_profiles_*.png`: the
profiles with their band over the members, one colour per co-spectrum).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

COSPECTRA = ("solari_piccardo", "kaimal")
METHODS = ("raw", "find1", "find2")
W_VARIANTS = ("conventional", "conventional_fd", "eq19", "eq19_fd", "eq19_const_cd",
              "eq19_fd_const_cd", "eq19_spline")
#: profiles kept per member for the band figures (name -> what it is)
PROFILES = ("ti_bias_find1", "ti_bias_raw", "ti_bias_find1_filt", "mean_err_find1",
            "w_mae_conventional", "w_mae_eq19", "w_mae_eq19_const_cd", "flux_conventional",
            "flux_eq19", "truth_flux")


# --------------------------------------------------------------------------------------------
# the README rows: which numbers, and the test of the paper's conclusion on them
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Row:
    """One row of the README table: `metrics` reported (spread over members) and `test`, the
    paper's conclusion as a predicate on one member's metrics (`criterion` says it in words)."""

    key: str
    label: str
    paper: str
    criterion: str
    metrics: tuple
    test: Callable[[dict], bool]


def _all_lt(m, pairs):
    return all(m[a] < m[b] for a, b in pairs)


ROWS = (
    Row("fig09_inertia", "Fig. 9: I1 vs I2, I3", "within +-1.5 m/s (one drop)",
        "median over drops of the per-drop max |u(I1) - u(I2 or I3)| <= 1.5 m/s",
        ("inertia_frac_within_1p5", "inertia_median_drop_max_ms", "inertia_max_ms"),
        lambda m: m["inertia_median_drop_max_ms"] <= 1.5),
    Row("fig12_models", "Fig. 12: point vs alternative", "up to 4 m/s (~10 %) in one profile",
        "median per-drop max |u(point) - u(alternative)| within a factor 2 of 4 m/s (2-8 m/s)",
        ("model_median_drop_max_ms", "model_p95_drop_max_ms"),
        lambda m: 2.0 <= m["model_median_drop_max_ms"] <= 8.0),
    Row("fig13_14_finding", "Figs. 13-14: wind finding helps, both models",
        "find1/find2 closer to truth than raw",
        "mean and TI RMSE of find1 and find2 below raw's, point and alternative model",
        ("mean_rmse_point_raw", "mean_rmse_point_find1", "mean_rmse_point_find2",
         "mean_rmse_alt_raw", "mean_rmse_alt_find1", "mean_rmse_alt_find2",
         "ti_rmse_point_raw", "ti_rmse_point_find1", "ti_rmse_point_find2",
         "ti_rmse_alt_raw", "ti_rmse_alt_find1", "ti_rmse_alt_find2"),
        lambda m: _all_lt(m, [(f"{q}_{mod}_{f}", f"{q}_{mod}_raw") for q in ("mean_rmse", "ti_rmse")
                              for mod in ("point", "alt") for f in ("find1", "find2")])),
    Row("find2_find1", "find2 - find1", "< 0.1 m/s (mean), < 0.5 % (TI)",
        "|RMSE(find2) - RMSE(find1)| < 0.1 m/s (mean) and < 0.5 points (TI), both models",
        ("d21_mean_point", "d21_mean_alt", "d21_ti_point", "d21_ti_alt"),
        lambda m: (max(abs(m["d21_mean_point"]), abs(m["d21_mean_alt"])) < 0.1
                   and max(abs(m["d21_ti_point"]), abs(m["d21_ti_alt"])) < 0.5)),
    Row("alt_ti_over", "alternative model: wind finding overestimates TI",
        "yes", "find1 TI bias (mean over bins of TI - true TI) > 0, alternative model",
        ("ti_bias_alt_find1", "ti_bias_point_find1", "ti_bias_vs_sampled_alt_find1"),
        lambda m: m["ti_bias_alt_find1"] > 0),
    Row("alt_raw_ti", "alternative model: raw TI higher than with the point model", "yes",
        "raw TI bias of the alternative model > raw TI bias of the point model",
        ("raw_ti_alt_minus_point", "ti_bias_alt_raw", "ti_bias_point_raw"),
        lambda m: m["raw_ti_alt_minus_point"] > 0),
    Row("fig15_accel", "Fig. 15: vertical accelerations", "mostly within +-2 m/s^2",
        "a majority (> 50 %) of samples have |z''| <= 2 m/s^2 (also reported: >= 90 %)",
        ("az_within_2_frac",),
        lambda m: m["az_within_2_frac"] > 0.5),
    Row("fig16_filter", "Fig. 16: 5 s filter removes the TI overestimation", "yes",
        "filtered find1 TI bias <= half of the unfiltered overestimation (<= 0 if there is none)",
        ("ti_bias_alt_find1_filt", "ti_rmse_filt_alt_find1"),
        lambda m: m["ti_bias_alt_find1_filt"] <= 0.5 * max(m["ti_bias_alt_find1"], 0.0)),
    Row("fig17_eq19", "Fig. 17: Eq. 19 vs conventional", "~70 % lower error",
        "Eq. 19 mean abs w error at least 60 % below the conventional method's",
        ("w_mae_eq19", "w_mae_conventional", "w_reduction_pct"),
        lambda m: m["w_reduction_pct"] >= 60.0),
    Row("fig18_flux", "Fig. 18: <u'w'> with Eq. 19", "better",
        "flux RMSE with Eq. 19 below the conventional method's",
        ("flux_rmse_eq19", "flux_rmse_conventional"),
        lambda m: m["flux_rmse_eq19"] < m["flux_rmse_conventional"]),
    Row("fig19_20_variants", "Figs. 19-20: 'true az' (CD 0.61) vs Eq. 19 (CD(alpha))",
        "~1.1 vs ~0.3 m/s",
        "conventional > 'true az' > Eq. 19 in mean abs w error, 'true az' at least 2x Eq. 19",
        ("w_mae_eq19_const_cd", "w_mae_eq19", "w_mae_eq19_fd_const_cd", "w_ratio_const_eq19"),
        lambda m: (m["w_mae_conventional"] > m["w_mae_eq19_const_cd"] > m["w_mae_eq19"]
                   and m["w_ratio_const_eq19"] >= 2.0)),
    Row("point_eq19", "the point model's Eq. 19 with CD = 0.61", "(not shown)",
        "= Eq. 19 (a check: for the point object CD(alpha) is 0.61): |difference| < 1e-9 m/s",
        ("point_w_mae_eq19", "point_eq19_const_minus_eq19"),
        lambda m: abs(m["point_eq19_const_minus_eq19"]) < 1e-9),
    Row("positions_only", "Eq. 19 from 2 Hz positions only", "(not studied)",
        "w RMS, z' and z'' from the 2 Hz heights, CD(alpha): spline (eq19_spline) < backward "
        "differences (eq19_fd) < conventional (conventional_fd)",
        ("w_rmse_eq19_fd", "w_rmse_conventional_fd", "w_rmse_eq19_spline", "w_rmse_eq19"),
        lambda m: m["w_rmse_eq19_spline"] < m["w_rmse_eq19_fd"] < m["w_rmse_conventional_fd"]),
)


# --------------------------------------------------------------------------------------------
# aggregation (pure: lists of dicts in, dicts out; tested in tests/test_robustness.py)
# --------------------------------------------------------------------------------------------

def spread(values) -> dict:
    """min / median / max of finite `values` (and how many there were)."""
    v = np.asarray([x for x in values if x is not None and math.isfinite(x)], float)
    if v.size == 0:
        return dict(min=float("nan"), median=float("nan"), max=float("nan"), n=0)
    return dict(min=float(v.min()), median=float(np.median(v)), max=float(v.max()), n=int(v.size))


def derive(rec: dict) -> dict:
    """`rec` with the metrics computed from others (so that old results re-aggregate)."""
    out = dict(rec)
    if "ti_bias_alt_raw" in rec and "ti_bias_point_raw" in rec:
        out["raw_ti_alt_minus_point"] = rec["ti_bias_alt_raw"] - rec["ti_bias_point_raw"]
    return out


def aggregate(records: list[dict], rows=ROWS) -> dict:
    """Spreads and verdicts per row over `records` (one dict per member with `cospectrum`,
    `member` and the metrics).

    **Returns:** {row key: {label, paper, criterion, groups: {group: {n, holds, failing,
    spread: {metric: spread}}}}} with groups 'all' and one per co-spectrum present; `holds` is
    the number of members meeting the row's test, `failing` the (cospectrum, member) that do not.
    """
    records = [derive(r) for r in records]
    groups = {"all": records}
    for c in dict.fromkeys(r["cospectrum"] for r in records):
        groups[c] = [r for r in records if r["cospectrum"] == c]
    out = {}
    for row in rows:
        g_out = {}
        for g, recs in groups.items():
            ok = [bool(row.test(r)) for r in recs]
            g_out[g] = dict(n=len(recs), holds=int(sum(ok)),
                            failing=[[r["cospectrum"], r["member"]]
                                     for r, o in zip(recs, ok) if not o],
                            spread={k: spread([r[k] for r in recs]) for k in row.metrics})
        out[row.key] = dict(label=row.label, paper=row.paper, criterion=row.criterion,
                            groups=g_out)
    return out


def _fmt(s, digits=2):
    if s["n"] == 0:
        return "n/a"
    f = f"{{:.{digits}f}}"
    if abs(s["max"] - s["min"]) < 0.5 * 10 ** -digits:
        return f.format(s["median"])
    return f"{f.format(s['min'])} / {f.format(s['median'])} / {f.format(s['max'])}"


#: digits per metric family (fractions as percent)
def _fmt_metric(name, s):
    if name.endswith("_frac") or "frac_within" in name:
        return _fmt({k: (100 * v if k != "n" else v) for k, v in s.items()}, 1) + " %"
    if name == "point_eq19_const_minus_eq19":
        return f"max abs {max(abs(s['min']), abs(s['max'])):.1e}" if s["n"] else "n/a"
    if name.endswith("_pct") or name.startswith("w_ratio"):
        return _fmt(s, 1)
    return _fmt(s, 3 if "flux" in name else 2)


def _cell(text: str) -> str:
    """`text` safe inside a markdown table cell (absolute-value bars escaped)."""
    return text.replace("|", "\\|")


def verdict(group: dict) -> str:
    """'holds (60/60)' / 'fails in 3 of 60' / 'fails in all 60'."""
    n, h = group["n"], group["holds"]
    if h == n:
        return f"holds ({h}/{n})"
    return f"fails in all {n}" if h == 0 else f"fails in {n - h} of {n}"


def markdown(agg: dict, meta: dict) -> str:
    """The results table (one line per row, spread as min / median / max over the members)."""
    cos = [g for g in next(iter(agg.values()))["groups"] if g != "all"]
    lines = [f"# Robustness of the Li & Miller (2013) conclusions ({meta['size']} size)", "",
             f"{meta['n_members']} coefficient tables x {len(cos)} co-spectra "
             f"({', '.join(cos)}), {meta['n_drops']} drops per run, field method "
             f"`{meta['method']}`, field seed {meta.get('field_seed', 0)}. Spreads are min / "
             "median / max over the members (one value: all equal). A row holds where its test "
             "(column 'test') is met by every member.", "",
             "| result | paper | test | " + " | ".join(f"holds: {c}" for c in cos)
             + " | holds: all | spread (all members) |",
             "|---|---|---|" + "---|" * len(cos) + "---|---|"]
    if meta["size"] != "paper":
        lines[2:2] = ["**Small size:** the rows scored against the field's own statistics "
                      "(Figs. 13-14, the TI biases, Figs. 16 and 18) are not decided here: with "
                      f"{meta['n_drops']} drops their sampling error exceeds the differences the "
                      "paper reports. Use the paper size for those rows.", ""]
    for a in agg.values():
        sp = "; ".join(f"{k}: {_fmt_metric(k, s)}" for k, s in a["groups"]["all"]["spread"].items())
        lines.append(f"| {_cell(a['label'])} | {_cell(a['paper'])} | {_cell(a['criterion'])} | "
                     + " | ".join(verdict(a["groups"][c]) for c in cos)
                     + f" | {verdict(a['groups']['all'])} | {sp} |")
    lines += ["", "Per co-spectrum (min / median / max over the tables):", "",
              "| result | metric | " + " | ".join(cos) + " |", "|---|---|" + "---|" * len(cos)]
    for a in agg.values():
        for k in a["groups"]["all"]["spread"]:
            lines.append(f"| {_cell(a['label'])} | {k} | " + " | ".join(
                _fmt_metric(k, a["groups"][c]["spread"][k]) for c in cos) + " |")
    return "\n".join(lines) + "\n"


# --------------------------------------------------------------------------------------------
# running the experiment
# --------------------------------------------------------------------------------------------

def _cfg(overrides):
    from dropjax.configs import compose

    return compose("simulate", overrides)


def _phys(sim):
    m = sim.meta
    return dict(mass=m["mass_kg"], rho=m["rho_kg_m3"], area=m["area_m2"], g=float(sim.params.g),
                cd_const=m["cd_point"])


class Experiment:
    """The paper experiment on one field: the point model once, then any member table.

    **Arguments:** `base` Hydra overrides (size, field method, co-spectrum); `cache_dir` the
    field cache (None: the default).
    """

    def __init__(self, base: list[str], cache_dir=None):
        from hydra.utils import instantiate

        from dropjax import composite as comp
        from dropjax.wind import gridded_from_dataset
        from dropjax.windfield import default_cache_dir, load_or_generate

        self.base = list(base)
        c0 = _cfg(self.base)
        self.fcfg = instantiate(c0.field, _convert_="all")
        cache = Path(cache_dir or c0.cache_dir or default_cache_dir())
        t0 = time.perf_counter()
        self.field = load_or_generate(self.fcfg, cache)
        self.field_s = time.perf_counter() - t0
        self.grid = gridded_from_dataset(self.field, dtype=c0.integrator.precision)
        self.bins = comp.Bins.regular(int(c0.composite.n_bins), float(c0.composite.width))
        self.truth = comp.field_truth(self.bins, self.field.height.values, self.field.u.values,
                                      self.field.w.values)
        self.filter_m = float(c0.retrieval.filter_scale_m)
        self.timing = {"integrate_s": 0.0, "retrieve_s": 0.0, "first_call_s": {}}

    def sim(self, extra):
        from dropjax.simconfig import build_simulation

        return build_simulation(_cfg(self.base + extra), gridded_wind=self.grid)

    def integrate(self, sim, model=None):
        import jax

        from dropjax.integrate import simulate_ensemble

        model = model or sim.model
        t0 = time.perf_counter()
        traj = jax.block_until_ready(simulate_ensemble(
            model, sim.params, sim.wind, sim.release_times, sim.release, sim.dt,
            n_inner=sim.n_inner, n_save=sim.n_save, interp=sim.interp))
        dt = time.perf_counter() - t0
        self.timing["first_call_s"].setdefault(model.name, dt)
        self.timing["integrate_s"] += dt
        return traj

    def _u_on_bins(self, traj):
        from dropjax import pipeline
        from dropjax.sampling import sample

        s = sample(traj, "true")
        r = {"z": np.asarray(s.z, float), "valid": np.asarray(s.valid),
             "vx": np.asarray(s.vx, float)}
        return pipeline.profiles_on_bins(r, self.bins, "vx")

    def _scores(self, sim, traj):
        from dropjax import pipeline

        t0 = time.perf_counter()
        r = pipeline.retrieve_all(traj, _phys(sim), "true", self.filter_m)
        scores, prof = pipeline.evaluate(r, self.truth, self.bins, "find1", "true")
        u = pipeline.profiles_on_bins(r, self.bins, "vx")
        self.timing["retrieve_s"] += time.perf_counter() - t0
        return scores, prof, u

    def point(self) -> dict:
        """The point model's metrics (no table: once per field)."""
        sim = self.sim(["model=point", "compare_models=false"])
        scores, prof, _ = self._scores(sim, self.integrate(sim))
        m = _model_metrics("point", scores, prof)
        m["point_w_mae_eq19"] = scores["w_mae_ms"]["eq19"]
        w = scores["w_mae_ms"]
        m["point_eq19_const_minus_eq19"] = w["eq19_const_cd"] - w["eq19"]
        return m

    def member(self, k: int) -> tuple[dict, dict]:
        """Metrics and profiles of member table `k`: the alternative model with I1, I2, I3 and
        the point model on the I1 releases."""
        from dropjax.models import get_model

        tab = [f"aero.table_ensemble={k}", "model=alternative", "compare_models=false"]
        sim = self.sim(tab + ["inertia=I1"])
        traj = self.integrate(sim)
        scores, prof, u1 = self._scores(sim, traj)
        m = _model_metrics("alt", scores, prof)
        m.update(_alternative_metrics(scores))
        m.update(_flight(traj, k))
        # Fig. 9: I1 against I2 and I3 on the same releases
        within, med, mx = [], [], []
        for case in ("I2", "I3"):
            d = u1 - self._u_on_bins(self.integrate(self.sim(tab + [f"inertia={case}"])))
            a = np.abs(d[np.isfinite(d)])
            within.append(float(np.mean(a <= 1.5)))
            med.append(float(np.nanmedian(np.nanmax(np.abs(d), axis=1))))
            mx.append(float(a.max()))
        m.update(inertia_frac_within_1p5=min(within), inertia_median_drop_max_ms=max(med),
                 inertia_max_ms=max(mx))
        # Fig. 12: the point model on the same releases (what compare_models=true does)
        d = u1 - self._u_on_bins(self.integrate(sim, get_model("point")))
        per = np.nanmax(np.abs(d), axis=1)
        m.update(model_median_drop_max_ms=float(np.nanmedian(per)),
                 model_p95_drop_max_ms=float(np.nanpercentile(per, 95)),
                 model_max_ms=float(np.nanmax(per)))
        return m, _profiles(prof)


def _model_metrics(tag, scores, prof) -> dict:
    """RMSEs, find2 - find1 and TI biases (percent points, mean over bins with samples)."""
    has = np.isfinite(prof["truth_ti"]) & (np.asarray(prof["count"]) > 0)
    m = {}
    for f in METHODS:
        m[f"mean_rmse_{tag}_{f}"] = scores["mean_rmse_ms"][f]
        m[f"ti_rmse_{tag}_{f}"] = scores["ti_rmse_pct"][f]
        m[f"ti_bias_{tag}_{f}"] = float(100 * np.nanmean((prof[f"ti_{f}"] - prof["truth_ti"])[has]))
        # against the true wind at the same samples: the retrieval's part, no sampling error
        m[f"ti_bias_vs_sampled_{tag}_{f}"] = float(
            100 * np.nanmean((prof[f"ti_{f}"] - prof["sampled_ti"])[has]))
    m[f"d21_mean_{tag}"] = m[f"mean_rmse_{tag}_find2"] - m[f"mean_rmse_{tag}_find1"]
    m[f"d21_ti_{tag}"] = m[f"ti_rmse_{tag}_find2"] - m[f"ti_rmse_{tag}_find1"]
    if "ti_find1_filt" in prof:
        m[f"ti_bias_{tag}_find1_filt"] = float(
            100 * np.nanmean((prof["ti_find1_filt"] - prof["truth_ti"])[has]))
        m[f"ti_rmse_filt_{tag}_find1"] = scores["ti_rmse_pct_filtered"]["find1"]
    return m


def _flight(traj, k) -> dict:
    """The member table's trim and pitch stiffness, and how the sonde flew with it: the spread
    of alpha (deg) and of CD over the valid samples (they set how far CD(alpha) moves)."""
    from dropjax import aero, aero_ensemble

    s = aero_ensemble.summary([aero.ensemble_columns("smooth", k)])
    ok = ~np.asarray(traj.landed)
    alpha = np.degrees(np.asarray(traj.alpha, float)[ok])
    cd = np.asarray(traj.cd, float)[ok]
    return dict(table_trim_deg=float(s["trim_deg"][0]), table_ct_slope=float(s["slope"][0]),
                alpha_mean_deg=float(alpha.mean()), alpha_std_deg=float(alpha.std()),
                alpha_p99_abs_deg=float(np.percentile(np.abs(alpha), 99)),
                cd_mean=float(cd.mean()), cd_std=float(cd.std()))


def _alternative_metrics(scores) -> dict:
    m = {"az_within_2_frac": scores["vertical_accel_within_2_frac"],
         "w_reduction_pct": scores["w_error_reduction_eq19_pct"]}
    for v in W_VARIANTS:
        m[f"w_mae_{v}"] = scores["w_mae_ms"][v]
        m[f"w_rmse_{v}"] = scores["w_rmse_ms"][v]
        m[f"flux_rmse_{v}"] = scores["flux_rmse_m2s2"][v]
    m["w_ratio_const_eq19"] = m["w_mae_eq19_const_cd"] / m["w_mae_eq19"]
    return m


def _profiles(prof) -> dict:
    t = np.asarray(prof["truth_ti"])
    return {"ti_bias_find1": 100 * (prof["ti_find1"] - t),
            "ti_bias_raw": 100 * (prof["ti_raw"] - t),
            "ti_bias_find1_filt": 100 * (prof["ti_find1_filt"] - t),
            "mean_err_find1": prof["mean_find1"] - prof["truth_mean"],
            "w_mae_conventional": prof["w_mae_conventional"], "w_mae_eq19": prof["w_mae_eq19"],
            "w_mae_eq19_const_cd": prof["w_mae_eq19_const_cd"],
            "flux_conventional": prof["flux_conventional"], "flux_eq19": prof["flux_eq19"],
            "truth_flux": prof["truth_flux"]}


# --------------------------------------------------------------------------------------------
# figures
# --------------------------------------------------------------------------------------------

FIG_SCALARS = (  # (metric, label, paper value or None)
    ("inertia_median_drop_max_ms", "Fig. 9: median per-drop max |I1 - I2/I3| (m/s)", 1.5),
    ("model_median_drop_max_ms", "Fig. 12: median per-drop max |point - alt| (m/s)", 4.0),
    ("mean_rmse_alt_find1", "Fig. 14: mean RMSE find1, alt (m/s)", None),
    ("ti_rmse_alt_find1", "Fig. 14: TI RMSE find1, alt (%)", None),
    ("d21_ti_alt", "TI RMSE find2 - find1, alt (points)", 0.5),
    ("ti_bias_alt_find1", "find1 TI bias, alt (points)", 0.0),
    ("ti_bias_alt_raw", "raw TI bias, alt (points; line: point model)", "ti_bias_point_raw"),
    ("az_within_2_frac", "Fig. 15: fraction |z''| <= 2 m/s^2", 0.5),
    ("ti_bias_alt_find1_filt", "Fig. 16: filtered find1 TI bias (points)", 0.0),
    ("w_reduction_pct", "Fig. 17: Eq. 19 error reduction (%)", 70.0),
    ("flux_rmse_eq19", "Fig. 18: flux RMSE Eq. 19 (line: conventional)", "flux_rmse_conventional"),
    ("w_ratio_const_eq19", "Figs. 19-20: 'true az' / Eq. 19 w error", 1.1 / 0.3),
    ("w_rmse_eq19_spline", "positions only: eq19_spline w RMS (line: conventional_fd)",
     "w_rmse_conventional_fd"),
)


def figures(records, profiles, z, out: Path):
    """`fig_scalars.png` (every member's value per co-spectrum, paper/reference line) and
    `fig_profiles_*.png` (median and min-max band over the members per co-spectrum)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cos = list(dict.fromkeys(r["cospectrum"] for r in records))
    ncol = 4
    nrow = math.ceil(len(FIG_SCALARS) / ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(4.2 * ncol, 2.6 * nrow))
    for ax, (key, label, ref) in zip(axes.ravel(), FIG_SCALARS):
        for i, c in enumerate(cos):
            v = np.array([r[key] for r in records if r["cospectrum"] == c])
            jitter = i + 0.15 * np.linspace(-1, 1, v.size)
            ax.plot(v, jitter, "o", ms=3, color=f"C{i}", alpha=0.7)
            ax.plot([np.median(v)], [i], "k|", ms=14)
            if isinstance(ref, str):
                rv = np.array([r[ref] for r in records if r["cospectrum"] == c])
                if np.ptp(rv) > 0:
                    ax.axvspan(rv.min(), rv.max(), ymin=i / len(cos), ymax=(i + 1) / len(cos),
                               color=f"C{i}", alpha=0.2)
                else:  # one value (the point model's): a line in the member colour
                    ax.plot([rv[0], rv[0]], [i - 0.4, i + 0.4], color=f"C{i}", lw=2)
        if isinstance(ref, (int, float)):
            ax.axvline(ref, color="k", ls="--", lw=1)
        ax.set_yticks(range(len(cos)), cos)
        ax.set_ylim(-0.5, len(cos) - 0.5)
        ax.set_title(label, fontsize=8)
        ax.grid(alpha=0.3)
    for ax in axes.ravel()[len(FIG_SCALARS):]:
        ax.axis("off")
    fig.suptitle("Each member (dot), median (bar), paper value or threshold (dashed), "
                 "reference quantity's range (shaded)", fontsize=9)
    fig.tight_layout()
    fig.savefig(out / "fig_scalars.png", dpi=110)
    plt.close(fig)

    panels = {
        "ti": [("ti_bias_raw", "raw"), ("ti_bias_find1", "find1"),
               ("ti_bias_find1_filt", "find1, 5 s filter")],
        "w": [("w_mae_conventional", "conventional"), ("w_mae_eq19_const_cd", "'true az' CD 0.61"),
              ("w_mae_eq19", "Eq. 19")],
        "flux": [("truth_flux", "field truth"), ("flux_conventional", "conventional - truth"),
                 ("flux_eq19", "Eq. 19 - truth")],
    }
    xlabels = {"ti": "TI - true TI (percent points), alternative model",
               "w": "mean |w error| (m/s), alternative model",
               "flux": "<u'w'> (m^2/s^2), u from find1, alternative model"}
    for name, items in panels.items():
        fig, axes = plt.subplots(1, len(items), figsize=(4 * len(items), 5), sharey=True,
                                 sharex=name == "w")
        for ax, (key, title) in zip(axes, items):
            for i, c in enumerate(cos):
                p = np.array(profiles[c][key])
                if name == "flux" and key != "truth_flux":
                    p = p - np.array(profiles[c]["truth_flux"])
                ax.fill_betweenx(z, np.nanmin(p, 0), np.nanmax(p, 0), color=f"C{i}", alpha=0.25)
                ax.plot(np.nanmedian(p, 0), z, color=f"C{i}", label=c)
            if name in ("ti", "flux"):
                ax.axvline(0, color="k", lw=1)
            ax.set_title(title)
            ax.set_xlabel(xlabels[name], fontsize=8)
            ax.grid(alpha=0.3)
        axes[0].set_ylabel("height (m)")
        axes[0].legend(fontsize=8)
        fig.suptitle("median (line) and min-max band over the member tables, per co-spectrum")
        fig.tight_layout()
        fig.savefig(out / f"fig_profiles_{name}.png", dpi=110)
        plt.close(fig)


# --------------------------------------------------------------------------------------------

def run_study(size: str, n_members: int, cospectra: list[str], method: str, seed: int = 0):
    """Run the experiment for members 0 .. n_members-1 on the field of each co-spectrum.

    **Returns:** `(records, profiles, z, meta)`: one metrics dict per (co-spectrum, member),
    {co-spectrum: {profile name: [array per member]}}, the bin heights and the run's metadata.
    `seed` is the field's (`field.seed`): another realisation of the same target.
    """
    import jax

    jax.config.update("jax_enable_x64", True)
    from dropjax.integrate import simulate_ensemble

    t_start = time.perf_counter()
    n0 = simulate_ensemble._cache_size()
    records, profiles, timing, z = [], {}, {}, None
    for c in cospectra:
        base = (["experiment=paper"] if size == "paper" else []) + [
            f"field.method={method}", f"field.cospectrum={c}", f"field.seed={seed}"]
        if c == "kaimal" and size == "paper":
            base.append("field.psd_tol=0.01")  # docs/windfield.md: the full grid needs it
        t0 = time.perf_counter()
        ex = Experiment(base)
        z = ex.bins.centres
        print(f"[robustness] {c}: field in {ex.field_s:.1f} s", file=sys.stderr, flush=True)
        pt = ex.point()
        profiles[c] = {k: [] for k in PROFILES}
        for k in range(n_members):
            t1 = time.perf_counter()
            m, prof = ex.member(k)
            records.append(dict(cospectrum=c, member=k, **pt, **m))
            for key in PROFILES:
                profiles[c][key].append(np.asarray(prof[key], float))
            print(f"[robustness] {c} member {k}: {time.perf_counter() - t1:.1f} s "
                  f"(ti_bias find1 {m['ti_bias_alt_find1']:+.2f}, w reduction "
                  f"{m['w_reduction_pct']:.0f} %)", file=sys.stderr, flush=True)
        timing[c] = dict(total_s=round(time.perf_counter() - t0, 1), field_s=round(ex.field_s, 1),
                         integrate_s=round(ex.timing["integrate_s"], 1),
                         retrieve_s=round(ex.timing["retrieve_s"], 1),
                         first_call_s={k: round(v, 2)
                                       for k, v in ex.timing["first_call_s"].items()})
    meta = dict(size=size, method=method, field_seed=seed, n_members=n_members,
                cospectra=cospectra,
                n_drops=int(_cfg(["experiment=paper"] if size == "paper" else [])
                            .ensemble.n_drops),
                compiles=int(simulate_ensemble._cache_size() - n0),
                runs=len(records) * 4 + len(cospectra),
                wall_s=round(time.perf_counter() - t_start, 1), timing=timing)
    return records, profiles, z, meta


def write(out: Path, records, profiles, z, meta) -> dict:
    """Aggregate and write results.json, results.md, members.csv, profiles.npz, figures."""
    out.mkdir(parents=True, exist_ok=True)
    agg = aggregate(records)
    records = [derive(r) for r in records]
    (out / "results.json").write_text(json.dumps(dict(meta=meta, rows=agg, members=records),
                                                 indent=1, default=float))
    md = markdown(agg, meta)
    md += (f"\n{meta['runs']} integrations through {meta['compiles']} compiled integrators "
           f"(new jit cache entries of `simulate_ensemble`: one per motion model); wall "
           f"{meta['wall_s']:.0f} s.\n")
    (out / "results.md").write_text(md)
    keys = list(records[0])
    with open(out / "members.csv", "w") as f:
        f.write(",".join(keys) + "\n")
        f.writelines(",".join(str(r[k]) for k in keys) + "\n" for r in records)
    np.savez_compressed(out / "profiles.npz", height=z, **{
        f"{c}__{k}": np.array(v) for c, d in profiles.items() for k, v in d.items()})
    figures(records, profiles, z, out)
    return dict(meta=meta, rows=agg, markdown=md)


def load(out: Path):
    """`(records, profiles, z, meta)` of an earlier run's results.json and profiles.npz."""
    data = json.loads((out / "results.json").read_text())
    npz = np.load(out / "profiles.npz")
    profiles = {}
    for name in npz.files:
        if "__" in name:
            c, k = name.split("__", 1)
            profiles.setdefault(c, {})[k] = list(npz[name])
    return data["members"], profiles, npz["height"], data["meta"]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="robustness")
    ap.add_argument("--size", choices=("paper", "small"), default="paper")
    ap.add_argument("--members", type=int, default=None,
                    help="tables 0 .. N-1 of the ensemble (default 30 at paper size, 5 small)")
    ap.add_argument("--cospectra", default=",".join(COSPECTRA))
    ap.add_argument("--method", default="fast", help="field method (the README numbers: fast)")
    ap.add_argument("--field-seed", type=int, default=0,
                    help="field.seed (another realisation of the same field; default 0)")
    ap.add_argument("--reaggregate", action="store_true",
                    help="run nothing: re-aggregate --out's results.json and profiles.npz")
    args = ap.parse_args(argv)
    out = Path(args.out)
    unknown = [c for c in args.cospectra.split(",") if c and c not in COSPECTRA]
    if unknown:
        ap.error(f"--cospectra: unknown {unknown}; choose from {list(COSPECTRA)}")
    if args.members is not None and args.members < 1:
        ap.error(f"--members = {args.members}: must be >= 1")
    from dropjax.validate import ConfigError, check_writable

    try:  # before any work: a study that could not be saved is not run
        check_writable(out)
    except ConfigError as err:
        ap.error(str(err))
    if args.reaggregate:
        res = write(out, *load(out))
    else:
        n_members = args.members or (30 if args.size == "paper" else 5)
        cospectra = [c for c in args.cospectra.split(",") if c]
        res = write(out, *run_study(args.size, n_members, cospectra, args.method,
                                    args.field_seed))
    print(res["markdown"])
    return res


if __name__ == "__main__":
    main()
