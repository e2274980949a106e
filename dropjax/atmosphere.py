"""Air density for the fall model: dry (ASPEN), moist, ISA standard atmosphere, constant.

Pure functions of array inputs. They dispatch on the inputs: NumPy in, NumPy out; JAX arrays
(or tracers) in, JAX out, so they work under ``jax.jit``, ``jax.vmap`` and ``jax.grad``. Python
scalars give NumPy scalars. No global state; precision follows the inputs (float64 only
where the caller enabled it).

Units: p in Pa, T in K, rh as a fraction (0..1), z in m; densities in kg m^-3.
"""
from __future__ import annotations

import numpy as np

from .arrays import array_module as _xp
from .constants import RHO_TUNNEL

__all__ = [
    "R_DRY_ASPEN",
    "R_DRY_ASPEN_QC",
    "R_VAPOUR",
    "R_DRY_ISA",
    "G0_ISA",
    "TUNNEL_RHO",
    "rho_dry",
    "saturation_vapour_pressure",
    "vapour_pressure",
    "virtual_temperature",
    "rho_moist",
    "standard_atmosphere",
    "standard_atmosphere_rho",
    "constant_rho",
    "sutherland_mu",
    "MU_SUTHERLAND",
]

# Gas constant of dry air in ASPEN's documented density formula rho = p / (287.04 (T + 273.15))
# (NOTES.md sec. 1); the default of rho_dry.
R_DRY_ASPEN = 287.04  # J kg^-1 K^-1
# The value that reproduces the w_wind of the ASPEN V4.0.2/V4.0.4 QC files: w_wind = dz +
# sqrt(2 m 9.8 / (rho CD A)) with rho = p / (287.0 (T + 273.15)) holds to 3e-6 m/s in all 31
# example files, against 0.9 mm/s median with 287.04 (docs/real_data.md).
R_DRY_ASPEN_QC = 287.0  # J kg^-1 K^-1
# Water vapour (e.g. Wallace & Hobbs 2006, Atmospheric Science, Appendix: R_v = 461.5).
R_VAPOUR = 461.5  # J kg^-1 K^-1
# ISA / US Standard Atmosphere 1976 constants.
R_DRY_ISA = 287.05287  # J kg^-1 K^-1 (R* / M0 = 8.31432 / 0.0289644)
G0_ISA = 9.80665  # m s^-2
EARTH_RADIUS_ISA = 6356766.0  # m, US Standard Atmosphere 1976 (geopotential conversion)
# ISA layers: base geopotential height (m), base temperature (K), lapse rate (K/m).
_ISA_H0, _ISA_T0, _ISA_P0, _ISA_L0 = 0.0, 288.15, 101325.0, -0.0065
_ISA_H1, _ISA_T1 = 11000.0, 216.65
_ISA_H2, _ISA_L2 = 20000.0, 0.001
# Paper's wind-tunnel (and simulation) density, NOTES.md sec. 1 (one home: constants).
TUNNEL_RHO = RHO_TUNNEL
# Sutherland's law for air (White, Viscous Fluid Flow, 3rd ed., Table 1-2):
# mu = mu0 (T / T0)^1.5 (T0 + S) / (T + S): (mu0 Pa s, T0 K, S K).
MU_SUTHERLAND = (1.716e-5, 273.15, 110.4)


def rho_dry(p, T, r_dry: float = R_DRY_ASPEN):
    """Dry-air density p / (R_d T), T in K, with ASPEN's documented R_d = 287.04 J kg^-1 K^-1
    (``r_dry=R_DRY_ASPEN_QC`` = 287.0 reproduces the w_wind of ASPEN V4 QC files exactly)."""
    return p / (r_dry * T)


def saturation_vapour_pressure(T):
    """Saturation vapour pressure over liquid water (Pa), Bolton (1980), Mon. Wea. Rev. 108,
    1046-1053, Eq. 10: e_s = 611.2 exp(17.67 t / (t + 243.5)), t = T - 273.15 in degC.
    Bolton quotes 0.1 % accuracy for -30..35 degC; below that it is an extrapolation over
    supercooled water (as radiosonde RH is reported), within a few % of the Goff-Gratch
    value down to -60 degC."""
    xp = _xp(T)
    t = T - 273.15
    return 611.2 * xp.exp(17.67 * t / (t + 243.5))


