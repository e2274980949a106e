"""Run the loop on every synthetic scenario of ``dropjax.loop.scenarios`` over several seeds
and write the table of what it found (the README's "Closed loop" table).

    python scripts/loop_scenarios.py --seeds 1 2 3 --out docs/loop_scenarios.md   # ~2 min
"""
from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from dropjax.loop import CriterionSettings, LoopSettings, run_loop
from dropjax.loop.scenarios import SCENARIOS, recovered, write_scenario
from dropjax.output import atomic_write, write_json_atomic
from dropjax.validate import ConfigError, check_writable


def run(seeds) -> list[dict]:
    rows = []
    settings = LoopSettings(criterion=CriterionSettings(folds=3))
    for name, sc in SCENARIOS.items():
        for seed in seeds:
            with tempfile.TemporaryDirectory() as tmp:
                fit, hold = write_scenario(name, tmp, seed)
                t0 = time.perf_counter()
                res = run_loop(str(fit / "*QC.nc"), hold, settings, log=lambda *a: None)
            r = res.report
            added = r["effects_added"]
            rows.append({
                "scenario": name, "description": sc.description, "seed": seed,
                "expected": list(sc.expected), "added": added,
                "right": set(added) == set(sc.expected) and not set(sc.forbidden) & set(added),
                "rms_before_ms": r["rms_before_ms"], "rms_after_ms": r["rms_after_ms"],
                "rms_after_shared_only_ms": r["rms_after_shared_only_ms"],
                "laws": {t: {k: e[k] for k in ("cd_scale", "se_cd_scale", "beta", "se_beta")}
                         for t, e in res.drag_law.laws.items()},
                "recovered": recovered(name, res), "seconds": time.perf_counter() - t0})
            print(f"{name:22s} seed {seed}: {added} ({'right' if rows[-1]['right'] else 'WRONG'})"
                  f" held-out RMS {r['rms_before_ms']:.3f} -> {r['rms_after_ms']:.3f} m/s",
                  flush=True)
    return rows


def table(rows, seeds) -> str:
    lines = [(f"Synthetic batches (`dropjax.loop.scenarios`; 8 fitting + 4 held-out sondes per "
             f"type unless said, 6 + 3 per type when mixed, 12 + 4 for the pair), seeds "
             f"{', '.join(map(str, seeds))}; `python scripts/loop_scenarios.py`."), "",
             ("| batch (hidden) | the loop added (all seeds) | right | held-out RMS before -> "
             "after (shared only), m/s, median | drag law found (seed 1) |"),
             "|---|---|---|---|---|"]
    for name in SCENARIOS:
        rs = [r for r in rows if r["scenario"] == name]
        found = sorted({", ".join(r["added"]) or "nothing" for r in rs})
        med = sorted(rs, key=lambda r: r["rms_after_ms"])[len(rs) // 2]
        law = "; ".join(f"{t}: cd_scale {e['cd_scale']:.3f} +- {e['se_cd_scale']:.3f}"
                        + (f", beta {e['beta']:.2f} +- {e['se_beta']:.2f}" if e["beta"] else "")
                        for t, e in rs[0]["laws"].items())
        rec = rs[0]["recovered"]
        if "w_max_abs_err_ms" in rec:
            law += "; w profile within " + ", ".join(
                f"{r['recovered']['w_max_abs_err_ms']:.2f}" for r in rs) + " m/s (seeds)"
        if "q_sd" in rec:
            law += f"; q_s SD {rec['q_sd']:.3f} (true {rec['q_sd_true']})"
        lines.append(f"| {rs[0]['description']} | {' / '.join(found)} | "
                     f"{sum(r['right'] for r in rs)}/{len(rs)} | {med['rms_before_ms']:.3f} -> "
                     f"{med['rms_after_ms']:.3f} ({med['rms_after_shared_only_ms']:.3f}) | "
                     f"{law} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    ap.add_argument("--out", type=Path, default=Path("docs/loop_scenarios.md"))
    a = ap.parse_args(argv)
    try:  # before any work: the table could not be saved
        check_writable(a.out.parent)
    except ConfigError as err:
        ap.error(str(err))
    rows = run(a.seeds)
    md = "# The loop on synthetic batches with known effects\n\n" + table(rows, a.seeds)
    atomic_write(a.out, lambda tmp: Path(tmp).write_text(md))
    write_json_atomic(rows, a.out.with_suffix(".json"))
    print(md)
    return 0 if all(r["right"] for r in rows) else 1


if __name__ == "__main__":
    raise SystemExit(main())
