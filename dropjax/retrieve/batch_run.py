"""A batch of measured sondes retrieved, checked and written: the library part of
`dropjax-retrieve` (the app is its settings and `run`).

`run_batch(plan, out_dir, ...)` reads the files (one per sonde: `one_per_sonde`), retrieves
every sonde (`retrieve_sonde`), refuses the ones whose winds are not physical
(`not_physical`), runs the independent checks (fall-time closure, surface w) for the chosen
law and for ASPEN's, and writes one CF netCDF per sonde, `gridded.nc`, the quicklooks and,
last, the report JSON.
"""
from __future__ import annotations

import dataclasses
import logging
import time
from pathlib import Path

import numpy as np

from .. import fall

__all__ = ["BatchPlan", "law_label", "law_of", "not_physical", "one_per_sonde", "run_batch",
           "say_unused", "scatter_sd", "sonde_checks"]

log = logging.getLogger("dropjax.retrieve")


@dataclasses.dataclass(frozen=True)
class BatchPlan:
    """What a batch reads and writes (the app's settings besides the retrieval's own).

    **Arguments:** `data` a file, folder, glob or list of them; `kind` what a folder gives;
    `prefer` the file kind kept for a sonde with a QC and a D file; `folder`, `gridded`,
    `json` the outputs inside the run folder; `sonde_format` netcdf3 or netcdf4; `law_kind`
    `drag_law.kind`; `fall_time` how the fall-time check runs (quadrature, replay, none);
    `figures`, `figures_max_sondes` the quicklooks; `grid` (dz, max gap) of gridded.nc, m;
    `config` the resolved config, kept in the report.
    """

    data: str | list
    kind: str
    prefer: str
    folder: str
    gridded: str
    json: str
    sonde_format: str
    law_kind: str
    fall_time: str
    figures: bool
    figures_max_sondes: int
    grid: tuple
    config: dict


def say_unused(law, scatter_sd: float) -> None:
    """Log what a loop's drag_law.yaml carries that the retrieval does not use, and the
    scatter its w_sigma includes."""
    if isinstance(law, fall.DragLawFile):
        for item in law.unused_by_replay():
            log.warning("drag_law.yaml: not used by the retrieval: %s", item)
    log.info("w_sigma: noise (estimated per file unless noise.vz_sigma_ms is set), the law's "
             "covariance, ONE sonde's drag scatter about it (SD %.3f in log CD: one number "
             "per fall, correlated along it), the sensor's density bias", scatter_sd)


def scatter_sd(law, setting) -> float:
    """The scatter SD in log CD: the setting, else the drag_law.yaml's, else the default."""
    from .uncertainty import SCATTER_SD_LOG_CD

    if setting is not None:
        return float(setting)
    if isinstance(law, fall.DragLawFile) and law.scatter_sd_log_cd() > 0:
        return law.scatter_sd_log_cd()
    return SCATTER_SD_LOG_CD


def law_of(law, sonde_type):
    if isinstance(law, fall.DragLawFile):
        return law.law(sonde_type), law.covariance(sonde_type)
    return law, None


def law_label(kind: str, law) -> str:
    """The drag law (`drag_law.kind`, the law read) as one line, for every file and figure."""
    kind = str(kind)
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


def not_physical(r: dict) -> str | None:
    """What is not physical in one sonde's retrieval (`sanity.Results`), or None: every w
    within `VERTICAL_WIND_MAX`, the fall-mean w within `VERTICAL_WIND_MEAN_MAX` (w is the fall
    speed minus the law's: a wrong m, A or CD shifts it all), u and v within
    `HORIZONTAL_WIND_MAX`."""
    from .. import sanity
    from .sonde import W_METHODS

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


def sonde_checks(r: dict, m: str, ft: float | None) -> dict:
    from .checks import fall_time_sigma_pct, surface_w

    sw, ss = surface_w(r, m)
    return {"surface_w_ms": sw, "surface_w_sigma_ms": ss,
            "fall_time_err_pct": ft,
            "fall_time_err_sigma_pct": (fall_time_sigma_pct(r, "eq19_no_accel" if m == "eq19"
                                                            else m) if ft is not None else None)}




