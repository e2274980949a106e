"""`dropjax-simulate`: the main job.

With a turbulent field (`wind=field`, the default) it generates the field or
loads it from the cache, integrates the ensemble in one jitted call, applies
every retrieval, composites, scores against the field's own statistics and
writes `trajectories.nc`, `profiles.nc`, `summary.json` and figures to the
Hydra run directory. With an analytic wind (`wind=loglaw|uniform|shear`) it
writes the trajectories only.

Examples:
    dropjax-simulate                              # small default
    dropjax-simulate experiment=paper             # the paper's full configuration
    dropjax-simulate -m inertia=I1,I2,I3          # the inertia sweep (aggregated at the end)
"""

from __future__ import annotations

import json
import logging
import sys
import time
from pathlib import Path

import hydra
from omegaconf import DictConfig, OmegaConf

log = logging.getLogger("dropjax.simulate")
#: config value -> `dropjax.sampling` derivative mode
DERIVATIVES = {"simulated": "true", "fd": "fd", "spline": "spline"}


class _Timer(dict):
    def __call__(self, name):
        timer = self

        class _T:
            def __enter__(self):
                self.t0 = time.perf_counter()

            def __exit__(self, *exc):
                timer[name] = round(timer.get(name, 0.0) + time.perf_counter() - self.t0, 4)

        return _T()


def check_pipeline_options(cfg) -> None:
    """Retrieval options that the run cannot serve, refused before any expensive work."""
    from dropjax import retrieval as ret
    from dropjax.simconfig import ConfigError

    errs = []
    if cfg.retrieval.method not in ret.HORIZONTAL:
        errs.append(f"retrieval.method = {cfg.retrieval.method!r}: unknown; choose one of {list(ret.HORIZONTAL)}")
    if cfg.vertical.method not in ret.VERTICAL:
        errs.append(f"vertical.method = {cfg.vertical.method!r}: unknown; choose one of {list(ret.VERTICAL)}")
    for key in ("retrieval.derivatives", "vertical.derivatives"):
        if OmegaConf.select(cfg, key) not in DERIVATIVES:
            errs.append(f"{key} = {OmegaConf.select(cfg, key)!r}: choose one of {list(DERIVATIVES)}")
    if cfg.vertical.cd not in ("alpha", "const"):
        errs.append(f"vertical.cd = {cfg.vertical.cd!r}: choose 'alpha' (CD(alpha)) or 'const' (0.61)")
    if cfg.observations.positions_only:
        for key in ("retrieval.derivatives", "vertical.derivatives"):
            if OmegaConf.select(cfg, key) == "simulated":
                errs.append(f"{key} = 'simulated' needs the simulated velocities and accelerations, "
                            "but observations.positions_only = true (only sampled heights exist); "
                            f"use {key}=fd")
        if cfg.vertical.cd == "alpha":
            errs.append("vertical.cd = 'alpha' needs the simulated CD(alpha), but "
                        "observations.positions_only = true; use vertical.cd=const")
    for key, kind in (("composite.n_bins", int), ("composite.width", float)):
        v = OmegaConf.select(cfg, key)
        ok = isinstance(v, (int, float)) and not isinstance(v, bool) and v > 0 and (
            kind is float or float(v) == int(v))
        if not ok:
            errs.append(f"{key} = {v!r}: must be a {'whole number' if kind is int else 'number'}"
                        " > 0")
    if float(cfg.retrieval.filter_scale_m) < 0:
        errs.append(f"retrieval.filter_scale_m = {cfg.retrieval.filter_scale_m}: must be >= 0")
    if errs:
        raise ConfigError("invalid configuration:\n  " + "\n  ".join(errs))


def _integrate(sim, timing, tag=""):
    import jax

    from dropjax.integrate import (release_is_per_drop, simulate_ensemble,
                                   simulate_ensemble_per_drop)

    # one tilt per drop (release.alpha0_spread_deg) needs the per-drop release
    fn = simulate_ensemble_per_drop if release_is_per_drop(sim.release) else simulate_ensemble
    with timing(f"compile{tag}_s"):
        compiled = fn.lower(
            sim.model, sim.params, sim.wind, sim.release_times, sim.release, sim.dt,
            n_inner=sim.n_inner, n_save=sim.n_save, interp=sim.interp).compile()
    with timing(f"integrate{tag}_s"):
        traj = jax.block_until_ready(compiled(sim.params, sim.wind, sim.release_times,
                                              sim.release, sim.dt))
    return traj


def _phys(sim, traj=None):
    """The retrievals' fall-law inputs; with a height-varying air the density at each sample
    (the retrieval knows the sounding, as ASPEN does)."""
    m = sim.meta
    rho = m["rho_kg_m3"]
    if m.get("air", "constant") != "constant" and traj is not None:
        import numpy as np

        rho = np.asarray(sim.params.air.density(traj.y[..., 2]))
    return dict(mass=m["mass_kg"], rho=rho, area=m["area_m2"],
                g=float(sim.params.g), cd_const=m["cd_point"])


