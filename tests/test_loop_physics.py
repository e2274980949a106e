"""Issue 22: the physics the loop knows. The prior of the batch-mean w (zero at the sea
surface, smooth, small column mean), the backward step of the stepwise search, the groups read
from the files and the predictive check's pieces."""
import dataclasses

import numpy as np
import pytest

from dropjax.loop import CriterionSettings, EffectSettings, LoopSettings, build_samples
from dropjax.loop.effects import Model, predict
from dropjax.loop.effects.motion import LayerProjection, layer_mean_scatter, w_prior_covariance
from dropjax.loop.predictive import _interval, band_means


def test_the_w_prior_vanishes_at_the_surface_and_is_a_covariance():
    st = EffectSettings(z_top_m=10000.0)
    K = w_prior_covariance(st)
    sd = np.sqrt(np.diag(K))
    assert np.all(np.linalg.eigvalsh(K) > -1e-12) and np.allclose(K, K.T)
    assert sd[0] < 0.25 * st.w_prior_sd_ms           # 0-500 m: w is near 0 at the sea
    assert sd[-1] == pytest.approx(st.w_prior_sd_ms, rel=1e-3)   # aloft: the stated scale
    four = np.sqrt(np.diag(w_prior_covariance(dataclasses.replace(st, w_prior_flights=4))))
    assert four == pytest.approx(sd / 2)             # the mean of 4 independent flights
    corr = K[5, 6] / np.sqrt(K[5, 5] * K[6, 6])      # neighbours 500 m apart, 1 km length
    assert 0.6 < corr < 0.9


