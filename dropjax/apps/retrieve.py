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
import time
from pathlib import Path

import hydra
from omegaconf import DictConfig, OmegaConf

from dropjax.apps.shell import entry, output_dir, run_app, use_precision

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


def _say_unused(law, scatter_sd: float) -> None:
    """Log what a loop's drag_law.yaml carries that the retrieval does not use, and the
    scatter its w_sigma includes."""
    from dropjax import fall

    if isinstance(law, fall.DragLawFile):
        for item in law.unused_by_replay():
            log.warning("drag_law.yaml: not used by the retrieval: %s", item)
    log.info("w_sigma: noise (estimated per file unless noise.vz_sigma_ms is set), the law's "
             "covariance, ONE sonde's drag scatter about it (SD %.3f in log CD: one number "
             "per fall, correlated along it), the sensor's density bias", scatter_sd)


def _scatter_sd(law, setting) -> float:
    """The scatter SD in log CD: the setting, else the drag_law.yaml's, else the default."""
    from dropjax import fall
    from dropjax.retrieve.uncertainty import SCATTER_SD_LOG_CD

    if setting is not None:
        return float(setting)
    if isinstance(law, fall.DragLawFile) and law.scatter_sd_log_cd() > 0:
        return law.scatter_sd_log_cd()
    return SCATTER_SD_LOG_CD


def _law_of(law, sonde_type):
    from dropjax import fall

    if isinstance(law, fall.DragLawFile):
        return law.law(sonde_type), law.covariance(sonde_type)
    return law, None


def law_label(cfg, law) -> str:
    """The drag law as one line, for every file and figure."""
    from dropjax import fall

    kind = str(cfg.drag_law.kind)
    if isinstance(law, fall.DragLawFile):
        laws = "; ".join(f"{t}: cd_scale {e['cd_scale']:.4g}, beta {e.get('beta', 0.0):.3g}"
                         for t, e in law.laws.items())
        return f"fitted ({law.path}: {laws}; re_ref {law.re_ref:g})"
    if kind == "aspen":
        return "aspen (each file's constant DragCoef, mass and chute area)"
    return (f"{kind} (CD x {float(law.cd_scale):g} x (Re / {float(law.re_ref):g})^"
            f"{float(law.beta):g}, CD from each file)")


def one_per_sonde(sondes: list, prefer: str, window_s: float = 60.0) -> tuple[list, list]:
    """The sondes of a batch with one file per sonde: a QC and a D file (or a Level 2 file)
    of the same sonde id launched within `window_s` are one sonde; the file of kind `prefer`
    ('qc' or 'avaps_d'; Level 2 ranks after QC) is kept. Returns `(kept, duplicates)`,
    `duplicates` a list of {sonde_id, launch_time, used, dropped}."""
    import numpy as np

    rank = {"qc": ["aspen_qc", "pydropsonde_l2", "avaps_d"],
            "avaps_d": ["avaps_d", "aspen_qc", "pydropsonde_l2"]}[prefer]
    key = lambda ds: rank.index(ds.attrs.get("file_kind")) if ds.attrs.get(  # noqa: E731
        "file_kind") in rank else len(rank)

    def t_of(ds):
        try:
            return np.datetime64(str(ds.attrs.get("launch_time", "")).rstrip("Z"), "ms")
        except ValueError:
            return None

    groups: list[list] = []
    by_id: dict[str, list[list]] = {}   # sonde id -> its groups (no quadratic search)
    for ds in sondes:
        sid, t = str(ds.attrs.get("sonde_id", "")), t_of(ds)
        for g in by_id.get(sid, []) if sid and t is not None else []:
            t0 = t_of(g[0])
            if (t0 is not None and abs((t - t0) / np.timedelta64(1, "s")) <= window_s
                    and all(x.attrs.get("file_kind") != ds.attrs.get("file_kind") for x in g)):
                g.append(ds)
                break
        else:
            groups.append([ds])
            by_id.setdefault(sid, []).append(groups[-1])
    kept, dups = [], []
    for g in groups:
        g = sorted(g, key=key)
        kept.append(g[0])
        if len(g) > 1:
            dups.append({"sonde_id": str(g[0].attrs.get("sonde_id", "")),
                         "launch_time": str(g[0].attrs.get("launch_time", "")),
                         "used": str(g[0].attrs.get("source_file", "")),
                         "dropped": [str(x.attrs.get("source_file", "")) for x in g[1:]],
                         "rule": f"same sonde id, launch within {window_s:g} s; prefer="
                                 f"{prefer}"})
    order = {id(ds): i for i, ds in enumerate(sondes)}
    return sorted(kept, key=lambda ds: order[id(ds)]), dups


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


