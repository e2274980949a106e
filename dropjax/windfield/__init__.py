"""Pseudo-stochastic wind field (Li & Miller 2013, Sect. 3.2): heights x time, components u, v, w.

Target model: log-law mean, ESDU 85020 standard deviations and length scales, von Karman
auto-spectra, a Solari & Piccardo (2001)-type u-w co-spectrum and Davenport coherence between
heights. Synthesis: POD of the cross-spectral matrix at every frequency (`method="pod"`, the
paper's) or Cholesky factors interpolated between anchors (`method="fast"`). See
`docs/windfield.md`.
"""
from .cache import cache_path, config_key, default_cache_dir, load_or_generate
from .coherence import COHERENCE_FLOOR, davenport, normalized_blocks, spectral_matrix
from .config import FieldConfig, estimate_bytes
from .generate import ALGORITHM_VERSION, fluctuations, generate_field
from .spectra import (SpectralParams, esdu85020, log_law, params_from_config, point_spectra,
                      profiles, von_karman_u, von_karman_vw)
from .synthesis import Grid, NotPositiveDefiniteError, synthesize
from .targets import (frequencies, heights, mean_profile, sigma_profiles, target_coherence,
                      target_spectra, ti_profile, uw_profile)

__all__ = [
    "ALGORITHM_VERSION", "COHERENCE_FLOOR", "FieldConfig", "Grid", "NotPositiveDefiniteError",
    "SpectralParams", "cache_path", "config_key", "davenport", "default_cache_dir", "esdu85020",
    "estimate_bytes",
    "fluctuations", "frequencies", "generate_field", "heights", "load_or_generate", "log_law",
    "mean_profile", "normalized_blocks", "params_from_config", "point_spectra", "profiles",
    "sigma_profiles", "spectral_matrix", "synthesize", "target_coherence", "target_spectra",
    "ti_profile", "uw_profile", "von_karman_u", "von_karman_vw",
]
