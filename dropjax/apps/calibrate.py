"""`dropjax-calibrate`: fit the drag coefficient to (pseudo-)observations; sensitivities.

Examples:
    dropjax-calibrate                                   # target=scalar: point-model CD
    dropjax-calibrate target=table                      # CD(alpha) table of the alternative model
    dropjax-calibrate target=mass_ratio data=files data.path='/data/*QC.nc'
    dropjax-calibrate target=sensitivity                # d(profile)/d(inertia), d/d(CD knots)
    dropjax-calibrate optimizer=adam target.start=0.8

Writes into the Hydra run directory: `calibration.json` (target, status, fitted, true,
rel_err, iterations, final_loss, ...), `loss_curve.csv` and figures (`loss_curve.png`,
`table_fit.png` for the table). Exit status: 0 fitted, 2 bad configuration or input,
3 the optimisation diverged (calibration.json then says `"status": "diverged"` and holds
the last finite iterate).
"""

from __future__ import annotations

import dataclasses
import glob
import json
import logging
import math
import sys
import time
from pathlib import Path

import hydra
import numpy as np
from omegaconf import DictConfig, OmegaConf

log = logging.getLogger("dropjax.calibrate")

EXIT_BAD_INPUT = 2
EXIT_DIVERGED = 3


class Diverged(RuntimeError):
    """The optimisation diverged (calibration.json is written before this is raised)."""


def _plain(cfg) -> dict:
    return OmegaConf.to_container(cfg, resolve=True) if OmegaConf.is_config(cfg) else dict(cfg)


def _errors():
    from dropjax.simconfig import ConfigError

    return ConfigError


# --------------------------------------------------------------------------- experiment
def build_experiment(sim_cfg: dict, n_drops=None, t_first=None, t_last=None, duration=None,
                     alpha0=None):
    """The `simconfig.Simulation` of the `sim` config, with two extras: `wind.kind: gusts`
    (`calibrate.gust_wind`, covering the release times plus the fall) and
    `release.alpha0_spread_deg` (per-drop initial tilts). Keyword arguments override the
    ensemble (used for observations read from files)."""
    import jax.numpy as jnp

    from dropjax import calibrate as cal
    from dropjax.simconfig import ConfigError, build_simulation

    cfg = json.loads(json.dumps(sim_cfg))  # a deep, plain copy
    ens = cfg.setdefault("ensemble", {})
    for k, v in (("n_drops", n_drops), ("t_first", t_first), ("t_last", t_last),
                 ("duration", duration)):
        if v is not None:
            ens[k] = v
    wind = cfg.setdefault("wind", {})
    gridded = None
    if wind.get("kind") == "gusts":
        errs = []
        num = {}
        for k, d in (("ustar", 1.7), ("z0", 0.03), ("sigma_u", 3.0), ("sigma_v", 2.0),
                     ("sigma_w", 1.5)):
            try:
                num[k] = float(wind.get(k, d))
                if not (math.isfinite(num[k]) and num[k] >= 0):
                    raise ValueError
            except (TypeError, ValueError):
                errs.append(f"sim.wind.{k} = {wind.get(k)!r}: must be a number >= 0")
        if errs:
            raise ConfigError("invalid configuration:\n  " + "\n  ".join(errs))
        t_hi = float(ens.get("t_last") if ens.get("t_last") is not None else
                     float(ens.get("t_first", 0.0)) + 3600.0) + float(ens.get("duration", 80.0))
        z_top = float(cfg.get("release", {}).get("z", 600.0))
        dtype = cfg.get("integrator", {}).get("precision", "float64")
        gridded = cal.gust_wind(t_end=math.ceil(t_hi + 10.0), z_top=5.0 * math.ceil(z_top / 5.0),
                                seed=int(wind.get("seed", 0)), dtype=jnp.dtype(dtype),
                                **{k: num[k] for k in num})
        cfg["wind"] = {"kind": "gridded"}
    elif wind.get("kind") in ("gridded", "field"):
        gridded = _turbulent_field(cfg)
        cfg["wind"] = {"kind": "gridded"}
    sim = build_simulation(cfg, gridded_wind=gridded)
    rel_cfg = cfg.get("release", {}) or {}
    spread = float(rel_cfg.get("alpha0_spread_deg", 0.0) or 0.0)
    n = int(sim.release_times.shape[0])
    if alpha0 is not None:
        a0 = jnp.asarray(np.asarray(alpha0, float), sim.dt.dtype)
        sim = dataclasses.replace(sim, release=dataclasses.replace(sim.release, alpha0=a0))
    elif spread:
        base = float(rel_cfg.get("alpha0_deg", 0.0) or 0.0)
        a0 = np.radians(np.linspace(base - spread, base + spread, n) if n > 1 else [base])
        sim = dataclasses.replace(sim, release=dataclasses.replace(
            sim.release, alpha0=jnp.asarray(a0, sim.dt.dtype)))
    if gridded is not None:
        sim.meta["wind"] = "gusts" if wind.get("kind") == "gusts" else "turbulent field"
    return sim


def _turbulent_field(cfg: dict):
    """The turbulent field of a `field` node (dropjax-simulate's `wind=field` experiment),
    from the field cache (generated there on a miss), as a `GriddedWind`."""
    import os

    from dropjax.simconfig import ConfigError

    node = dict(cfg.get("field") or {})
    if not node:
        raise ConfigError("sim.wind.kind = 'gridded': needs a `field` node (the turbulent field "
                          "settings of dropjax-simulate's config)")
    from dropjax.wind import gridded_from_dataset
    from dropjax.windfield import FieldConfig, load_or_generate

    node.pop("_target_", None)
    try:
        fcfg = FieldConfig(**node)
    except Exception as err:  # FieldConfig validation names the setting
        raise ConfigError(f"field: {err}") from None
    cache = cfg.get("cache_dir")
    if not cache:
        try:
            from dropjax.apps.simulate import default_cache_dir

            cache = default_cache_dir()
        except ImportError:  # pragma: no cover
            cache = Path(os.environ.get("DROPJAX_CACHE_DIR") or Path.home() / ".cache" / "dropjax")
    ds = load_or_generate(fcfg, Path(cache))
    return gridded_from_dataset(ds, dtype=cfg.get("integrator", {}).get("precision", "float64"))


