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
    w = P.widen_law(law, d, draws).laws["RD41"]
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
