"""Every config option composes and builds; bad values fail before any compilation."""
import itertools
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

from dropjax.configs import compose
from dropjax import integrate, wind
from dropjax.simconfig import ConfigError, build_simulation

CONFIGS = Path(__file__).resolve().parents[1] / "configs"


def _cfg(*overrides):
    return compose("simulate", overrides)


def _options(group):
    return sorted(p.stem for p in (CONFIGS / group).glob("*.yaml"))


def _probe(nt=65536, dt=0.1):
    return wind.GriddedWind(uvw=jnp.zeros((nt, 2, 3)), t0=jnp.asarray(0.0), dt=jnp.asarray(dt),
                            z0=jnp.asarray(5.0), dz=jnp.asarray(595.0))


@pytest.fixture(scope="module")
def measured_file(tmp_path_factory):
    """A synthetic sonde in the ASPEN QC layout (the options that read a measured file)."""
    from dropjax import io
    from dropjax.io.synthetic import synthetic_sonde

    path = tmp_path_factory.mktemp("sounding") / "DSYNTHQC.nc"
    return io.write_aspen_qc_like(synthetic_sonde(z0=3000.0), path)


def _file_overrides(group, opt, measured_file, drag_law_file):
    """Options whose config needs a file (`???`) get one."""
    text = (CONFIGS / group / f"{opt}.yaml").read_text()
    if "file: ???" not in text:
        return []
    return [f"{group}.file={drag_law_file if group == 'drag_law' else measured_file}"]


def test_every_group_option_composes_and_builds(measured_file, tmp_path):
    from dropjax.fall import DragLawFile

    law = DragLawFile(laws={"default": {"cd_scale": 0.9, "beta": 0.2}}).write(
        tmp_path / "drag_law.yaml")
    groups = ["model", "inertia", "aero", "ensemble", "wind", "field", "retrieval", "vertical",
              "sonde", "air", "drag_law"]
    assert all(_options(g) for g in groups)
    for g in groups:
        for opt in _options(g):
            cfg = _cfg(f"{g}={opt}", *_file_overrides(g, opt, measured_file, law))
            sim = build_simulation(cfg, gridded_wind=_probe())
            assert sim.release_times.ndim == 1 and sim.n_inner == 10
            if cfg.wind.kind == "gridded":
                from hydra.utils import instantiate
                fc = instantiate(cfg.field, _convert_="all")
                assert fc.nz * fc.dz == pytest.approx(600.0)
    for m, i in itertools.product(_options("model"), _options("inertia")):
        sim = build_simulation(_cfg(f"model={m}", f"inertia={i}", "wind=loglaw"))
        assert sim.model.name == m and sim.meta["inertia_case"] == i


def test_inertia_is_computed_from_geometry_and_mass():
    a = build_simulation(_cfg("inertia=I1", "wind=loglaw")).meta["inertia_kg_m2"]
    b = build_simulation(_cfg("inertia=I1", "sonde.mass=0.7", "wind=loglaw")).meta["inertia_kg_m2"]
    assert b == pytest.approx(2 * a)


@pytest.mark.parametrize("override, message", [
    ("sonde.mass=0", r"sonde\.mass = 0.*> 0"),
    ("sonde.mass=-0.35", r"sonde\.mass = -0\.35"),
    ("integrator.dt=0", r"integrator\.dt = 0"),
    ("integrator.dt=-0.05", r"integrator\.dt = -0\.05"),
    ("integrator.dt=0.25", r"integrator\.dt = 0\.25: too large for a stable RK4 step.*pitch"),
    ("integrator.save_dt=0.33", r"save_dt = 0\.33 is not a whole multiple"),
    ("model.name=rocket", r"model\.name = 'rocket': unknown"),
    ("aero.table_ensemble=abc", r"aero\.table_ensemble = 'abc'"),
    ("ensemble.n_drops=100000000", r"ensemble\.n_drops = 100000000: the trajectories need "
                                   r"about .* GiB.*simulate_chunked"),
    ("aero.table_ensemble=999", r"aero\.table_ensemble"),
    ("air.rho=nan", r"air\.rho = .*finite"),
    ("inertia.case=I9", r"inertia\.case = 'I9'"),
    ("ensemble.n_drops=2.5", r"ensemble\.n_drops = 2\.5"),
    ("integrator.precision=float16", r"integrator\.precision = 'float16'"),
])
def test_bad_values_fail_with_the_setting_and_value(override, message):
    n0 = integrate.simulate_ensemble._cache_size()
    with pytest.raises(ConfigError, match=message):
        build_simulation(_cfg(override, "wind=loglaw"))
    assert integrate.simulate_ensemble._cache_size() == n0  # nothing compiled


