"""`dropjax-retrieve`: corrected winds of measured sondes (Li & Miller's methods on real files).

    dropjax-retrieve data='../shared/data/real/pydropsonde_example/HALO/2020*/Level_1/*QC.nc' \
        drag_law=fitted drag_law.file=outputs/calibrate/.../drag_law.yaml

For every sonde (ASPEN QC and AVAPS D files, through the readers): conventional and Eq. 19
vertical winds with 1-sigma uncertainties, and the horizontal winds the file allows
(`dropjax.retrieve`). Writes one CF netCDF per sonde, the quicklooks and, last,
`retrieve.json` (bands of 1 km, per sonde). Bad files are listed with reasons; the batch
goes on. A bad setting stops with one message naming it (exit 2) before any work.
"""
from __future__ import annotations

import logging
import time
from pathlib import Path

import hydra
from omegaconf import DictConfig, OmegaConf

log = logging.getLogger("dropjax.retrieve")


def settings(cfg):
    """Every setting checked before any work: `(RetrieveSettings, law, sonde_params)`."""
    from dropjax import fall, sanity
    from dropjax.retrieve import RetrieveSettings
    from dropjax.simconfig import Checker

    ck = Checker(OmegaConf.to_container(cfg, resolve=True))
    if OmegaConf.is_missing(cfg, "data"):
        ck.errors.append("data = ???: give the sondes: data='<file | folder | glob>' or a list")
    ck.choice("kind", ("qc", "avaps_d", "both"))
    hum = ck.choice("samples.humidity", ("dry", "moist"))
    ck.output_name("output.json")
    ck.output_name("output.folder")
    period = ck.number("derivatives.period_s")
    gap = ck.number("derivatives.max_gap_s")
    if period == period and gap == gap and period > 0 and period < 1.0:
        ck.errors.append(f"derivatives.period_s = {period}: below 1 s the spline follows the "
                         "2-4 Hz GPS noise; use >= 1")
    st = RetrieveSettings(skip_start_s=ck.number("samples.skip_start_s", allow_zero=True),
                          min_fall_speed=ck.number("samples.min_fall_speed", allow_zero=True),
                          min_samples=int(ck.number("samples.min_samples") or 1),
                          period_s=period, max_gap_s=gap,
                          vz_sigma_ms=ck.number("noise.vz_sigma_ms", allow_zero=True),
                          humidity=hum)
    law = None
    kind = ck.choice("drag_law.kind", ("paper", "aspen", "fitted"))
    if kind == "fitted":
        path = OmegaConf.select(cfg, "drag_law.file", throw_on_missing=False)
        if path in (None, "???"):
            ck.errors.append("drag_law.file = ???: drag_law=fitted needs a drag_law.yaml "
                             "(dropjax-calibrate target=drag_law, or written by hand)")
        else:
            try:
                law = fall.DragLawFile.read(path)
            except fall.DragLawError as err:
                ck.errors.append(str(err))
    elif kind in ("paper", "aspen"):
        numbers = (ck.number("drag_law.cd_scale", 1.0),
                   ck.number("drag_law.beta", 0.0, positive=False),
                   ck.number("drag_law.re_ref", fall.RE_REF))
        ck.errors += fall.law_setting_errors(*numbers)
        law = fall.DragLaw.make(*numbers, reynolds=True)
    sp = OmegaConf.to_container(cfg.sonde_params) if cfg.sonde_params is not None else None
    ck.errors += sanity.sonde_params_errors(sp)
    ck.fail_if_any()
    return st, law, sp


def check_settings(cfg) -> None:
    """Every setting checked, nothing read or written: the check `validate.ValidateFirst`
    runs before Hydra creates the run folder (`ConfigError` naming each bad setting)."""
    settings(cfg)


def _say_unused(law) -> None:
    """Log what a loop's drag_law.yaml carries that the retrieval does not use, and the
    scatter its w_sigma includes."""
    from dropjax import fall

    if not isinstance(law, fall.DragLawFile):
        return
    for item in law.unused_by_replay():
        log.warning("drag_law.yaml: not used by the retrieval: %s", item)
    sd = law.scatter_sd_log_cd()
    log.info("w_sigma includes the drag law's covariance%s", (
        f" and one sonde's scatter about the law (SD {sd:.3f} in log CD, a new flight's)"
        if sd > 0 else " only (the file states no sonde-to-sonde scatter)"))


def _law_of(law, sonde_type):
    from dropjax import fall

    if isinstance(law, fall.DragLawFile):
        return law.law(sonde_type), law.prediction_covariance(sonde_type)
    return law, None


