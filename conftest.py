"""Root conftest: the session guards (tests/session_guards.py) for every test under tests/ and src/, and
the tests marked `beside_units` collected first (make test runs them on the first worker of its unit phase,
scripts/run_tests.sh: started first, the longest of them does not end the phase late)."""
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent / "tests"))

pytest_plugins = ["session_guards"]


def pytest_collection_modifyitems(session, config, items):
    items.sort(key=lambda item: item.get_closest_marker("beside_units") is None)   # stable: order kept otherwise
