"""Typed publishers: CDR payload, the encoding naming the type, a sequence number attached."""

from __future__ import annotations

import threading

import zenoh

from softtwin.bus.attachment import seq_attachment


class StreamPublisher:
    """Publishes messages of one type on one key with congestion control BLOCK.

    Recorded streams use BLOCK: the default DROP loses 12-24 % at full rate here.
    """

    def __init__(self, session: zenoh.Session, key: str, type_name: str, registry) -> None:
        self.key = key
        self.type_name = type_name
        self._registry = registry
        self._encoding = zenoh.Encoding(registry.zenoh_encoding(type_name))
        self._pub = session.declare_publisher(
            key, encoding=self._encoding, congestion_control=zenoh.CongestionControl.BLOCK)
        self._seq = 0
        self._lock = threading.Lock()

    def put(self, message: dict) -> int:
        """Encode and publish; returns the sequence number used."""
        payload = self._registry.encode(self.type_name, message)
        return self.put_encoded(payload)

    def put_encoded(self, payload: bytes) -> int:
        with self._lock:
            seq = self._seq
            self._seq += 1
        self._pub.put(payload, attachment=seq_attachment(seq))
        return seq

    @property
    def matched(self) -> bool:
        return bool(self._pub.matching_status.matching)

    def close(self) -> None:
        self._pub.undeclare()


class LatchedPublisher(StreamPublisher):
    """A publisher whose last sample is also served by a queryable on the same key.

    Late joiners (a recorder starting, a headset connecting) `get()` the key
    and receive the current state: rig, mesh topology, calibration.
    """

    def __init__(self, session: zenoh.Session, key: str, type_name: str, registry) -> None:
        super().__init__(session, key, type_name, registry)
        self._last: tuple[bytes, bytes] | None = None
        self._queryable = session.declare_queryable(key, self._on_query)

    def put_encoded(self, payload: bytes) -> int:
        seq = super().put_encoded(payload)
        self._last = (payload, seq_attachment(seq))
        return seq

    def _on_query(self, query: zenoh.Query) -> None:
        last = self._last
        if last is not None:
            query.reply(self.key, last[0], encoding=self._encoding, attachment=last[1])

    def close(self) -> None:
        self._queryable.undeclare()
        super().close()


def close_publishers(publishers) -> None:
    """Undeclare every publisher; one whose session is already closed cannot undeclare and has nothing to keep."""
    for pub in publishers:
        try:
            pub.close()
        except Exception:  # noqa: BLE001 - see the docstring
            pass
