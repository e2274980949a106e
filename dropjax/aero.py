"""Wind-tunnel aerodynamic coefficients and their interpolation in angle of attack.

The tables (package data `dropjax/data/aero_{smooth,turbulent}.csv`, built by
`scripts/build_aero_tables.py` from the shapes of `dropjax/aero_ensemble.py`, see those
files and the README for how) hold, at 31 angles from -75 to 75 deg, the drag, lift and
torque coefficients of the whole system (body + parachute), of the body and of the parachute.

Conventions (Li & Miller 2013, Eq. 1): CD = D / (q A), CL = L / (q A),
CT = T / (q A l), q = rho V^2 / 2, V the relative wind speed, A = 0.0676 m^2,
l = 0.2045 m. Positive alpha: the body's upstream end (the sonde) tilted to
the tunnel's "up"; positive CL points "up"; CT < 0 for alpha > 0 is restoring.

`load_table(ensemble=K)` gives member K of an ensemble of 30 other tables that meet the same
statistics (`aero_ensemble.table_ensemble`), for robustness studies.

Interpolation is a pure JAX function of the angle and of the table values, so it
can be jitted, vmapped and differentiated with respect to both (the CD table is
calibrated later). Two schemes, a static switch:

- `cubic` (default): natural cubic spline through the knots. C2-smooth in alpha,
  so RK4 keeps its 4th order when alpha oscillates through a knot (alpha = 0 is
  one) and gradients in alpha are continuous. It is linear in the table values.
- `linear`: piecewise linear (what the paper most likely did), exact at knots.

Beyond the tested range (|alpha| > 75 deg) the coefficients are held at their
end values (the sonde rarely gets there; holding keeps CT restoring and CD at
its broadside value). Both schemes are exact at the knots.
"""

from __future__ import annotations

import dataclasses
from functools import partial
from importlib import resources
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

FLOWS = ("smooth", "turbulent")
INTERPOLATIONS = ("cubic", "linear")
PARTS = ("system", "body", "chute")
COEFFS = ("CD", "CL", "CT")


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class AeroTable:
    """Coefficient table, a pytree of arrays (no static fields).

    - `alpha`: knots, radians, strictly increasing, shape (n,).
    - `cd`: whole-system drag coefficient (body + parachute), shape (n,).
    - `cl`: body lift coefficient (the paper's model uses the body's lift), shape (n,).
    - `ct`: whole-system torque coefficient, shape (n,).
    """

    alpha: jax.Array
    cd: jax.Array
    cl: jax.Array
    ct: jax.Array

    @property
    def values(self) -> jax.Array:
        """The three coefficient rows stacked, shape (3, n): CD, CL, CT."""
        return jnp.stack([self.cd, self.cl, self.ct])


def read_table_csv(path: str | Path) -> dict[str, np.ndarray]:
    """Read a coefficient CSV into a dict of numpy columns, validating it.

    Raises `ValueError` naming the file, the column and the value for a missing
    column, a NaN or infinite entry, a negative (or zero whole-system) drag coefficient, or
    angles that are not strictly increasing.
    """
    path = Path(path)
    try:
        data = np.genfromtxt(path, delimiter=",", names=True, dtype=float)
    except (OSError, ValueError) as err:
        raise ValueError(f"{path}: cannot read coefficient table: {err}") from None
    names = data.dtype.names or ()
    required = ["alpha_deg"] + [f"{c}_{p}" for c in COEFFS for p in PARTS]
    missing = [c for c in required if c not in names]
    if missing:
        raise ValueError(f"{path}: coefficient table lacks column(s) {missing}; has {list(names)}")
    cols = {c: np.atleast_1d(np.asarray(data[c], dtype=float)) for c in names}
    for c in required:
        bad = ~np.isfinite(cols[c])
        if bad.any():
            i = int(np.argmax(bad))
            raise ValueError(f"{path}: column {c} row {i + 1} (alpha_deg={cols['alpha_deg'][i]}) "
                             f"is {cols[c][i]}; coefficient tables must be finite")
    for c in ("CD_system", "CD_body", "CD_chute"):  # a drag coefficient cannot be negative
        neg = cols[c] < 0
        if neg.any():
            i = int(np.argmax(neg))
            raise ValueError(f"{path}: column {c} row {i + 1} (alpha_deg={cols['alpha_deg'][i]}) "
                             f"is {cols[c][i]}; a drag coefficient must be >= 0")
    if not (cols["CD_system"] > 0).all():
        raise ValueError(f"{path}: column CD_system has a zero: the sonde would fall without "
                         "drag")
    a = cols["alpha_deg"]
    if a.size < 4:
        raise ValueError(f"{path}: alpha_deg has {a.size} knots; need at least 4")
    steps = np.diff(a)
    if (steps <= 0).any():
        i = int(np.argmax(steps <= 0))
        raise ValueError(f"{path}: alpha_deg not strictly increasing at row {i + 2}: "
                         f"{a[i]} then {a[i + 1]}")
    return cols


def table_path(flow: str) -> Path:
    """Path of the packaged table for `flow` ('smooth' or 'turbulent')."""
    if flow not in FLOWS:
        raise ValueError(f"aero.flow: unknown flow {flow!r}; choose one of {FLOWS}")
    return Path(str(resources.files("dropjax") / "data" / f"aero_{flow}.csv"))


