"""Readers for measured dropsonde files into one per-sonde xarray layout.

Public API:

* :func:`read_qc` - ASPEN QC netCDF (``Level_1/*QC.nc``);
* :func:`read_avaps_d` - AVAPS raw D text files (``Level_0/D<date>_<time>.<n>[.txt]``);
* :func:`read_batch` -> :class:`BatchResult` (``.sondes``, ``.rejected``); a bad file never
  stops a batch;
* :class:`SondeFileError` - ``ValueError`` with ``.path``, ``.reason``, ``.code``;
* :func:`write_aspen_qc_like` - synthetic files in the ASPEN QC layout (read back by
  :func:`read_qc`; in :mod:`dropjax.io.aspen_qc_writer`).

The layout (dimension ``time`` in seconds since release, SI variables ``z, p, T, rh, u, v,
vx, vy, vz, w_aspen, lat, lon, z_geopotential``, attributes) is described in
:mod:`dropjax.io.common` and ``docs/real_data.md``.
"""
from .aspen_qc import read_qc
from .aspen_qc_writer import write_aspen_qc_like
from .avaps_d import D_COLUMNS, find_release, is_avaps_d_name, read_avaps_d
from .batch import BatchResult, apply_sonde_params, find_sonde_files, read_batch, sonde_type_key
from .common import (
    LAYOUT_VARIABLES,
    SONDE_TYPES,
    VARIABLE_ATTRS,
    SondeFileError,
    check_fall,
    classify_sonde_type,
)

__all__ = [
    "read_qc",
    "read_avaps_d",
    "read_batch",
    "apply_sonde_params",
    "BatchResult",
    "SondeFileError",
    "write_aspen_qc_like",
    "find_sonde_files",
    "is_avaps_d_name",
    "find_release",
    "sonde_type_key",
    "check_fall",
    "classify_sonde_type",
    "LAYOUT_VARIABLES",
    "VARIABLE_ATTRS",
    "SONDE_TYPES",
    "D_COLUMNS",
]
