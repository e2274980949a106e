# The measured wind of one sonde file against height (wind.file=PATH): u, v (ASPEN QC) or
# the GPS sonde velocity (AVAPS D); w: none (0) or aspen (the file's w_wind).
kind: sounding
file: ???
w: none
dz: 10.0            # m, grid spacing
release_from_file: true  # release at the file's first free-fall height with its measured vz
                         # (replaces release.z and release.vz_offset; ensemble.duration is
                         # raised to 1.3 x the measured fall if shorter)
