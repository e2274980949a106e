"""A batch of measured sondes replayed: read, fly in one jitted call, compare, check, write.
The library part of `dropjax-replay` (the app is its settings and `run`).

`run_replay(st, out_dir, stages)` takes the app's typed `ReplaySettings`; every setting was
checked before (`dropjax.apps.replay.settings`), the work's size is checked here, before any
compilation, once the batch's sizes are known.
"""
from __future__ import annotations

import dataclasses
import logging
import time
from pathlib import Path

__all__ = ["ReplaySettings", "check_results", "law_name", "run_replay"]

log = logging.getLogger("dropjax.replay")


@dataclasses.dataclass(frozen=True)
class ReplaySettings:
    """What a replay reads, flies and writes (checked by the app's `settings`).

    **Arguments:** `fall` the `sounding.FallSettings`; `law` a `fall.DragLaw` or a whole
    `fall.DragLawFile`; `model` 'point' or 'alternative'; `dt`, `save_dt` (s) and `margin`
    (the replay's length over the longest measured fall); `dtype`; `sonde_params` m, A, CD for
    files without them (or None); `data`, `kind` the files; `wind_w` the wind's w; `baseline`
    'aspen' to fly ASPEN's law beside; `law_kind`, `law_file` the `drag_law` group; `netcdf`,
    `json` the outputs; `figures`; `config` the resolved config, kept in the report.
    """

    fall: object
    law: object
    model: str
    dt: float
    save_dt: float
    margin: float
    dtype: str
    sonde_params: dict | None
    data: str | list
    kind: str
    wind_w: str
    baseline: str | None
    law_kind: str
    law_file: str | None
    netcdf: str
    json: str
    figures: bool
    config: dict

    @property
    def with_baseline(self) -> bool:
        """Whether ASPEN's law flies beside (asked for, and not the law itself)."""
        return self.baseline == "aspen" and self.law_kind != "aspen"


def law_name(kind: str, file, model: str) -> str:
    """The drag law a replay flies, as one line: with a model that pitches, on the wind
    tunnel's CD(alpha) (a law's cd_scale scales that table; 'aspen' is then scale 1 on the
    tunnel's CD), not the files' constant DragCoef."""
    from ..models import get_model

    name = f"fitted ({file})" if kind == "fitted" else str(kind)
    if get_model(str(model)).pitches:
        import jax.numpy as jnp

        from .. import aero

        cd0 = float(aero.coefficients(aero.prepare(aero.load_table()), jnp.asarray(0.0))[0])
        name += (f" on the wind tunnel's CD(alpha) (CD {cd0:.2f} at alpha = 0), not the "
                 "files' DragCoef: ASPEN's constant CD is model=point")
    return name


def _f(x, spec: str = ".3f") -> str:
    """A number for a log line; '-' where the report has none (no sonde landed, ...)."""
    return "-" if x is None else format(x, spec)


def _read(st: ReplaySettings):
    """(the batch to fly, rejected files); the work's size checked before any compilation."""
    from .. import io, sanity
    from ..sounding import SoundingError
    from ..validate import ConfigError
    from .batch import build_batch

    batch_read = io.read_batch(st.data, kind=st.kind, mixed="keep")
    rejected = [(e.path, e.reason, e.code) for e in batch_read.errors]
    if st.sonde_params is not None:
        io.apply_sonde_params(batch_read.sondes, st.sonde_params)
    try:
        batch = build_batch(batch_read.sondes, model=st.model, settings=st.fall,
                            wind_w=st.wind_w, dt=st.dt, save_dt=st.save_dt,
                            time_margin=st.margin, dtype=st.dtype)
    except SoundingError as err:
        detail = "".join(f"\n  {p}: {r}" for p, r, _ in rejected)
        raise ConfigError(f"data = {st.data}: {err.reason}{detail}") from None
    rejected += batch.rejected
    errs = []
    n_inner = max(1, round(st.save_dt / st.dt))
    passes = 2 + st.with_baseline  # compile+fly, fly, the baseline
    sanity.check_work(errs, f"integrator.dt = {st.dt:g}, integrator.time_margin = "
                      f"{st.margin:g}", batch.n, passes * batch.n_save * n_inner,
                      batch.n_save,
                      (8 + 3 + 3 + 3) * (4 if st.dtype == "float32" else 8) + 1,
                      "use integrator.dt = 0.05 (converged), time_margin = 1.3, or fewer "
                      "sondes per run")
    if errs:
        raise ConfigError("invalid configuration:\n  " + "\n  ".join(errs))
    return batch, rejected


