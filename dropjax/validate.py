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

__all__ = ["ConfigError", "Checker", "check_writable", "plain", "lookup"]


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


def check_writable(out_dir) -> None:
    """The run directory can be created and written, or `ConfigError` naming it (before any
    work: nothing is computed for a run that could not be saved)."""
    out_dir = Path(out_dir)
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
        probe = out_dir / ".write_probe"
        probe.write_text("")
        probe.unlink()
    except OSError as err:
        raise ConfigError(f"output directory {out_dir} cannot be written: {err.strerror}") from None