class _Flat:
    """Samples of a fake batch: ``n_s`` sondes, every layer 0-10 km, 40 samples each."""

    def __init__(self, n_s=20, per=40, top=10000.0):
        z = np.tile(np.repeat(np.arange(250.0, top, 500.0), per), n_s)
        self.z = z
        self.sonde = np.repeat(np.arange(n_s), z.size // n_s)
        self.n = z.size

    def sonde_slices(self):
        return {int(s): np.flatnonzero(self.sonde == s) for s in np.unique(self.sonde)}


def _posterior_w(resid_layer_means, data_sd, **kw):
    st = EffectSettings(z_top_m=10000.0, w_data_sd_ms=data_sd, **kw)
    m = Model(settings=st)
    S = _Flat()
    proj = LayerProjection("vertical_air_motion", m, S)
    c = np.asarray(resid_layer_means)[proj.li]      # model (w cleared) - measured = w
    proj.solve(c)
    return m.shared["vertical_air_motion"], proj


def test_layer_w_is_the_data_where_they_are_precise_and_the_prior_where_not():
    zc = np.arange(250.0, 10000.0, 500.0)
    truth = 0.5 * np.sin(2 * np.pi * zc / 4000.0)    # mean ~0 over the column
    w, proj = _posterior_w(truth, data_sd=0.05)       # 20 sondes at 0.05 m/s: precise
    assert np.max(np.abs(w - truth)[3:]) < 0.05
    w_vague, _ = _posterior_w(truth, data_sd=5.0)     # noisy data: the prior (0) wins
    assert np.max(np.abs(w_vague)) < 0.1
    assert np.all(proj.posterior_sd() < 0.05 / np.sqrt(20) * 1.5)


@pytest.fixture(scope="module")
def heavier(tmp_path_factory):
    from dropjax import io
    from dropjax.loop.scenarios import write_scenario

    fit, _ = write_scenario("heavier_12pct", tmp_path_factory.mktemp("h12"), seed=1)
    S, _ = build_samples(io.read_batch(str(fit / "*QC.nc")).sondes)
    return S


@pytest.mark.parametrize("prior, ok", [({}, True),
                                       ({"w_prior_sd_ms": 5.0, "w_prior_surface_m": 1.0,
                                         "w_prior_column_mean_sd_ms": 5.0}, False)])
def test_a_drag_error_fitted_jointly_with_w_layers_goes_to_the_drag(heavier, prior, ok):
    """Every sonde 12 % heavier than its file says, fitted with a drag scale AND layer w at
    once: under the w prior (zero at the sea surface, small column mean) the drag scale takes
    the error and w stays small; with a vague prior the split is arbitrary (the two are
    confounded: at a given height every sonde falls at the same V)."""
    from dropjax.loop.fit import fit_model

    st = EffectSettings(z_top_m=9500.0, w_data_sd_ms=0.2, **prior)
    m = fit_model(Model(settings=st).with_effect("drag_scale")
                  .with_effect("vertical_air_motion"), heavier)
    c = float(np.exp(m.shared["drag_scale"][0]))
    w = m.shared["vertical_air_motion"]
    good = abs(c - 1.12) < 0.02 and np.max(np.abs(w[:17])) < 0.15
    assert good == ok, (c, np.round(w, 2))


def test_layer_mean_scatter_is_the_between_sonde_sd():
    rng = np.random.default_rng(3)
    S = _Flat(n_s=30)
    st = EffectSettings(z_top_m=10000.0)
    offsets = rng.normal(0, 0.25, 30)
    r = offsets[S.sonde] + 0.5                        # a shared part is not scatter
    assert layer_mean_scatter(S, r, st) == pytest.approx(np.std(offsets, ddof=1), rel=1e-6)


def test_band_means_and_intervals():
    S = _Flat(n_s=4, per=20, top=3000.0)
    r = np.repeat([0.1, -0.1, 0.2, -0.2], S.n // 4)
    bm = band_means(S, r, band_m=1000.0)
    assert len(bm) == 4 * 3 and bm[(2, 1)] == pytest.approx(0.2)
    sd = _interval(bm)
    assert sd[0] == pytest.approx(np.sqrt(np.mean([0.01, 0.01, 0.04, 0.04])))


@pytest.fixture(scope="module")
def batch(tmp_path_factory):
    """A small synthetic batch: two flights, the second 8 % heavier than its files say."""
    from dropjax import io
    from dropjax.loop.scenarios import write_scenario

    fit, _ = write_scenario("flight_offset", tmp_path_factory.mktemp("fo"), seed=2)
    S, _ = build_samples(io.read_batch(str(fit / "*QC.nc")).sondes)
    return S


def test_groups_come_from_the_files(batch):
    assert batch.group_counts("flight") == {"F1": 6, "F2": 6}
    assert batch.group_counts("date") == {"20240813": 12}
    assert set(batch.group_counts("lot")) == {"RSS421"}


def test_without_effect_keeps_the_others_and_refuses_what_another_needs(batch):
    st = dataclasses.replace(EffectSettings(), sonde_groups=("F1", "F2"),
                             sonde_group_counts=(6, 6))
    m = Model(settings=st).with_effect("drag_scale").with_effect("drag_scale_by_group")
    m.shared["drag_scale"][:] = 0.1
    out = m.without_effect("drag_scale_by_group")
    assert out.effects == ["drag_scale"] and out.shared["drag_scale"][0] == 0.1
    r = Model(settings=st).with_effect("drag_scale").with_effect("drag_vs_reynolds")
    assert r.shared["drag_vs_reynolds"].size == 1      # beta only: the scale is drag_scale's
    out = r.without_effect("drag_scale")               # the Reynolds law takes its own scale
    assert out.effects == ["drag_vs_reynolds"] and out.shared["drag_vs_reynolds"].size == 2


def test_the_backward_step_removes_an_effect_that_no_longer_earns_its_place(batch):
    """drag_scale then drag_scale_by_group: the group offsets explain the batch, a useless
    humidity switch added before them is removed by the backward step."""
    from dropjax.loop.cv import Folds, cross_validate, make_folds
    from dropjax.loop.fit import fit_model
    from dropjax.loop.select import _backward

    st = dataclasses.replace(EffectSettings(), sonde_groups=("F1", "F2"),
                             sonde_group_counts=(6, 6), sonde_types=("RD41",))
    m = Model(settings=st).with_effect("humidity").with_effect("drag_scale_by_group")
    folds = Folds(batch, make_folds(batch, 3, 0))
    crit = CriterionSettings(folds=3)
    cur = fit_model(m, batch)
    cv = cross_validate(folds, [m] * 3)
    rec, new, _ = _backward(cur, cv, folds, crit, batch, "drag_scale_by_group", 2,
                            log=lambda *a: None)
    assert rec is not None and rec["removed"] == "humidity"
    assert new.effects == ["drag_scale_by_group"]
    assert np.sqrt(np.mean((batch.meas - predict(new, batch)) ** 2)) < 0.35


def test_w_prior_settings_are_checked():
    bad = LoopSettings(effects=EffectSettings(w_prior_sd_ms=-1.0, w_data_sd_ms=0.0))
    errs = " ".join(bad.problems())
    assert "effects.w_prior.sd_ms = -1.0" in errs and "data_sd_ms = 0.0" in errs


def test_a_w_profile_that_is_a_drag_error_in_disguise_is_implausible():
    """A column-mean w of -0.8 m/s (or 0.5 m/s in the lowest layer) is refused as air motion;
    a 0.5 m/s wave with a mean near 0 and w near 0 at the surface is not."""
    from dropjax.loop.effects import EFFECTS

    S = _Flat()
    m = Model(settings=EffectSettings(z_top_m=10000.0)).with_effect("vertical_air_motion")
    eff = EFFECTS["vertical_air_motion"]
    zc = np.arange(250.0, 10000.0, 500.0)
    m.shared["vertical_air_motion"] = 0.5 * np.sin(2 * np.pi * zc / 4000.0) * (zc > 300)
    assert eff.implausible(m, S) == ""
    m.shared["vertical_air_motion"] = np.full(zc.size, -0.8)
    assert "drag error in disguise" in eff.implausible(m, S)
    m.shared["vertical_air_motion"] = np.where(zc < 500, 0.5, 0.0)
    assert "sea surface" in eff.implausible(m, S)


def test_a_transient_whose_time_scale_hits_its_bound_is_implausible():
    from dropjax.loop.effects import EFFECTS

    m = Model(settings=EffectSettings()).with_effect("release_transient")
    eff = EFFECTS["release_transient"]
    m.shared["release_transient"] = np.array([2.0, np.log(8.0)])
    assert eff.implausible(m, None) == ""
    m.shared["release_transient"] = np.array([0.3, np.log(60.0)])
    assert "runs into the bound" in eff.implausible(m, None)


def test_the_w_profiles_law_part_is_the_laws_error_on_the_layer_fall_speed():
    """A drag scale c on m/(CD A) moves V by sqrt(c): an SD s of log c is an SD V s / 2 of
    every layer's w, the same error for the whole column."""
    from dropjax.io.synthetic import synthetic_fall
    from dropjax.loop.report import _law_part_of_w, w_profile

    S, _ = build_samples([synthetic_fall(None, seed=k, z0=4000.0) for k in range(4)])
    st = EffectSettings(z_top_m=5000.0)
    m = Model(settings=st, effects=["drag_scale"], shared={"drag_scale": np.array([0.05])})
    li = np.clip((S.z // st.layer_m).astype(int), 0, st.n_layers() - 1)
    var = _law_part_of_w(m, S, li, (["drag_scale.log_c"], np.array([[0.01 ** 2]])))
    V = predict(m, S)
    for k in np.unique(li):
        assert np.sqrt(var[k]) == pytest.approx(0.5 * 0.01 * V[li == k].mean(), rel=1e-4)
    wp = w_profile(m, S, (["drag_scale.log_c"], np.array([[0.01 ** 2]])))
    se, law, tot = (np.array(wp[k], float) for k in ("se_ms", "se_law_ms", "se_total_ms"))
    assert tot == pytest.approx(np.sqrt(se ** 2 + law ** 2))
    assert np.all(w_profile(m, S)["se_law_ms"] == np.zeros(len(wp["z_m"])))
