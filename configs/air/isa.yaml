# The ISA / US Standard Atmosphere 1976 (geometric heights), evaluated at every RK4 stage.
kind: isa
g: 9.8              # m s^-2
