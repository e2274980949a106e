"""The fall law of a dropsonde: one home for every formula of a sonde falling at its drag speed.

Pure functions of array inputs, like `dropjax.atmosphere`: NumPy in -> NumPy out, JAX arrays (or
tracers) in -> JAX out, so they serve the measured-data side (NumPy, the loop, the synthetic
generators) and the simulator (JAX, inside `jit`, `vmap` and `grad`) alike. SI units.

- `mass_ratio(mass, cd, area)`: K = m / (CD A), kg m^-2, the one number a point object's fall
  speed depends on.
- `terminal_speed(mass, rho, area, cd, g, az)`: V = sqrt(2 m (g + z'') / (rho A CD)), the
  still-air terminal speed for z'' = 0 (Hock & Franklin 1999; Li & Miller 2013 Eq. 19 with z'').
  `terminal_speed_k(k, rho, g, az)`: the same from K, sqrt(2 K (g + z'') / rho) (K = 1 gives
  the factor by which the fall speed grows with sqrt(K)).
- `cd_from_fall_speed(v, mass, rho, area, g)`: the CD that gives fall speed v (the inverse).
- `chute_diameter(area)`, `reynolds_number(rho, speed, length, mu)`: Re = rho V d / mu with the
  equivalent diameter d = sqrt(4 A / pi) of the drag reference area.
- `DragLaw`: the drag law with the effects the measured falls showed,
  CD_eff = CD x cd_scale x (Re / re_ref)^beta (`cd_scale`, `beta`, `re_ref` array leaves; the
  defaults 1 and 0 are the paper's constant CD exactly). `fall_speed` solves V for it in
  closed form: V^(2 + beta) = (2 g_eff K / (rho cd_scale)) (rho d / (mu re_ref))^(-beta);
  `fall_speed_from_log_k` is the same law in log space, for fits of log-scales (the loop).
- `DragLawFile`: the drag law as written to / read from `drag_law.yaml` (one law per sonde
  type, with the parameters' covariance), which the simulator, the replay and the calibration
  load (`drag_law=fitted drag_law.file=PATH`).

The sonde presets (the paper's sonde, RD41, mini, NOAA-HRD) are one table, `constants.SONDES`.
"""
from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import jax
import numpy as np

from .atmosphere import _xp, sutherland_mu
from .constants import G

__all__ = [
    "RE_REF",
    "DragLaw",
    "DragLawError",
    "DragLawFile",
    "cd_from_fall_speed",
    "chute_diameter",
    "effective_gravity",
    "fall_speed",
    "fall_speed_from_log_k",
    "mass_ratio",
    "reynolds_number",
    "sutherland_mu",
    "terminal_speed",
    "terminal_speed_k",
]

#: Reference Reynolds number of the CD(Re) law: about a RD41's Re near the surface (2.2e5).
RE_REF = 2.0e5


def mass_ratio(mass, cd, area):
    """K = m / (CD A) (kg m^-2)."""
    return mass / (cd * area)


def terminal_speed(mass, rho, area, cd, g=G, az=0.0):
    """Fall speed of a point object in equilibrium with drag, sqrt(2 m (g + z'') / (rho A CD))
    (m/s, positive). With z'' = 0 (default) the still-air terminal speed. Clipped at 0 where
    z'' < -g. Python floats give a NumPy float."""
    xp = _xp(mass, rho, area, cd, g, az)
    return xp.sqrt(xp.maximum(2.0 * mass * (g + az) / (rho * area * cd), 0.0))


def terminal_speed_k(k, rho, g=G, az=0.0):
    """`terminal_speed` from the mass ratio K = m / (CD A): sqrt(2 K (g + z'') / rho) (m/s),
    clipped at 0 where z'' < -g. V is linear in sqrt(K); `k=1` gives the slope."""
    xp = _xp(k, rho, g, az)
    return xp.sqrt(xp.maximum(2.0 * k * (g + az) / rho, 0.0))


