"""Aggregate a `dropjax-simulate -m ...` sweep into one comparison: table, legend, figures.

The library part of `dropjax.apps.aggregate` (the Hydra callback `AggregateSweep`, configured
in `configs/simulate.yaml`, calls `aggregate` at the end of a multirun), or by hand:

    python -m dropjax.apps.aggregate multirun/DATE/TIME

It reads each run's `summary.json`, `.hydra/overrides.yaml` and `profiles.nc` and writes into
the sweep folder:

- `comparison.json`: every score of every run, and what was swept.
- `comparison.md`: a title, what was swept and what was fixed, the scores side by side
  (against the field's truth, and against the true wind at the samples, which removes the
  ensemble's sampling error), each run against the first, and a legend of every column.
- `sweep_<key>.png` for each numeric swept setting (`inertia=I1,I2,I3` counts as numeric: its
  inertia in kg m2): every score against the swept value, one line per value of the other
  swept settings.

"Against the first" compares, drop by drop (the same release times), two profiles at the bin
heights: the sonde's own eastward velocity x' (the paper's Figs. 9 and 12: how the sonde
responds to an inertia or a model) and the eastward wind retrieved from it (how much that
matters for the wind the sonde reports).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

__all__ = ["LEGEND", "MD_COLUMNS", "SCORE_COLUMNS", "SCORE_GROUPS", "aggregate",
           "comparison_markdown", "inertia_label", "sweep_figures"]

#: The score columns of comparison.md (comparison.json has every score).
SCORE_COLUMNS = ("mean_rmse_ms.raw", "mean_rmse_ms.find1", "mean_rmse_vs_sampled_ms.raw",
                 "mean_rmse_vs_sampled_ms.find1", "ti_rmse_pct.raw", "ti_rmse_pct.find1",
                 "ti_rmse_vs_sampled_pct.raw", "ti_rmse_vs_sampled_pct.find1",
                 "w_rmse_ms.conventional", "w_rmse_ms.eq19", "flux_rmse_m2s2.conventional",
                 "flux_rmse_m2s2.eq19")
#: The columns of comparison.md before the scores.
MD_COLUMNS = ("overrides", "model", "inertia", "n_drops") + SCORE_COLUMNS
#: The score groups of summary.json read into the rows.
SCORE_GROUPS = ("mean_rmse_ms", "mean_rmse_vs_sampled_ms", "ti_rmse_pct",
                "ti_rmse_vs_sampled_pct", "w_rmse_ms", "w_mae_ms", "flux_rmse_m2s2")

LEGEND = {
    "overrides": "the run's command-line overrides (.hydra/overrides.yaml)",
    "inertia": "the pitch inertia the run flew: its case and value in kg m2; '-' for the point "
               "model (no pitch); a case recomputed for a sonde mass other than the paper's "
               "says so",
    "mean_rmse_ms": "RMS over the height bins of the composited mean u of retrieval <m> minus "
                    "the field's own mean (the truth): retrieval error plus the sampling error "
                    "of a finite ensemble (dominant for small ensembles)",
    "mean_rmse_vs_sampled_ms": "the same against the true wind at the sonde samples, "
                               "composited alike: the retrieval error alone, without the "
                               "ensemble's sampling error",
    "ti_rmse_pct": "RMS over the bins of the composited turbulence intensity minus the "
                   "field's, percent points",
    "ti_rmse_vs_sampled_pct": "the same against the true wind at the samples (no sampling "
                              "error)",
    "w_rmse_ms": "per bin the rms of (w retrieved - w true) over the samples, then the RMS "
                 "over bins; conventional = constant-CD fall speed, eq19 = Li & Miller Eq. 19",
    "flux_rmse_m2s2": "RMS over the bins of the composited <u'w'> minus the field's",
    "vs_first.sonde_vx": "the sonde's own eastward velocity x' (not a wind) at the bin "
                         "heights, this run minus the first run, drop by drop (same release "
                         "times): the paper's Figs. 9 and 12 over the whole ensemble",
    "vs_first.u": "the same for the eastward wind retrieved by the run's retrieval "
                  "(profiles.nc u_on_bins): what the change does to the reported wind",
    "max_abs_diff_ms": "the largest |difference| of any drop at any height",
    "median_drop_max_ms": "the median over drops of each drop's largest |difference|",
    "p95_drop_max_ms": "the 95th percentile over drops of each drop's largest |difference|",
    "frac_within": "the fraction of all (drop, height) differences within the bound (m/s)",
}


def _overrides(run_dir: Path) -> list[str]:
    ov = run_dir / ".hydra" / "overrides.yaml"
    if ov.exists():
        import yaml

        return [str(i) for i in (yaml.safe_load(ov.read_text()) or [])]
    return []


def _number(text):
    try:
        x = float(text)
    except (TypeError, ValueError):
        return None
    return x if math.isfinite(x) else None


def _pitches(model) -> bool:
    """Whether the run's model (its name in summary.json) flies a pitch, so an inertia;
    a name this code does not know counts as pitching (its inertia is shown)."""
    from dropjax.models import get_model

    try:
        return get_model(str(model)).pitches
    except ValueError:
        return True


def inertia_label(s: dict) -> str:
    """The inertia a run flew, as comparison.md shows it: '-' for the point model, the case
    and value, 'inertia.value' for a set value, and the mass when the case was recomputed for
    a sonde heavier or lighter than the paper's."""
    from dropjax import constants as C

    if not _pitches(s.get("model")):
        return f"- ({s.get('model')} model)"
    case, val = s.get("inertia"), s.get("inertia_kg_m2")
    if not isinstance(val, (int, float)):
        return str(case)
    if case == "custom":
        return f"{val:.4g} kg m2 (inertia.value)"
    try:
        paper = C.inertia(str(case))
    except ValueError:
        return f"{case}: {val:.4g} kg m2"
    if math.isclose(val, paper, rel_tol=1e-9):
        return f"{case}: {val:.4g} kg m2"
    mass = s.get("mass_kg")
    with_mass = f", m = {mass:g} kg" if isinstance(mass, (int, float)) else ""
    return f"{val:.4g} kg m2 ({case} recomputed{with_mass})"


