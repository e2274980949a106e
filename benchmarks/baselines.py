"""Baselines for the ensemble benchmark: the same physics without JAX.

- `numpy_ensemble`: classical RK4 vectorised over drops with NumPy (structure of
  arrays: each state component is a (n_drops,) vector), the same fixed step,
  saves, landing mask, bilinear field lookup and natural-spline coefficients as
  `dropjax.integrate.simulate_ensemble`. It reproduces dropjax to rounding
  (checked by the benchmark), so the comparison is the same work done by a
  competent hand-vectorised NumPy program.
- `solve_ivp_drop`: one drop with `scipy.integrate.solve_ivp` (adaptive RK45 by
  default), the right-hand side in scalar Python (`math`, the fastest natural way
  to write a per-drop RHS for solve_ivp), a terminal landing event and output at the
  2 Hz save times. The benchmark picks `rtol`/`atol` so that its error against a
  tight reference matches dropjax's RK4 error (matched accuracy).

`Problem` holds everything as plain floats / numpy arrays, built from the dropjax
objects once (`Problem.from_dropjax`), outside any timing.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np


@dataclasses.dataclass
class Problem:
    model: str                      # "point" | "alternative"
    mass: float
    area: float
    rho: float
    g: float
    cd: float
    inertia: float
    half_length: float
    # coefficient table (knots, values (3, n), spline second derivatives (3, n) or None)
    alpha: np.ndarray
    values: np.ndarray
    d2: np.ndarray | None
    # wind field, component-major and height-major: comp[c] is (nz * nt,), index iz * nt + it
    comp: np.ndarray
    nt: int
    nz: int
    t0: float
    dt_field: float
    z0: float
    dz: float
    # release
    z_rel: float
    vz_offset: float
    alpha0: float

    @classmethod
    def from_dropjax(cls, model_name, params, wind, release, interp="cubic"):
        from dropjax import aero

        itp = aero.prepare(params.aero, interp)
        f = lambda x: float(np.asarray(x))  # noqa: E731
        field = np.asarray(wind.field)  # (nz, nt, 3)
        nz, nt, _ = field.shape
        comp = np.ascontiguousarray(np.moveaxis(field, 2, 0).reshape(3, nz * nt))
        return cls(model=model_name, mass=f(params.mass), area=f(params.area), rho=f(params.air.rho),
                   g=f(params.g), cd=f(params.cd), inertia=f(params.inertia),
                   half_length=f(params.half_length), alpha=np.asarray(itp.alpha, float),
                   values=np.asarray(itp.values, float),
                   d2=None if itp.d2 is None else np.asarray(itp.d2, float), comp=comp, nt=nt,
                   nz=nz, t0=f(wind.t0), dt_field=f(wind.dt), z0=f(wind.z0), dz=f(wind.dz),
                   z_rel=f(release.z), vz_offset=f(release.vz_offset), alpha0=f(release.alpha0))

    def astype(self, dtype):
        """The same problem with the field and table in `dtype` (float32 runs)."""
        c = lambda a: None if a is None else np.asarray(a, dtype)  # noqa: E731
        return dataclasses.replace(self, comp=c(self.comp), alpha=c(self.alpha),
                                   values=c(self.values), d2=c(self.d2))


# --------------------------------------------------------------------------- NumPy, vectorised

def _wind(pb: Problem, t, z):
    ft = np.clip((t - pb.t0) / pb.dt_field, 0.0, pb.nt - 1.0)
    fz = np.clip((z - pb.z0) / pb.dz, 0.0, pb.nz - 1.0)
    it = np.minimum(ft.astype(np.intp), pb.nt - 2)
    iz = np.minimum(fz.astype(np.intp), pb.nz - 2)
    a = ft - it
    b = fz - iz
    i00 = iz * pb.nt + it
    i10 = i00 + pb.nt
    out = []
    for c in pb.comp:
        lo = c[i00] + a * (c[i00 + 1] - c[i00])
        hi = c[i10] + a * (c[i10 + 1] - c[i10])
        out.append(lo + b * (hi - lo))
    return out


def _coeffs(pb: Problem, alpha):
    x = pb.alpha
    a = np.clip(alpha, x[0], x[-1])
    i = np.clip(np.searchsorted(x, a, side="right"), 1, x.shape[0] - 1)
    x0, x1 = x[i - 1], x[i]
    h = x1 - x0
    t = (a - x0) / h
    out = []
    for k in range(3):
        y0, y1 = pb.values[k, i - 1], pb.values[k, i]
        v = y0 + t * (y1 - y0)
        if pb.d2 is not None:
            m0, m1 = pb.d2[k, i - 1], pb.d2[k, i]
            v = v + (h * h / 6.0) * ((t**3 - t) * m1 + ((1 - t) ** 3 - (1 - t)) * m0)
        out.append(v)
    return out


def _rhs(pb: Problem, t, s):
    """dy/dt for all drops; s is a list of (n,) arrays (SoA)."""
    u, v, w = _wind(pb, t, s[2])
    mx, my, mz = u - s[3], v - s[4], w - s[5]
    speed = np.sqrt(mx * mx + my * my + mz * mz)
    if pb.model == "point":
        k = 0.5 * pb.rho * pb.area * pb.cd / pb.mass * speed
        return [s[3], s[4], s[5], k * mx, k * my, k * mz - pb.g]
    vxz = np.sqrt(mx * mx + mz * mz)
    phi = np.arctan2(mx, mz)
    alpha = np.arctan2(np.sin(s[6] - phi), np.cos(s[6] - phi))
    cd, cl, ct = _coeffs(pb, alpha)
    q = 0.5 * pb.rho * pb.area / pb.mass
    kd = q * cd * speed
    kl = q * cl * vxz
    domega = 0.5 * pb.rho * pb.area * pb.half_length * vxz * vxz * ct / pb.inertia
    return [s[3], s[4], s[5], kd * mx - kl * mz, kd * my, kd * mz + kl * mx - pb.g, s[7], domega]


def numpy_ensemble(pb: Problem, release_times, dt: float, n_inner: int, n_save: int,
                   dtype=np.float64):
    """RK4 over all drops at once; returns saved states (n_drops, n_save, n_state) and t_land."""
    tr = np.asarray(release_times, dtype)
    n = tr.shape[0]
    dt = dtype(dt)
    zeros = np.zeros(n, dtype)
    u, v, w = _wind(pb, tr, zeros + pb.z_rel)
    s = [zeros.copy(), zeros.copy(), zeros + pb.z_rel, u, v, w + pb.vz_offset]
    if pb.model == "alternative":
        # the relative wind at release is (0, 0, -vz_offset)
        phi = np.arctan2(zeros, zeros - pb.vz_offset)
        s += [phi + pb.alpha0, zeros.copy()]
    s = [np.asarray(c, dtype) for c in s]
    out = np.empty((n_save, len(s), n), dtype)
    landed = np.zeros(n, bool)
    t_land = np.full(n, np.inf, dtype)
    k = 0
    for i in range(n_save):
        out[i] = s
        for _ in range(n_inner):
            tau = k * dt
            t = tr + tau
            k1 = _rhs(pb, t, s)
            k2 = _rhs(pb, t + 0.5 * dt, [a + 0.5 * dt * b for a, b in zip(s, k1)])
            k3 = _rhs(pb, t + 0.5 * dt, [a + 0.5 * dt * b for a, b in zip(s, k2)])
            k4 = _rhs(pb, t + dt, [a + dt * b for a, b in zip(s, k3)])
            new = [a + (dt / 6.0) * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
                   for a, b1, b2, b3, b4 in zip(s, k1, k2, k3, k4)]
            hit = ~landed & (new[2] <= 0.0)
            if hit.any():
                frac = np.clip(s[2][hit] / (s[2][hit] - new[2][hit]), 0.0, 1.0)
                t_land[hit] = tau + frac * dt
            keep = ~landed
            s = [np.where(keep, b, a) for a, b in zip(s, new)]
            landed |= hit
            k += 1
    return np.moveaxis(out, 2, 0), t_land


# --------------------------------------------------------------------------- solve_ivp, per drop

def _scalar_rhs(pb: Problem, t_release: float):
    # memoryviews index to python floats (fast scalar access, no copy of the field)
    comp_u, comp_v, comp_w = (memoryview(np.ascontiguousarray(c, np.float64)) for c in pb.comp)
    nt, nz, t0, dtf, z0, dz = pb.nt, pb.nz, pb.t0, pb.dt_field, pb.z0, pb.dz
    alpha_k = pb.alpha.tolist()
    vals = [r.tolist() for r in pb.values]
    d2 = None if pb.d2 is None else [r.tolist() for r in pb.d2]
    n_k = len(alpha_k)
    rho, area, mass, g = pb.rho, pb.area, pb.mass, pb.g
    q = 0.5 * rho * area / mass
    qt = 0.5 * rho * area * pb.half_length / pb.inertia
    kcd = q * pb.cd
    point = pb.model == "point"
    import bisect

    def wind(t, z):
        ft = min(max((t - t0) / dtf, 0.0), nt - 1.0)
        fz = min(max((z - z0) / dz, 0.0), nz - 1.0)
        it = min(int(ft), nt - 2)
        iz = min(int(fz), nz - 2)
        a, b = ft - it, fz - iz
        i00 = iz * nt + it
        i10 = i00 + nt
        res = []
        for c in (comp_u, comp_v, comp_w):
            lo = c[i00] + a * (c[i00 + 1] - c[i00])
            hi = c[i10] + a * (c[i10 + 1] - c[i10])
            res.append(lo + b * (hi - lo))
        return res

    def coeffs(al):
        a = min(max(al, alpha_k[0]), alpha_k[-1])
        i = min(max(bisect.bisect_right(alpha_k, a), 1), n_k - 1)
        x0, x1 = alpha_k[i - 1], alpha_k[i]
        h = x1 - x0
        t = (a - x0) / h
        res = []
        for k in range(3):
            v = vals[k][i - 1] + t * (vals[k][i] - vals[k][i - 1])
            if d2 is not None:
                v += (h * h / 6.0) * ((t**3 - t) * d2[k][i]
                                      + ((1 - t) ** 3 - (1 - t)) * d2[k][i - 1])
            res.append(v)
        return res

    def rhs(tau, y):
        u, v, w = wind(t_release + tau, y[2])
        mx, my, mz = u - y[3], v - y[4], w - y[5]
        speed = math.sqrt(mx * mx + my * my + mz * mz)
        if point:
            k = kcd * speed
            return [y[3], y[4], y[5], k * mx, k * my, k * mz - g]
        vxz = math.sqrt(mx * mx + mz * mz)
        phi = math.atan2(mx, mz)
        d = y[6] - phi
        alpha = math.atan2(math.sin(d), math.cos(d))
        cd, cl, ct = coeffs(alpha)
        kd, kl = q * cd * speed, q * cl * vxz
        return [y[3], y[4], y[5], kd * mx - kl * mz, kd * my, kd * mz + kl * mx - g, y[7],
                qt * vxz * vxz * ct]

    return rhs, wind


def solve_ivp_drop(pb: Problem, t_release: float, t_save, method="RK45", rtol=1e-6, atol=1e-8):
    """One drop with solve_ivp; returns (states at `t_save` up to landing, NaN after; (n, n_state)),
    the landing time, and the number of RHS evaluations."""
    from scipy.integrate import solve_ivp

    rhs, wind = _scalar_rhs(pb, float(t_release))
    u, v, w = wind(float(t_release), pb.z_rel)
    y0 = [0.0, 0.0, pb.z_rel, u, v, w + pb.vz_offset]
    if pb.model == "alternative":
        y0 += [math.atan2(0.0, -pb.vz_offset) + pb.alpha0, 0.0]

    def ground(tau, y):
        return y[2]

    ground.terminal = True
    ground.direction = -1
    t_save = np.asarray(t_save, float)
    sol = solve_ivp(rhs, (0.0, float(t_save[-1])), y0, method=method, rtol=rtol, atol=atol,
                    t_eval=t_save, events=ground)
    out = np.full((t_save.shape[0], len(y0)), np.nan)
    out[: sol.y.shape[1]] = sol.y.T
    t_land = float(sol.t_events[0][0]) if sol.t_events[0].size else math.inf
    return out, t_land, sol.nfev


# --------------------------------------------------------------------------- shared helpers

def smooth_field(nt=65536, nz=120, dt=0.1, dz=5.0, z0=5.0, seed=0):
    """A random smooth wind field of the paper's size as numpy (nt, nz, 3), float64: a
    log-law mean (u* = 1.7 m/s, z0 = 0.03 m) plus Gaussian-filtered noise in time (about
    2.5 s correlation) with std 1.5, 1.0, 0.5 m/s for u, v, w. Not turbulence statistics,
    only a field with the paper's shape, smoothness and magnitudes, for timing."""
    rng = np.random.default_rng(seed)
    x = rng.standard_normal((nt, nz, 3)).astype(np.float32)
    f = np.fft.rfftfreq(nt, d=dt)[:, None, None]
    spec = np.fft.rfft(x, axis=0)
    spec *= np.exp(-((f / 0.2) ** 2)).astype(np.float32)
    x = np.fft.irfft(spec, n=nt, axis=0)
    x /= x.std(axis=(0, 1), keepdims=True)
    z = z0 + dz * np.arange(nz)
    mean = np.stack([1.7 / 0.4 * np.log(z / 0.03), 0.0 * z + 1.0, 0.0 * z], -1)
    return (mean[None] + np.array([1.5, 1.0, 0.5]) * x).astype(np.float64)