def cd_from_fall_speed(v, mass, rho, area, g=G):
    """The drag coefficient at which a point object falls at speed v: 2 m g / (rho A v^2)."""
    return 2.0 * mass * g / (rho * area * v * v)


def chute_diameter(area):
    """Equivalent diameter sqrt(4 A / pi) of the drag reference area (m): the Reynolds length."""
    xp = _xp(area)
    return xp.sqrt(4.0 * area / math.pi)


def reynolds_number(rho, speed, length, mu):
    """Re = rho V d / mu."""
    return rho * speed * length / mu


def effective_gravity(g, az, floor_fraction: float = 0.05):
    """g + z'' (the z'' term of Eq. 19), floored at `floor_fraction` g so that the fall speed
    stays real where a sonde accelerates upward faster than g (GPS spikes)."""
    xp = _xp(g, az)
    return xp.maximum(g + az, floor_fraction * g)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class DragLaw:
    """CD_eff = CD x cd_scale x (Re / re_ref)^beta.

    - `cd_scale`: factor on the drag coefficient (the loop's `drag_scale` c on m/(CD A) is
      1 / cd_scale); `beta`: the Reynolds-number exponent (CD grows with Re for beta > 0);
      `re_ref`: the reference Reynolds number. Array leaves: a new value never recompiles and
      gradients flow.
    - `reynolds` (static): whether the Re factor is evaluated at all. False is the paper's law
      (CD x cd_scale, no viscosity needed) and skips the work; `beta` is then ignored.

    `DragLaw.paper()` (1, 0) reproduces a constant CD exactly (x 1.0 is exact in IEEE).
    """

    cd_scale: jax.Array
    beta: jax.Array
    re_ref: jax.Array
    reynolds: bool = dataclasses.field(default=False, metadata=dict(static=True))

    @classmethod
    def paper(cls, dtype=None) -> DragLaw:
        """The constant-CD law of the paper and of ASPEN (scale 1, no Re effect)."""
        return cls.make(1.0, 0.0, RE_REF, reynolds=False, dtype=dtype)

    @classmethod
    def make(cls, cd_scale=1.0, beta=0.0, re_ref=RE_REF, reynolds: bool | None = None,
             dtype=None) -> DragLaw:
        """A law from plain numbers (JAX arrays of `dtype`); `reynolds` defaults to beta != 0."""
        import jax.numpy as jnp

        if reynolds is None:
            reynolds = bool(np.any(np.asarray(beta) != 0.0))
        f = lambda x: jnp.asarray(x, dtype=dtype)
        return cls(cd_scale=f(cd_scale), beta=f(beta), re_ref=f(re_ref), reynolds=reynolds)

    def cd(self, cd, re=None):
        """Effective CD for the table/constant value `cd` at Reynolds number `re`."""
        out = cd * self.cd_scale
        if self.reynolds:
            xp = _xp(out, re)
            out = out * xp.power(xp.maximum(re / self.re_ref, 1e-12), self.beta)
        return out

    def as_dict(self) -> dict:
        return {"cd_scale": float(self.cd_scale), "beta": float(self.beta),
                "re_ref": float(self.re_ref), "reynolds": bool(self.reynolds)}


def fall_speed(mass, rho, area, cd, mu=None, law: DragLaw | None = None, g=G, az=0.0):
    """Equilibrium fall speed (m/s, positive) under `law`: V solves
    m (g + z'') = 1/2 rho A CD_eff(Re(V)) V^2, in closed form
    V^(2 + beta) = (2 g_eff K / (rho cd_scale)) (rho d / (mu re_ref))^(-beta), K = m / (CD A),
    d = sqrt(4 A / pi). Without a law (or a law without the Re factor) it is `terminal_speed`
    with CD x cd_scale. `mu` (Pa s) is needed only with the Re factor."""
    if law is None:
        return terminal_speed(mass, rho, area, cd, g, az)
    if not law.reynolds:
        return terminal_speed(mass, rho, area, cd * law.cd_scale, g, az)
    if mu is None:
        raise ValueError("fall_speed: a drag law with a Reynolds-number factor needs mu")
    xp = _xp(mass, rho, area, cd, mu, law.beta, g, az)
    geff = xp.maximum(g + az, 0.0)
    v0sq = 2.0 * geff * mass_ratio(mass, cd * law.cd_scale, area) / rho
    x = rho * chute_diameter(area) / (mu * law.re_ref)
    b = law.beta
    return xp.power(v0sq, 1.0 / (2.0 + b)) * xp.power(x, -b / (2.0 + b))


