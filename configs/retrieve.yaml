# dropjax-retrieve: the paper's wind retrievals on measured sondes, with uncertainty.
#   dropjax-retrieve data='<file|folder|glob>' drag_law=aspen|fitted drag_law.file=PATH
defaults:
  - drag_law: aspen    # aspen (ASPEN's constant CD: Eq. 19 then differs from conventional only
                       # by z'') | paper | fitted (drag_law.yaml, one law per sonde type)
  - _self_

data: ???              # a file, a folder, a glob, or a list of them
kind: qc               # what a folder gives: qc | avaps_d | both | level2 (pydropsonde Level_2)
prefer: qc             # a sonde described by a QC and a D file (same sonde id and launch time
                       # within 60 s) is retrieved once, from this one: qc | avaps_d
fall_source: hydrostatic  # z' from: hydrostatic (ASPEN's: a QC file's dz follows alt; other
                       # files -(R T_v / g) d ln p / dt) | gps (d gpsalt / dt) | file (as stored)
sonde_params: null     # D files carry no m, A, CD: e.g. {mass_kg: 0.32, chute_area_m2: 0.09, drag_coef: 0.61}

derivatives:
  period_s: 5.0        # half-response period of the smoothing spline of the GPS track (s)
  max_gap_s: 2.0       # a longer dropout starts a new spline segment
noise:
  vz_sigma_ms: auto    # noise of z' (1 sigma, m/s): auto = estimated per file from the residual
                       # of vz about its spline (dropjax/retrieve/uncertainty.py), or a number
uncertainty:
  scatter_sd_log_cd: auto  # one sonde's drag scatter about the law (SD in log CD): auto = the
                       # drag_law.yaml's model.prediction, else 0.064 (the loop on HALO 2024)
  p_sigma_pa: 40.0     # sensor pressure bias, 1 sigma (Vaisala RD41: 0.4 hPa)
  t_sigma_k: 0.2       # sensor temperature bias, 1 sigma (Vaisala RD41: 0.2 K)
checks:
  fall_time: quadrature  # fall-time closure: quadrature (T = sum dz / V_law at terminal speed,
                       # free) | replay (flown by the replay's RK4; minutes for 1,000 sondes) | none
grid:
  dz_m: 10.0           # gridded.nc: the common altitude grid (pydropsonde Level 3 uses 10 m)
  max_gap_m: 50.0      # gaps in a sonde's record longer than this stay NaN on the grid
samples:
  skip_start_s: 10.0   # first seconds of the vz record left out (ASPEN's filter edge)
  min_fall_speed: 2.0  # m/s
  min_samples: 50
  humidity: dry        # density of the drag law: dry (ASPEN's p / (287.0 T)) | moist
  spike_sigma: 6.0     # z' samples more than this many noise sigmas (and spike_floor_ms) off
  spike_floor_ms: 0.5  # the spline are GPS spikes, left out (0: keep every sample)

figures: true
figures_max_sondes: 10  # per-sonde figures for the first this many sondes (the batch figure always)
output:
  json: retrieve.json
  folder: sondes       # one CF netCDF per sonde, in this subfolder
  gridded: gridded.nc  # all sondes on the altitude grid, dims (sonde_id, altitude)
  sonde_format: netcdf3  # per-sonde files: netcdf3 (64-bit offset, 4x faster to write: 1,000
                       # sondes) | netcdf4 (HDF5, as pydropsonde writes); both CF, both xarray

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
