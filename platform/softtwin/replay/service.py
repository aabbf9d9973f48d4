"""Remote control of a running replay: queryables under `softtwin/@ctl/replay/`.

`pause`, `resume`, `seek?t=SECONDS`, `rate?r=FACTOR`, `stop`, `status`; every
reply is JSON. Status is also published on `softtwin/@status/replay`.
"""

from __future__ import annotations

import json
import logging
import threading

import zenoh

from softtwin import keys
from softtwin.errors import ConfigError
from softtwin.replay.player import Player

log = logging.getLogger(__name__)
SERVICE = "replay"
VERBS = ("pause", "resume", "seek", "rate", "stop", "status")


def _number(params: dict[str, str], name: str) -> float:
    try:
        return float(params[name])
    except ValueError:
        raise ConfigError(f"{name} must be a number, got {params[name]!r}") from None


class ReplayService:
    def __init__(self, session: zenoh.Session, player: Player, status_period_s: float = 0.2) -> None:
        self._player = player
        self._queryables = [session.declare_queryable(keys.control_key(SERVICE, v), self._handler(v))
                            for v in VERBS]
        self._status_pub = session.declare_publisher(keys.status_key(SERVICE),
                                                     encoding=zenoh.Encoding("application/json"))
        self._period = status_period_s
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._status_loop, name="replay-status", daemon=True)
        self._thread.start()

    def command(self, verb: str, params: dict[str, str]) -> dict:
        p = self._player
        try:
            if verb == "pause":
                p.pause()
            elif verb == "resume":
                p.resume()
            elif verb == "seek":
                p.seek(_number(params, "t"))
            elif verb == "rate":
                p.set_rate(_number(params, "r"))
            elif verb == "stop":
                p.stop()
            elif verb != "status":
                return {"ok": False, "error": f"unknown verb {verb!r}"}
        except KeyError as exc:
            return {"ok": False, "error": f"missing parameter {exc.args[0]!r}"}
        except ConfigError as exc:   # a bad value of the request (seek, rate); a bug keeps its traceback
            return {"ok": False, "error": str(exc)}
        return {"ok": True, **p.status()}

    def _handler(self, verb: str):
        def handle(query: zenoh.Query) -> None:
            body = self.command(verb, dict(query.parameters) if query.parameters else {})
            query.reply(query.key_expr, json.dumps(body), encoding=zenoh.Encoding("application/json"))
        return handle

    def _status_loop(self) -> None:
        while not self._stop.wait(self._period):
            try:
                self._status_pub.put(json.dumps(self._player.status()))
            except Exception:
                log.exception("replay status not published")

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2)
        for q in self._queryables:
            q.undeclare()
        self._status_pub.undeclare()