def _read(plan: BatchPlan, sonde_params) -> tuple[list, list, list]:
    """(one dataset per sonde, rejected files, duplicates dropped) of `plan.data`."""
    from .. import io

    batch = io.read_batch(plan.data, kind=plan.kind, mixed="keep")
    rejected = [{"source_file": e.path, "reason": e.reason, "code": e.code}
                for e in batch.errors]
    sondes_in, duplicates = one_per_sonde(batch.sondes, plan.prefer)
    for d in duplicates:
        log.info("sonde %s (launch %s) is described by %d files: using %s, not %s",
                 d["sonde_id"], d["launch_time"], 1 + len(d["dropped"]), d["used"],
                 ", ".join(d["dropped"]))
    if sonde_params is not None:
        io.apply_sonde_params(sondes_in, sonde_params)
    return sondes_in, rejected, duplicates


def _reject(ds, reason: str, code: str) -> dict:
    return {"source_file": str(ds.attrs.get("source_file", "?")), "reason": reason, "code": code}


def _retrieve_each(sondes_in: list, law, st, scatter: float, rejected: list) -> tuple[list, list]:
    """Every sonde retrieved: (the retrievals, their datasets); the sondes that cannot be
    retrieved, or whose winds are not physical, appended to `rejected`."""
    from .sonde import RetrievalError, retrieve_sonde

    rows, used, cds = [], [], {}
    for k, ds in enumerate(sondes_in):
        typ = str(ds.attrs.get("sonde_type", ""))
        try:
            the_law, cov = law_of(law, typ)
            r = retrieve_sonde(ds, the_law, cov, st, scatter_sd_log_cd=scatter)
        except (RetrievalError, ValueError) as err:
            rejected.append(_reject(ds, getattr(err, "reason", str(err)),
                                    getattr(err, "code", "no_law")))
            continue
        problem = not_physical(r)
        if problem:  # a sonde whose winds cannot be: listed, not written as a result
            rejected.append(_reject(ds, f"retrieved winds not physical: {problem}",
                                    "not_physical"))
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
    for (typ, m_, a_, cd_), n in cds.items():
        log.info("ASPEN's law (conventional, checks_aspen) for %d %s sondes: the file's "
                 "DragCoef CD = %g, mass %g kg, chute area %g m^2", len(n), typ or "?", cd_,
                 m_, a_)
    return rows, used


def _fall_times(how: str, rows: list, used: list, st, law) -> dict:
    """The fall-time closure per sonde for the law and for ASPEN's: flown by the replay
    (`how = 'replay'`), by quadrature of the retrieved fall speeds, or none."""
    from ..sounding import FallSettings
    from . import checks as chk

    if how == "replay":
        from .sonde import fall_velocity

        fs = FallSettings(skip_start_s=st.skip_start_s, min_fall_speed=st.min_fall_speed,
                          min_samples=st.min_samples, humidity=st.humidity, r_dry=st.r_dry)
        vzs = [fall_velocity(ds, st.fall_source, st.period_s, st.max_gap_s, st.r_dry, st.g)
               for ds in used]
        return chk.fall_times(used, {"law": law, "aspen": None}, fs, vz=vzs)
    if how == "quadrature":
        return {"law": {i: chk.fall_time_quadrature(r, "eq19_no_accel")
                        for i, r in enumerate(rows)},
                "aspen": {i: chk.fall_time_quadrature(r, "conventional")
                          for i, r in enumerate(rows)}}
    return {"law": {}, "aspen": {}}


def _write_sondes(rows: list, per: dict, folder: Path, meta: dict, fmt: str) -> list:
    """One CF netCDF per sonde (its checks as attributes); the report's rows."""
    from .layout import sonde_dataset, write_sonde_file
    from .report import bands

    sondes = []
    for r, c, ca in zip(rows, per["eq19"], per["conventional"], strict=True):
        name = Path(r["info"]["source_file"]).name
        path = folder / (name.replace(".nc", "").replace(".", "_") + "_winds.nc")
        ds_out = sonde_dataset(r, None, meta)
        for key, val in c.items():
            ds_out.attrs[f"check_{key}"] = "null" if val is None else float(val)
        write_sonde_file(ds_out, path, fmt)
        sondes.append({**r["info"], "file": str(path), "bands": bands([r]),
                       "checks": c, "checks_aspen": ca})
    return sondes


