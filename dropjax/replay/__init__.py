"""Replay of measured falls: every sonde of a batch flown through its own measured air and wind
in one jitted, vmapped call, compared with what it did, and the drag law fitted through it.

- `build_batch`, `fly`, `ReplayBatch` (`batch.py`): measured datasets -> padded, stacked
  simulator inputs -> trajectories;
- `compare`, `band_table` (`compare.py`): simulated vs measured, per sonde, by height band and
  over the batch;
- `fit_drag_law`, `replay_loss` (`fit.py`): the drag law's scale and Reynolds exponent fitted
  with `jax.grad` through the replay, with a sonde-clustered covariance;
- `fit_types`, `closed_form_fit`, `law_file` (`drag_law.py`): per sonde type, checked against
  the loop's closed-form (steady-fall) fit, written as `drag_law.yaml`.
"""
from .batch import ReplayBatch, build_batch, fly, laws_for, stack
from .compare import band_table, compare
from .drag_law import (agreement, closed_form_fit, fit_types, heldout_report, law_file,
                       type_report)
from .fit import DragLawFit, fit_drag_law, measured_profiles, replay_loss, replay_residuals

__all__ = ["ReplayBatch", "build_batch", "fly", "laws_for", "stack", "compare", "band_table",
           "fit_types", "law_file", "closed_form_fit", "agreement", "type_report",
           "heldout_report", "DragLawFit",
           "fit_drag_law", "measured_profiles", "replay_loss", "replay_residuals"]
