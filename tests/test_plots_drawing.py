"""`plots.Drawing`: figures drawn in a forked child beside the run are the files drawn here,
byte for byte; a child that fails has its share drawn here (so its error is raised here);
no child outlives `finish()` or `wait()`."""
import os
import sys

import numpy as np
import pytest

from dropjax import plots

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="os.fork: Linux")


def _jobs(out):
    z = np.linspace(0.0, 500.0, 20)
    prof = {"w_mae_a": np.sin(z / 90.0) ** 2, "w_mae_b": np.cos(z / 70.0) ** 2,
            "flux_a": np.sin(z / 50.0), "truth_flux": np.zeros_like(z)}
    return [(plots.vertical_errors, (z, prof, ["a", "b"], out / "w.png")),
            (plots.flux_errors, (z, prof, ["a"], out / "flux.png")),
            (plots.accel_histogram, (np.linspace(-3, 3, 500), out / "az.png", "az"))]


def _no_children():
    with pytest.raises(ChildProcessError):
        os.waitpid(-1, os.WNOHANG)


def test_beside_is_byte_identical(tmp_path):
    plots.Drawing(_jobs(tmp_path / "here"), beside=0).start().finish()
    d = plots.Drawing(_jobs(tmp_path / "beside"), beside=2).start()
    assert d.pid is not None
    d.finish()
    _no_children()
    for name in ("w.png", "flux.png", "az.png"):
        assert (tmp_path / "beside" / name).read_bytes() == (tmp_path / "here" / name).read_bytes()


def test_failed_child_share_drawn_here(tmp_path):
    parent = os.getpid()

    def only_here(path):
        if os.getpid() != parent:
            raise RuntimeError("child")
        path.write_text("drawn here")

    d = plots.Drawing([(only_here, (tmp_path / "a.txt",)), *_jobs(tmp_path)[:1]], beside=1)
    d.start().finish()
    _no_children()
    assert (tmp_path / "a.txt").read_text() == "drawn here"


def test_error_is_raised_here(tmp_path):
    def broken():
        raise ValueError("no such column")

    with pytest.raises(ValueError, match="no such column"):
        plots.Drawing([(broken, ())], beside=1).start().finish()
    _no_children()


def test_wait_ends_a_stuck_child(tmp_path):
    import time

    d = plots.Drawing([(time.sleep, (30,))], beside=1, timeout=0.2).start()
    assert d.wait() is False
    _no_children()
    assert d.wait() is True   # nothing left to wait for
