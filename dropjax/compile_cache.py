"""JAX's persistent compilation cache for the apps: where it lives and switching it on.

A second run with the same shapes loads its compiled programs instead of compiling them
again. The app shell turns it on in its preflight (`apps.shell.preflight_or_exit`), before
anything compiles.
"""
from __future__ import annotations

from pathlib import Path

__all__ = ["COMPILE_CACHE_ENV", "compile_cache_dir", "use_compile_cache"]

#: The setting of the compiled-program cache: a folder, or `off`.
COMPILE_CACHE_ENV = "DROPJAX_COMPILE_CACHE_DIR"
_OFF = ("off", "0", "false", "no", "none")


def compile_cache_dir() -> tuple[Path | None, bool]:
    """Where the apps keep JAX's compiled programs, and whether the user chose it.

    `$DROPJAX_COMPILE_CACHE_DIR` (`off` turns the cache off: `(None, True)`), else JAX's own
    `$JAX_COMPILATION_CACHE_DIR`, else `jax/` in the dropjax cache folder (the field cache's
    rule, `windfield.default_cache_dir`: `$DROPJAX_CACHE_DIR`, `$XDG_CACHE_HOME/dropjax`,
    `~/.cache/dropjax`; written out here so that start-up does not import xarray for it).
    """
    import os

    own = os.environ.get(COMPILE_CACHE_ENV, "").strip()
    if own:
        return (None, True) if own.lower() in _OFF else (Path(own).expanduser(), True)
    if os.environ.get("JAX_COMPILATION_CACHE_DIR"):
        return Path(os.environ["JAX_COMPILATION_CACHE_DIR"]).expanduser(), True
    if os.environ.get("DROPJAX_CACHE_DIR"):
        return Path(os.environ["DROPJAX_CACHE_DIR"]).expanduser() / "jax", False
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "dropjax" / "jax", False


def use_compile_cache() -> str | None:
    """Turn on JAX's persistent compilation cache for this process (and the processes it
    starts, e.g. a sweep's launcher jobs) in `compile_cache_dir()`; every program is kept,
    however quick to compile (the apps' many small ones add up to seconds).

    Safe when runs share the folder: an entry is keyed by the program, its shapes, the
    compile options and the jax/jaxlib version, and written once; a reader that meets an
    entry another process is still writing (jax 0.10 writes in place) finds a truncated
    compressed stream, which jax reports as a warning and compiles the program itself.

    **Returns:** None, or a one-line error when the folder the user set
    (`DROPJAX_COMPILE_CACHE_DIR`, `JAX_COMPILATION_CACHE_DIR`) cannot be written (the caller
    exits with status 2). An unusable default folder only turns the cache off: a run never
    fails for want of a speed-up it was not asked for.
    """
    import os
    import sys

    from dropjax.validate import unwritable_parent

    path, chosen = compile_cache_dir()
    if path is None:
        return None
    bad = unwritable_parent(path)
    if bad is None and path.exists() and not os.access(path, os.W_OK | os.X_OK):
        bad = path, "not_writable"
    if bad is not None:
        if not chosen:
            return None
        p, why = bad
        what = {"not_dir": f"{p} is not a folder", "not_writable": f"{p} is not writable"}.get(
            why, f"no file can be created in {p} ({why})")
        key = COMPILE_CACHE_ENV if os.environ.get(COMPILE_CACHE_ENV) else "JAX_COMPILATION_CACHE_DIR"
        return (f"{key} = {path}: cannot hold the compiled-program cache, {what}; set "
                f"{COMPILE_CACHE_ENV}=<folder>, or {COMPILE_CACHE_ENV}=off")
    settings = {"jax_compilation_cache_dir": str(path),  # JAX's own variables, where set, win
                "jax_persistent_cache_min_compile_time_secs": float(os.environ.get(
                    "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")),
                "jax_persistent_cache_min_entry_size_bytes": int(os.environ.get(
                    "JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES", "-1"))}
    if "jax" in sys.modules:  # already imported (a test, a notebook): its config is read
        import jax

        for k, v in settings.items():
            jax.config.update(k, v)
    for k, v in settings.items():  # before jax's import: its defaults, also in child processes
        os.environ[k.upper()] = str(v)
    return None
