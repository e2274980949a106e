"""Replay of measured falls: every sonde of a batch flown through its own measured air and wind
in one jitted, vmapped call, compared with what it did, and the drag law fitted through it.

- `build_batch`, `fly`, `ReplayBatch` (`batch.py`): measured datasets -> padded, stacked
  simulator inputs -> trajectories;
- `compare`, `band_table` (`compare.py`): simulated vs measured, per sonde, by height band and
  over the batch;
- `fit_drag_law`, `replay_loss` (`fit.py`): the drag law's scale and Reynolds exponent fitted
  with `jax.grad` through the replay, with a sonde-clustered covariance.
"""
from .batch import ReplayBatch, build_batch, fly, laws_for, stack
from .compare import band_table, compare
from .fit import DragLawFit, fit_drag_law, measured_profiles, replay_loss, replay_residuals

__all__ = ["ReplayBatch", "build_batch", "fly", "laws_for", "stack", "compare", "band_table",
           "DragLawFit", "fit_drag_law", "measured_profiles", "replay_loss", "replay_residuals"]
