"""Issue 16: the ensembles stop integrating once every sonde has landed (`early_exit`, the
default) and give the masked scan's results; derivatives go through the masked scan."""
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import params, release

from dropjax import integrate, models, wind

f = lambda x: jnp.asarray(x, jnp.float64)  # noqa: E731
FIELDS = ("t", "y", "accel", "wind", "cd", "alpha", "landed", "t_land")


def _field(nt=900, nz=41, seed=1):
    rng = np.random.default_rng(seed)
    z = 5.0 * np.arange(nz)
    uvw = np.stack([6 + 0.02 * z + 0.5 * rng.standard_normal((nt, nz)),
                    rng.standard_normal((nt, nz)), 0.3 * rng.standard_normal((nt, nz))], -1)
    return wind.GriddedWind(f(uvw), f(0.0), f(0.1), f(0.0), f(5.0))


def _assert_equal(a, b, atol=0.0):
    for k in FIELDS:
        x, y = np.asarray(getattr(a, k)), np.asarray(getattr(b, k))
        assert x.shape == y.shape and x.dtype == y.dtype, k
        if atol == 0.0 or k in ("landed", "t"):
            np.testing.assert_array_equal(x, y, err_msg=k)
        else:
            np.testing.assert_allclose(x, y, rtol=0, atol=atol, err_msg=k)


def _ens(name, g, times, n_save, rel=None, **kw):
    rel = release(z=150.0) if rel is None else rel
    return integrate.simulate_ensemble(models.get_model(name), params(), g, f(times), rel,
                                       f(0.05), 10, n_save, **kw)


# the early exit's diagnostics are evaluated after the loop, vmapped over all saves at once;
# XLA may then fuse (and round) the acceleration differently by an ulp or two
ATOL = 1e-12


@pytest.mark.parametrize("name, n_save", [  # all land (~13 s of 20 s); none lands (3 s)
    ("point", 41), ("point", 7), ("alternative", 7),
    pytest.param("alternative", 41, marks=pytest.mark.slow)])   # 11 s: the point case's check
def test_early_exit_equals_masked_scan(name, n_save):
    g = _field()
    times = np.linspace(0.0, 60.0, 5)
    a = _ens(name, g, times, n_save)
    b = _ens(name, g, times, n_save, early_exit=False)
    _assert_equal(a, b, ATOL)
    for k in ("y", "landed", "t_land", "wind", "cd", "alpha"):   # these are bit-equal
        np.testing.assert_array_equal(np.asarray(getattr(a, k)), np.asarray(getattr(b, k)))
    assert bool(np.isfinite(np.asarray(a.t_land)).all()) == (n_save == 41)


def test_early_exit_sondes_landing_at_different_times_and_per_drop_release():
    # one sonde from 60 m, one from 300 m: the first is frozen for most of the run
    g = _field()
    rel = integrate.Release(z=f([60.0, 300.0, 150.0]), vz_offset=f(-11.6), alpha0=f([0.0, 0.2, -0.1]))
    kw = dict(n_inner=10, n_save=61)
    m = models.get_model("alternative")
    a = integrate.simulate_ensemble_per_drop(m, params(), g, f([0.0, 5.0, 9.0]), rel, f(0.05),
                                             **kw)
    b = integrate.simulate_ensemble_per_drop(m, params(), g, f([0.0, 5.0, 9.0]), rel, f(0.05),
                                             early_exit=False, **kw)
    _assert_equal(a, b, ATOL)
    tl = np.asarray(a.t_land)
    assert np.isfinite(tl).all() and tl[0] < 0.3 * tl[1]
    y = np.asarray(a.y[0])
    landed = np.asarray(a.landed[0])
    assert (y[landed] == y[landed][0]).all()          # frozen after landing


def test_early_exit_simulate_batch_per_sonde_ground():
    g = _field()
    n = 3
    stack = lambda tree: jax.tree_util.tree_map(lambda x: jnp.stack([x] * n), tree)  # noqa: E731
    p, w = stack(params()), stack(g)
    rel = integrate.Release(z=f([200.0, 120.0, 90.0]), vz_offset=f([-11.6] * 3),
                            alpha0=f([0.0] * 3))
    zg = f([0.0, 40.0, 80.0])
    m = models.get_model("point")
    args = (m, p, w, f([0.0, 3.0, 6.0]), rel, zg, f(0.05), 10, 41)
    a = integrate.simulate_batch(*args)
    b = integrate.simulate_batch(*args, early_exit=False)
    _assert_equal(a, b, ATOL)
    assert np.all(np.asarray(a.y[:, -1, 2]) <= np.asarray(zg) + 1e-9)


def _loss(cd, inertia, early_exit, name="alternative"):
    p = dataclasses.replace(params(), cd=cd, inertia=inertia)
    tr = integrate.simulate_ensemble(models.get_model(name), p, _field(), f([0.0, 20.0]),
                                     release(z=120.0), f(0.05), 10, 25, early_exit=early_exit)
    return jnp.sum(tr.y[..., 0] ** 2) + jnp.sum(tr.t_land) + jnp.sum(tr.accel[..., 2])


@pytest.mark.parametrize("name", ["point", pytest.param("alternative", marks=pytest.mark.slow)])
def test_gradients_through_the_early_exit_equal_the_masked_scans(name):
    x = (f(0.61), f(0.005))
    g1 = jax.grad(_loss, argnums=(0, 1))(*x, True, name)
    g0 = jax.grad(_loss, argnums=(0, 1))(*x, False, name)
    for a, b in zip(g1, g0):
        assert np.isfinite(float(a)) and float(a) == pytest.approx(float(b), rel=1e-12)
    # forward mode (jvp, jacfwd) too
    j1 = jax.jacfwd(_loss, argnums=(0, 1))(*x, True, name)
    for a, b in zip(j1, g0):
        assert float(a) == pytest.approx(float(b), rel=1e-10)
    # and against a finite difference in cd
    h = 1e-6
    fd = (_loss(x[0] + h, x[1], True, name) - _loss(x[0] - h, x[1], True, name)) / (2 * h)
    assert float(g1[0]) == pytest.approx(float(fd), rel=1e-5)


def test_value_and_grad_checkpointed_under_early_exit():
    def loss(cd, ckpt):
        p = dataclasses.replace(params(), cd=cd)
        tr = integrate.simulate_ensemble(models.get_model("point"), p, _field(), f([0.0, 5.0]),
                                         release(z=120.0), f(0.05), 10, 25, checkpoint=ckpt)
        return jnp.sum(tr.y[..., 3] ** 2)

    v0, g0 = jax.value_and_grad(loss)(f(0.61), False)
    v1, g1 = jax.value_and_grad(loss)(f(0.61), True)
    assert float(v1) == float(v0) == float(loss(f(0.61), False))
    assert float(g1) == pytest.approx(float(g0), rel=1e-12)


def test_early_exit_does_not_retrace_on_new_values():
    g = _field()
    _ens("alternative", g, [0.0, 4.0], 21)
    n0 = integrate.simulate_ensemble._cache_size()
    p2 = dataclasses.replace(params(), cd=f(0.7), inertia=f(0.006))
    integrate.simulate_ensemble(models.get_model("alternative"), p2, _field(seed=3), f([1.0, 2.0]),
                                release(z=90.0, vz_offset=-3.0), f(0.04), 10, 21)
    assert integrate.simulate_ensemble._cache_size() == n0