def fall_speed_from_log_k(log_k, rho, g=G, *, log_scale=0.0, area=None, mu=None, beta=None,
                          re_ref=RE_REF):
    """`fall_speed` in log space, for fits in log K (the measured-falls loop): with
    log K = `log_k` + `log_scale` (K = m / (CD A) / cd_scale; `log_scale` = -log cd_scale is
    added last, so a fitted log-scale enters as a plain sum),
    log V = (log(2 g / rho) + log K - beta log(rho d / (mu re_ref))) / (2 + beta),
    d = chute_diameter(area). `beta=None`: no Re factor, V = sqrt(2 g K / rho) (`area`, `mu`
    unused). `g` is the gravity term as is (pass `effective_gravity(g, az)` for z'')."""
    xp = _xp(log_k, rho, g, log_scale, mu, beta)
    log_v0sq = xp.log(2.0 * g / rho) + log_k + log_scale
    if beta is None:
        return xp.exp(0.5 * log_v0sq)
    log_x = xp.log(rho * chute_diameter(area) / (mu * re_ref))
    return xp.exp((log_v0sq - beta * log_x) / (2.0 + beta))


# ------------------------------------------------------------------ the drag_law.yaml file

class DragLawError(ValueError):
    """A drag-law file that cannot be used (names the file, the field and the value)."""


