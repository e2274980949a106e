"""The world a config asks for, built and checked before any work: the air, the drag law,
the wind (analytic, gridded, gusts or a measured sounding) and a measured release.

Functions take a `validate.Checker` and record each bad setting there (named with its value)
instead of raising, so `simconfig.build_simulation` reports them all at once.
"""
from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from . import air as air_mod
from . import atmosphere as atm
from . import constants as C
from . import fall
from . import wind as wind_mod
from .defaults import default
from .validate import Checker, lookup

__all__ = ["DRAG_LAWS", "DRAG_LAW_VIEWS", "SUTHERLAND_MU_15C", "density_at", "viscosity_at",
           "read_sounding", "measured_release", "build_air", "read_drag_law", "build_wind",
           "gust_settings", "gust_field", "tree_cast"]

DRAG_LAWS = ("paper", "aspen", "fitted")
#: air.mu of a constant air the config leaves out: Sutherland's mu at 15 C, 1.78930e-5 Pa s
#: (configs/air/constant.yaml writes it rounded, 1.789e-5; only a drag law with a Reynolds
#: term sees the difference, so a partial config keeps the unrounded value it always had)
SUTHERLAND_MU_15C = float(atm.sutherland_mu(288.15))


def density_at(air, z):
    """rho of any air at NumPy heights z (outside jit, for checks and metadata)."""
    return np.asarray(air.density(jnp.asarray(z)) + 0.0 * jnp.asarray(z))


def viscosity_at(air, z):
    """mu of any air at NumPy heights z (outside jit)."""
    return np.asarray(air.viscosity(jnp.asarray(z)) + 0.0 * jnp.asarray(z))


def read_sounding(ck: Checker, key: str, path):
    """The measured file of `air.file` / `wind.file`, through the readers, or None (error
    recorded, naming the setting)."""
    from . import io

    if path in (None, "", "???"):
        ck.errors.append(f"{key} = {path!r}: give the measured sonde file (ASPEN QC or AVAPS D)")
        return None
    try:
        return _read_one_file(path)
    except (io.SondeFileError, ValueError, IndexError) as err:
        ck.errors.append(f"{key} = {path}: {getattr(err, 'reason', err)}")
        return None


def _read_one_file(path):
    from . import io

    res = io.read_batch(str(path), mixed="keep")
    if res.errors:
        raise res.errors[0]
    if not res.sondes:
        raise ValueError("no sonde file found there")
    return res.sondes[0]


def measured_release(ck: Checker):
    """The free fall of `wind.file` (`sounding.measured_fall`): where and how fast the
    measured sonde starts, and how long it falls."""
    from .sounding import SoundingError, measured_fall

    ds = read_sounding(ck, "wind.file", lookup(ck.cfg, "wind.file"))
    if ds is None:
        return None
    try:
        return measured_fall(ds)
    except SoundingError as err:
        ck.errors.append(f"wind.file = {lookup(ck.cfg, 'wind.file')}: {err.reason}")
        return None


def build_air(ck: Checker, kind: str, dtype):
    """`air.kind`: 'constant' (air.rho, air.mu), 'isa', or 'sounding' (air.file, air.humidity,
    air.dz)."""
    f = lambda x: jnp.asarray(x, dtype=dtype)  # noqa: E731
    if kind == "constant":
        rho = ck.number("air.rho", default(ck.cfg, "air.rho"))
        mu = ck.number("air.mu", SUTHERLAND_MU_15C)
        return air_mod.ConstantAir(rho=f(rho), mu=f(mu))
    if kind == "isa":
        return air_mod.StandardAir()
    if kind == "sounding":
        from .sounding import FallSettings, profile_air

        hum = ck.choice("air.humidity", ("dry", "moist"), default(ck.cfg, "air.humidity"))
        dz = ck.number("air.dz", default(ck.cfg, "air.dz"))
        ds = read_sounding(ck, "air.file", lookup(ck.cfg, "air.file"))
        if ds is None or hum not in ("dry", "moist") or not dz > 0:
            return air_mod.ConstantAir(rho=f(C.RHO_TUNNEL), mu=f(1.8e-5))
        try:
            return profile_air(ds, FallSettings(dz=dz, humidity=hum), dtype=dtype)
        except ValueError as err:
            ck.errors.append(f"air.file = {lookup(ck.cfg, 'air.file')}: {err}")
    return air_mod.ConstantAir(rho=f(C.RHO_TUNNEL), mu=f(1.8e-5))


#: How an app reads a fitted drag_law.yaml (`read_drag_law`'s `view`): "one", one law (a
#: simulation flies one sonde type); "file", the whole file (each sonde its own type's law);
#: "file_or_type", the whole file unless `drag_law.sonde_type` picks one law.
DRAG_LAW_VIEWS = ("one", "file", "file_or_type")


