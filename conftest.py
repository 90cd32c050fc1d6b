"""Root conftest: the session guards (tests/session_guards.py) for every test under tests/ and src/."""
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent / "tests"))

pytest_plugins = ["session_guards"]