def _log_summary(result: dict, base: dict | None) -> None:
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


def run_replay(st: ReplaySettings, out_dir: Path, stages) -> dict:
    """Read, fly, compare, check, write `st.netcdf`, the figures and, last, `st.json`
    (a `progress.Stages` step each). Returns the report."""
    import jax

    from .. import fall
    from ..output import write_atomic, write_json_atomic
    from . import output as rout
    from .batch import compile_fly, fly
    from .compare import compare

    timing = {}
    t0 = time.perf_counter()
    with stages("read"):
        batch, rejected = _read(st)
    timing["read_s"] = round(time.perf_counter() - t0, 3)
    label = law_name(st.law_kind, st.law_file, st.model)
    log.info("%d sondes to replay (%d files rejected), %d saved samples each, model=%s, "
             "drag law %s", batch.n, len(rejected), batch.n_save, st.model, label)
    t1 = time.perf_counter()
    with stages("compile and fly"):   # compiled ahead of time: one flight, timed apart
        run_fly, t_compile = compile_fly(batch, st.law)
        t2 = time.perf_counter()
        traj = jax.block_until_ready(run_fly())
    timing["replay_s"] = round(time.perf_counter() - t2, 3)
    timing["compile_s"] = round(t_compile, 3)
    timing["compile_and_replay_s"] = round(time.perf_counter() - t1, 3)
    with stages("compare"):
        result = compare(batch, traj)
    meta = {"drag_law": label, "model": st.model, "density": st.fall.humidity,
            "n_sondes": batch.n}
    if isinstance(st.law, fall.DragLawFile):
        meta["drag_law_laws"] = str(st.law.laws)
    base = None
    if st.with_baseline:
        with stages("baseline (ASPEN's law)"):
            b = compare(batch, fly(batch, fall.DragLaw.paper()))
        base = {"drag_law": "aspen", "summary": b["summary"], "bands": b["bands"],
                "series": b["series"]}
    check_results(result, label)
    _log_summary(result, base)
    with stages("write"):
        write_atomic(rout.replay_dataset(batch, result, meta), out_dir / st.netcdf)
        figs = []
        if st.figures:
            try:
                figs = rout.figures(result, out_dir, label, base)
            except Exception as err:  # a figure must not cost the report
                log.warning("figures failed: %s", err)
    timing["total_s"] = round(time.perf_counter() - t0, 3)
    if base:
        base = {k: v for k, v in base.items() if k != "series"}
    rep = rout.report(result, batch, meta, rejected, timing, base)
    rep["figures"] = figs
    rep["config"] = st.config
    write_json_atomic(rep, out_dir / st.json)
    log.info("wrote %s", out_dir / st.json)
    return rep


def check_results(result: dict, label: str) -> None:
    """The replay is physical before anything is written (`sanity.Results`): simulated fall
    speeds within `FALL_SPEED_MAX`, finite scores."""
    import numpy as np

    from .. import sanity

    res = sanity.Results(f"check the drag law ({label}), the files' sonde settings "
                         "(DropSondeMass, DragCoef, ChuteArea) or sonde_params")
    vz = [np.asarray(x["sim"]["vz"], float) for x in result["series"]]
    res.speed("simulated vz", np.concatenate(vz) if vz else None, sanity.FALL_SPEED_MAX)
    s = result["summary"]
    res.within("vz RMS residual", s["vz_rms_ms"], 0.0, sanity.FALL_SPEED_MAX, "m/s",
               allow_nan=False)
    res.speed("vz mean residual", s["vz_mean_residual_ms"], sanity.FALL_SPEED_MAX,
              allow_nan=False)
    res.fail_if_any()