def read_drag_law(ck: Checker, *, view: str = "one", dtype=None, required: bool = False,
                  reynolds: bool | None = None, check_range: bool = False):
    """The `drag_law` group, read the one way every app shares; what an app legitimately
    reads differently is an argument.

    - `drag_law.kind` absent: None (the paper's law), or, with `required`, an error.
    - 'paper' / 'aspen': `fall.DragLaw.make(cd_scale, beta, re_ref, reynolds, dtype)` (a
      constant CD by default: beta = 0). `reynolds=True` evaluates the Re factor even at
      beta = 0 (the retrieval's law, whose gradient in beta its uncertainty needs);
      `check_range` also refuses values outside `fall.law_setting_errors`' plausible ranges.
    - 'fitted': `fall.DragLawFile.read(drag_law.file)`, seen as `view` (`DRAG_LAW_VIEWS`):
      "one" is the law of `drag_law.sonde_type`, else of `sonde.preset` when the file has a
      law for it, else the file's default.
    """
    kind = lookup(ck.cfg, "drag_law.kind")
    if kind is None and not required:
        return None
    kind = ck.choice("drag_law.kind", DRAG_LAWS)
    if kind in ("paper", "aspen"):
        numbers = (ck.number("drag_law.cd_scale", 1.0),
                   ck.number("drag_law.beta", 0.0, positive=False),
                   ck.number("drag_law.re_ref", fall.RE_REF))
        if check_range:
            ck.errors += fall.law_setting_errors(*numbers)
        return fall.DragLaw.make(*numbers, reynolds=reynolds, dtype=dtype)
    if kind != "fitted":
        return None
    path = lookup(ck.cfg, "drag_law.file")
    if path in (None, "", "???"):
        ck.errors.append(f"drag_law.file = {path}: drag_law=fitted needs a drag_law.yaml "
                         "(dropjax-loop writes one in its run folder; dropjax-calibrate "
                         "target=drag_law in its own)")
        return None
    try:
        laws = fall.DragLawFile.read(path)
        sonde_type = lookup(ck.cfg, "drag_law.sonde_type")
        if view == "file" or (view == "file_or_type" and sonde_type is None):
            return laws
        if view == "file_or_type":
            return laws.law(str(sonde_type))
        if sonde_type is None and lookup(ck.cfg, "sonde.preset") in laws.laws:
            sonde_type = lookup(ck.cfg, "sonde.preset")
        return laws.law(sonde_type, dtype=dtype)
    except fall.DragLawError as err:
        ck.errors.append(str(err))
    return None


def build_wind(ck: Checker, kind: str, gridded, arr):
    """`wind.kind`'s wind and its time range: an analytic profile (loglaw, uniform, shear;
    their numbers by default `configs/wind/<kind>.yaml`'s), a measured sounding, or the
    gridded field (a generated field or gusts)."""
    inf = (-math.inf, math.inf)
    d = lambda key: default(ck.cfg, key)  # noqa: E731
    if kind == "loglaw":
        return wind_mod.LogLawWind(ustar=arr(ck.number("wind.ustar", d("wind.ustar"))),
                                   z0=arr(ck.number("wind.z0", d("wind.z0")))), inf
    if kind == "uniform":
        uvw = [ck.number(f"wind.{c}", d(f"wind.{c}"), positive=False) for c in "uvw"]
        return wind_mod.UniformWind(uvw=arr(uvw)), inf
    if kind == "shear":
        return wind_mod.LinearShearWind(
            u0=arr(ck.number("wind.u0", d("wind.u0"), positive=False)),
            shear=arr(ck.number("wind.shear", d("wind.shear"), positive=False))), inf
    if kind == "sounding":
        from .sounding import FallSettings, profile_wind

        ds = read_sounding(ck, "wind.file", lookup(ck.cfg, "wind.file"))
        w = ck.choice("wind.w", ("none", "aspen"), d("wind.w"))
        if ds is None or w not in ("none", "aspen"):
            return None, inf
        wz = lookup(ck.cfg, "wind.dz", d("wind.dz"))
        return profile_wind(ds, FallSettings(dz=float(wz)), w=w, dtype=arr(0.0).dtype), inf
    if kind in ("gridded", "gusts"):
        if gridded is None:
            ck.errors.append("wind.kind = 'gridded': no wind field was given")
            return None, inf
        g = tree_cast(gridded, arr)
        return g, g.time_range
    return None, inf


def gust_settings(ck: Checker) -> dict:
    """The settings of `wind.kind = gusts` (`wind.gust_wind`'s), checked with the others."""
    out = {k: ck.number(f"wind.{k}", d, allow_zero=True) for k, d in
           (("ustar", 1.7), ("z0", 0.03), ("sigma_u", 3.0), ("sigma_v", 2.0), ("sigma_w", 1.5))}
    out["seed"] = ck.number("wind.seed", 0, allow_zero=True)
    return out


def gust_field(ck: Checker, settings: dict, duration: float, z_rel: float, dtype):
    """`wind.gust_wind` from t = 0 to the last release plus the fall (+10 s), up to the
    release height (whole 5 m levels)."""
    t_last = lookup(ck.cfg, "ensemble.t_last")
    t_hi = (ck.number("ensemble.t_last", positive=False) if t_last is not None else
            ck.number("ensemble.t_first", default(ck.cfg, "ensemble.t_first"), positive=False)
            + 3600.0) + duration
    if not math.isfinite(t_hi):
        return None  # the error is recorded
    kw = {k: v for k, v in settings.items() if k != "seed"}
    return wind_mod.gust_wind(t_end=math.ceil(t_hi + 10.0), z_top=5.0 * math.ceil(z_rel / 5.0),
                              seed=int(settings["seed"]), dtype=jnp.dtype(dtype), **kw)


def tree_cast(tree, arr):
    """Cast every leaf of a pytree with `arr` (dtype conversion)."""
    return jax.tree_util.tree_map(arr, tree)