def _per_drop(d: np.ndarray, within_ms: float) -> dict:
    per_drop = np.nanmax(d, axis=1)
    fin = d[np.isfinite(d)]
    return {"max_abs_diff_ms": float(np.nanmax(per_drop)),
            "median_drop_max_ms": float(np.nanmedian(per_drop)),
            "p95_drop_max_ms": float(np.nanpercentile(per_drop, 95)),
            f"frac_within_{within_ms}": float(np.mean(fin <= within_ms)) if fin.size else None}


def _read_profiles(path: Path) -> dict:
    import xarray as xr

    out = {}
    if path.exists():
        with xr.open_dataset(path) as ds:
            for k in ("vx_on_bins", "u_on_bins"):
                if k in ds:
                    out[k] = ds[k].values
            out["retrieval"] = str(ds.attrs.get("retrieval", ""))
    return out


def _swept(runs_overrides: list[list[str]]) -> tuple[dict, dict]:
    """({key: [value per run]} of the settings that differ between runs, {key: value} of
    those the same in all)."""
    maps = [dict(o.split("=", 1) for o in ov if "=" in o) for ov in runs_overrides]
    keys = list(dict.fromkeys(k for m in maps for k in m))
    swept, fixed = {}, {}
    for k in keys:
        vals = [m.get(k) for m in maps]
        (swept if len(set(vals)) > 1 else fixed)[k] = vals if len(set(vals)) > 1 else vals[0]
    return swept, fixed


