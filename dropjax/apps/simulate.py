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
import time
from pathlib import Path

import hydra
from omegaconf import DictConfig, OmegaConf

log = logging.getLogger("dropjax.simulate")
#: More height bins than this are refused before any work (each costs a column of every
#: per-sonde profile); 600 m at the ~5 m between 2 Hz samples needs ~120.
MAX_BINS = 100_000
#: config value -> `dropjax.sampling` derivative mode
DERIVATIVES = {"simulated": "true", "fd": "fd", "spline": "spline"}


class _Timer(dict):
    """Seconds per stage (`with timing("field_s"): ...`), each stage a step of the run's
    progress bar (`dropjax.progress.Stages`, when given)."""

    def __init__(self, stages=None):
        super().__init__()
        self.stages = stages

    def __call__(self, name):
        timer = self

        class _T:
            def __enter__(self):
                self.step = None
                if timer.stages is not None:
                    self.step = timer.stages(name.removesuffix("_s"))
                    self.step.__enter__()
                self.t0 = time.perf_counter()

            def __exit__(self, *exc):
                timer[name] = round(timer.get(name, 0.0) + time.perf_counter() - self.t0, 4)
                if self.step is not None:
                    self.step.__exit__(*exc)

        return _T()


def check_pipeline_options(cfg) -> None:
    """Retrieval options that the run cannot serve, refused before any expensive work."""
    from dropjax import experiment_retrieval as ret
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
    n_bins, n_drops = OmegaConf.select(cfg, "composite.n_bins"), OmegaConf.select(
        cfg, "ensemble.n_drops")
    if isinstance(n_bins, (int, float)) and not isinstance(n_bins, bool) and n_bins > MAX_BINS:
        per = 8.0 * 6 * (n_drops if isinstance(n_drops, int) and n_drops > 0 else 1)
        errs.append(f"composite.n_bins = {n_bins!r}: more than {MAX_BINS:,} height bins "
                    f"(about {n_bins * per / 2**30:.3g} GiB of per-sonde profiles); bins "
                    "thinner than the ~5 m between 2 Hz samples stay empty: use "
                    "composite.n_bins * composite.width ~ release.z (default 100 x 6 m)")
    if float(cfg.retrieval.filter_scale_m) < 0:
        errs.append(f"retrieval.filter_scale_m = {cfg.retrieval.filter_scale_m}: must be >= 0")
    if errs:
        raise ConfigError("invalid configuration:\n  " + "\n  ".join(errs))


def _integrate(sim, timing, tag=""):
    import jax

    from dropjax.integrate import release_is_per_drop, simulate_ensemble, simulate_ensemble_per_drop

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
    from dropjax import progress
    from dropjax.simconfig import check_writable

    check_writable(out_dir)
    gridded = cfg.wind.kind == "gridded"
    fcfg = check_settings(cfg)
    # valid: claim the folder (a folder another run took is refused, never mixed)
    check_writable(out_dir, (str(cfg.output.trajectories), "summary.json"), claim=True)
    # the stages of the progress bar: field, compile, integrate, write, retrieve, composite,
    # write, figures; compile and integrate again with compare_models
    n_stages = 3 + (4 + bool(cfg.figures) if gridded else 0) + 2 * bool(cfg.compare_models)
    with progress.Stages(n_stages, desc="dropjax-simulate") as stages:
        return _run(cfg, out_dir, _Timer(stages), fcfg)


def _run(cfg, out_dir: Path, timing: _Timer, fcfg) -> dict:
    import jax

    from dropjax.output import atomic_write, trajectory_dataset, write_atomic
    from dropjax.simconfig import build_simulation

    gridded = fcfg is not None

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
    _check_trajectories(traj, sim, cfg)
    not_landed = int((~jax.numpy.isfinite(traj.t_land)).sum())
    if not_landed:
        log.warning("%d of %d sondes had not landed after ensemble.duration = %s s",
                    not_landed, n, cfg.ensemble.duration)
    with timing("write_s"):
        ds = trajectory_dataset(traj, sim.model.state_names, sim.release_times, sim.meta,
                                config=OmegaConf.to_container(cfg, resolve=True))
        write_atomic(ds, out_dir / cfg.output.trajectories)
    summary = dict(n_drops=n, model=sim.meta["model"], inertia=sim.meta["inertia_case"],
                   inertia_kg_m2=sim.meta["inertia_kg_m2"], mass_kg=sim.meta["mass_kg"],
                   not_landed=not_landed)
    if gridded:
        summary.update(_experiment(cfg, sim, traj, field_ds, out_dir, timing))
    summary["timing_s"] = dict(timing)
    text = json.dumps(summary, indent=2, default=float)
    atomic_write(out_dir / "summary.json", lambda tmp: Path(tmp).write_text(text))
    log.info("wrote %s", out_dir)
    return summary


def _hint(cfg) -> str:
    return (f"check sonde.mass = {cfg.sonde.mass}, release.vz_offset = {cfg.release.vz_offset}, "
            f"the drag law ({OmegaConf.select(cfg, 'drag_law.kind')}) and integrator.dt = "
            f"{cfg.integrator.dt}")


