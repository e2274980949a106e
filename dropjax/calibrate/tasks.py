"""The tasks of `dropjax-calibrate` (the app is its settings and `run`): a fit of CD or the
CD(alpha) table to (pseudo-)observations (`run_fit`), K = m / (CD A) from fall rates
(`run_mass_ratio`), the drag law per sonde type through the replay (`run_drag_law`), the
sensitivities to the inertia and the table (`run_sensitivity`); each task's settings checked
before any work (`mass_ratio_settings`, `drag_law_settings`) and its fitted values before
anything is written (`check_fitted`).

Each task takes the resolved config `c` (a plain dict) and the run folder, writes its JSON
(and files) there and returns the summary.
"""
from __future__ import annotations

import copy
import logging
import time
from pathlib import Path

import numpy as np

__all__ = ["Diverged", "check_fitted", "drag_law_settings", "iterations", "mass_ratio_settings",
           "profile_errors", "run_drag_law", "run_fit", "run_mass_ratio", "run_sensitivity",
           "write_json"]

log = logging.getLogger("dropjax.calibrate")


class Diverged(RuntimeError):
    """The optimisation diverged (calibration.json is written before this is raised)."""


def write_json(out: dict, out_dir: Path, c: dict, name: str | None = None) -> Path:
    from ..output import write_json_atomic

    return write_json_atomic(out, out_dir / (name or c["output"].get("json", "calibration.json")))


def iterations(bar, every: int = 10):
    """The optimizer's per-iteration callback: each iteration a step of the progress bar
    (its loss and value beside it), every `every`-th (and the first) a line in the log."""
    count = [0]

    def report(msg: str) -> None:
        count[0] += 1
        bar.update(1)
        bar.set_postfix_str(" ".join(msg.split()[2:]), refresh=False)
        (log.info if count[0] % every == 1 or every == 1 else log.debug)("%s", msg)

    return report


def run_fit(c: dict, out_dir: Path) -> dict:
    """Targets scalar and table: observations, fit, identifiability, outputs."""
    from .. import progress
    from ..output import atomic_write
    from . import experiment, fit, plots

    t0 = time.perf_counter()
    ex = experiment.build_fit(c)
    t_obs = time.perf_counter() - t0
    obs, target, settings = ex.obs, ex.target, ex.settings
    log.info("target=%s model=%s  %d drops, %d valid samples, noise %.3g m / %.3g m/s; "
             "optimizer=%s", target.name, ex.sim.model.name, obs.n_drops, obs.n_valid,
             obs.sigma_pos, obs.sigma_vel, settings.name)
    with progress.bar(total=settings.max_iter, desc=f"calibrate {target.name}",
                      unit="iter") as bar:
        res = fit(ex.prob, ex.spec, ex.start, settings, log=iterations(bar))
    log.info("%s after %d iterations (%s); loss %.8g; fit %.2f s (compile %.2f s)", res.status,
             res.iterations, res.message, res.loss, res.elapsed_s, res.compile_s)
    out, table = experiment.fit_report(ex, res, c["data"].get("kind"),
                                       float(c["target"].get("resolution_threshold", 0.5)))
    if res.status != "diverged":  # a diverged fit is reported as such (exit 3)
        check_fitted(out, target.name)
    out["timing_s"] = dict(observations=round(t_obs, 3), compile=round(res.compile_s, 3),
                           fit=round(res.elapsed_s, 3))
    figures = bool(c["output"].get("figures", True))
    name = c["output"].get("loss_curve", "loss_curve.csv")
    lines = ["iteration,loss,grad_norm"] + [f"{i},{v!r},{g!r}" for i, (v, g) in
                                            enumerate(zip(res.history, res.grad_norm, strict=True))]
    atomic_write(out_dir / name, lambda tmp: Path(tmp).write_text("\n".join(lines) + "\n"))
    out["files"] = [name]
    try:  # a figure must not cost the report
        if figures and res.history:
            plots.loss_curve_figure(out_dir / "loss_curve.png", res.history, res.loss,
                                    f"{target.name}: {res.status}, final loss {res.loss:.6g}")
            out["files"].append("loss_curve.png")
        if figures and table is not None:
            plots.table_figure(out_dir / "table_fit.png", table, res.phys, ex.start,
                               ex.true_values, out["table"], out["posterior_std"], ex.sim.interp)
            out["files"].append("table_fit.png")
    except Exception as err:  # noqa: BLE001
        log.warning("figures failed: %s", err)
    out["loss_history"] = res.history
    path = write_json(out, out_dir, c)
    log.info("wrote %s", path)
    if res.status == "diverged":
        raise Diverged(f"optimisation diverged: {res.message}; {path} holds the last finite "
                       "iterate")
    return out


