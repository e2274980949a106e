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
import time
from pathlib import Path

import hydra
from omegaconf import DictConfig, OmegaConf

from dropjax.apps.shell import entry, output_dir, run_app, use_precision

log = logging.getLogger("dropjax.replay")
#: integrator.time_margin above this is refused before any work (issue 26: 1e6 tried to
#: allocate 86 GB)
MAX_TIME_MARGIN = 10.0
#: integrator.dt below this is refused before any work (1e-6 ran for ages)
MIN_DT = 1.0e-3


def _f(x, spec: str = ".3f") -> str:
    """A number for a log line; '-' where the report has none (no sonde landed, ...)."""
    return "-" if x is None else format(x, spec)


def _source(x):
    if OmegaConf.is_list(x) or isinstance(x, (list, tuple)):
        return [str(v) for v in x]
    return str(x)


def settings(cfg) -> dict:
    """Every setting checked (named with its value on failure) before any work."""
    from dropjax import sanity
    from dropjax.environment import read_drag_law
    from dropjax.simconfig import Checker
    from dropjax.sounding import FallSettings

    plain = OmegaConf.to_container(cfg, resolve=True)
    ck = Checker(plain)
    if OmegaConf.is_missing(cfg, "data"):
        ck.errors.append("data = ???: give the sondes: data='<file | folder | glob>' or a list")
    ck.choice("kind", ("qc", "avaps_d", "both"))
    model = ck.choice("model.name", ("point", "alternative"))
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
    return {"fall": fs, "law": law, "model": model, "dt": dt, "save_dt": save_dt,
            "margin": margin, "dtype": prec, "sonde_params": sp}


def check_settings(cfg) -> None:
    """Every setting checked, nothing read or written: the check `validate.ValidateFirst`
    runs before Hydra creates the run folder (`ConfigError` naming each bad setting)."""
    settings(cfg)


def _law_name(cfg) -> str:
    k = cfg.drag_law.kind
    name = f"fitted ({cfg.drag_law.file})" if k == "fitted" else str(k)
    if str(cfg.model.name) == "alternative":
        # the 3-DOF model flies the tunnel's CD(alpha), not the files' constant DragCoef: a
        # law's cd_scale scales that table ('aspen' is then scale 1 on the tunnel's CD)
        import jax.numpy as jnp

        from dropjax import aero

        cd0 = float(aero.coefficients(aero.prepare(aero.load_table()), jnp.asarray(0.0))[0])
        name += (f" on the wind tunnel's CD(alpha) (CD {cd0:.2f} at alpha = 0), not the "
                 "files' DragCoef: ASPEN's constant CD is model=point")
    return name


def run(cfg: DictConfig, out_dir: Path) -> dict:
    """Validate, read, fly, compare, write. Raises ConfigError for bad settings or a batch
    with no flyable sonde."""
    from dropjax import progress
    from dropjax.simconfig import check_writable

    st = settings(cfg)
    from dropjax import fall

    if isinstance(st["law"], fall.DragLawFile):
        for item in st["law"].unused_by_replay():
            log.warning("drag_law.yaml: not used by the replay: %s", item)
    check_writable(out_dir, (str(cfg.output.json), str(cfg.output.netcdf)), claim=True)
    n_stages = 4 + bool(cfg.baseline == "aspen" and cfg.drag_law.kind != "aspen")
    with progress.Stages(n_stages, desc="dropjax-replay") as stages:
        return _run(cfg, out_dir, st, stages)


