"""Issue 26, the apps: hostile settings run as a user would, refused in one message, exit 2.

Each app test starts ONE subprocess that runs the app's console entry point (`main()`, as the
`dropjax-*` script does: preflight, Hydra, the callback, the run) once per hostile command
line, and reports per case the exit status and what the user saw on stderr. One process per
app, not per case: the JAX import (~4 s) is paid once. Every case must end with its exit
status, a message naming the setting, no traceback, and no run folder (a refusal before any
work) or a complete one (a run that did its work).
"""
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

DRIVER = r"""
import contextlib, importlib, io, json, os, sys, traceback
from hydra.core.global_hydra import GlobalHydra

out = []
for case in json.loads(sys.argv[1]):
    saved = {k: os.environ.get(k) for k in case.get("env", {})}
    os.environ.update(case.get("env", {}))
    sys.argv = [f"dropjax-{case['app']}"] + case["argv"]
    err, so = io.StringIO(), io.StringIO()
    rc = 0
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(so):
        try:
            importlib.import_module(f"dropjax.apps.{case['app']}").main()
        except SystemExit as e:
            rc = e.code if isinstance(e.code, int) else (0 if e.code is None else 1)
        except BaseException:
            traceback.print_exc()
            rc = 1
    GlobalHydra.instance().clear()
    for k, v in saved.items():
        os.environ.pop(k, None) if v is None else os.environ.__setitem__(k, v)
    out.append({"rc": rc, "stderr": err.getvalue(), "stdout": so.getvalue()})
print("RESULTS" + json.dumps(out))
"""


def run_cases(cases: list, tmp_path: Path) -> list[dict]:
    """Run `cases` (each `(app, argv, env)`) in one subprocess; a run folder
    `tmp_path/run<i>` per case. Returns per case `rc`, `stderr`, `stdout`, `run_dir`."""
    payload = [{"app": app, "argv": list(argv) + [f"hydra.run.dir={tmp_path / f'run{i}'}"],
                "env": env} for i, (app, argv, env) in enumerate(cases)]
    env = dict(os.environ)
    env.pop("HYDRA_FULL_ERROR", None)
    p = subprocess.run([sys.executable, "-c", DRIVER, json.dumps(payload)], cwd=tmp_path,
                       capture_output=True, text=True, timeout=900, env=env)
    line = [ln for ln in p.stdout.splitlines() if ln.startswith("RESULTS")]
    assert line, p.stdout[-3000:] + p.stderr[-3000:]
    res = json.loads(line[-1][len("RESULTS"):])
    for i, r in enumerate(res):
        r["run_dir"] = tmp_path / f"run{i}"
    return res


def assert_refused(r: dict, message: str, rc: int = 2) -> None:
    """Exit status `rc`, `message` in what the user saw, no traceback, no run folder."""
    err = r["stderr"]
    assert r["rc"] == rc, (r["rc"], err[-2000:])
    assert message in err, (message, err[-2000:])
    assert "Traceback" not in err and "HYDRA_FULL_ERROR" not in err, err[-2000:]
    assert not r["run_dir"].exists(), sorted(p.name for p in r["run_dir"].iterdir())


def _qc_folder(d: Path) -> Path:
    """Two synthetic ASPEN QC falls of ~3 km."""
    from dropjax import io
    from dropjax.io.synthetic import synthetic_fall

    d.mkdir()
    for i in range(2):
        ds = synthetic_fall("drag_scale", {"c": 1.12}, seed=i, z0=3000.0 + 150 * i,
                            sonde_id=f"90000000{i}")
        io.write_aspen_qc_like(ds, d / f"D20240813_0{i}0000QC.nc")
    return d


def _bad_laws(d: Path) -> dict:
    """drag_law.yaml files a hostile user writes: binary, ragged, asymmetric, not PSD,
    re_ref 1e300."""
    d.mkdir()
    law = "laws:\n  default: {cd_scale: 0.9, beta: 0.2, cov: %s}\n"
    files = {"binary": None, "ragged": law % "[[1.0e-4, 0, 3], [0]]",
             "asymmetric": law % "[[1.0e-4, 1.0e-5], [0, 1.0e-3]]",
             "not_psd": law % "[[1.0e-4, 1.0], [1.0, 1.0e-3]]",
             "re_ref": "re_ref: 1.0e+300\n" + law % "null"}
    for k, text in files.items():
        p = d / f"{k}.yaml"
        if text is None:
            p.write_bytes(bytes(np.random.default_rng(0).integers(0, 256, 400, dtype=np.uint8)))
        else:
            p.write_text(text)
    return {k: str(d / f"{k}.yaml") for k in files}


