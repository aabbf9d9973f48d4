"""Latest-wins rate limit per key (robot). Pure: the caller passes the clock.

At most one item per key and interval goes out; an item that comes too early is held, and a newer
one replaces it (the older is counted as superseded). So a fast source never builds a queue: the
headset gets the newest pose at its frame rate, never a backlog.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Generic, Hashable, TypeVar

from softtwin.errors import ConfigError

T = TypeVar("T")


@dataclass(frozen=True)
class RateLimitConfig:
    max_rate_hz: float = 60.0
    """0 means no limit."""

    def __post_init__(self) -> None:
        if not (self.max_rate_hz >= 0.0) or self.max_rate_hz == float("inf"):
            raise ConfigError(f"--max-rate must be a finite number >= 0 (0: no limit), got {self.max_rate_hz}")

    @property
    def interval_s(self) -> float:
        return 1.0 / self.max_rate_hz if self.max_rate_hz > 0 else 0.0


@dataclass
class _Slot(Generic[T]):
    last_sent_s: float = float("-inf")
    pending: T | None = None
    has_pending: bool = False
    superseded: int = 0


@dataclass
class LatestWins(Generic[T]):
    config: RateLimitConfig
    _slots: dict[Hashable, _Slot] = field(default_factory=dict)

    def offer(self, key: Hashable, item: T, now_s: float) -> T | None:
        """The item to send now, or None when it is held until its slot (replacing a held one)."""
        slot = self._slots.setdefault(key, _Slot())
        if slot.has_pending:
            slot.superseded += 1
        if now_s - slot.last_sent_s >= self.config.interval_s:
            slot.pending, slot.has_pending = None, False
            slot.last_sent_s = now_s
            return item
        slot.pending, slot.has_pending = item, True
        return None

    def take_due(self, now_s: float) -> list[tuple[Hashable, T]]:
        """Held items whose slot has come, oldest key first; they count as sent at `now_s`."""
        out = []
        interval = self.config.interval_s
        for key, slot in self._slots.items():
            if slot.has_pending and now_s - slot.last_sent_s >= interval:
                out.append((key, slot.pending))
                slot.pending, slot.has_pending = None, False
                slot.last_sent_s = now_s
        return out

    def next_due_s(self) -> float | None:
        """When the earliest held item may go, None if nothing is held."""
        due = [s.last_sent_s + self.config.interval_s for s in self._slots.values() if s.has_pending]
        return min(due) if due else None

    def superseded(self, key: Hashable) -> int:
        slot = self._slots.get(key)
        return slot.superseded if slot else 0
