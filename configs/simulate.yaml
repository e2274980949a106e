# dropjax-simulate: root config. Pick groups on the command line, e.g.
#   dropjax-simulate model=point inertia=I2 ensemble=paper
defaults:
  - model: alternative
  - inertia: I1
  - aero: smooth
  - ensemble: small
  - wind: field        # the turbulent field of group `field`; loglaw|uniform|shear: trajectories only
  - field: small
  - retrieval: find1   # the horizontal retrieval written to profiles.nc (all are scored)
  - vertical: eq19     # the vertical-wind retrieval written to profiles.nc (all are scored)
  - sonde: paper       # paper | RD41 | mini | NOAA-HRD (dropjax/constants.py SONDES)
  - air: constant      # constant (the paper) | isa | sounding (air.file=PATH)
  - drag_law: paper    # paper | aspen | fitted (drag_law.file=PATH): CD x cd_scale x (Re/re_ref)^beta
  - _self_
  - experiment: null   # bundles of pinned overrides, e.g. experiment=paper (applied last)

integrator:
  dt: 0.05            # s, classical RK4 step (paper)
  save_dt: 0.5        # s, saved samples (2 Hz); a whole multiple of dt
  precision: float64  # float64 or float32

release:
  z: 600.0            # m, release height (top of the paper's field)
  vz_offset: null     # m/s, initial vertical velocity relative to the air; null = still-air terminal speed
  alpha0_deg: 0.0     # initial angle of attack (alternative model)

observations:
  positions_only: false  # true: only 2 Hz positions exist (no simulated z', z'', CD)

composite:
  n_bins: 100         # height bins of
  width: 6.0          # m (NOTES section 5)

compare_models: false # also run the other motion model on the same releases (max_model_difference_ms)
figures: true
cache_dir: null       # wind-field cache; null = $DROPJAX_CACHE_DIR or ~/.cache/dropjax

output:
  trajectories: trajectories.nc

hydra:
  callbacks:
    validate:       # every setting checked before Hydra creates the run (or sweep) folder
      _target_: dropjax.validate.ValidateFirst
      check: dropjax.apps.simulate.check_settings
      app: dropjax-simulate
    aggregate:      # writes comparison.{json,md} at the end of a -m sweep
      _target_: dropjax.apps.aggregate.AggregateSweep
