"""The paper experiment's wind retrievals from simulated sonde motion (NOTES section 6; Li &
Miller 2013 Section 4). Named apart from `dropjax.retrieve` (measured sondes, with
uncertainty): here w is unknown to the horizontal retrieval and CD is the simulator's.

Horizontal wind finding (`windfinding`, shared with the measured-sonde retrieval), from the
planar model linearised for |u - x'| << |w - z'|:

- `raw`:   u = x'
- `find1`: u = x' - x'' z' / g                  (Hock & Franklin 1999)
- `find2`: u = x' + x'' (w - z') / (z'' + g)    (paper Eq. 15; w taken as 0,
  as it is unknown to the retrieval, so the gain over find1 is the z'' term)

and likewise v from y. Vertical wind:

- `conventional` (Eqs. 20-21): w = z' + V_t, V_t = sqrt(2 m g / (rho A CD)), CD = 0.61;
- `eq19`: w = z' + sqrt(2 m (z'' + g) / (rho A CD)), CD = CD(alpha) (true) or 0.61.

All functions are pure jnp and broadcast over (drop, sample) arrays.
"""

from __future__ import annotations

import jax.numpy as jnp

from . import fall
from .windfinding import find1, find2

HORIZONTAL = ("raw", "find1", "find2")
VERTICAL = ("conventional", "eq19")


def horizontal(method: str, vel, acc, vz, az, g):
    """One horizontal wind component from sonde velocity `vel`, acceleration `acc`,
    vertical velocity `vz` (negative falling) and vertical acceleration `az`."""
    if method == "raw":
        return vel
    if method == "find1":
        return find1(vel, acc, vz, g)
    if method == "find2":
        return find2(vel, acc, vz, az, g, w=0.0)
    raise ValueError(f"retrieval = {method!r}: choose one of {HORIZONTAL}")


def terminal_speed(mass, rho, area, cd, g, az=0.0):
    """Fall speed of a point object in equilibrium with drag, sqrt(2 m (g + z'') / (rho A CD));
    with z'' = 0 it is the still-air terminal speed. Clipped at 0 where z'' < -g.
    `dropjax.fall.terminal_speed`, always on jnp (a JAX array out, like the rest of this
    module, also for plain-number inputs)."""
    return fall.terminal_speed(mass, rho, area, cd, g, jnp.asarray(az))


def vertical(method: str, vz, az, cd, mass, rho, area, g, cd_const=0.61):
    """Vertical wind from the sonde's vertical velocity `vz` and acceleration `az`.

    `conventional` uses CD = `cd_const` and no acceleration; `eq19` uses the given
    `cd` (pass `cd_const` for the paper's "constant CD" variant) and `az`.
    """
    if method == "conventional":
        return vz + terminal_speed(mass, rho, area, cd_const, g)
    if method == "eq19":
        return vz + terminal_speed(mass, rho, area, cd, g, az)
    raise ValueError(f"vertical = {method!r}: choose one of {VERTICAL}")