def _check_trajectories(traj, sim, cfg) -> None:
    """The flown ensemble is physical before anything is written (`sanity.Results`): finite
    states until landing, |vz| <= `FALL_SPEED_MAX`, the wind at the sonde within bounds."""
    import numpy as np

    from dropjax import sanity

    names = sim.model.state_names
    aloft = ~np.asarray(traj.landed)
    y = np.asarray(traj.y)
    res = sanity.Results(_hint(cfg))
    res.within("trajectory states before landing", np.where(aloft[..., None], y, 0.0),
               -1e8, 1e8, allow_nan=False)
    res.speed("vz (sonde fall speed)", np.where(aloft, y[..., names.index("vz")], np.nan),
              sanity.FALL_SPEED_MAX)
    wind = np.asarray(traj.wind)
    res.speed("u, v at the sonde", np.where(aloft[..., None], wind[..., :2], np.nan),
              sanity.HORIZONTAL_WIND_MAX)
    res.speed("w at the sonde", np.where(aloft, wind[..., 2], np.nan), sanity.VERTICAL_WIND_MAX)
    res.fail_if_any()


def _check_scores(scores: dict, r, bins, cfg) -> None:
    """Retrieval scores physical before profiles.nc and summary.json are written."""
    from dropjax import sanity

    res = sanity.Results(_hint(cfg))
    for key, bound in (("mean_rmse_ms", sanity.HORIZONTAL_WIND_MAX),
                       ("w_rmse_ms", sanity.VERTICAL_WIND_MAX),
                       ("w_mae_ms", sanity.VERTICAL_WIND_MAX)):
        for m, v in (scores.get(key) or {}).items():
            res.within(f"{key}.{m}", v, 0.0, bound, "m/s")
    res.fail_if_any()


def _check_samples(r, bins, cfg) -> None:
    """At least one valid 2 Hz sample inside the height bins, or `ResultError` (before
    compositing: an empty composite has no profile to score)."""
    import numpy as np

    from dropjax import sanity

    z = np.where(r["valid"], r["z"], np.nan)
    inside = (z >= bins.edges[0]) & (z <= bins.edges[-1])
    if not inside.any():
        raise sanity.ResultError(
            f"results not physical, nothing written as a result: no valid 2 Hz sample of any "
            f"sonde lies in the height bins [{bins.edges[0]:g}, {bins.edges[-1]:g}] m (the "
            f"sondes landed, or left the bins, before their first samples); {_hint(cfg)}")


def check_settings(cfg):
    """Every setting of a run checked before any work (`ConfigError` naming each bad one):
    the retrieval options, the field's settings and the simulation's (a probe grid of the
    field's extent stands in for the field). Also the Hydra callback's check
    (`validate.ValidateFirst`), before the run directory exists.

    **Returns:** the `FieldConfig` of a turbulent-field run, or None.
    """
    logging.getLogger("jax._src.xla_bridge").setLevel(logging.WARNING)
    import jax

    from dropjax.simconfig import ConfigError, build_simulation
    from dropjax.validate import probe_grid

    if cfg.integrator.precision == "float64":
        jax.config.update("jax_enable_x64", True)
    from dropjax.validate import output_name_error

    bad_name = output_name_error("output.trajectories", cfg.output.trajectories)
    if bad_name:
        raise ConfigError(f"invalid configuration:\n  {bad_name}")
    fcfg = None
    if cfg.wind.kind == "gridded":
        check_pipeline_options(cfg)
        from hydra.utils import instantiate

        try:
            fcfg = instantiate(cfg.field, _convert_="all")
        except Exception as err:  # FieldConfig validation: name the setting and value
            cause = err.__cause__ or err
            raise ConfigError(f"field: {cause}") from None
        from dropjax.validate import cache_dir_error

        bad_cache = cache_dir_error(cfg.cache_dir)
        if bad_cache:
            raise ConfigError(f"invalid configuration:\n  {bad_cache}")
    build_simulation(cfg, gridded_wind=probe_grid(fcfg) if fcfg is not None else None)
    return fcfg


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
    _check_samples(r, bins, cfg)
    with timing("composite_s"):
        truth = comp.field_truth(bins, field_ds.height.values, field_ds.u.values, field_ds.w.values)
        scores, prof = pipeline.evaluate(r, truth, bins, cfg.retrieval.method, hder)
        on_bins = {"vx": pipeline.profiles_on_bins(r, bins, "vx"),
                   "u": pipeline.profiles_on_bins(r, bins, f"u_{cfg.retrieval.method}")}
        u_on_bins = on_bins["vx"]
    _check_scores(scores, r, bins, cfg)
    out = dict(scores)
    if cfg.compare_models:
        other = "point" if sim.model.name == "alternative" else "alternative"
        sim2 = dataclasses.replace(sim, model=get_model(other))
        traj2 = _integrate(sim2, timing, tag="_other_model")
        r2 = pipeline.sonde_velocities(traj2)   # x' only: no retrieval is compared
        d = u_on_bins - pipeline.profiles_on_bins(r2, bins, "vx")
        per_drop = np.nanmax(np.abs(d), axis=1)
        out["max_model_difference_ms"] = float(np.nanmax(per_drop))
        out["model_difference_median_of_drop_max_ms"] = float(np.nanmedian(per_drop))
    with timing("write_s"):
        _write_profiles(out_dir / "profiles.nc", bins, prof, r, on_bins, cfg, sim)
    if cfg.figures:
        with timing("figures_s"):
            _figures(out_dir, bins, prof, r, sim.meta["model"])
    return out


