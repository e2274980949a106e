"""`dropjax-loop` end to end (Hydra app in a subprocess) and the loop against bad input: every
file-level problem is listed in the report with its reason, the batch goes on, and the report
is written atomically (never half); a batch without usable sondes exits non-zero, no report."""
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from dropjax.fall import DragLawFile
from dropjax.io import write_aspen_qc_like
from dropjax.io.synthetic import synthetic_fall, write_synthetic_set
from dropjax.loop import CriterionSettings, LoopError, LoopSettings, run_loop, write_report_atomic

SETTINGS = LoopSettings(criterion=CriterionSettings(folds=3))


def _app(*overrides, cwd=None):
    return subprocess.run([sys.executable, "-m", "dropjax.apps.loop", *overrides],
                          capture_output=True, text=True, cwd=cwd, timeout=300, check=False)


def _rewrite(src: Path, dst: Path, edit) -> Path:
    with xr.open_dataset(src, decode_times=False, mask_and_scale=False) as ds:
        ds = edit(ds.load())
    ds.to_netcdf(dst)
    return dst


def _bad_files(folder: Path, good: Path) -> dict:
    """One file per file-level problem (next to good ones); returns name -> expected code."""
    (folder / "D20240813_230001QC.nc").write_bytes(b"")
    (folder / "D20240813_230002QC.nc").write_text("this is not a netCDF file\n")
    _rewrite(good, folder / "D20240813_230003QC.nc", lambda ds: ds.drop_vars(["pres"]))

    def shuffle(ds):
        t = ds["time"].values.copy()
        t[[10, 11]] = t[[11, 10]]
        return ds.assign_coords(time=t) if "time" in ds.coords else ds.assign(time=("time", t))

    _rewrite(good, folder / "D20240813_230004QC.nc", shuffle)

    def all_nan(ds):
        ds["tdry"].values[:] = -999.0
        return ds

    _rewrite(good, folder / "D20240813_230005QC.nc", all_nan)
    mini = synthetic_fall("drag_scale", seed=99, z0=5000.0, mass_kg=0.158, chute_area_m2=0.04,
                          launch_time="2024-08-13T23:00:06.000", sonde_id="977777777")
    write_aspen_qc_like(mini, folder / "D20240813_230006QC.nc")

    def no_dz(ds):  # readable, but no fall speed: the loop itself rejects it
        ds["dz"].values[:] = -999.0
        return ds

    _rewrite(good, folder / "D20240813_230007QC.nc", no_dz)
    return {"D20240813_230001QC.nc": "empty", "D20240813_230002QC.nc": "not_netcdf",
            "D20240813_230003QC.nc": "missing_variables",
            "D20240813_230004QC.nc": "non_monotonic_time", "D20240813_230005QC.nc": "all_nan",
            "D20240813_230006QC.nc": "mixed_sonde_type",
            "D20240813_230007QC.nc": "too_few_samples"}


@pytest.fixture(scope="module")
def sets(tmp_path_factory):
    root = tmp_path_factory.mktemp("loopapp")
    fit = write_synthetic_set(root / "fit", 6, "drag_scale", seed=11, z0_range=(5000., 7000.))
    write_synthetic_set(root / "hold", 3, "drag_scale", seed=12, first_index=40,
                        z0_range=(5000., 7000.))
    bad = root / "mixed"
    write_synthetic_set(bad, 6, "drag_scale", seed=11, z0_range=(5000., 7000.))
    expected = _bad_files(bad, fit["paths"][0])
    allbad = root / "allbad"
    allbad.mkdir()
    _bad_files(allbad, fit["paths"][0])
    for p in list(allbad.glob("*_230006QC.nc")):  # keep only files that cannot give a fall
        p.unlink()
    return {"root": root, "expected": expected}


def test_loop_survives_every_file_level_problem(sets):
    r = run_loop(sets["root"] / "mixed", sets["root"] / "hold", SETTINGS, mixed="reject",
                 log=lambda *a: None).report
    got = {Path(x["path"]).name: x["code"] for x in r["data"]["fit"]["rejected"]}
    assert got == sets["expected"]
    for x in r["data"]["fit"]["rejected"]:
        assert x["reason"] and Path(x["path"]).name in x["reason"] or x["code"] == \
            "too_few_samples"
    assert len(r["data"]["fit"]["sondes"]) == 6
    assert r["effects_added"][0] == "drag_scale"  # the batch went on


def test_all_rejected_batch_raises_a_clear_loop_error(sets):
    with pytest.raises(LoopError, match=r"0 usable sonde\(s\) of 6 file\(s\)") as err:
        run_loop(sets["root"] / "allbad", None, SETTINGS, log=lambda *a: None)
    assert "empty" in str(err.value) and "not_netcdf" in str(err.value)


def test_report_is_written_atomically(tmp_path, monkeypatch):
    path = write_report_atomic({"a": 1}, tmp_path / "loop_report.json")
    from dropjax.loop import report

    def broken_dump(obj, fh, **kw):
        fh.write('{"half": ')
        raise RuntimeError("disk full")

    monkeypatch.setattr(report.json, "dump", broken_dump)
    with pytest.raises(RuntimeError):
        write_report_atomic({"b": 2}, path)
    assert json.loads(path.read_text()) == {"a": 1}  # the old report, whole
    assert [p.name for p in tmp_path.iterdir()] == ["loop_report.json"]  # no temp left


