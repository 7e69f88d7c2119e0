import pytest

import mpcq


@pytest.fixture(scope="session")
def paper():
    return mpcq.load_scenario("paper")
