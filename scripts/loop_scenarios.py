"""Run the loop on every synthetic scenario of ``dropjax.loop.scenarios`` over several seeds
and write the table of what it found (the README's "Closed loop" table).

    python scripts/loop_scenarios.py --seeds 1 2 3 --out docs/loop_scenarios.md   # ~2 min
"""
from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from dropjax.loop import CriterionSettings, LoopSettings, run_loop
from dropjax.loop.scenarios import BLIND, SCENARIOS, recovered, write_scenario
from dropjax.output import atomic_write, write_json_atomic
from dropjax.validate import ConfigError, check_writable


def run(seeds, only=None, scenarios=SCENARIOS) -> list[dict]:
    rows = []
    settings = LoopSettings(criterion=CriterionSettings(folds=3))
    for name, sc in scenarios.items():
        if only and name not in only:
            continue
        for seed in seeds:
            with tempfile.TemporaryDirectory() as tmp:
                fit, hold = write_scenario(name, tmp, seed)
                t0 = time.perf_counter()
                res = run_loop(str(fit / "*QC.nc"), hold, settings, log=lambda *a: None)
            r = res.report
            added = r["effects_added"]
            final = r["final_effects"]
            rows.append({
                "scenario": name, "description": sc.description, "seed": seed,
                "expected": list(sc.expected), "added": added, "final": final,
                "removed": r["effects_removed"],
                "right": (set(sc.expected) <= set(final) <= set(sc.expected) | set(sc.allowed)
                          and not set(sc.forbidden) & set(final)),
                "rms_before_ms": r["rms_before_ms"], "rms_after_ms": r["rms_after_ms"],
                "rms_after_shared_only_ms": r["rms_after_shared_only_ms"],
                "laws": {t: {k: e[k] for k in ("cd_scale", "se_cd_scale", "beta", "se_beta")}
                         for t, e in res.drag_law.laws.items()},
                "recovered": recovered(name, res), "seconds": time.perf_counter() - t0,
                "alternatives": [(a["replace"], a["by"]) for a in r["alternatives"]],
                "predictive_check": r["predictive_check"].get("heldout"),
                "verdict": {k: r["verdict"].get(k) for k in ("model_adequate", "statement",
                                                              "split_leans_on_prior")},
                "scan_max_z": max((abs(x["z"]) for x in r["verdict"]["residual_scan"]),
                                  default=None)})
            print(f"{name:22s} seed {seed}: {final} (added {added}, removed "
                  f"{r['effects_removed']}; "
                  f"{'blind' if name in BLIND else 'right' if rows[-1]['right'] else 'WRONG'})"
                  f" held-out RMS {r['rms_before_ms']:.3f} -> {r['rms_after_ms']:.3f} m/s",
                  flush=True)
    return rows


def table(rows, seeds) -> str:
    lines = [(f"Synthetic batches (`dropjax.loop.scenarios`; 8 fitting + 4 held-out sondes per "
             f"type unless said, 6 + 3 per type when mixed, 12 + 4 for the pair), seeds "
             f"{', '.join(map(str, seeds))}; `python scripts/loop_scenarios.py`."), "",
             ("| batch (hidden) | final model (all seeds) | right | held-out RMS before -> "
             "after (shared only), m/s, median | drag law found (seed 1) |"),
             "|---|---|---|---|---|"]
    for name in SCENARIOS:
        rs = [r for r in rows if r["scenario"] == name]
        if not rs:
            continue
        found = sorted({", ".join(r["final"]) or "nothing" for r in rs})
        med = sorted(rs, key=lambda r: r["rms_after_ms"])[len(rs) // 2]
        law = "; ".join(f"{t}: cd_scale {e['cd_scale']:.3f} +- {e['se_cd_scale']:.3f}"
                        + (f", beta {e['beta']:.2f} +- {e['se_beta']:.2f}" if e["beta"] else "")
                        for t, e in rs[0]["laws"].items())
        rec = rs[0]["recovered"]
        if "w_max_abs_err_ms" in rec:
            law += "; w profile within " + ", ".join(
                f"{r['recovered']['w_max_abs_err_ms']:.2f}" for r in rs) + " m/s (seeds; "
            law += ", ".join(f"{r['recovered']['w_max_abs_err_all_sondes_ms']:.2f}"
                             for r in rs) + " where every sonde falls; truth inside +-2 "
            law += "stated SE in " + ", ".join(f"{r['recovered']['w_inside_2se_share']:.0%}"
                                              for r in rs) + " of the layers; within "
            law += ", ".join("-" if r["recovered"]["w_max_abs_err_tight_ms"] is None else
                             f"{r['recovered']['w_max_abs_err_tight_ms']:.2f}" for r in rs)
            law += " m/s where the stated 2 SE <= 0.2 m/s)"
            leans = sum(bool(r["verdict"].get("split_leans_on_prior")) for r in rs)
            law += f"; the verdict says the drag / w split leans on the prior: {leans}/{len(rs)}"
        if "law_z" in rec:
            law += "; cd_scale - truth in SEs " + ", ".join(
                f"{r['recovered']['law_z']:+.1f}" for r in rs)
        if rec.get("w_max_abs_ms") is not None:
            law += f"; largest |w| {rec['w_max_abs_ms']:.2f} m/s"
        if "q_sd" in rec:
            law += f"; q_s SD {rec['q_sd']:.3f} (true {rec['q_sd_true']})"
        lines.append(f"| {rs[0]['description']} | {' / '.join(found)} | "
                     f"{sum(r['right'] for r in rs)}/{len(rs)} | {med['rms_before_ms']:.3f} -> "
                     f"{med['rms_after_ms']:.3f} ({med['rms_after_shared_only_ms']:.3f}) | "
                     f"{law} |")
    return "\n".join(lines) + "\n"


def blind_table(rows) -> str:
    """What the loop says on batches with an effect none of its candidates has."""
    lines = ["## Effects no candidate has (what the loop says)", "",
             ("| batch (hidden) | seed | final model | alternatives named | held-out RMS "
              "before -> after | drag law | held-out band means inside 68 % / 95 % | "
              "verdict: adequate? (largest residual-scan z) |"),
             "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        law = "; ".join(f"{t}: cd_scale {e['cd_scale']:.3f}" + (f", beta {e['beta']:.2f}"
                                                               if e["beta"] else "")
                        for t, e in r["laws"].items())
        pc = r["predictive_check"] or {}
        cov = (f"{pc['share_inside_68']:.0%} / {pc['share_inside_95']:.0%}"
               if pc.get("share_inside_68") is not None else "-")
        alts = ", ".join(f"{a} or {b}" for a, b in r["alternatives"]) or "-"
        lines.append(f"| {r['description']} | {r['seed']} | {', '.join(r['final']) or 'nothing'}"
                     f" | {alts} | {r['rms_before_ms']:.3f} -> {r['rms_after_ms']:.3f} | {law} |"
                     f" {cov} | {r['verdict']['model_adequate']} ({r['scan_max_z'] or 0:.1f})"
                     " |")
    return "\n".join(lines) + "\n"