def aggregate(sweep_dir: str | Path, within_ms: float = 1.5, figures: bool = True) -> dict:
    """Build and write the comparison of the runs under `sweep_dir` (see the module
    docstring); returns what comparison.json holds."""
    from dropjax.output import atomic_write, write_json_atomic

    sweep_dir = Path(sweep_dir)
    runs = sorted((p.parent for p in sweep_dir.glob("*/summary.json")),
                  key=lambda p: (0, int(p.name)) if p.name.isdigit() else (1, p.name))
    if not runs:
        raise FileNotFoundError(f"{sweep_dir}: no run folder with a summary.json")
    overrides = [_overrides(r) for r in runs]
    swept, fixed = _swept(overrides)
    rows, base = [], None
    for run, ov in zip(runs, overrides, strict=True):
        s = json.loads((run / "summary.json").read_text())
        row = {"run": run.name, "overrides": " ".join(ov) or run.name, "model": s.get("model"),
               "inertia": inertia_label(s), "inertia_kg_m2": s.get("inertia_kg_m2"),
               "mass_kg": s.get("mass_kg"), "n_drops": s.get("n_drops"),
               "swept": {k: v[len(rows)] for k, v in swept.items()}}
        for key in SCORE_GROUPS:
            for k, v in (s.get(key) or {}).items():
                row[f"{key}.{k}"] = v
        prof = _read_profiles(run / "profiles.nc")
        if "vx_on_bins" in prof:
            if base is None:
                base = prof
            elif prof["vx_on_bins"].shape == base["vx_on_bins"].shape:
                d = np.abs(prof["vx_on_bins"] - base["vx_on_bins"])
                row.update({f"vs_first.sonde_vx.{k}": v
                            for k, v in _per_drop(d, within_ms).items()})
                if "u_on_bins" in prof and "u_on_bins" in base and \
                        prof["retrieval"] == base["retrieval"]:
                    d = np.abs(prof["u_on_bins"] - base["u_on_bins"])
                    row.update({f"vs_first.u_{prof['retrieval']}.{k}": v
                                for k, v in _per_drop(d, within_ms).items()})
        rows.append(row)
    out = {"sweep_dir": str(sweep_dir), "swept": swept, "fixed": fixed, "runs": rows,
           "figures": []}
    if figures:
        out["figures"] = sweep_figures(sweep_dir, rows, swept)
    write_json_atomic(out, sweep_dir / "comparison.json")
    text = comparison_markdown(out, within_ms)
    atomic_write(sweep_dir / "comparison.md", lambda tmp: Path(tmp).write_text(text))
    return out


def comparison_markdown(out: dict, within_ms: float = 1.5) -> str:
    """comparison.md: title, what was swept, the table, the legend, the figures."""
    rows = out["runs"]
    keys = [k for k in MD_COLUMNS if any(k in r for r in rows)]
    vs = sorted({k for r in rows for k in r if k.startswith("vs_first.")},
                key=lambda k: (not k.startswith("vs_first.sonde_vx"), k))
    fmt = lambda v: f"{v:.3g}" if isinstance(v, float) else ("" if v is None else str(v))  # noqa: E731
    swept = ", ".join(f"`{k}` ({', '.join(str(x) for x in dict.fromkeys(v))})"
                      for k, v in out["swept"].items()) or "none (no override differs between runs)"
    fixed = ", ".join(f"`{k}={v}`" for k, v in out["fixed"].items()) or "none"
    lines = [f"# Sweep comparison: {len(rows)} runs of dropjax-simulate", "",
             f"Folder `{out['sweep_dir']}`. Swept: {swept}. Fixed overrides: {fixed}.", "",
             "## Scores", "",
             ("Lower is better. `vs_sampled` columns remove the ensemble's sampling error "
              "(legend below)."), "",
             "| " + " | ".join(["run"] + keys) + " |", "|" + "---|" * (len(keys) + 1)]
    lines += ["| " + " | ".join([r["run"]] + [fmt(r.get(k)) for k in keys]) + " |"
              for r in rows]
    if vs:
        lines += ["", "## Each run against the first (run " + rows[0]["run"] + ")", "",
                  ("Drop by drop at the bin heights, m/s: `sonde_vx` is the sonde's own "
                   "velocity (not a wind), `u_<method>` the wind retrieved from it."), "",
                  "| " + " | ".join(["run"] + [k.removeprefix("vs_first.") for k in vs])
                  + " |", "|" + "---|" * (len(vs) + 1)]
        lines += ["| " + " | ".join([r["run"]] + [fmt(r.get(k)) for k in vs]) + " |"
                  for r in rows[1:]]
    lines += ["", "## Legend", ""]
    used = {k.split(".")[0] for k in keys if "." in k}
    for k, text in LEGEND.items():
        if k in used or k in ("overrides", "inertia") or (
                vs and k.startswith(("vs_first", "max_abs", "median_drop", "p95", "frac"))):
            name = f"{k}_{within_ms}" if k == "frac_within" else k
            lines.append(f"- `{name}`: {text}")
    lines.append("- `<group>.<m>`: the score of retrieval or vertical variant <m> "
                 "(raw, find1; conventional, eq19); comparison.json has all of them")
    if out["figures"]:
        lines += ["", "## Figures", ""] + [f"![{f}]({f})" for f in out["figures"]]
    return "\n".join(lines) + "\n"