def _target(cfg: dict):
    from dropjax import calibrate as cal
    from dropjax.simconfig import ConfigError

    t = cfg["target"]
    kind = t.get("kind")
    if kind == "scalar":
        return cal.ScalarCD()
    if kind == "table":
        kw = {}
        for k, d in (("smooth_sigma", 0.005), ("ridge_sigma", 0.25), ("ridge_center", 0.61)):
            v = t.get(k, d)
            if not (isinstance(v, (int, float)) and not isinstance(v, bool) and v > 0):
                raise ConfigError(f"target.{k} = {v!r}: must be a positive number")
            kw[k] = float(v)
        return cal.TableCD(**kw)
    raise ConfigError(f"target.kind = {kind!r}: unknown; choose scalar, table, mass_ratio, "
                      "drag_law or sensitivity")


def _settings(cfg: dict):
    from dropjax import calibrate as cal

    o = dict(cfg.get("optimizer") or {})
    fields = {f.name for f in dataclasses.fields(cal.OptimizerSettings)}
    unknown = sorted(set(o) - fields)
    if unknown:
        raise _errors()(f"optimizer: unknown setting(s) {unknown}; known: {sorted(fields)}")
    for k in ("max_iter", "memory_size", "patience", "max_linesearch_steps"):
        if isinstance(o.get(k), float) and float(o[k]).is_integer():
            o[k] = int(o[k])
    return cal.OptimizerSettings(**o).validate()


def _true_table(cfg: dict, sim):
    from dropjax import aero

    true = cfg["target"].get("truth", "packaged")
    if true is None:
        return None
    if true == "packaged":
        return sim.params.aero
    return aero.load_table(path=str(true), dtype=sim.params.aero.cd.dtype)


def _start(cfg: dict, target, truth, sim):
    from dropjax.simconfig import ConfigError

    st = cfg["target"].get("start")
    if target.name == "scalar":
        try:
            x = float(st)
        except (TypeError, ValueError):
            raise ConfigError(f"target.start = {st!r}: must be a positive number") from None
        if not (math.isfinite(x) and x > 0):
            raise ConfigError(f"target.start = {st!r}: must be a positive number")
        return np.asarray(x)
    st = dict(st or {"kind": "constant", "value": 0.61})
    ref = np.asarray((truth if truth is not None else sim.params.aero).cd, float)
    if st.get("kind") == "constant":
        v = float(st.get("value", 0.61))
        out = np.full_like(ref, v)
    elif st.get("kind") == "scaled":
        out = ref * float(st.get("scale", 1.0)) + float(st.get("offset", 0.0))
    else:
        raise ConfigError(f"target.start.kind = {st.get('kind')!r}: choose 'constant' or 'scaled'")
    if not (np.all(np.isfinite(out)) and np.all(out > 0)):
        raise ConfigError(f"target.start = {st}: gives non-positive CD knots")
    return out


def _observations(cfg: dict, target, sim_cfg: dict):
    """(sim, obs, truth_params, truth_traj): synthetic from the config, or read from a file."""
    import xarray as xr

    from dropjax import calibrate as cal
    from dropjax.simconfig import ConfigError

    data = cfg["data"]
    kind = data.get("kind")
    sp, sv = data.get("sigma_pos", 1.0), data.get("sigma_vel", 0.2)
    if kind == "synthetic":
        sim = build_experiment(sim_cfg)
        truth = None
        tv = cfg["target"].get("truth")
        if target.name == "scalar":
            if tv is None:
                raise ConfigError("target.truth = null: synthetic data need a true CD")
            try:
                tv = float(tv)
            except (TypeError, ValueError):
                raise ConfigError(f"target.truth = {tv!r}: must be a number") from None
            if not (math.isfinite(tv) and tv > 0):
                raise ConfigError(f"target.truth = {tv!r}: must be a positive number")
            truth = target.apply(sim.params, sim.params.cd * 0 + tv)
        else:
            tab = _true_table(cfg, sim)
            if tab is None:
                raise ConfigError("target.truth = null: synthetic data need a true table")
            truth = target.apply(sim.params, tab.cd)
        obs, traj = cal.synthetic_observations(sim, truth, float(sp), float(sv),
                                               seed=int(data.get("seed", 0)))
        return sim, obs, truth, traj
    if kind == "files":
        path = data.get("path")
        if not path or path == "???":
            raise ConfigError("data.path: missing; give a trajectories.nc file")
        p = Path(str(path))
        if not p.is_file():
            raise ConfigError(f"data.path = {str(path)!r}: no such file")
        try:
            ds = xr.open_dataset(p)
        except Exception as err:  # netCDF4 raises OSError and others
            raise ConfigError(f"data.path = {str(path)!r}: cannot read netCDF ({err})") from None
        with ds:
            ds = ds.load()
        stride = int(data.get("sample_stride", 1))
        obs = cal.observations_from_dataset(ds, float(sp), float(sv), sample_stride=stride)
        rt = obs.release_times
        save_dt = float(obs.t[1] - obs.t[0])
        sim_cfg = json.loads(json.dumps(sim_cfg))
        sim_cfg.setdefault("integrator", {})["save_dt"] = save_dt
        alpha0 = None
        if "alpha" in ds.variables and target.name == "table":
            alpha0 = np.radians(np.asarray(ds["alpha"].values, float)[:, 0])
        sim = build_experiment(sim_cfg, n_drops=int(rt.size), t_first=float(rt.min()),
                               t_last=float(rt.max()), duration=float(obs.t[-1]), alpha0=alpha0)
        sim = dataclasses.replace(sim, release_times=sim.release_times * 0 + rt)
        return sim, obs, None, None
    raise ConfigError(f"data.kind = {kind!r}: choose 'synthetic' or 'files'")


