"""A rate limit for mesh frames, shared by the live viewer (on receive times) and the file conversion
(on log times). Pure."""

from __future__ import annotations


class MeshBudget:
    """At most `rate_hz` frames per second on average (a token bucket holding `burst` frames), so frames
    arriving at exactly the limit with a little jitter pass, where a minimum gap would drop every other one."""

    def __init__(self, rate_hz: float, burst: float = 2.0) -> None:
        self._rate_per_ns = rate_hz / 1e9
        self._burst = burst
        self._tokens = burst  # full: frames at exactly the limit have one frame of slack for jitter
        self._last_ns: int | None = None

    def take(self, t_ns: int) -> bool:
        if self._last_ns is not None:
            self._tokens = min(self._burst, self._tokens + max(0, t_ns - self._last_ns) * self._rate_per_ns)
        self._last_ns = t_ns
        if self._tokens >= 1.0:
            self._tokens -= 1.0
            return True
        return False
