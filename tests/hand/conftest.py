import pytest

from hmdo_geom.hand.model import HandModel


@pytest.fixture(scope="session")
def right_hand() -> HandModel:
    return HandModel.build("right")