# --------------------------------------------------------------------------- output
def _write_json(path: Path, obj: dict) -> Path:
    tmp = path.with_name("." + path.name + ".tmp")
    tmp.write_text(json.dumps(obj, indent=2, allow_nan=False, default=_json_default) + "\n")
    tmp.replace(path)
    return path


def _json_default(x):
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    raise TypeError(f"not JSON serialisable: {type(x)}")


def _finite(x):
    """JSON-safe: NaN/inf become None."""
    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_finite(v) for v in x]
    if isinstance(x, np.ndarray):
        return _finite(x.tolist())
    if isinstance(x, (float, np.floating)):
        return float(x) if math.isfinite(float(x)) else None
    return x


def _loss_curve(out_dir: Path, cfg: dict, res, figures: bool) -> list[str]:
    files = []
    name = cfg["output"].get("loss_curve", "loss_curve.csv")
    lines = ["iteration,loss,grad_norm"] + [f"{i},{v!r},{g!r}" for i, (v, g) in
                                            enumerate(zip(res.history, res.grad_norm, strict=True))]
    (out_dir / name).write_text("\n".join(lines) + "\n")
    files.append(name)
    if figures and res.history:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        h = np.asarray(res.history, float)
        fig, ax = plt.subplots(figsize=(5, 3.2))
        ok = np.isfinite(h)
        ax.semilogy(np.flatnonzero(ok), h[ok] - min(h[ok].min(), res.loss) + 1e-12, "o-", ms=3)
        ax.set_xlabel("iteration")
        ax.set_ylabel("loss - final loss (per sample)")
        ax.set_title(f"{cfg['target']['kind']}: {res.status}, final loss {res.loss:.6g}")
        fig.tight_layout()
        fig.savefig(out_dir / "loss_curve.png", dpi=110)
        plt.close(fig)
        files.append("loss_curve.png")
    return files


def _table_figure(out_dir: Path, table, fitted, start, true, diag: dict, std, interp) -> str:
    import jax.numpy as jnp
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from dropjax import calibrate as cal

    knots = np.asarray(diag["knots_deg"])
    a = np.linspace(knots[0], knots[-1], 301)
    w = cal.spline_basis(table, jnp.asarray(np.radians(a), table.alpha.dtype), interp)
    fig, (ax, ax2) = plt.subplots(2, 1, figsize=(6.5, 6), sharex=True,
                                  gridspec_kw={"height_ratios": [2.2, 1]})
    if true is not None:
        ax.plot(a, w @ true, "k-", lw=1.5, label="true")
    ax.plot(a, w @ start, "C7--", lw=1, label="start")
    ax.plot(a, w @ fitted, "C3-", lw=1.2, label="fitted")
    ax.errorbar(knots, fitted, yerr=2 * np.asarray(std), fmt="o", color="C3", ms=3, capsize=2,
                label="fitted knots +-2 posterior std")
    con = np.asarray(diag["resolution"]) >= diag["resolution_threshold"]
    if con.any():
        ax.axvspan(knots[con].min() - 2.5, knots[con].max() + 2.5, color="C2", alpha=0.12,
                   label="constrained knots")
    ax.set_ylabel("whole-system CD")
    ax.set_ylim(0.3, 1.0)
    ttl = "CD(alpha) calibration"
    if diag.get("rms_visited") is not None:
        ttl += f": RMS over visited angles {diag['rms_visited']:.4f}"
    ax.set_title(ttl, fontsize=10)
    ax.legend(fontsize=7, loc="upper center")
    vis = np.asarray(diag["visit_fraction"])
    ax2.bar(knots, vis, width=4, color="C0", alpha=0.6, label="visit fraction")
    ax2.set_yscale("log")
    ax2.set_ylim(1e-4, 1)
    ax2.set_ylabel("visits (fraction)")
    ax3 = ax2.twinx()
    ax3.plot(knots, np.clip(diag["resolution"], 0, 1), "C1o-", ms=3, label="resolution diag(R)")
    ax3.set_ylim(0, 1.05)
    ax3.set_ylabel("data share diag(R)")
    ax2.set_xlabel("angle of attack (deg)")
    fig.tight_layout()
    fig.savefig(out_dir / "table_fit.png", dpi=110)
    plt.close(fig)
    return "table_fit.png"


# --------------------------------------------------------------------------- runs
def run(cfg, out_dir: Path) -> dict:
    """Run the configured task and write its outputs into `out_dir`. Returns the summary
    written to the JSON file. Raises `ConfigError`/`CalibrationError` (bad input) or
    `Diverged` (after writing the JSON)."""
    logging.getLogger("jax._src.xla_bridge").setLevel(logging.WARNING)
    import jax

    c = _plain(cfg)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    if c["sim"].get("integrator", {}).get("precision", "float64") == "float64":
        jax.config.update("jax_enable_x64", True)
    kind = c["target"].get("kind")
    if kind == "mass_ratio":
        return run_mass_ratio(c, out_dir)
    if kind == "drag_law":
        return run_drag_law(c, out_dir)
    if kind == "sensitivity":
        return run_sensitivity(c, out_dir)
    return run_fit(c, out_dir)


