"""Is a result physical, and is a run's work feasible? One home for the bounds every app uses.

Two checks that no single setting can make (issue 26):

- **results before they are written** (`Results`): a run whose fall speeds, winds or fitted
  values are not physical (NaN or inf where a value belongs, |vz| above `FALL_SPEED_MAX`,
  |w| above `VERTICAL_WIND_MAX`, a negative fitted CD, an RMSE of 1e68) raises `ResultError`
  listing each quantity, how many values are out and their range, instead of writing them as
  a success. The apps exit with `EXIT_NOT_PHYSICAL` and write no result file.
- **work before it starts** (`check_work`): the integration steps and the memory of the saved
  samples of a run, estimated from its sizes and refused, with the estimate and the way out,
  when they exceed `STEP_BUDGET` or `MEMORY_FRACTION` of the machine.

The bounds are generous on purpose (a real sonde never comes near them); they catch settings
or files that make the physics meaningless, not unusual weather.
"""
from __future__ import annotations

import math

import numpy as np

__all__ = ["CD_RANGE", "EXIT_NOT_PHYSICAL", "FALL_SPEED_MAX", "HORIZONTAL_WIND_MAX",
           "MASS_RATIO_RANGE", "MEMORY_FRACTION", "RELEASE_SPEED_MAX", "ResultError", "Results",
           "SECONDS_PER_STEP", "SONDE_AREA_RANGE", "SONDE_MASS_RANGE", "STEP_BUDGET",
           "VERTICAL_WIND_MAX", "available_memory_bytes", "check_work", "out_of_range",
           "sonde_params_errors"]

#: |vz| of a falling sonde, m/s: the terminal speed of an RD41 at 20 km is ~36 m/s, at the
#: surface ~11 m/s; 100 m/s is a sonde whose drag law or mass cannot be right.
FALL_SPEED_MAX = 100.0
#: |u|, |v| of the wind, m/s: the strongest jet streams measured reach ~110 m/s.
HORIZONTAL_WIND_MAX = 150.0
#: |w| of the air, m/s: the updrafts of strong convection and eyewalls stay below ~30 m/s
#: at the heights sondes sample in the cases this code is for.
VERTICAL_WIND_MAX = 30.0
#: |mean w| over one sonde's fall, m/s: mesoscale mean vertical motion is centimetres per
#: second, an eyewall's a few m/s; a fall-mean w beyond this says the fall law (the sonde's
#: m, A, CD or the drag law) is wrong, since w is the fall speed minus the law's.
VERTICAL_WIND_MEAN_MAX = 5.0
#: A fitted (whole-system or effective) drag coefficient: positive and below a flat plate's
#: ~2 by a margin.
CD_RANGE = (0.01, 5.0)
#: K = m / (CD A), kg m-2: RD41 ~5.8, mini ~6.5; 0.5 ... 100 spans any parachute sonde.
MASS_RATIO_RANGE = (0.5, 100.0)
#: A sonde's mass, kg (mini 0.158, RD41 0.320, NOAA-HRD 0.430), and its drag reference
#: (parachute) area, m2 (mini 0.04, RD41 0.09): what a setting or `sonde_params` may give.
SONDE_MASS_RANGE = (0.05, 2.0)
SONDE_AREA_RANGE = (0.005, 1.0)
#: |release.vz_offset|, m/s: the release speed is a fall speed (FALL_SPEED_MAX).
RELEASE_SPEED_MAX = FALL_SPEED_MAX
#: Exit status of a run whose results are not physical (nothing written as a result).
EXIT_NOT_PHYSICAL = 3

#: Refuse a run of more sonde-steps than this (RK4 steps x sondes x passes; ~0.3 us each on
#: two CPU cores, docs/robustness.md: 242 integrations of 1,000 sondes x 1,600 steps in
#: 123 s): a few minutes of integrating, 300 times the paper's configuration (1.6e6).
STEP_BUDGET = 5.0e8
SECONDS_PER_STEP = 3.0e-7
#: Refuse a run whose saved samples alone would take more than this share of the memory.
MEMORY_FRACTION = 0.5


def available_memory_bytes() -> int:
    """Physical memory of this machine (bytes; 0 where the system does not say)."""
    import os

    try:
        return int(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))
    except (ValueError, OSError, AttributeError):
        return 0


class ResultError(RuntimeError):
    """A run's results are not physical; nothing was written as a result."""


def _fmt(x: float) -> str:
    return f"{x:.4g}" if math.isfinite(x) else str(x)


