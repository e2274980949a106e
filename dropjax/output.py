"""Write simulated trajectories to netCDF with CF names and units; read them back.

Layout of `trajectories.nc`, a CF discrete sampling geometry of trajectories (CF 1.8,
section 9, the orthogonal multidimensional representation of appendix H.4): dims
`(trajectory, obs)`; `trajectory` (the drop index, `cf_role = trajectory_id`);
`time(trajectory, obs)` seconds since `cf.TIME_EPOCH` in the wind field's clock;
`time_since_release(obs)` (s, the same grid for all drops); `x, y, z` coordinates (axis X, Y,
Z; z positive up); `release_time` and `landing_time` per trajectory. Samples after a sonde
has landed are NaN. The global attributes hold the settings (`release_z_m`, `vz_offset_ms`,
`mass_kg`, ...) and the whole resolved config as JSON (`dropjax_config`), so a reader can
simulate the same experiment. Every write goes to a temporary file and is renamed, so a
failed write never leaves a half-written file.
"""

from __future__ import annotations

import errno
import glob
import json
import os
import re
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np
import xarray as xr

from . import cf

#: Dimension names of trajectories.nc: the ensemble member and the saved sample.
TRAJECTORY_DIMS = ("trajectory", "obs")


def _attr_value(v):
    """A netCDF-safe global attribute value (numbers as numbers, the rest as text)."""
    if isinstance(v, (bool, np.bool_)):
        return int(v)
    if isinstance(v, (int, float, np.integer, np.floating)):
        return v.item() if isinstance(v, np.generic) else v
    return str(v)


def history(app: str) -> str:
    """A CF `history` line: when and by what the file was written."""
    from datetime import UTC, datetime

    return f"{datetime.now(UTC):%Y-%m-%dT%H:%M:%SZ} written by {app} (dropjax)"


def trajectory_dataset(traj, state_names, release_times, meta: dict,
                       config: dict | None = None) -> xr.Dataset:
    """An xarray Dataset of an ensemble `Trajectory` (numpy-converted here).

    **Arguments:** `traj` the ensemble `Trajectory`; `state_names` the model's state
    names; `release_times` (n,) s; `meta` the simulation's settings (`Simulation.meta`, written
    as global attributes); `config` the resolved app config (plain dict; written as the JSON
    attribute `dropjax_config`), or None.

    **Returns:** the CF trajectory Dataset described in the module docstring.
    """
    y = np.asarray(traj.y, dtype=float)
    landed = np.asarray(traj.landed)
    cols = {n: y[..., i] for i, n in enumerate(state_names)}
    acc = np.asarray(traj.accel, float)
    wnd = np.asarray(traj.wind, float)
    cols.update(ax=acc[..., 0], ay=acc[..., 1], az=acc[..., 2], u_true=wnd[..., 0],
                v_true=wnd[..., 1], w_true=wnd[..., 2], cd=np.asarray(traj.cd, float))
    if "theta" in cols:
        cols["theta"] = np.degrees(cols["theta"])
        cols["omega"] = np.degrees(cols["omega"])
        cols["alpha"] = np.degrees(np.asarray(traj.alpha, float))
    data = {name: (TRAJECTORY_DIMS, np.where(landed, np.nan, cols[name]), cf.attrs(name))
            for name in cf.VARIABLES if name in cols}
    t = np.asarray(traj.t, float)[0]
    rt = np.asarray(release_times, float)
    n = y.shape[0]
    c = cf.TRAJECTORY_COORDS
    coords = {
        "trajectory": ("trajectory", np.arange(n, dtype=np.int32), dict(c["trajectory"])),
        "time": (TRAJECTORY_DIMS, rt[:, None] + t[None, :], dict(c["time"])),
        "time_since_release": ("obs", t, dict(c["time_since_release"])),
    }
    for k in ("x", "y", "z"):  # the space coordinates of every data variable
        coords[k] = data.pop(k)
    ds = xr.Dataset(data, coords=coords)
    ds["release_time"] = ("trajectory", rt, dict(c["release_time"]))
    ds["landing_time"] = ("trajectory", np.asarray(traj.t_land, float), dict(c["landing_time"]))
    ds.attrs = {"Conventions": "CF-1.8", "title": "dropjax simulated dropsonde trajectories",
                "featureType": "trajectory", "source": "dropjax-simulate",
                "history": history("dropjax-simulate"),
                **{k: _attr_value(v) for k, v in meta.items()}}
    if config is not None:
        ds.attrs["dropjax_config"] = json.dumps(json_ready(config))
    return ds