def seed_summary(rows, seeds) -> str:
    """Over many seeds, per scenario with a truth to score: the law's error in its stated SEs
    (mean, SD, share within 2), the w layers' coverage of the truth (+-2 stated SE), the mean
    w error over the column, the largest w error where 2 SE <= 0.2 m/s, and how often the
    verdict said the split leans on the prior."""
    lines = [f"Seeds {seeds[0]}-{seeds[-1]} ({len(seeds)}); `python scripts/loop_scenarios.py "
             f"--summary --seeds ...`.", "",
             "| batch (hidden) | right | cd_scale - truth, SEs: mean +- SD (within 2) | w "
             "layers: truth inside +-2 SE | w mean error, m/s | largest w error where 2 SE <= "
             "0.2 m/s: median (max) | split leans on the prior |", "|---|---|---|---|---|---|---|"]
    for name in SCENARIOS:
        rs = [r for r in rows if r["scenario"] == name]
        if not rs:
            continue
        rec = [r["recovered"] for r in rs]
        z = np.array([x.get("law_z", np.nan) for x in rec], float)
        cells = [f"{np.nanmean(z):+.2f} +- {np.nanstd(z):.2f} ({np.mean(np.abs(z) < 2):.0%})"
                 if np.isfinite(z).any() else "-"]
        if "w_inside_2se_share" in rec[0]:
            tight = np.array([x["w_max_abs_err_tight_ms"] or np.nan for x in rec], float)
            me = np.array([x["w_mean_err_ms"] for x in rec])
            cells += [f"{np.mean([x['w_inside_2se_share'] for x in rec]):.0%}",
                      f"{me.mean():+.3f} +- {me.std():.3f}",
                      f"{np.nanmedian(tight):.2f} ({np.nanmax(tight):.2f})",
                      f"{sum(bool(r['verdict'].get('split_leans_on_prior')) for r in rs)}/"
                      f"{len(rs)}"]
        else:
            cells += ["-"] * 4
        lines.append(f"| {rs[0]['description']} | {sum(r['right'] for r in rs)}/{len(rs)} | "
                     + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    ap.add_argument("--out", type=Path, default=Path("docs/loop_scenarios.md"))
    ap.add_argument("--only", nargs="+", choices=sorted(SCENARIOS), default=None,
                    help="run only these scenarios (the table then lists only them)")
    ap.add_argument("--summary", action="store_true",
                    help="write the many-seed summary (law z, w coverage) instead of the table")
    a = ap.parse_args(argv)
    try:  # before any work: the table could not be saved
        check_writable(a.out.parent)
    except ConfigError as err:
        ap.error(str(err))
    rows = run(a.seeds, a.only)
    if a.summary:
        md = "# The loop over many seeds: its errors against its stated SEs\n\n"
        md += seed_summary(rows, a.seeds)
        atomic_write(a.out, lambda tmp: Path(tmp).write_text(md))
        write_json_atomic(rows, a.out.with_suffix(".json"))
        print(md)
        return 0 if all(r["right"] for r in rows) else 1
    md = "# The loop on synthetic batches with known effects\n\n" + table(rows, a.seeds)
    blind = run(a.seeds, a.only, BLIND) if not a.only else []
    if blind:
        md += "\n" + blind_table(blind) 
    atomic_write(a.out, lambda tmp: Path(tmp).write_text(md))
    write_json_atomic(rows + blind, a.out.with_suffix(".json"))
    print(md)
    return 0 if all(r["right"] for r in rows) else 1  # the blind batches have no right answer


if __name__ == "__main__":
    raise SystemExit(main())
