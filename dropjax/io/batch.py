"""Read many dropsonde files; a bad file never stops the batch."""
from __future__ import annotations

import glob as _glob
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import xarray as xr

from .aspen_qc import read_qc
from .avaps_d import is_avaps_d_name, read_avaps_d
from .common import SondeFileError, check_sonde_params, classify_sonde_type
from .pydropsonde_l2 import is_level2_name, read_level2

__all__ = ["BatchResult", "read_batch", "find_sonde_files", "sonde_type_key",
           "apply_sonde_params"]


@dataclass
class BatchResult:
    """``sondes``: the datasets that read; ``rejected``: ``(path, reason)`` for the others, with
    the matching :class:`SondeFileError` objects (``.code``) in ``errors``."""

    sondes: list[xr.Dataset] = field(default_factory=list)
    rejected: list[tuple[str, str]] = field(default_factory=list)
    errors: list[SondeFileError] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.sondes)

    def reject(self, err: SondeFileError) -> None:
        self.rejected.append((err.path, str(err)))
        self.errors.append(err)

    def summary(self) -> str:
        lines = [f"{len(self.sondes)} sondes read, {len(self.rejected)} rejected"]
        lines += [f"  rejected {e.code}: {e}" for e in self.errors]
        return "\n".join(lines)


def find_sonde_files(folder, kind: str = "qc") -> list[Path]:
    """ASPEN QC files (``*QC.nc``) and/or AVAPS D files (``D<date>_<time>.<n>[.txt]``, not the
    ``_P`` copies) anywhere under ``folder``; ``kind`` is 'qc', 'avaps_d' or 'both', or
    'level2' (pydropsonde's ``*_Level_2.nc``)."""
    folder = Path(folder)
    found: list[Path] = []
    if kind in ("qc", "both"):
        found += sorted(folder.rglob("*QC.nc"))
    if kind in ("avaps_d", "both"):
        found += sorted(p for p in folder.rglob("D*") if p.is_file() and is_avaps_d_name(p))
    if kind == "level2":
        found += sorted(p for p in folder.rglob("*_Level_2.nc") if p.is_file())
    if kind not in ("qc", "avaps_d", "both", "level2"):
        raise ValueError(f"kind must be 'qc', 'avaps_d', 'both' or 'level2', not {kind!r}")
    return found


def _expand(source, kind: str) -> list[Path]:
    if isinstance(source, (str, Path)):
        s = str(source)
        if any(c in s for c in "*?["):  # a glob; the folders it matches give their files
            out: list[Path] = []
            for p in sorted(_glob.glob(s, recursive=True)):
                out += find_sonde_files(p, kind) if Path(p).is_dir() else [Path(p)]
            return out
        p = Path(s)
        if p.is_dir():
            found = find_sonde_files(p, kind)
            if not found:
                other = sorted(p.rglob("*.nc"))[:3]
                hint = (f"; it has .nc files not named *QC.nc ({', '.join(x.name for x in other)}"
                        "...): pass them as a glob or a list") if other else ""
                raise SondeFileError(p, f"no sonde files ({kind}) in this folder{hint}",
                                     "no_files")
            return found
        return [p]
    out: list[Path] = []
    for item in source:
        out += _expand(item, kind)
    return out


def _read_one(path: Path, qc_kwargs: dict, d_kwargs: dict) -> xr.Dataset:
    name = path.name
    if is_level2_name(path):
        return read_level2(path)
    if name.endswith(".nc"):
        return read_qc(path, **qc_kwargs)
    if is_avaps_d_name(path):
        return read_avaps_d(path, **d_kwargs)
    # unknown name: sniff the content
    try:
        with open(path, "rb") as fh:
            head = fh.read(16)
    except OSError as exc:
        raise SondeFileError(path, f"cannot open ({exc})", "not_found") from None
    if head.startswith(b"AVAPS-"):
        return read_avaps_d(path, **d_kwargs)
    if head.startswith(b"CDF") or head.startswith(b"\x89HDF") or not head:
        return read_qc(path, **qc_kwargs)
    raise SondeFileError(path, f"unknown file kind: starts with {head[:12]!r}, neither netCDF "
                         "nor AVAPS D text", "unknown_kind")


