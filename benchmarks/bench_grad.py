"""Benchmark: calibration loss + gradient against the forward ensemble, and the memory of
reverse mode with and without `jax.checkpoint`.

    python benchmarks/bench_grad.py --json bench_grad.json            # 1,000 drops, both models
    python benchmarks/bench_grad.py --n-drops 200 --models point --repeats 5

Each (model, checkpoint) case runs in its own subprocess so that its peak resident memory
(`ru_maxrss`) is its own. Per case: compile times of the forward ensemble and of the jitted
loss+gradient (apart from the run times), run times (median of `--repeats`, after one
warm-up call), the ratio loss+grad / forward, XLA's `memory_analysis()` of the compiled
loss+gradient (temporary buffers: the residuals reverse mode keeps) and the growth of peak
RSS during the gradient runs.

The wind is a time-dependent field (`wind.gust_wind`, a log-law mean plus random
gusts): in a steady wind nothing depends on the release time, so vmap computes ONE
trajectory for all drops and the numbers would not scale with the ensemble. Falls of 80 s
(161 samples at 2 Hz, 1,610 RK4 steps) from 600 m; the observations are the truth itself
(the loss value does not change the cost).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import statistics
import subprocess
import sys
import time


def _case(model: str, n_drops: int, checkpoint: bool, repeats: int, duration: float,
          precision: str) -> dict:
    import jax

    if precision == "float64":
        jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp

    from dropjax import calibrate as cal
    from dropjax import integrate, simconfig

    t_last = 600.0
    wind = cal.gust_wind(t_end=t_last + duration + 20.0, n_modes=24, seed=0,
                         dtype=jnp.dtype(precision))
    cfg = {"model": {"name": model}, "integrator": {"precision": precision},
           "ensemble": {"n_drops": n_drops, "duration": duration, "t_first": 0.0,
                        "t_last": t_last},
           "wind": {"kind": "gridded"}}
    sim = simconfig.build_simulation(cfg, gridded_wind=wind)
    args = (sim.model, sim.params, sim.wind, sim.release_times, sim.release, sim.dt)
    kw = dict(n_inner=sim.n_inner, n_save=sim.n_save, interp=sim.interp)

    t0 = time.perf_counter()
    fwd = integrate.simulate_ensemble.lower(*args, **kw, checkpoint=checkpoint).compile()
    compile_fwd = time.perf_counter() - t0
    traj = jax.block_until_ready(fwd(*args[1:]))
    fwd_times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fwd(*args[1:]))
        fwd_times.append(time.perf_counter() - t0)

    import numpy as np

    y = np.asarray(traj.y, float)
    valid = ~np.asarray(traj.landed)
    obs = cal.make_observations(np.asarray(traj.t[0]), y[..., :3], y[..., 3:6],
                                np.asarray(sim.release_times), valid, 1.0, 0.2)
    target = cal.ScalarCD() if model == "point" else cal.TableCD()
    spec, prob = cal.build_problem(sim, obs, target, checkpoint=checkpoint)
    x = target.get(sim.params)
    t0 = time.perf_counter()
    grad = cal.loss_and_grad.lower(x, prob, spec).compile()
    compile_grad = time.perf_counter() - t0
    mem = grad.memory_analysis()
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    val, g = jax.block_until_ready(grad(x, prob))
    grad_times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(grad(x, prob))
        grad_times.append(time.perf_counter() - t0)
    rss1 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    f = statistics.median(fwd_times)
    gr = statistics.median(grad_times)
    return dict(model=model, n_drops=n_drops, checkpoint=checkpoint, n_save=sim.n_save,
                n_inner=sim.n_inner, rk4_steps=sim.n_save * sim.n_inner, precision=precision,
                n_params=int(np.size(x)), compile_forward_s=round(compile_fwd, 3),
                compile_loss_grad_s=round(compile_grad, 3), forward_s=round(f, 4),
                loss_grad_s=round(gr, 4), ratio=round(gr / f, 2),
                forward_s_all=[round(t, 4) for t in fwd_times],
                loss_grad_s_all=[round(t, 4) for t in grad_times],
                xla_temp_mb=round(mem.temp_size_in_bytes / 2**20, 2),
                xla_argument_mb=round(mem.argument_size_in_bytes / 2**20, 2),
                xla_output_mb=round(mem.output_size_in_bytes / 2**20, 2),
                peak_rss_before_grad_mb=round(rss0 / 1024, 1),
                peak_rss_growth_during_grad_mb=round((rss1 - rss0) / 1024, 1),
                loss=float(val), grad_finite=bool(np.all(np.isfinite(np.asarray(g)))))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--json", help="write the results to this file")
    p.add_argument("--n-drops", type=int, default=1000)
    p.add_argument("--models", default="point,alternative")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--duration", type=float, default=80.0)
    p.add_argument("--precision", default="float64", choices=("float32", "float64"))
    p.add_argument("--case", help=argparse.SUPPRESS)  # child: model,checkpoint
    a = p.parse_args(argv)
    if a.case:
        model, ck = a.case.split(",")
        print(json.dumps(_case(model, a.n_drops, ck == "1", a.repeats, a.duration, a.precision)))
        return 0
    results = []
    for model in a.models.split(","):
        for ck in ("0", "1"):
            cmd = [sys.executable, __file__, "--case", f"{model},{ck}", "--n-drops", str(a.n_drops),
                   "--repeats", str(a.repeats), "--duration", str(a.duration),
                   "--precision", a.precision]
            r = subprocess.run(cmd, capture_output=True, text=True, check=False)
            if r.returncode != 0:
                print(r.stderr[-3000:], file=sys.stderr)
                return r.returncode
            row = json.loads(r.stdout.strip().splitlines()[-1])
            results.append(row)
            print(f"{model:12s} checkpoint={ck}  forward {row['forward_s']:.3f} s  loss+grad "
                  f"{row['loss_grad_s']:.3f} s  (x{row['ratio']})  compile fwd "
                  f"{row['compile_forward_s']:.1f} s / grad {row['compile_loss_grad_s']:.1f} s  "
                  f"XLA temp {row['xla_temp_mb']:.0f} MiB  RSS growth "
                  f"{row['peak_rss_growth_during_grad_mb']:.0f} MiB", flush=True)
    import jax

    info = dict(machine=platform.machine(), processor=platform.processor(),
                cpu_count=os.cpu_count(), python=platform.python_version(),
                jax=jax.__version__, backend=jax.default_backend(),
                load_average=os.getloadavg(),
                note="CPU timings on a machine shared with other jobs: expect noise of tens "
                     "of percent; compare ratios and memory rather than absolute times")
    out = dict(benchmark="bench_grad", machine=info, results=results)
    if a.json:
        with open(a.json, "w") as fh:
            json.dump(out, fh, indent=2)
            fh.write("\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
