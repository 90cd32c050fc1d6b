#!/usr/bin/env bash
# Resolve requirements.in in a scratch venv and write the pinned requirements.txt.
# The ros-* wheels carry egg-info of their inner ROS packages (rclpy, std_msgs,
# ...) that are not installable on their own; those names are left out.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
PYTHON="${CONTARM_PYTHON:-python3.11}"
scratch="$(mktemp -d)"
trap 'rm -rf "$scratch"' EXIT
"$PYTHON" -m venv "$scratch/venv"
"$scratch/venv/bin/python" -m pip install --quiet --disable-pip-version-check -r "$ROOT/requirements.in" \
  2> >(grep -v "^WARNING: Location" >&2)
"$scratch/venv/bin/python" -m pip freeze --all --exclude pip > "$scratch/freeze.txt"
"$PYTHON" - "$scratch/freeze.txt" "$ROOT/requirements.txt" <<'PY'
import re, sys
pins = {}
for line in open(sys.argv[1]):
    name, _, version = line.strip().partition("==")
    if version:
        pins[re.sub(r"[-_.]+", "-", name).lower()] = version
bundled = {n for n in pins if "ros-" + n in pins}
header = """# Every Python package contarm's pip-based setup installs, pinned (the full
# resolved set, so a fresh machine gets exactly what CI tested). The packages
# we ask for directly are listed in requirements.in; regenerate this file with
# `make lock` after changing that one.
#
# ROS 2 Jazzy comes from the ros-jazzy-* wheels on PyPI (cp311, manylinux).
"""
with open(sys.argv[2], "w") as out:
    out.write(header)
    for name in sorted(pins):
        if name not in bundled:
            out.write(f"{name}=={pins[name]}\n")
PY
echo "wrote $ROOT/requirements.txt"