def sonde_type_key(ds: xr.Dataset) -> tuple:
    """What must agree within a batch: ASPEN's fall-model settings (mass, chute area, CD) when
    known; otherwise the family letter of the D-file sonde revision ('A' for A1/A2 RD41s, 'N' for
    the N1 sondes that ASPEN processed with its mini-sonde setting)."""
    a = ds.attrs
    m, area, cd = (float(a.get(k, np.nan)) for k in ("mass_kg", "chute_area_m2", "drag_coef"))
    if np.isfinite(m) and np.isfinite(area):
        return ("params", round(m, 4), round(area, 5), round(cd, 3) if np.isfinite(cd) else None)
    return ("rev", str(a.get("sonde_rev", ""))[:1])


def _describe(key: tuple) -> str:
    if key[0] == "params":
        cd = "?" if key[3] is None else f"{key[3]:g}"
        return (f"{key[1] * 1000:.0f} g / {key[2] * 1e4:.0f} cm^2 / CD {cd} "
                f"({classify_sonde_type(key[1], key[2])})")
    return f"sonde revision family '{key[1]}' (no fall-model settings in a D file)"


def read_batch(
    source,
    *,
    kind: str = "qc",
    mixed: str = "reject",
    reference_type: dict | None = None,
    qc_kwargs: dict | None = None,
    d_kwargs: dict | None = None,
) -> BatchResult:
    """Read a folder, a glob pattern, a path or a list of them.

    A folder gives its QC files (``kind='qc'``), D files (``'avaps_d'``) or both. Files that
    fail are listed in ``.rejected`` with their reason. ``mixed='reject'`` (default) also
    rejects sondes whose type (:func:`sonde_type_key`: mass, chute area, CD) differs from the
    batch's most common one within each file kind, or from ``reference_type`` (dict with
    ``mass_kg``, ``chute_area_m2``, ``drag_coef``); ``mixed='keep'`` keeps them. Sondes that
    share a sonde id get an attribute ``shares_sonde_id_with``.
    """
    if mixed not in ("reject", "keep"):
        raise ValueError(f"mixed must be 'reject' or 'keep', not {mixed!r}")
    if (d_kwargs or {}).get("sonde_params"):  # a bad setting is said once, not per file
        check_sonde_params(dict(d_kwargs["sonde_params"]), "sonde_params")
    result = BatchResult()
    try:
        paths = _expand(source, kind)
    except SondeFileError as err:  # an empty folder: said, not silent
        result.reject(err)
        paths = []
    _read_all(result, paths, qc_kwargs or {}, d_kwargs or {})
    if mixed == "reject" and result.sondes:
        _reject_without_params(result)
    if mixed == "reject" and result.sondes:
        _reject_mixed_types(result, reference_type)
    _mark_shared_ids(result.sondes)
    return result


def _read_all(result: BatchResult, paths: list[Path], qc_kwargs: dict, d_kwargs: dict) -> None:
    """Each file read into ``result.sondes`` or its reason into ``result.rejected``: a bad file,
    or a bug in a reader, must not stop a batch of a thousand."""
    for path in paths:
        try:
            result.sondes.append(_read_one(path, qc_kwargs, d_kwargs))
        except SondeFileError as err:
            result.reject(err)
        except Exception as exc:  # a reader bug must not stop the batch either
            result.reject(SondeFileError(path, f"unexpected {type(exc).__name__}: {exc}",
                                         "corrupt"))


