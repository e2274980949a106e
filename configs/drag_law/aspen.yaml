# What ASPEN assumes: each file's m, A, CD (replay) or the sonde's (simulate), no Re effect.
kind: aspen
cd_scale: 1.0
beta: 0.0
re_ref: 2.0e5
