from pathlib import Path

import pytest

DATA = Path(__file__).parent / "data"
CATALOGUE = DATA / "celestrak-active-2023-07-04.tle"


@pytest.fixture(scope="session")
def catalogue():
    import orbit
    return orbit.load_elements(CATALOGUE)
