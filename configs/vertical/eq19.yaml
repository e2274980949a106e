# Paper Eq. 19: w = z' + sqrt(2 m (z'' + g) / (rho A CD))
method: eq19
derivatives: simulated  # z', z'': simulated, fd (backward differences of the 2 Hz heights) or spline (their smoothing spline)
cd: alpha               # alpha: CD(alpha) along the fall (simulation truth); const: 0.61
