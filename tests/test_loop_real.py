"""`dropjax-loop` on the real falls: fit on HALO 2024, hold out HALO 2020 and P3 2020 (the
numbers of docs/loop.md). About a minute: marked slow (`pytest -m slow`). Skipped without the
shared data."""
import dataclasses
from pathlib import Path

import pytest

from dropjax.loop import LoopSettings, run_loop

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "real" / \
    "pydropsonde_example"
pytestmark = [pytest.mark.slow,
              pytest.mark.skipif(not DATA.is_dir(), reason="shared real data not present")]


def _run(mixed):
    st = LoopSettings()
    # the app's default: skip ASPEN's dz filter edge at the start of each record
    st = dataclasses.replace(st, features=dataclasses.replace(st.features,
                                                              skip_record_start_s=10.0))
    return run_loop(str(DATA / "HALO" / "2024*" / "Level_1" / "*QC.nc"),
                    [str(DATA / "HALO" / "2020*" / "Level_1" / "*QC.nc"),
                     str(DATA / "P3" / "2020*" / "Level_1" / "*QC.nc")], st, mixed=mixed,
                    log=lambda *a: None)


@pytest.fixture(scope="module")
def result():
    return _run("reject")  # the RD41 sondes only


@pytest.fixture(scope="module")
def report(result):
    return result.report


def test_real_falls_reynolds_law_then_sonde_scatter(report, result):
    r = report
    assert len(r["data"]["fit"]["sondes"]) == 22
    codes = sorted(x["code"] for x in r["data"]["fit"]["rejected"])
    assert codes == ["mixed_sonde_type", "mixed_sonde_type", "never_fell", "partial_fall"]
    assert len(r["data"]["holdout"]["sondes"]) == 5
    # a drag scale growing with height as a Reynolds-number dependence, then sonde scatter
    assert r["effects_added"] == ["drag_vs_reynolds", "sonde_drag_scatter"]
    law = result.drag_law.entry("RD41")  # drag_law.yaml: the replay's fit gives 0.908, 0.20
    assert law["cd_scale"] == pytest.approx(0.908, abs=0.01) and 0.005 < law["se_cd_scale"] < 0.03
    assert law["beta"] == pytest.approx(0.20, abs=0.03) and 0.02 < law["se_beta"] < 0.1
    beta = r["final_model"]["effects"]["drag_vs_reynolds"]["beta"]
    assert 0.12 < beta < 0.27            # CD ~ Re^0.2
    cd = [b["cd_effective_median"] for b in r["drag_by_height"]]
    assert cd[0] == pytest.approx(0.562, abs=0.01) and cd[-1] == pytest.approx(0.527, abs=0.01)
    assert r["rms_before_ms"] == pytest.approx(0.634, abs=0.01)
    assert r["rms_after_ms"] < 0.46 and r["rms_after_shared_only_ms"] < 0.48
    # no vertical air motion, pendulum, transient or white noise needed once drag is right
    last = {e["name"]: e for e in r["steps"][-1]["candidates"]}
    for name in ("vertical_air_motion", "pendulum", "release_transient", "gps_noise"):
        assert not last[name]["significant"]
    # the data's density beats the ISA's and a constant one, in the final model
    ab = r["air_density_ablation"]
    assert ab["isa"]["significant"] and ab["constant"]["significant"]
    # horizontal: the point model's lag |w_s|/g is what ASPEN's winds and the track show
    assert r["horizontal"]["fit"]["k_fit"] == pytest.approx(1.0, abs=0.15)


def test_real_falls_with_the_mini_sondes_kept():
    """The default (mixed: keep) adds the two mini sondes of 2024-08-31: they fall slower
    against their files' settings than the RD41s do, which a CD ~ Re^beta law with beta > 0
    cannot give them alone (their Re is lower). Issue 22: the w layers that won this step
    before (a drag error in disguise) are refused as implausible under the w prior, and the
    pair Reynolds law + law per type wins; no air motion is claimed afterwards."""
    import numpy as np

    res = _run("keep")
    r = res.report
    assert r["data"]["fit"]["types"] == {"RD41": 22, "mini": 2}
    step1 = {e["name"]: e for e in r["steps"][0]["candidates"]}
    assert step1["vertical_air_motion"]["status"] == "implausible"
    assert r["steps"][0]["effect"] == "drag_vs_reynolds+drag_scale_by_type"
    assert set(r["final_effects"]) == {"drag_vs_reynolds", "drag_scale_by_type",
                                       "sonde_drag_scatter"}
    rd41, mini = res.drag_law.entry("RD41"), res.drag_law.entry("mini")
    assert abs(rd41["cd_scale"] - 0.9085) < 2 * rd41["se_cd_scale"]   # the RD41-only law
    assert abs(rd41["beta"] - 0.196) < 2 * rd41["se_beta"]
    assert mini["cd_scale"] > 1.05                       # the minis fall slower than filed
    wp = r["w_profile"]
    w, se, n = (np.array(wp[k], float) for k in ("w_ms", "se_ms", "n_sondes"))
    ok = n >= 10
    assert np.all(np.abs(w[ok]) < 2 * se[ok])            # no campaign-mean w is claimed
    assert r["rms_after_ms"] < 0.45
    pc = r["predictive_check"]["heldout"]
    assert pc["share_inside_95"] >= 0.9 and pc["share_inside_68"] >= 0.6
    means = {p["source_file"]: p["mean_before_ms"] for p in r["per_sonde"]
             if p["set"].startswith("fit")}
    ty = {s["source_file"].split("/")[-1]: s["type_label"] for s in r["data"]["fit"]["sondes"]}
    mini_m = [m for f, m in means.items() if ty[f] == "mini"]
    rd41_m = [m for f, m in means.items() if ty[f] == "RD41"]
    assert max(mini_m) < min(sorted(rd41_m)[2:])  # slower than all but two RD41s
