"""The simulation's config groups as typed, validated settings (the `FieldConfig` pattern).

One small frozen value per group of `configs/simulate.yaml` (`sonde`, `integrator`,
`ensemble`, `release`, `inertia`, `aero`, `air`, `wind`, `drag_law`, `model`), each read by
`read(ck)` from a `validate.Checker`: every bad setting is recorded there, named with its
value, so `simconfig.build_simulation` reports all of them at once. After `read` the raw
config is not needed again: the builders take these values, not the dict. A setting the
config leaves out takes the YAML's value (`dropjax.defaults`: what dropjax-simulate would
compose), so the defaults are written once.

A value read from a setting with an error is NaN or the bad value itself; `build_simulation`
calls `Checker.fail_if_any` before any of them is used to build something.

**Where do I add a config group?** A `configs/<group>/` folder with its YAML options (the
defaults live there, and the group in `configs/simulate.yaml`'s defaults list), a frozen
dataclass here with `read(ck)` naming each bad setting in `ck` (defaults through `_yaml`),
and one line in `SimSettings.read`.
"""
from __future__ import annotations

import dataclasses
import math

from . import aero as aero_mod
from . import air as air_mod
from . import constants as C
from . import models, sanity
from .defaults import default
from .validate import Checker, lookup

__all__ = ["Aero", "Ensemble", "Inertia", "Integrator", "PRECISIONS", "Release", "SimSettings",
           "Sonde", "WIND_KINDS"]

WIND_KINDS = ("loglaw", "uniform", "shear", "gridded", "sounding", "gusts")
PRECISIONS = ("float32", "float64")


def _yaml(ck: Checker, key: str):
    """The default of `key` for this config: the YAML's (`dropjax.defaults`), never a second
    copy in Python."""
    return default(ck.cfg, key)


@dataclasses.dataclass(frozen=True)
class Sonde:
    """`sonde`: mass (kg), drag reference area (m2), torque arm, body diameter and height (m),
    the preset's name (which law of a fitted `drag_law.yaml` it flies)."""

    mass: float
    area: float
    half_length: float
    diameter: float
    height: float
    preset: str | None = None

    @classmethod
    def read(cls, ck: Checker) -> Sonde:
        return cls(mass=ck.number("sonde.mass", _yaml(ck, "sonde.mass")),
                   area=ck.number("sonde.area", _yaml(ck, "sonde.area")),
                   half_length=ck.number("sonde.half_length", _yaml(ck, "sonde.half_length")),
                   diameter=ck.number("sonde.diameter", _yaml(ck, "sonde.diameter")),
                   height=ck.number("sonde.height", _yaml(ck, "sonde.height")),
                   preset=lookup(ck.cfg, "sonde.preset"))

    def check_ranges(self, ck: Checker) -> None:
        """Mass and area within those of real sondes (`sanity`)."""
        for key, x, (lo, hi), u in (("sonde.mass", self.mass, sanity.SONDE_MASS_RANGE, "kg"),
                                    ("sonde.area", self.area, sanity.SONDE_AREA_RANGE, "m2")):
            if x > 0 and (err := sanity.out_of_range(key, x, lo, hi, u, " (real sondes: mini "
                                                      "0.158 kg, 0.04 m2; RD41 0.32 kg, 0.09 m2)")):
                ck.errors.append(err)


