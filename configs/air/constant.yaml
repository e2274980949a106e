# One density everywhere: the paper's setup (its wind tunnel's density).
kind: constant
rho: 1.235          # kg m^-3
mu: 1.789e-5        # Pa s (Sutherland at 288.15 K); used only by a drag law with a Reynolds factor
g: 9.8              # m s^-2 (the paper's and ASPEN's)