def load_table(flow: str = "smooth", path: str | Path | None = None, dtype=None,
               ensemble: int | None = None) -> AeroTable:
    """Load a coefficient table as an `AeroTable` (arrays, radians).

    **Arguments:**
    - `flow`: 'smooth' (drives the simulations, as in the paper) or 'turbulent'.
    - `path`: a CSV of the same layout instead of the packaged one.
    - `dtype`: array dtype (default: jax's default float).
    - `ensemble`: member K of `aero_ensemble.table_ensemble(n=30, seed=0, flow=flow)`, tables
      that all meet the paper's statistics (member 0 is the packaged table); not with `path`.

    **Returns:** `AeroTable` with whole-system CD and CT and body CL.
    """
    if ensemble is not None:
        cols = ensemble_columns(flow, ensemble, path)
    else:
        cols = read_table_csv(path if path is not None else table_path(flow))
    arr = lambda x: jnp.asarray(x, dtype=dtype)  # noqa: E731
    return AeroTable(alpha=arr(np.radians(cols["alpha_deg"])), cd=arr(cols["CD_system"]),
                     cl=arr(cols["CL_body"]), ct=arr(cols["CT_system"]))


ENSEMBLE_SIZE = 30


def ensemble_columns(flow: str, member: int, path=None) -> dict[str, np.ndarray]:
    """Columns of member `member` of the default table ensemble (30 members, seed 0).

    Raises `ValueError` naming `aero.table_ensemble` for a bad member or with a `path`.
    """
    if path is not None:
        raise ValueError(f"aero.table_ensemble={member!r} cannot be combined with aero.table "
                         f"(a CSV path, {path})")
    if isinstance(member, bool) or not isinstance(member, (int, np.integer)) \
            or not 0 <= member < ENSEMBLE_SIZE:
        raise ValueError(f"aero.table_ensemble must be an integer in [0, {ENSEMBLE_SIZE - 1}], "
                         f"got aero.table_ensemble={member!r}")
    if flow not in FLOWS:
        raise ValueError(f"aero.flow: unknown flow {flow!r}; choose one of {FLOWS}")
    from .aero_ensemble import table_ensemble  # scipy; cached in-process (lru_cache)
    return table_ensemble(ENSEMBLE_SIZE, 0, flow)[int(member)]


def spline_second_derivatives(x: jax.Array, y: jax.Array) -> jax.Array:
    """Second derivatives of the natural cubic spline through (x, y[..., :]).

    Solves the tridiagonal system densely (n is ~31); linear in `y`, so it is
    differentiable with respect to the table values. Call it once per
    simulation, outside the time loop.
    """
    n = x.shape[0]
    h = jnp.diff(x)
    rows = jnp.arange(1, n - 1)
    a = jnp.zeros((n, n), dtype=x.dtype)
    a = a.at[0, 0].set(1.0).at[n - 1, n - 1].set(1.0)
    a = a.at[rows, rows - 1].set(h[:-1] / 6.0)
    a = a.at[rows, rows].set((h[:-1] + h[1:]) / 3.0)
    a = a.at[rows, rows + 1].set(h[1:] / 6.0)
    dy = jnp.diff(y, axis=-1) / h
    rhs = jnp.zeros(y.shape, dtype=y.dtype).at[..., 1:-1].set(dy[..., 1:] - dy[..., :-1])
    return jnp.linalg.solve(a, rhs[..., None] if rhs.ndim == 1 else rhs.T).T.reshape(y.shape)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Interpolant:
    """A table prepared for fast evaluation: knots, values (3, n) and, for the
    cubic scheme, the spline second derivatives (3, n); `None` for linear."""

    alpha: jax.Array
    values: jax.Array
    d2: jax.Array | None


# jitted: called eagerly (the config's release speed, the replay's CD at alpha = 0) its dozen
# small operations were each dispatched and compiled one by one, about 1.5 s at start-up; one
# compiled program instead. Under an outer jit or vmap it is inlined as before.
@partial(jax.jit, static_argnames=("interp",))
def prepare(table: AeroTable, interp: str = "cubic") -> Interpolant:
    """Precompute what `coefficients` needs (once per simulation, under jit)."""
    if interp not in INTERPOLATIONS:
        raise ValueError(f"aero.interp: unknown interpolation {interp!r}; choose one of {INTERPOLATIONS}")
    vals = table.values
    d2 = spline_second_derivatives(table.alpha, vals) if interp == "cubic" else None
    return Interpolant(alpha=table.alpha, values=vals, d2=d2)


@partial(jax.jit, static_argnames=("interp",))
def table_coefficients(table: AeroTable, alpha, interp: str = "cubic") -> jax.Array:
    """`coefficients(prepare(table, interp), alpha)` as one compiled program, for a value
    wanted outside jit (the release speed's CD at alpha = 0): run eagerly, `coefficients`'
    twenty small operations were each dispatched and loaded from the compilation cache one
    by one, ~0.3 s of every app's start-up."""
    return coefficients(prepare(table, interp), jnp.asarray(alpha, table.alpha.dtype))


def coefficients(itp: Interpolant, alpha: jax.Array) -> jax.Array:
    """CD, CL, CT at angle of attack `alpha` (radians, scalar), shape (3,).

    Held at the end values outside the knots. Pure, jit-able, differentiable in
    `alpha` and in the table values.
    """
    x = itp.alpha
    a = jnp.clip(alpha, x[0], x[-1])
    i = jnp.clip(jnp.searchsorted(x, a, side="right"), 1, x.shape[0] - 1)
    x0, x1 = x[i - 1], x[i]
    y0, y1 = itp.values[:, i - 1], itp.values[:, i]
    h = x1 - x0
    t = (a - x0) / h
    lin = y0 + t * (y1 - y0)
    if itp.d2 is None:
        return lin
    m0, m1 = itp.d2[:, i - 1], itp.d2[:, i]
    # cubic spline in the (t, 1 - t) form: linear part plus the curvature correction
    return lin + (h * h / 6.0) * ((t**3 - t) * m1 + ((1 - t) ** 3 - (1 - t)) * m0)
