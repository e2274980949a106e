"""Figures. Plotting only ever sees numpy arrays (never traced values).

Figures are `matplotlib.figure.Figure` objects drawn by the Agg canvas directly: no pyplot (its
import and figure manager cost a second of start-up), no backend switched for the process,
nothing to close (a figure is freed with its last reference).

`Drawing` draws a list of figures on two cores: some in a forked child process while this one
goes on with its work, the rest here (matplotlib is pure Python under one lock: a second
thread would not draw in parallel).
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

import numpy as np

LABELS = {"raw": "Raw", "find1": "Find1", "find2": "Find2"}


def _figure(nrows=1, ncols=1, figsize=(5, 5), **kw):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize)
    FigureCanvasAgg(fig)
    return fig, fig.subplots(nrows, ncols, **kw)


def load_matplotlib() -> None:
    """Import what drawing needs (~0.5 s) and read the font cache, ahead of the first figure."""
    _figure()


def _save(fig, path):
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    return path


def mean_and_ti(z, prof, path, title="", filtered=False):
    """Composited mean and TI profiles of raw/find1/find2 against truth (paper Figs. 13, 14, 16)."""
    fig, ax = _figure(1, 2, figsize=(9, 5), sharey=True)
    ax[0].plot(prof["truth_mean"], z, "k-", lw=2, label="True")
    ax[1].plot(100 * prof["truth_ti"], z, "k-", lw=2, label="True")
    for m, style in (("raw", "C0--"), ("find1", "C1-"), ("find2", "C2:")):
        ax[0].plot(prof[f"mean_{m}"], z, style, label=LABELS[m])
        key = f"ti_{m}_filt" if filtered else f"ti_{m}"
        if key in prof:
            ax[1].plot(100 * prof[key], z, style, label=LABELS[m])
    ax[0].set_xlabel("mean wind u (m/s)")
    ax[1].set_xlabel("turbulence intensity (%)" + (" (5 s spline filter)" if filtered else ""))
    ax[0].set_ylabel("height (m)")
    for a in ax:
        a.legend()
        a.grid(alpha=0.3)
    fig.suptitle(title)
    return _save(fig, path)


def vertical_errors(z, prof, names, path, kind="mae", title=""):
    """Mean estimation-error profiles of vertical-wind variants (paper Figs. 17, 19)."""
    fig, ax = _figure(figsize=(5, 5))
    for n in names:
        ax.plot(prof[f"w_{kind}_{n}"], z, label=n)
    ax.set_xlabel("mean |w error| (m/s)" if kind == "mae" else "rms w error (m/s)")
    ax.set_ylabel("height (m)")
    ax.legend()
    ax.grid(alpha=0.3)
    ax.set_title(title)
    return _save(fig, path)


def flux_errors(z, prof, names, path, title=""):
    """<u'w'> difference from the field's truth for vertical-wind variants (paper Figs. 18, 20)."""
    fig, ax = _figure(figsize=(5, 5))
    for n in names:
        ax.plot(prof[f"flux_{n}"] - prof["truth_flux"], z, label=n)
    ax.axvline(0, color="k", lw=0.8)
    ax.set_xlabel("<u'w'> - true (m^2/s^2)")
    ax.set_ylabel("height (m)")
    ax.legend()
    ax.grid(alpha=0.3)
    ax.set_title(title)
    return _save(fig, path)


def accel_histogram(az, path, title=""):
    """Distribution of sonde vertical accelerations (paper Fig. 15)."""
    fig, ax = _figure(figsize=(6, 4))
    az = np.asarray(az)
    # one filled outline, not 120 bar patches: the same picture, drawn in a fraction of the time
    ax.hist(az[np.isfinite(az)], bins=np.linspace(-6, 6, 121), density=True, histtype="stepfilled")
    for x in (-2, 2):
        ax.axvline(x, color="k", ls="--", lw=0.8)
    ax.set_xlabel("sonde vertical acceleration (m/s^2)")
    ax.set_ylabel("density")
    ax.set_title(title)
    return _save(fig, path)


