"""The one shell of every app: the app's work in its Hydra run folder, and what can go wrong
turned into one line and an exit status (docs/robustness.md).

Exit statuses: 0 done; 2 bad input (`validate.ConfigError` and the app's own bad-input errors),
refused with one line naming the setting or file; 3 results that are not physical
(`sanity.ResultError`: nothing written as a result; calibrate also for a diverged fit); 1 an
internal error: one line, the traceback in the run's log, never on the terminal alone.

A run that fails after Hydra made its folder leaves `failed.json` there (the app, the exit
status, the reason, the time), so a folder is either a finished run's or says why it is not;
never one that looks like a success. It is written only into a folder this process claimed
(`validate.RUN_MARKER`): a run refused because another run holds the folder writes nothing
there.

Every app also keeps JAX's compiled programs on disk (`compile_cache.use_compile_cache`,
called by the entry-point preflight `preflight_or_exit` before anything compiles): a second
run with the same shapes loads its programs instead of compiling them again.

Each app is its settings (its `check_settings`, which `validate.ValidateFirst` runs before
Hydra writes anything), its `run(cfg, out_dir)` and three lines here: `entry(app, hydra_main)`
as its `main()`, `script = console(main)` as its console script (the process ends as soon as
the work is written: `end_process`) and `run_app(app, work, out_dir)` inside Hydra's main. Precision is
set here only (`use_precision`): the library never switches `jax_enable_x64` itself.
"""
from __future__ import annotations

import logging
import sys
from collections.abc import Callable
from pathlib import Path

from dropjax.compile_cache import COMPILE_CACHE_ENV, compile_cache_dir, use_compile_cache

__all__ = ["COMPILE_CACHE_ENV", "EXIT_BAD_INPUT", "EXIT_INTERNAL", "FAILED", "compile_cache_dir",
           "console", "end_process", "entry", "output_dir", "preflight_or_exit", "quiet_jax",
           "run_app", "use_compile_cache", "use_precision"]

EXIT_BAD_INPUT = 2
EXIT_INTERNAL = 1
FAILED = "failed.json"


def use_precision(precision: str = "float64") -> None:
    """Switch on `jax_enable_x64` for a float64 run (the one place an app does so; a float32
    run leaves JAX's default alone). Call before the settings are built: a float64 array made
    before the switch is float32."""
    if precision == "float64":
        import jax

        jax.config.update("jax_enable_x64", True)


def quiet_jax() -> None:
    """No "no TPU/GPU found" line from JAX's backend search on the terminal."""
    logging.getLogger("jax._src.xla_bridge").setLevel(logging.WARNING)


def preflight_or_exit(app: str) -> None:
    """`validate.preflight_output` and `validate.composition_error` of the command line, and
    the compiled-program cache turned on (`use_compile_cache`); on a problem, one line and exit
    status 2."""
    from dropjax.validate import composition_error, preflight_output

    argv = sys.argv[1:]
    err = (preflight_output(argv) or composition_error(app.removeprefix("dropjax-"), argv)
           or use_compile_cache())
    if err:
        print(f"{app}: {err}", file=sys.stderr)
        sys.exit(EXIT_BAD_INPUT)


def entry(app: str, hydra_main: Callable) -> None:
    """An app's `main()`: the preflight (one line and exit 2 on a bad command line or
    output folder), then its `@hydra.main` function."""
    preflight_or_exit(app)
    hydra_main()


def end_process(status: int = 0) -> None:
    """End the process now that its work is done and written: the other threads joined, every
    `atexit` function run (logging's flush among them), stdout and stderr flushed, then
    `os._exit` instead of the interpreter's teardown of its modules and objects, which frees
    what JAX, XLA, xarray and matplotlib built one object at a time (~0.5 s of every app's
    run, measured; docs/performance.md). Only for a process whose program is the app: the
    console scripts (`console`), never `main()` called by other code."""
    import atexit
    import os
    import threading

    for t in threading.enumerate():
        if t is not threading.current_thread() and not t.daemon:
            t.join()
    atexit._run_exitfuncs()
    for f in (sys.stdout, sys.stderr):
        try:
            f.flush()
        except (OSError, ValueError):  # a closed or broken pipe: nothing more to say
            pass
    os._exit(status)


def console(main: Callable[[], None]) -> Callable[[], None]:
    """An app's console script `dropjax-<app>` (pyproject's `[project.scripts]` names each
    app's `script = console(main)`): `main()`, then `end_process()`. A failure leaves by
    `sys.exit` as before."""
    def script() -> None:
        main()
        end_process()

    script.__doc__ = f"`{main.__module__}.main()`, then the process ends (`shell.end_process`)."
    return script


def output_dir() -> Path:
    """The Hydra run folder of the running job."""
    from hydra.core.hydra_config import HydraConfig

    return Path(HydraConfig.get().runtime.output_dir)


def _ours(out_dir: Path) -> bool:
    """Whether this process claimed `out_dir` (its `RUN_MARKER` names our pid)."""
    import json
    import os

    from dropjax.validate import RUN_MARKER

    try:
        return json.loads((out_dir / RUN_MARKER).read_text()[:1000]).get("pid") == os.getpid()
    except (OSError, ValueError, AttributeError):
        return False


def _mark_failed(out_dir: Path, app: str, status: int, reason: str) -> None:
    import time

    from dropjax.output import write_json_atomic

    if not _ours(out_dir):
        return
    try:
        write_json_atomic({"app": app, "exit_status": status, "reason": reason,
                           "utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())},
                          out_dir / FAILED)
    except OSError:  # a full or vanished folder: the message on the terminal still says it
        pass


def run_app(app: str, work: Callable, out_dir, statuses: dict | None = None):
    """`work()` with the log lines above the progress bars; returns its result.

    **Arguments:**

    - `app`: the command name that starts every message (`dropjax-replay`).
    - `work`: the app's work, a function of no arguments.
    - `out_dir`: the run folder (for `failed.json`).
    - `statuses`: more exception types and their exit statuses, checked in order after
      `ResultError` (3) and before `ConfigError` (2), e.g. calibrate's divergence.

    Exits with the status of the first matching type, or 1 for any other exception, after
    one line on stderr and the reason (with the traceback for an internal error) in the log.
    """
    import traceback

    from dropjax import progress
    from dropjax.sanity import EXIT_NOT_PHYSICAL, ResultError
    from dropjax.validate import ConfigError

    log = logging.getLogger(f"dropjax.{app.removeprefix('dropjax-')}")
    table = [(ResultError, EXIT_NOT_PHYSICAL), *(statuses or {}).items(),
             (ConfigError, EXIT_BAD_INPUT)]
    try:
        with progress.redirect_logging():  # log lines above the progress bars
            return work()
    except Exception as err:  # noqa: BLE001 - every failure ends in one line and a status
        status = next((s for t, s in table if isinstance(err, t)), None)
        if status is None:
            status = EXIT_INTERNAL
            log.error("internal error:\n%s", traceback.format_exc())
            msg = (f"internal error ({type(err).__name__}: {err}); the traceback is in the "
                   f"run's log in {out_dir}")
        else:
            log.error("%s", err)
            msg = str(err)
        _mark_failed(Path(out_dir), app, status, msg)
        print(f"{app}: {msg}", file=sys.stderr)
        sys.exit(status)