def _write_profiles(path, bins, prof, r, on_bins, cfg, sim):
    """profiles.nc: the composited statistics on the height bins (truth, every retrieval,
    errors; CF attributes from `cf.profile_attrs`) and the chosen retrievals per sonde
    (dims trajectory, obs as in trajectories.nc)."""
    import numpy as np
    import xarray as xr

    from dropjax import cf
    from dropjax.output import TRAJECTORY_DIMS, history, write_atomic

    data = {k: (("height",), np.asarray(v, float), cf.profile_attrs(k)) for k, v in prof.items()}
    m, vm = cfg.retrieval.method, cfg.vertical
    wkey = ("eq19" if vm.method == "eq19" else "conventional")
    if vm.method == "eq19":
        wkey += ({"fd": "_fd", "spline": "_spline"}.get(vm.derivatives, "")
                 + ("_const_cd" if vm.cd == "const" else ""))
    elif vm.derivatives == "fd":
        wkey = "conventional_fd"
    if f"w_{wkey}" not in r:
        wkey = "conventional"
    ok = r["valid"]
    hder = f"; x', x'' {cfg.retrieval.derivatives}"
    per = {"u": (r[f"u_{m}"], f"eastward wind retrieved by {m}", cf.HORIZONTAL_METHODS[m] + hder),
           "v": (r[f"v_{m}"], f"northward wind retrieved by {m}",
                 cf.HORIZONTAL_METHODS[m] + hder),
           "w": (r[f"w_{wkey}"], f"upward air velocity retrieved by {wkey}",
                 cf.VERTICAL_VARIANTS[wkey])}
    for k, (v, long, comment) in per.items():
        data[k] = (TRAJECTORY_DIMS, np.where(ok, v, np.nan),
                   {"units": "m s-1", "long_name": long, "comment": comment + " (no "
                    "standard_name: a retrieval; the true wind is in trajectories.nc)"})
    data["vx_on_bins"] = (("trajectory", "height"), on_bins["vx"],
                          {"units": "m s-1", "long_name": "eastward velocity of the sonde "
                           "(x', not a wind), interpolated to the bin centres"})
    data["u_on_bins"] = (("trajectory", "height"), on_bins["u"],
                         {"units": "m s-1", "long_name": f"eastward wind retrieved by {m}, "
                          "interpolated to the bin centres", "comment": cf.HORIZONTAL_METHODS[m]})
    coords = {
        "height": ("height", bins.centres, {"standard_name": "height", "units": "m",
                                            "positive": "up", "axis": "Z",
                                            "long_name": "height of the bin centre"}),
        "trajectory": ("trajectory", np.arange(ok.shape[0], dtype=np.int32),
                       {"long_name": "drop index (as in trajectories.nc)"}),
        "time_since_release": ("obs", r["t"][0], {"units": "s",
                                                  "long_name": "time since the sonde's release"}),
        "z": (TRAJECTORY_DIMS, np.where(ok, r["z"], np.nan),
              {"standard_name": "height", "units": "m", "positive": "up",
               "long_name": "height of the sonde sample"}),
    }
    ds = xr.Dataset(data, coords=coords)
    ds.attrs = {"Conventions": "CF-1.8", "source": "dropjax-simulate",
                "history": history("dropjax-simulate"),
                "title": "dropjax composited wind profiles: truth, retrievals, errors",
                "comment": "statistics over the ensemble in height bins of "
                           f"{float(cfg.composite.width):g} m; standard names only on the "
                           "truth, retrievals are described by long_name and comment",
                "retrieval": m, "vertical": wkey, "model": sim.meta["model"],
                "inertia": sim.meta["inertia_case"],
                "inertia_kg_m2": float(sim.meta["inertia_kg_m2"])}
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

    from dropjax.apps.shell import run_app

    out_dir = Path(HydraConfig.get().runtime.output_dir)
    summary = run_app("dropjax-simulate", lambda: run(cfg, out_dir), out_dir)
    return float(summary.get("mean_rmse_ms", {}).get(cfg.retrieval.method, summary["timing_s"]
                                                      .get("integrate_s", 0.0)))


def main() -> None:
    """Console-script entry point."""
    from dropjax.validate import preflight_or_exit

    preflight_or_exit("dropjax-simulate")
    _main()


if __name__ == "__main__":
    main()
