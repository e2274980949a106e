"""From a calibrate config (a plain dict) to a calibration problem, before any fit.

`build_experiment` turns the `sim` node (dropjax-simulate's keys, `dropjax.simconfig`) into a
`Simulation`, with the turbulent field of a `field` node from the field cache when
`sim.wind.kind` is 'gridded' (or 'field'). `build_fit` reads the target, the optimizer, the
observations (synthetic from the truth, or a `trajectories.nc`) and the start, and returns one
`FitExperiment` holding everything `optimize.fit` and the diagnostics need. Bad settings raise
`simconfig.ConfigError` naming the setting and its value.
"""

from __future__ import annotations

import copy
import dataclasses
from pathlib import Path
from typing import Any

import numpy as np

from ..output import TRAJECTORY_DIMS, trajectories_layout
from ..simconfig import Checker, ConfigError, build_simulation
from .objective import Problem, Spec, build_problem
from .observations import Observations, observations_from_dataset, synthetic_observations
from .optimize import OptimizerSettings
from .targets import ScalarCD, TableCD


def build_experiment(sim_cfg: dict, n_drops=None, t_first=None, t_last=None, duration=None,
                     alpha0=None):
    """The `simconfig.Simulation` of the `sim` config.

    **Arguments:**
    - `sim_cfg`: the `sim` node (plain dict; not modified). `wind.kind: gusts` and
      `release.alpha0_spread_deg` are simconfig's; `wind.kind: gridded` (or `field`) takes
      the turbulent field of its `field` node (`turbulent_field`).
    - `n_drops`, `t_first`, `t_last`, `duration`: override the ensemble (observations read
      from files); `alpha0`: per-drop initial tilts, rad (replace the release's).

    **Returns:** `Simulation`.
    """
    import jax.numpy as jnp

    cfg = copy.deepcopy(sim_cfg)
    ens = cfg.setdefault("ensemble", {})
    for k, v in (("n_drops", n_drops), ("t_first", t_first), ("t_last", t_last),
                 ("duration", duration)):
        if v is not None:
            ens[k] = v
    gridded = None
    if (cfg.get("wind") or {}).get("kind") in ("gridded", "field"):
        gridded = turbulent_field(cfg)
        cfg["wind"] = {"kind": "gridded"}
    sim = build_simulation(cfg, gridded_wind=gridded)
    if alpha0 is not None:
        a0 = jnp.asarray(np.asarray(alpha0, float), sim.dt.dtype)
        sim = dataclasses.replace(sim, release=dataclasses.replace(sim.release, alpha0=a0))
    if gridded is not None:
        sim.meta["wind"] = "turbulent field"
    return sim


def _field_config(cfg: dict):
    """The validated `FieldConfig` of the `field` node of a sim config."""
    from ..windfield import FieldConfig

    node = dict(cfg.get("field") or {})
    if not node:
        raise ConfigError("sim.wind.kind = 'gridded': needs a `field` node (the turbulent field "
                          "settings of dropjax-simulate's config)")
    node.pop("_target_", None)
    try:
        return FieldConfig(**node)
    except Exception as err:  # FieldConfig validation names the setting
        raise ConfigError(f"field: {err}") from None


def check_sim(sim_cfg: dict) -> None:
    """The settings of the `sim` experiment checked (`simconfig.build_simulation`) without
    generating a turbulent field (a probe grid of its extent stands in)."""
    from ..validate import probe_grid

    cfg = copy.deepcopy(sim_cfg)
    probe = None
    if (cfg.get("wind") or {}).get("kind") in ("gridded", "field"):
        probe = probe_grid(_field_config(cfg))
        cfg["wind"] = {"kind": "gridded"}
    build_simulation(cfg, gridded_wind=probe)