def _cases(tmp: Path) -> dict:
    """app -> [(argv, env, what the user must see)]: the hostile command lines of issue 26."""
    qc, laws = _qc_folder(tmp / "qc"), _bad_laws(tmp / "laws")
    a_file = tmp / "a_file"
    a_file.write_text("not a folder")
    d = f"data={qc}"
    fitted = ["drag_law=fitted", "drag_law.file"]
    return {
        "simulate": [
            (["model=xyz"], {}, "model = 'xyz': unknown; choose one of ['alternative', 'point']"),
            (["release.vz_offset=1e9"], {},
             "release.vz_offset = 1000000000.0: outside the physical range [-100, 100] m/s"),
            (["sonde.mass=1e9"], {}, "sonde.mass = 1000000000.0: outside the physical range "
                                     "[0.05, 2] kg"),
            (["ensemble.n_drops=true"], {}, "ensemble.n_drops = True: must be a whole number"),
            (["composite.n_bins=1e9"], {},
             "composite.n_bins = 1000000000.0: more than 100,000 height bins"),
            (["integrator.dt=1e-6"], {},
             "50 sonde(s) x 8e+07 RK4 steps = 4e+09 steps, about 20 min"),
            ([f"cache_dir={a_file}"], {}, f"cache_dir = {a_file}: cannot hold the wind-field "
                                          "cache"),
            ([], {"DROPJAX_CACHE_DIR": "/dev/null"}, "DROPJAX_CACHE_DIR = /dev/null: cannot "
                                                     "hold the wind-field cache"),
            ([], {"DROPJAX_CACHE_DIR": "/proc/dropjax_cache"},
             "DROPJAX_CACHE_DIR = /proc/dropjax_cache: cannot hold the wind-field cache")],
        "replay": [
            ([d, "integrator.time_margin=1e6"], {},
             "integrator.time_margin = 1e+06: more than 10 x the longest measured fall"),
            ([d, "integrator.dt=1e-6"], {}, "integrator.dt = 1e-06: below 0.001 s"),
            ([d, "drag_law.beta=50"], {}, "drag_law.beta = 50.0: outside the plausible range "
                                          "[-1, 1]"),
            ([d, "drag_law.re_ref=1e300"], {},
             "drag_law.re_ref = 1e+300: outside the plausible range [1000, 1e+07]"),
            ([d, fitted[0], f"{fitted[1]}=/dev/zero"], {},
             "drag_law.file = /dev/zero: not a regular file"),
            ([d, "sonde_params={mass_kg:-0.32,chute_area_m2:0.09,drag_coef:0.61}"], {},
             "sonde_params.mass_kg = -0.32: outside the physical range [0.05, 2] kg"),
            ([d, fitted[0], f"{fitted[1]}={laws['binary']}"], {},
             "not a text file (binary content)"),
            ([d, fitted[0], f"{fitted[1]}={laws['ragged']}"], {},
             "laws.default.cov = [[0.0001, 0, 3], [0]]: must be a 2 x 2 covariance"),
            ([d, fitted[0], f"{fitted[1]}={laws['asymmetric']}"], {}, "not symmetric"),
            ([d, fitted[0], f"{fitted[1]}={laws['not_psd']}"], {},
             "not positive semi-definite"),
            ([d, fitted[0], f"{fitted[1]}={laws['re_ref']}"], {},
             "re_ref = 1e+300: outside the plausible range [1000, 1e+07]")],
        "retrieve": [
            ([d, "drag_law.beta=50"], {}, "drag_law.beta = 50.0: outside the plausible range"),
            ([d, "sonde_params={mass_kg:0.32,chute_area_m2:0.09,drag_coef:-1}"], {},
             "sonde_params.drag_coef = -1: outside the physical range [0.01, 5]"),
            ([d, "drag_law=xyz"], {},
             "drag_law = 'xyz': unknown; choose one of ['aspen', 'fitted', 'paper']"),
            ([d, "output.folder=/proc/x"], {},
             "output.folder = '/proc/x': must be a name inside the run folder")],
        "calibrate": [
            (["optimizer=xyz"], {}, "optimizer = 'xyz': unknown; choose one of ['adam', "
                                    "'gauss_newton', 'lbfgs', 'sgd']"),
            (["foo=1"], {}, "Could not override 'foo'"),
            (["target=mass_ratio", "data.profile.true_drag_coef=0"], {},
             "data.profile.true_drag_coef = 0: outside the physical range [0.01, 5]"),
            (["target=drag_law", "data=files", f"data.path={qc}", "target.re_ref=1e300"], {},
             "target.re_ref = 1e+300: outside the plausible range [1000, 1e+07]"),
            (["-m", "optimizer=adam,xyz"], {},
             "sweep job 1 (optimizer=xyz): optimizer = 'xyz': unknown")],
        "loop": [
            ([d, "criterion.max_steps=-1"], {},
             "criterion.max_steps = -1: must be a whole number >= 0"),
            ([d, "sonde_params={mass_kg:-0.32,chute_area_m2:0.09,drag_coef:0.61}"], {},
             "sonde_params.mass_kg = -0.32: outside the physical range [0.05, 2] kg"),
            ([d, "criterion.folds=true"], {}, "criterion.folds = True: must be a number")],
    }


