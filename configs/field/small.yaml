# Reduced field for development and tests: all 120 heights (600 m), 8,192 steps x 0.1 s (13.7 min,
# long enough for a 600 m fall at ~12 m/s), fast Cholesky synthesis (a few seconds on 2 cores).
# field.method=pod gives the reference synthesis of the same target (~15 s).
_target_: dropjax.windfield.FieldConfig
nz: 120
dz: 5.0
nt: 8192
dt: 0.1
z0: 0.08
ustar: 2.05
latitude: 15.0
decay: [10.0, 6.5, 3.0]
decay_uw: null
cospec_a: 0.4
cospectrum: solari_piccardo   # solari_piccardo (default, an assumption: docs/windfield.md) | kaimal
method: fast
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
