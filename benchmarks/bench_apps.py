"""Each app end to end, as a user runs it: wall time and peak memory of the whole process.

    python benchmarks/bench_apps.py --json benchmarks/results/apps.json          # ~20 min
    python benchmarks/bench_apps.py --skip-1000 --json /tmp/apps.json            # ~6 min
    python benchmarks/bench_apps.py --quick --json /tmp/apps.json                # ~2 min

Every run is the console command in a fresh process (`python -c "import dropjax.apps.X as a;
a.script()" ...`, what `dropjax-X ...` runs), timed from start to exit, Python and JAX
start-up included; peak memory is that process's maximum resident set (`os.wait4`'s rusage).
The field cache is the user's (`$DROPJAX_CACHE_DIR`, else `~/.cache/dropjax`: the fields are
generated once before timing, not timed); JAX's compilation cache is a fresh folder of this
run: `cold` is a run that compiles every program, `warm` the same command again (what every
later run with the same shapes meets). The keys:

- `simulate_small_{cold,warm}_s`: `dropjax-simulate ensemble=small` (50 drops, figures);
- `pipeline_paper_{cold,warm}_s`: `dropjax-simulate experiment=paper field.method=fast`
  (1,000 drops, both models, every retrieval, figures);
- `calibrate_drag_law_24_{cold,warm}_s`: `dropjax-calibrate target=drag_law` on the 24 HALO
  2024 sondes of `../shared/data` (when present);
- `loop_N_s`, `replay_N_s`, `retrieve_N_s` for N = 24, 100, 1,000: synthetic sondes from the
  project's generator (`io.synthetic.write_synthetic_set`, 6-9 km falls at 2 Hz, every sonde
  5 % heavier than its file says, as `bench_loop.py`), in folders of 125; one run each, in
  order of size, with the compilation cache the smaller runs left (their shapes differ, so
  mostly cold: a campaign is usually run once).

`--baseline REF` (default the commit before issue 25) also runs the commands marked
`baseline` from a `git worktree` of REF, interleaved with today's (same machine, same load):
the key's `baseline_s` and `speedup`. The load average is recorded before and after each run:
the development machine is shared, so read absolute times with it.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
BASELINE_REF = "b050787"   # main before issue 25 (Dec 2026): no compilation cache, eager retrievals
PER_FOLDER = 125           # synthetic file names are launch times of one day
REAL = ROOT.parent / "shared" / "data" / "real" / "pydropsonde_example"


def machine() -> dict:
    cpu = ""
    try:
        cpu = next(ln.split(":", 1)[1].strip() for ln in open("/proc/cpuinfo")
                   if ln.startswith("model name"))
    except (OSError, StopIteration):
        pass
    import jax

    return {"cpus": os.cpu_count(), "cpu": cpu, "platform": platform.platform(),
            "python": platform.python_version(), "jax": jax.__version__,
            "devices": [str(d) for d in jax.devices()],
            "affinity": sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None}


def run_cmd(app: str, args: list[str], run_dir: Path, env: dict, timeout: float,
            tree: Path = ROOT) -> dict:
    """One app run in a fresh process; wall time, peak RSS (MB), load before and after, and
    the app's own stage timings when its JSON has them."""
    env = dict(env)
    env["PYTHONPATH"] = os.pathsep.join([str(tree), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    # what `dropjax-X` runs: the app's console script (`script`: main(), then the process
    # ends at once); a tree from before the console scripts had `main` only
    code = (f"import dropjax.apps.{app} as a\n"
            "getattr(a, 'script', a.main)()")
    cmd = [sys.executable, "-c", code, *args, f"hydra.run.dir={run_dir}"]
    load0 = os.getloadavg()
    t0 = time.perf_counter()
    log = open(run_dir.parent / f"{run_dir.name}.log", "w")
    p = subprocess.Popen(cmd, env=env, stdout=log, stderr=subprocess.STDOUT, cwd=tree)
    deadline = t0 + timeout
    while True:
        pid, status, ru = os.wait4(p.pid, os.WNOHANG)
        if pid:
            break
        if time.perf_counter() > deadline:
            p.kill()
            pid, status, ru = os.wait4(p.pid, 0)
            break
        time.sleep(0.05)
    wall = time.perf_counter() - t0
    log.close()
    code = os.waitstatus_to_exitcode(status)
    p.returncode = code
    out = {"wall_s": round(wall, 2), "peak_mb": round(ru.ru_maxrss / 1024, 0), "exit": code,
           "load_before": [round(x, 2) for x in load0],
           "load_after": [round(x, 2) for x in os.getloadavg()]}
    if code != 0:
        tail = (run_dir.parent / f"{run_dir.name}.log").read_text()[-2000:]
        out["error"] = tail
        print(f"  {app} failed ({code}):\n{tail}", file=sys.stderr)
    for name in ("summary.json", "calibration.json", "replay.json", "retrieve.json",
                 "loop_report.json", "report.json"):
        f = run_dir / name
        if f.exists():
            try:
                d = json.loads(f.read_text())
            except ValueError:
                continue
            t = d.get("timing_s") or d.get("timings_s")
            if isinstance(t, dict):
                out["stages_s"] = {k: round(float(v), 3) for k, v in t.items()
                                   if isinstance(v, (int, float))}
    return out


def write_sondes(root: Path, n: int) -> list[str]:
    """`n` synthetic sondes in folders of `PER_FOLDER` under `root` (kept between sizes)."""
    from dropjax.io.synthetic import write_synthetic_set

    folders = []
    for j in range(-(-n // PER_FOLDER)):
        k = min(PER_FOLDER, n - j * PER_FOLDER)
        f = root / f"n{n}_f{j}"
        if len(list(f.glob("*QC.nc"))) != k:
            write_synthetic_set(f, k, "drag_scale", {"c": 1.05}, seed=100 + j)
        folders.append(str(f / "*QC.nc"))
    return folders


def hydra_list(paths: list[str]) -> str:
    return "[" + ",".join(f"'{p}'" for p in paths) + "]"


def baseline_tree(ref: str, where: Path) -> Path | None:
    """A worktree of `ref` (its `configs/` linked as the package `dropjax.configs`, as the
    wheel maps it), or None without git."""
    tree = where / f"baseline_{ref}"
    try:
        subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", str(tree), ref],
                       check=True, capture_output=True, text=True)
    except (OSError, subprocess.CalledProcessError) as err:
        print(f"no baseline: {err}", file=sys.stderr)
        return None
    (tree / "dropjax" / "configs").symlink_to(tree / "configs")
    return tree


TARGETS = {"simulate_small_warm_s": 5, "pipeline_paper_warm_s": 5,
           "calibrate_drag_law_24_warm_s": 15, "loop_100_s": 60, "loop_1000_s": 600,
           "replay_1000_s": 60, "retrieve_1000_s": 60}


def table(res: dict) -> str:
    """The Markdown table of a result file: every key's best run, its load, the baseline."""
    rows = ["| run | now (s) | peak (MB) | load (1 min, before) | before this work (s) | "
            "speed-up | target (s, quiet) |", "|---|---|---|---|---|---|---|"]
    for key, rs in res["runs"].items():
        ok = [r for r in rs if r["exit"] == 0]
        if not ok:
            continue
        r = min(ok, key=lambda r: r["wall_s"])
        b = r.get("baseline") or {}
        base = (f"{b['wall_s']:.1f}" if b.get("exit") == 0 else
                f"> {b['wall_s']:.0f} (stopped)" if b else "")
        sp = f"{b['wall_s'] / r['wall_s']:.1f}x" if b.get("exit") == 0 else ""
        rows.append(f"| `{key}` | {r['wall_s']:.1f} | {r['peak_mb']:.0f} | "
                    f"{r['load_before'][0]:.1f} | {base} | {sp} | {TARGETS.get(key, '')} |")
    return "\n".join(rows)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", type=Path, default=HERE / "results" / "apps.json")
    ap.add_argument("--quick", action="store_true",
                    help="simulate small, calibrate, and 24 sondes only; no baseline")
    ap.add_argument("--skip-1000", action="store_true", help="leave out the 1,000-sonde runs")
    ap.add_argument("--sizes", type=int, nargs="+", default=None)
    ap.add_argument("--only", nargs="+", default=None,
                    help="cases to run: simulate pipeline calibrate loop replay retrieve")
    ap.add_argument("--baseline", default=BASELINE_REF, help="git ref of the baseline, or 'none'")
    ap.add_argument("--data-dir", type=Path, default=None,
                    help="where the synthetic sondes are written (default: a temporary folder)")
    ap.add_argument("--timeout", type=float, default=1800)
    ap.add_argument("--table", action="store_true",
                    help="print the Markdown table of --json and exit")
    ap.add_argument("--update", action="store_true",
                    help="keep the other keys of an existing --json; replace those run now")
    a = ap.parse_args(argv)
    if a.table:
        print(table(json.loads(a.json.read_text())))
        return 0
    sizes = a.sizes or ([24] if a.quick else [24, 100] if a.skip_1000 else [24, 100, 1000])
    cases = a.only or ["simulate", "pipeline", "calibrate", "loop", "replay", "retrieve"]
    if a.quick:
        cases = [c for c in cases if c != "pipeline"]
    from dropjax.output import write_json_atomic
    from dropjax.validate import ConfigError, check_writable

    try:
        check_writable(a.json.parent)
    except ConfigError as err:
        ap.error(str(err))

    tmp = Path(tempfile.mkdtemp(prefix="bench_apps_"))
    data = a.data_dir or tmp / "sondes"
    env = dict(os.environ, DROPJAX_COMPILE_CACHE_DIR=str(tmp / "jax"))
    env.pop("JAX_COMPILATION_CACHE_DIR", None)
    tree = None if (a.quick or a.baseline == "none") else baseline_tree(a.baseline, tmp)
    res = {"machine": machine(), "load_start": [round(x, 2) for x in os.getloadavg()],
           "quick": a.quick, "baseline_ref": a.baseline if tree else None,
           "compile_cache": "fresh folder per benchmark run", "runs": {}}
    if a.update and a.json.exists():
        old = json.loads(a.json.read_text())
        res["runs"] = old.get("runs", {})
        res["earlier"] = {k: old.get(k) for k in ("machine", "load_start", "load_end",
                                                  "baseline_ref")}
    runs = res["runs"]
    fresh: set = set()

    def one(key, app, args, baseline=False, tag=None):
        print(f"{key} ...", flush=True)
        k = 0
        while (tmp / f"{key}_{k}").exists():
            k += 1
        r = run_cmd(app, args, tmp / f"{key}_{k}", env, a.timeout)
        if key not in fresh:   # an --update replaces the key's earlier runs
            runs.pop(key, None)
            fresh.add(key)
        if tree is not None and baseline:
            b = run_cmd(app, args, tmp / f"{key}_{k}_baseline", dict(env, DROPJAX_COMPILE_CACHE_DIR="off"),
                        a.timeout, tree)
            r["baseline"] = b
            if b["exit"] == 0 and r["exit"] == 0:
                r["speedup"] = round(b["wall_s"] / r["wall_s"], 2)
        runs.setdefault(key, []).append(r)
        print(f"  {r['wall_s']:.1f} s, {r['peak_mb']:.0f} MB, load {r['load_before'][0]:.1f}"
              + (f", baseline {r['baseline']['wall_s']:.1f} s" if "baseline" in r else ""),
              flush=True)
        write_json_atomic(res, a.json)   # each result as it comes: a long run is never lost
        return r

    if "simulate" in cases:
        one("simulate_small_cold_s", "simulate", ["ensemble=small"])
        for _ in range(1 if a.quick else 3):
            one("simulate_small_warm_s", "simulate", ["ensemble=small"], baseline=True)
    if "pipeline" in cases:
        p = ["experiment=paper", "field.method=fast"]
        one("pipeline_paper_cold_s", "simulate", p)
        for _ in range(1 if a.quick else 3):   # the shared VM's speed swings by up to 1.5x
            one("pipeline_paper_warm_s", "simulate", p, baseline=True)
    halo = sorted(REAL.glob("HALO/2024*/Level_1/*QC.nc"))
    if "calibrate" in cases and halo:
        c = ["target=drag_law", "data=files", f"data.path={REAL}/HALO/2024*/Level_1/*QC.nc"]
        one("calibrate_drag_law_24_cold_s", "calibrate", c)
        for _ in range(1 if a.quick else 3):   # 15-24 s on the same quiet machine, run to run
            one("calibrate_drag_law_24_warm_s", "calibrate", c, baseline=True)
    for n in sizes:
        folders = hydra_list(write_sondes(data, n))
        if "loop" in cases:
            one(f"loop_{n}_s", "loop", [f"data={folders}"], baseline=n <= 100)
        if "replay" in cases:
            one(f"replay_{n}_s", "replay", [f"data={folders}"], baseline=n <= 100)
        if "retrieve" in cases:
            one(f"retrieve_{n}_s", "retrieve", [f"data={folders}"], baseline=n <= 100)
    # the headline keys: seconds of each (the min over repeats), and peak memory
    head, peak, base = {}, {}, {}
    for key, rs in runs.items():
        ok = [r for r in rs if r["exit"] == 0]
        if ok:
            best = min(ok, key=lambda r: r["wall_s"])
            head[key] = best["wall_s"]
            peak[key.removesuffix("_s") + "_peak_mb"] = best["peak_mb"]
        bs = [r["baseline"] for r in rs if r.get("baseline", {}).get("exit") == 0]
        if bs:
            base[key] = min(b["wall_s"] for b in bs)
    res.update(head)
    res["peak_mb"] = peak
    res["baseline_s"] = base
    res["speedup"] = {k: round(base[k] / head[k], 2) for k in base if k in head}
    res.update(head)
    res["peak_mb"] = peak
    res["load_end"] = [round(x, 2) for x in os.getloadavg()]
    write_json_atomic(res, a.json)
    if tree is not None:
        subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(tree)],
                       capture_output=True)
    print(json.dumps({k: v for k, v in res.items() if k.endswith("_s")}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
