"""The simulated ensemble a calibration compares with its observations.

Its own module because both sides need it: `objective` simulates with the iterate,
`observations.synthetic_observations` with the true parameters; neither imports the other
for it (no import circle).
"""
from __future__ import annotations

from .. import integrate


def simulate(model, params, wind, release_times, release, dt, n_inner, n_save, interp="cubic",
             checkpoint=False) -> integrate.Trajectory:
    """The ensemble: `integrate.simulate_ensemble` when the release is shared by all drops;
    `integrate.simulate_ensemble_per_drop` when `release` holds per-drop arrays (e.g. a
    different initial tilt `alpha0` per drop). Same arguments as `simulate_ensemble`.

    **Returns:** `Trajectory` with a leading (n_drops,) axis.
    """
    if integrate.release_is_per_drop(release):
        return integrate.simulate_ensemble_per_drop(model, params, wind, release_times, release,
                                                    dt, n_inner, n_save, interp, checkpoint)
    return integrate.simulate_ensemble(model, params, wind, release_times, release, dt, n_inner,
                                       n_save, interp, checkpoint)
