"""Remote control and live status of a recorder.

Queryables under `softtwin/@ctl/recorder/`: `start[?name=NAME]`, `stop`,
`split`, `status`. `stop` and `split` reply only after the files are final.
Status (rates, queue depth, drops, bytes) is published as JSON on
`softtwin/@status/recorder` about once a second.
"""

from __future__ import annotations

import json
import logging
import re
import threading
import time
from dataclasses import replace
from typing import Callable

import zenoh

from softtwin import keys
from softtwin.record.recorder import Recorder, RecorderConfig

log = logging.getLogger(__name__)
SERVICE = "recorder"
VERBS = ("start", "stop", "split", "status")
_NAME = re.compile(r"[A-Za-z0-9_.-]{1,100}")


class RecorderService:
    """Owns the current Recorder and answers control queries about it."""

    def __init__(self, session: zenoh.Session, config: RecorderConfig,
                 make_recorder: Callable[[RecorderConfig], Recorder], start: bool = True,
                 on_status: Callable[[dict], None] | None = None) -> None:
        self._session = session
        self._config = config
        self._make = make_recorder
        self._on_status = on_status
        self._lock = threading.Lock()
        self.recorder: Recorder | None = make_recorder(config) if start else None
        self.finished: list[str] = []
        self._last_counts: tuple[float, int, int] | None = None
        self._status_pub = session.declare_publisher(keys.status_key(SERVICE),
                                                     encoding=zenoh.Encoding("application/json"))
        self._queryables = [session.declare_queryable(keys.control_key(SERVICE, verb), self._handler(verb))
                            for verb in VERBS]
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._status_loop, name="recorder-status", daemon=True)
        self._thread.start()

    def _handler(self, verb: str):
        def handle(query: zenoh.Query) -> None:
            try:
                body = self.command(verb, dict(query.parameters) if query.parameters else {})
            except Exception as exc:
                log.exception("recorder control %s failed", verb)
                body = {"ok": False, "error": str(exc)}
            query.reply(query.key_expr, json.dumps(body), encoding=zenoh.Encoding("application/json"))
        return handle

    def command(self, verb: str, params: dict[str, str]) -> dict:
        with self._lock:
            rec = self.recorder
            active = rec is not None and not rec.stopped
            if verb == "status":
                return {"ok": True, **self.status()}
            if verb == "stop":
                if not active:
                    return {"ok": False, "error": "not recording", "files": self.finished}
                result = rec.stop()
                self.finished = result.get("files", [])
                return {"ok": result.get("error") is None, **result}
            if verb == "split":
                if not active:
                    return {"ok": False, "error": "not recording"}
                return {"ok": True, **rec.split()}
            if verb == "start":
                if active:
                    return {"ok": False, "error": f"already recording to {rec.status()['file']}"}
                config = self._config
                name = params.get("name")
                if name:
                    if not _NAME.fullmatch(name) or name.startswith("."):
                        return {"ok": False, "error": f"invalid name {name!r}: use [A-Za-z0-9_.-], no '/'"}
                    out = config.writer.output.parent / (name if name.endswith(".mcap") else name + ".mcap")
                    config = replace(config, writer=replace(config.writer, output=out))
                self.recorder = self._make(config)
                return {"ok": True, "file": self.recorder.status()["file"]}
            return {"ok": False, "error": f"unknown verb {verb!r}"}

    def status(self) -> dict:
        rec = self.recorder
        if rec is None:
            return {"recording": False, "files_finished": self.finished}
        st = rec.status()
        now = time.monotonic()
        if self._last_counts is not None:
            t0, r0, w0 = self._last_counts
            dt = max(now - t0, 1e-9)
            st["receive_rate_hz"] = (st["received"] - r0) / dt
            st["write_rate_hz"] = (st["written"] - w0) / dt
        self._last_counts = (now, st["received"], st["written"])
        return st

    def _status_loop(self) -> None:
        while not self._stop.wait(1.0):
            try:
                st = self.status()
                self._status_pub.put(json.dumps(st))
                if self._on_status is not None:
                    self._on_status(st)
            except Exception:
                log.exception("recorder status not published")

    def close(self) -> dict:
        """Stop the current recording (if any) and the control queryables."""
        self._stop.set()
        self._thread.join(timeout=3)
        for q in self._queryables:
            q.undeclare()
        result = {"files": self.finished}
        with self._lock:
            if self.recorder is not None and not self.recorder.stopped:
                result = self.recorder.stop()
                self.finished = result.get("files", [])
        self._status_pub.undeclare()
        return result
