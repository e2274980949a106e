# dropjax-retrieve: the paper's wind retrievals on measured sondes, with uncertainty.
#   dropjax-retrieve data='<file|folder|glob>' drag_law=aspen|fitted drag_law.file=PATH
defaults:
  - drag_law: aspen    # aspen (ASPEN's constant CD: Eq. 19 then differs from conventional only
                       # by z'') | paper | fitted (drag_law.yaml, one law per sonde type)
  - _self_

data: ???              # a file, a folder, a glob, or a list of them
kind: qc               # what a folder gives: qc | avaps_d | both
sonde_params: null     # D files carry no m, A, CD: e.g. {mass_kg: 0.32, chute_area_m2: 0.09, drag_coef: 0.61}

derivatives:
  period_s: 5.0        # half-response period of the smoothing spline of the GPS track (s)
  max_gap_s: 2.0       # a longer dropout starts a new spline segment
noise:
  vz_sigma_ms: 0.1     # white noise of the GPS vertical velocity (1 sigma)
samples:
  skip_start_s: 10.0   # first seconds of the vz record left out (ASPEN's filter edge)
  min_fall_speed: 2.0  # m/s
  min_samples: 50
  humidity: dry        # density of the drag law: dry (ASPEN's p / (287.0 T)) | moist

figures: true
output:
  json: retrieve.json
  folder: sondes       # one CF netCDF per sonde, in this subfolder

hydra:
  callbacks:
    validate:       # every setting checked before Hydra creates the run (or sweep) folder
      _target_: dropjax.validate.ValidateFirst
      check: dropjax.apps.retrieve.check_settings
      app: dropjax-retrieve
  run:
    dir: outputs/retrieve/${now:%Y-%m-%d}/${now:%H-%M-%S}
  sweep:
    dir: multirun/retrieve/${now:%Y-%m-%d}/${now:%H-%M-%S}
    subdir: ${hydra.job.num}
