"""The wind-field configuration: one frozen dataclass, validated on construction.

The defaults are the paper's field (Li & Miller 2013, Sect. 3.2): 120 heights 5 m apart
(5 ... 600 m), 65,536 steps of 0.1 s (1.8 h), three components, Davenport decays 10 / 6.5 / 3.
The roughness length, friction velocity and latitude are our choice (see `docs/windfield.md`):
with ESDU 85020 they give a mean speed of 21.2 -> 45.7 m/s and a longitudinal turbulence
intensity of 21.3 % -> 11.2 % between 5 m and 600 m, close to the paper's Fig. 10.
"""
from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass

METHODS = ("pod", "fast")
COSPECTRA = ("solari_piccardo", "kaimal")
DTYPES = ("float32", "float64")
EARTH_OMEGA = 7.2921e-5  # rad/s


def _bad(name, value, need):
    raise ValueError(f"FieldConfig.{name} must be {need}, got {name}={value!r}")


@dataclass(frozen=True)
class FieldConfig:
    """Settings of one pseudo-stochastic wind field (heights x time, components u, v, w).

    **Arguments:**

    - `nz`, `dz`: number of heights and their spacing (m); heights are `dz * (k + 1)`.
    - `nt`, `dt`: number of time steps (even) and the step (s).
    - `z0`: roughness length (m) of the log-law mean profile and of ESDU 85020.
    - `ustar`: friction velocity (m/s).
    - `latitude`: degrees; sets the Coriolis parameter f and the ESDU boundary-layer depth
      h = u* / (6 f); the top height must lie below h / 2.
    - `decay`: Davenport coherence decays (C_u, C_v, C_w), coh = exp(-C f dz / U_mean).
    - `decay_uw`: decay of the u-w cross-coherence between heights; `None` means
      (C_u + C_w) / 2, i.e. the geometric mean of the u and w coherences.
    - `cospec_a`: coefficient a of the u-w point coherence gamma0 / (1 + a (f L_u / U)^2)
      (Solari-Piccardo co-spectrum only).
    - `cospectrum`: shape of the u-w co-spectrum, both scaled to the ESDU flux <u'w'>:
      `"solari_piccardo"` (default; Solari & Piccardo 2001 type point coherence, an assumption:
      its source could not be checked here; tail n^-11/3) or `"kaimal"` (Kaimal et al. 1972,
      -n Co / u*^2 = 14 f / (1 + 9.6 f)^2.4, f = n z / U; tail n^-2.4). See `spectra.py`.
    - `method`: `"pod"` (eigendecomposition at every frequency, the paper's method) or
      `"fast"` (Cholesky factors, exact at low frequencies and at anchors, interpolated
      in log-frequency between anchors).
    - `seed`: seed of the random phases; the same seed and method give the same field.
    - `dtype`: `"float32"` or `"float64"` (the latter needs `jax_enable_x64`).
    - `chunk`: frequencies factorised per step (memory / speed trade-off; the field does
      not depend on it).
    - `anchor_every`: fast method: frequency bins between Cholesky anchors.
    - `anchor_dlogf`: fast method: largest step in ln(f) between anchors; every bin below
      `anchor_every / anchor_dlogf` is factorised exactly.
    - `psd_tol`: largest negative eigenvalue, relative to the largest, that is treated as the
      model's own low-frequency inconsistency and clipped to 0 (see `coherence.py`); worse
      raises `NotPositiveDefiniteError` naming the frequency.
    - `match_power`: scale each series' power in each frequency band (>= 16 bins, >= 1/10
      decade) to the resolved target, so that realised variances equal it exactly
      (see `matching.py`).
    - `max_memory_gb`: refuse a field whose estimated peak memory exceeds this.
    - `lapack_threads`: OpenBLAS threads during the synthesis (restored after; `None` leaves
      them alone). One thread is much faster for these small matrices on a busy machine
      (see `threads.py`).
    - `progress`: a `dropjax.progress` bar (tqdm, on a terminal only) when generation takes more than 1 s.
    """

    nz: int = 120
    dz: float = 5.0
    nt: int = 65536
    dt: float = 0.1
    z0: float = 0.08
    ustar: float = 2.05
    latitude: float = 15.0
    decay: tuple = (10.0, 6.5, 3.0)
    decay_uw: float | None = None
    cospec_a: float = 0.4
    cospectrum: str = "solari_piccardo"
    method: str = "pod"
    seed: int = 0
    dtype: str = "float32"
    chunk: int = 256
    anchor_every: int = 64
    anchor_dlogf: float = 0.05
    psd_tol: float = 1e-3
    match_power: bool = True
    max_memory_gb: float = 8.0
    lapack_threads: int | None = 1
    progress: bool = True

    def __post_init__(self):
        decay = self.decay
        if isinstance(decay, (int, float, str)) or len(tuple(decay)) != 3:
            _bad("decay", decay, "three numbers (C_u, C_v, C_w)")
        object.__setattr__(self, "decay", tuple(float(c) for c in decay))
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            _bad("seed", self.seed, "a whole number >= 0")
        for name in ("nz", "nt", "chunk", "anchor_every"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value <= 0:
                _bad(name, value, "a positive integer")
        if self.lapack_threads is not None and (isinstance(self.lapack_threads, bool) or not
                                                isinstance(self.lapack_threads, int)
                                                or self.lapack_threads <= 0):
            _bad("lapack_threads", self.lapack_threads, "a positive integer or None")
        if self.nt < 8 or self.nt % 2:
            _bad("nt", self.nt, "even and >= 8")
        for name in ("dz", "dt", "z0", "ustar", "cospec_a", "anchor_dlogf", "psd_tol",
                     "max_memory_gb"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) \
                    or not math.isfinite(value) or value <= 0:
                _bad(name, value, "a positive number")
        if not all(math.isfinite(c) and c > 0 for c in self.decay):
            _bad("decay", self.decay, "> 0 for each of u, v, w")
        if self.decay_uw is not None and not (math.isfinite(self.decay_uw) and self.decay_uw > 0):
            _bad("decay_uw", self.decay_uw, "> 0 or None")
        if not 0.0 < abs(self.latitude) <= 90.0:
            _bad("latitude", self.latitude, "in (0, 90] degrees in magnitude")
        if self.cospectrum not in COSPECTRA:
            _bad("cospectrum", self.cospectrum, f"one of {COSPECTRA}")
        if self.method not in METHODS:
            _bad("method", self.method, f"one of {METHODS}")
        if self.dtype not in DTYPES:
            _bad("dtype", self.dtype, f"one of {DTYPES}")
        if self.z0 >= self.dz:
            _bad("z0", self.z0, f"below the first height dz={self.dz}")
        top, h = self.nz * self.dz, self.boundary_layer_depth
        if top >= 0.5 * h:
            raise ValueError(
                f"FieldConfig: top height nz*dz={top} m must lie below h/2 = {0.5 * h:.1f} m, "
                f"where the ESDU flux -u*^2 (1 - 2z/h) changes sign (h = ustar/(6 f), "
                f"ustar={self.ustar}, latitude={self.latitude})")
        need = estimate_bytes(self)
        if need > self.max_memory_gb * 2**30:
            raise ValueError(
                f"FieldConfig: estimated peak memory {need / 2**30:.2f} GiB ({need} bytes) for "
                f"nz={self.nz}, nt={self.nt}, dtype={self.dtype}, chunk={self.chunk} exceeds "
                f"max_memory_gb={self.max_memory_gb}; reduce nz, nt or chunk")

    @property
    def coriolis(self) -> float:
        """Coriolis parameter f = 2 Omega sin(latitude), 1/s (magnitude)."""
        return 2.0 * EARTH_OMEGA * math.sin(math.radians(abs(self.latitude)))

    @property
    def boundary_layer_depth(self) -> float:
        """ESDU 85020 boundary-layer depth h = u* / (6 f), m."""
        return self.ustar / (6.0 * self.coriolis)

    @property
    def nfreq(self) -> int:
        """Number of synthesised frequencies k / (nt dt), k = 1 ... nt/2 - 1."""
        return self.nt // 2 - 1

    def to_dict(self) -> dict:
        """The settings as a plain JSON-serialisable dict.

        `cospectrum` is left out at its default ("solari_piccardo"), so that the cache key
        (`cache.config_key` hashes this dict) and the file attributes of every config from
        before the option are unchanged; `FieldConfig(**d)` restores the default.
        """
        d = dataclasses.asdict(self)
        d["decay"] = list(self.decay)
        if d["cospectrum"] == COSPECTRA[0]:
            del d["cospectrum"]
        return d

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), sort_keys=True)

    def replace(self, **changes) -> "FieldConfig":
        return dataclasses.replace(self, **changes)


def estimate_bytes(cfg: FieldConfig) -> int:
    """Estimated peak memory of `generate_field(cfg)` in bytes.

    Counts the spectral coefficients (complex), the inverse-FFT output and workspace, the
    NumPy / xarray copy of the field, and one chunk of cross-spectral matrices with their
    factors and LAPACK workspace (about four matrices of each block).

    **Returns:** an integer number of bytes.
    """
    item = 4 if cfg.dtype == "float32" else 8
    n3 = 3 * cfg.nz
    coeffs = n3 * (cfg.nt // 2 + 1) * 2 * item
    field = n3 * cfg.nt * item
    block = max(cfg.chunk, 2 * cfg.anchor_every) * ((2 * cfg.nz) ** 2 + cfg.nz**2) * item
    return int(coeffs + 4 * field + 4 * block + 64 * 2**20)
