"""Robot ids: validated once, before they reach a Zenoh key or a file name."""

from __future__ import annotations

import re

from softtwin.errors import SofttwinError

ROBOT_ID_PATTERN = re.compile(r"[a-z0-9_-]{1,64}")
ROBOT_ID_RULE = "1-64 characters of [a-z0-9_-]"


class InvalidRobotIdError(SofttwinError, ValueError):
    """A robot id that would be unsafe as a key chunk or a file name."""


def validate_robot_id(robot_id: object) -> str:
    """Return `robot_id` unchanged if it is safe, else raise InvalidRobotIdError.

    Wildcards (`*`, `**`), `$`, `/`, `..`, spaces and upper case would change
    the meaning of a key expression or escape a folder, so they are refused.
    """
    if not isinstance(robot_id, str):
        raise InvalidRobotIdError(f"robot id must be a string, got {type(robot_id).__name__}")
    if ROBOT_ID_PATTERN.fullmatch(robot_id) is None:
        shown = robot_id if len(robot_id) <= 80 else robot_id[:77] + "..."
        reason = "is empty" if not robot_id else (
            f"has {len(robot_id)} characters" if len(robot_id) > 64 else "contains characters outside [a-z0-9_-]")
        raise InvalidRobotIdError(f"invalid robot id {shown!r}: {reason}; a robot id is {ROBOT_ID_RULE}")
    return robot_id