def run(cfg: DictConfig, out_dir: Path) -> dict:
    """Validate everything, then field -> ensemble -> retrievals -> scores -> files."""
    logging.getLogger("jax._src.xla_bridge").setLevel(logging.WARNING)  # no "no TPU" noise
    import jax

    if cfg.integrator.precision == "float64":
        jax.config.update("jax_enable_x64", True)
    from dropjax.output import atomic_write, trajectory_dataset, write_atomic
    from dropjax.simconfig import ConfigError, build_simulation, check_writable

    timing = _Timer()
    check_writable(out_dir)
    gridded = cfg.wind.kind == "gridded"
    fcfg = None
    if gridded:
        check_pipeline_options(cfg)
        from hydra.utils import instantiate

        try:
            fcfg = instantiate(cfg.field, _convert_="all")
        except Exception as err:  # FieldConfig validation: name the setting and value
            cause = err.__cause__ or err
            raise ConfigError(f"field: {cause}") from None
    # validate the simulation settings before generating anything (a probe grid of the
    # field's extent stands in for the field itself)
    probe = _probe_grid(fcfg) if gridded else None
    build_simulation(cfg, gridded_wind=probe)
    check_writable(out_dir, "summary.json")  # valid: a stale summary of an earlier run goes

    field_ds = grid = None
    if gridded:
        from dropjax.wind import gridded_from_dataset
        from dropjax.windfield import default_cache_dir, load_or_generate

        cache = Path(cfg.cache_dir) if cfg.cache_dir else default_cache_dir()
        with timing("field_s"):
            field_ds = load_or_generate(fcfg, cache)
        grid = gridded_from_dataset(field_ds, dtype=cfg.integrator.precision)
    sim = build_simulation(cfg, gridded_wind=grid)
    n = int(sim.release_times.shape[0])
    log.info("model=%s inertia=%s (%.5f kg m2) aero=%s  %d drops, %d samples at %.2f s, dt=%g s",
             sim.meta["model"], sim.meta["inertia_case"], sim.meta["inertia_kg_m2"],
             sim.meta["aero_flow"], n, sim.n_save, sim.meta["save_dt_s"], sim.meta["dt_s"])
    traj = _integrate(sim, timing)
    log.info("compiled in %.2f s, integrated in %.3f s", timing["compile_s"], timing["integrate_s"])
    not_landed = int((~jax.numpy.isfinite(traj.t_land)).sum())
    if not_landed:
        log.warning("%d of %d sondes had not landed after ensemble.duration = %s s",
                    not_landed, n, cfg.ensemble.duration)
    with timing("write_s"):
        ds = trajectory_dataset(traj, sim.model.state_names, sim.release_times, sim.meta)
        write_atomic(ds, out_dir / cfg.output.trajectories)
    summary = dict(n_drops=n, model=sim.meta["model"], inertia=sim.meta["inertia_case"],
                   inertia_kg_m2=sim.meta["inertia_kg_m2"], not_landed=not_landed)
    if gridded:
        summary.update(_experiment(cfg, sim, traj, field_ds, out_dir, timing))
    summary["timing_s"] = dict(timing)
    text = json.dumps(summary, indent=2, default=float)
    atomic_write(out_dir / "summary.json", lambda tmp: Path(tmp).write_text(text))
    log.info("wrote %s", out_dir)
    return summary


def _probe_grid(fcfg):
    import jax.numpy as jnp

    from dropjax.wind import GriddedWind

    return GriddedWind(uvw=jnp.zeros((fcfg.nt, 2, 3), jnp.float32),
                       t0=jnp.asarray(0.0), dt=jnp.asarray(fcfg.dt), z0=jnp.asarray(fcfg.dz),
                       dz=jnp.asarray(fcfg.dz * (fcfg.nz - 1)))


