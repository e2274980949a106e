"""The loop's stated uncertainty of the drag law against resampling: the final model's shared
parameters refitted on bootstrap resamples of the fitting SONDES (a sonde drawn is taken whole:
its samples are autocorrelated, sondes are the independent units), their SD against the
sandwich standard errors of `drag_law.yaml`.

    python scripts/loop_bootstrap.py --report outputs/loop/DATE/TIME/loop_report.json \
        --draws 200 --json docs/loop_bootstrap.json                                 # ~2 min

The fitting data and settings are those of the report (its `config`).
"""
from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

import numpy as np


def resample(S, ids):
    """A FallSamples of the sondes ``ids`` (with repeats), each drawn sonde a new sonde."""
    from dropjax.loop.features import _ARRAYS, FallSamples

    parts, infos = [], []
    for k, s in enumerate(ids):
        sub = S.take([s])
        parts.append({a: getattr(sub, a) for a in _ARRAYS})
        parts[-1]["sonde"] = np.full(sub.n, k)
        parts[-1]["seg"] = sub.seg * 0 + k   # segments stay within a drawn sonde
        infos.append(dataclasses.replace(S.sondes[s], index=k))
    arrays = {a: np.concatenate([p[a] for p in parts]) for a in _ARRAYS}
    return FallSamples(**arrays, sondes=infos)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--report", type=Path, required=True, help="a loop_report.json")
    ap.add_argument("--draws", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", type=Path, default=None)
    a = ap.parse_args(argv)
    if a.draws < 10:
        ap.error("--draws: at least 10")
    try:
        rep = json.loads(a.report.read_text())
        cfg = rep["config"]
    except (OSError, ValueError, KeyError) as err:
        ap.error(f"--report {a.report}: not a loop report ({err})")
    law_file = a.report.parent / "drag_law.yaml"
    if not law_file.is_file():
        ap.error(f"--report {a.report}: no drag_law.yaml beside it (the SEs to compare with)")
    if a.json is not None:  # before any work: the result could not be saved
        from dropjax.validate import ConfigError, check_writable

        try:
            check_writable(a.json.parent)
        except ConfigError as err:
            ap.error(str(err))
    from dropjax import io
    from dropjax.loop.settings import settings_from_config
    from dropjax.loop.effects import Model
    from dropjax.loop.features import build_samples
    from dropjax.loop.fit import fit_model
    from dropjax.loop.select import _setup

    st = settings_from_config(cfg)
    data = cfg["data"]
    batch = io.read_batch(data, kind=cfg.get("kind", "qc"), mixed=cfg.get("mixed", "keep"))
    S, _ = build_samples(batch.sondes, st.features)
    baseline, _, _ = _setup(S, None, st)
    effects = [e for e in rep["final_effects"]
               if e not in ("sonde_drag_scatter", "pendulum", "gps_noise")]
    model = baseline
    for e in effects:
        model = model.with_effect(e)
    full = fit_model(model, S)
    layout = full.shared_layout()
    names = [f"{n}.{p}" for n, ps in layout for p in ps]
    ids = np.array(sorted(int(s) for s in S.sonde_ids))
    rng = np.random.default_rng(a.seed)
    draws = []
    for b in range(a.draws):
        Sb = resample(S, rng.choice(ids, ids.size, replace=True))
        m = Model(settings=full.settings, base_density=full.base_density,
                  density=full.base_density)
        for e in effects:
            m = m.with_effect(e)
        m.unpack(full.pack())  # a warm start
        draws.append(fit_model(m, Sb).pack())
        if (b + 1) % 20 == 0:
            print(f"{b + 1}/{a.draws} draws", flush=True)
    draws = np.array(draws)
    from dropjax import fall

    m = fall.DragLawFile.read(law_file).model["shared_covariance"]
    se = {n: float(np.sqrt(max(c, 0.0))) for n, c in zip(m["names"], np.diag(m["cov"]))}
    rows = [{"parameter": n, "fit": float(v), "bootstrap_sd": float(np.std(draws[:, j], ddof=1)),
             "bootstrap_p16_p84": [float(x) for x in np.percentile(draws[:, j], [16, 84])],
             "sandwich_se": se.get(n)} for j, (n, v) in enumerate(zip(names, full.pack()))]
    for r in rows:
        ratio = (f"{r['bootstrap_sd'] / r['sandwich_se']:.2f}" if r["sandwich_se"] else "-")
        print(f"{r['parameter']:40s} fit {r['fit']:+.4f}  bootstrap SD {r['bootstrap_sd']:.4f}"
              f"  sandwich SE {r['sandwich_se'] or float('nan'):.4f}  ratio {ratio}")
    if a.json is not None:
        from dropjax.output import write_json_atomic

        write_json_atomic({"report": str(a.report), "draws": a.draws, "seed": a.seed,
                           "sondes": int(ids.size), "effects": effects, "rows": rows}, a.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