def _run(cfg, out_dir: Path, st: dict, stages) -> dict:
    import jax

    from dropjax import fall, io, sanity
    from dropjax.output import write_atomic, write_json_atomic
    from dropjax.replay import build_batch, compare, fly
    from dropjax.replay.batch import compile_fly
    from dropjax.replay import output as rout
    from dropjax.simconfig import ConfigError
    from dropjax.sounding import SoundingError

    timing = {}
    t0 = time.perf_counter()
    with stages("read"):
        batch_read = io.read_batch(_source(cfg.data), kind=str(cfg.kind), mixed="keep")
    rejected = [(e.path, e.reason, e.code) for e in batch_read.errors]
    if st["sonde_params"] is not None:
        io.apply_sonde_params(batch_read.sondes, st["sonde_params"])
    try:
        batch = build_batch(batch_read.sondes, model=st["model"], settings=st["fall"],
                            wind_w=str(cfg.wind_w), dt=st["dt"], save_dt=st["save_dt"],
                            time_margin=st["margin"], dtype=st["dtype"])
    except SoundingError as err:
        detail = "".join(f"\n  {p}: {r}" for p, r, _ in rejected)
        raise ConfigError(f"data = {cfg.data}: {err.reason}{detail}") from None
    rejected += batch.rejected
    errs = []
    n_inner = max(1, round(st["save_dt"] / st["dt"]))
    passes = 2 + bool(cfg.baseline == "aspen" and cfg.drag_law.kind != "aspen")  # compile+fly,
    sanity.check_work(errs, f"integrator.dt = {st['dt']:g}, integrator.time_margin = "  # fly,
                      f"{st['margin']:g}", batch.n, passes * batch.n_save * n_inner,  # base
                      batch.n_save,
                      (8 + 3 + 3 + 3) * (4 if st["dtype"] == "float32" else 8) + 1,
                      "use integrator.dt = 0.05 (converged), time_margin = 1.3, or fewer "
                      "sondes per run")
    if errs:
        raise ConfigError("invalid configuration:\n  " + "\n  ".join(errs))
    timing["read_s"] = round(time.perf_counter() - t0, 3)
    log.info("%d sondes to replay (%d files rejected), %d saved samples each, model=%s, "
             "drag law %s", batch.n, len(rejected), batch.n_save, st["model"], _law_name(cfg))
    t1 = time.perf_counter()
    with stages("compile and fly"):   # compiled ahead of time: one flight, timed apart
        run_fly, t_compile = compile_fly(batch, st["law"])
        t2 = time.perf_counter()
        traj = jax.block_until_ready(run_fly())
    timing["replay_s"] = round(time.perf_counter() - t2, 3)
    timing["compile_s"] = round(t_compile, 3)
    timing["compile_and_replay_s"] = round(time.perf_counter() - t1, 3)
    with stages("compare"):
        result = compare(batch, traj)
    meta = {"drag_law": _law_name(cfg), "model": st["model"], "density": st["fall"].humidity,
            "n_sondes": batch.n}
    if isinstance(st["law"], fall.DragLawFile):
        meta["drag_law_laws"] = str(st["law"].laws)
    base = None
    if cfg.baseline == "aspen" and cfg.drag_law.kind != "aspen":
        with stages("baseline (ASPEN's law)"):
            b = compare(batch, fly(batch, fall.DragLaw.paper()))
        base = {"drag_law": "aspen", "summary": b["summary"], "bands": b["bands"],
                "series": b["series"]}
    _check_results(result, cfg)
    s = result["summary"]
    log.info("vz RMS %s m/s, mean fall-speed residual (measured - model, + falls faster) %s "
             "m/s, median |fall-time error| %s %%%s",
             _f(s["vz_rms_ms"]), _f(s["fall_speed_mean_residual_ms"], "+.3f"),
             _f(s["fall_time_abs_err_pct_median"], ".2f"),
             f" ({s['n_not_landed']} of {s['n_sondes']} simulated sondes had not landed)"
             if s.get("n_not_landed") else "")
    if base:
        b = base["summary"]
        log.info("  (ASPEN's law: vz RMS %s m/s, mean %s, fall time %s %%)", _f(b["vz_rms_ms"]),
                 _f(b["fall_speed_mean_residual_ms"], "+.3f"),
                 _f(b["fall_time_abs_err_pct_median"], ".2f"))
    with stages("write"):
        write_atomic(rout.replay_dataset(batch, result, meta), out_dir / cfg.output.netcdf)
        figs = []
        if cfg.figures:
            try:
                figs = rout.figures(result, out_dir, _law_name(cfg), base)
            except Exception as err:  # a figure must not cost the report
                log.warning("figures failed: %s", err)
    timing["total_s"] = round(time.perf_counter() - t0, 3)
    if base:
        base = {k: v for k, v in base.items() if k != "series"}
    rep = rout.report(result, batch, meta, rejected, timing, base)
    rep["figures"] = figs
    rep["config"] = OmegaConf.to_container(cfg, resolve=True)
    write_json_atomic(rep, out_dir / cfg.output.json)
    log.info("wrote %s", out_dir / cfg.output.json)
    return rep


def _check_results(result: dict, cfg) -> None:
    """The replay is physical before anything is written (`sanity.Results`): simulated fall
    speeds within `FALL_SPEED_MAX`, finite scores."""
    from dropjax import sanity

    res = sanity.Results(f"check the drag law ({_law_name(cfg)}), the files' sonde settings "
                         "(DropSondeMass, DragCoef, ChuteArea) or sonde_params")
    import numpy as np

    vz = [np.asarray(x["sim"]["vz"], float) for x in result["series"]]
    res.speed("simulated vz", np.concatenate(vz) if vz else None, sanity.FALL_SPEED_MAX)
    s = result["summary"]
    res.within("vz RMS residual", s["vz_rms_ms"], 0.0, sanity.FALL_SPEED_MAX, "m/s",
               allow_nan=False)
    res.speed("vz mean residual", s["vz_mean_residual_ms"], sanity.FALL_SPEED_MAX,
              allow_nan=False)
    res.fail_if_any()


@hydra.main(version_base="1.3", config_path="pkg://dropjax.configs", config_name="replay")
def _main(cfg: DictConfig) -> float:
    out_dir = output_dir()
    rep = run_app("dropjax-replay", lambda: run(cfg, out_dir), out_dir)
    return float(rep["summary"]["vz_rms_ms"])


def main() -> None:
    """Console-script entry point."""
    entry("dropjax-replay", _main)


if __name__ == "__main__":
    main()
