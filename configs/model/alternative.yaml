# Li & Miller (2013) alternative model: body rotates in the x-z plane; CD(alpha),
# CL_body(alpha), CT(alpha) from the tunnel tables (group `aero`), inertia (group `inertia`).
name: alternative
cd: ${oc.select:sonde.cd,0.61}  # the sonde preset's CD; not in this model's dynamics: the retrievals' constant-CD reference