def _reject_without_params(result: BatchResult) -> None:
    """QC files without ASPEN's fall-model settings rejected: such a file is not of another
    type, it lacks the settings that a type comparison needs (D files never have them and are
    compared by their sonde revision instead)."""
    no_params = [ds for ds in result.sondes if ds.attrs.get("file_kind") == "aspen_qc"
                 and sonde_type_key(ds)[0] != "params"]
    for ds in no_params:
        a = ds.attrs
        result.reject(SondeFileError(
            a.get("source_file", "?"), "no fall-model settings in the file: "
            f"DropSondeMass -> mass_kg={a.get('mass_kg')}, ChuteArea -> "
            f"chute_area_m2={a.get('chute_area_m2')} (needed to compare sonde types; "
            "pass mixed='keep' to read it anyway)", "no_sonde_params"))
    result.sondes = [ds for ds in result.sondes if all(ds is not x for x in no_params)]


def _reject_mixed_types(result: BatchResult, reference_type: dict | None) -> None:
    """Within each file kind, the sondes whose type differs from the reference (or the kind's
    most common type) rejected, naming both types; one fit must not mix fall models. The kept
    sondes stay in the order they were read."""
    keep = []
    by_kind: dict[str, list[xr.Dataset]] = {}
    for ds in result.sondes:
        by_kind.setdefault(ds.attrs.get("file_kind", ""), []).append(ds)
    for group in by_kind.values():
        keys = [sonde_type_key(ds) for ds in group]
        if reference_type is not None:
            ref = sonde_type_key(xr.Dataset(attrs=dict(reference_type)))
            n_ref = sum(k == ref for k in keys)
        else:
            ref, n_ref = Counter(keys).most_common(1)[0]
        for ds, key in zip(group, keys):
            if key == ref:
                keep.append(ds)
                continue
            src = "the reference type" if reference_type is not None else "the batch's"
            result.reject(SondeFileError(
                ds.attrs.get("source_file", "?"),
                f"mixed sonde types in one batch: {_describe(key)} differs from {src} "
                f"{_describe(ref)} ({n_ref} of {len(group)} sondes); pass mixed='keep' "
                "to keep it", "mixed_sonde_type"))
    order = {id(ds): i for i, ds in enumerate(result.sondes)}
    result.sondes = sorted(keep, key=lambda ds: order[id(ds)])


def _mark_shared_ids(sondes: list[xr.Dataset]) -> None:
    """``shares_sonde_id_with`` (the other files' names) on sondes of one file kind that share
    a sonde id: a reused id or a file read twice, which a per-sonde fit must know about."""
    ids: dict[tuple, list[str]] = {}
    for ds in sondes:
        key = (ds.attrs.get("file_kind", ""), str(ds.attrs.get("sonde_id", "")))
        ids.setdefault(key, []).append(Path(str(ds.attrs.get("source_file", ""))).name)
    for ds in sondes:
        key = (ds.attrs.get("file_kind", ""), str(ds.attrs.get("sonde_id", "")))
        me = Path(str(ds.attrs.get("source_file", ""))).name
        others = [n for n in ids.get(key, []) if n != me]
        if key[1] and others:
            ds.attrs["shares_sonde_id_with"] = ",".join(others)


def apply_sonde_params(datasets, sonde_params: dict) -> None:
    """Give the datasets without fall-model settings (AVAPS D files carry none) the
    configured `sonde_params` (`mass_kg`, `chute_area_m2`, `drag_coef`) and the sonde type
    they imply; files with their own settings keep them. A setting no real sonde has (0,
    negative, inf, 1e9, not a number; see `SONDE_PARAM_RANGES`) raises a ValueError naming it,
    the value and the range."""
    sonde_params = check_sonde_params(dict(sonde_params), "sonde_params")
    for ds in datasets:
        if not all(float(ds.attrs.get(k, np.nan)) > 0 for k in sonde_params):
            ds.attrs.update({k: float(v) for k, v in sonde_params.items()})
            ds.attrs["sonde_params_source"] = "sonde_params setting"
            ds.attrs["sonde_type"] = classify_sonde_type(float(sonde_params["mass_kg"]),
                                                         float(sonde_params["chute_area_m2"]))
