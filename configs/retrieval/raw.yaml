# Horizontal wind retrieval written to profiles.nc: raw u = x'; find1 Hock & Franklin; find2 paper Eq. 15
method: raw
derivatives: simulated  # x', x'': simulated, fd (backward differences of the 2 Hz samples) or spline (their smoothing spline)
filter_scale_m: 60.0  # FOL87 spline filter scale (m) for the filtered TI scores; 0 = off