def mass_ratio_settings(c: dict):
    """target=mass_ratio's settings, checked: `(fit keywords, data kind, data path)`."""
    from ..simconfig import Checker

    ck = Checker(c)
    kw = dict(density=ck.choice("target.density", ("moist", "dry"), "moist"),
              skip_s=ck.number("target.skip_s", 10.0, allow_zero=True),
              min_speed=ck.number("target.min_speed", 2.0, allow_zero=True),
              use_accel=bool(c["target"].get("use_accel", False)))
    kind = ck.choice("data.kind", ("synthetic", "files"))
    if kind == "synthetic":
        ck.errors += profile_errors(c["data"].get("profile") or {})
    path = c["data"].get("path")
    if kind == "files" and path in (None, "", "???"):
        ck.errors.append(f"data.path = {path!r}: missing; give ASPEN QC files (a file, a folder "
                         "or a glob)")
    ck.fail_if_any()
    return kw, kind, path


def profile_errors(prof: dict) -> list[str]:
    """data.profile of target=mass_ratio's synthetic falls: every number in the range of a
    real sonde and fall (a true CD of 0 divided by zero after the run started)."""
    from .. import sanity

    ranges = {"n_sondes": (1, 10_000, ""), "mass_kg": (*sanity.SONDE_MASS_RANGE, "kg"),
              "chute_area_m2": (*sanity.SONDE_AREA_RANGE, "m2"),
              "drag_coef": (*sanity.CD_RANGE, ""), "true_drag_coef": (*sanity.CD_RANGE, ""),
              "z_top": (100.0, 3.0e4, "m"), "dt": (0.01, 10.0, "s"), "w_sigma": (0.0, 10.0, "m/s"),
              "w_scale_s": (0.1, 1.0e4, "s"), "rh": (0.0, 1.0, ""), "g": (9.7, 9.9, "m s-2")}
    out = []
    for k, v in prof.items():
        key = f"data.profile.{k}"
        if k not in ranges:
            out.append(f"{key}: unknown; the profile takes {sorted(ranges)}")
        elif v is None and k == "true_drag_coef":
            continue
        elif isinstance(v, bool) or not isinstance(v, (int, float)) or v != v:
            out.append(f"{key} = {v!r}: must be a number")
        elif k == "n_sondes" and v != int(v):
            out.append(f"{key} = {v!r}: must be a whole number")
        elif err := sanity.out_of_range(key, v, *ranges[k]):
            out.append(err)
    return out


def check_fitted(out: dict, kind: str) -> None:
    """A fit's values physical before anything is written (`sanity.Results`)."""
    from .. import fall, sanity

    res = sanity.Results("check the data (a file's DropSondeMass, DragCoef, ChuteArea) and "
                         "the target's settings")
    if kind in ("scalar", "table"):
        res.within("fitted CD", out.get("fitted"), *sanity.CD_RANGE, allow_nan=False)
    elif kind == "mass_ratio":
        res.within("fitted K = m / (CD A)", out.get("fitted"), *sanity.MASS_RATIO_RANGE,
                   "kg m-2", allow_nan=False)
    elif kind == "drag_law":
        for typ, f in (out.get("fitted") or {}).items():
            res.within(f"{typ} cd_scale", f.get("cd_scale"), *fall.CD_SCALE_RANGE,
                       allow_nan=False)
            res.within(f"{typ} beta", f.get("beta"), *fall.BETA_RANGE, allow_nan=False)
    res.within("final loss", out.get("final_loss"), 0.0, 1.0e6, allow_nan=False)
    res.fail_if_any()


def run_mass_ratio(c: dict, out_dir: Path) -> dict:
    """Target (c): K = m / (CD A) from fall rates (synthetic profiles or ASPEN QC files)."""
    from .. import io
    from ..simconfig import ConfigError
    from . import CalibrationError, mass_ratio

    kw, kind, path = mass_ratio_settings(c)
    rejected = []
    if kind == "synthetic":
        prof = dict(c["data"].get("profile") or {})
        n, seed = int(prof.pop("n_sondes", 1)), int(c["data"].get("seed", 0))
        sondes = [(f"synthetic-{i}", mass_ratio.synthetic_fall_profile(seed=seed + i, **prof))
                  for i in range(n)]
    else:
        batch = io.read_batch(path, mixed="keep")
        if not batch.sondes and not batch.errors:
            raise ConfigError(f"data.path = {str(path)!r}: no file matches")
        sondes = [(str(ds.attrs.get("source_file", "")), ds) for ds in batch.sondes]
        rejected = [dict(file=e.path, reason=e.reason) for e in batch.errors]
    rows, rej = mass_ratio.mass_ratio_rows(sondes, log=log.info, **kw)
    rejected += rej
    if not rows:
        raise CalibrationError("no sonde gave a fit: " + "; ".join(x["reason"] for x in rejected))
    out = mass_ratio.mass_ratio_report(rows, rejected, kw, log=log.info)
    check_fitted(out, "mass_ratio")
    log.info("wrote %s", write_json(out, out_dir, c))
    return out