def run_fit(c: dict, out_dir: Path) -> dict:
    """Targets scalar and table: observations, fit, identifiability, outputs."""
    import jax.numpy as jnp

    from dropjax import calibrate as cal

    target = _target(c)
    settings = _settings(c)
    sim_cfg = json.loads(json.dumps(c["sim"]))
    if target.model != sim_cfg.get("model", {}).get("name"):
        raise _errors()(f"target.kind = {target.name!r} calibrates the {target.model} model, but "
                        f"sim.model.name = {sim_cfg.get('model', {}).get('name')!r}")
    t0 = time.perf_counter()
    sim, obs, truth, traj = _observations(c, target, sim_cfg)
    t_obs = time.perf_counter() - t0
    spec, prob = cal.build_problem(sim, obs, target, checkpoint=bool(c.get("checkpoint", True)))
    true_vals = None if truth is None else np.asarray(target.get(truth), float)
    start = _start(c, target, None if truth is None else truth.aero, sim)
    log.info("target=%s model=%s  %d drops, %d valid samples, noise %.3g m / %.3g m/s; "
             "optimizer=%s", target.name, sim.model.name, obs.n_drops, obs.n_valid,
             obs.sigma_pos, obs.sigma_vel, settings.name)
    res = cal.fit(prob, spec, start, settings, log=log.info)
    log.info("%s after %d iterations (%s); loss %.8g; fit %.2f s (compile %.2f s)", res.status,
             res.iterations, res.message, res.loss, res.elapsed_s, res.compile_s)
    fitted = res.phys
    out = dict(target=target.name, status=res.status, message=res.message,
               model=sim.model.name, optimizer=settings.name,
               fitted=fitted.tolist() if fitted.ndim else float(fitted),
               true=None if true_vals is None else (true_vals.tolist() if true_vals.ndim
                                                     else float(true_vals)),
               start=start.tolist() if start.ndim else float(start))
    rel = None if true_vals is None else (fitted - true_vals) / true_vals
    out["rel_err"] = None if rel is None else (rel.tolist() if rel.ndim else float(rel))
    out.update(iterations=res.iterations, final_loss=res.loss,
               loss_at_truth=None, n_drops=obs.n_drops, n_valid_samples=obs.n_valid,
               sigma_pos_m=obs.sigma_pos, sigma_vel_ms=obs.sigma_vel,
               data=c["data"].get("kind"), checkpoint=spec.checkpoint,
               timing_s=dict(observations=round(t_obs, 3), compile=round(res.compile_s, 3),
                             fit=round(res.elapsed_s, 3)))
    if truth is not None:
        out["loss_at_truth"] = float(cal.loss(jnp.asarray(true_vals, sim.dt.dtype), prob, spec))
    if res.status != "diverged":
        info = cal.information(jnp.asarray(fitted, sim.dt.dtype), prob, spec)
        out["posterior_std"] = info["std"].tolist() if fitted.ndim else float(info["std"][0])
        if target.name == "scalar":
            out["posterior_rel_std"] = float(info["std"][0] / fitted)
        else:
            tr = traj
            if tr is None:  # files: the angles the fitted model visits
                tr = cal.simulate(sim.model, target.apply(sim.params, jnp.asarray(fitted)),
                                  sim.wind, prob.release_times, sim.release, sim.dt, sim.n_inner,
                                  spec.n_save, sim.interp)
            visits = cal.visited_alpha(tr, obs.valid)
            tab = truth.aero if truth is not None else dataclasses.replace(
                sim.params.aero, cd=jnp.asarray(fitted))
            thr = float(c["target"].get("resolution_threshold", 0.5))
            diag = cal.table_diagnostics(tab if truth is not None else None, fitted, start, visits,
                                         dict(info, knots=np.asarray(sim.params.aero.alpha)),
                                         sim.interp, thr)
            diag["explanation"] = _explain(diag)
            out["table"] = diag
            for k in ("rms_visited", "rms_constrained_knots", "max_abs_visited"):
                if k in diag:
                    out[k] = diag[k]
            if c["output"].get("figures", True):
                _table_figure(out_dir, tab, fitted, start, true_vals, diag, info["std"], sim.interp)
    files = _loss_curve(out_dir, c, res, bool(c["output"].get("figures", True)))
    out["files"] = files + (["table_fit.png"] if "table" in out and c["output"].get("figures", True)
                            else [])
    out["loss_history"] = res.history
    path = _write_json(out_dir / c["output"].get("json", "calibration.json"), _finite(out))
    log.info("wrote %s", path)
    if res.status == "diverged":
        raise Diverged(f"optimisation diverged: {res.message}; {path} holds the last finite "
                       "iterate")
    return out


def _explain(diag: dict) -> str:
    knots = np.asarray(diag["knots_deg"])
    con = np.asarray(diag["constrained_knots_deg"])
    vis = np.asarray(diag["visits"])
    a = diag["alpha_visited_deg"]
    if con.size == 0:
        return "no knot is constrained by the data: the fit is the smoothness prior's"
    no_data = knots[vis == 0]
    few = [k for k in diag["unconstrained_knots_deg"] if k not in set(no_data.tolist())]
    txt = (f"The sondes visit alpha from {a['min']:.1f} to {a['max']:.1f} deg (1-99 % range "
           f"{a['p01']:.1f} to {a['p99']:.1f}, median {a['p50']:.1f}). Knots {con.min():.0f} to "
           f"{con.max():.0f} deg are constrained: the data give at least "
           f"{diag['resolution_threshold']:.0%} of each (diag of the resolution matrix "
           "R = H^-1 F). ")
    if no_data.size:
        txt += (f"{no_data.size} knots ({', '.join(f'{k:.0f}' for k in no_data)} deg) have no "
                "sample within half a knot spacing: CD there changes nothing the sondes measure, "
                "so it is set by the priors alone (the smoothness prior continues the "
                "constrained part; the weak ridge pulls it toward target.ridge_center). ")
    if few:
        txt += (f"Knots {', '.join(f'{k:.0f}' for k in few)} deg are visited only briefly (the "
                "decaying tilt at release, gusts) or sit where the spline's basis overlaps "
                "better-observed neighbours: the data determine less than half of them.")
    return txt


