"""One table of the CF metadata of every variable dropjax writes or reads into its layouts.

`VARIABLES` (simulated trajectories), `LAYOUT` (the readers' measured sondes), `FIELD` (the
wind field) and `REPLAY` (the replay's series) map a variable name to its attributes (`units`, `long_name`, and `standard_name`
where the CF standard-name table has one). Every writer takes its attributes from here, so
one quantity is described one way everywhere.

The CF table has standard names for a platform's speed (`platform_speed_wrt_ground`), course
and attitude (`platform_pitch`, `platform_pitch_rate`), but none for the components of its
velocity: the sonde's vx, vy, vz carry long names only. Winds at the sonde are the true wind
(`eastward_wind`, ...); retrieved winds are labelled by their long name and comment.
"""
from __future__ import annotations

__all__ = ["VARIABLES", "LAYOUT", "FIELD", "REPLAY", "attrs"]

_SONDE_VELOCITY = {
    "vx": "eastward velocity of the sonde",
    "vy": "northward velocity of the sonde",
    "vz": "upward velocity of the sonde (negative when falling)",
}

VARIABLES: dict[str, dict[str, str]] = {
    # simulated trajectories (output.trajectory_dataset)
    "x": {"units": "m", "long_name": "eastward displacement from the release point"},
    "y": {"units": "m", "long_name": "northward displacement from the release point"},
    "z": {"standard_name": "height", "units": "m", "long_name": "height above ground",
          "positive": "up"},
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