def drag_law_settings(c: dict):
    """target=drag_law's settings, checked: `(path, model, re_ref, min_sondes_beta,
    per_sonde, sonde_sd, FallSettings)`."""
    from .. import fall
    from ..models import MODELS
    from ..simconfig import Checker
    from ..sounding import FallSettings

    ck = Checker(c)
    path = c["data"].get("path")
    if c["data"].get("kind") != "files" or path in (None, "", "???"):
        ck.errors.append(f"data.path = {path!r}: target=drag_law needs measured files "
                         "(data=files data.path='<file | folder | glob>' or a list)")
    model = ck.choice("target.model", MODELS)
    re_ref = ck.number("target.re_ref")
    ck.errors += [e for e in fall.law_setting_errors(1.0, 0.0, re_ref, "target")]
    n_beta = ck.number("target.min_sondes_beta")
    hum = ck.choice("target.fall.humidity", ("dry", "moist"))
    per_sonde = bool(c["target"].get("per_sonde", False))
    sonde_sd = ck.number("target.sonde_sd", 0.05)
    fs = FallSettings(skip_start_s=ck.number("target.fall.skip_start_s", allow_zero=True),
                      min_fall_speed=ck.number("target.fall.min_fall_speed", allow_zero=True),
                      min_samples=int(ck.number("target.fall.min_samples") or 1),
                      humidity=hum, dz=ck.number("target.fall.dz"))
    ck.fail_if_any()
    return path, model, re_ref, n_beta, per_sonde, sonde_sd, fs


def run_drag_law(c: dict, out_dir: Path) -> dict:
    """Target (e): the drag law of measured sondes through the replay (`dropjax.replay`),
    per sonde type; drag_law.yaml, the closed-form check, held-out scores."""
    from .. import io, progress, replay
    from . import CalibrationError

    path, model, re_ref, n_beta, per_sonde, sonde_sd, fs = drag_law_settings(c)
    batch = io.read_batch(path, mixed="keep")
    rejected = [dict(file=e.path, reason=e.reason, code=e.code) for e in batch.errors]
    log.info("%d sondes read (%d rejected); fitting the drag law per sonde type through the "
             "replay", len(batch.sondes), len(rejected))
    def step(typ, it, loss, s, b):
        bar.update(1)
        bar.set_postfix_str(f"{typ}: loss {loss:.4f} m2/s2, cd_scale {s:.4f}, beta {b:.4f}",
                            refresh=False)
        log.info("  %s: iteration %d, loss %.4f m2/s2, cd_scale %.4f, beta %.4f", typ, it,
                 loss, s, b)

    with progress.bar(desc="drag law fit", unit="iter") as bar:
        fits, rej = replay.fit_types(
            batch.sondes, settings=fs, model=model, re_ref=re_ref, min_sondes_beta=int(n_beta),
            per_sonde=per_sonde, sonde_sd=sonde_sd, progress=step)
    rejected += [dict(file=f, reason=r, code=k) for f, r, k in rej]
    if not fits:
        raise CalibrationError("target=drag_law: no sonde type with a usable fall: "
                               + "; ".join(f"{x['file']}: {x['reason']}" for x in rejected))
    check_fitted({"fitted": {t: {"cd_scale": f.cd_scale, "beta": f.beta}
                           for t, (f, _) in fits.items()}}, "drag_law")
    lf = replay.law_file(fits, source=f"dropjax-calibrate target=drag_law data.path={path}",
                         density=fs.humidity)
    law_path = lf.write(out_dir / c["output"].get("drag_law", "drag_law.yaml"))
    types = replay.type_report(fits, re_ref)
    for typ, v in types.items():
        f, cf = v["replay_fit"], v["closed_form_fit"]
        log.info("%s (%d sondes): cd_scale %.4f +- %.4f, beta %.3f +- %.3f (closed form %.4f, "
                 "%.3f); fit sondes vz RMS %.3f -> %.3f m/s", typ, v["n_sondes"],
                 f["cd_scale"], f["se_cd_scale"], f["beta"], f["se_beta"], cf["cd_scale"],
                 cf["beta"], v["fit_sondes_aspen"]["vz_rms_ms"],
                 v["fit_sondes_fitted"]["vz_rms_ms"])
    hold = c["target"].get("holdout")
    heldout = replay.heldout_report(io.read_batch(hold, mixed="keep"), lf, model, fs) \
        if hold else None
    if heldout:
        a, f = heldout["aspen"]["summary"], heldout["fitted"]["summary"]
        log.info("held out (%d sondes, never fitted): vz RMS %.3f -> %.3f m/s, median "
                 "|fall-time error| %.2f -> %.2f %%", len(heldout["files"]), a["vz_rms_ms"],
                 f["vz_rms_ms"], a["fall_time_abs_err_pct_median"],
                 f["fall_time_abs_err_pct_median"])
    status = "converged" if all(f.status == "converged" for f, _ in fits.values()) else \
        "; ".join(f"{t}: {f.status}" for t, (f, _) in fits.items())
    out = dict(target="drag_law", status=status, drag_law_file=str(law_path),
               fitted={t: {"cd_scale": v["replay_fit"]["cd_scale"], "beta": v["replay_fit"]["beta"]}
                       for t, v in types.items()},
               final_loss=float(np.mean([f.loss for f, _ in fits.values()])),
               iterations=int(sum(f.iterations for f, _ in fits.values())),
               types=types, heldout=heldout, rejected=rejected,
               note="CD_eff = CD_file x cd_scale x (Re / re_ref)^beta; the replay fit minimises "
                    "the mean over sondes of each sonde's mean squared vz residual at the same "
                    "height; covariances clustered by sonde")
    log.info("wrote %s and %s", law_path, write_json(out, out_dir, c))
    return out


