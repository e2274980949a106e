"""One table of the CF metadata of every variable dropjax writes or reads into its layouts.

`VARIABLES` (simulated trajectories), `LAYOUT` (the readers' measured sondes), `FIELD` (the
wind field) and `REPLAY` (the replay's series) map a variable name to its attributes (`units`, `long_name`, and `standard_name`
where the CF standard-name table has one). Every writer takes its attributes from here, so
one quantity is described one way everywhere.

The CF table has standard names for a platform's speed (`platform_speed_wrt_ground`), course
and attitude (`platform_pitch`, `platform_pitch_rate`), but none for the components of its
velocity: the sonde's vx, vy, vz carry long names only. Winds at the sonde are the true wind
(`eastward_wind`, ...); retrieved winds of a simulation carry no standard name (that is the
truth's, in the same files), only a long name and a comment saying the method
(`HORIZONTAL_METHODS`, `VERTICAL_VARIANTS`, `profile_attrs` for `profiles.nc`).

`trajectories.nc` is a CF discrete sampling geometry (featureType trajectory, CF 1.8 section
9 and appendix H.4): dims `(trajectory, obs)`, `time(trajectory, obs)` in seconds since
`TIME_EPOCH` (the wind field's clock; the synthetic field has no date, so the epoch is
nominal), `x, y, z` as coordinates with `axis` (and `positive` for z). Every standard name
used here is in the CF standard-name table (tests/test_cf_files.py checks against the copy
the `compliance-checker` package ships).
"""
from __future__ import annotations

__all__ = ["FIELD", "HORIZONTAL_METHODS", "LAYOUT", "REPLAY", "TIME_EPOCH", "TRAJECTORY_COORDS",
           "VARIABLES", "VERTICAL_VARIANTS", "attrs", "profile_attrs"]

#: t = 0 of the wind field's clock: the reference date of `time` in trajectories.nc. Nominal:
#: the synthetic field (and an analytic wind) has no date.
TIME_EPOCH = "2000-01-01 00:00:00"

_SONDE_VELOCITY = {
    "vx": "eastward velocity of the sonde",
    "vy": "northward velocity of the sonde",
    "vz": "upward velocity of the sonde (negative when falling)",
}

VARIABLES: dict[str, dict[str, str]] = {
    # simulated trajectories (output.trajectory_dataset)
    "x": {"standard_name": "projection_x_coordinate", "units": "m", "axis": "X",
          "long_name": "eastward displacement from the release point"},
    "y": {"standard_name": "projection_y_coordinate", "units": "m", "axis": "Y",
          "long_name": "northward displacement from the release point"},
    "z": {"standard_name": "height", "units": "m", "long_name": "height above ground",
          "positive": "up", "axis": "Z"},
    **{k: {"units": "m s-1", "long_name": v} for k, v in _SONDE_VELOCITY.items()},
    "ax": {"units": "m s-2", "long_name": "sonde eastward acceleration"},
    "ay": {"units": "m s-2", "long_name": "sonde northward acceleration"},
    "az": {"units": "m s-2", "long_name": "sonde upward acceleration"},
    "u_true": {"standard_name": "eastward_wind", "units": "m s-1",
               "long_name": "wind at the sonde, eastward"},
    "v_true": {"standard_name": "northward_wind", "units": "m s-1",
               "long_name": "wind at the sonde, northward"},
    "w_true": {"standard_name": "upward_air_velocity", "units": "m s-1",
               "long_name": "wind at the sonde, upward"},
    "cd": {"units": "1", "long_name": "drag coefficient acting on the sonde"},
    "theta": {"standard_name": "platform_pitch", "units": "degree",
              "long_name": "body-axis tilt from the vertical, toward +x"},
    "alpha": {"units": "degree", "long_name": "angle of attack"},
    "omega": {"standard_name": "platform_pitch_rate", "units": "degree s-1",
              "long_name": "pitch rate"},
}

#: The coordinates of trajectories.nc besides the data (`output.trajectory_dataset`).
TRAJECTORY_COORDS: dict[str, dict[str, str]] = {
    "trajectory": {"cf_role": "trajectory_id", "long_name": "drop index (release order)"},
    "time": {"standard_name": "time", "units": f"seconds since {TIME_EPOCH}", "axis": "T",
             "calendar": "standard",
             "long_name": "time in the wind field's clock (release_time + time_since_release)",
             "comment": "the reference date is nominal: t = 0 is the start of the wind field"},
    "time_since_release": {"units": "s", "long_name": "time since the sonde's release"},
    "release_time": {"units": "s", "long_name": "release time in the wind field's clock "
                                                "(seconds after the time reference date)"},
    "landing_time": {"units": "s", "long_name": "time since release at landing (inf: did "
                                                "not land)"},
}

