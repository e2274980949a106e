"""`generate_field`: a `FieldConfig` in, a CF-annotated `xarray.Dataset` out."""
from __future__ import annotations

import time

import jax
import numpy as np
import xarray as xr

from .. import cf
from .config import FieldConfig
from .spectra import params_from_config
from .synthesis import Grid, synthesize
from .targets import heights, mean_profile
from .threads import lapack_threads

ALGORITHM_VERSION = 1  # bump when a change alters the field for a given config (cache key)


def fluctuations(cfg: FieldConfig, key=None, info: dict | None = None):
    """The jitted synthesis for a config: u', v', w' as a JAX array (3, nz, nt).

    **Arguments:** `cfg`; `key` a PRNG key (default `jax.random.key(cfg.seed)`); `info` an
    optional dict filled with the positive-definiteness record (see `synthesize`).
    """
    if cfg.dtype == "float64" and not jax.config.jax_enable_x64:
        raise ValueError("FieldConfig.dtype='float64' needs jax_enable_x64 "
                         "(set it in the entry point)")
    key = jax.random.key(cfg.seed) if key is None else key
    grid = Grid(cfg.nz, cfg.dz, cfg.nt, cfg.dt)
    with lapack_threads(cfg.lapack_threads):
        x = synthesize(key, params_from_config(cfg), grid, cfg.method, chunk=cfg.chunk,
                       anchor_every=cfg.anchor_every, anchor_dlogf=cfg.anchor_dlogf,
                       psd_tol=cfg.psd_tol, match_power=cfg.match_power,
                       progress=cfg.progress, info=info)
        return jax.block_until_ready(x)


def config_attrs(cfg: FieldConfig) -> dict:
    """netCDF-safe global attributes recording the config (scalars, plus the JSON)."""
    attrs = {}
    for name, value in cfg.to_dict().items():
        if isinstance(value, bool):
            value = int(value)
        if value is None:
            value = "none"
        if isinstance(value, list):
            value = np.asarray(value, dtype=float)
        attrs[f"field_{name}"] = value
    attrs["field_config_json"] = cfg.to_json()
    attrs["field_algorithm_version"] = ALGORITHM_VERSION
    return attrs


def generate_field(cfg: FieldConfig) -> xr.Dataset:
    """Generate one pseudo-stochastic wind field (Li & Miller 2013, Sect. 3.2).

    u = U(z) + u' (log-law mean plus fluctuation), v = v', w = w'. The fluctuations come from the
    POD (or fast Cholesky) synthesis of the von Karman / ESDU 85020 / Solari-Piccardo /
    Davenport cross-spectral matrix (see `docs/windfield.md`).

    **Arguments:** `cfg` a `FieldConfig`.

    **Returns:** `xarray.Dataset` with `u, v, w` (time, height) in m/s, coords `time` (s, from 0)
    and `height` (m), CF attributes, and the config in the global attributes.
    """
    t0 = time.perf_counter()
    info = {}
    x = np.array(fluctuations(cfg, info=info))  # writable copy
    z = heights(cfg)
    x[0] += mean_profile(cfg, z).astype(x.dtype)[:, None]
    data = {}
    for i, name in enumerate(cf.FIELD):
        data[name] = (("time", "height"), np.ascontiguousarray(x[i].T), cf.attrs(name, cf.FIELD))
    coords = {
        "time": ("time", cfg.dt * np.arange(cfg.nt), {"standard_name": "time", "units": "s",
                                                      "long_name": "time since field start"}),
        "height": ("height", z, {"standard_name": "height", "units": "m", "positive": "up",
                                 "long_name": "height above ground"}),
    }
    attrs = {
        "title": "dropjax pseudo-stochastic wind field",
        "Conventions": "CF-1.8",
        "source": f"dropjax.windfield, method={cfg.method}",
        "references": "Li & Miller (2013) Theor Appl Climatol; ESDU 85020; "
                      "Solari & Piccardo (2001); Davenport (1967)",
        "generation_seconds": time.perf_counter() - t0,
        **{f"synthesis_{k}": v for k, v in info.items()},
        **config_attrs(cfg),
    }
    return xr.Dataset(data, coords=coords, attrs=attrs)
