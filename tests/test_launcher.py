"""Sweeps past one process: the local parallel (joblib) launcher runs a sweep; the SLURM
(submitit) preset composes, and the same plugin runs a job through its local executor."""
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

pytest.importorskip("hydra_plugins.hydra_joblib_launcher", reason="hydra-joblib-launcher")


def _app(tmp_path, *args, timeout=600):
    env = dict(os.environ, PYTHONPATH=str(ROOT), DROPJAX_CACHE_DIR=str(tmp_path / "cache"))
    return subprocess.run([sys.executable, "-m", "dropjax.apps.simulate", *args], cwd=tmp_path,
                          env=env, capture_output=True, text=True, timeout=timeout)


@pytest.mark.slow  # 50 s: two jobs in parallel processes, each importing JAX
def test_local_parallel_sweep_writes_every_run(tmp_path):
    sweep = tmp_path / "sweep"
    r = _app(tmp_path, "-m", "hydra/launcher=local_parallel", "model=point,alternative",
             "ensemble.n_drops=4", f"hydra.sweep.dir={sweep}")
    assert r.returncode == 0, r.stderr[-3000:]
    assert "Joblib.Parallel(n_jobs=2" in r.stdout + r.stderr
    for job, model in ((0, "point"), (1, "alternative")):
        assert (sweep / str(job) / "trajectories.nc").is_file(), (job, r.stderr[-2000:])
        overrides = (sweep / str(job) / ".hydra" / "overrides.yaml").read_text()
        assert f"model={model}" in overrides
        hydra_cfg = (sweep / str(job) / ".hydra" / "hydra.yaml").read_text()
        assert "JoblibLauncher" in hydra_cfg


def test_slurm_preset_composes_with_overrides(tmp_path):
    pytest.importorskip("hydra_plugins.hydra_submitit_launcher", reason="hydra-submitit-launcher")
    r = _app(tmp_path, "hydra/launcher=slurm", "hydra.launcher.partition=gpu",
             "hydra.launcher.gpus_per_node=1", "--cfg", "hydra", "-p", "hydra.launcher",
             timeout=120)
    assert r.returncode == 0, r.stderr[-3000:]
    out = r.stdout
    assert "SlurmLauncher" in out and "partition: gpu" in out and "gpus_per_node: 1" in out
    assert "timeout_min: 60" in out and "array_parallelism: 64" in out


@pytest.mark.slow
def test_submitit_runs_a_sweep_job_through_its_local_executor(tmp_path):
    # the SLURM launcher's code path (pickled job, submitit executor, results) without a cluster
    pytest.importorskip("hydra_plugins.hydra_submitit_launcher", reason="hydra-submitit-launcher")
    sweep = tmp_path / "sweep"
    r = _app(tmp_path, "-m", "hydra/launcher=submitit_local", "model=point",
             "ensemble.n_drops=2", "hydra.launcher.timeout_min=5", f"hydra.sweep.dir={sweep}")
    assert r.returncode == 0, r.stderr[-3000:]
    assert (sweep / "0" / "trajectories.nc").is_file()
