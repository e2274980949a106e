"""The files of `dropjax-retrieve` in the dropsonde community's layout (pydropsonde).

- `sonde_dataset(r, ds_in, meta)`: one sonde, dim `time`, with pydropsonde Level 2's names and
  attributes where they overlap (`u, v, ta, p, rh, lat, lon, alt, gpsalt, time, sonde_id`;
  the `helper.l2_variables` table of pydropsonde, 2024, the version that wrote the shared
  Level_2 files), the corrected vertical wind `w` (Eq. 19 under the drag law) with its total
  1-sigma `w_sigma` and parts `w_sigma_<part>`, ASPEN's w `w_aspen` (its constant-CD law
  recomputed for the fall source used; `w_aspen_file` as the file stored it) with its own
  sigma, and every method of `W_METHODS` / `U_METHODS` by name.
- `gridded_dataset(rows, meta)`: all sondes on a common altitude grid (10 m), dims
  `(sonde_id, altitude)` as pydropsonde's Level 3, so a circle or composite analysis takes
  it as it is. Each sonde's samples are interpolated linearly in altitude; grid points
  farther than `max_gap_m / 2` from a sample stay NaN.

Times are CF "seconds since <launch>" (xarray decodes them to UTC datetimes, as pydropsonde's);
every variable has `standard_name` or `long_name` and `units`; the drag law and the fall
source are global attributes of every file.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import xarray as xr

from . import uncertainty as unc
from .sonde import U_METHODS

__all__ = ["sonde_dataset", "gridded_dataset", "write_sonde_file", "L2_ATTRS",
           "LAYOUT_VERSION"]

LAYOUT_VERSION = ("pydropsonde Level 2 / Level 3 names and attributes (helper.l2_variables, "
                  "tmieslinger/pydropsonde 2024); Level 3 dims (sonde_id, altitude)")

#: pydropsonde Level 2 attributes of the variables both have (its helper.l2_variables)
L2_ATTRS = {
    "u": {"standard_name": "eastward_wind", "long_name": "u component of winds",
          "units": "m s-1"},
    "v": {"standard_name": "northward_wind", "long_name": "v component of winds",
          "units": "m s-1"},
    "ta": {"standard_name": "air_temperature", "long_name": "air temperature", "units": "K"},
    "p": {"standard_name": "air_pressure", "long_name": "atmospheric pressure", "units": "Pa"},
    "rh": {"standard_name": "relative_humidity", "long_name": "relative humidity",
           "units": "1"},
    "lat": {"standard_name": "latitude", "long_name": "latitude", "units": "degrees_north",
            "axis": "Y"},
    "lon": {"standard_name": "longitude", "long_name": "longitude", "units": "degrees_east",
            "axis": "X"},
    "gpsalt": {"standard_name": "altitude", "long_name": "gps reported altitude above MSL",
               "units": "m", "positive": "up"},
    "alt": {"standard_name": "altitude", "long_name": "altitude above MSL (ASPEN's "
            "hydrostatic)", "units": "m", "positive": "up"},
}

_W_LONG = {
    "conventional": "vertical wind, conventional (ASPEN): w = z' + sqrt(2 m g / (rho_dry CD A)) "
                    "with the file's m, A, CD",
    "eq19_no_accel": "vertical wind, Li & Miller Eq. 19 without z'': w = z' + V(rho, mu) under "
                     "the drag law",
    "eq19": "vertical wind, Li & Miller Eq. 19: w = z' + sqrt(2 m (z'' + g) / (rho A CD_eff)), "
            "CD_eff from the drag law",
}
_U_LONG = {"aspen": "retrieved by ASPEN (the file's wind)", "raw": "raw: the sonde's GPS "
           "velocity", "find1": "Find1 (Hock & Franklin): x' - x'' z' / g",
           "find2": "Find2 (Li & Miller Eq. 15): x' + x'' (w - z') / (z'' + g)"}
_PART_LONG = {"noise": "fall-speed noise (estimated from the file) through z' and z''",
              "law": "the drag law's parameter covariance",
              "scatter": "one sonde's drag scatter about the law",
              "density": "the sensor's p and T bias through the air density"}


def _sigma_vars(data: dict, r: dict, m: str, name: str, what: str) -> None:
    """`<name>_sigma` (total) and `<name>_sigma_<part>` of method `m`."""
    data[f"{name}_sigma"] = (("time",), r[f"w_sigma_{m}"], {
        "long_name": f"1-sigma uncertainty of {what} (root sum of squares of the parts "
                     f"{', '.join(f'{name}_sigma_' + k for k in unc.PARTS)})",
        "units": "m s-1"})
    for k in unc.PARTS:   # each part's correlation: the global uncertainty_correlation_<part>
        data[f"{name}_sigma_{k}"] = (("time",), r[f"w_sigma_{k}_{m}"], {
            "long_name": f"part of {name}_sigma: {_PART_LONG[k]}", "units": "m s-1"})


def _time_units(launch: str) -> str:
    launch = str(launch).rstrip("Z")
    return f"seconds since {launch.replace('T', ' ')}" if launch else "s"


def sonde_dataset(r: dict, ds_in, meta: dict) -> xr.Dataset:
    """One sonde's retrievals (module docstring). `meta`: global attributes (drag law, fall
    source, ...)."""
    info = r["info"]
    data = {}
    data["w"] = (("time",), r["w_eq19"], {
        "standard_name": "upward_air_velocity", "units": "m s-1",
        "long_name": "vertical wind, corrected: " + _W_LONG["eq19"],
        "comment": "method: eq19", "ancillary_variables": "w_sigma"})
    _sigma_vars(data, r, "eq19", "w", "w")
    data["w_aspen"] = (("time",), r["w_conventional"], {
        "standard_name": "upward_air_velocity", "units": "m s-1",
        "long_name": "vertical wind under ASPEN's law, " + _W_LONG["conventional"],
        "comment": "method: conventional", "ancillary_variables": "w_aspen_sigma"})
    _sigma_vars(data, r, "conventional", "w_aspen", "w_aspen")
    data["w_aspen_file"] = (("time",), r["w_aspen_file"], {
        "standard_name": "upward_air_velocity", "units": "m s-1",
        "long_name": "ASPEN's vertical wind as stored in the file (w_wind)"})
    for m in ("eq19_no_accel",):   # eq19 is `w`, conventional is `w_aspen`
        data[f"w_{m}"] = (("time",), r[f"w_{m}"], {
            "standard_name": "upward_air_velocity", "units": "m s-1", "long_name": _W_LONG[m],
            "comment": f"method: {m}", "ancillary_variables": f"w_sigma_{m}"})
        data[f"w_sigma_{m}"] = (("time",), r[f"w_sigma_{m}"], {
            "standard_name": "upward_air_velocity standard_error", "units": "m s-1",
            "long_name": f"total 1-sigma uncertainty of w_{m}"})
    for m in U_METHODS:
        if f"u_{m}" in r:
            for c, sn in (("u", "eastward_wind"), ("v", "northward_wind")):
                data[f"{c}_{m}"] = (("time",), r[f"{c}_{m}"], {
                    "standard_name": sn, "units": "m s-1", "comment": f"method: {m}",
                    "long_name": f"{'eastward' if c == 'u' else 'northward'} wind, "
                                 + _U_LONG[m]})
    # pydropsonde Level 2 names
    u_main = "aspen" if "u_aspen" in r else ("find2" if "u_find2" in r else None)
    for c in ("u", "v"):
        vals = r[f"{c}_{u_main}"] if u_main else np.full(r["t"].shape, np.nan)
        data[c] = (("time",), vals, {**L2_ATTRS[c], "comment": f"method: {u_main}"})
    data["ta"] = (("time",), r["T"], L2_ATTRS["ta"])
    data["p"] = (("time",), r["p"], L2_ATTRS["p"])
    data["rh"] = (("time",), r["rh"], L2_ATTRS["rh"])
    data["vz"] = (("time",), r["vz"], {"units": "m s-1", "long_name": "upward velocity of the "
                                       f"sonde z' (negative when falling), from "
                                       f"{info['fall_source']}"})
    data["az"] = (("time",), r["az"], {"units": "m s-2", "long_name": "upward acceleration of "
                                       "the sonde z'' (derivative of the smoothing spline of "
                                       "vz)"})
    data["air_density"] = (("time",), r["rho"], {"standard_name": "air_density",
                                                 "units": "kg m-3", "long_name": "air density"})
    coords = {
        "time": ("time", r["t"], {"standard_name": "time", "units":
                                  _time_units(info.get("launch_time", "")), "axis": "T",
                                  "long_name": "time of recorded measurement"}),
        "height": ("time", r["z"], {"standard_name": "altitude", "units": "m",
                                    "positive": "up", "axis": "Z",
                                    "long_name": "altitude of the retrieval (GPS; "
                                                 "hydrostatic where GPS is missing)"}),
        "lat": ("time", r["lat_file"], L2_ATTRS["lat"]),
        "lon": ("time", r["lon_file"], L2_ATTRS["lon"]),
        "gpsalt": ("time", r["z_gps"], L2_ATTRS["gpsalt"]),
        "alt": ("time", r["z_geopotential"], L2_ATTRS["alt"]),
    }
    ds = xr.Dataset(data, coords=coords)
    for v in ("time", "height", "lat", "lon", "gpsalt", "alt"):
        ds[v].encoding["_FillValue"] = None
    ds["sonde_id"] = ((), str(info.get("sonde_id") or Path(info["source_file"]).name), {
        "long_name": "sonde identifier", "cf_role": "trajectory_id"})
    ds.attrs = {"Conventions": "CF-1.8", "featureType": "trajectory",
                "title": "dropjax-retrieve: vertical and horizontal wind of one dropsonde",
                "source_file": info["source_file"], "layout": LAYOUT_VERSION,
                "launch_time_utc": str(info.get("launch_time", "")),
                "vz_sigma_ms": float(info["vz_sigma_ms"]),
                "vz_sigma_source": info["vz_sigma_source"],
                **{f"uncertainty_correlation_{k}": v for k, v in unc.CORRELATION.items()},
                "methods": "w: eq19 (Li & Miller Eq. 19 under the drag law); w_aspen: "
                           "conventional; w_eq19_no_accel: Eq. 19 without z''",
                **{k: (v if isinstance(v, (int, float)) else str(v)) for k, v in meta.items()}}
    return ds


def _grid_one(r: dict, key: np.ndarray, zg: np.ndarray, max_gap_m: float) -> np.ndarray:
    z = r["z"]
    ok = np.isfinite(z) & np.isfinite(key)
    out = np.full(zg.shape, np.nan)
    if ok.sum() < 2:
        return out
    order = np.argsort(z[ok], kind="stable")
    zs, ys = z[ok][order], key[ok][order]
    out = np.interp(zg, zs, ys, left=np.nan, right=np.nan)
    j = np.clip(np.searchsorted(zs, zg), 1, zs.size - 1)
    near = np.minimum(np.abs(zg - zs[j - 1]), np.abs(zs[j] - zg))
    out[near > 0.5 * max_gap_m] = np.nan
    return out


def gridded_dataset(rows: list[dict], meta: dict, dz_m: float = 10.0,
                    max_gap_m: float = 50.0) -> xr.Dataset:
    """All sondes of `rows` on one altitude grid, dims `(sonde_id, altitude)` (module
    docstring)."""
    top = max(float(np.nanmax(r["z"])) for r in rows)
    zg = np.arange(0.0, top + dz_m, dz_m)
    ids, seen = [], {}
    for r in rows:
        sid = str(r["info"].get("sonde_id") or Path(r["info"]["source_file"]).name)
        seen[sid] = seen.get(sid, 0) + 1
        ids.append(sid if seen[sid] == 1 else f"{sid}_{seen[sid]}")
    fields = {
        "u": (lambda r: r.get("u_aspen", r.get("u_find2", np.full(r["t"].shape, np.nan))),
              L2_ATTRS["u"]),
        "v": (lambda r: r.get("v_aspen", r.get("v_find2", np.full(r["t"].shape, np.nan))),
              L2_ATTRS["v"]),
        "ta": (lambda r: r["T"], L2_ATTRS["ta"]),
        "p": (lambda r: r["p"], L2_ATTRS["p"]),
        "rh": (lambda r: r["rh"], L2_ATTRS["rh"]),
        "w": (lambda r: r["w_eq19"], {"standard_name": "upward_air_velocity", "units": "m s-1",
                                      "long_name": "vertical wind, corrected (Eq. 19 under "
                                      "the drag law)", "ancillary_variables": "w_sigma"}),
        "w_sigma": (lambda r: r["w_sigma_eq19"], {"units": "m s-1", "long_name":
                                                  "total 1-sigma uncertainty of w"}),
        "w_aspen": (lambda r: r["w_conventional"], {
            "standard_name": "upward_air_velocity", "units": "m s-1",
            "long_name": "vertical wind under ASPEN's constant-CD law",
            "ancillary_variables": "w_aspen_sigma"}),
        "w_aspen_sigma": (lambda r: r["w_sigma_conventional"], {
            "units": "m s-1", "long_name": "total 1-sigma uncertainty of w_aspen"}),
        "lat": (lambda r: r["lat_file"], L2_ATTRS["lat"]),
        "lon": (lambda r: r["lon_file"], L2_ATTRS["lon"]),
        "time": (lambda r: r["t"], {"long_name": "time since launch", "units": "s"}),
    }
    for k in unc.PARTS:
        fields[f"w_sigma_{k}"] = (lambda r, k=k: r[f"w_sigma_{k}_eq19"], {
            "units": "m s-1", "long_name": f"part of w_sigma: {_PART_LONG[k]}",
            "comment": unc.CORRELATION[k]})
    data = {}
    for name, (get, attrs) in fields.items():
        arr = np.stack([_grid_one(r, np.asarray(get(r), float), zg, max_gap_m) for r in rows])
        data["time_since_launch" if name == "time" else name] = (("sonde_id", "altitude"),
                                                                 arr, dict(attrs))
    launch = [str(r["info"].get("launch_time", "")).rstrip("Z") for r in rows]
    launch_s = np.array([(np.datetime64(x, "ms") - np.datetime64("1970-01-01T00:00:00", "ms"))
                         / np.timedelta64(1, "s") if x else np.nan for x in launch])
    ds = xr.Dataset(data, coords={
        "sonde_id": ("sonde_id", np.array(ids, dtype=object), {
            "long_name": "sonde identifier", "cf_role": "profile_id"}),
        "altitude": ("altitude", zg, {"standard_name": "altitude", "units": "m",
                                      "positive": "up", "axis": "Z",
                                      "long_name": "altitude above MSL (GPS)"}),
        "launch_time": ("sonde_id", launch_s, {"standard_name": "time",
                                               "long_name": "dropsonde launch time (UTC)",
                                               "units": "seconds since 1970-01-01 00:00:00"}),
    })
    ds["lat"].attrs.pop("axis", None)
    ds["lon"].attrs.pop("axis", None)
    ds = ds.set_coords(["lat", "lon"])
    ds["source_file"] = ("sonde_id", np.array([r["info"]["source_file"] for r in rows],
                                              dtype=object), {"long_name": "source file"})
    ds["sonde_type"] = ("sonde_id", np.array([r["info"]["sonde_type"] for r in rows],
                                             dtype=object), {"long_name": "sonde type"})
    for v in ("altitude", "launch_time"):
        ds[v].encoding["_FillValue"] = None
    for v in data:   # 1,000 sondes x 1,500 levels x 18 fields: float32 halves the file
        ds[v].encoding["dtype"] = "float32"
    ds.attrs = {"Conventions": "CF-1.8",
                "title": "dropjax-retrieve: all sondes on a common altitude grid",
                "layout": LAYOUT_VERSION, "grid_dz_m": float(dz_m),
                "grid_max_gap_m": float(max_gap_m),
                "gridding": "linear in altitude between a sonde's samples; NaN farther than "
                            "max_gap_m / 2 from one",
                **{k: (v if isinstance(v, (int, float)) else str(v)) for k, v in meta.items()}}
    return ds


def write_sonde_file(ds: xr.Dataset, path, fmt: str = "netcdf3") -> Path:
    """Write one sonde's file atomically (`output.write_atomic`: no `_FillValue` on float
    coordinates, a history line). `fmt`: 'netcdf4' (HDF5) or 'netcdf3' (the classic 64-bit
    offset format through scipy: a quarter of the time per file, which is most of the cost of
    1,000 sondes; CF and xarray read both the same)."""
    from ..output import atomic_write, history, write_atomic

    if fmt == "netcdf4":
        return write_atomic(ds, path)
    enc = {k: {"_FillValue": None} for k in ds.coords if ds[k].dtype.kind == "f"}
    ds = ds.copy(deep=False)
    ds.attrs = {**ds.attrs, "history": ds.attrs.get("history") or history("dropjax")}
    return atomic_write(path, lambda tmp: ds.to_netcdf(tmp, engine="scipy",
                                                        format="NETCDF3_64BIT", encoding=enc))
