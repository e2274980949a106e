# The mini sonde with ASPEN's setting (constants.SONDES); geometry as the paper's sonde.
preset: mini
mass: 0.158
area: 0.0400
cd: 0.61
half_length: 0.2045
diameter: 0.0686
height: 0.4089
