"""Regenerate the equivalents of Li & Miller (2013) Figs. 4-20 and their numbers.

    python scripts/reproduce_paper.py --out paper_figures            # full paper size
    python scripts/reproduce_paper.py --out /tmp/quick --size small  # a quick look

Runs `dropjax-simulate`'s pipeline (the same code, through the Hydra compose API)
for: the alternative model with I1 (and the point model on the same releases),
I2 and I3, and the point model on its own; then draws every figure into --out
and writes `results.json` and `results.md` (the paper's Section 4 results beside
ours). Figures 5-7 (coefficients at each tunnel speed) and 11 (a sketch) have no
equivalent: the tables we ship are speed independent (the paper found the
coefficients Reynolds-number independent above 10 m/s).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np


def _cfg(overrides):
    from hydra import compose, initialize_config_module

    with initialize_config_module(config_module="dropjax.configs", version_base="1.3"):
        return compose(config_name="simulate", overrides=overrides)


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
    rows = [
        ("Fig. 9 inertia I1 vs I2/I3", "within +-1.5 m/s",
         f"max {max(d['max_abs_ms'] for d in d_inertia.values()):.2f} m/s; "
         f"{100 * min(d['frac_within_1.5'] for d in d_inertia.values()):.1f} % of samples within 1.5"),
        ("Fig. 12 point vs alternative", "up to 4 m/s", f"max {sa.get('max_model_difference_ms', float('nan')):.2f} m/s, "
         f"median of per-drop max {sa.get('model_difference_median_of_drop_max_ms', float('nan')):.2f} m/s"),
        ("Fig. 13 mean RMSE point raw/find1/find2", "find better than raw",
         " / ".join(f"{sp['mean_rmse_ms'][m]:.2f}" for m in ("raw", "find1", "find2")) + " m/s"),
        ("Fig. 13 mean RMSE alternative raw/find1/find2", "find better than raw; find2-find1 < 0.1",
         " / ".join(f"{sa['mean_rmse_ms'][m]:.2f}" for m in ("raw", "find1", "find2")) + " m/s"),
        ("Fig. 14 TI RMSE point raw/find1/find2", "find better than raw",
         " / ".join(f"{sp['ti_rmse_pct'][m]:.2f}" for m in ("raw", "find1", "find2")) + " %"),
        ("Fig. 14 TI RMSE alternative raw/find1/find2", "find overestimates TI",
         " / ".join(f"{sa['ti_rmse_pct'][m]:.2f}" for m in ("raw", "find1", "find2")) + " %"),
        ("Fig. 15 abs(z'') <= 2 m/s^2", "mostly", f"{100 * sa['vertical_accel_within_2_frac']:.1f} % of samples"),
        ("Fig. 16 filtered TI RMSE alternative raw/find1/find2", "overestimation mostly removed",
         " / ".join(f"{sa['ti_rmse_pct_filtered'][m]:.2f}" for m in ("raw", "find1", "find2")) + " %"),
        ("Fig. 17 w error, eq19 vs conventional", "about 70 % lower",
         f"{sa['w_mae_ms']['eq19']:.2f} vs {sa['w_mae_ms']['conventional']:.2f} m/s "
         f"({sa['w_error_reduction_eq19_pct']:.0f} % lower)"),
        ("Fig. 18 flux RMSE conventional / eq19", "eq19 better",
         f"{sa['flux_rmse_m2s2']['conventional']:.3f} / {sa['flux_rmse_m2s2']['eq19']:.3f} m^2/s^2"),
        ("Figs. 19-20 'true az' (CD 0.61) vs eq19 (CD(alpha))", "about 1.1 vs 0.3 m/s",
         f"{sa['w_mae_ms']['eq19_const_cd']:.2f} vs {sa['w_mae_ms']['eq19']:.2f} m/s "
         f"(fd z', z'' with CD 0.61: {sa['w_mae_ms']['eq19_fd_const_cd']:.2f})"),
    ]
    md = ["| result | paper | dropjax |", "|---|---|---|"] + [f"| {a} | {b} | {c} |" for a, b, c in rows]
    (out / "results.md").write_text("\n".join(md) + "\n")
    print("\n".join(md))


if __name__ == "__main__":
    main()