def _x_values(key: str, vals: list, rows: list[dict]):
    """The numeric x of a swept setting per run (the inertia in kg m2 for `inertia=...`),
    or None when the setting is not numeric."""
    if key == "inertia":
        x = [r.get("inertia_kg_m2") for r in rows]
        ok = all(isinstance(v, (int, float)) for v in x) and all(
            _pitches(r.get("model")) for r in rows)
        return (x, "inertia (kg m2)") if ok else None
    x = [_number(v) for v in vals]
    return (x, key) if all(v is not None for v in x) else None


def sweep_figures(sweep_dir: Path, rows: list[dict], swept: dict) -> list[str]:
    """`sweep_<key>.png` for each numeric swept setting: every score of SCORE_COLUMNS that
    the runs have, against the setting, one line per value of the other swept settings.
    Returns the file names written."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from dropjax.output import save_figure

    scores = [k for k in SCORE_COLUMNS if all(isinstance(r.get(k), (int, float)) for r in rows)]
    files = []
    for key, vals in swept.items():
        xs = _x_values(key, vals, rows)
        if xs is None or not scores or len(set(xs[0])) < 2:
            continue
        x, xlabel = xs
        others = [k for k in swept if k != key]
        groups: dict[tuple, list[int]] = {}
        for i in range(len(rows)):
            groups.setdefault(tuple(swept[k][i] for k in others), []).append(i)
        ncol = 4
        nrow = math.ceil(len(scores) / ncol)
        fig, axes = plt.subplots(nrow, ncol, figsize=(3.2 * ncol, 2.6 * nrow), squeeze=False)
        for ax, score in zip(axes.ravel(), scores, strict=False):
            for g, idx in groups.items():
                idx = sorted(idx, key=lambda i: x[i])
                label = ", ".join(f"{k}={v}" for k, v in zip(others, g, strict=True)) or None
                ax.plot([x[i] for i in idx], [rows[i][score] for i in idx], "o-", ms=3,
                        label=label)
            ax.set_ylim(bottom=0)  # every score is an error >= 0: differences in proportion
            ticks = sorted(set(x))
            ax.set_xticks(ticks, [f"{v:g}" for v in ticks], rotation=30 if len(ticks) > 4 else 0)
            ax.set_title(score, fontsize=8)
            ax.set_xlabel(xlabel, fontsize=8)
            ax.tick_params(labelsize=7)
            ax.grid(alpha=0.3)
        for ax in axes.ravel()[len(scores):]:
            ax.set_visible(False)
        handles, labels = axes.ravel()[0].get_legend_handles_labels()
        if labels:
            fig.legend(handles, labels, loc="lower center", ncol=min(4, len(labels)),
                       fontsize=8, frameon=False)
        n = rows[0].get("n_drops")
        fig.suptitle(f"dropjax sweep: scores against {xlabel} ({n} drops per run; "
                     "vs_sampled = without the ensemble's sampling error)", fontsize=9)
        fig.tight_layout(rect=(0, 0.06 if labels else 0, 1, 0.95))
        name = f"sweep_{key.replace('/', '_')}.png"
        save_figure(fig, sweep_dir / name)
        files.append(name)
    return files