def _table(tmp_path, alpha, first_cd):
    cols = "alpha_deg,CD_system,CL_system,CT_system,CD_body,CL_body,CT_body,CD_chute,CL_chute,CT_chute"
    rows = [",".join([str(a), str(first_cd if i == 1 else 0.6)] + ["0.0"] * 8)
            for i, a in enumerate(alpha)]
    p = tmp_path / "table.csv"
    p.write_text(cols + "\n" + "\n".join(rows))
    return p


def test_bad_coefficient_tables_fail_naming_the_file(tmp_path):
    p = _table(tmp_path, [-20, -10, 0, 10, 20], "nan")
    with pytest.raises(ConfigError, match=r"aero\.table: .*table\.csv: column CD_system row 2"):
        build_simulation(_cfg(f"aero.table={p}", "wind=loglaw"))
    p = _table(tmp_path, [-20, 0, -10, 10, 20], 0.6)
    with pytest.raises(ConfigError, match=r"table\.csv: alpha_deg not strictly increasing"):
        build_simulation(_cfg(f"aero.table={p}", "wind=loglaw"))


def test_release_times_outside_gridded_field_are_refused():
    nt, nz = 200, 13
    grid = wind.GriddedWind(uvw=jnp.zeros((nt, nz, 3)), t0=jnp.asarray(0.0), dt=jnp.asarray(0.5),
                            z0=jnp.asarray(5.0), dz=jnp.asarray(50.0))
    base = ["wind=loglaw", "wind.kind=gridded", "ensemble.n_drops=3"]
    cfg = _cfg(*base)
    ok = build_simulation(cfg, gridded_wind=grid)
    last = 99.5 - cfg.ensemble.duration  # releases spread up to the field's end minus the fall window
    np.testing.assert_allclose(ok.release_times, [0.0, last / 2, last])
    with pytest.raises(ConfigError, match=r"release times \[0\.0, 50\.0\].*leave the wind field"):
        build_simulation(_cfg(*base, "ensemble.t_last=50"), gridded_wind=grid)
    with pytest.raises(ConfigError, match=r"release\.z = 700\.0: above the wind field's top 605\.0"):
        build_simulation(_cfg(*base, "release.z=700"), gridded_wind=grid)


def test_a_member_of_the_table_ensemble_is_flown():
    sim = build_simulation(_cfg("aero.table_ensemble=3", "wind=loglaw"))
    from dropjax import aero

    np.testing.assert_array_equal(np.asarray(sim.params.aero.cd),
                                  np.asarray(aero.load_table("smooth", ensemble=3).cd))
    assert sim.meta["aero_table_ensemble"] == 3
    base = build_simulation(_cfg("wind=loglaw"))
    assert not np.array_equal(np.asarray(sim.params.aero.cd), np.asarray(base.params.aero.cd))


@pytest.mark.parametrize("override, message", [
    ("composite.n_bins=0", r"composite\.n_bins = 0: must be a whole number > 0"),
    ("composite.n_bins=2.5", r"composite\.n_bins = 2\.5"),
    ("composite.width=-1", r"composite\.width = -1"),
])
def test_pipeline_settings_are_refused_before_integration(override, message):
    from dropjax.experiment import check_pipeline_options

    with pytest.raises(ConfigError, match=message):
        check_pipeline_options(_cfg(override))


@pytest.mark.parametrize("seed", ["abc", 1.5, -1, True])
def test_a_field_seed_that_is_not_a_whole_number_is_refused(seed):
    from dropjax.windfield import FieldConfig

    with pytest.raises(ValueError, match=r"FieldConfig\.seed must be a whole number"):
        FieldConfig(seed=seed)
