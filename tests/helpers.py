"""Shared builders for the tests (not a test module)."""
import jax.numpy as jnp

from dropjax import aero, air, constants as C, integrate, models


def params(dtype=jnp.float64, cd=C.CD_POINT, inertia_case="I1", table=None):
    f = lambda x: jnp.asarray(x, dtype)  # noqa: E731
    return models.SondeParams(
        mass=f(C.MASS), area=f(C.AREA), g=f(C.G),
        air=air.ConstantAir(rho=f(C.RHO_TUNNEL), mu=f(1.8e-5)), cd=f(cd),
        inertia=f(C.inertia(inertia_case)), half_length=f(C.HALF_LENGTH),
        aero=table if table is not None else aero.load_table(dtype=dtype))


def release(z=600.0, vz_offset=-11.6, alpha0=0.0, dtype=jnp.float64):
    f = lambda x: jnp.asarray(x, dtype)  # noqa: E731
    return integrate.Release(z=f(z), vz_offset=f(vz_offset), alpha0=f(alpha0))


def run(model_name, wind, times=(0.0,), dt=0.05, n_inner=10, n_save=161, dtype=jnp.float64,
        p=None, rel=None, interp="cubic"):
    p = params(dtype) if p is None else p
    rel = release(dtype=dtype) if rel is None else rel
    return integrate.simulate_ensemble(models.get_model(model_name), p, wind,
                                       jnp.asarray(times, dtype), rel, jnp.asarray(dt, dtype),
                                       n_inner, n_save, interp)
