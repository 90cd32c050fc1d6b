"""Finding installed node executables the way `ros2 run` does (no ros2cli needed), and running a
project tool's main in process."""
from __future__ import annotations

import contextlib
import os
from pathlib import Path


def find_executable(package: str, executable: str) -> Path:
    """<prefix>/lib/<package>/<executable> on AMENT_PREFIX_PATH, as `ros2 run` looks it up."""
    for prefix in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep):
        candidate = Path(prefix) / "lib" / package / executable
        if prefix and candidate.is_file() and os.access(candidate, os.X_OK):
            return candidate
    raise FileNotFoundError(
        f"no executable {executable!r} of package {package!r} on AMENT_PREFIX_PATH (did `make setup` run?)")


def tool_main(package: str, executable: str):
    """The main(argv) behind an installed console script: the entry point `executable` of the
    distribution `package` (its setup.py's console_scripts), imported, not started."""
    from importlib.metadata import entry_points

    for entry in entry_points(group="console_scripts", name=executable):
        if entry.dist is not None and entry.dist.name.replace("-", "_") == package:
            return entry.load()
    raise FileNotFoundError(f"package {package!r} has no console script {executable!r} (did `make setup` run?)")


def run_in_process(package: str, executable: str, args, *, stdout=None, stderr=None) -> int:
    """Run a project tool's main(args) in this process, its sys.stdout / sys.stderr redirected to the
    given files (None: left as they are); its exit status. The same code as the installed executable,
    without another interpreter and its imports (about 2 s each for numpy, torch and rclpy here). For
    tools that return their status; an exception raised by the tool propagates to the caller."""
    main = tool_main(package, executable)
    with contextlib.ExitStack() as redirected:
        if stdout is not None:
            redirected.enter_context(contextlib.redirect_stdout(stdout))
        if stderr is not None:
            redirected.enter_context(contextlib.redirect_stderr(stderr))
        try:
            status = main([str(a) for a in args])
        except SystemExit as exit_:   # argparse's usage errors, or a tool that exits itself
            status = exit_.code if isinstance(exit_.code, int) or exit_.code is None else 1
    return int(status or 0)
