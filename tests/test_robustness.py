"""scripts/robustness.py (issue 17): the aggregation and verdicts, one compile for every member
table, and (slow) a smoke run of the whole study at the small size."""
import importlib.util
import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def rob():
    spec = importlib.util.spec_from_file_location("robustness", ROOT / "scripts" / "robustness.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules["robustness"] = mod  # dataclasses look their module up while being built
    spec.loader.exec_module(mod)
    return mod


def _record(rob, cospectrum, member, **over):
    """A member record passing every row's test, with `over` changed."""
    m = {k: 1.0 for row in rob.ROWS for k in row.metrics}
    m.update(inertia_median_drop_max_ms=0.5, model_median_drop_max_ms=4.0,
             ti_bias_alt_find1=0.2, ti_bias_alt_raw=-0.5, ti_bias_point_raw=-0.7,
             az_within_2_frac=0.7, ti_bias_alt_find1_filt=-0.3, w_reduction_pct=88.0,
             flux_rmse_eq19=0.6, flux_rmse_conventional=0.7, w_mae_conventional=1.1,
             w_mae_eq19_const_cd=0.7, w_mae_eq19=0.14, w_ratio_const_eq19=5.0,
             point_eq19_const_minus_eq19=0.0, w_rmse_eq19_spline=0.8,
             w_rmse_eq19_fd=1.5, w_rmse_conventional_fd=1.8,
             d21_mean_point=0.02, d21_mean_alt=-0.02, d21_ti_point=0.05, d21_ti_alt=-0.05)
    for q in ("mean_rmse", "ti_rmse"):
        for mod in ("point", "alt"):
            m.update({f"{q}_{mod}_raw": 0.9, f"{q}_{mod}_find1": 0.3, f"{q}_{mod}_find2": 0.3})
    m.update(over)
    return dict(cospectrum=cospectrum, member=member, **m)


def test_every_row_passes_the_reference_record_and_names_known_metrics(rob):
    rec = _record(rob, "a", 0)
    for row in rob.ROWS:
        assert row.test(rec), row.key
        assert row.metrics and all(k in rec for k in row.metrics)
    assert len({r.key for r in rob.ROWS}) == len(rob.ROWS) == 13
    # every figure panel plots a metric some row reports, or a reference one
    names = {k for r in rob.ROWS for k in r.metrics} | {"w_reduction_pct"}
    for key, _, ref in rob.FIG_SCALARS:
        assert key in names or key in rec
        assert not isinstance(ref, str) or ref in rec


def test_spread_is_min_median_max_of_the_finite_values(rob):
    s = rob.spread([3.0, float("nan"), 1.0, 2.0, 10.0, None])
    assert s == dict(min=1.0, median=2.5, max=10.0, n=4)
    e = rob.spread([float("nan")])
    assert e["n"] == 0 and math.isnan(e["median"])


def test_aggregate_counts_members_that_hold_per_cospectrum_and_overall(rob):
    recs = [_record(rob, "sp", k, ti_bias_alt_find1=0.1 * (k - 1)) for k in range(4)]  # -0.1..0.2
    recs += [_record(rob, "kaimal", k, ti_bias_alt_find1=0.3 + 0.1 * k) for k in range(4)]
    recs[1]["flux_rmse_eq19"] = 0.9  # one member where Eq. 19's flux is worse
    agg = rob.aggregate(recs)
    assert set(agg) == {r.key for r in rob.ROWS}
    over = agg["alt_ti_over"]["groups"]
    # members 0 and 1 of 'sp' have bias -0.1 and 0.0: not an overestimation
    assert (over["sp"]["n"], over["sp"]["holds"]) == (4, 2)
    assert over["sp"]["failing"] == [["sp", 0], ["sp", 1]]
    assert over["kaimal"]["holds"] == 4 and over["all"]["holds"] == 6
    s = over["all"]["spread"]["ti_bias_alt_find1"]
    assert s["min"] == pytest.approx(-0.1) and s["max"] == pytest.approx(0.6)
    assert s["median"] == pytest.approx(np.median([-0.1, 0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6]))
    flux = agg["fig18_flux"]["groups"]
    assert flux["sp"]["failing"] == [["sp", 1]] and flux["kaimal"]["holds"] == 4
    assert rob.verdict(flux["all"]) == "fails in 1 of 8"
    assert rob.verdict(flux["kaimal"]) == "holds (4/4)"
    assert rob.verdict(dict(n=3, holds=0)) == "fails in all 3"
    md = rob.markdown(agg, dict(size="small", n_members=4, n_drops=50, method="fast"))
    main, per = md.split("Per co-spectrum")
    lines = [x for x in main.splitlines() if x.startswith("| ")]
    assert len(lines) == 1 + len(rob.ROWS)
    n_metrics = sum(len(r.metrics) for r in rob.ROWS)
    assert len([x for x in per.splitlines() if x.startswith("| ")]) == 1 + n_metrics
    assert "holds: sp" in lines[0] and "holds: kaimal" in lines[0]
    row = next(x for x in lines if x.startswith("| alternative model: wind finding"))
    assert "fails in 2 of 4" in row and "holds (4/4)" in row and "fails in 2 of 8" in row
    assert "-0.10 / 0.25 / 0.60" in row


def test_row_thresholds(rob):
    rows = {r.key: r for r in rob.ROWS}
    base = _record(rob, "a", 0)
    assert not rows["fig09_inertia"].test({**base, "inertia_median_drop_max_ms": 1.6})
    assert not rows["fig12_models"].test({**base, "model_median_drop_max_ms": 8.5})
    assert not rows["fig16_filter"].test({**base, "ti_bias_alt_find1_filt": 0.11})  # > 0.2 / 2
    # no overestimation to remove: the filter must not leave a positive bias
    assert not rows["fig16_filter"].test({**base, "ti_bias_alt_find1": -0.1,
                                          "ti_bias_alt_find1_filt": 0.01})
    assert not rows["fig17_eq19"].test({**base, "w_reduction_pct": 59.0})
    assert not rows["find2_find1"].test({**base, "d21_ti_alt": -0.6})
    assert not rows["fig13_14_finding"].test({**base, "ti_rmse_point_find2": 0.95})
    assert not rows["fig19_20_variants"].test({**base, "w_ratio_const_eq19": 1.9})
    assert not rows["positions_only"].test({**base, "w_rmse_eq19_spline": 1.6})


def test_member_tables_share_one_compiled_integrator():
    """What the study relies on: `aero.table_ensemble=K` changes arrays only, so every member
    runs through the integrator compiled for the first."""
    import jax

    from dropjax import integrate
    from dropjax.configs import compose
    from dropjax.simconfig import build_simulation

    def sim(k):
        return build_simulation(compose("simulate", [
            "wind=loglaw", f"aero.table_ensemble={k}", "ensemble.n_drops=2",
            "ensemble.duration=2.0"]))

    def go(s):
        return jax.block_until_ready(integrate.simulate_ensemble(
            s.model, s.params, s.wind, s.release_times, s.release, s.dt, n_inner=s.n_inner,
            n_save=s.n_save, interp=s.interp))

    a = go(sim(3))
    n0 = integrate.simulate_ensemble._cache_size()
    b = go(sim(17))
    assert integrate.simulate_ensemble._cache_size() == n0
    assert not np.allclose(np.asarray(a.cd), np.asarray(b.cd))  # and it did use the new table


@pytest.mark.slow
def test_small_study_runs_end_to_end(rob, tmp_path):
    res = rob.main(["--out", str(tmp_path), "--size", "small", "--members", "2",
                    "--cospectra", "solari_piccardo"])
    assert res["meta"]["compiles"] <= 2 + 2  # one per model (plus any of other tests)
    data = json.loads((tmp_path / "results.json").read_text())
    assert len(data["members"]) == 2 and set(data["rows"]) == {r.key for r in rob.ROWS}
    for key, row in data["rows"].items():
        for name, s in row["groups"]["all"]["spread"].items():
            assert s["n"] == 2, (key, name)
    # member 0 with the default co-spectrum is what reproduce_paper --size small computes
    assert data["members"][0]["w_reduction_pct"] == pytest.approx(88.2, abs=0.5)
    for f in ("results.md", "members.csv", "profiles.npz", "fig_scalars.png",
              "fig_profiles_ti.png", "fig_profiles_w.png", "fig_profiles_flux.png"):
        assert (tmp_path / f).stat().st_size > 100, f