def run_mass_ratio(c: dict, out_dir: Path) -> dict:
    """Target (c): K = m / (CD A) from fall rates (synthetic profile or ASPEN QC files)."""
    from dropjax import calibrate as cal
    from dropjax.simconfig import ConfigError

    t = c["target"]
    data = c["data"]
    kw = dict(density=t.get("density", "moist"), skip_s=float(t.get("skip_s", 10.0)),
              min_speed=float(t.get("min_speed", 2.0)), use_accel=bool(t.get("use_accel", False)))
    sondes, rejected = [], []
    if data.get("kind") == "synthetic":
        prof = dict(data.get("profile") or {})
        n = int(prof.pop("n_sondes", 1))
        seed = int(data.get("seed", 0))
        for i in range(n):
            sondes.append((f"synthetic-{i}", cal.synthetic_fall_profile(seed=seed + i, **prof)))
    elif data.get("kind") == "files":
        path = data.get("path")
        if not path or path == "???":
            raise ConfigError("data.path: missing; give ASPEN QC files (a file, a folder or a "
                              "glob)")
        p = Path(str(path))
        files = sorted(p.glob("**/*QC.nc")) if p.is_dir() else [Path(f) for f in
                                                                 sorted(glob.glob(str(path)))]
        if not files:
            raise ConfigError(f"data.path = {str(path)!r}: no file matches")
        from dropjax.io import read_qc

        for f in files:
            try:
                sondes.append((str(f), read_qc(f)))
            except ValueError as err:
                rejected.append(dict(file=str(f), reason=str(err)))
                log.warning("rejected %s: %s", f, err)
    else:
        raise ConfigError(f"data.kind = {data.get('kind')!r}: choose 'synthetic' or 'files'")
    rows = []
    for name, ds in sondes:
        try:
            r = cal.mass_ratio_from_dataset(ds, **kw)
        except cal.CalibrationError as err:
            rejected.append(dict(file=name, reason=str(err)))
            log.warning("rejected %s: %s", name, err)
            continue
        r["file"] = name
        if "K_true" in ds.attrs:
            r["K_true"] = float(ds.attrs["K_true"])
            r["rel_err"] = r["K_fit"] / r["K_true"] - 1.0
        rows.append(r)
        log.info("%s: K_fit %.4f +- %.4f kg m-2, nominal %.4f (ratio %.4f, effective CD %.4f)",
                 Path(name).name, r["K_fit"], r["K_std"], r["K_nominal"], r["ratio"],
                 r["cd_effective"])
    if not rows:
        raise cal.CalibrationError("no sonde gave a fit: "
                                   + "; ".join(x["reason"] for x in rejected))
    kf = np.array([r["K_fit"] for r in rows])
    combined = {}
    for typ in sorted({_sonde_type(r) for r in rows}):
        rr = [r for r in rows if _sonde_type(r) == typ]
        k = np.array([r["K_fit"] for r in rr])
        ratio = np.array([r["ratio"] for r in rr])
        comb = dict(n=len(rr), K_mean=float(k.mean()),
                    K_sem=float(k.std(ddof=1) / np.sqrt(k.size)) if k.size > 1 else rr[0]["K_std"],
                    K_nominal=rr[0]["K_nominal"], ratio_mean=float(ratio.mean()),
                    ratio_std=float(ratio.std(ddof=1)) if k.size > 1 else None,
                    cd_effective_mean=float(np.mean([r["cd_effective"] for r in rr])))
        if all("K_true" in r for r in rr):
            comb["K_true"] = rr[0]["K_true"]
            comb["rel_err"] = comb["K_mean"] / comb["K_true"] - 1.0
        combined[typ] = comb
        log.info("%s: %d sondes, K = %.4f +- %.4f kg m-2 (nominal %.4f, ratio %.4f)", typ,
                 comb["n"], comb["K_mean"], comb["K_sem"], comb["K_nominal"], comb["ratio_mean"])
    one = len(rows) == 1
    trues = [r.get("K_true") for r in rows]
    errs = [r.get("rel_err") for r in rows]
    out = dict(target="mass_ratio", status="converged", message="closed-form least squares",
               fitted=float(kf[0]) if one else kf.tolist(),
               true=trues[0] if one else trues, rel_err=errs[0] if one else errs,
               iterations=1, final_loss=float(np.mean([r["rms_residual"] ** 2 for r in rows]) / 2),
               nominal=[r["K_nominal"] for r in rows], combined=combined, sondes=rows,
               rejected=rejected, settings=kw,
               note="K = m / (CD A) in kg m-2; per sonde type, combined = the mean of the sondes "
                    "and its standard error from their scatter; final_loss = mean squared "
                    "fall-speed residual / 2 (m2 s-2)")
    path = _write_json(out_dir / c["output"].get("json", "calibration.json"), _finite(out))
    log.info("wrote %s", path)
    return out


