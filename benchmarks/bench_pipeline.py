"""The full pipeline, timed stage by stage: field -> ensemble -> retrievals -> composites -> files.

    python benchmarks/bench_pipeline.py --json benchmarks/results/pipeline.json
    python benchmarks/bench_pipeline.py --quick --json /tmp/p.json

Runs the real application, `dropjax-simulate experiment=paper` (the paper's field, 65,536 x
120 x 3 by POD synthesis; 1,000 drops; both models; every retrieval and vertical variant;
composites and scores; trajectories.nc, profiles.nc, summary.json, figures) in a subprocess,
twice with one cache directory:
- `cold`: the field is generated (nothing cached);
- `warm`: the field comes from the cache, as in any later run or sweep job.
Each run's own stage timings (`summary.json` `timing_s`: field_s, compile_s, integrate_s,
compile_other_model_s, integrate_other_model_s, retrieve_s, composite_s, write_s, figures_s)
are copied, with the wall time of the whole process (Python and JAX start-up included).
Extra Hydra overrides can be appended after `--`, e.g. `-- field.method=fast figures=false`.

`--cache-dir DIR` uses an existing field cache (e.g. `~/.cache/dropjax`) instead of a fresh
temporary one, and `--warm-only` skips the cold run (the field must then be in that cache):
the warm time at full size without regenerating the field. The JSON adds `share` for each run:
every stage's fraction of the stages' sum and of the process's wall time.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent


def run_app(overrides, run_dir: Path, cache: Path, timeout: float) -> dict:
    env = dict(os.environ, DROPJAX_CACHE_DIR=str(cache))
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    t0 = time.perf_counter()
    r = subprocess.run([sys.executable, "-m", "dropjax.apps.simulate", *overrides,
                        f"hydra.run.dir={run_dir}"], env=env, capture_output=True, text=True,
                       timeout=timeout, cwd=run_dir.parent)
    wall = time.perf_counter() - t0
    if r.returncode != 0:
        raise RuntimeError(f"dropjax-simulate failed ({r.returncode}):\n{r.stderr[-3000:]}")
    summary = json.loads((run_dir / "summary.json").read_text())
    stages = {k: round(float(v), 3) for k, v in summary.get("timing_s", {}).items()}
    return dict(wall_s=round(wall, 3), stages_s=stages,
                stages_sum_s=round(sum(stages.values()), 3), n_drops=summary.get("n_drops"),
                model=summary.get("model"))


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    extra = argv[argv.index("--") + 1:] if "--" in argv else []
    argv = argv[: argv.index("--")] if "--" in argv else argv
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--json", type=Path, default=HERE / "results" / "pipeline.json")
    ap.add_argument("--experiment", default="paper")
    ap.add_argument("--timeout", type=float, default=3600)
    ap.add_argument("--cache-dir", type=Path, default=None,
                    help="an existing field cache to use (default: a fresh temporary one)")
    ap.add_argument("--warm-only", action="store_true",
                    help="skip the cold run (the field must be in --cache-dir already)")
    ap.add_argument("--quick", action="store_true",
                    help="a 4,096-sample field and 100 drops, no figures")
    a = ap.parse_args(argv)
    overrides = [f"experiment={a.experiment}"]
    if a.quick:
        overrides += ["field.nt=4096", "ensemble.n_drops=100", "figures=false"]
    overrides += extra
    sys.path.insert(0, str(HERE))
    import baselines as bl

    if a.warm_only and a.cache_dir is None:
        ap.error("--warm-only needs --cache-dir (a cache that holds the field)")
    res = {"machine": bl.machine_info(), "overrides": overrides, "quick": a.quick,
           "cache_dir": None if a.cache_dir is None else str(a.cache_dir)}
    with tempfile.TemporaryDirectory(prefix="dropjax-bench-pipeline-") as tmp:
        tmp = Path(tmp)
        cache = a.cache_dir if a.cache_dir is not None else tmp / "cache"
        for label in (("warm",) if a.warm_only else ("cold", "warm")):
            res[label] = run_app(overrides, tmp / label, cache, a.timeout)
            st, wall = res[label]["stages_s"], res[label]["wall_s"]
            tot = sum(st.values()) or 1.0
            res[label]["share"] = {k: dict(of_stages=round(v / tot, 4), of_wall=round(v / wall, 4))
                                   for k, v in st.items()}
            res[label]["share"]["startup_and_other"] = dict(
                of_stages=None, of_wall=round(max(0.0, wall - tot) / wall, 4))
            print(f"{label}: {wall:.1f} s wall; stages {st}", flush=True)
            print("  share of the stages: " + ", ".join(
                f"{k} {v['of_stages']:.0%}" for k, v in res[label]["share"].items()
                if v["of_stages"] is not None), flush=True)
    res["machine"]["loadavg_end"] = bl.machine_info().get("loadavg_1_5_15")
    a.json.parent.mkdir(parents=True, exist_ok=True)
    a.json.write_text(json.dumps(res, indent=1))
    print(f"wrote {a.json}")
    return res


if __name__ == "__main__":
    main()
