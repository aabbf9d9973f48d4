"""A Zenoh router inside softtwin: the meeting point of hosts that cannot scout each other.

Across hosts (robot, compute, storage) clients and peers connect to one router
with `--connect tcp/<router host>:7447`; the router forwards between them (peers
do not forward for each other). It is a plain session in router mode built
from the same BusConfig as every command, so `--zenoh-config FILE` and its
validation work the same. It gossips (tells peers about each other) even with
`--no-multicast`, unless the config file says otherwise. Its admin space is turned on read-only, as zenohd
does, so it can say which locators it really listens on (port 0 resolved,
`[::]` expanded). Peers joining and leaving come from zenoh's transport events,
read from a channel (not a callback) so the caller's thread can look up the
links of the new transport safely.
"""

from __future__ import annotations

import json
from dataclasses import dataclass

import zenoh

from softtwin.bus.config_file import load_zenoh_config, plain
from softtwin.bus.session import BusConfig, BusConfigError

ROUTER_DEFAULT_LISTEN = ("tcp/[::]:7447",)  # zenohd's default


@dataclass(frozen=True)
class RouterEvent:
    """A node joined (a transport opened) or left (it closed)."""

    kind: str  # "joined" | "left"
    whatami: str  # "client" | "peer" | "router"
    zid: str
    addresses: tuple[str, ...] = ()  # the remote ends of its links, when known

    def describe(self) -> str:
        via = f" via {', '.join(self.addresses)}" if self.addresses else ""
        return f"{self.kind} {self.whatami} {self.zid}{via}"


def _file_sets_gossip(bus: BusConfig) -> bool:
    """Whether the config file says gossip on or off (then it decides; else the router gossips).

    Measured with zenoh 1.10: peers that meet only through a router exchange
    nothing unless the router gossips (it tells each about the others), so
    `--no-multicast` turns multicast off on a router but leaves gossip on.
    """
    if bus.zenoh_config is None:
        return False
    return json.loads(load_zenoh_config(bus.zenoh_config).get_json("scouting/gossip/enabled")) is not None


def _whatami(value: object) -> str:
    return str(value).rsplit(".", 1)[-1].lower()


class Router:
    """An open router session; close() ends it. Use as a context manager."""

    def __init__(self, bus: BusConfig) -> None:
        if bus.mode != "router":
            raise BusConfigError(f"a Router needs mode 'router', got {bus.mode!r}")
        conf = bus.to_zenoh()
        try:
            conf.insert_json5("adminspace/enabled", "true")
            if not _file_sets_gossip(bus):
                conf.insert_json5("scouting/gossip/enabled", "true")
        except Exception as exc:
            raise BusConfigError(f"cannot set up the router: {exc}") from None
        configured = json.loads(conf.get_json("listen/endpoints")) or ()
        if isinstance(configured, dict):  # zenoh's mode-dependent default
            configured = configured.get("router") or ()
        self._configured = tuple(configured)
        try:
            self.session = zenoh.open(conf)
        except Exception as exc:
            raise BusConfigError(f"cannot start the router: {plain(str(exc))}") from None
        self.zid = str(self.session.zid())
        self._events = self.session.info.declare_transport_events_listener(history=False)

    def __enter__(self) -> Router:
        return self

    def __exit__(self, *_exc) -> None:
        self.close()

    def locators(self) -> list[str]:
        """The locators the router listens on, from its admin space (else the configured endpoints)."""
        for reply in self.session.get(f"@/{self.zid}/router", timeout=5.0):
            if reply.ok is not None:
                return list(json.loads(reply.ok.payload.to_string()).get("locators", []))
        return list(self._configured)

    def events(self) -> list[RouterEvent]:
        """Joins and leaves since the last call (never blocks)."""
        out = []
        while (event := self._events.try_recv()) is not None:
            transport = event.transport
            zid = str(transport.zid)
            joined = event.kind == zenoh.SampleKind.PUT
            addresses = tuple(link.dst for link in self.session.info.links() if str(link.zid) == zid) if joined else ()
            out.append(RouterEvent(kind="joined" if joined else "left", whatami=_whatami(transport.whatami),
                                   zid=zid, addresses=addresses))
        return out

    def connected(self) -> list[str]:
        """Zenoh ids of the nodes connected now."""
        return [str(t.zid) for t in self.session.info.transports()]

    def close(self) -> None:
        if not self.session.is_closed():
            self._events.undeclare()
            self.session.close()