def run_drag_law(c: dict, out_dir: Path) -> dict:
    """Target (e): the drag law of measured sondes through the replay (`dropjax.replay`),
    per sonde type; drag_law.yaml, the closed-form check, held-out scores."""
    from dropjax import io, replay
    from dropjax.calibrate import CalibrationError
    from dropjax.simconfig import Checker, ConfigError
    from dropjax.sounding import FallSettings

    ck = Checker(c)
    path = c["data"].get("path")
    if c["data"].get("kind") != "files" or path in (None, "", "???"):
        ck.errors.append(f"data.path = {path!r}: target=drag_law needs measured files "
                         "(data=files data.path='<file | folder | glob>' or a list)")
    model = ck.choice("target.model", ("point", "alternative"))
    re_ref = ck.number("target.re_ref")
    n_beta = ck.number("target.min_sondes_beta")
    hum = ck.choice("target.fall.humidity", ("dry", "moist"))
    per_sonde = bool(c["target"].get("per_sonde", False))
    sonde_sd = ck.number("target.sonde_sd", 0.05)
    fs = FallSettings(skip_start_s=ck.number("target.fall.skip_start_s", allow_zero=True),
                      min_fall_speed=ck.number("target.fall.min_fall_speed", allow_zero=True),
                      min_samples=int(ck.number("target.fall.min_samples") or 1),
                      humidity=hum, dz=ck.number("target.fall.dz"))
    ck.fail_if_any()
    del ConfigError
    batch = io.read_batch(path, mixed="keep")
    rejected = [dict(file=e.path, reason=e.reason, code=e.code) for e in batch.errors]
    log.info("%d sondes read (%d rejected); fitting the drag law per sonde type through the "
             "replay", len(batch.sondes), len(rejected))
    fits, rej = replay.fit_types(
        batch.sondes, settings=fs, model=model, re_ref=re_ref, min_sondes_beta=int(n_beta),
        per_sonde=per_sonde, sonde_sd=sonde_sd,
        progress=lambda typ, it, loss, s, b: log.info("  %s: iteration %d, loss %.4f m2/s2, "
                                                       "cd_scale %.4f, beta %.4f", typ, it,
                                                       loss, s, b))
    rejected += [dict(file=f, reason=r, code=k) for f, r, k in rej]
    if not fits:
        raise CalibrationError("target=drag_law: no sonde type with a usable fall: "
                               + "; ".join(f"{x['file']}: {x['reason']}" for x in rejected))
    lf = replay.law_file(fits, source=f"dropjax-calibrate target=drag_law data.path={path}",
                         density=fs.humidity)
    law_path = lf.write(out_dir / c["output"].get("drag_law", "drag_law.yaml"))
    types = {}
    for typ, (f, b) in fits.items():
        cf = replay.closed_form_fit(b, re_ref=re_ref, reynolds=f.reynolds)
        before, after = (replay.compare(b, replay.fly(b, law))["summary"]
                         for law in (None, f.law()))
        types[typ] = dict(n_sondes=b.n, replay_fit=f.as_dict(), closed_form_fit=cf,
                          agreement=replay.agreement(f.as_dict(), cf),
                          fit_sondes_aspen=before, fit_sondes_fitted=after)
        log.info("%s (%d sondes): cd_scale %.4f +- %.4f, beta %.3f +- %.3f (closed form %.4f, "
                 "%.3f); fit sondes vz RMS %.3f -> %.3f m/s", typ, b.n, f.cd_scale, f.se[0],
                 f.beta, f.se[1], cf["cd_scale"], cf["beta"], before["vz_rms_ms"],
                 after["vz_rms_ms"])
    heldout = None
    hold = c["target"].get("holdout")
    if hold:
        hb = io.read_batch(hold, mixed="keep")
        b = replay.build_batch(hb.sondes, model=model, settings=fs)
        res = {name: replay.compare(b, replay.fly(b, law)) for name, law in
               (("aspen", None), ("fitted", lf))}
        heldout = {name: {"summary": r["summary"], "bands": r["bands"]}
                   for name, r in res.items()}
        heldout["files"] = [f.source for f in b.falls]
        heldout["rejected"] = [dict(file=e.path, reason=e.reason) for e in hb.errors] + \
            [dict(file=s, reason=r) for s, r, _ in b.rejected]
        log.info("held out (%d sondes, never fitted): vz RMS %.3f -> %.3f m/s, median "
                 "|fall-time error| %.2f -> %.2f %%", b.n, res["aspen"]["summary"]["vz_rms_ms"],
                 res["fitted"]["summary"]["vz_rms_ms"],
                 res["aspen"]["summary"]["fall_time_abs_err_pct_median"],
                 res["fitted"]["summary"]["fall_time_abs_err_pct_median"])
    status = "converged" if all(f.status == "converged" for f, _ in fits.values()) else \
        "; ".join(f"{t}: {f.status}" for t, (f, _) in fits.items())
    out = dict(target="drag_law", status=status, drag_law_file=str(law_path),
               fitted={t: {"cd_scale": v["replay_fit"]["cd_scale"], "beta": v["replay_fit"]["beta"]}
                       for t, v in types.items()},
               final_loss=float(np.mean([f.loss for f, _ in fits.values()])),
               iterations=int(sum(f.iterations for f, _ in fits.values())),
               types=types, heldout=heldout, rejected=rejected,
               note="CD_eff = CD_file x cd_scale x (Re / re_ref)^beta; the replay fit minimises "
                    "the mean over sondes of each sonde's mean squared vz residual at the same "
                    "height; covariances clustered by sonde")
    path_json = _write_json(out_dir / c["output"].get("json", "calibration.json"), _finite(out))
    log.info("wrote %s and %s", law_path, path_json)
    return out


def _sonde_type(r: dict) -> str:
    return f"m={r['mass_kg']:g} kg, A={r['chute_area_m2']:g} m2, CD={r['drag_coef']:g}"