#: The horizontal retrievals (dropjax.experiment_retrieval.HORIZONTAL): what each computes.
HORIZONTAL_METHODS: dict[str, str] = {
    "raw": "raw: u = x', the sonde's own velocity (no correction of its lag)",
    "find1": "find1 (Hock and Franklin 1999 wind finding): u = x' - x'' z'/g",
    "find2": "find2 (Li and Miller 2013, Eq. 15): u = x' + x'' (w - z')/(z'' + g) with w = 0",
}

#: The vertical-wind variants (dropjax.pipeline.VERTICAL_VARIANTS): what each computes.
VERTICAL_VARIANTS: dict[str, str] = {
    "conventional": "conventional: w = z' + V_t(CD = 0.61) (Eqs. 20-21), simulated z'",
    "conventional_fd": "conventional: w = z' + V_t(CD = 0.61), z' from backward differences "
                       "of the 2 Hz heights",
    "eq19": "Eq. 19: w = z' + sqrt(2 m (z'' + g)/(rho A CD)), simulated z', z'' and CD(alpha)",
    "eq19_fd": "Eq. 19 with z', z'' from backward differences of the 2 Hz heights, CD(alpha)",
    "eq19_const_cd": "Eq. 19 with simulated z', z'' and CD = 0.61",
    "eq19_fd_const_cd": "Eq. 19 with backward-difference z', z'' and CD = 0.61",
    "eq19_spline": "Eq. 19 with z', z'' of a smoothing spline of the 2 Hz heights, CD(alpha)",
    "eq19_spline_const_cd": "Eq. 19 with smoothing-spline z', z'' and CD = 0.61",
}

#: The readers' per-sonde layout (`dropjax.io.common`): measured quantities.
LAYOUT: dict[str, dict[str, str]] = {
    "z": {"standard_name": "altitude", "units": "m",
          "long_name": "GPS altitude above mean sea level", "positive": "up"},
    "z_geopotential": {"standard_name": "geopotential_height", "units": "m",
                       "long_name": "geopotential altitude (hydrostatic, from p, T, RH)"},
    "p": {"standard_name": "air_pressure", "units": "Pa", "long_name": "air pressure"},
    "T": {"standard_name": "air_temperature", "units": "K", "long_name": "air temperature"},
    "rh": {"standard_name": "relative_humidity", "units": "1",
           "long_name": "relative humidity (fraction, over water)"},
    "u": {"standard_name": "eastward_wind", "units": "m s-1",
          "long_name": "eastward wind retrieved by ASPEN"},
    "v": {"standard_name": "northward_wind", "units": "m s-1",
          "long_name": "northward wind retrieved by ASPEN"},
    "vx": {**VARIABLES["vx"], "long_name": "eastward velocity of the sonde (GPS, raw)",
           "comment": "from the AVAPS 'Wind Dir/Wind Spd' columns, a direction the sonde "
                      "moves FROM: vx = -spd sin(dir)"},
    "vy": {**VARIABLES["vy"], "long_name": "northward velocity of the sonde (GPS, raw)",
           "comment": "vy = -spd cos(dir), see vx"},
    "vz": dict(VARIABLES["vz"]),
    "w_aspen": {"standard_name": "upward_air_velocity", "units": "m s-1",
                "long_name": "ASPEN vertical wind w = dz + V_t(rho_dry), constant-CD point "
                             "model"},
    "lat": {"standard_name": "latitude", "units": "degrees_north", "long_name": "latitude"},
    "lon": {"standard_name": "longitude", "units": "degrees_east", "long_name": "longitude"},
}

#: The turbulent wind field (`dropjax.windfield.generate`).
FIELD: dict[str, dict[str, str]] = {
    "u": {"standard_name": "eastward_wind", "units": "m s-1",
          "long_name": "eastward wind (log-law mean + fluctuation)"},
    "v": {"standard_name": "northward_wind", "units": "m s-1",
          "long_name": "northward wind fluctuation"},
    "w": {"standard_name": "upward_air_velocity", "units": "m s-1",
          "long_name": "upward air velocity fluctuation"},
}


