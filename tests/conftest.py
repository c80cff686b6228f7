"""Test-session set-up shared by every test file."""
import os
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))
from ros_helpers import stop_leftover_processes  # noqa: E402


@pytest.fixture(autouse=True, scope='session')
def _rail_cache_in_a_temporary_directory(tmp_path_factory):
    """``rail``'s on-disk cache (rail_core.sim.cache) goes to a directory of this session,
    for the tests and every process they start, never to the user's cache directory."""
    before = os.environ.get('RAIL_CACHE_DIR')
    os.environ['RAIL_CACHE_DIR'] = str(tmp_path_factory.mktemp('rail-cache'))
    yield
    if before is None:
        os.environ.pop('RAIL_CACHE_DIR', None)
    else:
        os.environ['RAIL_CACHE_DIR'] = before


@pytest.fixture(autouse=True)
def _no_node_outlives_its_test():
    """A node process a test started through ros_helpers and left running (its test failed
    before stopping it) is killed when the test ends, and named on stderr."""
    yield
    for cmd in stop_leftover_processes():
        print(f'[conftest] killed a process the test left running: {cmd}', file=sys.stderr)
