# Li & Miller (2013)'s sonde; mass derived from their I1 (dropjax/constants.py SONDES)
preset: paper
mass: 0.35          # kg
area: 0.0676        # m^2, reference area of the coefficients
cd: 0.61            # constant-CD fall law (Hock & Franklin); the point model's CD
half_length: 0.2045 # m, torque arm
diameter: 0.0686    # m, body cylinder (inertia cases)
height: 0.4089      # m
