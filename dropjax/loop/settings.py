"""Settings of a loop run, their checks, and the loop's error."""
from __future__ import annotations

from dataclasses import dataclass

from ..simconfig import ConfigError
from .effects import EFFECT_NAMES, EFFECTS, EffectSettings
from .features import FeatureSettings

__all__ = ["DENSITIES", "CriterionSettings", "LoopError", "LoopSettings"]

DENSITIES = ("dry", "moist", "isa", "constant")


class LoopError(ConfigError):
    """The loop cannot run (no usable sonde, a bad setting); the message says why. A
    ``dropjax.simconfig.ConfigError``, so that every app reports it the same way."""


@dataclass(frozen=True)
class CriterionSettings:
    """The selection criterion (``docs/loop.md`` sec. 5)."""

    folds: int = 5
    z: float = 2.0
    min_rel_gain: float = 0.01   # minimum mean log MSE ratio (1 % less squared error)
    one_se: bool = True
    seed: int = 0
    max_steps: int = 10
    z_remove: float = 1.0        # backward step: an effect stays while keeping it gains more
    #   than z_remove SE (below the z to enter: the usual hysteresis against cycling)
    pairs: bool = True           # also try two drag effects added together (an interaction:
    #   a Reynolds law and a law per type may each fail alone and win together)


@dataclass(frozen=True)
class LoopSettings:
    """Everything a loop run reads besides the data."""

    features: FeatureSettings = FeatureSettings()
    effects: EffectSettings = EffectSettings()
    criterion: CriterionSettings = CriterionSettings()
    base_density: str = "dry"
    candidates: tuple = EFFECT_NAMES
    horizontal: bool = True
    # NUTS draws of the final model (dropjax.loop.posterior; 0: none, numpyro needed else):
    # the drag law's SEs are widened to the posterior SDs where those are larger
    posterior_samples: int = 0
    posterior_warmup: int = 500
    posterior_chains: int = 2

    def problems(self) -> list[str]:
        """Every bad setting, named with its value (empty when all are good)."""
        errs = []
        if self.base_density not in DENSITIES:
            errs.append(f"baseline.density = {self.base_density!r}: choose one of "
                        f"{list(DENSITIES)}")
        bad = [c for c in self.candidates if c not in EFFECTS]
        if bad:
            errs.append(f"candidates: unknown {bad}; known: {list(EFFECT_NAMES)}")
        if not 0 < self.effects.layer_m <= 500:
            errs.append(f"effects.layer_m = {self.effects.layer_m}: must be in (0, 500] m "
                        "(the w_profile grid is at most 500 m)")
        if self.posterior_samples < 0 or self.posterior_warmup < 1 or self.posterior_chains < 1:
            errs.append(f"posterior: samples = {self.posterior_samples}, warmup = "
                        f"{self.posterior_warmup}, chains = {self.posterior_chains}: samples "
                        ">= 0 (0: no sampling), warmup and chains >= 1")
        elif self.posterior_samples > 0:
            import importlib.util

            if importlib.util.find_spec("numpyro") is None:
                errs.append(f"posterior.samples = {self.posterior_samples}: sampling the final "
                            "model needs numpyro (pip install 'dropjax[posterior]'); "
                            "posterior.samples=0 skips it")
        e = self.effects
        for key, v, lo_, hi_ in (("effects.w_prior.sd_ms", e.w_prior_sd_ms, 1e-3, 5.0),
                                 ("effects.w_prior.surface_m", e.w_prior_surface_m, 1.0, 2e4),
                                 ("effects.w_prior.length_m", e.w_prior_length_m, 10.0, 1e5),
                                 ("effects.w_prior.column_mean_sd_ms",
                                  e.w_prior_column_mean_sd_ms, 1e-3, 5.0),
                                 ("effects.w_prior.max_z", e.w_prior_max_z, 0.5, 1e3)):
            if not lo_ <= v <= hi_:
                errs.append(f"{key} = {v}: must be in [{lo_:g}, {hi_:g}]")
        if e.w_data_sd_ms is not None and not 1e-3 <= e.w_data_sd_ms <= 5.0:
            errs.append(f"effects.w_prior.data_sd_ms = {e.w_data_sd_ms}: must be 'auto' or in "
                        "[0.001, 5] m/s")
        if self.effects.loss not in ("l2", "huber"):
            errs.append(f"fit.loss = {self.effects.loss!r}: choose 'auto', 'l2' or 'huber'")
        if not self.effects.huber_k > 0:
            errs.append(f"fit.huber_k = {self.effects.huber_k}: must be > 0")
        if self.criterion.folds < 2:
            errs.append(f"criterion.folds = {self.criterion.folds}: need at least 2")
        if self.criterion.z < 0:
            errs.append(f"criterion.z = {self.criterion.z}: must be >= 0")
        if not 0 <= self.criterion.z_remove <= max(self.criterion.z, 0):
            errs.append(f"criterion.z_remove = {self.criterion.z_remove}: must be in [0, "
                        f"criterion.z] (an effect must be easier to keep than to add)")
        if self.effects.re_ref <= 0:
            errs.append(f"effects.re_ref = {self.effects.re_ref}: must be > 0")
        lo, hi = self.effects.pendulum_band_hz
        if not 0 < lo < hi:
            errs.append(f"effects.pendulum_band_hz = {self.effects.pendulum_band_hz}: need "
                        "0 < low < high")
        f = self.features
        for key, v in (("baseline.r_dry", f.r_dry), ("baseline.rho_constant", f.rho_constant),
                       ("baseline.g", self.effects.g)):
            if not v > 0:
                errs.append(f"{key} = {v}: must be > 0")
        if f.thin < 1:
            errs.append(f"samples.thin = {f.thin}: must be a whole number >= 1 (every thin-th "
                        "sample is kept)")
        if f.min_samples < 1:
            errs.append(f"samples.min_samples = {f.min_samples}: must be >= 1")
        if f.min_fall_speed < 0 or f.t_min_s < 0 or f.skip_record_start_s < 0:
            errs.append("samples.min_fall_speed, samples.t_min_s and "
                        "samples.skip_record_start_s must be >= 0")
        if self.features.block_s <= 0 or self.features.accel_window_s <= 0:
            errs.append("samples.block_s and samples.accel_window_s must be > 0")
        if self.effects.pendulum_window_s < 2 * self.features.block_s:
            errs.append(f"effects.pendulum_window_s = {self.effects.pendulum_window_s} must be "
                        f">= 2 * samples.block_s = {2 * self.features.block_s} (each window needs "
                        "samples of both block parities)")
        return errs

    def validate(self) -> None:
        """Raise :class:`LoopError` listing every bad setting (:meth:`problems`)."""
        errs = self.problems()
        if errs:
            raise LoopError("; ".join(errs))