def run_sensitivity(c: dict, out_dir: Path) -> dict:
    """d(profile)/d(inertia) by a JVP and d(profile)/d(CD knots) by jacfwd, compared with
    the finite differences between inertia cases (own runs, or a dropjax-simulate sweep)."""
    import jax.numpy as jnp

    from dropjax import calibrate as cal
    from dropjax import constants as C

    t = c["target"]
    zg = np.arange(float(t.get("z_bottom", 20.0)), float(t.get("z_top", 580.0)) + 1e-9,
                   float(t.get("z_step", 6.0)))
    quantity = t.get("quantity", "vx")
    sweep = t.get("sweep_dir")
    sim_cfg = json.loads(json.dumps(c["sim"]))
    sweep_profiles = {}
    if sweep:
        sim_cfg, sweep_profiles = _read_sweep(Path(str(sweep)), zg, quantity)
    ref = t.get("reference", "I1")
    cases = list(t.get("cases", ["I2", "I3"]))
    mass = float(sim_cfg.get("sonde", {}).get("mass", C.MASS))
    dia = float(sim_cfg.get("sonde", {}).get("diameter", C.BODY_DIAMETER))
    hgt = float(sim_cfg.get("sonde", {}).get("height", C.BODY_HEIGHT))
    sim_cfg.setdefault("inertia", {}).update(case=ref, value=None)
    sim = build_experiment(sim_cfg)
    dtype = sim.dt.dtype
    args = (sim.model, sim.params, sim.wind, sim.release_times, sim.release, sim.dt,
            sim.n_inner, sim.n_save, zg)
    t0 = time.perf_counter()
    s_i = cal.sensitivity(*args, wrt="inertia", quantity=quantity, interp=sim.interp)
    t_jvp = time.perf_counter() - t0
    base = np.asarray(s_i["value"], float)
    dI = np.asarray(s_i["jac"], float)
    i_ref = C.inertia(ref, mass, dia, hgt)
    comp, fds = {}, {}
    for case in cases:
        i_c = C.inertia(case, mass, dia, hgt)
        p = dataclasses.replace(sim.params, inertia=jnp.asarray(i_c, dtype))
        tr = cal.simulate(sim.model, p, sim.wind, sim.release_times, sim.release, sim.dt,
                          sim.n_inner, sim.n_save, sim.interp)
        fd = np.asarray(cal.profile(tr, zg, quantity), float) - base
        pred = dI * (i_c - i_ref)
        fds[case] = fd
        row = _compare(fd, pred)
        # the linearisation degrades with time since release (pitch phase drift): by layer
        edges = np.linspace(zg[0], zg[-1] + 1e-9, 4)
        layers = []
        for lo, hi in zip(edges[:-1], edges[1:], strict=True):
            sel = (zg >= lo) & (zg < hi)
            cmp_ = _compare(fd[:, sel], pred[:, sel])
            layers.append(dict(z_m=[round(float(lo), 3), round(float(hi), 3)],
                               **{k: cmp_[k] for k in ("max_abs_fd", "rms_fd", "rel_rms_diff")}))
        row["by_layer"] = layers[::-1]
        row.update(inertia_kg_m2=i_c, delta_inertia=i_c - i_ref)
        if case in sweep_profiles and ref in sweep_profiles:
            sw = sweep_profiles[case] - sweep_profiles[ref]
            row["sweep"] = _compare(sw, pred)
            row["sweep"]["max_abs_sweep_minus_own_fd"] = float(np.nanmax(np.abs(sw - fd)))
        comp[case] = row
        log.info("%s - %s: max |FD| %.4f m/s, max |autodiff - FD| %.2e m/s", case, ref,
                 row["max_abs_fd"], row["max_abs_diff"])
    lin = []
    for step in t.get("linearity_steps", [1e-6, 1e-4, 1e-3, 1e-2]):
        di = float(step) * i_ref
        p = dataclasses.replace(sim.params, inertia=jnp.asarray(i_ref + di, dtype))
        tr = cal.simulate(sim.model, p, sim.wind, sim.release_times, sim.release, sim.dt,
                          sim.n_inner, sim.n_save, sim.interp)
        fd = np.asarray(cal.profile(tr, zg, quantity), float) - base
        row = _compare(fd, dI * di)
        lin.append(dict(rel_step=float(step), max_abs_fd=row["max_abs_fd"],
                        max_abs_diff=row["max_abs_diff"], rel_rms_diff=row["rel_rms_diff"]))
        log.info("linearity: dI/I = %g: rel RMS (autodiff - FD) / FD = %.3g", step,
                 row["rel_rms_diff"])
    out = dict(target="sensitivity", status="done", quantity=quantity, reference=ref,
               inertia_ref_kg_m2=i_ref,
               z_grid_m=[float(zg[0]), float(zg[-1]), float(zg[1] - zg[0])],
               n_drops=int(base.shape[0]), wind=sim.meta.get("wind"),
               d_profile_d_inertia=dict(max_abs=float(np.nanmax(np.abs(dI))),
                                        rms=float(np.sqrt(np.nanmean(dI**2))),
                                        units="m s-1 per kg m2"),
               cases=comp, linearity=lin, sweep_dir=str(sweep) if sweep else None,
               timing_s=dict(jvp=round(t_jvp, 3)))
    if t.get("table_jacobian", True) and sim.model.name == "alternative":
        t0 = time.perf_counter()
        s_t = cal.sensitivity(*args, wrt="cd_table", quantity=quantity, interp=sim.interp)
        jt = np.asarray(s_t["jac"], float)
        per_knot = np.sqrt(np.nanmean(jt**2, axis=(0, 1)))
        out["d_profile_d_cd_knots"] = dict(
            knots_deg=np.round(np.degrees(np.asarray(sim.params.aero.alpha, float)), 6).tolist(),
            rms_per_knot=per_knot.tolist(), units="m s-1 per unit CD",
            note="RMS over drops and heights of d(profile)/d(CD knot)")
        out["timing_s"]["jacfwd_table"] = round(time.perf_counter() - t0, 3)
    if c["output"].get("figures", True):
        _sensitivity_figure(out_dir, zg, comp, fds, dI, cases, ref, mass, dia, hgt, quantity)
        out["files"] = ["sensitivity.png"]
    path = _write_json(out_dir / "sensitivity.json", _finite(out))
    log.info("wrote %s", path)
    return out


