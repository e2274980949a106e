# Vaisala RD41 with ASPEN's fall-model setting (constants.SONDES); the body geometry of the
# alternative model and its coefficient tables stay the paper sonde's (not measured for RD41).
preset: RD41
mass: 0.320
area: 0.0900
cd: 0.61
half_length: 0.2045
diameter: 0.0686
height: 0.4089