def _sonde_checks(r: dict, m: str, ft: float | None) -> dict:
    from dropjax.retrieve.checks import fall_time_sigma_pct, surface_w

    sw, ss = surface_w(r, m)
    return {"surface_w_ms": sw, "surface_w_sigma_ms": ss,
            "fall_time_err_pct": ft,
            "fall_time_err_sigma_pct": (fall_time_sigma_pct(r, "eq19_no_accel" if m == "eq19"
                                                            else m) if ft is not None else None)}


def run(cfg: DictConfig, out_dir: Path) -> dict:
    """Validate, read, retrieve every sonde, check, write. Returns the report."""
    use_precision("float64")
    import numpy as np

    from dropjax import io
    from dropjax.output import write_atomic, write_json_atomic
    from dropjax.retrieve import (
        RetrievalError,
        band_coverage,
        bands,
        figures,
        gridded_dataset,
        retrieve_sonde,
        sonde_dataset,
    )
    from dropjax.retrieve import checks as chk
    from dropjax.retrieve import uncertainty as unc
    from dropjax.retrieve.layout import write_sonde_file
    from dropjax.simconfig import ConfigError, check_writable
    from dropjax.sounding import FallSettings

    st, law, sp, extra = settings(cfg)
    check_writable(out_dir, (str(cfg.output.json), str(cfg.output.folder),
                             str(cfg.output.gridded)), claim=True)
    scatter_sd = _scatter_sd(law, extra["scatter"])
    _say_unused(law, scatter_sd)
    label = law_label(cfg, law)
    t0 = time.perf_counter()
    src = [str(x) for x in cfg.data] if OmegaConf.is_list(cfg.data) else str(cfg.data)
    batch = io.read_batch(src, kind=str(cfg.kind), mixed="keep")
    rejected = [{"source_file": e.path, "reason": e.reason, "code": e.code}
                for e in batch.errors]
    sondes_in, duplicates = one_per_sonde(batch.sondes, str(cfg.prefer))
    for d in duplicates:
        log.info("sonde %s (launch %s) is described by %d files: using %s, not %s",
                 d["sonde_id"], d["launch_time"], 1 + len(d["dropped"]), d["used"],
                 ", ".join(d["dropped"]))
    rows, sondes, used = [], [], []
    folder = out_dir / str(cfg.output.folder)
    if sp is not None:
        io.apply_sonde_params(sondes_in, sp)
    meta = {"drag_law": label, "drag_law_kind": str(cfg.drag_law.kind),
            "fall_source": st.fall_source, "scatter_sd_log_cd": scatter_sd}
    cds = {}
    for k, ds in enumerate(sondes_in):
        typ = str(ds.attrs.get("sonde_type", ""))
        try:
            the_law, cov = _law_of(law, typ)
            r = retrieve_sonde(ds, the_law, cov, st, scatter_sd_log_cd=scatter_sd)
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
        info = r["info"]
        cds.setdefault((info["sonde_type"], info["mass_kg"], info["chute_area_m2"],
                        info["drag_coef"]), []).append(1)
        rows.append(r)
        used.append(ds)
        log.info("[%d/%d] %s: %d samples, z' noise %.3f m/s (%s), median w_sigma %.2f m/s; "
                 "u: %s", k + 1, len(sondes_in), Path(info["source_file"]).name,
                 info["n_samples"], info["vz_sigma_ms"], info["vz_sigma_source"].split(" ")[0],
                 float(np.nanmedian(r["w_sigma_eq19"])),
                 ", ".join(info["horizontal_methods"]) or "none")
    if not rows:
        raise ConfigError(f"data = {cfg.data}: no sonde could be retrieved"
                          + "".join(f"\n  {x['source_file']}: {x['reason']}" for x in rejected))
    for (typ, m_, a_, cd_), n in cds.items():
        log.info("ASPEN's law (conventional, checks_aspen) for %d %s sondes: the file's "
                 "DragCoef CD = %g, mass %g kg, chute area %g m^2", len(n), typ or "?", cd_,
                 m_, a_)
    # the independent checks
    ft = {"law": {}, "aspen": {}}
    t_ft = time.perf_counter()
    how = str(cfg.checks.fall_time)
    if how == "replay":
        fs = FallSettings(skip_start_s=st.skip_start_s, min_fall_speed=st.min_fall_speed,
                          min_samples=st.min_samples, humidity=st.humidity, r_dry=st.r_dry)
        from dropjax.retrieve.sonde import fall_velocity

        vzs = [fall_velocity(ds, st.fall_source, st.period_s, st.max_gap_s, st.r_dry, st.g)
               for ds in used]
        ft = chk.fall_times(used, {"law": law, "aspen": None}, fs, vz=vzs)
    elif how == "quadrature":
        ft = {"law": {i: chk.fall_time_quadrature(r, "eq19_no_accel")
                      for i, r in enumerate(rows)},
              "aspen": {i: chk.fall_time_quadrature(r, "conventional")
                        for i, r in enumerate(rows)}}
    t_ft = time.perf_counter() - t_ft
    per = {"eq19": [], "conventional": []}
    for i, r in enumerate(rows):
        per["eq19"].append(_sonde_checks(r, "eq19", ft["law"].get(i)))
        per["conventional"].append(_sonde_checks(r, "conventional", ft["aspen"].get(i)))
    for r, c, ca in zip(rows, per["eq19"], per["conventional"]):
        name = Path(r["info"]["source_file"]).name
        path = folder / (name.replace(".nc", "").replace(".", "_") + "_winds.nc")
        ds_out = sonde_dataset(r, None, meta)
        for key, val in c.items():
            ds_out.attrs[f"check_{key}"] = "null" if val is None else float(val)
        write_sonde_file(ds_out, path, str(cfg.output.sonde_format))
        sondes.append({**r["info"], "file": str(path), "bands": bands([r]),
                       "checks": c, "checks_aspen": ca})
    grid_path = out_dir / str(cfg.output.gridded)
    write_atomic(gridded_dataset(rows, meta, *extra["grid"]), grid_path)
    table = bands(rows)
    figs = []
    if cfg.figures:
        try:
            n_fig = int(cfg.figures_max_sondes)
            if len(rows) > n_fig:
                log.info("figures: per-sonde figures for the first %d of %d sondes "
                         "(figures_max_sondes)", n_fig, len(rows))
            figs = figures(rows, table, out_dir, label, max_sondes=n_fig)
        except Exception as err:  # a figure must not cost the report
            log.warning("figures failed: %s", err)
    checks = chk.batch_checks(rows, "eq19", per["eq19"])
    checks_aspen = chk.batch_checks(rows, "conventional", per["conventional"])
    rep = {"bands": table, "band_m": 1000.0, "sondes": sondes, "rejected": rejected,
           "duplicates": duplicates, "drag_law": label, "drag_law_kind": str(cfg.drag_law.kind),
           "fall_source": st.fall_source, "scatter_sd_log_cd": scatter_sd,
           "fall_time_method": str(cfg.checks.fall_time),
           "checks": checks, "checks_aspen": checks_aspen,
           "coverage": band_coverage(rows),
           "uncertainty": {"parts": list(unc.PARTS), "correlation": unc.CORRELATION,
                           "residual_sign": "fall_time_err_pct: simulated minus measured "
                                            "(positive: the law falls too slowly)"},
           "gridded": str(grid_path),
           "methods": {"w": ["conventional", "eq19_no_accel", "eq19"],
                       "u": ["aspen", "raw", "find1", "find2"]},
           "figures": figs, "timing_s": {"total_s": round(time.perf_counter() - t0, 3),
                                         "fall_time_s": round(t_ft, 3)},
           "config": OmegaConf.to_container(cfg, resolve=True)}
    write_json_atomic(rep, out_dir / str(cfg.output.json))
    log.info("%d sondes retrieved, %d rejected, %d duplicates dropped; drag law %s; fall "
             "source %s; surface_w_z_rms %s (ASPEN's %s); wrote %s", len(rows), len(rejected),
             sum(len(d["dropped"]) for d in duplicates), label, st.fall_source,
             _fmt(checks["surface_w_z_rms"]), _fmt(checks_aspen["surface_w_z_rms"]),
             out_dir / str(cfg.output.json))
    return rep


def _fmt(x, f=".2f"):
    return "n/a" if x is None else format(x, f)


@hydra.main(version_base="1.3", config_path="pkg://dropjax.configs", config_name="retrieve")
def _main(cfg: DictConfig) -> None:
    out_dir = output_dir()
    run_app("dropjax-retrieve", lambda: run(cfg, out_dir), out_dir)


def main() -> None:
    """Console-script entry point."""
    entry("dropjax-retrieve", _main)


if __name__ == "__main__":
    main()
