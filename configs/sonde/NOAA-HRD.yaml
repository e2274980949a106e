# The NOAA HRD setting (constants.SONDES); geometry as the paper's sonde.
preset: NOAA-HRD
mass: 0.430
area: 0.0900
cd: 0.63
half_length: 0.2045
diameter: 0.0686
height: 0.4089
