"""Progress of long work on the terminal (tqdm), with Hydra's logging the one log.

Every long task (field generation, calibration, replay, the simulation's stages, the loop)
shows its progress through this module, never by hand:

    from dropjax import progress

    with progress.bar(total=n, desc="windfield[fast]", unit="freq") as bar:
        for ...:
            bar.update(1)
    for item in progress.track(items, desc="reading"):
        ...
    stages = progress.Stages(4, desc="replay")    # a few long steps of one task
    with stages("fly"):
        ...

Bars go to stderr, only when stderr is a terminal (so never into a log file, a pipe, a
SLURM output or a test's captured output); `DROPJAX_PROGRESS=0` turns them off, `=1` on
everywhere. `redirect_logging()` (the apps wrap their work in it) sends the console
handlers' log lines through `tqdm.write`, so a log line never tears a bar; the log file
Hydra writes is untouched: it stays the single record of the run.
"""
from __future__ import annotations

import contextlib
import os
import sys
from collections.abc import Iterable, Iterator

__all__ = ["StageTimer", "Stages", "bar", "enabled", "redirect_logging", "track"]

#: Seconds before a bar appears: short work shows none.
DELAY_S = 1.0


def enabled() -> bool:
    """Whether bars are shown: `DROPJAX_PROGRESS` = 0/1 decides; otherwise only on a
    terminal, and never under pytest."""
    env = os.environ.get("DROPJAX_PROGRESS", "").strip().lower()
    if env in ("0", "false", "no", "off"):
        return False
    if env in ("1", "true", "yes", "on"):
        return True
    if "PYTEST_CURRENT_TEST" in os.environ:
        return False
    try:
        return sys.stderr.isatty()
    except (AttributeError, ValueError):  # a closed or replaced stream
        return False


def bar(total: float | None = None, desc: str = "", unit: str = "it",
        disable: bool = False, **kwargs):
    """A tqdm bar on stderr (a context manager; `update(n)`, `set_postfix_str(s)`), shown
    after `DELAY_S` when `enabled()` and not `disable`; `kwargs` go to `tqdm.tqdm`."""
    from tqdm.auto import tqdm

    kwargs.setdefault("delay", DELAY_S)
    kwargs.setdefault("leave", False)
    kwargs.setdefault("mininterval", 0.5)
    kwargs.setdefault("dynamic_ncols", True)
    return tqdm(total=total, desc=desc, unit=unit, file=sys.stderr,
                disable=disable or not enabled(), **kwargs)


def track(iterable: Iterable, desc: str = "", total: int | None = None, unit: str = "it",
          **kwargs) -> Iterator:
    """`iterable` with a bar (`bar`'s settings); `total` defaults to `len(iterable)`."""
    if total is None and hasattr(iterable, "__len__"):
        total = len(iterable)
    with bar(total=total, desc=desc, unit=unit, **kwargs) as b:
        for item in iterable:
            yield item
            b.update(1)


class Stages:
    """A bar over the named steps of one task: `with stages("integrate"): ...` shows the
    step's name while it runs and counts it when it ends; `close()` at the end (or use it
    as a context manager)."""

    def __init__(self, total: int | None, desc: str = "", **kwargs):
        self.bar = bar(total=total, desc=desc, unit="step", **kwargs)

    @contextlib.contextmanager
    def __call__(self, name: str):
        self.bar.set_postfix_str(name)
        try:
            yield
        finally:
            self.bar.update(1)

    def close(self) -> None:
        self.bar.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class StageTimer(dict):
    """Seconds per stage (`with timing("field_s"): ...`, added up over repeats), each stage
    a step of a `Stages` bar when one is given (the name without `_s`)."""

    def __init__(self, stages: Stages | None = None):
        super().__init__()
        self.stages = stages

    @contextlib.contextmanager
    def __call__(self, name: str):
        import time

        step = self.stages(name.removesuffix("_s")) if self.stages is not None else None
        if step is not None:
            step.__enter__()
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self[name] = round(self.get(name, 0.0) + time.perf_counter() - t0, 4)
            if step is not None:
                step.__exit__(None, None, None)


@contextlib.contextmanager
def redirect_logging():
    """Within it, log records of the root logger's console handlers are written through
    `tqdm.write` (above any open bar); file handlers (Hydra's `<app>.log`) are untouched."""
    if not enabled():
        yield
        return
    from tqdm.contrib.logging import logging_redirect_tqdm

    with logging_redirect_tqdm():
        yield