@dataclasses.dataclass(frozen=True)
class Integrator:
    """`integrator`: the RK4 step, the saved-sample spacing (s) and the precision."""

    precision: str
    dt: float
    save_dt: float

    @classmethod
    def read(cls, ck: Checker) -> Integrator:
        precision = ck.choice("integrator.precision", PRECISIONS, _yaml(ck, "integrator.precision"))
        return cls(precision=precision, dt=ck.number("integrator.dt", _yaml(ck, "integrator.dt")),
                   save_dt=ck.number("integrator.save_dt", _yaml(ck, "integrator.save_dt")))

    @property
    def dtype(self) -> str | None:
        """The precision where it is a valid one, else None (builders then use the default)."""
        return self.precision if self.precision in PRECISIONS else None

    def n_inner(self, ck: Checker) -> int:
        """RK4 steps per saved sample; save_dt must be a whole multiple of dt."""
        ratio = self.save_dt / self.dt
        n_inner = int(round(ratio))
        if abs(ratio - n_inner) > 1e-9 * max(1.0, ratio) or n_inner < 1:
            ck.errors.append(f"integrator.save_dt = {self.save_dt} is not a whole multiple of "
                             f"integrator.dt = {self.dt}")
        return n_inner

    def n_save(self, duration: float) -> int:
        return int(math.floor(duration / self.save_dt)) + 1


@dataclasses.dataclass(frozen=True)
class Ensemble:
    """`ensemble`: the number of drops and the integration length (s); the release times'
    span (`t_first`, `t_last`, None: from the wind's time range) is read with the wind."""

    n_drops: float
    duration: float

    @classmethod
    def read(cls, ck: Checker) -> Ensemble:
        n_drops = ck.number("ensemble.n_drops", _yaml(ck, "ensemble.n_drops"))
        raw = lookup(ck.cfg, "ensemble.n_drops")
        if isinstance(raw, bool):  # float(True) is 1: not a count
            ck.errors.append(f"ensemble.n_drops = {raw!r}: must be a whole number of drops, "
                             "not true/false")
        elif n_drops == n_drops and n_drops != int(n_drops):
            ck.errors.append(f"ensemble.n_drops = {n_drops!r}: must be a whole number")
        return cls(n_drops=n_drops,
                   duration=ck.number("ensemble.duration", _yaml(ck, "ensemble.duration")))

    def release_span(self, ck: Checker, t_range: tuple[float, float]) -> tuple[float, float]:
        """(t_first, t_last) of the releases: by default the wind's time range less the
        duration (an unbounded wind: t_first = 0 and an hour of releases)."""
        t_first = ck.number("ensemble.t_first", t_range[0] if math.isfinite(t_range[0]) else 0.0,
                            positive=False)
        default_last = (t_range[1] - self.duration if math.isfinite(t_range[1])
                        else t_first + 3600.0)
        if lookup(ck.cfg, "ensemble.t_last") is None:
            return t_first, default_last
        return t_first, ck.number("ensemble.t_last", positive=False)


@dataclasses.dataclass(frozen=True)
class Release:
    """`release`: height (m), initial tilt and its spread over the drops (degrees), and the
    vertical speed relative to the air (None: the still-air fall speed)."""

    z: float
    alpha0_deg: float
    spread_deg: float
    vz_offset: float | None

    @classmethod
    def read(cls, ck: Checker) -> Release:
        z = ck.number("release.z", _yaml(ck, "release.z"))
        alpha0 = ck.number("release.alpha0_deg", _yaml(ck, "release.alpha0_deg"), positive=False)
        spread = ck.number("release.alpha0_spread_deg", 0.0, allow_zero=True)  # not in the YAML
        return cls(z=z, alpha0_deg=alpha0, spread_deg=spread,
                   vz_offset=lookup(ck.cfg, "release.vz_offset"))

    def checked_vz_offset(self, ck: Checker) -> float:
        """The configured release speed, a number within a fall speed."""
        vz = ck.number("release.vz_offset", positive=False)
        if err := sanity.out_of_range("release.vz_offset", vz, -sanity.RELEASE_SPEED_MAX,
                                      sanity.RELEASE_SPEED_MAX, "m/s", " (a fall speed; null "
                                      "releases the sonde at its terminal speed)"):
            ck.errors.append(err)
        return vz

    def alpha0(self, n: int):
        """The initial tilt (rad): one number, or one per drop evenly over alpha0 +- spread."""
        import numpy as np

        if not self.spread_deg:
            return math.radians(self.alpha0_deg)
        lo, hi = self.alpha0_deg - self.spread_deg, self.alpha0_deg + self.spread_deg
        return np.radians(np.linspace(lo, hi, n) if n > 1 else [self.alpha0_deg])


