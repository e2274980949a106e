"""A disk cache of generated fields: netCDF files keyed by a hash of the config.

The key covers every setting that changes the field (grid, spectral parameters, decays, method,
anchors, seed, dtype) and `ALGORITHM_VERSION`; it leaves out `chunk` (the phases are drawn per
frequency bin, so the chunking does not change the field), `progress`, `max_memory_gb` and
`lapack_threads`. Files are written to a temporary name in the cache directory and renamed
into place (`os.replace` is atomic on POSIX), so a reader never sees a half-written file and
concurrent writers of one key end with one complete file. A cached file is checked when
loaded (`field_problem`: the config's shape, finite and physical winds) and generated again,
with a warning in the log, if it is not.
"""
from __future__ import annotations

import hashlib
import json
import logging
import os
from pathlib import Path

import xarray as xr

from ..output import write_atomic
from .config import FieldConfig
from .generate import ALGORITHM_VERSION, generate_field

log = logging.getLogger("dropjax.windfield")
_NOT_IN_KEY = ("chunk", "progress", "max_memory_gb", "lapack_threads")


def default_cache_dir() -> Path:
    """`$DROPJAX_CACHE_DIR`, else `$XDG_CACHE_HOME/dropjax`, else `~/.cache/dropjax`."""
    if os.environ.get("DROPJAX_CACHE_DIR"):
        return Path(os.environ["DROPJAX_CACHE_DIR"])
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "dropjax"


def config_key(cfg: FieldConfig) -> str:
    """Hex SHA-256 of the field-defining settings and the algorithm version."""
    d = {k: v for k, v in cfg.to_dict().items() if k not in _NOT_IN_KEY}
    d["algorithm_version"] = ALGORITHM_VERSION
    return hashlib.sha256(json.dumps(d, sort_keys=True).encode()).hexdigest()


def cache_path(cfg: FieldConfig, cache_dir) -> Path:
    """Where `load_or_generate` keeps the field of `cfg`."""
    return Path(cache_dir) / f"field_{cfg.method}_{config_key(cfg)[:20]}.nc"


def _read(path: Path, key: str, cfg: FieldConfig | None = None):
    """The cached dataset, loaded into memory, or None if the file is not a match or does not
    hold a physical field of `cfg` (`field_problem`; logged as a warning: it is regenerated)."""
    try:
        with xr.open_dataset(path) as ds:
            if ds.attrs.get("field_cache_key") != key:
                return None
            ds = ds.load()
    except (OSError, ValueError, KeyError, RuntimeError):
        log.warning("wind-field cache %s cannot be read; generating the field again", path)
        return None
    problem = field_problem(ds, cfg)
    if problem:
        log.warning("wind-field cache %s is corrupted (%s); generating the field again",
                    path, problem)
        return None
    return ds


def field_problem(ds: xr.Dataset, cfg: FieldConfig | None = None) -> str | None:
    """Why `ds` is not a physical field of `cfg` (None if it is): u, v, w present with the
    config's (time, height) shape, finite, |u|, |v| <= `sanity.HORIZONTAL_WIND_MAX` and
    |w| <= `sanity.VERTICAL_WIND_MAX`. A file with the right key but corrupted data (1e30 or
    NaN winds) is not used."""
    import numpy as np

    from .. import sanity

    for name, bound in (("u", sanity.HORIZONTAL_WIND_MAX), ("v", sanity.HORIZONTAL_WIND_MAX),
                        ("w", sanity.VERTICAL_WIND_MAX)):
        if name not in ds:
            return f"no variable {name}"
        a = np.asarray(ds[name].values)
        if cfg is not None and a.shape != (cfg.nt, cfg.nz):
            return f"{name} has shape {a.shape}, the config's is ({cfg.nt}, {cfg.nz})"
        if not np.all(np.isfinite(a)):
            return f"{int((~np.isfinite(a)).sum())} non-finite values of {name}"
        peak = float(np.max(np.abs(a))) if a.size else 0.0
        if peak > bound:
            return f"|{name}| up to {peak:.3g} m/s, above the physical {bound:g} m/s"
    return None


def load_or_generate(cfg: FieldConfig, cache_dir) -> xr.Dataset:
    """The field of `cfg`, read from `cache_dir` when present, else generated and stored.

    **Arguments:** `cfg` a `FieldConfig`; `cache_dir` a directory (created if missing).

    **Returns:** the `xarray.Dataset` of `generate_field(cfg)` (attribute `field_cache_key`
    added), fully loaded (the file is closed).
    """
    key = config_key(cfg)
    path = cache_path(cfg, cache_dir)
    if path.exists():
        ds = _read(path, key, cfg)
        if ds is not None:
            return ds
    ds = generate_field(cfg)
    ds.attrs["field_cache_key"] = key
    write_atomic(ds, path)  # atomic; CF: no fill value on coordinates, a history line
    return ds
