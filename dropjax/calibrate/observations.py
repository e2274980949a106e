"""Observations of an ensemble: validated arrays, from a trajectories file, or synthetic.

`make_observations` checks every array (NaNs inside a fall, mismatched shapes, implausible
units) and raises `ObservationError` naming the field and the value; `observations_from_dataset`
reads dropjax-simulate's `trajectories.nc` layout; `synthetic_observations` adds Gaussian noise
to a simulation with the true parameters. The errors of the whole calibration live here too.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from .ensemble import simulate


class CalibrationError(ValueError):
    """A calibration input or setting that cannot give a meaningful fit."""


class ObservationError(CalibrationError):
    """Observations with NaNs, mismatched shapes or implausible units; the message names the
    field and the value."""


@dataclasses.dataclass(frozen=True)
class Observations:
    """Validated pseudo-observations of an ensemble (numpy arrays, SI units).

    - `t`: (n_obs,) s since release, the same grid for all drops, starting at 0.
    - `pos`: (n_drops, n_obs, 3) m, x y z (z height above ground, up).
    - `vel`: (n_drops, n_obs, 3) m/s, vx vy vz (vz negative when falling).
    - `valid`: (n_drops, n_obs) bool; False after landing (values there are ignored).
    - `release_times`: (n_drops,) s, release time of each drop in the wind field.
    - `sigma_pos` m, `sigma_vel` m/s: observation error standard deviations.
    """

    t: np.ndarray
    pos: np.ndarray
    vel: np.ndarray
    valid: np.ndarray
    release_times: np.ndarray
    sigma_pos: float
    sigma_vel: float

    @property
    def n_drops(self) -> int:
        """Number of drops."""
        return int(self.pos.shape[0])

    @property
    def n_valid(self) -> int:
        """Number of valid (observed, before landing) samples."""
        return int(self.valid.sum())


def _first_bad(mask: np.ndarray) -> str:
    idx = np.argwhere(mask)[0]
    if len(idx) >= 2:
        return f"first at drop {int(idx[0])}, sample {int(idx[1])}"
    return f"first at index {int(idx[0])}"


def make_observations(t, pos, vel, release_times, valid=None, sigma_pos: float = 1.0,
                      sigma_vel: float = 0.2) -> Observations:
    """Validate observation arrays and build `Observations`.

    **Arguments:**
    - `t`: (n_obs,) sample times since release, s (increasing, starting at 0).
    - `pos`, `vel`: (n_drops, n_obs, 3) positions m and velocities m/s.
    - `release_times`: (n_drops,) s.
    - `valid`: (n_drops, n_obs) bool, False where there is no observation (after
      landing); default: all True. Values where `valid` is False may be NaN.
    - `sigma_pos`, `sigma_vel`: observation error std, m and m/s (> 0).

    **Returns:** `Observations`. Raises `ObservationError` for NaN/inf values in valid
    samples, mismatched shapes, non-positive errors, or a fall that is not a fall
    (wrong units: positions not in m, velocities not in m/s).
    """
    # one check after the other, each naming the field and value: shapes, then values,
    # then units (a list of independent checks reads best straight down)
    t = np.asarray(t, dtype=float)
    pos = np.asarray(pos, dtype=float)
    vel = np.asarray(vel, dtype=float)
    rt = np.atleast_1d(np.asarray(release_times, dtype=float))
    valid = _checked_shapes(t, pos, vel, rt, valid)
    _check_values(t, pos, vel, rt, valid, sigma_pos, sigma_vel)
    _check_units(t, pos, vel, valid)
    return Observations(t=t, pos=np.where(valid[..., None], pos, 0.0),
                        vel=np.where(valid[..., None], vel, 0.0), valid=valid, release_times=rt,
                        sigma_pos=float(sigma_pos), sigma_vel=float(sigma_vel))


def _checked_shapes(t, pos, vel, rt, valid) -> np.ndarray:
    """The shapes of `make_observations`' arrays checked; returns `valid` as a bool array."""
    if t.ndim != 1 or t.size < 2:
        raise ObservationError(f"observations: t must be 1-D with >= 2 samples, has shape "
                               f"{t.shape}")
    for name, a in (("pos", pos), ("vel", vel)):
        if a.ndim != 3 or a.shape[2] != 3:
            raise ObservationError(f"observations: {name} must have shape (n_drops, n_obs, 3), "
                                   f"has {a.shape}")
    if pos.shape != vel.shape:
        raise ObservationError(f"observations: pos has shape {pos.shape} but vel has {vel.shape}")
    n, s, _ = pos.shape
    if s != t.size:
        raise ObservationError(f"observations: pos/vel have {s} samples per drop but t has "
                               f"{t.size}")
    if rt.shape != (n,):
        raise ObservationError(f"observations: release_times has shape {rt.shape}, expected ({n},) "
                               "(one per drop)")
    valid = np.ones((n, s), bool) if valid is None else np.asarray(valid, dtype=bool)
    if valid.shape != (n, s):
        raise ObservationError(f"observations: valid has shape {valid.shape}, expected {(n, s)}")
    return valid