@dataclasses.dataclass(frozen=True)
class Inertia:
    """`inertia`: a case of `constants.INERTIA_CASES` (recomputed for the sonde's mass and
    body) or a value in kg m2 (`case` is then 'custom')."""

    case: str
    value: float

    @classmethod
    def read(cls, ck: Checker, sonde: Sonde) -> Inertia:
        case = lookup(ck.cfg, "inertia.case", _yaml(ck, "inertia.case"))
        if lookup(ck.cfg, "inertia.value") is not None:
            return cls(case="custom", value=ck.number("inertia.value"))
        if case in C.INERTIA_CASES:
            value = (C.inertia(case, sonde.mass, sonde.diameter, sonde.height)
                     if sonde.mass > 0 else math.nan)
            return cls(case=case, value=value)
        ck.errors.append(f"inertia.case = {case!r}: unknown; choose one of "
                         f"{list(C.INERTIA_CASES)} or set inertia.value")
        return cls(case=case, value=math.nan)


@dataclasses.dataclass(frozen=True)
class Aero:
    """`aero`: the coefficient table (a flow, or a CSV, or a member of the table ensemble,
    -1: none) and its interpolation."""

    interp: str
    flow: str
    table: str | None
    member: int

    @classmethod
    def read(cls, ck: Checker) -> Aero:
        interp = ck.choice("aero.interp", aero_mod.INTERPOLATIONS, _yaml(ck, "aero.interp"))
        flow = ck.choice("aero.flow", aero_mod.FLOWS, _yaml(ck, "aero.flow"))
        member = lookup(ck.cfg, "aero.table_ensemble")
        if member is not None and (isinstance(member, bool) or not isinstance(member, int)):
            ck.errors.append(f"aero.table_ensemble = {member!r}: must be a whole number (a "
                             "member of dropjax.aero_ensemble.table_ensemble) or null")
            member = None
        return cls(interp=interp, flow=flow, table=lookup(ck.cfg, "aero.table"),
                   member=-1 if member is None else member)

    def load(self, ck: Checker, dtype):
        """The coefficient table, or None (error recorded)."""
        try:
            if self.flow in aero_mod.FLOWS or self.table:
                return aero_mod.load_table(self.flow if self.flow in aero_mod.FLOWS else "smooth",
                                           path=self.table,
                                           ensemble=None if self.member < 0 else self.member,
                                           dtype=dtype)
        except ValueError as err:
            ck.errors.append(f"aero.table: {err}")
        return None


@dataclasses.dataclass(frozen=True)
class SimSettings:
    """Every group's settings, read in one pass (errors recorded in the checker)."""

    model: object
    integrator: Integrator
    sonde: Sonde
    air_kind: str
    g: float
    cd: float
    ensemble: Ensemble
    release: Release
    aero: Aero
    wind_kind: str
    inertia: Inertia

    @classmethod
    def read(cls, ck: Checker) -> SimSettings:
        name = ck.choice("model.name", models.MODELS)
        integrator = Integrator.read(ck)
        sonde = Sonde.read(ck)
        air_kind = ck.choice("air.kind", air_mod.AIR_KINDS, "constant")
        g, cd = ck.number("air.g", _yaml(ck, "air.g")), ck.number("model.cd", _yaml(ck, "model.cd"))
        ensemble, release, aero = Ensemble.read(ck), Release.read(ck), Aero.read(ck)
        wind_kind = ck.choice("wind.kind", WIND_KINDS, "loglaw")
        inertia = Inertia.read(ck, sonde)
        sonde.check_ranges(ck)
        model = models.get_model(name) if name in models.MODELS else None
        return cls(model=model, integrator=integrator, sonde=sonde, air_kind=air_kind, g=g,
                   cd=cd, ensemble=ensemble, release=release, aero=aero, wind_kind=wind_kind,
                   inertia=inertia)
