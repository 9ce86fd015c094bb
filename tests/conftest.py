from pathlib import Path

import pytest

DATA = Path(__file__).parent / "data"
CATALOGUE = DATA / "celestrak-active-2023-07-04.tle"


@pytest.fixture(scope="session")
def catalogue():
    import orbit
    return orbit.load_elements(CATALOGUE)


def pytest_collection_modifyitems(config, items):
    """Under pytest-xdist (scripts/test.sh runs ``-n 3 --dist loadgroup``) the realtime tests are one
    group, run in order on one worker, as in a serial run: no two of them overlap, while the other
    workers take the tests that only compute. Mostly waiting, the group then overlaps the computing
    ones. A realtime test that names a group of its own (``xdist_group``: the 140 s rehearsal
    against rotctld -m 1) keeps it, beside the group. The proxy's whole-pass rehearsals are not
    realtime: they run on a lockstep clock (tests/proxy_rehearsal.py), where no load changes a
    figure, beside anything."""
    if not config.pluginmanager.hasplugin("xdist"):
        return
    for item in items:
        if item.get_closest_marker("realtime") is not None and item.get_closest_marker("xdist_group") is None:
            item.add_marker(pytest.mark.xdist_group("realtime"))
