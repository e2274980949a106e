# dropjax-replay: fly every measured sonde of a batch through its own measured air and wind
# (one jitted, vmapped call) and compare simulated with measured falls.
#   dropjax-replay data='<file|folder|glob>' drag_law=aspen|fitted drag_law.file=PATH model=point
defaults:
  - drag_law: aspen    # aspen (each file's m, A, CD; no Re effect) | paper | fitted
  - model: point       # point | alternative (the groups of dropjax-simulate)
  - _self_

data: ???              # a file, a folder, a glob, or a list of them
kind: qc               # what a folder gives: qc | avaps_d | both
sonde_params: null     # D files carry no m, A, CD: e.g. {mass_kg: 0.32, chute_area_m2: 0.09, drag_coef: 0.61}
baseline: aspen        # also replay with ASPEN's law and report both (null: do not)

fall:                  # which samples are a free fall, and the sounding's grid
  skip_start_s: 10.0   # first seconds of the vz record left out (ASPEN's filter edge)
  min_fall_speed: 2.0  # m/s
  min_samples: 100
  humidity: dry        # density from p, T (dry, ASPEN's; 287.0 J/kg/K) | moist (p, T, RH)
  dz: 10.0             # m, height grid of the measured air and wind

wind_w: none           # vertical wind: none | aspen (the file's w_wind)

integrator:
  dt: 0.05             # s
  save_dt: 0.5         # s
  precision: float64   # float64 | float32
  time_margin: 1.3     # integrate 1.3 x the longest measured fall

figures: true
output:
  json: replay.json
  netcdf: replay.nc

hydra:
  callbacks:
    validate:       # every setting checked before Hydra creates the run (or sweep) folder
      _target_: dropjax.validate.ValidateFirst
      check: dropjax.apps.replay.check_settings
      app: dropjax-replay
  run:
    dir: outputs/replay/${now:%Y-%m-%d}/${now:%H-%M-%S}
  sweep:
    dir: multirun/replay/${now:%Y-%m-%d}/${now:%H-%M-%S}
    subdir: ${hydra.job.num}
