"""Issue 15, item 5: progress bars through one helper (tqdm), off unless a terminal (and
always off in tests), and log lines that stay whole while a bar is open."""
import os
import subprocess
import sys
import textwrap

from dropjax import progress


def test_bars_are_off_in_tests_and_follow_the_environment(monkeypatch):
    assert not progress.enabled()  # pytest, and no terminal
    assert progress.bar(total=3).disable
    monkeypatch.setenv("DROPJAX_PROGRESS", "1")
    assert progress.enabled()
    monkeypatch.setenv("DROPJAX_PROGRESS", "0")
    assert not progress.enabled()
    assert list(progress.track(range(4), desc="x")) == [0, 1, 2, 3]
    with progress.Stages(2, desc="stages") as st:
        with st("one"):
            pass
        with st("two"):
            pass


def test_forced_bar_goes_to_stderr_and_the_log_file_keeps_every_line(tmp_path):
    log_file = tmp_path / "app.log"
    code = textwrap.dedent(f"""
        import logging, time
        from dropjax import progress
        logging.basicConfig(level=logging.INFO, format="%(message)s")
        logging.getLogger().addHandler(logging.FileHandler({str(log_file)!r}))
        log = logging.getLogger("x")
        with progress.redirect_logging():
            with progress.bar(total=3, desc="work", delay=0) as b:
                for i in range(3):
                    log.info("step %d", i)
                    b.update(1)
    """)
    env = {k: v for k, v in os.environ.items() if k != "PYTEST_CURRENT_TEST"}
    env["DROPJAX_PROGRESS"] = "1"
    r = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 0, r.stderr
    assert "work:" in r.stderr and "/3 [" in r.stderr  # the bar
    assert "\nstep 1\n" in r.stderr  # a whole log line between bar refreshes
    assert r.stdout == ""  # bars never go to stdout
    assert log_file.read_text().split() == ["step", "0", "step", "1", "step", "2"]
