import pytest

from softtwin.profiles.profile import load_profile


@pytest.fixture(scope="session")
def profile():
    return load_profile("bellows-finger")


@pytest.fixture(scope="session")
def kin(profile):
    from softtwin.sim.kinematics import Kinematics
    return Kinematics(profile)
