# Li & Miller (2013) alternative model: body rotates in the x-z plane; CD(alpha),
# CL_body(alpha), CT(alpha) from the tunnel tables (group `aero`), inertia (group `inertia`).
name: alternative
cd: ${sonde.cd}   # not used by this model's dynamics; the constant-CD reference for retrievals