def trajectories_layout(ds: xr.Dataset) -> xr.Dataset:
    """A trajectories Dataset in the current layout (dims `(trajectory, obs)`, a float
    `time_since_release(obs)` in s): the file as written, or one written before the CF
    layout (dims `(drop, time)`, `time` in s since release), renamed. Cheap (no copy of the
    data)."""
    if "drop" in ds.dims and "trajectory" not in ds.dims:
        ds = ds.rename({"drop": "trajectory"})
        if "time" in ds.dims:
            ds = ds.rename_dims({"time": "obs"}).rename_vars({"time": "time_since_release"})
    return ds


#: A temporary file of ours older than this is a leftover of a killed run (SIGKILL, power
#: loss: no `except` ran) and is removed by the next write to the same folder.
STALE_TMP_S = 86400.0
_TMP_RE = re.compile(r"^\..+\.(\d+)\.[A-Za-z0-9_]{6,}\.tmp$")


def _remove_stale_tmp(folder: Path, name: str) -> None:
    """Remove our own leftover temporary files of `name` in `folder`: hidden, named
    `.<name>.<pid>.<random>.tmp` (what `atomic_write` makes) and older than `STALE_TMP_S`.
    Nothing else is touched."""
    now = time.time()
    try:
        entries = list(folder.glob(f".{glob.escape(name)}.*.tmp"))
    except OSError:
        return
    for f in entries:
        try:
            if _TMP_RE.match(f.name) and f.is_file() and now - f.stat().st_mtime > STALE_TMP_S:
                f.unlink()
        except OSError:
            pass


def _disk_full(folder: Path, exc: BaseException) -> bool:
    if isinstance(exc, OSError) and exc.errno in (errno.ENOSPC, errno.EDQUOT):
        return True
    try:  # netCDF/HDF5 say "NetCDF: HDF error" without an errno: ask the disk
        return shutil.disk_usage(folder).free < 1 << 20
    except OSError:
        return False


