"""The hierarchical model that samples the loop's final model (``dropjax.loop.posterior``):
its fall speed is the loop's, term for term (the design is read from the effects, so a new
drag effect cannot silently drop out of the check), and its draws centre on the loop's fit."""
import numpy as np
import pytest

from dropjax.io.synthetic import synthetic_fall
from dropjax.loop import EffectSettings, build_samples
from dropjax.loop import posterior as P
from dropjax.loop.effects import Model, ScatterState, layer_index, predict


@pytest.fixture(scope="module")
def batch():
    ds = [synthetic_fall("drag_vs_reynolds", seed=k, z0=5000.0 + 300 * k,
                         sonde_id=f"90000000{k}", **({} if k % 2 else
                                                   {"mass_kg": 0.158, "chute_area_m2": 0.04}))
          for k in range(6)]
    S, _ = build_samples(ds)
    return S


def _model(S):
    types = tuple(sorted({i.type_label for i in S.sondes}))
    st = EffectSettings(z_top_m=6000.0, sonde_types=types)
    m = Model(settings=st, effects=["drag_vs_reynolds", "drag_scale_by_type",
                                    "vertical_air_motion", "sonde_drag_scatter"])
    m.shared = {"drag_vs_reynolds": np.array([0.05, 0.2]),
                "drag_scale_by_type": np.array([-0.1] * (len(types) - 1)),
                "vertical_air_motion": 0.3 * np.sin(np.arange(st.n_layers()))}
    m.local["sonde_drag_scatter"] = ScatterState(
        np.exp(0.03 * np.cos(np.arange(len(S.sondes)))))
    return m


def _cell_mean_of_model(d, m, S):
    import jax.numpy as jnp

    mu = P.cell_means(d, jnp.asarray(d.theta_fit), d.beta_fit, jnp.log(jnp.asarray(d.q_fit)),
                      jnp.asarray(d.w_fit))
    return np.asarray(mu)


def test_cell_means_are_the_loops_prediction(batch):
    S = batch
    m = _model(S)
    assert len({i.type_label for i in S.sondes}) == 2
    d = P.posterior_data(m, S, max_eval=10 ** 9)
    assert d.names == ["drag_vs_reynolds.log_c", "drag_scale_by_type.log_c_" + d.names[1][25:]]
    # the loop's own cell means of its prediction, over the same samples
    r = S.meas - predict(m, S)
    direct = d.y_cell - _cell_mean_of_model(d, m, S)
    li = layer_index(S.z, m.settings)
    cell = np.asarray(S.sonde) * m.settings.n_layers() + li
    ok = np.isfinite(r)
    _, inv, cnt = np.unique(cell[ok], return_inverse=True, return_counts=True)
    loop = (np.bincount(inv, r[ok]) / cnt)[cnt >= P.MIN_CELL_SAMPLES]
    assert direct == pytest.approx(loop, abs=1e-10)
    # evaluating the change of V at 6 samples a cell: exact at the fit, and away from it
    # (beta +0.1, the scales 5 %) the same to well under the data's 0.1-0.2 m/s noise
    thin = P.posterior_data(m, S)
    assert _cell_mean_of_model(thin, m, S) == pytest.approx(_cell_mean_of_model(d, m, S),
                                                             abs=1e-10)
    m2 = _model(S)
    m2.shared["drag_vs_reynolds"] = np.array([0.1, 0.3])
    m2.shared["drag_scale_by_type"] = m2.shared["drag_scale_by_type"] + 0.05
    exact = P.posterior_data(m2, S, max_eval=10 ** 9)
    import jax.numpy as jnp
    far = P.cell_means(thin, jnp.asarray(exact.theta_fit), exact.beta_fit,
                       jnp.log(jnp.asarray(exact.q_fit)), jnp.asarray(exact.w_fit))
    assert np.max(np.abs(np.asarray(far) - _cell_mean_of_model(exact, m2, S))) < 2e-3


def test_an_effect_not_sampled_is_held_and_named(batch):
    S = batch
    m = _model(S)
    m.effects.append("vertical_acceleration")     # held (gravity), fine
    assert "vertical_acceleration" in P.posterior_data(m, S).held


def test_laplace_normal_equations_are_the_dense_jacobians(batch):
    """The block-assembled J'J and J'r (no dense cells x sondes Jacobian) equal those of the
    dense central-difference Jacobian of the cell means in every parameter."""
    from dropjax.loop import laplace as L

    S = batch
    m = _model(S)
    d = P.posterior_data(m, S)
    x = L._start(d) + 0.01 * np.cos(np.arange(L._start(d).size))
    JtJ, Jtr, r = L._normal_equations(d, x)
    h = 1e-6
    J = np.column_stack([(L._mu(d, x + h * e) - L._mu(d, x - h * e)) / (2 * h)
                         for e in np.eye(x.size)])
    assert JtJ == pytest.approx(J.T @ J, rel=1e-6, abs=1e-8)
    assert Jtr == pytest.approx(J.T @ r, rel=1e-6, abs=1e-8)


