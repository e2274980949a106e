"""`dropjax-replay`: measured sondes flown through their own measured air and wind.

    dropjax-replay data='../shared/data/real/pydropsonde_example/HALO/2020*/Level_1/*QC.nc' \
        drag_law=fitted drag_law.file=outputs/calibrate/.../drag_law.yaml

All sondes of the batch fly in ONE jitted, vmapped call (`dropjax.replay`). Writes
`replay.nc`, the figures and, last, `replay.json` into the Hydra run directory. Files that
cannot be flown are listed with their reasons; the batch goes on. A bad setting stops with one
message naming it (exit 2) before anything is read or written.
"""
from __future__ import annotations

import logging
from pathlib import Path

import hydra
from omegaconf import DictConfig, OmegaConf

from dropjax.apps.shell import console, entry, output_dir, run_app, use_precision
from dropjax.replay.run import ReplaySettings

log = logging.getLogger("dropjax.replay")
#: integrator.time_margin above this is refused before any work (issue 26: 1e6 tried to
#: allocate 86 GB)
MAX_TIME_MARGIN = 10.0
#: integrator.dt below this is refused before any work (1e-6 ran for ages)
MIN_DT = 1.0e-3


def _source(x):
    if OmegaConf.is_list(x) or isinstance(x, (list, tuple)):
        return [str(v) for v in x]
    return str(x)


def settings(cfg) -> ReplaySettings:
    """Every setting checked (named with its value on failure) before any work."""
    from dropjax import sanity
    from dropjax.environment import read_drag_law
    from dropjax.models import MODELS
    from dropjax.simconfig import Checker
    from dropjax.sounding import FallSettings

    plain = OmegaConf.to_container(cfg, resolve=True)
    ck = Checker(plain)
    if OmegaConf.is_missing(cfg, "data"):
        ck.errors.append("data = ???: give the sondes: data='<file | folder | glob>' or a list")
    ck.choice("kind", ("qc", "avaps_d", "both"))
    model = ck.choice("model.name", MODELS)
    ck.choice("baseline", ("aspen", None))
    hum = ck.choice("fall.humidity", ("dry", "moist"))
    ck.choice("wind_w", ("none", "aspen"))
    ck.output_name("output.json")
    ck.output_name("output.netcdf")
    prec = ck.choice("integrator.precision", ("float64", "float32"))
    fs = FallSettings(skip_start_s=ck.number("fall.skip_start_s", allow_zero=True),
                      min_fall_speed=ck.number("fall.min_fall_speed", allow_zero=True),
                      min_samples=int(ck.number("fall.min_samples") or 0), humidity=hum,
                      dz=ck.number("fall.dz"))
    dt, save_dt = ck.number("integrator.dt"), ck.number("integrator.save_dt")
    margin = ck.number("integrator.time_margin")
    if margin == margin and margin < 1.0:
        ck.errors.append(f"integrator.time_margin = {margin}: must be >= 1 (the replay must "
                         "outlast the longest measured fall)")
    elif margin == margin and margin > MAX_TIME_MARGIN:
        ck.errors.append(f"integrator.time_margin = {margin:g}: more than {MAX_TIME_MARGIN:g} x "
                         "the longest measured fall (a 15 min fall integrated for "
                         f"{margin * 0.25:.3g} h); the default 1.3 leaves room for a fall the "
                         "law slows by 30 %")
    if dt > 0 and save_dt > 0 and abs(save_dt / dt - round(save_dt / dt)) > 1e-9:
        ck.errors.append(f"integrator.save_dt = {save_dt} is not a whole multiple of "
                         f"integrator.dt = {dt}")
    if dt == dt and 0 < dt < MIN_DT:
        ck.errors.append(f"integrator.dt = {dt:g}: below {MIN_DT:g} s, where nothing changes but "
                         f"the cost (a 15 min fall is {900 / dt:.3g} RK4 steps per sonde; RK4 "
                         "at the default 0.05 s is converged to millimetres)")
    if dt == dt and dt > 0.2:
        ck.errors.append(f"integrator.dt = {dt}: too large for a stable RK4 step of a sonde's "
                         "drag relaxation (~1 s near the surface); use <= 0.2 s")
    # the whole drag_law.yaml (each sonde flies its own type's law) unless sonde_type picks one
    law = read_drag_law(ck, view="file_or_type", required=True, check_range=True)
    sp = OmegaConf.to_container(cfg.sonde_params) if cfg.get("sonde_params") else None
    ck.errors += sanity.sonde_params_errors(sp)
    ck.fail_if_any()
    use_precision(prec)
    return ReplaySettings(fall=fs, law=law, model=model, dt=dt, save_dt=save_dt, margin=margin,
                          dtype=prec, sonde_params=sp, data=_source(cfg.data),
                          kind=str(cfg.kind), wind_w=str(cfg.wind_w), baseline=cfg.baseline,
                          law_kind=str(cfg.drag_law.kind),
                          law_file=OmegaConf.select(cfg, "drag_law.file",
                                                    throw_on_missing=False),
                          netcdf=str(cfg.output.netcdf), json=str(cfg.output.json),
                          figures=bool(cfg.figures),
                          config=OmegaConf.to_container(cfg, resolve=True))


def check_settings(cfg) -> None:
    """Every setting checked, nothing read or written: the check `validate.ValidateFirst`
    runs before Hydra creates the run folder (`ConfigError` naming each bad setting)."""
    settings(cfg)


def run(cfg: DictConfig, out_dir: Path) -> dict:
    """Validate, read, fly, compare, write (`replay.run.run_replay`). Raises ConfigError for
    bad settings or a batch with no flyable sonde."""
    from dropjax import fall, progress
    from dropjax.replay.run import run_replay
    from dropjax.simconfig import check_writable

    st = settings(cfg)
    if isinstance(st.law, fall.DragLawFile):
        for item in st.law.unused_by_replay():
            log.warning("drag_law.yaml: not used by the replay: %s", item)
    check_writable(out_dir, (st.json, st.netcdf), claim=True)
    with progress.Stages(4 + st.with_baseline, desc="dropjax-replay") as stages:
        return run_replay(st, out_dir, stages)


@hydra.main(version_base="1.3", config_path="pkg://dropjax.configs", config_name="replay")
def _main(cfg: DictConfig) -> float:
    out_dir = output_dir()
    rep = run_app("dropjax-replay", lambda: run(cfg, out_dir), out_dir)
    return float(rep["summary"]["vz_rms_ms"])


def main() -> None:
    """Console-script entry point."""
    entry("dropjax-replay", _main)


script = console(main)   # the console script: main(), then the process ends at once


if __name__ == "__main__":
    main()
