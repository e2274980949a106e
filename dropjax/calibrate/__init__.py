"""Differentiable calibration of the drag coefficient, and gradient-based sensitivity.

The simulator is a pure JAX function of its parameters, so the misfit between (pseudo-)
observations and the simulated ensemble is differentiated with `jax.grad` through every RK4
step and minimised. One concept per module: `observations` (validated arrays, errors),
`targets` (the scalar CD, the CD(alpha) table), `objective` (problem, loss, gradient),
`optimize` (optax and Levenberg-Marquardt), `identifiability` (information, resolution),
`mass_ratio` (m/(CD A) from fall rates), `sensitivity` (d profile / d inertia, d / d knots),
`experiment` (config -> problem) and `plots`. Library code never enables float64; callers do.
"""

from ..wind import gust_wind
from .identifiability import information, spline_basis, table_diagnostics, visited_alpha
from .mass_ratio import fit_mass_ratio, mass_ratio_from_dataset, synthetic_fall_profile
from .objective import (Problem, Spec, build_problem, finite_difference, loss, loss_and_grad,
                        residuals, simulate)
from .observations import (CalibrationError, ObservationError, Observations, make_observations,
                           observations_from_dataset, synthetic_observations)
from .optimize import FitResult, OptimizerSettings, fit
from .sensitivity import profile, sensitivity
from .targets import ScalarCD, TableCD, get_target

__all__ = [
    "CalibrationError", "ObservationError", "Observations", "make_observations",
    "observations_from_dataset", "synthetic_observations", "ScalarCD", "TableCD", "get_target",
    "Spec", "Problem", "build_problem", "simulate", "residuals", "loss", "loss_and_grad",
    "OptimizerSettings", "FitResult", "fit", "information", "visited_alpha", "table_diagnostics",
    "spline_basis", "fit_mass_ratio", "mass_ratio_from_dataset", "synthetic_fall_profile",
    "profile", "sensitivity",
    "gust_wind", "finite_difference",
]
