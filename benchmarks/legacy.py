"""Today's integrator and models, loaded from a pinned commit, for same-run speed ratios.

`load()` returns `(models, integrate)`: `dropjax/models.py` and `dropjax/integrate.py` as they
were at `BASELINE_COMMIT` (before issue 16), read with `git show` and executed as modules of
the current `dropjax` package (their relative imports, `aero` and `fall`, resolve to the
current ones, which issue 16 did not change). The benchmarks time them against the current
code in the same process, interleaved, so the ratio "vs today's code" is measured, not
remembered. Needs git and the repository's history; `None` otherwise.
"""

from __future__ import annotations

import subprocess
import sys
import types
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BASELINE_COMMIT = "13c053f"   # main before issue 16 (Dec 2026)


def _module(name: str, path: str, commit: str):
    src = subprocess.run(["git", "-C", str(ROOT), "show", f"{commit}:{path}"], check=True,
                         capture_output=True, text=True).stdout
    mod = types.ModuleType(f"dropjax._legacy_{name}")
    mod.__package__ = "dropjax"
    mod.__file__ = f"{commit}:{path}"
    sys.modules[mod.__name__] = mod
    exec(compile(src, mod.__file__, "exec"), mod.__dict__)  # noqa: S102  (pinned own source)
    return mod


def load(commit: str = BASELINE_COMMIT):
    """`(models, integrate)` of `commit`, or `None` if git or the commit is unavailable."""
    try:
        import dropjax  # noqa: F401  (the package the relative imports resolve in)

        models = _module("models", "dropjax/models.py", commit)
        integrate = _module("integrate", "dropjax/integrate.py", commit)
    except (OSError, subprocess.CalledProcessError) as err:
        print(f"legacy: cannot load {commit}: {err}", file=sys.stderr)
        return None
    return models, integrate
