"""Issue 15, item 4: a bad setting creates no Hydra run folder (nor sweep folder), in every
app: `validate.ValidateFirst` checks before Hydra makes it."""
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

BAD = {  # app: (bad overrides, what the one message names)
    "simulate": (["wind=loglaw", "sonde.mass=-1"], "sonde.mass = -1"),
    "calibrate": (["data.sigma_pos=-1"], "data.sigma_pos = -1"),
    "loop": (["data=/nonexistent", "kind=bogus"], "kind = 'bogus'"),
    "replay": (["data=/nonexistent", "kind=bogus"], "kind = 'bogus'"),
    "retrieve": (["data=/nonexistent", "kind=bogus"], "kind = 'bogus'"),
}


def _app(app, tmp_path, *args):
    env = dict(os.environ, PYTHONPATH=str(ROOT), DROPJAX_CACHE_DIR=str(tmp_path / "cache"))
    return subprocess.run([sys.executable, "-c", f"from dropjax.apps.{app} import main; main()",
                           *args], cwd=tmp_path, env=env, capture_output=True, text=True,
                          timeout=300)


@pytest.mark.parametrize("app", sorted(BAD))
def test_bad_setting_creates_no_run_folder(app, tmp_path):
    overrides, named = BAD[app]
    run_dir = tmp_path / "out" / "run"
    r = _app(app, tmp_path, *overrides, f"hydra.run.dir={run_dir}")
    assert r.returncode == 2, r.stderr[-2000:]
    assert named in r.stderr and f"dropjax-{app}:" in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "out").exists()
    assert not (tmp_path / "outputs").exists()


def test_bad_sweep_job_creates_no_sweep_folder(tmp_path):
    sweep = tmp_path / "multi" / "sweep"
    r = _app("simulate", tmp_path, "-m", "wind=loglaw", "sonde.mass=0.35,-1",
             f"hydra.sweep.dir={sweep}")
    assert r.returncode == 2, r.stderr[-2000:]
    assert "sweep job 1 (wind=loglaw sonde.mass=-1)" in r.stderr and "sonde.mass = -1" in r.stderr
    assert not (tmp_path / "multi").exists()


def test_calibrate_checks_each_target_before_the_folder(tmp_path):
    for overrides, named in ((["target=mass_ratio", "target.skip_s=-3"], "target.skip_s = -3"),
                             (["target=drag_law"], "target=drag_law needs measured files"),
                             (["data=files", "data.path=/nonexistent.nc"], "no such file"),
                             (["data=files", "data.path=x.nc", "data.experiment=guess"],
                              "data.experiment = 'guess'")):
        r = _app("calibrate", tmp_path, *overrides, f"hydra.run.dir={tmp_path / 'out'}")
        assert r.returncode == 2 and named in r.stderr, (overrides, r.stderr[-2000:])
        assert not (tmp_path / "out").exists()


# Issue 26: output names confined to the run folder; no check deletes anything; one run per folder.

@pytest.mark.parametrize("name", ["/ABS/victim.json", "../../victim.json", "", "~/v.json"])
def test_output_names_outside_the_run_folder_are_refused(name):
    from dropjax.validate import output_name_error

    victim = name.replace("/ABS", "/tmp")
    assert output_name_error("output.json", victim) is not None
    assert output_name_error("output.json", "replay.json") is None
    assert output_name_error("output.folder", "sub/sondes") is None


@pytest.mark.parametrize("app", ["replay", "retrieve"])
def test_an_output_name_outside_the_run_folder_deletes_nothing(app, tmp_path):
    """The data-loss bug: `output.json=<a file elsewhere>` used to unlink that file at start-up
    (the stale-report removal) before the run failed on its data."""
    victim = tmp_path / "precious" / "file.json"
    victim.parent.mkdir()
    victim.write_text("keep me")
    run_dir = tmp_path / "out" / "run"
    for value in (str(victim), "../../precious/file.json"):
        r = _app(app, tmp_path, "data=/nonexistent/x.nc", f"output.json={value}",
                 f"hydra.run.dir={run_dir}")
        assert r.returncode == 2, r.stderr[-2000:]
        assert "output.json" in r.stderr and "inside the run folder" in r.stderr
        assert "Traceback" not in r.stderr
        assert victim.read_text() == "keep me"
    assert not run_dir.exists()


def test_check_writable_claims_a_folder_once_and_deletes_nothing(tmp_path):
    from dropjax.validate import RUN_MARKER, ConfigError, check_writable, run_dir_taken

    (tmp_path / ".write_probe").write_text("a user's file")
    check_writable(tmp_path, ("replay.json",), claim=True)
    assert (tmp_path / RUN_MARKER).exists() and run_dir_taken(tmp_path)
    assert (tmp_path / ".write_probe").read_text() == "a user's file"
    with pytest.raises(ConfigError, match="already used by another run"):
        check_writable(tmp_path, ("replay.json",), claim=True)
    check_writable(tmp_path / "fresh")  # only probed: still free
    assert run_dir_taken(tmp_path / "fresh") is None
    with pytest.raises(ConfigError, match="inside the run folder"):
        check_writable(tmp_path / "x", ("/etc/passwd",))


def test_a_second_run_into_a_taken_folder_is_refused_before_hydra_writes(tmp_path):
    from dropjax.validate import RUN_MARKER

    run_dir = tmp_path / "run"
    run_dir.mkdir()
    (run_dir / RUN_MARKER).write_text('{"pid": 1, "started_utc": "2026-01-01T00:00:00Z"}')
    r = _app("replay", tmp_path, "data=/nonexistent/x.nc", f"hydra.run.dir={run_dir}")
    assert r.returncode == 2 and "already used by another run" in r.stderr, r.stderr[-2000:]
    assert "Traceback" not in r.stderr
    assert sorted(p.name for p in run_dir.iterdir()) == [RUN_MARKER]  # no .hydra, no log
