# A measured sounding: p, T, RH against height from an ASPEN QC or AVAPS D file
# (air.file=PATH), resampled once onto a regular height grid.
kind: sounding
file: ???
humidity: dry       # dry (ASPEN's density p / (287.0 T)) or moist (p, T, RH)
dz: 10.0            # m, grid spacing
g: 9.8              # m s^-2