def check_fit(c: dict) -> None:
    """The settings of a scalar or table fit checked before any work (the run-folder check
    of `dropjax-calibrate`): target, optimizer, model, data and, for synthetic data, the
    experiment; a file's contents are checked when it is read."""
    target = target_from_config(c)
    optimizer_settings(c)
    model = (c["sim"].get("model") or {}).get("name")
    if target.model != model:
        raise ConfigError(f"target.kind = {target.name!r} calibrates the {target.model} model, "
                          f"but sim.model.name = {model!r}")
    ck = Checker(c)
    kind = ck.choice("data.kind", ("synthetic", "files"))
    ck.number("data.sigma_pos", 1.0)
    ck.number("data.sigma_vel", 0.2)
    if kind == "files":
        ck.choice("data.experiment", ("file", "config"), "file")
        stride = c["data"].get("sample_stride", 1)
        if not (isinstance(stride, int) and not isinstance(stride, bool) and stride >= 1):
            ck.errors.append(f"data.sample_stride = {stride!r}: must be a whole number >= 1")
        path = c["data"].get("path")
        if not path or path == "???":
            ck.errors.append("data.path: missing; give a trajectories.nc file")
        elif not Path(str(path)).is_file():
            ck.errors.append(f"data.path = {str(path)!r}: no such file")
    elif kind == "synthetic":
        if c["target"].get("truth") is None:
            ck.errors.append(f"target.truth = null: synthetic data need a true "
                             f"{'CD' if target.name == 'scalar' else 'table'}")
        elif target.name == "scalar":
            ck.number("target.truth")
        check_sim(c["sim"])
    ck.fail_if_any()
    if target.name == "scalar":
        start_values(c, target, None, None)


def turbulent_field(cfg: dict):
    """The turbulent field of a `field` node (dropjax-simulate's `wind=field` experiment),
    from the field cache (`cache_dir`, default `windfield.default_cache_dir()`; generated
    there on a miss), as a `GriddedWind`."""
    from ..wind import gridded_from_dataset
    from ..windfield import default_cache_dir, load_or_generate

    fcfg = _field_config(cfg)
    ds = load_or_generate(fcfg, Path(cfg.get("cache_dir") or default_cache_dir()))
    return gridded_from_dataset(ds, dtype=cfg.get("integrator", {}).get("precision", "float64"))


def target_from_config(c: dict):
    """`ScalarCD` or `TableCD` (with its prior widths) of `target.kind`."""
    ck = Checker(c)
    kind = ck.choice("target.kind", ("scalar", "table"))
    kw = {k: ck.number(f"target.{k}", d) for k, d in
          (("smooth_sigma", 0.005), ("ridge_sigma", 0.25), ("ridge_center", 0.61))}
    ck.fail_if_any()
    return ScalarCD() if kind == "scalar" else TableCD(**kw)


def optimizer_settings(c: dict) -> OptimizerSettings:
    """Validated `OptimizerSettings` of the `optimizer` node (whole-number floats from the
    command line become ints)."""
    o = dict(c.get("optimizer") or {})
    fields = {f.name for f in dataclasses.fields(OptimizerSettings)}
    unknown = sorted(set(o) - fields)
    if unknown:
        raise ConfigError(f"optimizer: unknown setting(s) {unknown}; known: {sorted(fields)}")
    for k in ("max_iter", "memory_size", "patience", "max_linesearch_steps"):
        if isinstance(o.get(k), float) and float(o[k]).is_integer():
            o[k] = int(o[k])
    return OptimizerSettings(**o).validate()


def true_table(c: dict, sim):
    """The true CD table of synthetic data (`target.truth`: 'packaged' = `sim.aero`'s
    table, a CSV path, or None when unknown)."""
    from .. import aero

    true = c["target"].get("truth", "packaged")
    if true is None:
        return None
    if true == "packaged":
        return sim.params.aero
    return aero.load_table(path=str(true), dtype=sim.params.aero.cd.dtype)


def start_values(c: dict, target, truth_table, sim) -> np.ndarray:
    """The first guess: `target.start` (a number for the scalar; for the table
    {kind: constant, value} or {kind: scaled, scale, offset} of the true/packaged table)."""
    ck = Checker(c)
    if target.name == "scalar":
        x = ck.number("target.start")
        ck.fail_if_any()
        return np.asarray(x)
    if c["target"].get("start") is None:
        c = dict(c, target=dict(c["target"], start={"kind": "constant", "value": 0.61}))
        ck = Checker(c)
    kind = ck.choice("target.start.kind", ("constant", "scaled"), "constant")
    ref = np.asarray((truth_table if truth_table is not None else sim.params.aero).cd, float)
    if kind == "constant":
        out = np.full_like(ref, ck.number("target.start.value", 0.61))
    else:
        out = ref * ck.number("target.start.scale", 1.0) + ck.number(
            "target.start.offset", 0.0, positive=False)
    ck.fail_if_any()
    if not (np.all(np.isfinite(out)) and np.all(out > 0)):
        raise ConfigError(f"target.start = {c['target']['start']}: gives non-positive CD knots")
    return out


