# Grid-turbulence tunnel coefficients (tested 15-75 deg, symmetric assumed)
flow: turbulent
interp: cubic
table: null
table_ensemble: null  # K: member K of the table ensemble (dropjax/aero_ensemble.py; 0 = the shipped table)
