"""The one app shell (`dropjax.apps.shell.run_app`): every failure is one line and an exit
status, and a failed run's folder says so (`failed.json`), but only a folder this run claimed."""
import json

import pytest

from dropjax.apps.shell import FAILED, run_app
from dropjax.sanity import ResultError
from dropjax.validate import RUN_MARKER, ConfigError, check_writable


def _fail(exc):
    def work():
        raise exc
    return work


@pytest.mark.parametrize("exc, status", [(ConfigError("x = 1: bad"), 2),
                                         (ResultError("vz = 1e9: not physical"), 3),
                                         (ZeroDivisionError("division by zero"), 1)])
def test_each_failure_is_one_line_a_status_and_a_failed_json(exc, status, tmp_path, capsys):
    check_writable(tmp_path, ("out.json",), claim=True)
    with pytest.raises(SystemExit) as ex:
        run_app("dropjax-test", _fail(exc), tmp_path)
    assert ex.value.code == status
    err = capsys.readouterr().err.strip()
    assert err.startswith("dropjax-test: ") and "\n" not in err and "Traceback" not in err
    rec = json.loads((tmp_path / FAILED).read_text())
    assert rec["exit_status"] == status and str(exc) in rec["reason"]
    if status == 1:
        assert "internal error (ZeroDivisionError" in err


def test_a_folder_another_run_holds_gets_nothing(tmp_path):
    (tmp_path / RUN_MARKER).write_text('{"pid": -1}')
    with pytest.raises(SystemExit):
        run_app("dropjax-test", _fail(ConfigError("already used by another run")), tmp_path)
    assert not (tmp_path / FAILED).exists()


def test_extra_statuses_and_a_result(tmp_path):
    class Diverged(RuntimeError):
        pass

    with pytest.raises(SystemExit) as ex:
        run_app("dropjax-test", _fail(Diverged("nan")), tmp_path, {Diverged: 3})
    assert ex.value.code == 3
    assert run_app("dropjax-test", lambda: 42, tmp_path) == 42


CONSOLE = r"""
import atexit, logging, sys, threading, time
from pathlib import Path
from dropjax.apps.shell import console

out = Path(sys.argv[1])
log = logging.getLogger("t")
log.addHandler(logging.FileHandler(out / "log.txt"))
log.setLevel(logging.INFO)

def main():
    atexit.register(lambda: (out / "atexit.txt").write_text("ran"))
    threading.Thread(target=lambda: (time.sleep(0.3), (out / "thread.txt").write_text("done"))
                     ).start()
    log.info("the last line")
    print("stdout line", end="")
    if len(sys.argv) > 2:
        sys.exit(int(sys.argv[2]))

console(main)()
print("never printed")
"""


@pytest.mark.parametrize("status", [None, 2])
def test_console_script_ends_the_process_after_main(tmp_path, status):
    """`console(main)`: after a finished `main()` the process ends at once (`end_process`),
    with exit status 0, atexit functions run, threads joined, log and stdout flushed; a
    failure leaves by `sys.exit` with its status as before."""
    import subprocess
    import sys

    p = subprocess.run([sys.executable, "-c", CONSOLE, str(tmp_path)]
                       + ([str(status)] if status else []), capture_output=True, text=True,
                       check=False,
                       timeout=120)
    assert p.returncode == (status or 0), p.stderr
    assert p.stdout == "stdout line"
    assert (tmp_path / "log.txt").read_text().strip() == "the last line"
    assert (tmp_path / "atexit.txt").read_text() == "ran"
    assert (tmp_path / "thread.txt").read_text() == "done"