def _figures(plan: BatchPlan, rows: list, table, out_dir: Path, label: str) -> list:
    from .report import figures

    if not plan.figures:
        return []
    try:
        n_fig = int(plan.figures_max_sondes)
        if len(rows) > n_fig:
            log.info("figures: per-sonde figures for the first %d of %d sondes "
                     "(figures_max_sondes)", n_fig, len(rows))
        return figures(rows, table, out_dir, label, max_sondes=n_fig)
    except Exception as err:  # a figure must not cost the report
        log.warning("figures failed: %s", err)
        return []


def run_batch(plan: BatchPlan, out_dir: Path, st, law, sonde_params=None,
              scatter_setting=None) -> dict:
    """Read, retrieve every sonde, check, write (see the module docstring).

    **Arguments:** `plan` the batch's `BatchPlan`; `out_dir` the run folder (claimed);
    `st` the `RetrieveSettings`; `law` a `fall.DragLaw` or a `fall.DragLawFile`;
    `sonde_params` m, A, CD for files without them; `scatter_setting` the scatter SD in log
    CD (None: the law file's, else the default).

    **Returns:** the report (also written to `plan.json`). Raises `ConfigError` when no
    sonde could be retrieved.
    """
    from ..output import write_atomic, write_json_atomic
    from ..validate import ConfigError
    from . import checks as chk
    from . import uncertainty as unc
    from .layout import gridded_dataset
    from .report import band_coverage, bands

    scatter = scatter_sd(law, scatter_setting)
    say_unused(law, scatter)
    label = law_label(plan.law_kind, law)
    t0 = time.perf_counter()
    sondes_in, rejected, duplicates = _read(plan, sonde_params)
    meta = {"drag_law": label, "drag_law_kind": plan.law_kind,
            "fall_source": st.fall_source, "scatter_sd_log_cd": scatter}
    rows, used = _retrieve_each(sondes_in, law, st, scatter, rejected)
    if not rows:
        raise ConfigError(f"data = {plan.data}: no sonde could be retrieved"
                          + "".join(f"\n  {x['source_file']}: {x['reason']}" for x in rejected))
    t_ft = time.perf_counter()
    ft = _fall_times(plan.fall_time, rows, used, st, law)
    t_ft = time.perf_counter() - t_ft
    per = {"eq19": [sonde_checks(r, "eq19", ft["law"].get(i)) for i, r in enumerate(rows)],
           "conventional": [sonde_checks(r, "conventional", ft["aspen"].get(i))
                            for i, r in enumerate(rows)]}
    sondes = _write_sondes(rows, per, out_dir / plan.folder, meta, plan.sonde_format)
    grid_path = out_dir / plan.gridded
    write_atomic(gridded_dataset(rows, meta, *plan.grid), grid_path)
    table = bands(rows)
    figs = _figures(plan, rows, table, out_dir, label)
    checks = chk.batch_checks(rows, "eq19", per["eq19"])
    checks_aspen = chk.batch_checks(rows, "conventional", per["conventional"])
    rep = {"bands": table, "band_m": 1000.0, "sondes": sondes, "rejected": rejected,
           "duplicates": duplicates, "drag_law": label, "drag_law_kind": plan.law_kind,
           "fall_source": st.fall_source, "scatter_sd_log_cd": scatter,
           "fall_time_method": plan.fall_time,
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
           "config": plan.config}
    write_json_atomic(rep, out_dir / plan.json)
    log.info("%d sondes retrieved, %d rejected, %d duplicates dropped; drag law %s; fall "
             "source %s; surface_w_z_rms %s (ASPEN's %s); wrote %s", len(rows), len(rejected),
             sum(len(d["dropped"]) for d in duplicates), label, st.fall_source,
             _fmt(checks["surface_w_z_rms"]), _fmt(checks_aspen["surface_w_z_rms"]),
             out_dir / plan.json)
    return rep


def _fmt(x, f=".2f"):
    return "n/a" if x is None else format(x, f)