def run_sensitivity(c: dict, out_dir: Path) -> dict:
    """d(profile)/d(inertia) by a JVP and d(profile)/d(CD knots) by jacfwd, compared with
    the finite differences between inertia cases (own runs, or a dropjax-simulate sweep)."""
    from .. import constants as C
    from . import experiment, plots
    from .sensitivity import inertia_comparison, read_sweep, table_jacobian_summary

    t = c["target"]
    zg = np.arange(float(t.get("z_bottom", 20.0)), float(t.get("z_top", 580.0)) + 1e-9,
                   float(t.get("z_step", 6.0)))
    quantity, sweep = t.get("quantity", "vx"), t.get("sweep_dir")
    sim_cfg, sweep_profiles = copy.deepcopy(c["sim"]), {}
    if sweep:
        sim_cfg, sweep_profiles = read_sweep(Path(str(sweep)), zg, quantity)
    ref, cases = t.get("reference", "I1"), list(t.get("cases", ["I2", "I3"]))
    sonde = sim_cfg.get("sonde", {})
    geometry = [float(sonde.get(k, d)) for k, d in (("mass", C.MASS), ("diameter",
                C.BODY_DIAMETER), ("height", C.BODY_HEIGHT))]
    inertia = lambda case: C.inertia(case, *geometry)  # noqa: E731
    sim_cfg.setdefault("inertia", {}).update(case=ref, value=None)
    sim = experiment.build_experiment(sim_cfg)
    r = inertia_comparison(sim, zg, quantity, ref, cases,
                           t.get("linearity_steps", [1e-6, 1e-4, 1e-3, 1e-2]), inertia,
                           sweep_profiles, log=log.info)
    d_i = r["jac"]
    out = dict(target="sensitivity", status="done", quantity=quantity, reference=ref,
               inertia_ref_kg_m2=inertia(ref),
               z_grid_m=[float(zg[0]), float(zg[-1]), float(zg[1] - zg[0])],
               n_drops=int(r["value"].shape[0]), wind=sim.meta.get("wind"),
               d_profile_d_inertia=dict(max_abs=float(np.nanmax(np.abs(d_i))),
                                        rms=float(np.sqrt(np.nanmean(d_i**2))),
                                        units="m s-1 per kg m2"),
               cases=r["cases"], linearity=r["linearity"], sweep_dir=str(sweep) if sweep else None,
               timing_s=dict(jvp=round(r["jvp_s"], 3)))
    if t.get("table_jacobian", True) and sim.model.pitches:  # a CD(alpha) table
        t0 = time.perf_counter()
        out["d_profile_d_cd_knots"] = table_jacobian_summary(sim, zg, quantity)
        out["timing_s"]["jacfwd_table"] = round(time.perf_counter() - t0, 3)
    if c["output"].get("figures", True):
        plots.sensitivity_figure(out_dir / "sensitivity.png", zg, r["cases"], r["fd"], d_i, cases,
                                 ref, inertia, quantity)
        out["files"] = ["sensitivity.png"]
    log.info("wrote %s", write_json(out, out_dir, c, "sensitivity.json"))
    return out
