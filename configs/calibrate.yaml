# dropjax-calibrate: fit the drag coefficient to (pseudo-)observations by jax.grad through
# the whole RK4 ensemble. Pick groups on the command line, e.g.
#   dropjax-calibrate                                  # target=scalar: point-model CD, synthetic drops
#   dropjax-calibrate target=table                     # alternative model's CD(alpha) table (31 knots)
#   dropjax-calibrate target=mass_ratio data=files data.path='/data/*QC.nc'   # m/(CD A) of real sondes
#   dropjax-calibrate target=sensitivity               # d(profile)/d(inertia), d(profile)/d(CD knots)
#   dropjax-calibrate optimizer=adam data=files data.path=trajectories.nc
# Groups live in configs/calibrate/ (target, data, optimizer); the experiment (`sim`) composes
# dropjax-simulate's groups (model@sim.model=alternative, sonde@sim.sonde=RD41, ...). Targets
# set the model and the experiment they need (under `sim`); the command line overrides any of it.
defaults:
  # the experiment: dropjax-simulate's groups, composed under `sim`
  - /model@sim.model: point      # the point model's CD: sim.model.cd (its truth: target.truth)
  - /inertia@sim.inertia: I1
  - /aero@sim.aero: smooth
  - /wind@sim.wind: loglaw       # or sim.wind.kind=gusts (simconfig: log law + smooth gusts)
  - /sonde@sim.sonde: paper
  - /air@sim.air: constant
  - _self_                       # after the sim groups (sim.model.cd below), before the targets
  # the calibration's own groups (configs/calibrate/, found through hydra.searchpath below)
  - optimizer: lbfgs
  - data: synthetic
  - target: scalar

hydra:
  searchpath:
    - pkg://dropjax.configs.calibrate   # target, data, optimizer (a package: works from a wheel)
  callbacks:
    validate:       # every setting checked before Hydra creates the run (or sweep) folder
      _target_: dropjax.validate.ValidateFirst
      check: dropjax.apps.calibrate.check_settings
      app: dropjax-calibrate

# The rest of the experiment, with the keys of dropjax-simulate's config
# (dropjax.simconfig.build_simulation). These repeat simulate.yaml's values where they agree
# because dropjax-simulate keeps them in its root config, not in groups (nothing to compose);
# the ensemble differs on purpose (20 drops within 190 s, 60 s each: a 600 m fall takes ~50 s).
# release.alpha0_spread_deg: initial tilts spread evenly over alpha0 +- spread, per drop.
sim:
  model:
    cd: ${sim.sonde.cd}  # the sonde preset's CD (model/*.yaml selects a root `sonde` node)
  ensemble:
    n_drops: 20
    duration: 60.0      # s; a 600 m fall takes ~50 s, so every sonde lands inside the window
    t_first: 0.0
    t_last: 190.0
  integrator:
    dt: 0.05
    save_dt: 0.5
    precision: float64
  release:
    z: 600.0
    vz_offset: null     # null: still-air terminal speed of sim.model.cd (point) or CD(0) (alternative)
    alpha0_deg: 0.0
    alpha0_spread_deg: 0.0

checkpoint: true        # jax.checkpoint per saved sample: bounded reverse-mode memory
output:
  json: calibration.json
  loss_curve: loss_curve.csv
  figures: true         # loss_curve.png, and table_fit.png for target=table
