"""The paper experiment's run of `dropjax-simulate`: an ensemble flown through a turbulent
field, every retrieval applied (`dropjax.experiment_retrieval` through `dropjax.pipeline`), composited
in height bins and scored against the field's own statistics; profiles.nc and the figures.

The library part of `dropjax.apps.simulate` (the app is its settings and its `run`); each
result is checked physical (`sanity.Results`) before it is written.
"""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from .validate import ConfigError

__all__ = ["DERIVATIVES", "MAX_BINS", "check_pipeline_options", "check_samples",
           "check_scores", "check_trajectories", "fall_inputs", "figures", "hint", "integrate",
           "run_experiment", "vertical_key"]

#: More height bins than this are refused before any work (each costs a column of every
#: per-sonde profile); 600 m at the ~5 m between 2 Hz samples needs ~120.
MAX_BINS = 100_000
#: config value -> `dropjax.sampling` derivative mode
DERIVATIVES = {"simulated": "true", "fd": "fd", "spline": "spline"}


def check_pipeline_options(cfg) -> None:
    """Retrieval options that the run cannot serve, refused before any expensive work."""
    from omegaconf import OmegaConf

    from . import experiment_retrieval as ret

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


def integrate(sim, timing, tag="", meanwhile=None):
    """Compile and fly the ensemble of `sim`, timed per stage (`compile<tag>_s`,
    `integrate<tag>_s`); returns the `Trajectory`. `meanwhile()`, if given, runs here while
    XLA flies the ensemble on its own threads (its time is in `integrate<tag>_s`)."""
    import jax

    from .integrate import release_is_per_drop, simulate_ensemble, simulate_ensemble_per_drop

    # one tilt per drop (release.alpha0_spread_deg) needs the per-drop release
    fn = simulate_ensemble_per_drop if release_is_per_drop(sim.release) else simulate_ensemble
    with timing(f"compile{tag}_s"):
        compiled = fn.lower(
            sim.model, sim.params, sim.wind, sim.release_times, sim.release, sim.dt,
            n_inner=sim.n_inner, n_save=sim.n_save, interp=sim.interp).compile()
    with timing(f"integrate{tag}_s"):
        traj = compiled(sim.params, sim.wind, sim.release_times, sim.release, sim.dt)
        if meanwhile:
            meanwhile()
        traj = jax.block_until_ready(traj)
    return traj


def fall_inputs(sim, traj=None):
    """The retrievals' fall-law inputs; with a height-varying air the density at each sample
    (the retrieval knows the sounding, as ASPEN does)."""
    info = sim.info
    rho = info.rho_kg_m3
    if info.air != "constant" and traj is not None:
        rho = np.asarray(sim.params.air.density(traj.y[..., 2]))
    return dict(mass=info.mass_kg, rho=rho, area=info.area_m2,
                g=float(sim.params.g), cd_const=info.cd_point)


def hint(cfg) -> str:
    """What to look at when the results are not physical: the settings that shape the fall."""
    from omegaconf import OmegaConf

    return (f"check sonde.mass = {cfg.sonde.mass}, release.vz_offset = {cfg.release.vz_offset}, "
            f"the drag law ({OmegaConf.select(cfg, 'drag_law.kind')}) and integrator.dt = "
            f"{cfg.integrator.dt}")


def check_trajectories(traj, sim, cfg) -> None:
    """The flown ensemble is physical before anything is written (`sanity.Results`): finite
    states until landing, |vz| <= `FALL_SPEED_MAX`, the wind at the sonde within bounds."""
    from . import sanity

    names = sim.model.state_names
    aloft = ~np.asarray(traj.landed)
    y = np.asarray(traj.y)
    res = sanity.Results(hint(cfg))
    res.within("trajectory states before landing", np.where(aloft[..., None], y, 0.0),
               -1e8, 1e8, allow_nan=False)
    res.speed("vz (sonde fall speed)", np.where(aloft, y[..., names.index("vz")], np.nan),
              sanity.FALL_SPEED_MAX)
    wind = np.asarray(traj.wind)
    res.speed("u, v at the sonde", np.where(aloft[..., None], wind[..., :2], np.nan),
              sanity.HORIZONTAL_WIND_MAX)
    res.speed("w at the sonde", np.where(aloft, wind[..., 2], np.nan), sanity.VERTICAL_WIND_MAX)
    res.fail_if_any()


def check_scores(scores: dict, r, bins, cfg) -> None:
    """Retrieval scores physical before profiles.nc and summary.json are written."""
    from . import sanity

    res = sanity.Results(hint(cfg))
    for key, bound in (("mean_rmse_ms", sanity.HORIZONTAL_WIND_MAX),
                       ("w_rmse_ms", sanity.VERTICAL_WIND_MAX),
                       ("w_mae_ms", sanity.VERTICAL_WIND_MAX)):
        for m, v in (scores.get(key) or {}).items():
            res.within(f"{key}.{m}", v, 0.0, bound, "m/s")
    res.fail_if_any()


def check_samples(r, bins, cfg) -> None:
    """At least one valid 2 Hz sample inside the height bins, or `ResultError` (before
    compositing: an empty composite has no profile to score)."""
    from . import sanity

    z = np.where(r["valid"], r["z"], np.nan)
    inside = (z >= bins.edges[0]) & (z <= bins.edges[-1])
    if not inside.any():
        raise sanity.ResultError(
            f"results not physical, nothing written as a result: no valid 2 Hz sample of any "
            f"sonde lies in the height bins [{bins.edges[0]:g}, {bins.edges[-1]:g}] m (the "
            f"sondes landed, or left the bins, before their first samples); {hint(cfg)}")


