"""The closed loop between the fall model and measured falls (``dropjax-loop``).

Public API:

* :func:`run_loop` (files, folders, globs) and :func:`run_loop_on_samples` (prepared samples)
  -> the report of the stepwise selection of effects (pairs, backward steps, the w prior)
  by cross-validation by sonde;
* :class:`LoopSettings` (:class:`FeatureSettings`, :class:`EffectSettings`,
  :class:`CriterionSettings`), :class:`LoopError`;
* :data:`EFFECTS` / :data:`EFFECT_NAMES` (the candidate effects, one :class:`Effect` class
  each), :class:`Model`, :func:`predict`, :func:`fit_model`, :func:`predict_heldout`;
* :func:`build_samples` (features of measured falls: :class:`FallSamples`),
  :func:`horizontal_residual`;
* :func:`write_report_atomic`, :func:`make_figures`;
* ``dropjax.io.synthetic`` (falls with one hidden effect, for tests).

Modules: ``features`` (samples) -> ``effects`` (the candidates and the model) -> ``fit`` ->
``cv`` -> ``select`` -> ``report`` -> ``run``; ``spectra``, ``horizontal``, ``plots``,
``settings``. See ``docs/loop.md``. NumPy/SciPy only; no global state (JAX's x64 flag is
untouched).
"""
from .cv import cross_validate, make_folds
from .effects import EFFECT_NAMES, EFFECTS, Effect, EffectSettings, Model, fit_noise, predict
from .features import FallSamples, FeatureSettings, build_samples, sutherland_mu
from .fit import fit_model, predict_heldout
from .horizontal import horizontal_residual
from .plots import make_figures
from .report import write_report_atomic
from .run import LoopResult, run_loop
from .select import run_loop_on_samples
from .settings import CriterionSettings, LoopError, LoopSettings
from .spectra import residual_spectrum

__all__ = [
    "EFFECTS",
    "EFFECT_NAMES",
    "CriterionSettings",
    "Effect",
    "EffectSettings",
    "FallSamples",
    "FeatureSettings",
    "LoopError",
    "LoopResult",
    "LoopSettings",
    "Model",
    "build_samples",
    "cross_validate",
    "fit_model",
    "fit_noise",
    "horizontal_residual",
    "make_figures",
    "make_folds",
    "predict",
    "predict_heldout",
    "residual_spectrum",
    "run_loop",
    "run_loop_on_samples",
    "sutherland_mu",
    "write_report_atomic",
]
