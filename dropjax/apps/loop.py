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
import math
from pathlib import Path

import hydra
from omegaconf import DictConfig, OmegaConf

from dropjax.apps.shell import entry, output_dir, run_app

log = logging.getLogger("dropjax.loop")

KINDS = ("qc", "avaps_d", "both")
MIXED = ("reject", "keep")


def _loss(plain: dict) -> str:
    """`fit.loss`, with 'auto' resolved: Huber's for raw D files (their GPS spikes), least
    squares for ASPEN's filtered QC files."""
    loss = str(plain.get("fit", {}).get("loss", "auto"))
    if loss == "auto":
        return "huber" if plain.get("kind") in ("avaps_d", "both") else "l2"
    return loss


def settings_from_config(cfg) -> LoopSettings:  # noqa: F821
    """Validated :class:`dropjax.loop.LoopSettings` from the Hydra config.

    **Arguments:** `cfg`: the app's config (a DictConfig or a plain dict).

    **Returns:** the settings. Raises `dropjax.simconfig.ConfigError` listing every bad
    setting (named with its value): data missing, numbers that are not numbers, unknown
    choices, and the loop's own rules (``LoopSettings.problems``).
    """
    from dropjax.loop import CriterionSettings, EffectSettings, FeatureSettings, LoopSettings
    from dropjax.loop.features import GROUP_KEYS
    from dropjax.simconfig import Checker

    plain = OmegaConf.to_container(cfg, resolve=True) if OmegaConf.is_config(cfg) else cfg
    ck = Checker(plain)
    if plain.get("data") in (None, "???"):
        ck.errors.append("data is required: data='<file | folder | glob>'")
    ck.choice("kind", KINDS)
    ck.choice("mixed", MIXED)

    def num(key):  # signs and ranges are the loop's own rules (LoopSettings.problems)
        return ck.number(key, positive=False)

    def whole(key, default: int):
        x = num(key)
        return int(x) if math.isfinite(x) else default  # NaN: refused by the Checker already

    def _auto_number(ck_, key):  # 'auto' (or null): None, the loop estimates it
        from dropjax.validate import lookup

        v = lookup(plain, key, "auto")
        return None if v in (None, "auto") else ck_.number(key)

    band = plain.get("effects", {}).get("pendulum_band_hz")
    try:
        band = tuple(float(x) for x in band)
        if len(band) != 2:
            raise ValueError
    except (TypeError, ValueError):
        ck.errors.append(f"effects.pendulum_band_hz = {band!r}: must be [low, high] in Hz")
        band = EffectSettings().pendulum_band_hz
    feats = FeatureSettings(
        t_min_s=num("samples.t_min_s"), skip_record_start_s=num("samples.skip_record_start_s"),
        min_fall_speed=num("samples.min_fall_speed"),
        accel_window_s=num("samples.accel_window_s"), block_s=num("samples.block_s"),
        r_dry=num("baseline.r_dry"), rho_constant=num("baseline.rho_constant"),
        min_samples=whole("samples.min_samples", FeatureSettings.min_samples),
        thin=whole("samples.thin", FeatureSettings.thin))
    effs = EffectSettings(g=num("baseline.g"), layer_m=num("effects.layer_m"),
                          re_ref=num("effects.re_ref"),
                          group_by=str(ck.choice("effects.group_by", GROUP_KEYS, "flight")),
                          w_prior_sd_ms=num("effects.w_prior.sd_ms"),
                          w_prior_surface_m=num("effects.w_prior.surface_m"),
                          w_prior_length_m=num("effects.w_prior.length_m"),
                          w_prior_column_mean_sd_ms=num("effects.w_prior.column_mean_sd_ms"),
                          w_prior_max_z=num("effects.w_prior.max_z"),
                          w_data_sd_ms=_auto_number(ck, "effects.w_prior.data_sd_ms"),
                          transient_tau_max_s=num("effects.transient_tau_max_s"),
                          pendulum_band_hz=band,
                          pendulum_window_s=num("effects.pendulum_window_s"),
                          loss=_loss(plain),
                          huber_k=num("fit.huber_k") if "fit" in plain else 1.345)
    dc = CriterionSettings
    crit = CriterionSettings(folds=whole("criterion.folds", dc.folds), z=num("criterion.z"),
                             min_rel_gain=num("criterion.min_rel_gain"),
                             one_se=bool(plain.get("criterion", {}).get("one_se")),
                             seed=whole("criterion.seed", dc.seed),
                             max_steps=whole("criterion.max_steps", dc.max_steps),
                             pairs=bool(plain.get("criterion", {}).get("pairs", True)),
                             z_remove=num("criterion.z_remove"))
    st = LoopSettings(features=feats, effects=effs, criterion=crit,
                      base_density=str(plain.get("baseline", {}).get("density")),
                      candidates=tuple(str(x) for x in (plain.get("candidates") or ())),
                      horizontal=bool(plain.get("horizontal")),
                      posterior_samples=whole("posterior.samples", 0),
                      posterior_warmup=whole("posterior.warmup", 500),
                      posterior_chains=whole("posterior.chains", 2))
    ck.errors += st.problems()
    ck.errors += _count_and_sonde_errors(plain)
    ck.fail_if_any()
    return st


def _count_and_sonde_errors(plain: dict) -> list[str]:
    """`criterion.max_steps` a whole number >= 0 (-1 was accepted) and the
    sonde settings given by hand (`sonde_params`, in the range of real sondes: a negative mass
    flew inside the batch)."""
    from dropjax import sanity
    from dropjax.validate import lookup

    out = []
    v = lookup(plain, "criterion.max_steps")
    if v is not None and (isinstance(v, bool) or not isinstance(v, (int, float))
                          or v != int(v) or v < 0):
        out.append(f"criterion.max_steps = {v!r}: must be a whole number >= 0 (the most "
                   "steps of the stepwise selection)")
    return out + sanity.sonde_params_errors(plain.get("sonde_params"))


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


if __name__ == "__main__":
    main()
