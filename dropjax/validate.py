"""The validation idiom of every app: every bad setting named with its value, before any work.

`Checker(cfg)` reads settings by dotted key from a plain mapping (`plain` converts a Hydra
DictConfig), records what is wrong (`number`, `choice`, or `errors.append` for a check of the
app's own) and `fail_if_any` raises ONE `ConfigError` listing them all; apps turn it into one
message and exit status 2. `check_writable` checks a run directory the same way.
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Any

__all__ = ["ConfigError", "Checker", "check_writable", "plain", "lookup", "preflight_output",
           "preflight_or_exit"]


class ConfigError(ValueError):
    """A setting with a non-physical or unknown value."""


def plain(cfg) -> dict:
    """A plain dict of a Hydra/OmegaConf config (resolved), or of any mapping."""
    from omegaconf import OmegaConf

    if OmegaConf.is_config(cfg):
        return OmegaConf.to_container(cfg, resolve=True)
    return dict(cfg)


def lookup(d: dict, dotted: str, default=None):
    """`d["a"]["b"]` for `dotted = "a.b"`, or `default` where a key is absent."""
    cur: Any = d
    for k in dotted.split("."):
        if not isinstance(cur, dict) or k not in cur:
            return default
        cur = cur[k]
    return cur


class Checker:
    """Collects every bad setting (named with its value) before any work; `fail_if_any`
    raises one `ConfigError` listing them all. The validation idiom of every app."""

    def __init__(self, cfg: dict):
        self.cfg = cfg
        self.errors: list[str] = []

    def number(self, key, default=None, positive=True, allow_zero=False):
        v = lookup(self.cfg, key, default)
        try:
            x = float(v)
        except (TypeError, ValueError):
            self.errors.append(f"{key} = {v!r}: must be a number")
            return math.nan
        if not math.isfinite(x):
            self.errors.append(f"{key} = {v!r}: must be finite")
        elif positive and (x < 0 or (x == 0 and not allow_zero)):
            self.errors.append(f"{key} = {v!r}: must be {'>= 0' if allow_zero else '> 0'}")
        return x

    def choice(self, key, choices, default=None):
        v = lookup(self.cfg, key, default)
        if v not in choices:
            self.errors.append(f"{key} = {v!r}: unknown; choose one of {list(choices)}")
        return v

    def fail_if_any(self):
        if self.errors:
            raise ConfigError("invalid configuration:\n  " + "\n  ".join(self.errors))


def check_writable(out_dir, report: str | None = None) -> None:
    """The run directory can be created and written, or `ConfigError` naming it (before any
    work: nothing is computed for a run that could not be saved). `report`: the file the run
    writes last; a stale one from an earlier run in the same directory is removed now, so
    that an interrupted run never leaves new files beside an old report."""
    out_dir = Path(out_dir)
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
        probe = out_dir / ".write_probe"
        probe.write_text("")
        probe.unlink()
        if report:
            (out_dir / report).unlink(missing_ok=True)
    except OSError as err:
        raise ConfigError(f"output directory {out_dir} cannot be written: {err.strerror}") from None


def preflight_output(argv: list[str]) -> str | None:
    """Check, before Hydra creates it, that the run (or sweep) directory can be made: the
    deepest existing parent is a directory where a file can really be created (which also
    refuses /proc and /sys). Returns an error message naming the setting, or None. Hydra's
    own failure there is a traceback; this turns it into one line."""
    import os
    import tempfile

    cands = [a.split("=", 1) for a in argv if a.startswith(("hydra.run.dir=", "hydra.sweep.dir="))]
    targets = [(k, Path(v)) for k, v in cands] or [("output directory", Path.cwd() / "outputs")]
    for key, path in targets:
        p = path if path.is_absolute() else Path.cwd() / path
        while not p.exists() and p != p.parent:
            p = p.parent
        if not p.is_dir():
            return f"{key} = {path}: cannot be created, {p} is not a directory"
        if not os.access(p, os.W_OK | os.X_OK):
            return f"{key} = {path}: cannot be created, {p} is not writable"
        try:
            tempfile.TemporaryFile(dir=p).close()
        except OSError as err:
            return f"{key} = {path}: cannot be created in {p} ({err.strerror})"
    return None


def preflight_or_exit(app: str) -> None:
    """`preflight_output` of the command line; on a problem, one line and exit status 2."""
    import sys

    err = preflight_output(sys.argv[1:])
    if err:
        print(f"{app}: {err}", file=sys.stderr)
        sys.exit(2)

