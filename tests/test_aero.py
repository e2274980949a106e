"""Tunnel coefficient tables (NOTES section 2) and their interpolation."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.interpolate import CubicSpline

from dropjax import aero


@pytest.fixture(scope="module")
def smooth():
    return aero.read_table_csv(aero.table_path("smooth"))


def test_table_grid(smooth):
    np.testing.assert_array_equal(smooth["alpha_deg"], np.arange(-75, 76, 5))


def test_whole_system_drag_statistics(smooth):
    cd, a = smooth["CD_system"], smooth["alpha_deg"]
    # paper Section 2.2: mean 0.65, std 0.099 (15.3 %), min 0.51 at 0 deg, max 0.80 at 70 deg
    assert cd.mean() == pytest.approx(0.65, abs=0.005)
    assert cd.std() == pytest.approx(0.099, abs=0.003)
    assert cd.std() / cd.mean() == pytest.approx(0.153, abs=0.005)
    assert cd.min() == pytest.approx(0.51, abs=0.005) and a[cd.argmin()] == 0
    assert cd.max() == pytest.approx(0.80, abs=0.005) and abs(a[cd.argmax()]) == 70
    # below Hock & Franklin's 0.61 by a clear margin inside +-30 deg, above it beyond +-60
    assert (cd[np.abs(a) < 30] < 0.61 - 0.005).all()
    assert (cd[np.abs(a) > 60] > 0.61).all()
    # slightly asymmetric: lower at negative alpha (parachute in the body's wake)
    neg, pos = cd[a < 0][::-1], cd[a > 0]
    assert 0 < (pos - neg).max() < 0.03


def test_parachute_and_body(smooth):
    a = smooth["alpha_deg"]
    assert smooth["CD_chute"].mean() == pytest.approx(0.48, abs=0.005)
    assert np.ptp(smooth["CD_chute"]) < 0.05  # nearly constant
    assert np.abs(smooth["CL_chute"]).max() <= 0.1
    ct = smooth["CT_chute"]
    assert np.abs(ct).max() <= 0.4
    assert (np.sign(ct[np.abs(a) >= 10]) == -np.sign(a[np.abs(a) >= 10])).all()  # restoring
    assert smooth["CD_body"][a == 0][0] == pytest.approx(0.03, abs=0.005)
    assert smooth["CD_body"][np.abs(a) == 70].max() == pytest.approx(0.32, abs=0.02)
    assert np.abs(smooth["CL_body"]).max() <= 0.2
    assert np.abs(smooth["CT_body"]).max() <= 0.08
    # whole system = body + parachute
    for c in ("CD", "CL", "CT"):
        np.testing.assert_allclose(smooth[f"{c}_system"], smooth[f"{c}_body"] + smooth[f"{c}_chute"],
                                   atol=2e-5)


def test_whole_system_lift_and_torque(smooth):
    a = smooth["alpha_deg"]
    assert smooth["CL_system"].mean() == pytest.approx(0.0011, abs=2e-4)
    assert smooth["CT_system"].mean() == pytest.approx(0.0033, abs=2e-4)
    assert np.abs(smooth["CL_system"]).max() <= 0.2
    assert np.abs(smooth["CT_system"]).max() <= 0.4
    big = np.abs(a) >= 10
    assert (np.sign(smooth["CT_system"][big]) == -np.sign(a[big])).all()


def test_turbulent_lowers_system_drag_and_lift(smooth):
    turb = aero.read_table_csv(aero.table_path("turbulent"))
    a = smooth["alpha_deg"]
    tested = (a >= 15)
    assert (turb["CD_system"][tested] < smooth["CD_system"][tested]).all()
    assert turb["CL_system"][tested].mean() < smooth["CL_system"][tested].mean()
    np.testing.assert_allclose(turb["CD_system"], turb["CD_system"][::-1])  # symmetric assumed
    np.testing.assert_allclose(turb["CD_body"][tested], smooth["CD_body"][tested])


@pytest.mark.parametrize("interp", aero.INTERPOLATIONS)
def test_exact_at_knots(interp):
    t = aero.load_table()
    itp = aero.prepare(t, interp)
    got = jax.vmap(lambda x: aero.coefficients(itp, x))(t.alpha)
    np.testing.assert_allclose(got, t.values.T, atol=1e-12)


def test_cubic_matches_scipy_natural_spline_and_linear_matches_numpy():
    t = aero.load_table()
    x = np.linspace(float(t.alpha[0]), float(t.alpha[-1]), 257)
    ref = CubicSpline(np.asarray(t.alpha), np.asarray(t.values).T, bc_type="natural")(x)
    cub = jax.vmap(lambda a: aero.coefficients(aero.prepare(t, "cubic"), a))(jnp.asarray(x))
    np.testing.assert_allclose(cub, ref, atol=1e-12)
    lin = jax.vmap(lambda a: aero.coefficients(aero.prepare(t, "linear"), a))(jnp.asarray(x))
    np.testing.assert_allclose(lin[:, 0], np.interp(x, np.asarray(t.alpha), np.asarray(t.cd)),
                               atol=1e-12)


def test_held_constant_beyond_tested_range():
    t = aero.load_table()
    itp = aero.prepare(t)
    for edge, beyond in ((t.alpha[-1], jnp.radians(120.0)), (t.alpha[0], jnp.radians(-170.0))):
        np.testing.assert_allclose(aero.coefficients(itp, beyond), aero.coefficients(itp, edge))


def test_gradients_in_angle_and_table_match_finite_differences():
    t = aero.load_table()
    a0 = jnp.radians(12.3)

    def cd_of(alpha, cd_table):
        tab = aero.AeroTable(alpha=t.alpha, cd=cd_table, cl=t.cl, ct=t.ct)
        return aero.coefficients(aero.prepare(tab), alpha)[0]

    g_a, g_tab = jax.grad(cd_of, argnums=(0, 1))(a0, t.cd)
    h = 1e-6
    fd_a = (cd_of(a0 + h, t.cd) - cd_of(a0 - h, t.cd)) / (2 * h)
    assert g_a == pytest.approx(float(fd_a), rel=1e-6)
    for k in (13, 15, 17, 30):
        e = jnp.zeros_like(t.cd).at[k].set(h)
        fd = (cd_of(a0, t.cd + e) - cd_of(a0, t.cd - e)) / (2 * h)
        assert float(g_tab[k]) == pytest.approx(float(fd), rel=1e-5, abs=1e-9)
    # the knots bracketing 12.3 deg dominate; the spline weights sum to one
    assert float(g_tab.sum()) == pytest.approx(1.0, abs=1e-10)


def _write(path, alpha, cd):
    cols = ["alpha_deg"] + [f"{c}_{p}" for c in aero.COEFFS for p in aero.PARTS]
    rows = [[a] + [cd_i] * (len(cols) - 1) for a, cd_i in zip(alpha, cd)]
    path.write_text(",".join(cols) + "\n" + "\n".join(",".join(map(str, r)) for r in rows))
    return path


def test_bad_tables_are_refused_with_file_column_and_value(tmp_path):
    p = _write(tmp_path / "nan.csv", [-10, 0, 10, 20], [0.6, float("nan"), 0.6, 0.6])
    with pytest.raises(ValueError, match=r"nan\.csv.*CD_system.*row 2.*alpha_deg=0\.0"):
        aero.load_table(path=p)
    p = _write(tmp_path / "unsorted.csv", [-10, 10, 0, 20], [0.6] * 4)
    with pytest.raises(ValueError, match=r"unsorted\.csv.*not strictly increasing.*10\.0 then 0\.0"):
        aero.load_table(path=p)
    p = tmp_path / "short.csv"
    p.write_text("alpha_deg,CD_system\n0,0.5\n")
    with pytest.raises(ValueError, match="lacks column"):
        aero.load_table(path=p)


def test_a_table_with_a_negative_or_zero_drag_coefficient_is_refused(tmp_path):
    """Issue 14, item 3: a negative CD is not physics."""
    src = aero.table_path("smooth").read_text().splitlines()
    header, rows = src[0], src[1:]
    cols = header.split(",")
    j = cols.index("CD_body")
    bad = rows[:]
    f = bad[3].split(",")
    f[j] = "-0.2"
    bad[3] = ",".join(f)
    p = tmp_path / "neg.csv"
    p.write_text("\n".join([header] + bad) + "\n")
    with pytest.raises(ValueError, match=r"CD_body row 4 .* -0\.2; a drag coefficient must be"):
        aero.read_table_csv(p)
