"""Test-session set-up shared by every test file."""
import os

import pytest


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
