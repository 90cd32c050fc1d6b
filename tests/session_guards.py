"""pytest plugin: guards for a whole test session (the root conftest.py loads it for tests/ and
src/*/test/).

- Every process a test starts carries this session's mark in its environment;
  whatever still runs when a test module ends (a node whose parent was killed,
  say) is killed then, with a warning that names it. A leaked graph must not
  slow or talk to the tests after it.
- A watchdog per test: pytest-timeout's signal only interrupts Python code, so
  a test stuck inside a C call would hang the run. Past its timeout plus a
  grace period the watchdog prints every thread's stack, kills the session's
  processes and ends pytest with exit code 3 (grace: CONTARM_WATCHDOG_GRACE_S, default 120).
"""
from __future__ import annotations

import contextlib
import faulthandler
import os
import signal
import sys
import threading
import uuid
import warnings
from pathlib import Path

import pytest

SESSION_MARK = "CONTARM_TEST_SESSION"
WATCHDOG_GRACE_S = float(os.environ.get("CONTARM_WATCHDOG_GRACE_S", "120"))
os.environ[SESSION_MARK] = f"{os.getpid()}-{uuid.uuid4().hex[:12]}"


def session_processes() -> dict[int, str]:
    """pid -> command line of every other live process started under this session's mark."""
    mark = f"{SESSION_MARK}={os.environ[SESSION_MARK]}".encode()
    found = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit() or int(entry.name) == os.getpid():
            continue
        try:
            if mark not in (entry / "environ").read_bytes().split(b"\0"):
                continue
            command = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace").strip()
        except OSError:  # gone meanwhile, or not ours to read
            continue
        if command:  # a zombie has no command line
            found[int(entry.name)] = command
    return found


def kill_session_processes() -> dict[int, str]:
    leftovers = session_processes()
    for pid in leftovers:
        with contextlib.suppress(ProcessLookupError):  # it ended meanwhile
            os.kill(pid, signal.SIGKILL)
    return leftovers


@pytest.fixture(scope="module", autouse=True)
def no_processes_left_behind():
    yield
    leftovers = kill_session_processes()
    if leftovers:
        warnings.warn("killed processes left running by this module: " + "; ".join(
            f"{pid} {cmd[:120]}" for pid, cmd in sorted(leftovers.items())), stacklevel=1)


def _timeout_of(item) -> float | None:
    marker = item.get_closest_marker("timeout")
    if marker is not None and marker.args:
        return float(marker.args[0])
    value = item.config.getoption("timeout", None)
    return float(value) if value else None


_terminal = None  # the session's real stderr, past pytest's capture: opened in pytest_configure


def pytest_configure(config):
    """Keep a handle on the terminal: with fd capture, fd 2 points into a capture file during a test,
    and what the watchdog writes before os._exit must not be lost with it."""
    global _terminal
    capture = getattr(config.pluginmanager.getplugin("capturemanager"), "_global_capturing", None)
    fd = getattr(getattr(capture, "err", None), "targetfd_save", 2)  # pytest's saved original, if capturing
    _terminal = os.fdopen(os.dup(fd), "w", buffering=1)


def _watchdog_fired(nodeid: str, limit: float) -> None:
    out = _terminal or sys.stderr
    out.write(f"\n===== watchdog: {nodeid} still running {limit:.0f} s after it started; "
              "stacks of every thread follow =====\n")
    out.flush()
    faulthandler.dump_traceback(file=out, all_threads=True)
    killed = kill_session_processes()
    out.write(f"===== watchdog: killed {len(killed)} processes of this session; ending the run =====\n")
    out.flush()
    os._exit(3)


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    timeout = _timeout_of(item)
    if not timeout:
        yield
        return
    limit = timeout + WATCHDOG_GRACE_S
    timer = threading.Timer(limit, _watchdog_fired, args=(item.nodeid, limit))
    timer.daemon = True
    timer.start()
    # last resort if even that thread cannot run (a C call holding the GIL): the C-level dump and exit
    faulthandler.dump_traceback_later(limit + 60.0, exit=True, file=_terminal or sys.stderr)
    try:
        yield
    finally:
        timer.cancel()
        faulthandler.cancel_dump_traceback_later()


def pytest_unconfigure(config):
    global _terminal
    if _terminal is not None:
        _terminal.close()
        _terminal = None
