"""Where an RK4 step of the 1,000-drop ensemble spends its time: each piece replaced by a
nearly free stand-in, the ensemble timed again, the difference is that piece's share.

    python benchmarks/ablate_step.py --json benchmarks/results/ablation.json   # ~3 min
    python benchmarks/ablate_step.py --quick                                   # smoke run

Variants (alternative model; the point model has only the lookup):
- `all`: the code as it is.
- `numpy_atan2`: `jnp.arctan2` instead of `models.atan2` (the code before session 4 of issue 16).
- `free_atan2`: phi = mx / (|mz| + 1) instead of an arctangent (no angle at all).
- `no_spline_search`: the coefficient spline evaluated on one fixed interval (no index
  search, no table gathers; the polynomial arithmetic stays).
- `free_wind`: a cheap analytic wind instead of the `GriddedWind` lookup (the field gathers).
- `free_all`: the three stand-ins together.

How: sharded over `--devices` host devices (2 = both cores here), the paper's field
(65,536 x 120), dt = 0.05 s, `--n-save` saved intervals of 10 steps (default 80 = 40 s: no
sonde lands, so every variant takes exactly the same steps whatever its stand-in does to the
trajectory), variants interleaved `--repeats` times, min kept. A stand-in is swapped in by
patching a module attribute, so **jit's trace cache is cleared before every variant**
(`jax.clear_caches()`): without that, a function patched after its first trace is not traced
again and the "ablation" times the unchanged program.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent

VARIANTS = {"alternative": ("all", "numpy_atan2", "free_atan2", "no_spline_search", "free_wind",
                            "free_all"),
            "point": ("all", "free_wind")}


def parse(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--json", type=Path, default=None, help="write the result here")
    ap.add_argument("--n-drops", type=int, default=1000)
    ap.add_argument("--n-save", type=int, default=80)
    ap.add_argument("--nt", type=int, default=65536)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--devices", type=int, default=2, help="host devices on CPU")
    ap.add_argument("--quick", action="store_true")
    a = ap.parse_args(argv)
    if a.quick:
        a.n_drops, a.n_save, a.nt, a.repeats = 200, 20, 8192, 2
    for name in ("n_drops", "n_save", "nt", "repeats", "devices"):
        if getattr(a, name) < 1:
            ap.error(f"--{name.replace('_', '-')} must be >= 1, got {getattr(a, name)}")
    if a.json is not None:  # before any work, as the scripts do
        from dropjax.validate import ConfigError, check_writable
        try:
            check_writable(a.json.parent)
        except ConfigError as err:
            ap.error(f"--json {a.json}: {err}")
    return a


@contextlib.contextmanager
def _patched(variant):
    """The stand-ins of `variant`, patched in and restored afterwards."""
    import jax.numpy as jnp

    from dropjax import aero, models, wind

    saved = [(models, "atan2", models.atan2), (aero, "coefficients", aero.coefficients),
             (models.aero_mod, "coefficients", models.aero_mod.coefficients),
             (wind.GriddedWind, "__call__", wind.GriddedWind.__call__)]

    def free_atan2(y, x):
        return y / (jnp.abs(x) + 1.0)

    def one_interval(itp, alpha):  # the cubic of aero.coefficients on knots 15-16, no search
        x0, x1 = itp.alpha[15], itp.alpha[16]
        y0, y1, m0, m1 = itp.values[:, 15], itp.values[:, 16], itp.d2[:, 15], itp.d2[:, 16]
        h = x1 - x0
        t = (alpha - x0) / h
        lin = y0 + t * (y1 - y0)
        return lin + (h * h / 6.0) * ((t**3 - t) * m1 + ((1 - t) ** 3 - (1 - t)) * m0)

    def free_wind(self, t, z):
        return jnp.stack([10.0 + 0.01 * z + 0.001 * t, 0.5 - 1e-4 * t + 1e-3 * z,
                          0.1 + 1e-5 * t * z])

    try:
        if variant == "numpy_atan2":
            models.atan2 = jnp.arctan2
        if variant in ("free_atan2", "free_all"):
            models.atan2 = free_atan2
        if variant in ("no_spline_search", "free_all"):
            aero.coefficients = models.aero_mod.coefficients = one_interval
        if variant in ("free_wind", "free_all"):
            wind.GriddedWind.__call__ = free_wind
        yield
    finally:
        for obj, name, val in saved:
            setattr(obj, name, val)


def main(argv=None):
    args = parse(argv)
    flag = f"--xla_force_host_platform_device_count={args.devices}"
    if "xla_force_host_platform_device_count" not in os.environ.get("XLA_FLAGS", ""):
        os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " " + flag).strip()
    sys.path.insert(0, str(HERE))
    import jax

    jax.config.update("jax_enable_x64", True)
    import baselines as bl
    import jax.numpy as jnp
    import numpy as np

    from dropjax import integrate, sharding

    def f(x):
        return jnp.asarray(x, jnp.float64)
    dt, n_inner = 0.05, 10
    uvw = bl.smooth_field(nt=args.nt)
    rts = f(np.linspace(0.0, (args.nt - 1) * 0.1 - (args.n_save * n_inner * dt + 1.0),
                        args.n_drops))
    mesh = sharding.drop_mesh()

    def program(name, variant):
        jax.clear_caches()  # the patched functions must be traced (module docstring)
        with _patched(variant):
            m, p, g, rel = bl.paper_setup(name, uvw, jnp.float64)

            def local(p, g, t, r, d):
                return integrate.simulate_ensemble(m, p, g, t, r, d, n_inner, args.n_save)

            # compiled ahead of time: the executable must outlive the next clear_caches()
            fn, a = bl.sharded_program(local, mesh, p, g, rts, rel, f(dt))
            comp = fn.lower(*a).compile()
        out = jax.block_until_ready(comp(*a))
        landed = float(np.mean(np.asarray(out.landed[:, -1])))
        return (lambda: comp(*a)), landed

    res = {"machine": bl.machine_info(), "config": {
        "n_drops": args.n_drops, "n_save": args.n_save, "n_inner": n_inner, "dt": dt,
        "field": list(uvw.shape), "devices": len(jax.devices()), "repeats": args.repeats},
        "models": {}}
    print(f"devices {jax.devices()}  load {res['machine'].get('loadavg_1_5_15')}", flush=True)
    for name, variants in VARIANTS.items():
        progs = {v: program(name, v) for v in variants}
        times = {v: [] for v in variants}
        for _ in range(args.repeats):
            for v, (fn, _) in progs.items():
                t0 = time.perf_counter()
                jax.block_until_ready(fn())
                times[v].append(time.perf_counter() - t0)
        best = {v: min(t) for v, t in times.items()}
        landed = {v: progs[v][1] for v in progs}
        res["models"][name] = {"min_s": best, "landed_frac": landed}
        if any(landed.values()):  # then the variants did not all take the same steps
            print(f"warning: sondes landed within --n-save ({landed}); the times are not "
                  "comparable, use a smaller --n-save", flush=True)
        for v in variants:
            share = "" if v == "all" else f"  {best[v] / best['all']:.2f} x 'all'"
            print(f"{name:12s} {v:18s} {best[v] * 1e3:7.1f} ms{share}", flush=True)
    res["machine"]["loadavg_end"] = bl.machine_info().get("loadavg_1_5_15")
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(res, indent=1))
        print("wrote", args.json)
    return res


if __name__ == "__main__":
    main()