def run_experiment(cfg, sim, traj, field_ds, out_dir, timing) -> dict:
    """Retrieve every sonde's wind, composite, score against the field's own statistics
    (and, with `compare_models`, fly the model's counterpart on the same releases), write
    profiles.nc and the figures into `out_dir`; returns the scores for summary.json."""
    from . import composite as comp
    from . import pipeline
    from .output import profiles_dataset, write_atomic

    bins = comp.Bins.regular(int(cfg.composite.n_bins), float(cfg.composite.width))
    phys = fall_inputs(sim, traj)
    hder = DERIVATIVES[cfg.retrieval.derivatives]
    with timing("retrieve_s"):
        r = pipeline.retrieve_all(traj, phys, hder, float(cfg.retrieval.filter_scale_m))
    check_samples(r, bins, cfg)
    with timing("composite_s"):
        truth = comp.field_truth(bins, field_ds.height.values, field_ds.u.values, field_ds.w.values)
        scores, prof = pipeline.evaluate(r, truth, bins, cfg.retrieval.method, hder)
        on_bins = {"vx": pipeline.profiles_on_bins(r, bins, "vx"),
                   "u": pipeline.profiles_on_bins(r, bins, f"u_{cfg.retrieval.method}")}
        u_on_bins = on_bins["vx"]
    check_scores(scores, r, bins, cfg)
    out = dict(scores)
    drawing, t0 = None, time.perf_counter()
    if cfg.figures:  # in a forked process beside the rest of the run: most of them with a
        # second model to fly, half of them without (each figure ~0.15-0.25 s)
        n_beside = 4 if cfg.compare_models else 3
        drawing = figures(out_dir, bins, prof, r, sim.info.model, n_beside).start()
    started = time.perf_counter() - t0
    try:
        if cfg.compare_models:
            out.update(_compare_models(sim, timing, bins, u_on_bins))
        with timing("write_s"):
            write_atomic(profiles_dataset(bins, prof, r, on_bins, sim.info, cfg.retrieval.method,
                                          cfg.retrieval.derivatives, vertical_key(cfg.vertical, r),
                                          float(cfg.composite.width)), out_dir / "profiles.nc")
    except BaseException:
        if drawing is not None:
            drawing.wait()   # no drawing process outlives a failed run
        raise
    if drawing is not None:
        with timing("figures_s"):
            drawing.finish()
        timing["figures_s"] = round(timing["figures_s"] + started, 4)
    return out


def _compare_models(sim, timing, bins, u_on_bins) -> dict:
    """Fly the model's counterpart on the same releases: how far its x' profiles are from
    this model's (`u_on_bins`)."""
    import dataclasses

    from . import pipeline
    from .models import get_model

    sim2 = dataclasses.replace(sim, model=get_model(sim.model.counterpart))
    traj2 = integrate(sim2, timing, tag="_other_model")
    r2 = pipeline.sonde_velocities(traj2)   # x' only: no retrieval is compared
    d = u_on_bins - pipeline.profiles_on_bins(r2, bins, "vx")
    per_drop = np.nanmax(np.abs(d), axis=1)
    return {"max_model_difference_ms": float(np.nanmax(per_drop)),
            "model_difference_median_of_drop_max_ms": float(np.nanmedian(per_drop))}


def vertical_key(vm, r: dict) -> str:
    """The vertical-wind variant of `vertical` (method, derivatives, cd) that profiles.nc
    holds per sonde: a key of the retrievals' `w_<key>`, 'conventional' where that one was
    not computed."""
    wkey = ("eq19" if vm.method == "eq19" else "conventional")
    if vm.method == "eq19":
        wkey += ({"fd": "_fd", "spline": "_spline"}.get(vm.derivatives, "")
                 + ("_const_cd" if vm.cd == "const" else ""))
    elif vm.derivatives == "fd":
        wkey = "conventional_fd"
    return wkey if f"w_{wkey}" in r else "conventional"


def figures(out_dir, bins, prof, r, model, beside: int = 0):
    """The figures of one run (mean and turbulence intensity, w and flux errors, the
    vertical accelerations) under `out_dir`/figures, as a `plots.Drawing` not yet started:
    `beside` of them to be drawn in a forked process (`start()`), the rest by `finish()`."""
    from . import plots

    z = bins.centres
    fig = Path(out_dir) / "figures"
    prof = {k: np.asarray(v) for k, v in prof.items()}   # numpy only, before any fork
    jobs = [(plots.mean_and_ti, (z, prof, fig / "mean_ti.png", f"{model} model"))]
    if "ti_raw_filt" in prof:
        jobs.append((plots.mean_and_ti, (z, prof, fig / "mean_ti_filtered.png",
                                         f"{model} model, filtered", True)))
    jobs += [(plots.vertical_errors, (z, prof, ["conventional", "eq19"], fig / "w_error.png")),
             (plots.vertical_errors, (z, prof, ["conventional", "eq19_fd_const_cd",
                                                "eq19_const_cd", "eq19"],
                                      fig / "w_error_variants.png")),
             (plots.flux_errors, (z, prof, ["conventional", "eq19"], fig / "flux_error.png")),
             (plots.accel_histogram, (np.asarray(r["az"])[np.asarray(r["valid"])],
                                      fig / "vertical_accel.png", f"{model} model"))]
    return plots.Drawing(jobs, beside=min(beside, len(jobs)))
