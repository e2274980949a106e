# The measured wind of one sonde file against height (wind.file=PATH): u, v (ASPEN QC) or
# the GPS sonde velocity (AVAPS D); w: none (0) or aspen (the file's w_wind).
kind: sounding
file: ???
w: none
dz: 10.0            # m, grid spacing
