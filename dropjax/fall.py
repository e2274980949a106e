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

from .arrays import array_module as _xp
from .atmosphere import sutherland_mu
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
        def f(x):
            return jnp.asarray(x, dtype=dtype)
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

    def scatter_sd_log_cd(self, new_flight: bool = True) -> float:
        """The SD of one sonde's log CD about the law that the loop measured
        (``model.prediction``: between sondes, and between flights for a sonde of a flight
        the fit has not seen); 0 where the file states none."""
        pred = (self.model or {}).get("prediction") or {}
        keys = ["between_sonde_sd_log_cd"] + ["between_group_sd_log_cd"] * bool(new_flight)
        vals = [pred.get(k) for k in keys]
        return float(np.sqrt(sum(float(v) ** 2 for v in vals
                                  if isinstance(v, (int, float)) and np.isfinite(v))))

    def prediction_covariance(self, sonde_type: str | None = None,
                              new_flight: bool = True) -> np.ndarray:
        """The covariance of (cd_scale, beta) for ONE new sonde: the law's own
        (``covariance``) plus its scatter about the law (``scatter_sd_log_cd``, on cd_scale).
        A sonde's drag error is one number for its whole fall: what it adds to a retrieved w
        is correlated along the fall."""
        cov = self.covariance(sonde_type).copy()
        cd = float(self.entry(sonde_type)["cd_scale"])
        cov[0, 0] += (cd * self.scatter_sd_log_cd(new_flight)) ** 2
        return cov

    def unused_by_replay(self) -> list[str]:
        """What the file carries that the fall law (replay, retrieve, simulate) does not fly:
        the loop's w profile, the groups' offsets; said in their logs, never silently."""
        m = self.model or {}
        out = []
        if "vertical_air_motion" in (m.get("effects") or []):
            out.append("model.w_profile (the batch-mean w: air motion, not part of the fall "
                       "law; compare retrieved w with it)")
        if m.get("groups"):
            out.append(f"model.groups (per-{m['groups'].get('group_by', 'group')} offsets; the "
                       "laws are a new group's)")
        return out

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
        p = Path(path)
        doc = _load_yaml(p, path)
        if not isinstance(doc, dict) or not isinstance(doc.get("laws"), dict) or not doc["laws"]:
            raise DragLawError(f"drag_law.file = {path}: no 'laws' mapping (sonde type -> "
                               "{cd_scale, beta})")
        re_ref = _number(doc.get("re_ref", RE_REF), p, "re_ref", *RE_REF_RANGE)
        laws = {}
        for name, e in doc["laws"].items():
            if not isinstance(e, dict) or "cd_scale" not in e:
                raise DragLawError(f"{p}: laws.{name} has no cd_scale")
            entry = {"cd_scale": _number(e["cd_scale"], p, f"laws.{name}.cd_scale",
                                         *CD_SCALE_RANGE),
                     "beta": _number(e.get("beta", 0.0), p, f"laws.{name}.beta", *BETA_RANGE)}
            if e.get("cov") is not None:
                entry["cov"] = _covariance(e["cov"], p, f"laws.{name}.cov")
            for k in ("n_sondes", "se_cd_scale", "se_beta", "se_from", "posterior", "note"):
                if k in e:
                    entry[k] = e[k]
            laws[str(name)] = entry
        model = doc.get("model") or {}
        if not isinstance(model, dict):
            raise DragLawError(f"{p}: model = {model!r}: must be a mapping")
        return cls(laws=laws, re_ref=re_ref, density=str(doc.get("density", "dry")),
                   source=str(doc.get("source", "")), path=str(p), model=model)


#: The plausible ranges of a drag law's numbers (a file's or a setting's). re_ref: a sonde
#: falls at Re ~ 5e4 (a mini near the surface) ... 5e5 (an RD41 at 12 km), so a reference
#: outside [1e3, 1e7] puts every fall decades away from it. beta: CD ~ Re^beta; |beta| = 1
#: already changes CD tenfold over a decade of Re (measured falls fit ~0.2; a drag crisis is
#: steeper but not met by a parachute sonde), and beta = 50 gives fall speeds of +215 m/s.
#: cd_scale: the factor on the file's CD.
RE_REF_RANGE = (1.0e3, 1.0e7)
BETA_RANGE = (-1.0, 1.0)
CD_SCALE_RANGE = (0.2, 5.0)
#: drag_law.yaml is a few hundred bytes; a larger "file" (/dev/zero, a netCDF by mistake) is
#: refused before it is read.
MAX_LAW_FILE_BYTES = 1 << 20