def test_app_end_to_end(sets, tmp_path):
    run_dir = tmp_path / "run"
    res = _app(f"data={sets['root'] / 'mixed'}", f"holdout={sets['root'] / 'hold'}",
               "criterion.folds=3", f"hydra.run.dir={run_dir}")
    assert res.returncode == 0, res.stderr[-3000:]
    rep = json.loads((run_dir / "loop_report.json").read_text())
    assert rep["effects_added"][0] == "drag_scale"
    assert rep["rms_after_ms"] < 0.8 * rep["rms_before_ms"]
    step = rep["steps"][0]
    for key in ("effect", "params", "criterion", "rms_fit_before_ms", "rms_fit_after_ms",
                "rms_heldout_before_ms", "rms_heldout_after_ms"):
        assert key in step
    z = np.array(rep["w_profile"]["z_m"])
    assert len(rep["w_profile"]["w_ms"]) == z.size and np.all(np.diff(z) <= 500)
    # mixed: keep (the default): the mini sonde is kept, every other bad file rejected
    assert {Path(x["path"]).name for x in rep["data"]["fit"]["rejected"]} == set(
        sets["expected"]) - {"D20240813_230006QC.nc"}
    assert rep["data"]["fit"]["types"] == {"RD41": 6, "mini": 1}
    law = DragLawFile.read(run_dir / "drag_law.yaml")  # the loadable final model
    assert set(law.types()) == {"RD41", "mini"} and law.model["effects"][0] == "drag_scale"
    c = rep["steps"][0]["params"]["c"]
    assert law.entry("RD41")["cd_scale"] == pytest.approx(1.0 / c, rel=1e-9)
    assert 0 < law.entry("RD41")["se_cd_scale"] < 0.05
    for fig in ("residual_vs_height.png", "residual_spectra.png", "w_profile.png"):
        assert (run_dir / fig).stat().st_size > 1000
    assert rep["config"]["samples"]["skip_record_start_s"] == 10.0


def test_app_empty_batch_exits_nonzero_without_report(sets, tmp_path):
    run_dir = tmp_path / "run"
    res = _app(f"data={sets['root'] / 'allbad'}", f"hydra.run.dir={run_dir}")
    assert res.returncode == 2
    assert "usable sonde" in res.stderr and "Traceback" not in res.stderr
    assert not (run_dir / "loop_report.json").exists()


def test_app_bad_setting_and_missing_data(tmp_path):
    res = _app("data=/nonexistent/*QC.nc", "effects.layer_m=1000", f"hydra.run.dir={tmp_path}")
    assert res.returncode == 2 and "layer_m" in res.stderr and "Traceback" not in res.stderr
    res = _app(f"hydra.run.dir={tmp_path}")
    assert res.returncode == 2 and "data is required" in res.stderr
    assert not (tmp_path / "loop_report.json").exists()


@pytest.mark.parametrize("override, message", [
    ("baseline.r_dry=0", r"baseline\.r_dry = 0\.0: must be > 0"),
    ("samples.thin=0", r"samples\.thin = 0: must be a whole number >= 1"),
    ("samples.min_samples=-1", r"samples\.min_samples = -1: must be >= 1"),
])
def test_loop_settings_that_used_to_escape_validation_are_refused(override, message):
    """Issue 14, item 3."""
    from dropjax.loop.settings import settings_from_config
    from dropjax.configs import compose
    from dropjax.simconfig import ConfigError

    cfg = compose("loop", ["data=x", override])
    with pytest.raises(ConfigError, match=message):
        settings_from_config(cfg)


def test_a_reused_run_directory_is_refused_and_nothing_is_deleted(tmp_path):
    """Issue 26: a folder that holds an earlier run's report is refused (was: the report was
    deleted, issue 14's fix), so two runs never mix and no check deletes a file."""
    from dropjax.simconfig import ConfigError
    from dropjax.validate import check_writable

    (tmp_path / "loop_report.json").write_text("{}")
    with pytest.raises(ConfigError, match="already holds loop_report.json"):
        check_writable(tmp_path, ("loop_report.json",), claim=True)
    assert (tmp_path / "loop_report.json").read_text() == "{}"


def test_fit_loss_auto_is_huber_for_raw_d_files_only():
    from dropjax.loop.settings import settings_from_config
    from dropjax.configs import compose
    from dropjax.simconfig import ConfigError

    def loss(*overrides):
        return settings_from_config(compose("loop", ["data=x", *overrides])).effects.loss

    assert loss() == "l2"                                  # qc: ASPEN's filtered dz
    assert loss("kind=avaps_d") == "huber"                 # raw GPS vz: spikes
    assert loss("kind=avaps_d", "fit.loss=l2") == "l2"     # as asked
    with pytest.raises(ConfigError, match=r"fit\.loss = 'median'"):
        loss("fit.loss=median")


def test_library_defaults_are_the_apps_yaml():
    """The loop's Python defaults (``LoopSettings()``) are configs/loop.yaml's, setting for
    setting, but one on purpose: ``skip_record_start_s`` is 10 s for the app (ASPEN QC's
    filtered dz is off at the start of its record) and 0 for the library, whose synthetic
    records start at release with no filter edge (and the release-transient scenario lives in
    those first seconds). A new setting whose two defaults disagree fails here."""
    import dataclasses
    from importlib.resources import files

    from omegaconf import OmegaConf

    from dropjax.loop.settings import settings_from_config

    cfg = OmegaConf.load(files("dropjax.configs") / "loop.yaml")
    cfg.pop("hydra", None)
    cfg.data = "unused"

    def leaves(x, path=""):
        if dataclasses.is_dataclass(x):
            for f in dataclasses.fields(x):
                yield from leaves(getattr(x, f.name), f"{path}.{f.name}")
        else:
            yield path, x

    app, lib = dict(leaves(settings_from_config(cfg))), dict(leaves(LoopSettings()))
    differ = {k: (app[k], lib[k]) for k in app if app[k] != lib[k]}
    assert differ == {".features.skip_record_start_s": (10.0, 0.0)}