@dataclasses.dataclass(frozen=True)
class DragLawFile:
    """A drag law per sonde type, as `dropjax-loop` writes it (`drag_law.yaml`).

    - `laws`: sonde type ('RD41', 'mini', ..., or 'default') -> dict with `cd_scale`, `beta`,
      and optionally `cov` (2 x 2 covariance of (cd_scale, beta)) and `n_sondes`.
    - `re_ref`: the reference Reynolds number; `density`: the density the law was fitted with
      ('dry', 'moist', 'isa', 'constant'); `source`: where it came from (free text).
    - `model`: what else the fit found, for people and for checks, not used by the fall law
      (the loop writes its effects, the w profile with its standard error, the per-sonde
      scatter and the noise model here); read back as written.
    """

    laws: dict
    re_ref: float = RE_REF
    density: str = "dry"
    source: str = ""
    path: str = ""
    model: dict = dataclasses.field(default_factory=dict)

    FORMAT = 1

    def types(self) -> list[str]:
        return list(self.laws)

    def entry(self, sonde_type: str | None = None) -> dict:
        """The law for `sonde_type`, falling back to 'default' and then to the only law."""
        if sonde_type in self.laws:
            return self.laws[sonde_type]
        if "default" in self.laws:
            return self.laws["default"]
        if len(self.laws) == 1:
            return next(iter(self.laws.values()))
        raise DragLawError(f"{self.path or 'drag law'}: no law for sonde type {sonde_type!r} "
                           f"and no 'default' (types: {self.types()})")

    def law(self, sonde_type: str | None = None, dtype=None) -> DragLaw:
        e = self.entry(sonde_type)
        return DragLaw.make(e["cd_scale"], e.get("beta", 0.0), self.re_ref,
                            reynolds=bool(e.get("beta", 0.0) != 0.0), dtype=dtype)

    def covariance(self, sonde_type: str | None = None) -> np.ndarray:
        """2 x 2 covariance of (cd_scale, beta); zeros where the file has none."""
        c = self.entry(sonde_type).get("cov")
        return np.zeros((2, 2)) if c is None else np.asarray(c, float).reshape(2, 2)

    def as_dict(self) -> dict:
        return {"dropjax_drag_law": self.FORMAT,
                "form": "CD_eff = CD x cd_scale x (Re / re_ref)^beta; Re = rho V d / mu, "
                        "d = sqrt(4 A / pi), mu from Sutherland's law; CD, A, m from the file",
                "re_ref": float(self.re_ref), "density": self.density, "source": self.source,
                "laws": {k: _plain_law(v) for k, v in self.laws.items()},
                **({"model": self.model} if self.model else {})}

    def write(self, path) -> Path:
        """Write as YAML (atomically: `output.atomic_write`)."""
        import yaml

        from .output import atomic_write

        text = yaml.safe_dump(self.as_dict(), sort_keys=False)
        return atomic_write(path, lambda tmp: Path(tmp).write_text(text))

    @classmethod
    def read(cls, path) -> DragLawFile:
        """Read and check a drag-law YAML file; a bad one raises `DragLawError` naming the
        field and the value."""
        import yaml

        p = Path(path)
        try:
            doc = yaml.safe_load(p.read_text())
        except OSError as err:
            raise DragLawError(f"drag_law.file = {path}: cannot be read ({err.strerror})") from None
        except yaml.YAMLError as err:
            raise DragLawError(f"drag_law.file = {path}: not YAML ({err})") from None
        if not isinstance(doc, dict) or not isinstance(doc.get("laws"), dict) or not doc["laws"]:
            raise DragLawError(f"drag_law.file = {path}: no 'laws' mapping (sonde type -> "
                               "{cd_scale, beta})")
        re_ref = _number(doc.get("re_ref", RE_REF), p, "re_ref", lo=1.0)
        laws = {}
        for name, e in doc["laws"].items():
            if not isinstance(e, dict) or "cd_scale" not in e:
                raise DragLawError(f"{p}: laws.{name} has no cd_scale")
            entry = {"cd_scale": _number(e["cd_scale"], p, f"laws.{name}.cd_scale", lo=0.2,
                                         hi=5.0),
                     "beta": _number(e.get("beta", 0.0), p, f"laws.{name}.beta", lo=-1.5, hi=1.5)}
            if e.get("cov") is not None:
                c = np.asarray(e["cov"], float)
                bad = c.size != 4 or not np.all(np.isfinite(c))
                if bad or np.any(np.diag(c.reshape(2, 2)) < 0):
                    raise DragLawError(f"{p}: laws.{name}.cov = {e['cov']!r}: must be a finite "
                                       "2 x 2 covariance with a non-negative diagonal")
                entry["cov"] = c.reshape(2, 2).tolist()
            for k in ("n_sondes", "se_cd_scale", "se_beta"):
                if k in e:
                    entry[k] = e[k]
            laws[str(name)] = entry
        model = doc.get("model") or {}
        if not isinstance(model, dict):
            raise DragLawError(f"{p}: model = {model!r}: must be a mapping")
        return cls(laws=laws, re_ref=re_ref, density=str(doc.get("density", "dry")),
                   source=str(doc.get("source", "")), path=str(p), model=model)


def _number(v, path, key, lo=-math.inf, hi=math.inf) -> float:
    try:
        x = float(v)
    except (TypeError, ValueError):
        raise DragLawError(f"{path}: {key} = {v!r}: must be a number") from None
    if not (math.isfinite(x) and lo <= x <= hi):
        raise DragLawError(f"{path}: {key} = {v!r}: outside the plausible range [{lo}, {hi}]")
    return x


def _plain_law(e: dict) -> dict:
    out = {}
    for k, v in e.items():
        if isinstance(v, np.ndarray):
            v = v.tolist()
        elif isinstance(v, (np.floating, np.integer)):
            v = v.item()
        out[k] = v
    return out
