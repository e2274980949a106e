"""Which array module a formula computes with: numpy for numbers, jax.numpy for JAX values.

The fall and air formulas (`fall`, `atmosphere`) take plain floats, NumPy arrays and JAX
arrays or tracers alike: NumPy in, NumPy out (readers, checks and reports stay off the JAX
path and need no compilation), JAX in, JAX out (differentiable inside jit). This is the one
home of that choice; it imports no other dropjax module, so both formula modules can use it
without importing each other.
"""
from __future__ import annotations

import numpy as np


def array_module(*args):
    """jax.numpy if any argument is a JAX array or tracer, else numpy."""
    for a in args:
        if type(a).__module__.startswith(("jax", "jaxlib")):
            import jax.numpy as jnp

            return jnp
    return np
