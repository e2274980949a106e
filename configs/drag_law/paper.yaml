# The paper's (and Hock & Franklin's) constant drag coefficient: CD_eff = CD x cd_scale.
kind: paper
cd_scale: 1.0
beta: 0.0           # CD_eff = CD x cd_scale x (Re / re_ref)^beta; 0 = no Reynolds effect
re_ref: 2.0e5
