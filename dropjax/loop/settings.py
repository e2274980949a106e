"""Settings of a loop run, their checks, and the loop's error: the loop group's typed
settings, read from the app's config by `settings_from_config`."""
from __future__ import annotations

import math
from dataclasses import dataclass

from ..validate import Checker, ConfigError, lookup, plain
from .effects import EFFECT_NAMES, EFFECTS, EffectSettings
from .features import GROUP_KEYS, FeatureSettings

__all__ = ["DENSITIES", "KINDS", "MIXED", "CriterionSettings", "LoopError", "LoopSettings",
           "settings_from_config"]

DENSITIES = ("dry", "moist", "isa", "constant")
KINDS = ("qc", "avaps_d", "both")
MIXED = ("reject", "keep")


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


def _loss(plain: dict) -> str:
    """`fit.loss`, with 'auto' resolved: Huber's for raw D files (their GPS spikes), least
    squares for ASPEN's filtered QC files."""
    loss = str(plain.get("fit", {}).get("loss", "auto"))
    if loss == "auto":
        return "huber" if plain.get("kind") in ("avaps_d", "both") else "l2"
    return loss


class _Reader:
    """Numbers of the loop's config read into a `Checker`: signs and ranges are the loop's
    own rules (`LoopSettings.problems`), so any finite number is taken here."""

    def __init__(self, ck: Checker):
        self.ck = ck

    def num(self, key):
        return self.ck.number(key, positive=False)

    def whole(self, key, default: int):
        x = self.num(key)
        return int(x) if math.isfinite(x) else default  # NaN: refused by the Checker already

    def auto(self, key):
        """'auto' (or null): None, the loop estimates it."""
        v = lookup(self.ck.cfg, key, "auto")
        return None if v in (None, "auto") else self.ck.number(key)


def _band(ck: Checker) -> tuple:
    band = ck.cfg.get("effects", {}).get("pendulum_band_hz")
    try:
        band = tuple(float(x) for x in band)
        if len(band) != 2:
            raise ValueError
    except (TypeError, ValueError):
        ck.errors.append(f"effects.pendulum_band_hz = {band!r}: must be [low, high] in Hz")
        band = EffectSettings().pendulum_band_hz
    return band


def _features(r: _Reader) -> FeatureSettings:
    num, whole = r.num, r.whole
    return FeatureSettings(
        t_min_s=num("samples.t_min_s"), skip_record_start_s=num("samples.skip_record_start_s"),
        min_fall_speed=num("samples.min_fall_speed"),
        accel_window_s=num("samples.accel_window_s"), block_s=num("samples.block_s"),
        r_dry=num("baseline.r_dry"), rho_constant=num("baseline.rho_constant"),
        min_samples=whole("samples.min_samples", FeatureSettings.min_samples),
        thin=whole("samples.thin", FeatureSettings.thin))


def _effects(r: _Reader, band: tuple) -> EffectSettings:
    num, cfg = r.num, r.ck.cfg
    return EffectSettings(g=num("baseline.g"), layer_m=num("effects.layer_m"),
                          re_ref=num("effects.re_ref"),
                          group_by=str(r.ck.choice("effects.group_by", GROUP_KEYS, "flight")),
                          w_prior_sd_ms=num("effects.w_prior.sd_ms"),
                          w_prior_surface_m=num("effects.w_prior.surface_m"),
                          w_prior_length_m=num("effects.w_prior.length_m"),
                          w_prior_column_mean_sd_ms=num("effects.w_prior.column_mean_sd_ms"),
                          w_prior_max_z=num("effects.w_prior.max_z"),
                          w_data_sd_ms=r.auto("effects.w_prior.data_sd_ms"),
                          transient_tau_max_s=num("effects.transient_tau_max_s"),
                          pendulum_band_hz=band,
                          pendulum_window_s=num("effects.pendulum_window_s"),
                          loss=_loss(cfg),
                          huber_k=num("fit.huber_k") if "fit" in cfg else 1.345)


def _criterion(r: _Reader) -> CriterionSettings:
    num, whole, dc, c = r.num, r.whole, CriterionSettings, r.ck.cfg.get("criterion", {})
    return CriterionSettings(folds=whole("criterion.folds", dc.folds), z=num("criterion.z"),
                             min_rel_gain=num("criterion.min_rel_gain"),
                             one_se=bool(c.get("one_se")),
                             seed=whole("criterion.seed", dc.seed),
                             max_steps=whole("criterion.max_steps", dc.max_steps),
                             pairs=bool(c.get("pairs", True)),
                             z_remove=num("criterion.z_remove"))


def settings_from_config(cfg) -> LoopSettings:
    """Validated :class:`LoopSettings` from the Hydra config of `dropjax-loop`.

    **Arguments:** `cfg`: the app's config (a DictConfig or a plain dict).

    **Returns:** the settings. Raises `dropjax.validate.ConfigError` listing every bad
    setting (named with its value): data missing, numbers that are not numbers, unknown
    choices, and the loop's own rules (``LoopSettings.problems``).
    """
    c = plain(cfg)
    ck = Checker(c)
    if c.get("data") in (None, "???"):
        ck.errors.append("data is required: data='<file | folder | glob>'")
    ck.choice("kind", KINDS)
    ck.choice("mixed", MIXED)
    r = _Reader(ck)
    band = _band(ck)
    feats = _features(r)
    effs = _effects(r, band)
    crit = _criterion(r)
    st = LoopSettings(features=feats, effects=effs, criterion=crit,
                      base_density=str(c.get("baseline", {}).get("density")),
                      candidates=tuple(str(x) for x in (c.get("candidates") or ())),
                      horizontal=bool(c.get("horizontal")),
                      posterior_samples=r.whole("posterior.samples", 0),
                      posterior_warmup=r.whole("posterior.warmup", 500),
                      posterior_chains=r.whole("posterior.chains", 2))
    ck.errors += st.problems()
    ck.errors += _count_and_sonde_errors(c)
    ck.fail_if_any()
    return st


def _count_and_sonde_errors(plain: dict) -> list[str]:
    """`criterion.max_steps` a whole number >= 0 (-1 was accepted) and the
    sonde settings given by hand (`sonde_params`, in the range of real sondes: a negative mass
    flew inside the batch)."""
    from .. import sanity

    out = []
    v = lookup(plain, "criterion.max_steps")
    if v is not None and (isinstance(v, bool) or not isinstance(v, (int, float))
                          or v != int(v) or v < 0):
        out.append(f"criterion.max_steps = {v!r}: must be a whole number >= 0 (the most "
                   "steps of the stepwise selection)")
    return out + sanity.sonde_params_errors(plain.get("sonde_params"))