def test_laplace_of_a_linear_gaussian_model_is_exact():
    """With w alone (the cells linear in w, Gaussian prior and noise), the Laplace posterior is
    the exact conjugate posterior: mean (J'J/s^2 + P0)^-1 J'y/s^2, covariance its inverse."""
    from dropjax.loop import laplace as L

    rng = np.random.default_rng(3)
    st = EffectSettings(z_top_m=3000.0)
    n_l, n_s = st.n_layers(), 5
    from dropjax.loop.effects.motion import w_prior_covariance

    K = w_prior_covariance(st) + 1e-6 * np.eye(n_l)
    cell_layer = np.tile(np.arange(n_l), n_s)
    n_c = cell_layer.size
    d = P.PosteriorData(names=[], theta_fit=np.zeros(0), beta_fit=None, X=np.zeros((n_c, 0)),
                        lk0=np.zeros(n_c), log_2g_rho=np.zeros(n_c), log_x=np.zeros(n_c),
                        cell=np.arange(n_c), n_cell=np.ones(n_c), v_fit_cell=np.ones(n_c),
                        v_fit_eval=np.ones(n_c), y_cell=1.0 + 0.2 * rng.standard_normal(n_c),
                        cell_layer=cell_layer, cell_sonde=np.repeat(np.arange(n_s), n_l),
                        sonde_ids=np.arange(n_s), has_q=False, has_w=True, q_fit=np.ones(n_s),
                        w_fit=np.zeros(n_l), w_chol=np.linalg.cholesky(K),
                        w_col_u=np.full(n_l, 1.0 / n_l), w_col_sd=0.05, n_layers=n_l)
    fit = L.laplace(d)
    s2 = fit["sigma"] ** 2
    J = np.zeros((n_c, n_l))
    J[np.arange(n_c), cell_layer] = -1.0
    P0 = np.linalg.inv(K) + np.outer(d.w_col_u, d.w_col_u) / d.w_col_sd ** 2
    cov = np.linalg.inv(J.T @ J / s2 + P0)
    assert fit["converged"]
    assert fit["cov"] == pytest.approx(cov, rel=1e-8, abs=1e-14)
    assert fit["x"] == pytest.approx(cov @ J.T @ (d.y_cell - 1.0) / s2, rel=1e-7, abs=1e-10)


@pytest.mark.slow
def test_laplace_agrees_with_nuts_beside_w():
    """The Reynolds law beside w layers (the scenario the sandwich gets 3x too small): the
    Laplace SDs of cd_scale, beta and the w layers within 15 % of NUTS's."""
    pytest.importorskip("numpyro")
    import tempfile

    from dropjax.loop import CriterionSettings, LoopSettings, run_loop
    from dropjax.loop import laplace as L
    from dropjax.loop.scenarios import write_scenario

    with tempfile.TemporaryDirectory() as tmp:
        fit, hold = write_scenario("reynolds_plus_w", tmp, 1)
        res = run_loop(str(fit / "*QC.nc"), hold,
                       LoopSettings(criterion=CriterionSettings(folds=3)), log=lambda *a: None)
    d = P.posterior_data(res.model, res.fit_samples)
    nuts = P.sample_posterior(d, num_warmup=300, num_samples=500, num_chains=2)
    lap = L.laplace_draws(d)
    assert np.std(lap["beta"]) == pytest.approx(np.std(nuts["beta"]), rel=0.15)
    cd_l, cd_n = (P.type_draws(d, x)["RD41"][0] for x in (lap, nuts))
    assert np.std(cd_l) == pytest.approx(np.std(cd_n), rel=0.15)
    assert np.std(lap["w"], axis=0) == pytest.approx(np.std(nuts["w"], axis=0), rel=0.15)


@pytest.mark.slow
def test_nuts_draws_centre_on_the_fit(batch):
    pytest.importorskip("numpyro")
    S = batch
    m = Model(settings=EffectSettings(z_top_m=6000.0), effects=["drag_vs_reynolds"])
    m.shared = {"drag_vs_reynolds": np.array([0.0, 0.25])}   # the generator's law, about
    d = P.posterior_data(m, S)
    draws = P.sample_posterior(d, num_warmup=150, num_samples=200, num_chains=1)
    assert draws["diagnostics"]["divergences"] == 0
    b = draws["beta"]
    # the synthetic sondes fall with beta 0.25 (re_ref 1.5e5; the loop's is 2e5: same beta)
    assert abs(np.mean(b) - 0.25) < 3 * np.std(b) + 0.02


def test_widen_law_takes_the_larger_sd_and_keeps_the_correlation():
    from dropjax import fall

    d = P.PosteriorData(names=["drag_scale.log_c"], theta_fit=np.array([0.0]), beta_fit=0.2,
                        X=np.ones((4, 1)), cell=np.arange(4), cell_sonde=np.arange(4),
                        sonde_types=["RD41"] * 4)
    rng = np.random.default_rng(0)
    draws = {"theta": rng.normal(0.0, 0.02, (4000, 1)), "beta": rng.normal(0.2, 0.01, 4000)}
    cov = [[0.01 ** 2, 0.5 * 0.01 * 0.03], [0.5 * 0.01 * 0.03, 0.03 ** 2]]
    law = fall.DragLawFile(laws={"RD41": {"cd_scale": 1.0, "beta": 0.2, "cov": cov}})
    w = P.widen_law(law, P.type_summary(d, draws)).laws["RD41"]
    c = np.asarray(w["cov"])
    assert np.sqrt(c[0, 0]) == pytest.approx(0.02, rel=0.05)     # widened to the posterior
    assert np.sqrt(c[1, 1]) == pytest.approx(0.03)                # the sandwich was larger
    assert c[0, 1] / np.sqrt(c[0, 0] * c[1, 1]) == pytest.approx(0.5)
    assert "widened" in w["se_from"]


def test_posterior_settings_are_checked_before_any_work():
    import importlib.util

    from dropjax.loop import LoopSettings

    assert any("samples >= 0" in e for e in LoopSettings(posterior_samples=-1).problems())
    errs = LoopSettings(posterior_samples=10).problems()
    has = importlib.util.find_spec("numpyro") is not None
    assert any("needs numpyro" in e for e in errs) == (not has)
    assert LoopSettings().problems() == []          # off by default: no numpyro needed
