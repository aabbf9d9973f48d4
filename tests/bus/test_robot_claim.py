"""One source per robot id on a bus: the liveliness claim, over two real sessions joined on loopback."""

import time

import pytest

from softtwin.bus.robot_claim import RobotClaim, RobotIdInUseError, claim_holders, first_free_robot
from softtwin.ids import InvalidRobotIdError


def _visible(session, robot, n=1):
    """Wait until the other session sees `n` holders (a declaration travels asynchronously)."""
    deadline = time.monotonic() + 5.0
    while len(claim_holders(session, robot)) != n and time.monotonic() < deadline:
        time.sleep(0.05)


def test_a_second_claim_of_one_id_is_refused_and_names_the_holder(zenoh_pair):
    a, b, _ = zenoh_pair
    claim = RobotClaim(a, "c7", "run")
    _visible(b, "c7")
    try:
        with pytest.raises(RobotIdInUseError, match=r"'c7' is already in use .*by run-\d+-") as exc:
            RobotClaim(b, "c7", "session")
        assert claim.holder in str(exc.value)
        assert claim_holders(b, "c7") == [claim.holder]
        other = RobotClaim(b, "c8", "session")  # another id is free
        other.close()
    finally:
        claim.close()


def test_a_released_id_can_be_claimed_again(zenoh_pair):
    a, b, _ = zenoh_pair
    claim = RobotClaim(a, "c9", "run")
    _visible(b, "c9")
    claim.close()
    _visible(b, "c9", 0)
    claim = RobotClaim(b, "c9", "demo")
    claim.close()
    claim.close()  # idempotent


def test_first_free_robot_skips_the_ids_in_use(zenoh_pair):
    a, b, _ = zenoh_pair
    held = [RobotClaim(a, "f1", "demo"), RobotClaim(a, "f2", "demo")]
    _visible(b, "f1")
    _visible(b, "f2")
    try:
        assert first_free_robot(b, "f1") == "f3"
        assert first_free_robot(b, "g1") == "g1"
    finally:
        for c in held:
            c.close()


@pytest.mark.parametrize("hostile", ["**", "f1/*", "F1", "", "a b", "x" * 65, "$*"])
def test_hostile_ids_are_refused_before_touching_the_bus(zenoh_pair, hostile):
    a, _, _ = zenoh_pair
    with pytest.raises(InvalidRobotIdError):
        RobotClaim(a, hostile, "run")
