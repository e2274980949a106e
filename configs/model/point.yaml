# Point-object model (Hock & Franklin 1999): constant CD, drag only, 3-D translation.
name: point
cd: ${sonde.cd}
