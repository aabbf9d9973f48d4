"""One source per robot id on a bus: a liveliness token claims the id while a process publishes its data.

Commands find each other with no flags (multicast scouting on loopback), so two `softtwin demo`,
`run` or `session` processes started under the same robot id would publish on the same keys,
and each recorder would log both robots' streams interleaved: a calibration dataset whose
labels come from another actuator. A source therefore claims its robot id before it publishes
and refuses to start when another process holds it; the token goes when the process does
(Zenoh drops a dead peer's tokens), so a crashed run never blocks the id for long.
"""

from __future__ import annotations

import os
import uuid

from softtwin import keys
from softtwin.errors import SofttwinError

CLAIM_TIMEOUT_S = 0.5


class RobotIdInUseError(SofttwinError, RuntimeError):
    """Another process on this bus already sources this robot id."""


def claim_holders(session, robot: str, timeout_s: float = CLAIM_TIMEOUT_S) -> list[str]:
    """The holders (`<command>-<pid>-<random>`) that claim `robot` on this bus now."""
    replies = session.liveliness().get(keys.robot_claim_key(robot), timeout=timeout_s)
    return sorted(str(r.ok.key_expr).rsplit("/", 1)[-1] for r in replies if r.ok is not None)


class RobotClaim:
    """The claim of one robot id, held until :meth:`close` (idempotent)."""

    def __init__(self, session, robot: str, command: str, timeout_s: float = CLAIM_TIMEOUT_S) -> None:
        others = claim_holders(session, robot, timeout_s)
        if others:
            raise RobotIdInUseError(
                f"robot id {robot!r} is already in use on this bus (by {', '.join(others)}): two sources under "
                f"one id would mix their streams in every recording; choose another --robot, or stop the other")
        self.holder = f"{command}-{os.getpid()}-{uuid.uuid4().hex[:8]}"
        self._token = session.liveliness().declare_token(keys.robot_claim_key(robot, self.holder))

    def close(self) -> None:
        if self._token is not None:
            self._token.undeclare()
            self._token = None


def first_free_robot(session, preferred: str, timeout_s: float = CLAIM_TIMEOUT_S, tries: int = 50) -> str:
    """`preferred` if no one claims it, else the first of `<stem><n>` (n = 2, 3, ...) that is free."""
    stem = preferred.rstrip("0123456789") or preferred
    start = int(preferred[len(stem):] or 1)
    for n in range(start, start + tries):
        robot = preferred if n == start else f"{stem}{n}"
        if not claim_holders(session, robot, timeout_s):
            return robot
    raise RobotIdInUseError(f"robot ids {preferred} to {stem}{start + tries - 1} are all in use on this bus")