def profile_differences(z, base, others: dict, path, xlabel="u (m/s)", title=""):
    """One drop's profile and its differences from other runs (paper Figs. 9, 12)."""
    fig, ax = _figure(1, 2, figsize=(9, 5), sharey=True)
    ax[0].plot(base, z, "k-")
    ax[0].set_xlabel(xlabel)
    for name, prof in others.items():
        ax[1].plot(base - prof, z, label=name)
    ax[1].axvline(0, color="k", lw=0.8)
    ax[1].set_xlabel("difference " + xlabel)
    ax[1].legend()
    ax[0].set_ylabel("height (m)")
    for a in ax:
        a.grid(alpha=0.3)
    fig.suptitle(title)
    return _save(fig, path)


def coefficients(tables: dict, path):
    """Tunnel coefficients vs angle of attack (paper Figs. 4 and 8)."""
    fig, ax = _figure(1, 3, figsize=(13, 4))
    for i, c in enumerate(("CD", "CL", "CT")):
        for flow, t in tables.items():
            ls = "-" if flow == "smooth" else "+"
            ax[i].plot(t["alpha_deg"], t[f"{c}_system"], ls, color="C0", label=f"system, {flow}")
            ax[i].plot(t["alpha_deg"], t[f"{c}_body"], "--" if flow == "smooth" else "o",
                       color="C1", label=f"body, {flow}", mfc="none")
            if flow == "smooth":
                ax[i].plot(t["alpha_deg"], t[f"{c}_chute"], ":", color="C2", label="parachute")
        if c == "CD":
            ax[i].axhline(0.61, color="k", lw=2, alpha=0.5, label="Hock & Franklin 0.61")
        ax[i].set_xlabel("angle of attack (deg)")
        ax[i].set_ylabel(c)
        ax[i].grid(alpha=0.3)
    ax[0].legend(fontsize=7)
    return _save(fig, path)


class Drawing:
    """Figure `jobs` (`(function, args)` pairs, arguments numpy arrays and plain values) drawn
    on two cores: `start()` forks a child that draws the first `beside` of them and exits,
    `finish()` draws the rest here, then waits for the child. Without `os.fork` (not Linux)
    or with `beside=0`, `finish()` draws them all here; a child that failed, was killed or
    took over `timeout` s (its share takes ~0.5 s; a child stuck on a lock another thread held
    at the fork must not hold the run for long) is ended and its figures drawn here (so an error is raised here,
    with its traceback). The figures are the same files, byte for byte, either way.

    Only numpy and matplotlib run in the child: no JAX, no logging (a forked JAX process must
    never call into XLA, whose threads are not in the child), and it leaves by `os._exit`
    (no atexit functions, no buffers flushed twice)."""

    def __init__(self, jobs, beside: int, timeout: float = 60.0):
        self.jobs, self.timeout, self.pid = list(jobs), timeout, None
        self.beside = beside if hasattr(os, "fork") and sys.platform.startswith("linux") else 0

    def start(self) -> Drawing:
        if not self.beside or not self.jobs:
            return self
        import warnings

        load_matplotlib()  # once, here, for both processes
        with warnings.catch_warnings():  # jax's at-fork warning: the child never calls JAX
            warnings.filterwarnings("ignore", "os.fork", RuntimeWarning)
            pid = os.fork()
        if pid == 0:  # the child: draw, then leave at once, whatever happened
            status = 1
            try:
                for fn, args in self.jobs[:self.beside]:
                    fn(*args)
                status = 0
            finally:
                os._exit(status)
        self.pid = pid
        return self

    def finish(self) -> None:
        """Draw this process's share, wait for the child's; its share again here if it failed."""
        child = self.pid is not None
        try:
            for fn, args in self.jobs[self.beside:] if child else self.jobs:
                fn(*args)
        finally:
            ok = self.wait()
        if child and not ok:
            for fn, args in self.jobs[:self.beside]:
                fn(*args)

    def wait(self) -> bool:
        """Wait for the child (ended after `timeout` s); whether it drew its share. Also what a
        run that fails before `finish()` calls, so that no child outlives it."""
        if self.pid is None:
            return True
        pid, self.pid = self.pid, None
        deadline = time.monotonic() + self.timeout
        while True:
            done, status = os.waitpid(pid, os.WNOHANG)
            if done:
                return os.waitstatus_to_exitcode(status) == 0
            if time.monotonic() > deadline:
                os.kill(pid, 9)
                os.waitpid(pid, 0)
                return False
            time.sleep(0.005)
