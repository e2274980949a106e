"""Write tests/data/reference_trajectories.npz: trajectories of the paper's setup (constant
air, constant-CD law) from a given checkout, so that later code can be checked against it to
the bit (tests/test_air.py). Run with PYTHONPATH pointing at the checkout to record:

    PYTHONPATH=/path/to/old/checkout python scripts/make_reference_trajectories.py OUT.npz
"""
import sys

import jax

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from dropjax import aero, integrate, models, wind  # noqa: E402
from dropjax import constants as C  # noqa: E402


def cases():
    """(name, model, wind) of the reference: log law and a smooth random gridded field."""
    rng = np.random.default_rng(7)
    nt, nz = 2000, 13
    uvw = rng.normal(size=(nt, nz, 3)).cumsum(axis=0) * 0.05
    uvw[..., 0] += np.linspace(5.0, 20.0, nz)
    grid = wind.GriddedWind(jnp.asarray(uvw), jnp.asarray(0.0), jnp.asarray(0.1),
                            jnp.asarray(0.0), jnp.asarray(50.0))
    log = wind.LogLawWind(ustar=jnp.asarray(1.7), z0=jnp.asarray(0.03))
    return [(f"{m}_{w}", m, wd) for m in ("point", "alternative")
            for w, wd in (("loglaw", log), ("gridded", grid))]


def params_kwargs():
    f = jnp.asarray
    return dict(mass=f(C.MASS), area=f(C.AREA), g=f(C.G), cd=f(C.CD_POINT),
                inertia=f(C.inertia("I1")), half_length=f(C.HALF_LENGTH),
                aero=aero.load_table())


def run(make_params):
    out = {}
    rel = integrate.Release(z=jnp.asarray(600.0), vz_offset=jnp.asarray(-11.6),
                            alpha0=jnp.asarray(0.1))
    for name, m, wd in cases():
        tr = integrate.simulate_ensemble(models.get_model(m), make_params(), wd,
                                         jnp.asarray([0.0, 37.5, 80.0]), rel,
                                         jnp.asarray(0.05), 10, 161)
        out[f"{name}_y"] = np.asarray(tr.y)
        out[f"{name}_cd"] = np.asarray(tr.cd)
        out[f"{name}_t_land"] = np.asarray(tr.t_land)
    return out


if __name__ == "__main__":
    kw = params_kwargs()
    out = run(lambda: models.SondeParams(rho=jnp.asarray(C.RHO_TUNNEL), **kw))
    np.savez_compressed(sys.argv[1], **out)
    print("wrote", sys.argv[1], sorted(out))
