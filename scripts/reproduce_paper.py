"""Regenerate the equivalents of Li & Miller (2013) Figs. 4-20 and their numbers.

    python scripts/reproduce_paper.py --out paper_figures            # full paper size
    python scripts/reproduce_paper.py --out /tmp/quick --size small  # a quick look (< 1 min)

Runs `dropjax-simulate`'s pipeline (the same code, through the Hydra compose API)
for: the alternative model with I1 (and the point model on the same releases),
I2 and I3, and the point model on its own; then draws every figure into --out
and writes `results.json` and `results.md` (the paper's Section 4 results beside
ours, with the ensemble size beside each number and, per row, whether the comparison needs the
full size: a `--size small` run, 50 drops on a 13.7 min field, cannot decide the rows scored
against the field's statistics). Figures 5-7 (coefficients at each tunnel speed) and 11 (a
sketch) have no equivalent: the tables we ship are speed independent (the paper found the
coefficients Reynolds-number independent above 10 m/s).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np


def _cfg(overrides):
    from dropjax.configs import compose

    return compose("simulate", overrides)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="paper_figures")
    ap.add_argument("--size", choices=("paper", "small"), default="paper")
    ap.add_argument("--method", default=None, help="field method (pod or fast); default: the config's")
    args = ap.parse_args(argv)
    import jax

    jax.config.update("jax_enable_x64", True)
    import xarray as xr

    from dropjax import aero, plots
    from dropjax.apps.simulate import run

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    base = ["experiment=paper"] if args.size == "paper" else []
    if args.method:
        base.append(f"field.method={args.method}")
    runs = {
        "alternative_I1": base + ["model=alternative", "inertia=I1", "compare_models=true"],
        "alternative_I2": base + ["model=alternative", "inertia=I2", "compare_models=false"],
        "alternative_I3": base + ["model=alternative", "inertia=I3", "compare_models=false"],
        "point": base + ["model=point", "compare_models=false"],
    }
    summaries = {}
    for name, ov in runs.items():
        print(f"[reproduce] {name}: {' '.join(ov)}", file=sys.stderr, flush=True)
        summaries[name] = run(_cfg(ov), out / "runs" / name)

    def prof(name):
        return xr.open_dataset(out / "runs" / name / "profiles.nc")

    tables = {f: aero.read_table_csv(aero.table_path(f)) for f in aero.FLOWS}
    plots.coefficients(tables, out / "fig04_08_coefficients.png")
    p_alt, p_pt = prof("alternative_I1"), prof("point")
    z = p_alt.height.values
    pa = {k: p_alt[k].values for k in p_alt.data_vars if p_alt[k].dims == ("height",)}
    pp = {k: p_pt[k].values for k in p_pt.data_vars if p_pt[k].dims == ("height",)}
    # Fig. 9: inertia, one drop and the ensemble statistics of the differences
    v1 = p_alt.vx_on_bins.values
    d_inertia = {}
    others = {}
    for case in ("I2", "I3"):
        v = prof(f"alternative_{case}").vx_on_bins.values
        d = v1 - v
        d_inertia[case] = {"max_abs_ms": float(np.nanmax(np.abs(d))),
                           "p95_abs_ms": float(np.nanpercentile(np.abs(d), 95)),
                           "frac_within_1.5": float(np.nanmean(np.abs(d[np.isfinite(d)]) <= 1.5))}
        others[f"I1 - {case}"] = v[0]
    plots.profile_differences(z, v1[0], others, out / "fig09_inertia_single_drop.png",
                              "sonde u velocity (m/s)", "one drop, I1 vs I2, I3")
    # Fig. 12: point vs alternative, one drop
    plots.profile_differences(z, p_pt.vx_on_bins.values[0], {"point - alternative": v1[0]},
                              out / "fig12_models_single_drop.png", "sonde u velocity (m/s)",
                              "one drop, point vs alternative model")
    plots.mean_and_ti(z, pp, out / "fig13_point_mean_ti.png", "point model")
    plots.mean_and_ti(z, pa, out / "fig14_alternative_mean_ti.png", "alternative model")
    r_alt = xr.open_dataset(out / "runs" / "alternative_I1" / "trajectories.nc")
    plots.accel_histogram(r_alt.az.values, out / "fig15_vertical_accel.png", "alternative model")
    plots.mean_and_ti(z, pa, out / "fig16_alternative_filtered_ti.png",
                      "alternative model, 5 s (60 m) spline filter", filtered=True)
    plots.vertical_errors(z, pa, ["conventional", "eq19"], out / "fig17_w_error.png")
    plots.flux_errors(z, pa, ["conventional", "eq19"], out / "fig18_flux.png")
    plots.vertical_errors(z, pa, ["conventional", "eq19_fd_const_cd", "eq19_const_cd", "eq19"],
                          out / "fig19_w_error_variants.png")
    plots.flux_errors(z, pa, ["conventional", "eq19_fd_const_cd", "eq19_const_cd", "eq19"],
                      out / "fig20_flux_variants.png")
    # Fig. 10 (and the field's spectra and coherence) for the field the runs used
    from hydra.utils import instantiate

    from dropjax.windfield import default_cache_dir
    from dropjax.windfield import plots as fplots

    c0 = _cfg(runs["alternative_I1"])
    fc = instantiate(c0.field, _convert_="all")
    cache = c0.cache_dir or default_cache_dir()
    fplots.profiles_figure(out / "fig10_field_profiles.png", cfg=fc, cache_dir=cache)
    fplots.spectra_figure(out / "fig10b_field_spectra.png", cfg=fc, cache_dir=cache)
    fplots.coherence_figure(out / "fig10c_field_coherence.png", cfg=fc, cache_dir=cache)
    sa, sp = summaries["alternative_I1"], summaries["point"]
    results = {"size": args.size, "inertia_difference": d_inertia, "summaries": summaries}
    (out / "results.json").write_text(json.dumps(results, indent=2, default=float))
    has = np.isfinite(pa["truth_ti"]) & (pa["count"] > 0)
    bias = {f"{tag}_{m}": float(100 * np.nanmean((p[f"ti_{m}"] - p["truth_ti"])[has]))
            for tag, p in (("alt", pa), ("point", pp)) for m in ("raw", "find1", "find1_filt")
            if f"ti_{m}" in p}
    n_drops = int(sa["n_drops"])
    minutes = fc.nt * fc.dt / 60.0
    md = results_table(rows(sa, sp, d_inertia, bias), n_drops, minutes, args.size)
    (out / "results.md").write_text(md)
    print(md)


def _triple(d, fmt="{:.2f}"):
    return " / ".join(fmt.format(d[m]) for m in ("raw", "find1", "find2"))


def rows(sa, sp, d_inertia, bias):
    """The results table: (result, paper, dropjax, needs the full size).

    `needs the full size` marks the comparisons whose numbers are scores against the field's
    own statistics: at the small size (50 drops) their sampling error is larger than the
    differences the paper reports, so a small run neither confirms nor contradicts them (the
    `vs sampled` numbers, against the true wind at the same samples, remove it). The others are
    per sample or per drop and need no large ensemble.
    """
    def vs(s, key, unit):
        return f"; vs sampled truth: {_triple(s[key])} {unit}"

    return [
        ("Fig. 9 inertia I1 vs I2/I3", "within +-1.5 m/s",
         f"max {max(d['max_abs_ms'] for d in d_inertia.values()):.2f} m/s; "
         f"{100 * min(d['frac_within_1.5'] for d in d_inertia.values()):.1f} % of samples "
         "within 1.5",
         False),
        ("Fig. 12 point vs alternative", "up to 4 m/s",
         f"max {sa.get('max_model_difference_ms', float('nan')):.2f} m/s, median of per-drop max "
         f"{sa.get('model_difference_median_of_drop_max_ms', float('nan')):.2f} m/s", False),
        ("Fig. 13 mean RMSE point raw/find1/find2", "find better than raw",
         _triple(sp["mean_rmse_ms"]) + " m/s" + vs(sp, "mean_rmse_vs_sampled_ms", "m/s"), True),
        ("Fig. 13 mean RMSE alternative raw/find1/find2", "find better than raw; find2-find1 < 0.1",
         _triple(sa["mean_rmse_ms"]) + " m/s" + vs(sa, "mean_rmse_vs_sampled_ms", "m/s"), True),
        ("Fig. 14 TI RMSE point raw/find1/find2", "find better than raw",
         _triple(sp["ti_rmse_pct"]) + " %" + vs(sp, "ti_rmse_vs_sampled_pct", "%"), True),
        ("Fig. 14 TI RMSE alternative raw/find1/find2", "find better than raw; find2-find1 < 0.5 %",
         _triple(sa["ti_rmse_pct"]) + " %" + vs(sa, "ti_rmse_vs_sampled_pct", "%"), True),
        ("TI bias (TI - true TI, mean over bins), alternative / point", "alternative: find "
         "overestimates TI; raw TI higher than with the point model",
         f"find1 {bias['alt_find1']:+.2f} / {bias['point_find1']:+.2f} points; "
         f"raw {bias['alt_raw']:+.2f} / {bias['point_raw']:+.2f}", True),
        ("Fig. 15 abs(z'') <= 2 m/s^2", "mostly",
         f"{100 * sa['vertical_accel_within_2_frac']:.1f} % of samples", False),
        ("Fig. 16 filtered TI alternative", "overestimation mostly removed",
         f"TI RMSE raw/find1/find2 {_triple(sa['ti_rmse_pct_filtered'])} %; find1 TI bias "
         f"{bias['alt_find1_filt']:+.2f} points (unfiltered {bias['alt_find1']:+.2f})", True),
        ("Fig. 17 w error, eq19 vs conventional", "about 70 % lower",
         f"{sa['w_mae_ms']['eq19']:.2f} vs {sa['w_mae_ms']['conventional']:.2f} m/s "
         f"({sa['w_error_reduction_eq19_pct']:.0f} % lower)", False),
        ("Fig. 18 flux RMSE conventional / eq19", "eq19 better",
         f"{sa['flux_rmse_m2s2']['conventional']:.3f} / {sa['flux_rmse_m2s2']['eq19']:.3f} m^2/s^2",
         True),
        ("Figs. 19-20 'true az' (CD 0.61) vs eq19 (CD(alpha))", "about 1.1 vs 0.3 m/s",
         f"{sa['w_mae_ms']['eq19_const_cd']:.2f} vs {sa['w_mae_ms']['eq19']:.2f} m/s "
         f"(fd z', z'' with CD 0.61: {sa['w_mae_ms']['eq19_fd_const_cd']:.2f})", False),
        ("Eq. 19 (CD(alpha)) with z', z'' from the 2 Hz heights, w RMS", "(not studied)",
         f"backward differences {sa['w_rmse_ms']['eq19_fd']:.2f}, spline "
         f"{sa['w_rmse_ms']['eq19_spline']:.2f} vs conventional "
         f"{sa['w_rmse_ms']['conventional_fd']:.2f} m/s (simulated z', z'': "
         f"{sa['w_rmse_ms']['eq19']:.2f})", False),
    ]


def results_table(table, n_drops, minutes, size) -> str:
    """`results.md`: the rows with the ensemble size beside each number, and a caveat for
    the comparisons a small run cannot decide."""
    head = [f"Li & Miller (2013) results beside dropjax's, `--size {size}`: {n_drops} drops on a "
            f"{minutes:.1f} min field (the paper: 1,000 drops, 109 min).", ""]
    if size != "paper":
        head += ["**A small run does not test the rows marked 'needs the full size'.** Their "
                 "numbers are scores against the field's own statistics; with "
                 f"{n_drops} drops their sampling error is larger than the differences the paper "
                 "reports (they can contradict it here and agree at full size). The 'vs sampled "
                 "truth' numbers remove that error. Run `--size paper` for those rows.", ""]
    lines = ["| result | paper | dropjax | ensemble | needs the full size |",
             "|---|---|---|---|---|"]
    for a, b, c, full in table:
        flag = "yes" if full else "no"
        if full and size != "paper":
            flag = "**yes: not decided here**"
        lines.append(f"| {a} | {b} | {c} | {n_drops} drops | {flag} |")
    return "\n".join(head + lines) + "\n"


if __name__ == "__main__":
    main()
