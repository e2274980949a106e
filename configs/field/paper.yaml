# The paper's field (Li & Miller 2013, Sect. 3.2): 120 heights x 5 m, 65,536 steps x 0.1 s (1.8 h),
# POD synthesis (the paper's method). z0, ustar and latitude are our choice: with ESDU 85020 they
# give U = 21.2 -> 45.7 m/s and sigma_u / U = 21.3 % -> 11.2 % from 5 m to 600 m (paper Fig. 10).
# See docs/windfield.md. Override e.g. field.method=fast, field.seed=3.
_target_: dropjax.windfield.FieldConfig
nz: 120
dz: 5.0
nt: 65536
dt: 0.1
z0: 0.08
ustar: 2.05
latitude: 15.0
decay: [10.0, 6.5, 3.0]
decay_uw: null
cospec_a: 0.4
cospectrum: solari_piccardo   # solari_piccardo (default, an assumption: docs/windfield.md) | kaimal
method: pod
seed: 0
dtype: float32
chunk: 256
anchor_every: 64
anchor_dlogf: 0.05
psd_tol: 0.001
match_power: true
max_memory_gb: 8.0
lapack_threads: 1     # OpenBLAS threads during synthesis (null: leave alone); see threads.py
progress: true
