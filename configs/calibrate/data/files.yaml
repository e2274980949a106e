# Observations from files. target=scalar/table: a trajectories.nc in dropjax-simulate's
# layout (CF trajectories: x y z vx vy vz on (trajectory, obs), time_since_release,
# release_time, landing_time; the older (drop, time) layout is read too).
# target=mass_ratio: ASPEN QC files (a path, a folder or a glob), read with dropjax.io.read_qc.
kind: files
path: ???
experiment: file     # file: the experiment (wind, air, sonde, release height and speed, ...) is
                     # the one the file was simulated in (its attributes dropjax_config,
                     # release_z_m, vz_offset_ms; refused without them); config: the one under
                     # sim (a file written elsewhere); sim.model is always the calibrated model
sigma_pos: 1.0       # m, assumed observation errors
sigma_vel: 0.2       # m/s
sample_stride: 1     # keep every k-th sample