def _compare(fd, pred) -> dict:
    ok = np.isfinite(fd) & np.isfinite(pred)
    d = (pred - fd)[ok]
    rms = lambda x: float(np.sqrt(np.mean(x**2)))  # noqa: E731
    return dict(max_abs_fd=float(np.max(np.abs(fd[ok]))),
                max_abs_pred=float(np.max(np.abs(pred[ok]))),
                max_abs_diff=float(np.max(np.abs(d))), rms_fd=rms(fd[ok]), rms_pred=rms(pred[ok]),
                rms_diff=rms(d), rel_rms_diff=rms(d) / max(rms(fd[ok]), 1e-300))


def _read_sweep(folder: Path, zg, quantity):
    """The I-case profiles of a dropjax-simulate multirun folder, and its experiment config."""
    import xarray as xr

    from dropjax.simconfig import ConfigError

    runs = sorted(p.parent for p in folder.glob("*/trajectories.nc"))
    if not runs:
        raise ConfigError(f"target.sweep_dir = {str(folder)!r}: no */trajectories.nc in it")
    profiles, cfg = {}, None
    for r in runs:
        with xr.open_dataset(r / "trajectories.nc") as ds:
            case = str(ds.attrs.get("inertia_case"))
            z = ds["z"].values
            if quantity in ds:
                q = ds[quantity].values
            else:
                q = np.hypot(ds["vx"].values, ds["vy"].values)
            if quantity == "alpha":
                q = np.radians(q)
        prof = np.full((z.shape[0], zg.size), np.nan)
        for i in range(z.shape[0]):
            ok = np.isfinite(z[i]) & np.isfinite(q[i])
            prof[i] = np.interp(zg, z[i][ok][::-1], q[i][ok][::-1])
        profiles[case] = prof
        run_cfg = r / ".hydra" / "config.yaml"
        if cfg is None and run_cfg.is_file():
            cfg = OmegaConf.to_container(OmegaConf.load(run_cfg), resolve=True)
    if cfg is None:
        raise ConfigError(f"target.sweep_dir = {str(folder)!r}: no .hydra/config.yaml in its runs")
    return cfg, profiles


def _sensitivity_figure(out_dir, zg, comp, fds, dI, cases, ref, mass, dia, hgt, quantity):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from dropjax import constants as C

    fig, axes = plt.subplots(1, len(cases), figsize=(3.6 * len(cases), 4.5), sharey=True,
                             squeeze=False)
    i_ref = C.inertia(ref, mass, dia, hgt)
    for ax, case in zip(axes[0], cases, strict=True):
        di = C.inertia(case, mass, dia, hgt) - i_ref
        ax.plot(fds[case][0], zg, "k-", lw=2.5, alpha=0.4, label="finite difference (runs)")
        ax.plot(dI[0] * di, zg, "C3-", lw=1.0, label="autodiff dq/dI x dI")
        row = comp[case]
        ax.set_title(f"{case} - {ref}: max |FD| {row['max_abs_fd']:.3f},\n"
                     f"max |AD - FD| {row['max_abs_diff']:.1e} m/s", fontsize=8)
        ax.set_xlabel(f"difference in {quantity} (m/s), drop 0")
        ax.legend(fontsize=7)
    axes[0][0].set_ylabel("height (m)")
    fig.tight_layout()
    fig.savefig(out_dir / "sensitivity.png", dpi=110)
    plt.close(fig)


# --------------------------------------------------------------------------- entry point
@hydra.main(version_base="1.3", config_path="pkg://dropjax.configs", config_name="calibrate")
def _main(cfg: DictConfig) -> float | None:
    from hydra.core.hydra_config import HydraConfig

    from dropjax.calibrate import CalibrationError

    out_dir = Path(HydraConfig.get().runtime.output_dir)
    try:
        summary = run(cfg, out_dir)
    except (CalibrationError, ValueError) as err:  # ConfigError and ObservationError too
        log.error("%s", err)
        print(f"dropjax-calibrate: {err}", file=sys.stderr)
        sys.exit(EXIT_BAD_INPUT)
    except Diverged as err:
        log.error("%s", err)
        print(f"dropjax-calibrate: {err}", file=sys.stderr)
        sys.exit(EXIT_DIVERGED)
    return summary.get("final_loss")


def _searchpath_override() -> str:
    """`hydra.searchpath=[file://.../configs/calibrate]`: the calibrate groups (target, data,
    optimizer) are package data of `dropjax.configs`, in an installed wheel as in a checkout."""
    from importlib import resources

    groups = Path(str(resources.files("dropjax.configs"))) / "calibrate"
    return f"hydra.searchpath=['file://{groups.as_posix()}']"


_VALUE_OPTIONS = {"--cfg", "-c", "--package", "-p", "--config-path", "-cp", "--config-name",
                  "-cn", "--config-dir", "-cd", "--experimental-rerun"}
_INFO_CHOICES = {"all", "config", "defaults", "defaults-tree", "plugins", "searchpath"}


def _with_searchpath(argv: list[str]) -> list[str]:
    """`argv` with the search-path override placed next to the other overrides (argparse
    takes Hydra's positional overrides as one contiguous run)."""
    args = argv[1:]
    if any(a.lstrip("+").startswith("hydra.searchpath=") for a in args):
        return argv
    i, first = 0, None
    while i < len(args):
        a = args[i]
        if a in _VALUE_OPTIONS:
            i += 2
            continue
        if a in ("--info", "-i") and i + 1 < len(args) and args[i + 1] in _INFO_CHOICES:
            i += 2
            continue
        if not a.startswith("-"):
            first = i
            break
        i += 1
    pos = 0 if first is None else first
    return [argv[0], *args[:pos], _searchpath_override(), *args[pos:]]


def main() -> None:
    """Console-script entry point."""
    sys.argv = _with_searchpath(sys.argv)
    _main()


if __name__ == "__main__":
    main()