def paper_setup(name: str, uvw, dtype):
    """The benchmarks' drop: (model, SondeParams, GriddedWind, Release) for the paper's sonde in
    the tunnel's constant air, the field `uvw` (nt, nz, 3) on a 0.1 s x 5 m grid from 5 m, released
    at 600 m falling at the terminal speed of its model's CD (0.61, or CD(0) of the table)."""
    import jax.numpy as jnp

    from dropjax import aero, air, constants as C, fall, integrate, models, wind

    f = lambda x: jnp.asarray(x, dtype)  # noqa: E731
    p = models.SondeParams(mass=f(C.MASS), area=f(C.AREA), g=f(C.G),
                           air=air.ConstantAir(rho=f(C.RHO_TUNNEL), mu=f(1.8e-5)),
                           cd=f(C.CD_POINT), inertia=f(C.inertia("I1")),
                           half_length=f(C.HALF_LENGTH), aero=aero.load_table(dtype=dtype))
    g = wind.GriddedWind(f(uvw), f(0.0), f(0.1), f(5.0), f(5.0))
    vt = float(fall.terminal_speed(C.MASS, C.RHO_TUNNEL, C.AREA,
                                   C.CD_POINT if name == "point" else float(p.aero.cd[15])))
    rel = integrate.Release(z=f(600.0), vz_offset=f(-vt), alpha0=f(0.0))
    return models.get_model(name), p, g, rel