def _check_values(t, pos, vel, rt, valid, sigma_pos, sigma_vel) -> None:
    """Finite, increasing times from 0; finite release times; positive errors; no NaN in a
    valid sample."""
    if not np.isfinite(t).all():
        raise ObservationError(f"observations: t has {int((~np.isfinite(t)).sum())} NaN/inf values "
                               f"({_first_bad(~np.isfinite(t))})")
    dt = np.diff(t)
    if (dt <= 0).any():
        k = int(np.argmax(dt <= 0))
        raise ObservationError(f"observations: t not increasing at sample {k + 1}: {t[k]} then "
                               f"{t[k + 1]} s")
    if abs(t[0]) > 1e-9:
        raise ObservationError(f"observations: t[0] = {t[0]} s; times must count from the "
                               "release (0)")
    if not np.isfinite(rt).all():
        raise ObservationError(f"observations: release_times has NaN/inf values "
                               f"({_first_bad(~np.isfinite(rt))})")
    for name, sig in (("sigma_pos", sigma_pos), ("sigma_vel", sigma_vel)):
        if not (np.isfinite(sig) and sig > 0):
            raise ObservationError(f"observations: {name} = {sig}: must be a positive number")
    if not valid.any():
        raise ObservationError("observations: no valid sample")
    comps = ("x", "y", "z"), ("vx", "vy", "vz")
    for a, names in ((pos, comps[0]), (vel, comps[1])):
        for i, nm in enumerate(names):
            bad = valid & ~np.isfinite(a[..., i])
            if bad.any():
                raise ObservationError(f"observations: {nm} has {int(bad.sum())} NaN values "
                                       f"({_first_bad(bad)})")


def _check_units(t, pos, vel, valid) -> None:
    """A fall in m and m/s: a sonde falls a few to tens of m/s; its height is metres above
    ground; heights and vertical velocities agree on the fall rate."""
    vz = vel[..., 2][valid]
    med = float(np.median(vz))
    if not (-100.0 < med < -1.0):
        raise ObservationError(f"observations: median vz = {med:.4g}: a falling sonde has vz "
                               "between -100 and -1 m/s (negative down); check units and sign")
    z = pos[..., 2][valid]
    if z.max() > 5.0e4 or z.min() < -1.0e3:
        raise ObservationError(f"observations: z spans {z.min():.4g} to {z.max():.4g}: heights "
                               "must be metres above ground (wrong units?)")
    fall = np.where(valid, pos[..., 2], np.nan)
    drop_rate = -(np.nanmax(fall, axis=1) - np.nanmin(fall, axis=1))
    dur = np.array([t[v].max() - t[v].min() if v.sum() > 1 else np.nan for v in valid])
    rate = np.nanmedian(drop_rate / np.where(dur > 0, dur, np.nan))
    if np.isfinite(rate) and abs(rate - med) > 0.5 * abs(med) + 2.0:
        raise ObservationError(f"observations: heights change at {rate:.4g} m/s but vz says "
                               f"{med:.4g} m/s: positions and velocities are in inconsistent "
                               "units")


_UNITS = {"m": {"m", "meter", "meters", "metre", "metres"},
          "m s-1": {"m s-1", "m/s", "m s^-1", "m.s-1", "meter second-1", "m s**-1"},
          "s": {"s", "second", "seconds", "sec"}}


