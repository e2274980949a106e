"""Sweep aggregation: scores side by side, single-profile differences against the first run
(the sonde's velocity and the retrieved wind, labelled as such), a legend, the inertia said
truthfully, and a figure per numeric swept setting."""
import json

import numpy as np
import xarray as xr
import yaml

from dropjax import constants as C
from dropjax.apps.aggregate import aggregate, inertia_label


def _run(folder, vx, u=None, overrides=(), **summary):
    folder.mkdir(parents=True)
    s = {"model": "alternative", "inertia": "I1", "n_drops": vx.shape[0],
         "mean_rmse_ms": {"raw": 1.0, "find1": 0.5},
         "mean_rmse_vs_sampled_ms": {"raw": 0.8, "find1": 0.1}, "w_rmse_ms": {"eq19": 0.2}}
    s.update(summary)
    (folder / "summary.json").write_text(json.dumps(s))
    data = {"vx_on_bins": (("trajectory", "height"), vx)}
    if u is not None:
        data["u_on_bins"] = (("trajectory", "height"), u)
    xr.Dataset(data, attrs={"retrieval": "find1"}).to_netcdf(folder / "profiles.nc")
    if overrides:
        (folder / ".hydra").mkdir()
        (folder / ".hydra" / "overrides.yaml").write_text(yaml.safe_dump(list(overrides)))


def test_aggregate_compares_runs_with_the_first(tmp_path):
    base = np.linspace(20, 45, 30)[None].repeat(5, 0)
    _run(tmp_path / "0", base, u=base)
    d = np.zeros_like(base)
    d[2, 7] = 2.0  # one sample of one drop differs by 2 m/s
    _run(tmp_path / "1", base + d, u=base + 0.5 * d, inertia="I2")
    out = aggregate(tmp_path)
    row = out["runs"][1]
    assert row["vs_first.sonde_vx.max_abs_diff_ms"] == 2.0
    assert row["vs_first.sonde_vx.median_drop_max_ms"] == 0.0
    assert row["vs_first.sonde_vx.frac_within_1.5"] == 1 - 1 / base.size
    assert row["vs_first.u_find1.max_abs_diff_ms"] == 1.0  # the retrieved wind, apart
    md = (tmp_path / "comparison.md").read_text()
    assert md.startswith("# Sweep comparison: 2 runs")
    assert "I2" in md and "mean_rmse_ms.find1" in md and "## Legend" in md
    # the scores without the ensemble's sampling error, and what vs_first compares
    assert "mean_rmse_vs_sampled_ms.find1" in md and "sampling error" in md
    assert "sonde_vx" in md and "not a wind" in md and "u_find1" in md
    assert json.loads((tmp_path / "comparison.json").read_text())["runs"][0]["inertia"] == "I1"


def test_inertia_label_is_truthful():
    i1 = C.inertia("I1")
    assert inertia_label({"model": "point", "inertia": "I1", "inertia_kg_m2": i1}) \
        .startswith("-")
    assert inertia_label({"model": "alternative", "inertia": "I1",
                          "inertia_kg_m2": i1}) == f"I1: {i1:.4g} kg m2"
    heavier = C.inertia("I1", mass=0.4)
    lab = inertia_label({"model": "alternative", "inertia": "I1", "inertia_kg_m2": heavier,
                         "mass_kg": 0.4})
    assert "recomputed" in lab and "m = 0.4 kg" in lab and not lab.startswith("I1")
    assert "inertia.value" in inertia_label({"model": "alternative", "inertia": "custom",
                                             "inertia_kg_m2": 0.006})


def test_numeric_sweep_gets_a_figure_with_a_line_per_other_group(tmp_path):
    base = np.linspace(20, 45, 30)[None].repeat(3, 0)
    k = 0
    for aero in ("smooth", "turbulent"):
        for mass in (0.30, 0.35, 0.40):
            _run(tmp_path / str(k), base + k * 0.01, overrides=[f"sonde.mass={mass}",
                                                              f"aero={aero}", "wind=field"],
                 mean_rmse_ms={"raw": mass, "find1": mass / 2}, mass_kg=mass,
                 inertia_kg_m2=C.inertia("I1", mass=mass))
            k += 1
    out = aggregate(tmp_path)
    assert out["swept"]["sonde.mass"][:3] == ["0.3", "0.35", "0.4"]
    assert out["fixed"] == {"wind": "field"}
    assert out["figures"] == ["sweep_sonde.mass.png"]  # aero is not numeric: lines, not an x
    png = tmp_path / "sweep_sonde.mass.png"
    assert png.stat().st_size > 5000
    md = (tmp_path / "comparison.md").read_text()
    assert "![sweep_sonde.mass.png](sweep_sonde.mass.png)" in md
    assert "Swept: `sonde.mass` (0.3, 0.35, 0.4), `aero` (smooth, turbulent)" in md
    assert "recomputed" in md  # the inertia of a swept mass is not called "I1"
    import matplotlib.image as mpimg

    assert mpimg.imread(png).shape[0] > 200
