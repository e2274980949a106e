# dropjax-loop: the closed loop between the fall model and measured falls (docs/loop.md).
#   dropjax-loop data='<file|folder|glob>' [holdout='<file|folder|glob>' | holdout='[a,b]']
# Without holdout, the held-out numbers come from the cross-validation by sonde.
data: ???            # the fitting sondes: a file, a folder, a glob, or a list of them
holdout: null        # optional held-out sondes (same forms); null: cross-validation only
kind: qc             # qc | avaps_d | both (D files need sonde_params)
mixed: keep          # keep | reject: sondes of another type (mass, area, CD) than the most
                     # common one (keep: each sonde flies its own m, A, CD; a drag law per type
                     # where the data ask for it: drag_scale_by_type)
sonde_params: null   # for D files: {mass_kg: 0.32, chute_area_m2: 0.09, drag_coef: 0.61}

baseline:
  density: dry       # dry (ASPEN: p / (R_d T) from the data) | moist | isa | constant
  r_dry: 287.0       # J/kg/K; 287.0 reproduces ASPEN's w_wind exactly (docs/real_data.md sec. 5)
  rho_constant: 1.235
  g: 9.8             # ASPEN's g

samples:
  t_min_s: 0.0              # leave out the first seconds after release
  skip_record_start_s: 10.0 # leave out the first seconds of each sonde's vz record: ASPEN's
                            # filtered dz is +16 m/s off the raw GPS vz there, ~0 after 9 s
  min_fall_speed: 2.0       # m/s; slower samples (splash, surface) are left out
  accel_window_s: 1.0       # d vz / dt window (z'' of Eq. 19)
  block_s: 10.0             # interleaved blocks for the per-sonde pendulum amplitudes
  min_samples: 100          # fewer usable samples: the sonde is listed as rejected
  thin: 1

candidates: [air_density, humidity, drag_scale, drag_vs_reynolds, drag_scale_by_type,
             drag_scale_by_group, vertical_air_motion,
             vertical_acceleration, pendulum, release_transient, gps_noise, sonde_drag_scatter]

posterior:            # NUTS draws of the final model (numpyro: pip install 'dropjax[posterior]')
  samples: 0          # 0: none; e.g. 600 (about a minute for 24 sondes): the report gets a
                      # 'posterior' table (loop SE beside posterior SD) and drag_law.yaml's SEs
                      # are widened to the posterior SDs where those are larger
  warmup: 500
  chains: 2

criterion:
  folds: 5             # K-fold cross-validation by sonde
  z: 2.0               # significance: gain > z standard errors (over sondes)
  min_rel_gain: 0.01   # and > 1 % (mean log MSE ratio)
  one_se: true         # one-standard-error rule by parameter count
  seed: 0
  max_steps: 10
  z_remove: 1.0        # backward step: an effect stays while keeping it gains > 1 SE
  pairs: true          # also try two drag effects at once (each may fail alone, win together)

effects:
  layer_m: 500.0               # vertical_air_motion layers = the w_profile grid (<= 500 m)
  re_ref: 2.0e5                # drag_vs_reynolds reference Reynolds number
  group_by: flight             # drag_scale_by_group: flight (the file's Flight, else the launch
                               # date) | date | platform | project | lot (sonde model + revision)
  w_prior:                     # the batch-mean w(z) a meteorologist expects (docs/loop.md sec. 4)
    sd_ms: 0.3                 # m/s, its SD aloft (mesoscale mean w is a few cm/s)
    surface_m: 1000.0          # m: w = 0 at the sea surface, its SD rising over this height
    length_m: 1000.0           # m: correlation length in height (w varies smoothly)
    column_mean_sd_ms: 0.05    # m/s: its mean over the sampled column (a few cm/s)
    max_z: 3.0                 # a fitted w this many prior SDs off (column mean, surface) is
                               # not accepted: a drag error in disguise
    data_sd_ms: auto           # m/s, one sonde's layer-mean scatter; auto: from the data
  transient_tau_max_s: 60.0
  pendulum_band_hz: [0.1, 0.9]
  pendulum_window_s: 60.0

fit:
  loss: auto           # auto | l2 | huber: Huber's M-estimate resists GPS spikes; auto = huber
                       # for raw D files (kind=avaps_d or both), l2 for ASPEN's filtered QC files
  huber_k: 1.345       # Huber's threshold in robust SDs (1.4826 MAD) of the residual

horizontal: true       # the horizontal residual (sonde velocity vs the lagged wind)
figures: true

hydra:
  callbacks:
    validate:       # every setting checked before Hydra creates the run (or sweep) folder
      _target_: dropjax.validate.ValidateFirst
      check: dropjax.apps.loop.check_settings
      app: dropjax-loop
  run:
    dir: outputs/loop/${now:%Y-%m-%d}/${now:%H-%M-%S}
  sweep:
    dir: multirun/loop/${now:%Y-%m-%d}/${now:%H-%M-%S}
    subdir: ${hydra.job.num}