class Results:
    """Collects what is not physical in a run's results; `fail_if_any` raises ONE
    `ResultError` naming each quantity (the results idiom, as `validate.Checker` is the
    settings idiom).

    **Arguments:** `hint`: what to look at (the settings that shape the physics), appended
    to the message.
    """

    def __init__(self, hint: str = ""):
        self.hint = hint
        self.errors: list[str] = []

    def within(self, name: str, values, lo: float, hi: float, units: str = "",
               allow_nan: bool = True) -> None:
        """Every finite value of `values` in [lo, hi]; with `allow_nan=False` NaN counts as
        out (a value that must exist); inf is always out. None values are skipped."""
        if values is None:
            return
        a = np.asarray(values, dtype=float).ravel()
        if a.size == 0:
            return
        nan = np.isnan(a)
        bad = np.isinf(a) | (~nan & ~np.isinf(a) & ((a < lo) | (a > hi)))
        if not allow_nan:
            bad |= nan
        n = int(bad.sum())
        if not n:
            return
        finite = a[np.isfinite(a)]
        rng = (f" (min {_fmt(float(finite.min()))}, max {_fmt(float(finite.max()))})"
               if finite.size else "")
        what = "value" if a.size == 1 else f"{n} of {a.size} values"
        shown = f" = {_fmt(float(a[0]))}" if a.size == 1 else ""
        u = f" {units}" if units else ""
        self.errors.append(f"{name}{shown}: {what} outside [{_fmt(lo)}, {_fmt(hi)}]{u}"
                           f"{'' if a.size == 1 else rng}")

    def speed(self, name: str, values, limit: float, **kw) -> None:
        """|values| <= limit (m/s)."""
        self.within(name, values, -limit, limit, "m/s", **kw)

    def text(self) -> str | None:
        """What is not physical, in one line, or None."""
        return "; ".join(self.errors) if self.errors else None

    def fail_if_any(self) -> None:
        if self.errors:
            hint = f"; {self.hint}" if self.hint else ""
            raise ResultError("results not physical, nothing written as a result: "
                              + "; ".join(self.errors) + hint)


def _duration(s: float) -> str:
    if s < 120:
        return f"{s:.0f} s"
    if s < 7200:
        return f"{s / 60:.0f} min"
    return f"{s / 3600:.1f} h"


def check_work(errors: list, what: str, n_tracks: int, n_steps: float, n_save: float,
               bytes_per_save: float, way_out: str) -> None:
    """Refuse, before any compilation, work beyond `STEP_BUDGET` sonde-steps or saved
    samples beyond `MEMORY_FRACTION` of the machine: appends the message (the estimate and
    `way_out`) to `errors` (a `validate.Checker`'s list).

    **Arguments:** `what`: the setting(s) that set the size (named first in the message);
    `n_tracks`: sondes flown at once; `n_steps`: RK4 steps per sonde; `n_save`: saved
    samples per sonde; `bytes_per_save`: bytes per saved sample of one sonde (XLA keeps the
    vmapped outputs and about as much again while integrating: counted twice here).
    """
    steps = float(n_tracks) * float(n_steps)
    if not math.isfinite(steps) or steps > STEP_BUDGET:
        errors.append(f"{what}: {n_tracks} sonde(s) x {float(n_steps):.3g} RK4 steps = "
                      f"{steps:.3g} steps, about {_duration(steps * SECONDS_PER_STEP)} of "
                      f"integrating (the limit is {STEP_BUDGET:.0e}); {way_out}")
        return
    need = 2.0 * n_tracks * float(n_save) * bytes_per_save
    have = available_memory_bytes()
    if have and need > MEMORY_FRACTION * have:
        errors.append(f"{what}: the saved samples need about {need / 2**30:.3g} GiB, more than "
                      f"{MEMORY_FRACTION:.0%} of this machine's {have / 2**30:.1f} GiB; "
                      f"{way_out}")


def out_of_range(key: str, value, lo: float, hi: float, units: str = "", why: str = "") -> str | None:
    """A settings message when the number `value` of `key` is outside [lo, hi], else None
    (NaN: None, the caller's `Checker.number` has named it already)."""
    try:
        x = float(value)
    except (TypeError, ValueError):
        return None
    if x != x or lo <= x <= hi:
        return None
    u = f" {units}" if units else ""
    return f"{key} = {value!r}: outside the physical range [{lo:g}, {hi:g}]{u}{why}"


def sonde_params_errors(sp, key: str = "sonde_params") -> list[str]:
    """What is wrong with a `sonde_params` mapping given by hand (`mass_kg`, `chute_area_m2`,
    `drag_coef`): each a number in the range of real sondes."""
    if sp is None:
        return []
    if not isinstance(sp, dict):
        return [f"{key} = {sp!r}: must be a mapping {{mass_kg, chute_area_m2, drag_coef}}"]
    out = []
    for k, (lo, hi), u in (("mass_kg", SONDE_MASS_RANGE, "kg"),
                           ("chute_area_m2", SONDE_AREA_RANGE, "m2"),
                           ("drag_coef", CD_RANGE, "")):
        v = sp.get(k)
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            out.append(f"{key}.{k} = {v!r}: must be a number")
        elif err := out_of_range(f"{key}.{k}", v, lo, hi, u):
            out.append(err)
    return out