def _not_physical(r: dict) -> str | None:
    """What is not physical in one sonde's retrieval (`sanity.Results`), or None: every w
    within `VERTICAL_WIND_MAX`, the fall-mean w within `VERTICAL_WIND_MEAN_MAX` (w is the fall
    speed minus the law's: a wrong m, A or CD shifts it all), u and v within
    `HORIZONTAL_WIND_MAX`."""
    import numpy as np

    from dropjax import sanity
    from dropjax.retrieve import W_METHODS

    res = sanity.Results()
    for m in W_METHODS:
        w = np.asarray(r.get(f"w_{m}", []), float)
        res.speed(f"w_{m}", w, sanity.VERTICAL_WIND_MAX)
        if np.isfinite(w).any():
            res.speed(f"mean w_{m}", float(np.nanmean(w)), sanity.VERTICAL_WIND_MEAN_MAX)
    for k in [k for k in r if k.startswith(("u_", "v_")) and not k.startswith("u_sigma")]:
        if isinstance(r[k], np.ndarray) and r[k].dtype.kind == "f":
            res.speed(k, r[k], sanity.HORIZONTAL_WIND_MAX)
    return res.text()


def run(cfg: DictConfig, out_dir: Path) -> dict:
    """Validate, read, retrieve every sonde, write. Returns the report."""
    import jax

    jax.config.update("jax_enable_x64", True)
    from dropjax import io
    from dropjax.output import write_atomic, write_json_atomic
    from dropjax.retrieve import RetrievalError, bands, figures, retrieve_sonde, sonde_dataset
    from dropjax.simconfig import ConfigError, check_writable

    st, law, sp = settings(cfg)
    check_writable(out_dir, (str(cfg.output.json), str(cfg.output.folder)), claim=True)
    _say_unused(law)
    t0 = time.perf_counter()
    src = [str(x) for x in cfg.data] if OmegaConf.is_list(cfg.data) else str(cfg.data)
    batch = io.read_batch(src, kind=str(cfg.kind), mixed="keep")
    rejected = [{"source_file": e.path, "reason": e.reason, "code": e.code}
                for e in batch.errors]
    rows, sondes = [], []
    folder = out_dir / str(cfg.output.folder)
    if sp is not None:
        io.apply_sonde_params(batch.sondes, sp)
    for k, ds in enumerate(batch.sondes):
        typ = str(ds.attrs.get("sonde_type", ""))
        try:
            the_law, cov = _law_of(law, typ)
            r = retrieve_sonde(ds, the_law, cov, st)
        except (RetrievalError, ValueError) as err:
            rejected.append({"source_file": str(ds.attrs.get("source_file", "?")),
                             "reason": getattr(err, "reason", str(err)),
                             "code": getattr(err, "code", "no_law")})
            continue
        problem = _not_physical(r)
        if problem:  # a sonde whose winds cannot be: listed, not written as a result
            rejected.append({"source_file": str(ds.attrs.get("source_file", "?")),
                             "reason": f"retrieved winds not physical: {problem}",
                             "code": "not_physical"})
            log.warning("%s: retrieved winds not physical, not written: %s",
                        ds.attrs.get("source_file", "?"), problem)
            continue
        name = Path(r["info"]["source_file"]).name
        path = folder / (name.replace(".nc", "") .replace(".", "_") + "_winds.nc")
        write_atomic(sonde_dataset(r, ds, {"drag_law": str(cfg.drag_law.kind)}), path)
        rows.append(r)
        sondes.append({**r["info"], "file": str(path), "bands": bands([r])})
        log.info("[%d/%d] %s: %d samples, methods w: conventional, eq19_no_accel, eq19; u: %s",
                 k + 1, len(batch.sondes), name, r["info"]["n_samples"],
                 ", ".join(r["info"]["horizontal_methods"]) or "none")
    if not rows:
        raise ConfigError(f"data = {cfg.data}: no sonde could be retrieved"
                          + "".join(f"\n  {x['source_file']}: {x['reason']}" for x in rejected))
    table = bands(rows)
    figs = []
    if cfg.figures:
        try:
            figs = figures(rows, table, out_dir)
        except Exception as err:  # a figure must not cost the report
            log.warning("figures failed: %s", err)
    rep = {"bands": table, "band_m": 1000.0, "sondes": sondes, "rejected": rejected,
           "drag_law": str(cfg.drag_law.kind), "methods": {"w": ["conventional",
           "eq19_no_accel", "eq19"], "u": ["aspen", "raw", "find1", "find2"]},
           "figures": figs, "timing_s": {"total_s": round(time.perf_counter() - t0, 3)},
           "config": OmegaConf.to_container(cfg, resolve=True)}
    write_json_atomic(rep, out_dir / str(cfg.output.json))
    log.info("%d sondes retrieved, %d rejected; wrote %s", len(rows), len(rejected),
             out_dir / str(cfg.output.json))
    return rep


@hydra.main(version_base="1.3", config_path="pkg://dropjax.configs", config_name="retrieve")
def _main(cfg: DictConfig) -> None:
    from hydra.core.hydra_config import HydraConfig

    from dropjax.apps.shell import run_app

    out_dir = Path(HydraConfig.get().runtime.output_dir)
    run_app("dropjax-retrieve", lambda: run(cfg, out_dir), out_dir)


def main() -> None:
    """Console-script entry point."""
    from dropjax.validate import preflight_or_exit

    preflight_or_exit("dropjax-retrieve")
    _main()


if __name__ == "__main__":
    main()
