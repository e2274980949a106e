"""Replay of 30 measured-like sondes from ~14 km in ONE call: dropjax against NumPy, same run.

    python benchmarks/bench_replay.py --json benchmarks/results/replay.json   # < 2 min
    python benchmarks/bench_replay.py --quick --json /tmp/replay.json         # < 20 s smoke run

What is measured (one process, the same sondes, float64):
- inputs: `--n-sondes` synthetic measured falls (`dropjax.io.synthetic.synthetic_fall`, RD41
  settings, each its own seed, warm offset and red vertical air motion), released between 13
  and 14.5 km, each with its own height-dependent wind (u, v: a shear plus a wave). They go
  through `dropjax.replay.build_batch(model="point", wind_w="aspen")`: the air (ln rho and
  mu) and the wind (u, v and the file's w) on regular 10 m height grids, the release at the
  first usable sample with its measured vz, the ground at the last one; dt = 0.05 s, saved
  every 0.5 s, for 1.3 x the longest measured fall (~1,000 s).
- dropjax: `replay.fly(batch, DragLaw.make(0.91, 0.2))` (CD x 0.91 x (Re / 2e5)^0.2, so the
  Reynolds number, hence mu(z), is evaluated at every RK4 stage): one jitted call, vmapped
  over sondes. Compilation (`simulate_batch.lower(...).compile()`) and the first call are timed
  apart; the warm time is the min of `--repeats` calls of `fly` (median in the JSON).
- NumPy (`numpy_replay` below): the same classical RK4, the same dt, saves and number of steps,
  the same landing mask and in-step landing time, the same point-model right-hand side
  (`ProfileAir` ln rho / mu and `ProfileWind` linear lookups on the regular grids, exp of ln
  rho, safe |m|, the Reynolds drag law), vectorised over the sondes: a Python loop over time
  steps, NumPy operations on (n_sondes, ...) arrays. Checked against dropjax: max |dz|, max
  |dvz| over all saved samples and max |d t_land| (float64: ~1e-9 or better expected).
- optional (`--loop-sondes K`, default 3; 0 skips it): the same NumPy code called once per
  sonde (a plain Python loop over sondes) for K sondes, scaled to `--n-sondes`.

- the same call with `early_exit=False` (the masked scan: every step for every sonde, the
  integrator before issue 16), interleaved with `fly`: `replay_masked_scan_30_s`,
  `early_exit_speedup`, `early_exit_equal` (same landed, and y, t_land, accel, wind, cd within
  1e-12: `early_exit_max_abs_diff`).

Keys: `replay_30_s`, `replay_compile_s`, `numpy_30_s`, `replay_ratio_vs_numpy` (NumPy / dropjax),
`n_sondes`, `n_steps` (RK4 steps per sonde, landed sondes included: both integrators run them,
masked), `fall_time_s_median` (simulated), `max_abs_dz_vs_numpy_m`, `max_abs_dvz_vs_numpy_ms`,
`max_abs_dtland_vs_numpy_s`, `machine`, `date`. The `_30_` keys hold the time for `--n-sondes`
sondes (30 unless changed; `--quick` uses 5 short falls). On a shared machine timings are
noisy: the ratio is taken within the run and `machine.loadavg_*` records the load.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent


def parse(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--json", type=Path, default=HERE / "results" / "replay.json")
    ap.add_argument("--n-sondes", type=int, default=30)
    ap.add_argument("--z0", type=float, nargs=2, default=(13000.0, 14500.0),
                    help="release heights are drawn uniformly in this range (m)")
    ap.add_argument("--repeats", type=int, default=7, help="warm calls of fly")
    ap.add_argument("--numpy-repeats", type=int, default=2)
    ap.add_argument("--loop-sondes", type=int, default=3,
                    help="sondes run one at a time by the NumPy code, scaled (0: skip)")
    ap.add_argument("--seed", type=int, default=2024)
    ap.add_argument("--quick", action="store_true", help="5 sondes from ~4 km, a smoke test")
    a = ap.parse_args(argv)
    if a.quick:
        a.n_sondes, a.z0, a.repeats, a.numpy_repeats, a.loop_sondes = 5, (3500.0, 4500.0), 3, 1, 1
    return a


# --------------------------------------------------------------------------- the sondes

def make_sondes(n: int, z0_range, seed: int):
    """`n` synthetic measured falls (readers' layout), each with its own release height, seed
    (hence warm offset and red vertical air motion) and height-dependent wind."""
    from dropjax.io.synthetic import synthetic_fall

    rng = np.random.default_rng(seed)
    out = []
    for k in range(n):
        ds = synthetic_fall("control", seed=int(rng.integers(2**31)),
                            z0=float(rng.uniform(*z0_range)), sonde_id=f"8{k:08d}",
                            launch_time=f"2024-08-13T{8 + k // 6:02d}:{(k * 10) % 60:02d}:00.000")
        z = np.asarray(ds["z"].values, float)
        u0, v0 = rng.normal(6.0, 3.0), rng.normal(-2.0, 3.0)
        su, sv = rng.normal(1.5e-3, 1e-3), rng.normal(0.0, 1e-3)       # shear, s^-1
        amp, lam, ph = rng.uniform(0.5, 3.0), rng.uniform(1500.0, 5000.0), rng.uniform(0, 6.3)
        u = u0 + su * z + amp * np.sin(2 * np.pi * z / lam + ph)
        v = v0 + sv * z + 0.5 * amp * np.cos(2 * np.pi * z / lam + ph)
        ds["u"] = ds["u"].copy(data=u)
        ds["v"] = ds["v"].copy(data=v)
        out.append(ds)
    return out


# --------------------------------------------------------------------------- the NumPy baseline

@dataclasses.dataclass
class NumpyReplay:
    """The batch's inputs as NumPy arrays (leading axis: sonde)."""

    mass: np.ndarray
    area: np.ndarray
    cd: np.ndarray
    g: np.ndarray
    air_z0: np.ndarray
    air_dz: np.ndarray
    log_rho: np.ndarray      # (n, ng)
    mu: np.ndarray           # (n, ng)
    wind_z0: np.ndarray
    wind_dz: np.ndarray
    uvw: np.ndarray          # (n, ng, 3)
    z_rel: np.ndarray
    vz_offset: np.ndarray
    z_ground: np.ndarray
    cd_scale: np.ndarray
    beta: np.ndarray
    re_ref: np.ndarray
    dt: float
    n_inner: int
    n_save: int

    @classmethod
    def from_batch(cls, batch, drag) -> NumpyReplay:
        a = lambda x: np.array(x, np.float64)  # noqa: E731
        p, w, r = batch.params, batch.wind, batch.release
        n = batch.n
        per = lambda x: np.broadcast_to(a(x), (n,)).copy()  # noqa: E731
        return cls(mass=a(p.mass), area=a(p.area), cd=a(p.cd), g=a(p.g), air_z0=a(p.air.z0),
                   air_dz=a(p.air.dz), log_rho=a(p.air.log_rho), mu=a(p.air.mu),
                   wind_z0=a(w.z0), wind_dz=a(w.dz), uvw=a(w.uvw), z_rel=a(r.z),
                   vz_offset=a(r.vz_offset), z_ground=a(batch.z_ground),
                   cd_scale=per(drag.cd_scale), beta=per(drag.beta), re_ref=per(drag.re_ref),
                   dt=float(batch.dt), n_inner=int(batch.n_inner), n_save=int(batch.n_save))

    def take(self, idx) -> NumpyReplay:
        """The sondes `idx` only (for the loop over sondes)."""
        kw = {}
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            kw[f.name] = v[idx] if isinstance(v, np.ndarray) else v
        return NumpyReplay(**kw)


def numpy_replay(pb: NumpyReplay):
    """RK4 of the point model for all sondes at once (NumPy over sondes, Python over steps):
    returns saved states (n, n_save, 6) and the landing times (n,), as `integrate.simulate_drop`
    computes them (the same operations in the same order)."""
    n, ng = pb.log_rho.shape
    rows = np.arange(n) * ng
    # the air and the wind share one grid per sonde in a batch: one index, one gather of the
    # 5 columns (ln rho, mu, u, v, w); otherwise each table is looked up on its own grid
    shared = np.array_equal(pb.air_z0, pb.wind_z0) and np.array_equal(pb.air_dz, pb.wind_dz) \
        and pb.uvw.shape[1] == ng
    air_tab = np.stack([pb.log_rho, pb.mu], axis=-1).reshape(n * ng, 2)
    wind_tab = pb.uvw.reshape(n * pb.uvw.shape[1], 3)
    tab = np.concatenate([air_tab, wind_tab], axis=1) if shared else None
    wrows = np.arange(n) * pb.uvw.shape[1]
    diam = np.sqrt(4.0 * pb.area / math.pi)
    gvec = np.zeros((n, 3))
    gvec[:, 2] = -pb.g

    def lookup(table, r, z0, dz, nz, z):
        f = np.clip((z - z0) / dz, 0.0, nz - 1.0)
        i = np.clip(f.astype(np.int32), 0, nz - 2)
        a = (f - i)[:, None]
        flat = r + i
        lo = table[flat]
        return lo + a * (table[flat + 1] - lo)

    def air_wind(z):
        if shared:
            v = lookup(tab, rows, pb.air_z0, pb.air_dz, ng, z)
            return v[:, 0], v[:, 1], v[:, 2:]
        a = lookup(air_tab, rows, pb.air_z0, pb.air_dz, ng, z)
        w = lookup(wind_tab, wrows, pb.wind_z0, pb.wind_dz, pb.uvw.shape[1], z)
        return a[:, 0], a[:, 1], w

    def rhs(y):
        z = y[:, 2]
        lrho, mu, uvw = air_wind(z)
        m = uvw - y[:, 3:6]
        rho = np.exp(lrho)
        sq = np.sum(m * m, axis=1)
        ok = sq > 0
        speed = np.where(ok, np.sqrt(np.where(ok, sq, 1.0)), 0.0)
        re = rho * speed * diam / mu
        cd = pb.cd * pb.cd_scale
        cd = cd * np.power(np.maximum(re / pb.re_ref, 1e-12), pb.beta)
        k = 0.5 * rho * pb.area * cd * speed
        acc = k[:, None] * m / pb.mass[:, None] + gvec
        return np.concatenate([y[:, 3:6], acc], axis=1)

    dt = pb.dt
    _, _, uvw0 = air_wind(pb.z_rel)
    y = np.zeros((n, 6))
    y[:, 2] = pb.z_rel
    y[:, 3:6] = uvw0
    y[:, 5] = uvw0[:, 2] + pb.vz_offset
    out = np.empty((pb.n_save, n, 6))
    landed = np.zeros(n, bool)
    t_land = np.full(n, np.inf)
    zg = pb.z_ground
    h2, h6 = 0.5 * dt, dt / 6.0
    k = 0
    for s in range(pb.n_save):
        out[s] = y
        for _ in range(pb.n_inner):
            tau = k * dt
            k1 = rhs(y)
            k2 = rhs(y + h2 * k1)
            k3 = rhs(y + h2 * k2)
            k4 = rhs(y + dt * k3)
            y_new = y + h6 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
            hit = ~landed & (y_new[:, 2] <= zg)
            if hit.any():
                frac = np.clip((y[hit, 2] - zg[hit]) / (y[hit, 2] - y_new[hit, 2]), 0.0, 1.0)
                t_land[hit] = tau + frac * dt
            y = np.where(landed[:, None], y, y_new)
            landed |= hit
            k += 1
    return np.moveaxis(out, 1, 0), t_land


# --------------------------------------------------------------------------- the run

def main(argv=None):
    args = parse(argv)
    t_start = time.perf_counter()
    sys.path.insert(0, str(HERE))
    import jax

    jax.config.update("jax_enable_x64", True)
    import baselines as bl
    from dropjax import fall, integrate
    from dropjax.replay.batch import build_batch, fly, laws_for

    info = bl.machine_info()
    print(f"devices: {jax.devices()}  load: {info.get('loadavg_1_5_15')}", flush=True)
    block = jax.block_until_ready

    t0 = time.perf_counter()
    datasets = make_sondes(args.n_sondes, args.z0, args.seed)
    batch = build_batch(datasets, model="point", wind_w="aspen")
    prep_s = time.perf_counter() - t0
    if batch.rejected:
        raise SystemExit(f"rejected sondes: {batch.rejected}")
    law = fall.DragLaw.make(0.91, 0.2)
    n, n_steps = batch.n, batch.n_inner * batch.n_save
    print(f"{n} sondes, grid {batch.params.air.log_rho.shape[1]} x 10 m, release "
          f"{float(batch.release.z.min()):.0f}-{float(batch.release.z.max()):.0f} m, "
          f"{batch.n_save} saves x {batch.n_inner} = {n_steps} RK4 steps "
          f"(prepared in {prep_s:.2f} s)", flush=True)

    # compile apart (AOT), then the first call of fly, then the warm calls
    drag = laws_for(batch.falls, law, dtype=batch.params.mass.dtype)
    params = dataclasses.replace(batch.params, drag=drag)
    t0 = time.perf_counter()
    integrate.simulate_batch.lower(batch.model, params, batch.wind, batch.t_release,
                                   batch.release, batch.z_ground, batch.dt, batch.n_inner,
                                   batch.n_save, batch.interp, False).compile()
    compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    traj = block(fly(batch, law))
    first_s = time.perf_counter() - t0
    # the masked scan (every step for every sonde: the integrator before issue 16), the same
    # call with early_exit=False, interleaved with fly so that load hits both alike
    def masked():
        return integrate.simulate_batch(batch.model, params, batch.wind, batch.t_release,
                                        batch.release, batch.z_ground, batch.dt, batch.n_inner,
                                        batch.n_save, batch.interp, False, early_exit=False)

    traj_masked = block(masked())
    warm_l, masked_l = [], []
    for _ in range(args.repeats):
        warm_l.append(bl.timeit(lambda: fly(batch, law), 1, block)["min"])
        masked_l.append(bl.timeit(masked, 1, block)["min"])
    summ = lambda v: {"min": min(v), "median": float(np.median(v)),  # noqa: E731
                      "all": [round(x, 4) for x in v]}
    warm, warm_masked = summ(warm_l), summ(masked_l)
    diff_masked = {k: float(np.max(np.abs(np.where(np.isfinite(a := np.asarray(getattr(
        traj, k), float)), a - np.asarray(getattr(traj_masked, k), float), 0.0))))
        for k in ("y", "t_land", "accel", "wind", "cd")}
    same_as_masked = bool(np.array_equal(np.asarray(traj.landed), np.asarray(traj_masked.landed))
                          and max(diff_masked.values()) <= 1e-12)
    print(f"dropjax fly: compile {compile_s:.2f} s, first call {first_s:.2f} s, warm "
          f"{warm['min']:.3f} s (median {warm['median']:.3f}); masked scan "
          f"{warm_masked['min']:.3f} s (x{warm_masked['min'] / warm['min']:.2f}, max |diff| "
          f"{diff_masked})", flush=True)

    # NumPy, all sondes at once
    pb = NumpyReplay.from_batch(batch, drag)
    res_np = {}

    def run_np():
        res_np["y"], res_np["t_land"] = numpy_replay(pb)

    npt = bl.timeit(run_np, args.numpy_repeats)
    y_j, tl_j = np.asarray(traj.y), np.asarray(traj.t_land)
    y_n, tl_n = res_np["y"], res_np["t_land"]
    dz = float(np.max(np.abs(y_n[..., 2] - y_j[..., 2])))
    dvz = float(np.max(np.abs(y_n[..., 5] - y_j[..., 5])))
    dpos = float(np.max(np.abs(y_n[..., :3] - y_j[..., :3])))
    dvel = float(np.max(np.abs(y_n[..., 3:] - y_j[..., 3:])))
    both = np.isfinite(tl_j) & np.isfinite(tl_n)
    same_landed = bool(np.array_equal(np.isfinite(tl_j), np.isfinite(tl_n)))
    dtl = float(np.max(np.abs(tl_n[both] - tl_j[both]))) if both.any() else math.nan
    print(f"numpy (vectorised over sondes): {npt['min']:.2f} s (x{npt['min'] / warm['min']:.1f}); "
          f"vs dropjax max |dz| {dz:.1e} m, |dvz| {dvz:.1e} m/s, |d t_land| {dtl:.1e} s, "
          f"landed alike {same_landed}", flush=True)
    if not (dz < 1e-6 and dvz < 1e-6 and same_landed):
        print("WARNING: NumPy and dropjax disagree beyond round-off", flush=True)

    # optional: the same NumPy code one sonde at a time, scaled
    loop = None
    if args.loop_sondes > 0:
        idx = np.linspace(0, n - 1, min(args.loop_sondes, n)).round().astype(int)
        t0 = time.perf_counter()
        dl = 0.0
        for i in idx:
            yi, _ = numpy_replay(pb.take([i]))
            dl = max(dl, float(np.max(np.abs(yi[0, :, :3] - y_n[i, :, :3]))))
        per = (time.perf_counter() - t0) / idx.size
        loop = dict(sondes=idx.tolist(), per_sonde_s=per, scaled_s=per * n,
                    ratio_vs_replay=per * n / warm["min"], max_abs_dpos_vs_vectorised_m=dl)
        print(f"numpy loop over sondes: {per:.2f} s/sonde -> {per * n:.1f} s for {n} "
              f"(x{per * n / warm['min']:.0f})", flush=True)

    t_land = tl_j[np.isfinite(tl_j)]
    res = {
        "replay_30_s": warm["min"],
        "replay_compile_s": compile_s,
        "replay_first_call_s": first_s,
        "numpy_30_s": npt["min"],
        "replay_ratio_vs_numpy": npt["min"] / warm["min"],
        "replay_masked_scan_30_s": warm_masked["min"],
        "early_exit_speedup": warm_masked["min"] / warm["min"],
        "early_exit_equal": same_as_masked,
        "early_exit_max_abs_diff": diff_masked,
        "numpy_loop_30_s_scaled": None if loop is None else loop["scaled_s"],
        "n_sondes": n,
        "n_steps": n_steps,
        "n_save": int(batch.n_save),
        "dt_s": float(batch.dt),
        "save_dt_s": float(batch.dt) * batch.n_inner,
        "fall_time_s_median": float(np.median(t_land)) if t_land.size else math.nan,
        "measured_fall_s_median": float(np.median([f.duration for f in batch.falls])),
        "landed": int(t_land.size),
        "release_z_m": [float(batch.release.z.min()), float(batch.release.z.max())],
        "max_abs_dz_vs_numpy_m": dz,
        "max_abs_dvz_vs_numpy_ms": dvz,
        "max_abs_dpos_vs_numpy_m": dpos,
        "max_abs_dvel_vs_numpy_ms": dvel,
        "max_abs_dtland_vs_numpy_s": dtl,
        "landed_alike": same_landed,
        "replay_s": warm,
        "numpy_s": npt,
        "numpy_loop": loop,
        "config": dict(quick=args.quick, model="point", dtype="float64", wind_w="aspen",
                       drag_law=law.as_dict(), z0_range=list(args.z0), seed=args.seed,
                       repeats=args.repeats, numpy_repeats=args.numpy_repeats,
                       inputs="dropjax.io.synthetic.synthetic_fall('control'), RD41, "
                              "height-dependent u, v per sonde"),
        "machine": info,
        "date": datetime.datetime.now().astimezone().isoformat(timespec="seconds"),
    }
    res["machine"]["loadavg_end"] = bl.machine_info().get("loadavg_1_5_15")
    res["total_wall_s"] = time.perf_counter() - t_start
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(res, indent=1))
    print(json.dumps({k: v for k, v in res.items() if not isinstance(v, (dict, list))}, indent=1))
    return res


if __name__ == "__main__":
    main()