def _load_yaml(p: Path, path):
    """The YAML document of a drag-law file: a regular file below `MAX_LAW_FILE_BYTES`, text,
    YAML; anything else a `DragLawError` saying which."""
    import stat

    import yaml

    try:
        st = p.stat()
        if not stat.S_ISREG(st.st_mode):
            raise DragLawError(f"drag_law.file = {path}: not a regular file (a folder, a device "
                               "or a pipe); give a drag_law.yaml")
        if st.st_size > MAX_LAW_FILE_BYTES:
            raise DragLawError(f"drag_law.file = {path}: {st.st_size:,} bytes, more than a "
                               f"drag_law.yaml can be ({MAX_LAW_FILE_BYTES:,}); is it the "
                               "right file?")
        with open(p, "rb") as fh:
            raw = fh.read(MAX_LAW_FILE_BYTES + 1)
    except OSError as err:
        raise DragLawError(f"drag_law.file = {path}: cannot be read ({err.strerror})") from None
    if len(raw) > MAX_LAW_FILE_BYTES:
        raise DragLawError(f"drag_law.file = {path}: more than {MAX_LAW_FILE_BYTES:,} bytes; "
                           "is it the right file?")
    try:
        text = raw.decode("utf-8")
        if "\x00" in text:
            raise UnicodeDecodeError("utf-8", raw, 0, 1, "NUL byte")
    except UnicodeDecodeError:
        raise DragLawError(f"drag_law.file = {path}: not a text file (binary content); give "
                           "the drag_law.yaml that dropjax-loop or dropjax-calibrate wrote") from None
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as err:
        where = getattr(err, "problem_mark", None)
        at = f" at line {where.line + 1}" if where is not None else ""
        what = getattr(err, "problem", None) or type(err).__name__
        raise DragLawError(f"drag_law.file = {path}: not YAML{at} ({what})") from None


def _covariance(v, path, key) -> list:
    """A 2 x 2 covariance of (cd_scale, beta): four finite numbers as [[a, b], [b, d]] (or a
    flat list of four), symmetric and positive semi-definite, or `DragLawError`."""
    shape_ok = isinstance(v, (list, tuple)) and (
        (len(v) == 4 and all(not isinstance(x, (list, tuple, dict)) for x in v))
        or (len(v) == 2 and all(isinstance(r, (list, tuple)) and len(r) == 2 for r in v)))
    try:
        c = np.asarray(v, float).reshape(2, 2) if shape_ok else None
    except (TypeError, ValueError):
        c = None
    if c is None:
        raise DragLawError(f"{path}: {key} = {v!r}: must be a 2 x 2 covariance of (cd_scale, "
                           "beta), [[var, cov], [cov, var]] of numbers")
    if not np.all(np.isfinite(c)):
        raise DragLawError(f"{path}: {key} = {v!r}: must be finite")
    if abs(c[0, 1] - c[1, 0]) > 1e-9 * max(1.0, float(np.abs(c).max())):
        raise DragLawError(f"{path}: {key} = {v!r}: not symmetric ({c[0, 1]:g} != {c[1, 0]:g})")
    lam = np.linalg.eigvalsh(0.5 * (c + c.T))
    if lam.min() < -1e-12 * max(1.0, float(lam.max())) or np.any(np.diag(c) < 0):
        raise DragLawError(f"{path}: {key} = {v!r}: not positive semi-definite (eigenvalues "
                           f"{lam[0]:.3g}, {lam[1]:.3g}); a covariance has variances >= 0 and "
                           "|cov| <= sqrt(var_1 var_2)")
    return c.tolist()


def law_setting_errors(cd_scale, beta, re_ref, prefix: str = "drag_law") -> list[str]:
    """The drag law given as settings (`drag_law.cd_scale`, `.beta`, `.re_ref`) outside the
    plausible ranges above, one message each (NaN and non-numbers: the caller's check)."""
    out = []
    for key, v, (lo, hi) in (("cd_scale", cd_scale, CD_SCALE_RANGE), ("beta", beta, BETA_RANGE),
                             ("re_ref", re_ref, RE_REF_RANGE)):
        try:
            x = float(v)
        except (TypeError, ValueError):
            continue
        if x == x and not lo <= x <= hi:
            out.append(f"{prefix}.{key} = {v!r}: outside the plausible range [{lo:g}, {hi:g}]"
                       + (" (CD ~ Re^beta; measured falls fit ~0.2)" if key == "beta" else "")
                       + (" (sondes fall at Re ~ 5e4 ... 5e5)" if key == "re_ref" else ""))
    return out


def _number(v, path, key, lo=-math.inf, hi=math.inf) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float, str)):
        raise DragLawError(f"{path}: {key} = {v!r}: must be a number")
    try:
        x = float(v)
    except (TypeError, ValueError):
        raise DragLawError(f"{path}: {key} = {v!r}: must be a number") from None
    if not (math.isfinite(x) and lo <= x <= hi):
        raise DragLawError(f"{path}: {key} = {v!r}: outside the plausible range [{lo:g}, {hi:g}]")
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
