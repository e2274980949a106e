"""Ensembles of coefficient tables that all meet the paper's statistics (NOTES section 2)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import params, release, run

from dropjax import aero, fall, wind
from dropjax import aero_ensemble as E
from dropjax import constants as C


@pytest.fixture(scope="module")
def members():
    return E.table_ensemble(30, seed=0)


def test_generation_is_deterministic(members):
    # (its speed is not asserted here: a wall-clock bound in a unit test failed at 2.3 s on a
    # loaded 2-core machine; timings belong in benchmarks/)
    E._ensemble.cache_clear()
    again = E.table_ensemble(30, seed=0)
    assert all(np.array_equal(a[k], b[k]) for a, b in zip(members, again) for k in E.COLUMNS)
    other = E.table_ensemble(5, seed=1)
    assert not np.array_equal(other[1]["CD_system"], members[1]["CD_system"])
    again[0]["CD_system"][:] = 0.0  # copies: the cache is not changed
    assert E.table_ensemble(30, seed=0)[0]["CD_system"][15] == pytest.approx(0.51)


def test_member_zero_is_the_shipped_table(members):
    for flow in aero.FLOWS:
        shipped = aero.read_table_csv(aero.table_path(flow))
        first = E.table_ensemble(30, 0, flow)[0]
        for k in E.COLUMNS:
            np.testing.assert_array_equal(first[k], shipped[k], err_msg=f"{flow} {k}")


def test_every_member_meets_every_statistic(members):
    assert len(members) == 30
    for i, m in enumerate(members):
        assert E.check(m) == [], i
        a, cd = m["alpha_deg"], m["CD_system"]
        # the printed numbers, each within half a unit of its last digit
        assert round(cd.mean(), 2) == 0.65 and round(cd.std(), 3) == 0.099
        assert 0.1515 <= cd.std() / cd.mean() <= 0.1535
        assert round(cd.min(), 2) == 0.51 and a[cd.argmin()] == 0
        assert round(cd.max(), 2) == 0.80 and a[cd.argmax()] == 70
        assert round(m["CD_chute"].mean(), 2) == 0.48
        assert abs(m["CL_system"].mean() - 0.0011) <= 5e-5
        assert abs(m["CT_system"].mean() - 0.0033) <= 5e-5
        for c in ("CD", "CL", "CT"):
            np.testing.assert_allclose(m[f"{c}_system"], m[f"{c}_body"] + m[f"{c}_chute"],
                                       atol=2e-5)
    # the turbulent members pass the turbulent checks of test_aero
    turb = E.table_ensemble(30, 0, "turbulent")
    for s, t in zip(members, turb):
        tested = s["alpha_deg"] >= 15
        assert (t["CD_system"][tested] < s["CD_system"][tested]).all()
        np.testing.assert_allclose(t["CD_system"], t["CD_system"][::-1])


def test_members_differ(members):
    cd = np.array([m["CD_system"] for m in members])
    d = np.abs(cd[:, None] - cd[None]).max(-1)[np.triu_indices(len(cd), 1)]
    assert (d > 0.02).mean() > 0.5 and d.min() > 1e-3
    s = E.summary(members)
    assert np.ptp(s["slope"]) > 0.1 and np.ptp(s["trim_deg"]) > 0.5


def test_trim_exists_and_is_restoring_in_every_member(members):
    s = E.summary(members)
    assert np.all(np.isfinite(s["trim_deg"])) and np.all(np.abs(s["trim_deg"]) < 5)
    assert np.all(s["slope"] < -0.05)
    for m, at in zip(members, s["trim_deg"]):
        t = aero.AeroTable(*(jnp.asarray(v) for v in (np.radians(m["alpha_deg"]), m["CD_system"],
                                                        m["CL_body"], m["CT_system"])))
        itp = aero.prepare(t)
        ct = [float(aero.coefficients(itp, jnp.radians(x))[2]) for x in (at - 3, at, at + 3)]
        assert abs(ct[1]) < 1e-9 and ct[0] > 0 > ct[2]


def test_load_table_ensemble_member_under_jit():
    t = aero.load_table(ensemble=7, dtype=jnp.float64)
    m = E.table_ensemble(30, 0)[7]
    np.testing.assert_array_equal(np.asarray(t.cd), m["CD_system"])
    np.testing.assert_array_equal(np.asarray(t.cl), m["CL_body"])
    f = jax.jit(lambda x: aero.coefficients(aero.prepare(aero.load_table(ensemble=7)), x))
    np.testing.assert_allclose(f(jnp.asarray(0.0)), np.asarray(t.values[:, 15]), atol=1e-6)
    g = jax.jit(lambda tab, x: aero.coefficients(aero.prepare(tab), x))
    assert np.isfinite(np.asarray(g(t, jnp.asarray(0.3)))).all()
    np.testing.assert_array_equal(np.asarray(aero.load_table(ensemble=0).cd),
                                  np.asarray(aero.load_table().cd))
    assert aero.load_table("turbulent", ensemble=7).cd.shape == (31,)


@pytest.mark.parametrize("bad", [-1, 30, 2.5, True, "3"])
def test_bad_member_names_the_setting(bad):
    with pytest.raises(ValueError, match="aero.table_ensemble"):
        aero.load_table(ensemble=bad)


def test_member_with_a_path_is_refused(tmp_path):
    with pytest.raises(ValueError, match="aero.table_ensemble"):
        aero.load_table(path=tmp_path / "x.csv", ensemble=1)


@pytest.mark.parametrize("member", [3, 17])
def test_model_flies_a_member_table_near_its_trim_terminal_speed(member):
    """20 s in a log-law wind from 600 m with a member table: finite, and the fall speed
    near the point-object terminal speed with CD at the member's trim angle."""
    tab = aero.load_table(ensemble=member, dtype=jnp.float64)
    p = params(table=tab)
    loglaw = wind.LogLawWind(jnp.asarray(1.7), jnp.asarray(0.03))
    tr = run("alternative", loglaw, n_save=41, p=p, rel=release(vz_offset=-12.0))
    assert np.isfinite(np.asarray(tr.y)).all()
    at, _ = E.trim_point(E.table_ensemble(30, 0)[member])
    cd_trim = float(aero.coefficients(aero.prepare(tab), jnp.radians(at))[0])
    vt = float(fall.terminal_speed(C.MASS, C.RHO_TUNNEL, C.AREA, cd_trim))
    assert -float(tr.y[0, -1, 5]) == pytest.approx(vt, rel=2e-3)  # 6e-5 for members 3, 17
