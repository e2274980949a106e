"""Motion models of a falling dropsonde behind one interface.

A model is a small frozen (hashable, static) object chosen by name from the
config before jit (`get_model`). It defines

- `state_names`: the state vector's components;
- `init(params, wind, t, z, vz_offset, alpha0) -> y0`;
- `rhs(t, y, params, wind) -> dy/dt`;
- `diagnostics(t, y, params, wind) -> dict` of derived outputs (alpha, the
  effective CD, the acceleration, the wind at the sonde);
- what callers would otherwise derive from the name: `n_state`, `pitches` (flies an
  attitude: the CD(alpha), CL, CT tables and the inertia matter), `counterpart` (the other
  model, for `compare_models`), `reference_cd` (its CD at zero angle of attack) and
  `pitch_frequency` (the rate RK4's step must resolve, None without a pitch).

Physical values live in `SondeParams`, a pytree of arrays, so that changing a
value never recompiles and can be differentiated. The air (`dropjax.air`: constant,
ISA, a measured sounding) is evaluated at the sonde's height at every RK4 stage, and
the drag coefficient goes through the drag law (`dropjax.fall.DragLaw`: a scale and a
Reynolds-number exponent; the paper's constant law by default). Code is written for ONE sonde;
the ensemble vmaps it (`dropjax.integrate`). Conventions: SI, z up, gravity
(0, 0, -g); the relative wind m = wind - sonde velocity.

Point-object model (Hock & Franklin 1999): m dv/dt = q A CD |m| m + m g_vec,
constant CD (0.61), 3-D translation.

Alternative model (Li & Miller 2013, Section 3.1): the body rotates in the
vertical x-z plane (the mean-wind plane) with pitch theta (body axis from the
vertical, positive toward +x; the axis p = (sin theta, 0, cos theta) points
from the sonde to the parachute) and pitch rate omega. With phi the direction
of the in-plane relative wind (from the vertical, toward +x), the angle of
attack is alpha = theta - phi. Forces, q = rho/2:

- drag  F_D = q A CD(alpha) |m| m (3-D; the parachute is inside the
  whole-system CD, as in the paper);
- lift  F_L = q A CL_body(alpha) V_xz (-m_z, 0, m_x): perpendicular to the
  in-plane relative wind, magnitude q A CL V_xz^2, on the side of the sonde
  end's tilt for positive alpha (the tunnel's "up"). This replaces the
  garbled printed Eq. 4; its cross-product form (m x q) has the right line
  but a sign that flips with alpha, which the signed CL already carries;
- torque I omega' = q A l V_xz^2 CT(alpha) (Eq. 8), restoring for CT < 0 at alpha > 0.

The paper's model is planar (2 translations + 1 rotation). We also carry the
lateral y translation, driven by drag alone, so that v can be retrieved; with
v = 0 the model is exactly the planar one (tested).

Square roots and angles of a relative wind that can be zero (at release) use
the double-where trick so values and gradients stay finite.
"""

from __future__ import annotations

import dataclasses
import math
from typing import ClassVar

import jax
import jax.numpy as jnp

from . import aero as aero_mod
from . import fall

MODELS = ("point", "alternative")


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class SondeParams:
    """Physical parameters of a sonde and its air, all arrays (scalars unless noted).

    - `mass` kg; `area` reference area m^2; `g` m s^-2.
    - `air`: an air from `dropjax.air` (`ConstantAir`, `StandardAir`, `ProfileAir`) with
      `density(z)` kg m^-3 and `viscosity(z)` Pa s.
    - `cd`: the point model's constant drag coefficient.
    - `inertia` kg m^2 and `half_length` (torque arm) m: the alternative model's rotation.
    - `aero`: the coefficient table (`AeroTable`) or, inside the integrator,
      its prepared `Interpolant`.
    - `drag`: the drag law `fall.DragLaw` applied to CD (or CD(alpha)); None is the paper's
      constant law (CD as given).
    """

    mass: jax.Array
    area: jax.Array
    air: object
    g: jax.Array
    cd: jax.Array
    inertia: jax.Array
    half_length: jax.Array
    aero: aero_mod.AeroTable | aero_mod.Interpolant
    drag: fall.DragLaw | None = None


def effective_cd(p: SondeParams, cd, rho, speed, z):
    """CD through the sonde's drag law: `cd` unchanged without one; `cd x cd_scale` for a law
    without the Reynolds factor; with it, Re = rho |m| d / mu(z), d = sqrt(4 A / pi)."""
    if p.drag is None:
        return cd
    if not p.drag.reynolds:
        return p.drag.cd(cd)
    re = fall.reynolds_number(rho, speed, fall.chute_diameter(p.area), p.air.viscosity(z))
    return p.drag.cd(cd, re)


