"""Running node executables as processes: the graph a demo, a report or a test starts.

`ros2 launch` is not installable from PyPI, so contarm starts the installed
executables itself: each in its own session (process group), its output in a
log file, stopped SIGINT -> SIGTERM -> SIGKILL so nothing outlives its owner.
"""
from __future__ import annotations

import contextlib
import os
import re
import signal
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from contarm_common.executables import find_executable


class GraphTimeout(TimeoutError):
    """A condition waited for did not come true in time."""


def ros_args(params: dict[str, object] | None = None, remaps: dict[str, str] | None = None,
             name: str | None = None) -> list[str]:
    """The --ros-args part of a command line for parameters, remappings and a node name."""
    args = ["--ros-args"]
    for key, value in (params or {}).items():
        args += ["-p", f"{key}:={_param_text(value)}"]
    for source, target in (remaps or {}).items():
        args += ["-r", f"{source}:={target}"]
    if name:
        args += ["-r", f"__node:={name}"]
    return args


def _param_text(value: object) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_param_text(v) if not isinstance(v, str) else repr(v) for v in value) + "]"
    return str(value)


class NodeProcess:
    """One node (or any command) running as its own process, its output in a log file."""

    def __init__(self, command: Sequence[str], label: str, log_dir: Path, env: dict[str, str] | None = None):
        self.command = [str(c) for c in command]
        self.label = label
        self.log_path = log_dir / f"{label}.log"
        self._log_file = open(self.log_path, "wb")
        self.process = subprocess.Popen(
            self.command, stdout=self._log_file, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
            env=env, start_new_session=True)

    @property
    def pid(self) -> int:
        return self.process.pid

    @property
    def running(self) -> bool:
        return self.process.poll() is None

    @property
    def returncode(self) -> int | None:
        return self.process.poll()

    def log(self) -> str:
        return self.log_path.read_text(errors="replace")

    def wait_for_log(self, pattern: str, timeout: float = 20.0) -> re.Match[str]:
        """Wait until the output matches `pattern` (a regex); fail early if the process exits."""
        regex = re.compile(pattern)
        deadline = time.monotonic() + timeout
        while True:
            match = regex.search(self.log())
            if match:
                return match
            if not self.running:
                raise GraphTimeout(f"{self.label} exited (rc={self.returncode}) before logging /{pattern}/")
            if time.monotonic() > deadline:
                raise GraphTimeout(f"{self.label} did not log /{pattern}/ within {timeout} s")
            time.sleep(0.02)

    def wait(self, timeout: float = 20.0) -> int:
        try:
            return self.process.wait(timeout)
        except subprocess.TimeoutExpired:
            raise GraphTimeout(f"{self.label} still running after {timeout} s") from None

    def send_signal(self, sig: int) -> None:
        if self.running:
            self.process.send_signal(sig)

    def stop(self, timeout: float = 10.0) -> int:
        """SIGINT, then SIGTERM, then SIGKILL the whole process group; return the exit code."""
        for sig in (signal.SIGINT, signal.SIGTERM):
            if not self.running:
                break
            self.process.send_signal(sig)
            try:
                self.process.wait(timeout)
            except subprocess.TimeoutExpired:
                continue
        if self.running:
            os.killpg(self.process.pid, signal.SIGKILL)
            self.process.wait()
        with contextlib.suppress(ProcessLookupError):  # children left in the group
            os.killpg(self.process.pid, signal.SIGKILL)
        self._log_file.close()
        return self.process.returncode


class ProcessGroup:
    """The processes one owner started; stop_all() stops them, last started first."""

    def __init__(self, log_dir: Path) -> None:
        self.log_dir = Path(log_dir)
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.processes: list[NodeProcess] = []

    def start_node(self, package: str, executable: str, *args: str, params=None, remaps=None,
                   name: str | None = None, label: str | None = None,
                   env: dict[str, str] | None = None) -> NodeProcess:
        command = [find_executable(package, executable), *args, *ros_args(params, remaps, name)]
        return self.start(command, label or name or executable, env)

    def start_script(self, script: Path, *args: str, params=None, remaps=None, name=None,
                     label=None, env: dict[str, str] | None = None) -> NodeProcess:
        command = [sys.executable, script, *args, *ros_args(params, remaps, name)]
        return self.start(command, label or name or script.stem, env)

    def start(self, command: Sequence[str], label: str, env: dict[str, str] | None = None) -> NodeProcess:
        """Start a command; `env` replaces the environment (None: this process's)."""
        taken = {p.label for p in self.processes}
        unique, n = label, 1
        while unique in taken:
            n += 1
            unique = f"{label}-{n}"
        process = NodeProcess(command, unique, self.log_dir, env)
        self.processes.append(process)
        return process

    def stop_all(self) -> None:
        for process in reversed(self.processes):
            process.stop()

    def logs(self) -> str:
        parts = []
        for process in self.processes:
            parts.append(f"----- {process.label} (pid {process.pid}, rc {process.returncode}): "
                         f"{' '.join(process.command)}\n{process.log()}")
        return "\n".join(parts)
