"""The pipeline's retrievals in one jitted program (issue 25) give the numbers the operation-by-
operation code gave: the README's tables must not move."""
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import run

from dropjax import constants as C
from dropjax import pipeline, wind

f = lambda x: jnp.asarray(x, jnp.float64)  # noqa: E731


@pytest.fixture(scope="module")
def traj():
    t = np.arange(0, 120, 0.1)
    z = 5.0 + 5.0 * np.arange(121)
    T, Z = np.meshgrid(t, z, indexing="ij")
    uvw = np.stack([8.0 + 0.01 * Z + np.sin(T / 3.0), np.cos(T / 5.0),
                    2.0 * np.sin(2 * np.pi * T / 6.0)], -1)
    g = wind.GriddedWind(uvw=f(uvw), t0=f(0.0), dt=f(0.1), z0=f(5.0), dz=f(5.0))
    return run("point", g, times=(0.0, 7.0, 21.5), n_save=121)


@pytest.mark.parametrize("hder", ["spline"])  # every call computes all three; one chooses
def test_jitted_retrievals_equal_the_eager_ones(traj, hder):
    phys = dict(mass=C.MASS, rho=C.RHO_TUNNEL, area=C.AREA, g=C.G, cd_const=C.CD_POINT)
    new = pipeline.retrieve_all(traj, phys, hder, filter_scale_m=30.0)
    eager = pipeline._retrieval_arrays(traj, phys, hder)  # not jitted: one dispatch per op
    for k, v in eager.items():
        if k.startswith("_"):
            continue
        v = np.asarray(v)
        assert new[k].shape == v.shape and new[k].dtype == (bool if v.dtype == bool else float)
        if v.dtype == bool:
            assert (new[k] == v).all(), k
        else:  # XLA fuses the jitted program: at most a rounding apart
            scale = np.nanmax(np.abs(v)) or 1.0
            np.testing.assert_allclose(new[k], v, rtol=0, atol=1e-13 * scale, err_msg=k)
            assert (np.isnan(new[k]) == np.isnan(v)).all(), k
    assert np.isfinite(new["u_find1_filt"][new["valid"]]).any()