def safe_norm(v: jax.Array) -> jax.Array:
    """|v| with a finite (zero) gradient at v = 0 (the double-where trick)."""
    sq = jnp.sum(v * v)
    ok = sq > 0
    return jnp.where(ok, jnp.sqrt(jnp.where(ok, sq, 1.0)), 0.0)


def _gravity(p: SondeParams, like: jax.Array) -> jax.Array:
    z = jnp.zeros_like(like)
    return jnp.stack([z, z, -p.g + z])


@dataclasses.dataclass(frozen=True)
class PointModel:
    """Point object with constant drag coefficient `params.cd` (Hock & Franklin)."""

    name: str = "point"
    state_names: tuple = ("x", "y", "z", "vx", "vy", "vz")
    #: no attitude: one constant CD, no CD(alpha) table, no inertia
    pitches: ClassVar[bool] = False
    #: the model `compare_models` flies beside this one
    counterpart: ClassVar[str] = "alternative"

    @property
    def n_state(self) -> int:
        return len(self.state_names)

    def reference_cd(self, cd, table, interp) -> float:
        """The CD the model flies at zero angle of attack: the constant `cd`."""
        return float(cd)

    def pitch_frequency(self, table, rho, area, half_length, speed, inertia):
        """None: no pitch to resolve."""
        return None

    def init(self, params, wind, t, z, vz_offset, alpha0):
        vel = wind(t, z) + jnp.stack([0.0 * z, 0.0 * z, vz_offset + 0.0 * z])
        return jnp.concatenate([jnp.stack([0.0 * z, 0.0 * z, z]), vel])

    def _accel(self, t, y, p, wind):
        uvw = wind(t, y[2])
        m = uvw - y[3:6]
        rho = p.air.density(y[2])
        speed = safe_norm(m)
        cd = effective_cd(p, p.cd, rho, speed, y[2])
        acc = 0.5 * rho * p.area * cd * speed * m / p.mass + _gravity(p, y[2])
        return acc, uvw, cd

    def rhs(self, t, y, p, wind):
        acc, _, _ = self._accel(t, y, p, wind)
        return jnp.concatenate([y[3:6], acc])

    def diagnostics(self, t, y, p, wind):
        acc, uvw, cd = self._accel(t, y, p, wind)
        return {"accel": acc, "wind": uvw, "cd": cd + 0.0 * y[2]}


# Cephes' double-precision arctangent (S. L. Moshier, Cephes Math Library, atan.c): after the
# reductions in `atan2`, atan(u) = u + u z P(z) / Q(z), z = u^2, |u| <= 0.66; Q is monic.
_ATAN_P = (-8.750608600031904122785e-1, -1.615753718733365076637e1, -7.500855792314704667340e1,
           -1.228866684490136173410e2, -6.485021904942025371773e1)
_ATAN_Q = (2.485846490142306297962e1, 1.650270098316988542046e2, 4.328810604912902668951e2,
           4.853903996359136964868e2, 1.945506571482613964425e2)
_MOREBITS = 6.123233995736765886130e-17  # pi/2 - fl(pi/2)


def atan2(y, x):
    """arctan2(y, x) in [-pi, pi] from arithmetic and selects only (Cephes' atan).

    Why not `jnp.arctan2`: XLA on CPU evaluates float64 atan2 as one scalar library call per
    element, and the alternative model takes one per RK4 stage: 24 % of its ensemble's time.
    This form (a division for the octant, Cephes' rational approximation on |u| <= 0.66, quadrant
    selects) is vectorised and fused by XLA: the 1,000-drop alternative ensemble runs 1.18x
    faster (benchmarks/ablate_step.py, docs/performance.md). Within 2 ulp of numpy's arctan2 in
    float64 (mean 0.27 ulp) and 3 ulp in float32, exact on the axes (tests/test_atan2.py). The
    octant choice is a `where`, not min/max, so the gradient is right where |y| = |x|; like
    arctan2 it is undefined at (0, 0) (callers keep away from it: `_inplane_angle`).
    """
    ay, ax = jnp.abs(y), jnp.abs(x)
    swap = ay > ax                                   # |y| > |x|: atan2 = pi/2 - atan(|x|/|y|)
    t = jnp.where(swap, ax, ay) / jnp.where(swap, ay, ax)     # in [0, 1]
    big = t > 0.66                                   # atan(t) = pi/4 + atan((t - 1)/(t + 1))
    u = jnp.where(big, (t - 1.0) / (t + 1.0), t)
    z = u * u
    p = (((_ATAN_P[0] * z + _ATAN_P[1]) * z + _ATAN_P[2]) * z + _ATAN_P[3]) * z + _ATAN_P[4]
    q = ((((z + _ATAN_Q[0]) * z + _ATAN_Q[1]) * z + _ATAN_Q[2]) * z + _ATAN_Q[3]) * z + _ATAN_Q[4]
    r = u + u * (z * p / q)
    r = jnp.where(big, r + (jnp.pi / 4 + 0.5 * _MOREBITS), r)
    r = jnp.where(swap, (jnp.pi / 2 + _MOREBITS) - r, r)
    r = jnp.where(x < 0, (jnp.pi + 2.0 * _MOREBITS) - r, r)
    return jnp.where(y < 0, -r, r)


