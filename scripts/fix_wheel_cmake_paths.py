"""Make the ROS 2 wheels' exported CMake files point at this machine.

The ros-jazzy-* wheels on PyPI were built in a manylinux container whose
CPython lived under /opt/python/cp311-cp311. Their exported CMake targets
(e.g. geometry_msgs' rosidl_generator_py target) name include directories
there: the Python headers and numpy's C headers. CMake refuses a target whose
INTERFACE_INCLUDE_DIRECTORIES do not exist, so building any interface package
that depends on them fails on a fresh machine. We rewrite those paths, in
place, to this venv's Python headers and site-packages. Idempotent.

Usage: python fix_wheel_cmake_paths.py <venv prefix>
"""
from __future__ import annotations

import re
import sys
import sysconfig
from pathlib import Path

BUILD_PREFIX = "/opt/python/cp311-cp311"


def replacements(venv: Path) -> list[tuple[re.Pattern[str], str]]:
    include = sysconfig.get_paths()["include"]  # headers of the base interpreter
    site_packages = sysconfig.get_paths(vars={"base": str(venv), "platbase": str(venv)})["platlib"]
    return [
        (re.compile(re.escape(f"{BUILD_PREFIX}/include/python3.11")), include),
        (re.compile(re.escape(f"{BUILD_PREFIX}/lib/python3.11/site-packages")), site_packages),
    ]


def main() -> int:
    if len(sys.argv) != 2:
        print(__doc__.strip().splitlines()[-1], file=sys.stderr)
        return 2
    venv = Path(sys.argv[1]).resolve()
    include = Path(sysconfig.get_paths()["include"])
    if not (include / "Python.h").is_file():
        print(f"contarm setup: missing the Python 3.11 headers ({include}/Python.h); "
              "install python3.11-dev (or the matching pyenv build)", file=sys.stderr)
        return 1
    rules = replacements(venv)
    changed = 0
    leftovers = []
    for path in sorted((venv / "share").glob("*/cmake/*.cmake")):
        text = path.read_text()
        if BUILD_PREFIX not in text:
            continue
        for pattern, target in rules:
            text = pattern.sub(target, text)
        path.write_text(text)
        changed += 1
        if BUILD_PREFIX in text:
            leftovers.append(str(path))
    if leftovers:
        print("contarm setup: unknown build-machine paths remain in " + ", ".join(leftovers),
              file=sys.stderr)
        return 1
    if changed:
        print(f"contarm setup: pointed {changed} wheel CMake files at this machine's Python")
    return 0


if __name__ == "__main__":
    sys.exit(main())