#: The replay's side-by-side series (`dropjax.replay.output`).
REPLAY: dict[str, dict[str, str]] = {
    "z_sim": {"standard_name": "altitude", "units": "m", "positive": "up",
              "long_name": "simulated GPS altitude"},
    "z_meas": {"standard_name": "altitude", "units": "m", "positive": "up",
               "long_name": "measured GPS altitude"},
    "vz_sim": {"units": "m s-1", "long_name": "simulated upward velocity of the sonde "
                                              "(negative falling)"},
    "vz_meas": {"units": "m s-1", "long_name": "measured upward velocity of the sonde "
                                               "(negative falling)"},
    "vz_sim_at_measured_height": {"units": "m s-1", "long_name": "simulated upward velocity "
                                  "of the sonde at the measured sample's height"},
    "vz_residual": {"units": "m s-1", "long_name": "measured minus simulated upward velocity "
                    "at the same height (negative: the sonde falls faster than the model)"},
    "x_sim": {"units": "m", "long_name": "simulated eastward displacement from the first "
                                         "free-fall sample"},
    "y_sim": {"units": "m", "long_name": "simulated northward displacement from the first "
                                         "free-fall sample"},
    "x_meas": {"units": "m", "long_name": "measured eastward displacement from the first "
                                          "free-fall sample"},
    "y_meas": {"units": "m", "long_name": "measured northward displacement from the first "
                                          "free-fall sample"},
}


def attrs(name: str, table: dict | None = None) -> dict[str, str]:
    """A copy of the attributes of `name` in `table` (default `VARIABLES`)."""
    return dict((VARIABLES if table is None else table)[name])


_TRUTH = {  # composited statistic -> (long name, units, standard name or None)
    "mean": ("mean eastward wind", "m s-1", "eastward_wind"),
    "rms": ("rms of the eastward wind fluctuation", "m s-1", None),
    "ti": ("turbulence intensity of the eastward wind (rms / mean speed)", "1", None),
    "flux": ("kinematic momentum flux <u'w'>", "m2 s-2", None),
    "w_mean": ("mean upward air velocity", "m s-1", "upward_air_velocity"),
}


def _method(key: str) -> tuple[str, str]:
    """(method, comment) of a retrieval key such as `find1`, `find1_filt`, `eq19_fd`."""
    base = key.removesuffix("_filt")
    text = HORIZONTAL_METHODS.get(base) or VERTICAL_VARIANTS.get(base)
    if text is None:
        raise KeyError(key)
    if key.endswith("_filt"):
        text += "; then the FOL87 spline filter (retrieval.filter_scale_m)"
    return base, text


def profile_attrs(name: str) -> dict[str, str]:
    """CF attributes of a variable of `profiles.nc` by its name (`truth_mean`, `ti_find1`,
    `w_rmse_eq19_fd`, ...): a long name on every one, a comment naming the method on every
    retrieval, and a standard name only on the truth (the field's statistics and the true wind
    at the samples). Raises KeyError for a name it does not know."""
    bins = "on the height bins (triangular weights)"
    if name.startswith(("truth_", "sampled_")):
        kind, stat = name.split("_", 1)
        long, units, std = _TRUTH[stat]
        where = ("of the wind field at the bin height, over its whole duration (the truth)"
                 if kind == "truth" else "of the true wind at the sonde samples, composited "
                 "like the retrievals (the truth without the ensemble's sampling error)")
        out = {"units": units, "long_name": f"{long} {where}"}
        if std and stat in ("mean", "w_mean"):
            out["standard_name"] = std
        return out
    if name == "count":
        return {"units": "1", "long_name": f"number of samples in the bin, {bins}"}
    for prefix, (long, units) in {
            "mean_": ("composited mean of the retrieved eastward wind", "m s-1"),
            "ti_": ("turbulence intensity of the retrieved eastward wind", "1"),
            "w_rmse_": ("rms error of the retrieved upward air velocity against the true w",
                        "m s-1"),
            "w_mae_": ("mean absolute error of the retrieved upward air velocity", "m s-1"),
            "flux_": ("kinematic momentum flux <u'w'> of the retrieved winds", "m2 s-2")}.items():
        if name.startswith(prefix):
            method, comment = _method(name[len(prefix):])
            return {"units": units, "long_name": f"{long} ({method}), {bins}",
                    "comment": comment}
    raise KeyError(f"profiles.nc: no CF attributes for {name!r} (dropjax/cf.py profile_attrs)")
