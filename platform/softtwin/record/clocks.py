"""How far each source's clock is from the recorder's, measured from what it sends.

Every sample carries the Zenoh HLC timestamp of the session that published it
(its clock, plus the HLC's logical counter), and the recorder stamps
`log_time` with its own CLOCK_REALTIME on receipt. Per source (the HLC id,
i.e. the publishing Zenoh session) the median of `log_time - publish_time` is
the recorder's clock minus the source's, plus the transport latency (under a
millisecond on a LAN). The stamps themselves never depend on it: header stamps
come from the source and `publish_time` is the source's HLC. The figure is
written into `softtwin.stats` at every close, so a session says how far its
hosts' clocks were apart.
"""

from __future__ import annotations

import json
import threading
from collections import deque

import numpy as np

_WINDOW = 2048  # offsets kept per source: the median of the latest ones
_KEYS_PER_SOURCE = 8


class ClockOffsets:
    """Per-source window of `receive - publish` offsets; fed by the writer thread only."""

    def __init__(self, every: int = 8) -> None:
        if every < 1:
            raise ValueError("every must be at least 1")
        self._every = every
        self._count = 0
        self._offsets: dict[str, deque] = {}
        self._keys: dict[str, list[str]] = {}
        self._samples: dict[str, int] = {}
        self._lock = threading.Lock()  # summary() may run on another thread than note()

    @property
    def every(self) -> int:
        return self._every

    def note(self, timestamp, key: str, log_time_ns: int, publish_ns: int) -> None:
        """Called for every written sample with its Zenoh timestamp; keeps one in `every`."""
        self._count += 1
        if timestamp is None or self._count % self._every:
            return
        self.note_source(str(timestamp.get_id()), key, log_time_ns, publish_ns)

    def note_source(self, source: str, key: str, log_time_ns: int, publish_ns: int) -> None:
        """Keep one offset of `source` (the HLC id); for callers that pick one sample in `every` themselves
        (the recorder does, in its receive callback, so that only those carry the id)."""
        with self._lock:
            window = self._offsets.get(source)
            if window is None:
                window = self._offsets[source] = deque(maxlen=_WINDOW)
                self._keys[source] = []
                self._samples[source] = 0
            window.append(log_time_ns - publish_ns)
            self._samples[source] += 1
            keys = self._keys[source]
            if len(keys) < _KEYS_PER_SOURCE and key not in keys:
                keys.append(key)

    def summary(self) -> dict[str, dict]:
        """Per source: median, 5th and 95th percentile of the offset (ns), samples used, keys seen."""
        with self._lock:
            copies = {src: (list(w), self._samples[src], list(self._keys[src])) for src, w in self._offsets.items()}
        out = {}
        for source, (window, samples, keys) in copies.items():
            p05, median, p95 = np.percentile(np.asarray(window, dtype=np.int64), [5, 50, 95])
            out[source] = {"median_ns": int(median), "p05_ns": int(p05), "p95_ns": int(p95),
                           "samples": samples, "keys": keys}
        return out

    def stats(self) -> dict[str, str]:
        """The `softtwin.stats` entries: one JSON record plus a flat median per source."""
        summary = self.summary()
        if not summary:
            return {}
        out = {"clock_offsets": json.dumps(summary, sort_keys=True),
               "clock_offset_definition": "recorder log_time - source HLC publish_time (median, ns): "
                                          "recorder clock minus source clock plus transport latency"}
        for source, s in summary.items():
            out[f"clock_offset_ns.{source}"] = str(s["median_ns"])
        return out