def _inplane_angle(m: jax.Array):
    """Direction phi of the x-z relative wind from the vertical (toward +x) and its
    magnitude, finite with finite gradients when it vanishes."""
    mx, mz = m[0], m[2]
    sq = mx * mx + mz * mz
    ok = sq > 0
    phi = atan2(jnp.where(ok, mx, 0.0), jnp.where(ok, mz, 1.0))
    vxz = jnp.where(ok, jnp.sqrt(jnp.where(ok, sq, 1.0)), 0.0)
    return phi, vxz


def _wrap(a):
    """Wrap an angle into [-pi, pi]. Subtracting whole turns is exact and ~1.2x faster for
    the whole alternative-model step than arctan2(sin, cos) (benchmarks, docs/performance.md);
    the gradient is 1, as for the arctan2 form."""
    return a - (2.0 * jnp.pi) * jnp.round(a / (2.0 * jnp.pi))


@dataclasses.dataclass(frozen=True)
class AlternativeModel:
    """Li & Miller's 3-DOF model: CD(alpha), CL_body(alpha), CT(alpha), inertia I."""

    name: str = "alternative"
    state_names: tuple = ("x", "y", "z", "vx", "vy", "vz", "theta", "omega")
    #: pitch theta and rate omega: the CD(alpha), CL, CT tables and the inertia matter
    pitches: ClassVar[bool] = True
    #: the model `compare_models` flies beside this one
    counterpart: ClassVar[str] = "point"

    @property
    def n_state(self) -> int:
        return len(self.state_names)

    def reference_cd(self, cd, table, interp) -> float:
        """The table's CD at alpha = 0 (outside jit; `cd`, the point model's, is not flown)."""
        return float(aero_mod.table_coefficients(table, 0.0, interp)[0])

    def pitch_frequency(self, table, rho, area, half_length, speed, inertia) -> float:
        """sqrt(q A l V^2 max|dCT/dalpha| / I), 1/s: the fastest pitch oscillation of the
        table at `speed` (outside jit, NumPy floats; RK4's step must resolve it)."""
        import numpy as np

        a = np.asarray(table.alpha, float)
        slope = np.max(np.abs(np.diff(np.asarray(table.ct, float)) / np.diff(a)))
        return math.sqrt(0.5 * rho * area * half_length * speed * speed * slope / inertia)

    def init(self, params, wind, t, z, vz_offset, alpha0):
        vel = wind(t, z) + jnp.stack([0.0 * z, 0.0 * z, vz_offset + 0.0 * z])
        phi, _ = _inplane_angle(wind(t, z) - vel)
        return jnp.concatenate([jnp.stack([0.0 * z, 0.0 * z, z]), vel,
                                jnp.stack([phi + alpha0, 0.0 * z])])

    def _forces(self, t, y, p, wind):
        uvw = wind(t, y[2])
        m = uvw - y[3:6]
        phi, vxz = _inplane_angle(m)
        alpha = _wrap(y[6] - phi)
        cd, cl, ct = aero_mod.coefficients(p.aero, alpha)
        rho = p.air.density(y[2])
        q = 0.5 * rho * p.area
        speed = safe_norm(m)
        cd = effective_cd(p, cd, rho, speed, y[2])  # the drag law scales drag only (not CL, CT)
        lift_dir = jnp.stack([-m[2], 0.0 * m[1], m[0]])
        force = q * (cd * speed * m + cl * vxz * lift_dir)
        acc = force / p.mass + _gravity(p, y[2])
        domega = q * p.half_length * vxz * vxz * ct / p.inertia
        return acc, domega, alpha, cd, uvw

    def rhs(self, t, y, p, wind):
        acc, domega, *_ = self._forces(t, y, p, wind)
        return jnp.concatenate([y[3:6], acc, jnp.stack([y[7], domega])])

    def diagnostics(self, t, y, p, wind):
        acc, _, alpha, cd, uvw = self._forces(t, y, p, wind)
        return {"accel": acc, "wind": uvw, "cd": cd, "alpha": alpha}


def get_model(name: str):
    """The model called `name` ('point' or 'alternative')."""
    if name == PointModel.name:
        return PointModel()
    if name == AlternativeModel.name:
        return AlternativeModel()
    raise ValueError(f"model.name: unknown model {name!r}; choose one of {MODELS}")
