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