def atomic_write(path: str | Path, write) -> Path:
    """Call `write(tmp_path)` on a temporary file beside `path`, then rename it onto `path`
    (atomic on POSIX): a reader never sees a half-written file, a failure leaves none. The
    temporary name `.<name>.<pid>.<random>.tmp` says which process left it if one is killed
    before it can clean up; such leftovers older than a day are removed by the next write of
    `name` to the folder. A full disk (ENOSPC, or the HDF5 library's "NetCDF: HDF error" with
    less than 1 MiB free) raises OSError(ENOSPC) naming the file and the space left."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    _remove_stale_tmp(path.parent, path.name)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.{os.getpid()}.", suffix=".tmp",
                               dir=path.parent)
    os.close(fd)
    try:
        write(tmp)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp's 0600 -> what a plain open() would give
        os.replace(tmp, path)
    except BaseException as exc:
        Path(tmp).unlink(missing_ok=True)
        if isinstance(exc, Exception) and _disk_full(path.parent, exc):
            try:
                free = f"{shutil.disk_usage(path.parent).free / 1e6:.1f} MB free"
            except OSError:
                free = "free space unknown"
            raise OSError(errno.ENOSPC, f"no space left on the disk writing {path} ({free} in "
                          f"{path.parent}; the write failed with {type(exc).__name__}: {exc})"
                          ) from exc
        raise
    return path


def save_figure(fig, path, dpi: int = 110) -> str:
    """Save a matplotlib figure as PNG atomically and close it; returns the path."""
    import matplotlib.pyplot as plt

    atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=dpi, format="png"))
    plt.close(fig)
    return str(path)


def write_atomic(ds: xr.Dataset, path: str | Path, encoding: dict | None = None) -> Path:
    """Write `ds` to netCDF at `path` via a temporary file in the same folder (`encoding`
    as `xarray.Dataset.to_netcdf`'s). CF details every writer shares are added here: no
    `_FillValue` on float coordinates (CF 2.5.1; a NaN is still read as NaN) unless
    `encoding` says otherwise, and a `history` line when the dataset has none."""
    enc = {k: {"_FillValue": None} for k in ds.coords
           if ds[k].dtype.kind == "f" and "_FillValue" not in ds[k].encoding}
    for k, v in (encoding or {}).items():
        enc[k] = {**enc.get(k, {}), **v}
    if "history" not in ds.attrs:
        ds = ds.copy(deep=False)
        ds.attrs = {**ds.attrs, "history": history(str(ds.attrs.get("source", "dropjax")))}
    return atomic_write(path, lambda tmp: ds.to_netcdf(tmp, encoding=enc))


def json_ready(obj):
    """A JSON-serialisable copy: NumPy scalars and arrays to Python, non-finite floats to
    None (JSON has no NaN or inf), tuples to lists, paths to strings."""
    if isinstance(obj, dict):
        return {str(k): json_ready(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_ready(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return json_ready(obj.tolist())
    if isinstance(obj, (np.bool_, bool)):
        return bool(obj)
    if isinstance(obj, (np.integer, int)):
        return int(obj)
    if isinstance(obj, (np.floating, float)):
        x = float(obj)
        return x if np.isfinite(x) else None
    if isinstance(obj, Path):
        return str(obj)
    return obj


def write_json_atomic(obj, path: str | Path) -> Path:
    """`json_ready(obj)` written as indented JSON, atomically."""
    import json

    text = json.dumps(json_ready(obj), indent=2)
    return atomic_write(path, lambda tmp: Path(tmp).write_text(text))


def profiles_dataset(bins, prof: dict, r: dict, on_bins: dict, info, method: str,
                     derivatives: str, wkey: str, width: float) -> xr.Dataset:
    """profiles.nc: the composited statistics on the height bins (truth, every retrieval,
    errors; CF attributes from `cf.profile_attrs`) and the chosen retrievals per sonde
    (dims trajectory, obs as in trajectories.nc).

    **Arguments:** `bins` the `composite.Bins`; `prof` the composited statistics; `r` the
    per-sonde retrievals; `on_bins` the sonde's x' (`vx`) and retrieved u (`u`) at the bin
    centres; `info` the `simconfig.SimInfo`; `method` the horizontal retrieval written per
    sonde and `derivatives` its x', x''; `wkey` the vertical variant (`w_<wkey>` of `r`);
    `width` the bins' width (m).
    """
    data = {k: (("height",), np.asarray(v, float), cf.profile_attrs(k)) for k, v in prof.items()}
    m = method
    ok = r["valid"]
    hder = f"; x', x'' {derivatives}"
    per = {"u": (r[f"u_{m}"], f"eastward wind retrieved by {m}", cf.HORIZONTAL_METHODS[m] + hder),
           "v": (r[f"v_{m}"], f"northward wind retrieved by {m}",
                 cf.HORIZONTAL_METHODS[m] + hder),
           "w": (r[f"w_{wkey}"], f"upward air velocity retrieved by {wkey}",
                 cf.VERTICAL_VARIANTS[wkey])}
    for k, (v, long, comment) in per.items():
        data[k] = (TRAJECTORY_DIMS, np.where(ok, v, np.nan),
                   {"units": "m s-1", "long_name": long, "comment": comment + " (no "
                    "standard_name: a retrieval; the true wind is in trajectories.nc)"})
    data["vx_on_bins"] = (("trajectory", "height"), on_bins["vx"],
                          {"units": "m s-1", "long_name": "eastward velocity of the sonde "
                           "(x', not a wind), interpolated to the bin centres"})
    data["u_on_bins"] = (("trajectory", "height"), on_bins["u"],
                         {"units": "m s-1", "long_name": f"eastward wind retrieved by {m}, "
                          "interpolated to the bin centres", "comment": cf.HORIZONTAL_METHODS[m]})
    coords = {
        "height": ("height", bins.centres, {"standard_name": "height", "units": "m",
                                            "positive": "up", "axis": "Z",
                                            "long_name": "height of the bin centre"}),
        "trajectory": ("trajectory", np.arange(ok.shape[0], dtype=np.int32),
                       {"long_name": "drop index (as in trajectories.nc)"}),
        "time_since_release": ("obs", r["t"][0], {"units": "s",
                                                  "long_name": "time since the sonde's release"}),
        "z": (TRAJECTORY_DIMS, np.where(ok, r["z"], np.nan),
              {"standard_name": "height", "units": "m", "positive": "up",
               "long_name": "height of the sonde sample"}),
    }
    ds = xr.Dataset(data, coords=coords)
    ds.attrs = {"Conventions": "CF-1.8", "source": "dropjax-simulate",
                "history": history("dropjax-simulate"),
                "title": "dropjax composited wind profiles: truth, retrievals, errors",
                "comment": "statistics over the ensemble in height bins of "
                           f"{float(width):g} m; standard names only on the "
                           "truth, retrievals are described by long_name and comment",
                "retrieval": m, "vertical": wkey, "model": info.model,
                "inertia": info.inertia_case,
                "inertia_kg_m2": float(info.inertia_kg_m2)}
    return ds