def vapour_pressure(T, rh):
    """Water-vapour partial pressure e = rh * e_s(T) (Pa), rh as a fraction."""
    return rh * saturation_vapour_pressure(T)


def virtual_temperature(p, T, rh):
    """T_v = T / (1 - (e/p)(1 - eps)), eps = R_d/R_v, so that rho_moist = p / (R_d T_v)."""
    eps = R_DRY_ASPEN / R_VAPOUR
    e = vapour_pressure(T, rh)
    return T / (1.0 - (e / p) * (1.0 - eps))


def rho_moist(p, T, rh):
    """Moist-air density (kg m^-3): dry air plus water vapour as ideal gases,
    rho = (p - e) / (R_d T) + e / (R_v T) = p / (R_d T_v), with e = rh e_s(T) from Bolton (1980)
    and ASPEN's R_d. Moist air is lighter than dry air at the same p and T."""
    e = vapour_pressure(T, rh)
    return (p - e) / (R_DRY_ASPEN * T) + e / (R_VAPOUR * T)


def _geopotential(z, xp):
    return EARTH_RADIUS_ISA * z / (EARTH_RADIUS_ISA + z)


def standard_atmosphere(z, *, altitude: str = "geometric"):
    """ISA / US Standard Atmosphere 1976 (p in Pa, T in K) for 0-20 km: troposphere with
    -6.5 K/km up to 11 km geopotential, isothermal 216.65 K to 20 km, +1 K/km above (formula
    valid to 32 km). ``altitude`` is 'geometric' (default, as GPS heights) or 'geopotential'.
    Returns ``(p, T)``."""
    xp = _xp(z)
    if altitude == "geometric":
        h = _geopotential(z, xp)
    elif altitude == "geopotential":
        h = z
    else:
        raise ValueError(f"altitude must be 'geometric' or 'geopotential', not {altitude!r}")
    n = G0_ISA / R_DRY_ISA
    # Clamp each layer's height to its range so that every branch stays finite (jnp.where
    # evaluates all branches, also in the gradient).
    h0 = xp.minimum(h, _ISA_H1)
    T0 = _ISA_T0 + _ISA_L0 * h0
    p0 = _ISA_P0 * (T0 / _ISA_T0) ** (-n / _ISA_L0)
    p11 = _ISA_P0 * (_ISA_T1 / _ISA_T0) ** (-n / _ISA_L0)
    h1 = xp.clip(h, _ISA_H1, _ISA_H2)
    p1 = p11 * xp.exp(-n * (h1 - _ISA_H1) / _ISA_T1)
    p20 = p11 * np.exp(-n * (_ISA_H2 - _ISA_H1) / _ISA_T1)
    h2 = xp.maximum(h, _ISA_H2)
    T2 = _ISA_T1 + _ISA_L2 * (h2 - _ISA_H2)
    p2 = p20 * (T2 / _ISA_T1) ** (-n / _ISA_L2)
    T = xp.where(h <= _ISA_H1, T0, xp.where(h <= _ISA_H2, _ISA_T1, T2))
    p = xp.where(h <= _ISA_H1, p0, xp.where(h <= _ISA_H2, p1, p2))
    return p, T


def standard_atmosphere_rho(z, *, altitude: str = "geometric"):
    """ISA density (kg m^-3) at altitude z (m), p / (R T) with the ISA's R = 287.05287.
    1.2250 at sea level, 0.73643 at 5 km geometric (US Standard Atmosphere 1976)."""
    p, T = standard_atmosphere(z, altitude=altitude)
    return p / (R_DRY_ISA * T)


def constant_rho(z, rho: float = TUNNEL_RHO):
    """A constant density (default the paper's tunnel value 1.235 kg m^-3), shaped like z."""
    xp = _xp(z)
    return xp.zeros_like(z) + rho


def sutherland_mu(T):
    """Dynamic viscosity of air (Pa s) from temperature (K), Sutherland's law
    mu = mu0 (T/T0)^1.5 (T0 + S)/(T + S) with (mu0, T0, S) = `MU_SUTHERLAND`
    (1.716e-5 Pa s at 273.15 K, 1.789e-5 at the ISA's 288.15 K)."""
    mu0, t0, s = MU_SUTHERLAND
    if _xp(T) is np:
        T = np.asarray(T, dtype=np.float64)
    return mu0 * (T / t0) ** 1.5 * (t0 + s) / (T + s)
