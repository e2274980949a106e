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
from pathlib import Path

import hydra
from omegaconf import DictConfig, OmegaConf

from dropjax.apps.shell import console, entry, output_dir, quiet_jax, run_app, use_precision

log = logging.getLogger("dropjax.simulate")


def run(cfg: DictConfig, out_dir: Path) -> dict:
    """Validate everything, then field -> ensemble -> retrievals -> scores -> files."""
    quiet_jax()
    use_precision(cfg.integrator.precision)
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
        return _run(cfg, out_dir, progress.StageTimer(stages), fcfg)


def _run(cfg, out_dir: Path, timing, fcfg) -> dict:
    import jax

    from dropjax import experiment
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
    info = sim.info
    log.info("model=%s inertia=%s (%.5f kg m2) aero=%s  %d drops, %d samples at %.2f s, dt=%g s",
             info.model, info.inertia_case, info.inertia_kg_m2, info.aero_flow, n, sim.n_save,
             info.save_dt_s, info.dt_s)
    # the figures' matplotlib import while the ensemble flies (the field's run draws them)
    traj = experiment.integrate(sim, timing, meanwhile=gridded and cfg.figures and _matplotlib)
    log.info("compiled in %.2f s, integrated in %.3f s", timing["compile_s"], timing["integrate_s"])
    experiment.check_trajectories(traj, sim, cfg)
    not_landed = int((~jax.numpy.isfinite(traj.t_land)).sum())
    if not_landed:
        log.warning("%d of %d sondes had not landed after ensemble.duration = %s s",
                    not_landed, n, cfg.ensemble.duration)
    with timing("write_s"):
        ds = trajectory_dataset(traj, sim.model.state_names, sim.release_times, sim.meta,
                                config=OmegaConf.to_container(cfg, resolve=True))
        write_atomic(ds, out_dir / cfg.output.trajectories)
    summary = dict(n_drops=n, model=info.model, inertia=info.inertia_case,
                   inertia_kg_m2=info.inertia_kg_m2, mass_kg=info.mass_kg, not_landed=not_landed)
    if gridded:
        summary.update(experiment.run_experiment(cfg, sim, traj, field_ds, out_dir, timing))
    summary["timing_s"] = dict(timing)
    text = json.dumps(summary, indent=2, default=float)
    atomic_write(out_dir / "summary.json", lambda tmp: Path(tmp).write_text(text))
    log.info("wrote %s", out_dir)
    return summary


def _matplotlib():
    from dropjax.plots import load_matplotlib

    load_matplotlib()


def check_settings(cfg):
    """Every setting of a run checked before any work (`ConfigError` naming each bad one):
    the retrieval options, the field's settings and the simulation's (a probe grid of the
    field's extent stands in for the field). Also the Hydra callback's check
    (`validate.ValidateFirst`), before the run directory exists.

    **Returns:** the `FieldConfig` of a turbulent-field run, or None.
    """
    from dropjax.simconfig import ConfigError, build_simulation
    from dropjax.validate import probe_grid

    quiet_jax()
    use_precision(cfg.integrator.precision)
    from dropjax.validate import output_name_error

    bad_name = output_name_error("output.trajectories", cfg.output.trajectories)
    if bad_name:
        raise ConfigError(f"invalid configuration:\n  {bad_name}")
    fcfg = None
    if cfg.wind.kind == "gridded":
        from dropjax.experiment import check_pipeline_options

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


@hydra.main(version_base="1.3", config_path="pkg://dropjax.configs", config_name="simulate")
def _main(cfg: DictConfig) -> float:
    out_dir = output_dir()
    summary = run_app("dropjax-simulate", lambda: run(cfg, out_dir), out_dir)
    return float(summary.get("mean_rmse_ms", {}).get(cfg.retrieval.method, summary["timing_s"]
                                                      .get("integrate_s", 0.0)))


def main() -> None:
    """Console-script entry point."""
    entry("dropjax-simulate", _main)


script = console(main)   # the console script: main(), then the process ends at once


if __name__ == "__main__":
    main()