@pytest.fixture(scope="module")
def hostile(tmp_path_factory):
    """Every app's hostile command lines, run in ONE subprocess (one JAX import), plus the
    one replay that does its work: a sonde 6 times lighter does not land inside the margin,
    so the summary line has no fall-time error to show (a logging TypeError after the work).
    Returns app -> [(result, message)] and the finished replay's result."""
    tmp = tmp_path_factory.mktemp("hostile")
    cases = _cases(tmp)
    flat = [(app, argv, env) for app, cs in cases.items() for argv, env, _ in cs]
    flat.append(("replay", [f"data={tmp / 'qc'}", "integrator.time_margin=1", "figures=false",
                            "baseline=null",
                            "sonde_params={mass_kg:0.05,chute_area_m2:0.09,drag_coef:0.61}"], {}))
    res = run_cases(flat, tmp)
    out, k = {}, 0
    for app, cs in cases.items():
        out[app] = [(res[k + i], msg) for i, (_, _, msg) in enumerate(cs)]
        k += len(cs)
    return out, res[-1]


@pytest.mark.parametrize("app", ["simulate", "replay", "retrieve", "calibrate", "loop"])
def test_hostile_settings_are_refused_before_any_work(hostile, app):
    """One message naming the setting, exit 2, no traceback, no run folder."""
    for r, message in hostile[0][app]:
        assert_refused(r, message)


def test_replay_whose_sondes_do_not_land_ends_cleanly_with_a_complete_folder(hostile):
    done = hostile[1]
    assert done["rc"] == 0 and "Traceback" not in done["stderr"], done["stderr"][-3000:]
    rep = json.loads((done["run_dir"] / "replay.json").read_text())
    assert rep["summary"]["fall_time_abs_err_pct_median"] is None
    assert (done["run_dir"] / "replay.nc").exists()
    log = (done["run_dir"] / "replay.log").read_text()
    assert "median |fall-time error| - %" in log and "had not landed" in log


# the pieces, in process (fast)

