"""Build the digitised wind-tunnel coefficient tables shipped in dropjax/data/.

The paper (Li & Miller 2013, Figs. 4-8) prints the coefficients only as figures and a few
statistics; its tables are not published. This script writes the default shape of
`dropjax.aero_ensemble` (`Shape()`, member 0 of every `table_ensemble`): 31-angle tables
(-75..75 deg, 5 deg steps) from smooth analytic shapes whose free amplitudes are solved so that
the tables meet every statistic of NOTES section 2 exactly where it is a number:

whole system (smooth flow): CD mean 0.65, std 0.099 (population), min 0.51 at 0 deg, max 0.80
at +70 deg; mean CL 0.0011; mean CT 0.0033. Parachute CD mean 0.48. Default shapes:

- body CD: 0.03 + a * sin^2(pi/2 * (|alpha|/70)^gamma)^beta (cross-flow drag, largest near
  70 deg); `a` is fixed by the 0.80 maximum at +70 deg, `gamma` and `beta` are solved for the
  system mean 0.65 and std 0.099.
- parachute CD: 0.48 + 0.012 sin(alpha)|sin(alpha)|: nearly constant, a little lower at
  negative alpha where the parachute sits in the body's wake (the paper's asymmetry), zero
  mean over the symmetric knots.
- body CL: cross-flow lift, 0.45 sin(alpha)|sin(alpha)| cos(alpha) (|CL| <= 0.18), positive for
  positive alpha (nose up, the tunnel's "up").
- parachute CL: fluctuation about zero, 0.05 sin(3 alpha) + 0.0011 (the constant is the
  parachute-weight asymmetry; it gives the whole-system mean 0.0011).
- body CT: destabilising Munk-type moment, 0.07 sin(2 alpha) (|CT| <= 0.07).
- parachute CT: restoring, -0.395 sin(alpha)/sin(75 deg) + 0.0033 (|CT| < 0.4).
- whole system = body + parachute for every coefficient.

Turbulent flow (grid turbulence) was tested only at 15..75 deg with symmetric behaviour
assumed: the body is unchanged (the paper: turbulence "has little impact ... except for the
drag and lift coefficients of the whole system"), the parachute CD is lower by 0.025 and its
CL by 0.02 (the added-mass weight), at 15..75 deg and mirrored to negative angles; below 15 deg
(untested) we keep the same offsets, so the curves stay continuous.

Run: python scripts/build_aero_tables.py  (rewrites dropjax/data/aero_*.csv)
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from dropjax.aero_ensemble import (
    ALPHA,
    COLUMNS,
    Shape,
    columns,
    smooth_table,
    solve_shape,
    turbulent_table,
)

OUT = Path(__file__).resolve().parents[1] / "dropjax" / "data"


def write(table, path):
    """Write `table` (body and parachute arrays) with its system sums as a `%.5f` CSV."""
    full = columns(table)
    data = np.column_stack([full[c] for c in COLUMNS])
    np.savetxt(path, data, delimiter=",", header=",".join(COLUMNS), comments="", fmt="%.5f")


def main():
    shape, _ = solve_shape(Shape())
    smooth = smooth_table(shape, Shape())
    write(smooth, OUT / "aero_smooth.csv")
    write(turbulent_table(smooth), OUT / "aero_turbulent.csv")
    cd = smooth["CD_body"] + smooth["CD_chute"]
    print(f"gamma, beta = {shape[0]:.4f}, {shape[1]:.4f}  CD mean={cd.mean():.4f} "
          f"std={cd.std():.4f} min={cd.min():.4f}@{ALPHA[cd.argmin()]:.0f} "
          f"max={cd.max():.4f}@{ALPHA[cd.argmax()]:.0f}")


if __name__ == "__main__":
    main()
