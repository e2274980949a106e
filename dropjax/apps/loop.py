"""`dropjax-loop`: the closed loop between the fall model and measured falls.

    dropjax-loop data='../shared/data/real/pydropsonde_example/HALO/2024*/Level_1/*QC.nc' \
        holdout='[../shared/data/real/pydropsonde_example/HALO/2020*/Level_1/*QC.nc,../shared/data/real/pydropsonde_example/P3/2020*/Level_1/*QC.nc]'

Writes `drag_law.yaml` (the final model's drag law per sonde type with its covariance, which
`drag_law=fitted drag_law.file=PATH` loads in dropjax-simulate, dropjax-replay and
dropjax-retrieve), the figures and `loop_report.json` (atomically, last) into the Hydra run
directory.
Bad files are listed in the report with their reasons; a batch without two usable sondes, or
a bad setting, stops with one message and exit status 2, before anything is written. Every
setting is checked (`dropjax.simconfig.Checker`) before any work.
"""
from __future__ import annotations

import logging
from pathlib import Path

import hydra
from omegaconf import DictConfig, OmegaConf

from dropjax.apps.shell import console, entry, output_dir, run_app
from dropjax.loop.settings import settings_from_config

log = logging.getLogger("dropjax.loop")

def check_settings(cfg) -> None:
    """Every setting checked, nothing read or written: the check `validate.ValidateFirst`
    runs before Hydra creates the run folder (`ConfigError` naming each bad setting)."""
    settings_from_config(cfg)


def _source(x):
    if x is None:
        return None
    if OmegaConf.is_list(x) or isinstance(x, (list, tuple)):
        return [str(v) for v in x]
    return str(x)


def run(cfg: DictConfig, out_dir: Path) -> dict:
    """The app's work; returns the report. Raises `dropjax.simconfig.ConfigError` (a
    `dropjax.loop.LoopError` for the data) for bad input or settings, before anything is
    written."""
    from dropjax.loop import make_figures, run_loop, write_report_atomic
    from dropjax.simconfig import check_writable

    st = settings_from_config(cfg)
    check_writable(out_dir, ("loop_report.json", "drag_law.yaml"), claim=True)
    sonde_params = (OmegaConf.to_container(cfg.sonde_params)
                    if cfg.sonde_params is not None else None)
    result = run_loop(_source(cfg.data), _source(cfg.holdout), st, kind=str(cfg.kind),
                      mixed=str(cfg.mixed), sonde_params=sonde_params, log=log.info)
    _check_results(result)
    report = result.report
    report["config"] = OmegaConf.to_container(cfg, resolve=True)
    figures = []
    if cfg.figures:
        try:
            figures = make_figures(result, out_dir)
        except Exception as err:  # a figure must not cost the report
            report.setdefault("warnings", []).append(f"figures failed: {err}")
    report["figures"] = figures
    result.drag_law.write(out_dir / "drag_law.yaml")
    report["drag_law_file"] = "drag_law.yaml"
    write_report_atomic(report, out_dir / "loop_report.json")
    return report


def _check_results(result) -> None:
    """The final model physical before drag_law.yaml and the report are written
    (`sanity.Results`): each law in the ranges `fall.DragLawFile.read` accepts, a finite,
    positive semi-definite covariance, fall-speed RMS values below `FALL_SPEED_MAX`."""
    import numpy as np

    from dropjax import fall, sanity

    res = sanity.Results("check the files' sonde settings or sonde_params")
    law = result.drag_law
    res.within("drag law re_ref", law.re_ref, *fall.RE_REF_RANGE, allow_nan=False)
    for typ, e in law.laws.items():
        res.within(f"{typ} cd_scale", e.get("cd_scale"), *fall.CD_SCALE_RANGE, allow_nan=False)
        res.within(f"{typ} beta", e.get("beta", 0.0), *fall.BETA_RANGE, allow_nan=False)
        if e.get("cov") is not None:
            c = np.asarray(e["cov"], float).reshape(2, 2)
            lam = np.linalg.eigvalsh(0.5 * (c + c.T)) if np.all(np.isfinite(c)) else [np.nan]
            res.within(f"{typ} covariance eigenvalues", lam, -1e-12, np.inf, allow_nan=False)
    for key in ("rms_before_ms", "rms_after_ms"):
        res.within(key, result.report.get(key), 0.0, sanity.FALL_SPEED_MAX, "m/s")
    res.fail_if_any()


@hydra.main(version_base="1.3", config_path="pkg://dropjax.configs", config_name="loop")
def _main(cfg: DictConfig) -> None:
    out_dir = output_dir()
    report = run_app("dropjax-loop", lambda: run(cfg, out_dir), out_dir)
    n_rej = len(report["data"]["fit"]["rejected"])
    log.info("effects added: %s", ", ".join(report["effects_added"]) or "none")
    def rms(x):  # None where nothing was held out or scored: a summary line copes
        return "-" if x is None else f"{x:.3f}"

    log.info("held-out (%s) fall-speed RMS: %s -> %s m/s", report.get("heldout"),
             rms(report.get("rms_before_ms")), rms(report.get("rms_after_ms")))

    def ms(x):
        return "-" if x is None else f"{x:+.2f}"

    for b in report.get("heldout_by_band", []):
        log.info("  %4.0f-%2.0f km (%d sondes): mean fall-speed residual (measured - model, + "
                 "falls faster) %s (ASPEN) -> %s (shared law only)"
                 " / %s (with per-sonde terms) m/s", *b["band_km"], b["n_sondes"],
                 ms(b["before_mean_ms"]), ms(b["shared_only_mean_ms"]),
                 ms(b["with_per_sonde_terms_mean_ms"]))
    if n_rej:
        log.info("%d fitting file(s) rejected (listed in the report)", n_rej)
    log.info("drag law: %s; report: %s", out_dir / "drag_law.yaml", out_dir / "loop_report.json")


def main() -> None:
    """Console-script entry point."""
    entry("dropjax-loop", _main)


script = console(main)   # the console script: main(), then the process ends at once


if __name__ == "__main__":
    main()
