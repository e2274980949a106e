# Smooth-flow tunnel coefficients (drive the simulation, as in the paper)
flow: smooth
interp: cubic   # cubic (C2 spline) or linear
table: null     # path to a CSV of the same layout to use instead
table_ensemble: null  # K: member K of the table ensemble (dropjax/aero_ensemble.py; 0 = the shipped table)