def observations(c: dict, target):
    """`(sim, obs, truth_params, truth_traj)`: synthetic observations of the `sim`
    experiment with the target's true values (`data=synthetic`), or a `trajectories.nc`
    (`data=files`; the truth is then unknown: None, None)."""
    ck = Checker(c)
    kind = ck.choice("data.kind", ("synthetic", "files"))
    sp, sv = ck.number("data.sigma_pos", 1.0), ck.number("data.sigma_vel", 0.2)
    ck.fail_if_any()
    if kind == "synthetic":
        sim = build_experiment(c["sim"])
        if target.name == "scalar":
            if c["target"].get("truth") is None:
                raise ConfigError("target.truth = null: synthetic data need a true CD")
            tv = ck.number("target.truth")
            ck.fail_if_any()
            truth = target.apply(sim.params, sim.params.cd * 0 + tv)
        else:
            tab = true_table(c, sim)
            if tab is None:
                raise ConfigError("target.truth = null: synthetic data need a true table")
            truth = target.apply(sim.params, tab.cd)
        obs, traj = synthetic_observations(sim, truth, sp, sv, seed=int(c["data"].get("seed", 0)))
        return sim, obs, truth, traj
    stride = c["data"].get("sample_stride", 1)
    if not (isinstance(stride, int) and not isinstance(stride, bool) and stride >= 1):
        ck.errors.append(f"data.sample_stride = {stride!r}: must be a whole number >= 1")
        ck.fail_if_any()
    source = ck.choice("data.experiment", ("file", "config"), "file")
    ck.fail_if_any()
    path = c["data"].get("path")
    ds = trajectories_layout(_read_trajectories(path))
    obs = observations_from_dataset(ds, sp, sv, sample_stride=stride)
    rt = obs.release_times
    sim_cfg = (experiment_from_file(ds, path, c["sim"]) if source == "file"
               else copy.deepcopy(c["sim"]))
    sim_cfg.setdefault("integrator", {})["save_dt"] = float(obs.t[1] - obs.t[0])
    alpha0 = None
    if "alpha" in ds.variables and target.name == "table":
        alpha0 = np.radians(np.asarray(ds["alpha"].transpose(*TRAJECTORY_DIMS).values,
                                       float)[:, 0])
    sim = build_experiment(sim_cfg, n_drops=int(rt.size), t_first=float(rt.min()),
                           t_last=float(rt.max()), duration=float(obs.t[-1]), alpha0=alpha0)
    sim = dataclasses.replace(sim, release_times=sim.release_times * 0 + rt)
    return sim, obs, None, None


#: The attributes of trajectories.nc the simulation of its experiment needs (data.experiment
#: = file): the resolved config, and the release as it was flown (a null vz_offset in the
#: config means "the terminal speed of the simulated CD", which the fit does not know).
FILE_ATTRIBUTES = ("dropjax_config", "release_z_m", "vz_offset_ms")


def experiment_from_file(ds, path, sim_cfg: dict) -> dict:
    """The `sim` config of the experiment a `trajectories.nc` was simulated in: its
    `dropjax_config` attribute (dropjax-simulate's resolved config), with the release as
    flown (`release_z_m`, `vz_offset_ms`) and the model node of `sim_cfg` (the model being
    calibrated; its CD is the fitted value). Raises `ConfigError` naming the file and the
    attribute that is missing or unreadable."""
    import json

    missing = [a for a in FILE_ATTRIBUTES if a not in ds.attrs]
    if missing:
        raise ConfigError(
            f"data.path = {str(path)!r}: attribute(s) {missing} missing; the fit needs the "
            "experiment the file was simulated in (written by dropjax-simulate). For a file "
            "from elsewhere, give the experiment under sim (wind, release.z, release.vz_offset, "
            "sonde, ...) and set data.experiment=config")
    try:
        cfg = json.loads(str(ds.attrs["dropjax_config"]))
        z, vz = float(ds.attrs["release_z_m"]), float(ds.attrs["vz_offset_ms"])
    except (ValueError, TypeError) as err:
        raise ConfigError(f"data.path = {str(path)!r}: attribute dropjax_config, release_z_m "
                          f"or vz_offset_ms unreadable ({err})") from None
    if not isinstance(cfg, dict):
        raise ConfigError(f"data.path = {str(path)!r}: attribute dropjax_config is not a "
                          "config mapping")
    for key in ("hydra", "output", "figures", "compare_models"):
        cfg.pop(key, None)
    if (cfg.get("wind") or {}).get("kind") == "sounding":
        cfg["wind"]["release_from_file"] = False  # the release below is the one flown
    cfg["model"] = copy.deepcopy((sim_cfg or {}).get("model") or cfg.get("model") or {})
    rel = cfg.setdefault("release", {})
    rel.update(z=z, vz_offset=vz)
    return cfg