def _experiment(cfg, sim, traj, field_ds, out_dir, timing) -> dict:
    import dataclasses

    import numpy as np

    from dropjax import composite as comp
    from dropjax import pipeline
    from dropjax.models import get_model

    bins = comp.Bins.regular(int(cfg.composite.n_bins), float(cfg.composite.width))
    phys = _phys(sim, traj)
    hder = DERIVATIVES[cfg.retrieval.derivatives]
    with timing("retrieve_s"):
        r = pipeline.retrieve_all(traj, phys, hder, float(cfg.retrieval.filter_scale_m))
    with timing("composite_s"):
        truth = comp.field_truth(bins, field_ds.height.values, field_ds.u.values, field_ds.w.values)
        scores, prof = pipeline.evaluate(r, truth, bins, cfg.retrieval.method, hder)
        u_on_bins = pipeline.profiles_on_bins(r, bins, "vx")
    out = dict(scores)
    if cfg.compare_models:
        other = "point" if sim.model.name == "alternative" else "alternative"
        sim2 = dataclasses.replace(sim, model=get_model(other))
        traj2 = _integrate(sim2, timing, tag="_other_model")
        r2 = pipeline.retrieve_all(traj2, _phys(sim2, traj2), hder)
        d = u_on_bins - pipeline.profiles_on_bins(r2, bins, "vx")
        per_drop = np.nanmax(np.abs(d), axis=1)
        out["max_model_difference_ms"] = float(np.nanmax(per_drop))
        out["model_difference_median_of_drop_max_ms"] = float(np.nanmedian(per_drop))
    with timing("write_s"):
        _write_profiles(out_dir / "profiles.nc", bins, prof, r, u_on_bins, cfg, sim)
    if cfg.figures:
        with timing("figures_s"):
            _figures(out_dir, bins, prof, r, sim.meta["model"])
    return out


def _write_profiles(path, bins, prof, r, u_on_bins, cfg, sim):
    import numpy as np
    import xarray as xr

    from dropjax.output import write_atomic

    data = {}
    for k, v in prof.items():
        units = ("1" if k.startswith(("ti", "truth_ti", "sampled_ti")) else
                 "m2 s-2" if "flux" in k else "1" if k == "count" else "m s-1")
        data[k] = (("height",), np.asarray(v, float), {"units": units})
    m, vm = cfg.retrieval.method, cfg.vertical
    wkey = ("eq19" if vm.method == "eq19" else "conventional")
    if vm.method == "eq19":
        wkey += ({"fd": "_fd", "spline": "_spline"}.get(vm.derivatives, "")
                 + ("_const_cd" if vm.cd == "const" else ""))
    elif vm.derivatives == "fd":
        wkey = "conventional_fd"
    ok = r["valid"]
    per = {"u": (r[f"u_{m}"], "eastward_wind"), "v": (r[f"v_{m}"], "northward_wind"),
           "w": (r.get(f"w_{wkey}", r["w_conventional"]), "upward_air_velocity"),
           "z": (r["z"], "height")}
    for k, (v, std) in per.items():
        data[k] = (("drop", "time"), np.where(ok, v, np.nan),
                   {"units": "m" if k == "z" else "m s-1", "standard_name": std})
    data["vx_on_bins"] = (("drop", "height"), u_on_bins,
                          {"units": "m s-1", "long_name": "sonde eastward velocity at bin centres"})
    ds = xr.Dataset(data, coords={"height": ("height", bins.centres, {"units": "m"}),
                                  "time": ("time", r["t"][0], {"units": "s"})})
    ds.attrs = {"Conventions": "CF-1.8", "retrieval": m, "vertical": wkey,
                "model": sim.meta["model"], "inertia": sim.meta["inertia_case"]}
    write_atomic(ds, path)


def _figures(out_dir, bins, prof, r, model):
    from dropjax import plots

    z = bins.centres
    fig = Path(out_dir) / "figures"
    plots.mean_and_ti(z, prof, fig / "mean_ti.png", f"{model} model")
    if "ti_raw_filt" in prof:
        plots.mean_and_ti(z, prof, fig / "mean_ti_filtered.png", f"{model} model, filtered",
                          filtered=True)
    plots.vertical_errors(z, prof, ["conventional", "eq19"], fig / "w_error.png")
    plots.vertical_errors(z, prof, ["conventional", "eq19_fd_const_cd", "eq19_const_cd", "eq19"],
                          fig / "w_error_variants.png")
    plots.flux_errors(z, prof, ["conventional", "eq19"], fig / "flux_error.png")
    plots.accel_histogram(r["az"][r["valid"]], fig / "vertical_accel.png", f"{model} model")


@hydra.main(version_base="1.3", config_path="pkg://dropjax.configs", config_name="simulate")
def _main(cfg: DictConfig) -> float:
    from hydra.core.hydra_config import HydraConfig

    from dropjax.simconfig import ConfigError

    out_dir = Path(HydraConfig.get().runtime.output_dir)
    try:
        summary = run(cfg, out_dir)
    except ConfigError as err:
        log.error("%s", err)
        print(f"dropjax-simulate: {err}", file=sys.stderr)
        sys.exit(2)
    return float(summary.get("mean_rmse_ms", {}).get(cfg.retrieval.method, summary["timing_s"]
                                                      .get("integrate_s", 0.0)))


def main() -> None:
    """Console-script entry point."""
    from dropjax.validate import preflight_or_exit

    preflight_or_exit("dropjax-simulate")
    _main()


if __name__ == "__main__":
    main()
