"""What a calibration fits: the point model's scalar CD or the alternative model's CD table.

A target knows where its values sit in `SondeParams` (`get`, `apply`), its prior
(`penalty`, in JAX; `prior_terms`, its value, gradient and Hessian in NumPy for the
Gauss-Newton solver and the information matrix) and which model it calibrates. Both are
optimised in log space (CD stays positive, steps are relative).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from .. import models
from .observations import CalibrationError


@dataclasses.dataclass(frozen=True)
class ScalarCD:
    """Target (a): the point model's constant drag coefficient `params.cd`.

    Optimised as u = log(CD)."""

    name: str = "scalar"
    model: str = "point"

    def get(self, params) -> jax.Array:
        """The target's values in `params`."""
        return params.cd

    def apply(self, params, cd) -> models.SondeParams:
        """`params` with the target's values replaced by `cd`."""
        return dataclasses.replace(params, cd=cd)

    def penalty(self, cd) -> jax.Array:
        """The prior's negative log density (none: zero)."""
        return jnp.zeros((), jnp.result_type(cd))


@dataclasses.dataclass(frozen=True)
class TableCD:
    """Target (b): the alternative model's whole-system CD(alpha) table (all knots).

    Prior, a Gaussian in the knot values c:
    - smoothness: 0.5 sum_k (c[k-1] - 2 c[k] + c[k+1])^2 / smooth_sigma^2 (std
      `smooth_sigma` of the second differences, CD per knot spacing squared). It sets
      the knots the data do not reach: there the fit continues its neighbours with
      the curvature the prior allows;
    - a weak ridge 0.5 sum_k (c[k] - ridge_center)^2 / ridge_sigma^2 (default CD = 0.61
      +- 0.25, Hock & Franklin's value, loosely). It only matters where neither the
      data nor the smoothness decide, e.g. the slope of the table when the sondes
      visit a single angle (a steady wind): without it the posterior is improper there.

    Optimised as u = log(CD) per knot."""

    smooth_sigma: float = 0.005
    ridge_sigma: float = 0.25
    ridge_center: float = 0.61
    name: str = "table"
    model: str = "alternative"

    def get(self, params) -> jax.Array:
        """The target's values in `params` (the CD knots)."""
        return params.aero.cd

    def apply(self, params, cd) -> models.SondeParams:
        """`params` with the table's CD knots replaced by `cd`."""
        return dataclasses.replace(params, aero=dataclasses.replace(params.aero, cd=cd))

    def penalty(self, cd) -> jax.Array:
        """The prior's negative log density: smoothness plus the weak ridge (JAX)."""
        d2 = cd[:-2] - 2.0 * cd[1:-1] + cd[2:]
        dr = cd - self.ridge_center
        return 0.5 * (jnp.sum(d2 * d2) / self.smooth_sigma**2
                      + jnp.sum(dr * dr) / self.ridge_sigma**2)

    def prior_terms(self, c: np.ndarray):
        """Value, gradient and Hessian of `penalty` at c (numpy)."""
        n = c.size
        d = np.zeros((n - 2, n))
        for k in range(n - 2):
            d[k, k:k + 3] = (1.0, -2.0, 1.0)
        h = d.T @ d / self.smooth_sigma**2 + np.eye(n) / self.ridge_sigma**2
        dr = c - self.ridge_center
        value = 0.5 * float(c @ (d.T @ d) @ c) / self.smooth_sigma**2 \
            + 0.5 * float(dr @ dr) / self.ridge_sigma**2
        grad = (d.T @ d) @ c / self.smooth_sigma**2 + dr / self.ridge_sigma**2
        return value, grad, h


def get_target(name: str, **kw):
    """The target called `name` ('scalar' or 'table'), with its settings (`TableCD`'s
    prior widths).

    **Returns:** `ScalarCD` or `TableCD`; `CalibrationError` for another name.
    """
    if name == "scalar":
        return ScalarCD()
    if name == "table":
        return TableCD(**kw)
    raise CalibrationError(f"target.kind = {name!r}: unknown; choose 'scalar', 'table' (or "
                           "'mass_ratio' in the app)")



def prior_terms(target, c: np.ndarray):
    """Value, gradient and Hessian of the target's prior at c (numpy); zeros for a target
    without a prior (`ScalarCD`)."""
    if hasattr(target, "prior_terms"):
        return target.prior_terms(c)
    n = c.size
    return 0.0, np.zeros(n), np.zeros((n, n))