def test_results_that_are_not_physical_are_named_and_refused():
    from dropjax import sanity
    from dropjax.calibrate.tasks import check_fitted as _check_fit
    from dropjax.retrieve.batch_run import not_physical as _not_physical

    res = sanity.Results("check the drag law")
    res.speed("vz", np.array([-12.0, 215.0, np.nan, np.inf]), sanity.FALL_SPEED_MAX)
    res.within("RMSE", 2.7e68, 0.0, 100.0, "m/s")
    res.within("vz ok", np.array([-11.0, np.nan]), -100.0, 100.0)
    assert res.errors == ["vz: 2 of 4 values outside [-100, 100] m/s (min -12, max 215)",
                          "RMSE = 2.7e+68: value outside [0, 100] m/s"]
    with pytest.raises(sanity.ResultError, match="nothing written.*check the drag law"):
        res.fail_if_any()
    with pytest.raises(sanity.ResultError, match=r"fitted CD = -0.51: value outside"):
        _check_fit({"fitted": -0.51, "final_loss": 0.1}, "scalar")
    with pytest.raises(sanity.ResultError, match=r"fitted K"):
        _check_fit({"fitted": [5.8, -3.0], "final_loss": 0.1}, "mass_ratio")
    _check_fit({"fitted": 0.61, "final_loss": 0.1}, "scalar")  # a clean fit passes
    w = np.full(50, -15.0)  # a CD of 1e9 in a file: w of -10 to -22 m/s
    msg = _not_physical({"w_conventional": w, "w_eq19_no_accel": w, "w_eq19": w})
    assert "mean w_eq19 = -15: value outside [-5, 5] m/s" in msg
    ok = np.linspace(-1.0, 1.0, 50)
    assert _not_physical({"w_conventional": ok, "w_eq19_no_accel": ok, "w_eq19": ok}) is None


def test_a_corrupted_field_cache_is_regenerated_with_a_warning(tmp_path, caplog):
    import xarray as xr

    from dropjax.windfield import FieldConfig, cache_path, load_or_generate
    from dropjax.windfield.cache import field_problem

    cfg = FieldConfig(nz=4, dz=20.0, nt=256, dt=0.5, method="fast")
    good = load_or_generate(cfg, tmp_path)
    assert field_problem(good, cfg) is None
    path = cache_path(cfg, tmp_path)
    bad = good.copy(deep=True)
    bad["w"].values[3, 1] = np.nan
    assert "1 non-finite values of w" in field_problem(bad, cfg)
    bad = good.copy(deep=True)
    bad["u"].values[3, 1] = 1e30
    bad.to_netcdf(path)  # the right key, corrupted data
    again = load_or_generate(cfg, tmp_path)
    assert np.array_equal(again["u"].values, good["u"].values)
    assert any("corrupted" in r.getMessage() and "above the physical 150 m/s" in r.getMessage()
               for r in caplog.records)
    with xr.open_dataset(path) as ds:  # the cache holds the good field again
        assert field_problem(ds.load(), cfg) is None


def test_the_cache_folder_is_checked_before_the_run(tmp_path, monkeypatch):
    from dropjax.validate import cache_dir_error

    assert cache_dir_error(tmp_path / "new" / "cache") is None  # created when needed
    (tmp_path / "f").write_text("")
    assert "is not a folder" in cache_dir_error(tmp_path / "f")
    monkeypatch.setenv("DROPJAX_CACHE_DIR", "/dev/null")
    assert cache_dir_error().startswith("DROPJAX_CACHE_DIR = /dev/null")
    assert cache_dir_error(str(tmp_path)) is None  # the setting wins over the variable


def test_an_oversized_or_endless_drag_law_file_is_not_read(tmp_path):
    from dropjax import fall

    big = tmp_path / "big.yaml"
    big.write_text("laws:\n  default: {cd_scale: 1.0}\n# " + "x" * (2 << 20))
    with pytest.raises(fall.DragLawError, match="more than a drag_law.yaml can be"):
        fall.DragLawFile.read(big)
    with pytest.raises(fall.DragLawError, match="not a regular file"):
        fall.DragLawFile.read("/dev/zero")
    with pytest.raises(fall.DragLawError, match=r"laws.default.cd_scale = True: must be a number"):
        (tmp_path / "b.yaml").write_text("laws:\n  default: {cd_scale: true}\n")
        fall.DragLawFile.read(tmp_path / "b.yaml")
    ok = fall.DragLawFile(laws={"default": {"cd_scale": 0.9, "beta": 0.2,
                                            "cov": [[1e-4, 1e-6], [1e-6, 1e-3]]}}).write(
        tmp_path / "ok.yaml")
    assert fall.DragLawFile.read(ok).covariance("x")[0, 1] == 1e-6
