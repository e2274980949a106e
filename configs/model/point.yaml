# Point-object model (Hock & Franklin 1999): constant CD, drag only, 3-D translation.
name: point
cd: ${oc.select:sonde.cd,0.61}  # the sonde preset's CD