def sharded_program(local, mesh, params, wind, release_times, release, dt):
    """`local(params, wind, release_times, release, dt)` (one device's drops) over `mesh`, as
    `dropjax.sharding.simulate_sharded` runs it, but jitted here and returned with its placed
    arguments: `(fn, args)`, `fn(*args)` runs it. The benchmarks compare other integrators
    (today's code) and keep executables compiled ahead of time (`fn.lower(*args).compile()`)."""
    import jax
    from jax.sharding import NamedSharding
    from jax.sharding import PartitionSpec as P

    from dropjax import sharding

    fn = jax.jit(sharding._shard_map(local, mesh=mesh, in_specs=(P(), P(), P("drops"), P(), P()),
                                     out_specs=P("drops")))
    ps, gs, rels, dts = sharding.replicate((params, wind, release, dt), mesh)
    return fn, (ps, gs, sharding._global(release_times, NamedSharding(mesh, P("drops"))), rels,
                dts)


def timeit(fn, repeats: int, block=None):
    """Call `fn()` `repeats` times; wall and process-CPU seconds (min, median, all)."""
    import time

    walls, cpus = [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        out = fn()
        if block is not None:
            block(out)
        walls.append(time.perf_counter() - t0)
        cpus.append(time.process_time() - c0)
    return {"min": min(walls), "median": float(np.median(walls)), "cpu_min": min(cpus),
            "all": [round(w, 4) for w in walls]}


def machine_info():
    import os
    import platform

    info = {"cpus": os.cpu_count(), "platform": platform.platform(),
            "python": platform.python_version()}
    try:
        info["loadavg_1_5_15"] = [round(x, 2) for x in os.getloadavg()]
    except OSError:  # pragma: no cover
        pass
    try:
        import jax

        info["jax"] = jax.__version__
        info["devices"] = [str(d) for d in jax.devices()]
    except Exception:  # pragma: no cover
        pass
    return info
