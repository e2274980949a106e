"""Monte Carlo coverage of dropjax-retrieve's stated w uncertainty (issue 23).

    python scripts/retrieve_coverage.py [--n 2000] [--json docs/retrieve_coverage.json]

Synthetic sondes with known drag (the HALO 2024 law plus draws from its covariance and one
sonde's scatter), sensor biases, red air motion and white GPS noise
(`dropjax.retrieve.coverage`), retrieved as a user would (noise estimated from each record,
`noise.vz_sigma_ms=auto`): the share of retrieved w inside its stated 68 % and 95 % intervals,
per sample and per sonde 1 km band mean, in three scenarios (the drag scatter dominant, as on
real sondes; the noise dominant; both). The target: within 3 points of nominal.
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

from dropjax import fall  # noqa: E402
from dropjax.retrieve import RetrieveSettings, retrieve_sonde  # noqa: E402
from dropjax.retrieve.coverage import coverage, synthetic_batch  # noqa: E402

#: The RD41 law the loop fitted on HALO 2024 (drag_law.yaml of `dropjax-loop`, 27 sondes)
LAW = fall.DragLaw.make(0.9111, 0.2166, reynolds=True)
COV = [[2.482e-4, 4.074e-4], [4.074e-4, 2.677e-3]]
SCENARIOS = {
    "real_like": dict(scatter_sd_log_cd=0.064, vz_noise_ms=0.3, cov=COV),
    "noise_dominant": dict(scatter_sd_log_cd=0.0, vz_noise_ms=0.6, cov=None, p_sigma_pa=0.0,
                           t_sigma_k=0.0),
    "drag_dominant": dict(scatter_sd_log_cd=0.064, vz_noise_ms=0.02, cov=COV),
}


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=2000, help="sondes per scenario")
    ap.add_argument("--seed", type=int, default=23)
    ap.add_argument("--json", default="docs/retrieve_coverage.json")
    a = ap.parse_args(argv)
    out = {"n_sondes": a.n, "law": LAW.as_dict(), "law_cov": COV, "scenarios": {}}
    for k, (name, sc) in enumerate(SCENARIOS.items()):
        sc = dict(sc)
        cov = sc.pop("cov")
        t0 = time.perf_counter()
        dss, truths = synthetic_batch(a.n, LAW, cov, seed=a.seed + k, **sc)
        st = RetrieveSettings(p_sigma_pa=sc.get("p_sigma_pa", 40.0),
                              t_sigma_k=sc.get("t_sigma_k", 0.2))
        rows = [retrieve_sonde(d, LAW, cov, st, scatter_sd_log_cd=sc["scatter_sd_log_cd"])
                for d in dss]
        cov_res = coverage(rows, truths)
        est = sorted(r["info"]["vz_sigma_ms"] for r in rows)
        out["scenarios"][name] = {"settings": {**sc, "law_cov": cov is not None},
                                  "coverage": cov_res,
                                  "vz_noise_estimate_median_ms": est[len(est) // 2],
                                  "seconds": round(time.perf_counter() - t0, 1)}
        c = cov_res["eq19"]
        print(f"{name}: eq19 samples {100 * c['sample_inside_68']:.1f} % / "
              f"{100 * c['sample_inside_95']:.1f} %, band means {100 * c['band_inside_68']:.1f}"
              f" % / {100 * c['band_inside_95']:.1f} % (nominal 68.3 / 95.0; binomial SE over "
              f"sondes {100 * c['binomial_se_68_sondes']:.1f} / "
              f"{100 * c['binomial_se_95_sondes']:.1f}); noise estimate "
              f"{est[len(est) // 2]:.3f} m/s for {sc['vz_noise_ms']} ({time.perf_counter() - t0:.0f} s)")
    Path(a.json).parent.mkdir(parents=True, exist_ok=True)
    Path(a.json).write_text(json.dumps(out, indent=1) + "\n")
    return out


if __name__ == "__main__":
    main()