def _read_trajectories(path):
    """The `trajectories.nc` of `data.path`, loaded (the file closed)."""
    import xarray as xr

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
        return ds.load()


@dataclasses.dataclass
class FitExperiment:
    """Everything a fit of target scalar or table needs (`build_fit`).

    - `sim`: the `Simulation`; `obs`: the `Observations`; `target`, `settings`.
    - `truth`: true `SondeParams` (None for files); `true_values`: the target's true values
      (numpy, or None); `traj`: the noiseless true trajectory (None for files).
    - `start`: first guess (numpy); `spec`, `prob`: from `build_problem`.
    """

    sim: Any
    obs: Observations
    target: Any
    settings: OptimizerSettings
    truth: Any
    true_values: np.ndarray | None
    traj: Any
    start: np.ndarray
    spec: Spec
    prob: Problem


def build_fit(c: dict) -> FitExperiment:
    """Validate the config of a scalar or table fit and build its problem (observations
    simulated or read; nothing optimised yet)."""
    target = target_from_config(c)
    settings = optimizer_settings(c)
    model = (c["sim"].get("model") or {}).get("name")
    if target.model != model:
        raise ConfigError(f"target.kind = {target.name!r} calibrates the {target.model} model, "
                          f"but sim.model.name = {model!r}")
    sim, obs, truth, traj = observations(c, target)
    spec, prob = build_problem(sim, obs, target, checkpoint=bool(c.get("checkpoint", True)))
    true_values = None if truth is None else np.asarray(target.get(truth), float)
    start = start_values(c, target, None if truth is None else truth.aero, sim)
    return FitExperiment(sim=sim, obs=obs, target=target, settings=settings, truth=truth,
                         true_values=true_values, traj=traj, start=start, spec=spec, prob=prob)


def _value(x):
    """A scalar as a float, an array as a list (for the JSON summary)."""
    return x.tolist() if np.ndim(x) else float(x)


def fit_report(ex: FitExperiment, res, data_kind: str | None = None,
               resolution_threshold: float = 0.5):
    """The summary of a fit (`calibration.json` without files and timings): fitted, true,
    relative error, losses, the posterior std and, for the table, its diagnostics.

    **Arguments:** `ex` from `build_fit`; `res` the `FitResult`; `data_kind` (recorded);
    `resolution_threshold`: see `identifiability.table_diagnostics`.

    **Returns:** `(summary, table)`: the dict and the `AeroTable` the table diagnostics
    refer to (None for the scalar or a diverged fit).
    """
    import jax.numpy as jnp

    from .identifiability import information, table_report
    from .objective import loss

    sim, obs, fitted, true_vals = ex.sim, ex.obs, res.phys, ex.true_values
    out = dict(target=ex.target.name, status=res.status, message=res.message,
               model=sim.model.name, optimizer=ex.settings.name, fitted=_value(fitted),
               true=None if true_vals is None else _value(true_vals), start=_value(ex.start),
               rel_err=None if true_vals is None else _value((fitted - true_vals) / true_vals),
               iterations=res.iterations, final_loss=res.loss, loss_at_truth=None,
               n_drops=obs.n_drops, n_valid_samples=obs.n_valid, sigma_pos_m=obs.sigma_pos,
               sigma_vel_ms=obs.sigma_vel, data=data_kind, checkpoint=ex.spec.checkpoint)
    if true_vals is not None:
        out["loss_at_truth"] = float(loss(jnp.asarray(true_vals, sim.dt.dtype), ex.prob,
                                          ex.spec))
    if res.status == "diverged":
        return out, None
    info = information(jnp.asarray(fitted, sim.dt.dtype), ex.prob, ex.spec)
    out["posterior_std"] = info["std"].tolist() if fitted.ndim else float(info["std"][0])
    if ex.target.name == "scalar":
        out["posterior_rel_std"] = float(info["std"][0] / fitted)
        return out, None
    diag, table = table_report(sim, ex.target, ex.prob, ex.spec, fitted, ex.start, info,
                               ex.truth, ex.traj, obs.valid, resolution_threshold)
    out["table"] = diag
    out.update({k: diag[k] for k in ("rms_visited", "rms_constrained_knots", "max_abs_visited")
                if k in diag})
    return out, table
