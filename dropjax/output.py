"""Write simulated trajectories to netCDF with CF names and units.

Layout of `trajectories.nc`: dims (drop, time); `time` is seconds since each
sonde's release (the same grid for all drops), `release_time` (drop) the
release time in the wind field. Samples after a sonde has landed are NaN;
`landing_time` (drop) says when. Written to a temporary file and renamed, so a
failed write never leaves a half-written file.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numpy as np
import xarray as xr

from . import cf

def trajectory_dataset(traj, state_names, release_times, meta: dict) -> xr.Dataset:
    """An xarray Dataset of an ensemble `Trajectory` (numpy-converted here)."""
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
    data = {}
    for name in cf.VARIABLES:
        if name not in cols:
            continue
        v = np.where(landed, np.nan, cols[name])
        data[name] = (("drop", "time"), v, cf.attrs(name))
    t = np.asarray(traj.t, float)[0]
    ds = xr.Dataset(
        data,
        coords={
            "drop": ("drop", np.arange(y.shape[0]), {"long_name": "drop index"}),
            "time": ("time", t, {"units": "s", "long_name": "time since release"}),
            "release_time": ("drop", np.asarray(release_times, float),
                             {"units": "s", "long_name": "release time in the wind field"}),
        },
    )
    ds["landing_time"] = ("drop", np.asarray(traj.t_land, float),
                          {"units": "s", "long_name": "time since release at landing (inf: did not land)"})
    ds.attrs = {"Conventions": "CF-1.8", "title": "dropjax simulated dropsonde trajectories",
                "featureType": "trajectory",
                **{k: (str(v) if not isinstance(v, (int, float)) else v) for k, v in meta.items()}}
    return ds


def atomic_write(path: str | Path, write) -> Path:
    """Call `write(tmp_path)` on a temporary file beside `path`, then rename it onto `path`
    (atomic on POSIX): a reader never sees a half-written file, a failure leaves none."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        write(tmp)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp's 0600 -> what a plain open() would give
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def save_figure(fig, path, dpi: int = 110) -> str:
    """Save a matplotlib figure as PNG atomically and close it; returns the path."""
    import matplotlib.pyplot as plt

    atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=dpi, format="png"))
    plt.close(fig)
    return str(path)


def write_atomic(ds: xr.Dataset, path: str | Path) -> Path:
    """Write `ds` to netCDF at `path` via a temporary file in the same folder."""
    return atomic_write(path, ds.to_netcdf)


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
