"""Horizontal wind finding from a sonde's motion: Find1 and Find2, the one home of both.

From the planar model linearised for |u - x'| << |w - z'| (Li & Miller 2013, Section 4;
NOTES section 6):

- `find1`: u = x' - x'' z' / g                  (Hock & Franklin 1999)
- `find2`: u = x' + x'' (w - z') / (z'' + g)    (paper Eq. 15)

and likewise v from y. The two callers differ only in what they know, so that is what they
pass: the paper experiment's retrievals (`experiment_retrieval`) do not know w and take it as
0, with the exact z'' + g; the measured-sonde retrieval (`retrieve.sonde`) passes its Eq. 19 w
and floors z'' + g (`fall.effective_gravity`) against GPS spikes. NumPy in, NumPy out; JAX in,
JAX out (the formulas broadcast over (drop, sample) arrays).
"""
from __future__ import annotations

from .fall import effective_gravity


def find1(vel, acc, vz, g):
    """Find1 (Hock & Franklin 1999): one horizontal component x' - x'' z' / g from the
    sonde's velocity `vel`, its acceleration `acc` and vertical velocity `vz` (negative
    falling)."""
    return vel - acc * vz / g


def find2(vel, acc, vz, az, g, w=0.0, g_eff_min: float | None = None):
    """Find2 (Li & Miller Eq. 15): x' + x'' (w - z') / (z'' + g).

    **Arguments:**
    - `vel`, `acc`: the component's sonde velocity and acceleration; `vz`, `az`: vertical
      velocity (negative falling) and acceleration.
    - `w`: the vertical wind if known (0: unknown, the gain over Find1 is then the z'' term).
    - `g_eff_min`: None for the exact z'' + g; a fraction to floor z'' + g at that fraction
      of g (`fall.effective_gravity`).
    """
    geff = az + g if g_eff_min is None else effective_gravity(g, az, g_eff_min)
    return vel + acc * (w - vz) / geff
