"""The loop's stated uncertainty against posterior sampling (issue 22): the final model of a
batch written as a hierarchical model and sampled with NUTS (``dropjax.loop.posterior``; needs
``pip install -e .[posterior]``), beside the loop's values and sonde-clustered SEs.

    python scripts/loop_posterior.py --json docs/loop_posterior.json          # ~15 min
    python scripts/loop_posterior.py --only reynolds_plus_w --warmup 300 --samples 500

Batches: synthetic scenarios of ``dropjax.loop.scenarios`` (seed 1) and the README's real
command (HALO 2024 fitted, both sonde types, 2020 held out).
"""
from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REAL = "../shared/data/real/pydropsonde_example"
BATCHES = ("reynolds_plus_w", "heavier_plus_scatter", "flight_offset", "real_halo2024")


def _loop(name: str, tmp: str, sampling: dict):
    """The loop on batch ``name`` with its final model sampled (``posterior.*`` settings)."""
    import dataclasses

    from dropjax.loop import CriterionSettings, LoopSettings, run_loop
    from dropjax.loop.scenarios import write_scenario

    if name == "real_halo2024":   # the README's command: the app's default settings
        from importlib.resources import files

        from omegaconf import OmegaConf

        from dropjax.loop.settings import settings_from_config

        cfg = OmegaConf.load(files("dropjax.configs") / "loop.yaml")
        cfg.pop("hydra", None)   # the run folder's ${now:...} needs Hydra; not used here
        cfg.data = f"{REAL}/HALO/2024*/Level_1/*QC.nc"
        cfg.holdout = [f"{REAL}/HALO/2020*/Level_1/*QC.nc", f"{REAL}/P3/2020*/Level_1/*QC.nc"]
        st = dataclasses.replace(settings_from_config(cfg), **sampling)
        return run_loop(cfg.data, list(cfg.holdout), st, log=lambda *a: None)
    fit, hold = write_scenario(name, tmp, 1)
    st = LoopSettings(criterion=CriterionSettings(folds=3), **sampling)
    return run_loop(str(fit / "*QC.nc"), hold, st, log=lambda *a: None)


def run_one(name: str, warmup: int, samples: int, chains: int) -> dict:
    """The loop's own comparison (``report['posterior']``, ``run._sampled``) for one batch."""
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        res = _loop(name, tmp, {"posterior_samples": samples, "posterior_warmup": warmup,
                                "posterior_chains": chains})
        t_all = time.perf_counter() - t0
    out = dict(res.report["posterior"])
    out.update(batch=name, final_effects=res.report["final_effects"],
               loop_s=round(t_all - out["seconds"], 1), nuts_s=round(out["seconds"], 1))
    return out


def table(results) -> str:
    lines = [("| batch | quantity | loop +- SE | posterior mean +- SD | (loop - mean) / SD | "
              "SE / SD |"), "|---|---|---|---|---|---|"]

    def f(x, fmt=".3f"):
        return "-" if x is None else format(x, fmt)

    for r in results:
        for p in r["parameters"]:
            lines.append(f"| {r['batch']} | {p['quantity']} | {f(p['loop'])} +- "
                         f"{f(p['loop_se'])} | {f(p['posterior_mean'])} +- "
                         f"{f(p['posterior_sd'])} | {f(p['z'], '+.2f')} | "
                         f"{f(p['se_ratio'], '.2f')} |")
        w = [x for x in r["w"] if x["se_ratio"] is not None]
        if w:
            zs = np.array([abs(x["z"]) for x in w])
            ratios = np.array([x["se_ratio"] for x in w])
            lines.append(f"| {r['batch']} | w, {len(w)} layers | | | max {zs.max():.2f} | "
                         f"median {np.median(ratios):.2f} ({ratios.min():.2f}-"
                         f"{ratios.max():.2f}) |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", type=Path, default=None, help="write the comparison here")
    ap.add_argument("--only", nargs="+", choices=BATCHES, default=list(BATCHES))
    ap.add_argument("--warmup", type=int, default=500)
    ap.add_argument("--samples", type=int, default=1000)
    ap.add_argument("--chains", type=int, default=2)
    a = ap.parse_args(argv)
    import jax

    from dropjax.output import write_json_atomic
    from dropjax.validate import ConfigError, check_writable

    try:
        import numpyro  # noqa: F401
    except ImportError:
        ap.error("numpyro is not installed: pip install -e '.[posterior]'")
    from dropjax.loop import LoopSettings

    if a.samples < 1:
        ap.error(f"--samples {a.samples}: at least 1 draw (the loop without sampling is "
                 "dropjax-loop)")
    bad = LoopSettings(posterior_samples=a.samples, posterior_warmup=a.warmup,
                       posterior_chains=a.chains).problems()
    if bad:
        ap.error("; ".join(bad))
    if a.json is not None:
        try:
            check_writable(a.json.parent)
        except ConfigError as err:
            ap.error(str(err))
    jax.config.update("jax_enable_x64", True)
    results = []
    for name in a.only:
        print(f"{name}: loop, then NUTS ({a.chains} x {a.warmup} + {a.samples}) ...",
              flush=True)
        results.append(run_one(name, a.warmup, a.samples, a.chains))
        d = results[-1]["diagnostics"]
        print(f"  {results[-1]['final_effects']}: loop {results[-1]['loop_s']} s, NUTS "
              f"{results[-1]['nuts_s']} s, max R-hat {d['max_r_hat']:.3f}, min ESS "
              f"{d['min_ess']:.0f}, {d['divergences']} divergences", flush=True)
    md = table(results)
    print(md)
    if a.json is not None:
        write_json_atomic({"results": results, "table_md": md,
                           "settings": {"warmup": a.warmup, "samples": a.samples,
                                        "chains": a.chains}}, a.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
