# @package _global_
# Target (e): the drag law CD_eff = CD x cd_scale x (Re / re_ref)^beta of measured sondes,
# fitted through the replay of their falls (jax.grad / jax.jacfwd through every sonde's RK4
# integration in its own measured air and wind), one law per sonde type; writes drag_law.yaml
# (what drag_law=fitted drag_law.file=PATH loads) and compares with the closed-form fit.
#   dropjax-calibrate target=drag_law data=files data.path='HALO/2024*/Level_1/*QC.nc' \
#       target.holdout='[HALO/2020*/Level_1/*QC.nc,P3/2020*/Level_1/*QC.nc]'
target:
  kind: drag_law
  model: point          # point | alternative
  re_ref: 2.0e5
  min_sondes_beta: 5    # a type with fewer sondes gets the scale only (beta = 0)
  holdout: null         # held-out sondes (file | folder | glob | list): scored, never fitted
  per_sonde: false      # also a factor q_s on each sonde's CD (L-BFGS on jax.grad; slower)
  sonde_sd: 0.05        # its prior: ln q_s ~ N(0, sonde_sd^2)
  fall:
    skip_start_s: 10.0
    min_fall_speed: 2.0
    min_samples: 100
    humidity: dry
    dz: 10.0
output:
  drag_law: drag_law.yaml
