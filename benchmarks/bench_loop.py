"""The closed loop (`dropjax.loop.run_loop`, default settings: 5-fold CV, pairs of drag effects,
backward steps) on synthetic batches of 24, 100 and 1,000 sondes with one hidden drag scale
(`dropjax.io.synthetic.write_synthetic_set`, 6-9 km falls at 2 Hz): wall time of the loop
(the files' reading apart), the effects it named and the peak memory of the process.

    python benchmarks/bench_loop.py --json benchmarks/results/loop.json            # ~5 min
    python benchmarks/bench_loop.py --sizes 24 100 --json /tmp/loop.json          # ~1 min

Each size runs in a fresh process (`--one N`), so the peak memory is that size's.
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

PER_FOLDER = 125   # synthetic file names are launch times of one day: at most ~130 a folder


def one(n: int) -> dict:
    """The loop on ``n`` synthetic sondes (every sonde 5 % heavier than its file says)."""
    import resource

    from dropjax.io.synthetic import write_synthetic_set
    from dropjax.loop import LoopSettings, run_loop

    with tempfile.TemporaryDirectory() as tmp:
        folders = []
        for j in range(-(-n // PER_FOLDER)):
            k = min(PER_FOLDER, n - j * PER_FOLDER)
            write_synthetic_set(Path(tmp) / f"f{j}", k, "drag_scale", {"c": 1.05},
                                seed=100 + j)
            folders.append(str(Path(tmp) / f"f{j}" / "*QC.nc"))
        t0 = time.perf_counter()
        res = run_loop(folders, None, LoopSettings(), log=lambda *a: None)
        wall = time.perf_counter() - t0
    r = res.report
    return {"n_sondes": len(r["data"]["fit"]["sondes"]), "wall_s": wall,
            "read_s": r["timings_s"].get("read"), "loop_s": r["timings_s"].get("loop"),
            "steps": len(r["steps"]), "final_effects": r["final_effects"],
            "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[24, 100, 1000])
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--one", type=int, default=None, help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.one is not None:
        print(json.dumps(one(a.one)))
        return 0
    if any(n < 2 for n in a.sizes):
        ap.error("--sizes: the loop needs at least 2 sondes")
    if a.json is not None:
        from dropjax.validate import ConfigError, check_writable

        try:
            check_writable(a.json.parent)
        except ConfigError as err:
            ap.error(str(err))
    rows = []
    for n in a.sizes:
        out = subprocess.run([sys.executable, __file__, "--one", str(n)], capture_output=True,
                             text=True, check=True, env=dict(os.environ))
        rows.append(json.loads(out.stdout.strip().splitlines()[-1]))
        r = rows[-1]
        print(f"{r['n_sondes']:5d} sondes: loop {r['loop_s']:.1f} s (read {r['read_s']:.1f} s), "
              f"{r['steps']} steps, {r['final_effects']}, peak {r['peak_rss_mb']:.0f} MB",
              flush=True)
    if a.json is not None:
        from dropjax.output import write_json_atomic

        write_json_atomic({"rows": rows, "load_average": os.getloadavg(),
                           "cpus": os.cpu_count()}, a.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
