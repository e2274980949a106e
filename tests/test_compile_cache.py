"""The apps' persistent compilation cache (`apps.shell.use_compile_cache`, issue 25): a second
process loads its programs instead of compiling them, two processes can share the folder, and
a folder the user set that cannot be written is one line and exit status 2."""
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

# one process: the cache on as the apps turn it on, one program compiled, jax's cache events
# counted (a hit means the program was loaded from the folder, not compiled)
PROGRAM = """
import sys
from dropjax.apps.shell import use_compile_cache
assert use_compile_cache() is None
import jax, jax.numpy as jnp
from jax._src import monitoring
hits = []
monitoring.register_event_listener(
    lambda name, **kw: hits.append(name) if name == "/jax/compilation_cache/cache_hits" else None)
jax.config.update("jax_enable_x64", True)
f = jax.jit(lambda x: jnp.sin(x) * jnp.cumsum(x) + float(sys.argv[1]))
print(float(f(jnp.linspace(0.0, 1.0, 257)).sum()), len(hits))
"""


def _run(cache, *args, env=None):
    env = dict(os.environ, PYTHONPATH=str(ROOT), DROPJAX_COMPILE_CACHE_DIR=str(cache), **(env or {}))
    env.pop("JAX_COMPILATION_CACHE_DIR", None)
    return subprocess.Popen([sys.executable, "-c", PROGRAM, *args], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _entries(cache):
    return sorted(p.name for p in Path(cache).glob("*-cache"))


def test_second_process_loads_instead_of_compiling(tmp_path):
    cache = tmp_path / "jax"
    out1, err1 = _run(cache, "1.0").communicate(timeout=120)
    first = _entries(cache)
    assert first, err1  # the folder was created and holds the programs
    value1, hits1 = out1.split()
    assert int(hits1) == 0
    out2, err2 = _run(cache, "1.0").communicate(timeout=120)
    value2, hits2 = out2.split()
    assert value2 == value1 and int(hits2) >= 1, err2
    assert _entries(cache) == first  # nothing compiled again, nothing new written


@pytest.mark.slow
def test_two_processes_share_one_folder(tmp_path):
    cache = tmp_path / "jax"
    procs = [_run(cache, "2.0") for _ in range(2)]
    outs = [p.communicate(timeout=120) for p in procs]
    assert all(p.returncode == 0 for p in procs), [e for _, e in outs]
    assert outs[0][0].split()[0] == outs[1][0].split()[0]
    assert _entries(cache)


def test_off_and_defaults(monkeypatch, tmp_path):
    from dropjax.apps.shell import COMPILE_CACHE_ENV, compile_cache_dir
    from dropjax.windfield import default_cache_dir

    monkeypatch.delenv("JAX_COMPILATION_CACHE_DIR", raising=False)
    monkeypatch.setenv(COMPILE_CACHE_ENV, "off")
    assert compile_cache_dir() == (None, True)
    monkeypatch.delenv(COMPILE_CACHE_ENV)
    for env in ({"DROPJAX_CACHE_DIR": str(tmp_path)}, {"XDG_CACHE_HOME": str(tmp_path)}, {}):
        for k in ("DROPJAX_CACHE_DIR", "XDG_CACHE_HOME"):
            monkeypatch.delenv(k, raising=False)
        for k, v in env.items():
            monkeypatch.setenv(k, v)
        # under the field cache's folder, by the field cache's own rule
        assert compile_cache_dir() == (default_cache_dir() / "jax", False)


def test_unusable_folder(monkeypatch, tmp_path):
    from dropjax.apps.shell import COMPILE_CACHE_ENV, use_compile_cache

    monkeypatch.delenv("JAX_COMPILATION_CACHE_DIR", raising=False)
    monkeypatch.setenv(COMPILE_CACHE_ENV, "/dev/null/jax")
    err = use_compile_cache()
    assert err.startswith(f"{COMPILE_CACHE_ENV} = /dev/null/jax: cannot hold the compiled-program "
                          "cache, /dev/null is not a folder") and "\n" not in err
    # the default folder unusable (no setting): the cache is off, the run goes on
    monkeypatch.delenv(COMPILE_CACHE_ENV)
    monkeypatch.setenv("DROPJAX_CACHE_DIR", "/dev/null")
    assert use_compile_cache() is None
    assert os.environ.get("JAX_COMPILATION_CACHE_DIR") != "/dev/null/jax"


def test_app_refuses_a_bad_setting_in_one_line(tmp_path):
    env = dict(os.environ, PYTHONPATH=str(ROOT), DROPJAX_COMPILE_CACHE_DIR="/proc/dropjax_jax")
    r = subprocess.run([sys.executable, "-m", "dropjax.apps.simulate", "wind=loglaw",
                        f"hydra.run.dir={tmp_path / 'run'}"], env=env, capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(
        "dropjax-simulate: DROPJAX_COMPILE_CACHE_DIR = /proc/dropjax_jax: cannot hold the "
        "compiled-program cache"), r.stderr
    assert not (tmp_path / "run").exists()
