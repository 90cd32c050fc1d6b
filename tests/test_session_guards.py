"""The session guards (session_guards.py) in a pytest run of their own: a process a test leaves
running is killed when its module ends; a test stuck where pytest-timeout cannot reach it is
ended by the watchdog, with every stack printed and the session's processes killed."""
from __future__ import annotations

import os
import subprocess
import sys
import textwrap
import time
from pathlib import Path

TESTS_DIR = Path(__file__).parent

LEAVES_A_PROCESS = '''
import subprocess, sys
from pathlib import Path

def test_leaves_a_process_running(tmp_path_factory):
    child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(300)"], start_new_session=True)
    Path({pid_file!r}).write_text(str(child.pid))
'''

STUCK_OUT_OF_REACH = '''
import signal, subprocess, sys, time
from pathlib import Path

def test_stuck_where_the_alarm_cannot_reach():
    child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(300)"], start_new_session=True)
    Path({pid_file!r}).write_text(str(child.pid))
    signal.pthread_sigmask(signal.SIG_BLOCK, [signal.SIGALRM])  # pytest-timeout's alarm never lands
    time.sleep(60)
'''


def run_pytest(tmp_path: Path, source: str, *options: str,
               grace: str = "120") -> tuple[subprocess.CompletedProcess, int]:
    pid_file = tmp_path / "child.pid"
    (tmp_path / "test_inner.py").write_text(textwrap.dedent(source.format(pid_file=str(pid_file))))
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(TESTS_DIR), os.environ.get("PYTHONPATH", "")]),
               CONTARM_WATCHDOG_GRACE_S=grace)
    result = subprocess.run([sys.executable, "-m", "pytest", "-p", "session_guards", "-p", "no:cacheprovider",
                             "-W", "default", *options, str(tmp_path / "test_inner.py")],
                            cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120)
    return result, int(pid_file.read_text())


def alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return Path(f"/proc/{pid}/cmdline").read_bytes() != b""  # a zombie is not alive


def wait_gone(pid: int, timeout: float = 10.0) -> bool:
    deadline = time.monotonic() + timeout
    while alive(pid) and time.monotonic() < deadline:
        time.sleep(0.05)
    return not alive(pid)


def test_a_process_left_running_is_killed_with_a_warning(tmp_path):
    result, pid = run_pytest(tmp_path, LEAVES_A_PROCESS)
    assert result.returncode == 0, result.stdout + result.stderr
    assert wait_gone(pid), f"pid {pid} still running"
    assert "killed processes left running by this module" in result.stdout and str(pid) in result.stdout


def test_the_watchdog_ends_a_test_the_timeout_cannot_interrupt(tmp_path):
    started = time.monotonic()
    result, pid = run_pytest(tmp_path, STUCK_OUT_OF_REACH, "--timeout=1", grace="1")
    took = time.monotonic() - started
    assert result.returncode == 3, result.stdout + result.stderr
    assert "watchdog: test_inner.py::test_stuck_where_the_alarm_cannot_reach still running 2 s" in result.stderr
    assert "test_stuck_where_the_alarm_cannot_reach" in result.stderr.split("stacks of every thread follow")[1]
    assert "killed 1 processes of this session" in result.stderr
    assert wait_gone(pid), f"pid {pid} still running"
    assert took < 60, took
