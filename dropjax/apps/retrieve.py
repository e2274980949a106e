"""`dropjax-retrieve`: corrected winds of measured sondes (Li & Miller's methods on real files).

    dropjax-loop data='../shared/data/real/pydropsonde_example/HALO/2024*/Level_1/*QC.nc'
    dropjax-retrieve data='../shared/data/real/pydropsonde_example/HALO/2020*/Level_1/*QC.nc' \
        drag_law=fitted drag_law.file=outputs/loop/DATE/TIME/drag_law.yaml

For every sonde (ASPEN QC, AVAPS D and pydropsonde Level 2 files, through the readers; a sonde
described by a QC and a D file once): conventional and Eq. 19 vertical winds with their total
1-sigma and its parts, and the horizontal winds the file allows (`dropjax.retrieve`); the
independent checks (fall-time closure, surface w, height trend) for the chosen law and for
ASPEN's. Writes one CF netCDF per sonde and `gridded.nc` (pydropsonde's layout), the
quicklooks and, last, `retrieve.json`. Bad files are listed with reasons; the batch goes on. A
bad setting stops with one message naming it (exit 2) before any work.
"""
from __future__ import annotations

import logging
from pathlib import Path

import hydra
from omegaconf import DictConfig, OmegaConf

from dropjax.apps.shell import console, entry, output_dir, run_app, use_precision

log = logging.getLogger("dropjax.retrieve")


def _auto_or_number(ck, key):
    """None for 'auto', else a number >= 0 (checked)."""
    from dropjax.validate import lookup

    v = lookup(ck.cfg, key)
    if isinstance(v, str) and v == "auto":
        return None
    return ck.number(key, allow_zero=True)


def settings(cfg):
    """Every setting checked before any work: `(RetrieveSettings, law, sonde_params, extra)`,
    `extra`: scatter SD (None: auto), whether to run the fall-time check, the grid."""
    from dropjax import sanity
    from dropjax.environment import read_drag_law
    from dropjax.retrieve import FALL_SOURCES, RetrieveSettings
    from dropjax.simconfig import Checker

    ck = Checker(OmegaConf.to_container(cfg, resolve=True))
    if OmegaConf.is_missing(cfg, "data"):
        ck.errors.append("data = ???: give the sondes: data='<file | folder | glob>' or a list")
    ck.choice("kind", ("qc", "avaps_d", "both", "level2"))
    ck.choice("prefer", ("qc", "avaps_d"))
    source = ck.choice("fall_source", FALL_SOURCES)
    hum = ck.choice("samples.humidity", ("dry", "moist"))
    ck.output_name("output.json")
    ck.output_name("output.folder")
    ck.output_name("output.gridded")
    period = ck.number("derivatives.period_s")
    gap = ck.number("derivatives.max_gap_s")
    if period == period and gap == gap and period > 0 and period < 1.0:
        ck.errors.append(f"derivatives.period_s = {period}: below 1 s the spline follows the "
                         "2-4 Hz GPS noise; use >= 1")
    st = RetrieveSettings(skip_start_s=ck.number("samples.skip_start_s", allow_zero=True),
                          min_fall_speed=ck.number("samples.min_fall_speed", allow_zero=True),
                          min_samples=int(ck.number("samples.min_samples") or 1),
                          period_s=period, max_gap_s=gap,
                          vz_sigma_ms=_auto_or_number(ck, "noise.vz_sigma_ms"),
                          fall_source=source, humidity=hum,
                          p_sigma_pa=ck.number("uncertainty.p_sigma_pa", allow_zero=True),
                          t_sigma_k=ck.number("uncertainty.t_sigma_k", allow_zero=True),
                          spike_sigma=ck.number("samples.spike_sigma", allow_zero=True),
                          spike_floor_ms=ck.number("samples.spike_floor_ms", allow_zero=True))
    scatter = _auto_or_number(ck, "uncertainty.scatter_sd_log_cd")
    grid = (ck.number("grid.dz_m"), ck.number("grid.max_gap_m"))
    ck.number("figures_max_sondes", allow_zero=True)
    ck.choice("output.sonde_format", ("netcdf3", "netcdf4"))
    ck.choice("checks.fall_time", ("quadrature", "replay", "none"))
    # the whole drag_law.yaml (each sonde its own type's law); the Re factor always evaluated
    # (the law's uncertainty needs its gradient in beta)
    law = read_drag_law(ck, view="file", required=True, reynolds=True, check_range=True)
    sp = OmegaConf.to_container(cfg.sonde_params) if cfg.sonde_params is not None else None
    ck.errors += sanity.sonde_params_errors(sp)
    ck.fail_if_any()
    return st, law, sp, {"scatter": scatter, "grid": grid}


def check_settings(cfg) -> None:
    """Every setting checked, nothing read or written: the check `validate.ValidateFirst`
    runs before Hydra creates the run folder (`ConfigError` naming each bad setting)."""
    settings(cfg)


def run(cfg: DictConfig, out_dir: Path) -> dict:
    """Validate, read, retrieve every sonde, check, write (`retrieve.batch_run.run_batch`).
    Returns the report."""
    use_precision("float64")
    from dropjax.retrieve.batch_run import BatchPlan, run_batch
    from dropjax.simconfig import check_writable

    st, law, sp, extra = settings(cfg)
    check_writable(out_dir, (str(cfg.output.json), str(cfg.output.folder),
                             str(cfg.output.gridded)), claim=True)
    plan = BatchPlan(data=[str(x) for x in cfg.data] if OmegaConf.is_list(cfg.data)
                     else str(cfg.data), kind=str(cfg.kind), prefer=str(cfg.prefer),
                     folder=str(cfg.output.folder), gridded=str(cfg.output.gridded),
                     json=str(cfg.output.json), sonde_format=str(cfg.output.sonde_format),
                     law_kind=str(cfg.drag_law.kind), fall_time=str(cfg.checks.fall_time),
                     figures=bool(cfg.figures), figures_max_sondes=cfg.figures_max_sondes,
                     grid=extra["grid"], config=OmegaConf.to_container(cfg, resolve=True))
    return run_batch(plan, out_dir, st, law, sp, extra["scatter"])


@hydra.main(version_base="1.3", config_path="pkg://dropjax.configs", config_name="retrieve")
def _main(cfg: DictConfig) -> None:
    out_dir = output_dir()
    run_app("dropjax-retrieve", lambda: run(cfg, out_dir), out_dir)


def main() -> None:
    """Console-script entry point."""
    entry("dropjax-retrieve", _main)


script = console(main)   # the console script: main(), then the process ends at once


if __name__ == "__main__":
    main()