def observations_from_dataset(ds, sigma_pos: float = 1.0, sigma_vel: float = 0.2,
                              sample_stride: int = 1) -> Observations:
    """Observations from an xarray Dataset in the layout of `dropjax-simulate`'s
    `trajectories.nc` (CF trajectories: dims `(trajectory, obs)`, variables x y z vx vy vz,
    `time_since_release(obs)`, `release_time(trajectory)`, optional `landing_time`; a file
    of the older layout with dims `(drop, time)` is read too, `output.trajectories_layout`).

    Samples after landing are NaN in that file; the valid samples of a drop are
    those before `landing_time` (or, without it, before the trailing block of
    NaNs). A NaN inside the fall, a missing variable or a unit other than m and
    m s-1 raises `ObservationError`.

    **Arguments:**
    - `ds`: the Dataset; `sigma_pos` m, `sigma_vel` m/s: observation errors.
    - `sample_stride`: keep every k-th time sample (e.g. 2 Hz -> 1 Hz).

    **Returns:** `Observations`.
    """
    from ..output import TRAJECTORY_DIMS, trajectories_layout

    if isinstance(sample_stride, bool) or not isinstance(sample_stride, int) or sample_stride < 1:
        raise ObservationError(f"data.sample_stride = {sample_stride!r}: must be a whole number "
                               ">= 1 (every k-th sample is kept)")
    ds = trajectories_layout(ds)
    need = ("x", "y", "z", "vx", "vy", "vz")
    missing = [v for v in need if v not in ds.variables]
    if missing:
        raise ObservationError(f"observations: variables {missing} missing; need {list(need)} on "
                               f"{TRAJECTORY_DIMS}")
    for v in need:
        if tuple(ds[v].dims) != TRAJECTORY_DIMS:
            raise ObservationError(f"observations: {v} has dims {tuple(ds[v].dims)}, expected "
                                   f"{TRAJECTORY_DIMS}")
        want = "m" if v in ("x", "y", "z") else "m s-1"
        units = str(ds[v].attrs.get("units", "")).strip()
        if units not in _UNITS[want]:
            raise ObservationError(f"observations: {v} has units {units!r}; expected {want!r}")
    if "time_since_release" not in ds.variables:
        raise ObservationError("observations: variable time_since_release (obs) is missing "
                               "(the sample times since each sonde's release, s)")
    tu = str(ds["time_since_release"].attrs.get("units", "s")).strip()
    if tu not in _UNITS["s"]:
        raise ObservationError(f"observations: time_since_release has units {tu!r}; expected "
                               "'s'")
    if "release_time" not in ds.variables:
        raise ObservationError("observations: variable release_time (trajectory) is missing")
    t = np.asarray(ds["time_since_release"].values, float)[::sample_stride]
    cols = [ds[v].transpose(*TRAJECTORY_DIMS).values for v in need]
    pos = np.stack(cols[:3], -1)[:, ::sample_stride]
    vel = np.stack(cols[3:], -1)[:, ::sample_stride]
    finite = np.isfinite(pos).all(-1) & np.isfinite(vel).all(-1)
    if "landing_time" in ds.variables:
        tl = np.asarray(ds["landing_time"].values, float)
        valid = t[None, :] < np.where(np.isfinite(tl), tl, np.inf)[:, None]
        # the sample at or after landing is NaN in the file; "before landing" is t < t_land
        # up to the saved grid: the first sample with t >= t_land is masked
    else:
        last = np.array([np.flatnonzero(f)[-1] if f.any() else -1 for f in finite])
        valid = np.arange(t.size)[None, :] <= last[:, None]
    return make_observations(t, pos, vel, np.asarray(ds["release_time"].values, float),
                             valid=valid, sigma_pos=sigma_pos, sigma_vel=sigma_vel)


def synthetic_observations(sim, params_true, sigma_pos: float, sigma_vel: float, seed: int = 0,
                           release_times=None):
    """Noisy 2 Hz pseudo-observations from a simulation with the true parameters.

    **Arguments:**
    - `sim`: a `simconfig.Simulation` (model, wind, release, steps); `params_true`:
      the `SondeParams` that generate the data.
    - `sigma_pos` m, `sigma_vel` m/s: Gaussian noise std (independent per sample and
      component); `seed`: numpy RNG seed.

    **Returns:** `(Observations, Trajectory)` (the noiseless true trajectory too).
    """
    rt = sim.release_times if release_times is None else release_times
    tr = simulate(sim.model, params_true, sim.wind, rt, sim.release, sim.dt, sim.n_inner,
                  sim.n_save, sim.interp)
    rng = np.random.default_rng(seed)
    y = np.asarray(tr.y, float)
    valid = ~np.asarray(tr.landed)
    pos = y[..., 0:3] + sigma_pos * rng.standard_normal(y[..., 0:3].shape)
    vel = y[..., 3:6] + sigma_vel * rng.standard_normal(y[..., 3:6].shape)
    obs = make_observations(np.asarray(tr.t[0], float), pos, vel, np.asarray(rt, float), valid,
                            sigma_pos, sigma_vel)
    return obs, tr
