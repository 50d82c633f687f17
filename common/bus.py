"""Zenoh transport of the distributed runtime: sessions from config, the key table, typed pub/sub.

Roles: the simulator is the `hub`; every other process (robots, launcher, recorders) is a
`node`, a Zenoh client with exactly one link. Mode "hub" (the default): the simulator's own
session is a Zenoh router listening on BusConfig.hub (or `listen`), and every node connects to
it, so robot i's state reaches robot i+1 through the simulator's host. Mode "client": the hub
is a client too and all of them connect to a separate Zenoh router named by `connect`. Robots
never hold links to each other: in a mesh of peers, a robot whose link to a cut robot expired
kept trying to reconnect to it and received nothing from the simulator until the cut robot
came back (a leader not cut lost its odometry for 10 s of an 8 s cut of the last follower),
whereas a client only ever reconnects to its hub. Multicast scouting stays off unless
configured, so concurrent runs on one host only meet through explicit endpoints.

Quality of service (`STREAM_QOS`): on the real-time clock every stream drops rather than blocks
under congestion, so a slow or cut link never stalls its publisher (with `CongestionControl.BLOCK`
one robot's cut froze the simulator's loop until Zenoh closed the link 5 s later). The lockstep
clock waits for every robot anyway and must lose nothing to stay reproducible, so its processes
publish with BLOCK (`Bus(lossless=True)`), released at the latest when the lease closes a cut
link. The newest sample is what matters on every key: a frame, an odometry reading, a command or
a state replaced by a newer one is worth nothing. Express (no batching) on the real-time keys;
priorities keep commands and states ahead of frames on a shared link. The lease is
`BusConfig.lease_ms` (1 s, keep-alive every quarter), so a lost node is noticed within about a
second, and a node retries its hub every half second at most, so it is back on the bus within
about a second of its link's return.

A subscription names its message class: payloads longer than the class's MAX_BYTES are dropped
before they are copied (`Bus.oversize`), those that fail to decode or validate are dropped and
counted in `Bus.rejected` (per key expression), never raised; an exception in a handler
is caught, counted in `Bus.handler_errors` and reported once on stderr.
"""

from __future__ import annotations

import json
import sys
import threading
import time
from collections import Counter
from typing import TYPE_CHECKING, Callable, Literal

import zenoh

from fovguard.common.config import BusConfig, ConfigError
from fovguard.common.keys import Keys
from fovguard.common.messages import DecodeError, Message

if TYPE_CHECKING:
    from fovguard.common.security import SessionSecurity

# Topic (the key's last segment) -> (priority, express). Every publisher drops under congestion.
STREAM_QOS: dict[str, tuple[zenoh.Priority, bool]] = {
    "cmd_vel": (zenoh.Priority.REAL_TIME, True),
    "state": (zenoh.Priority.REAL_TIME, True),
    "odom": (zenoh.Priority.REAL_TIME, True),
    "clock": (zenoh.Priority.INTERACTIVE_HIGH, True),
    "camera": (zenoh.Priority.INTERACTIVE_LOW, True),
    "truth": (zenoh.Priority.DATA, False),
    "diag": (zenoh.Priority.DATA, False),
}
DEFAULT_QOS = (zenoh.Priority.DATA_LOW, False)  # stats and anything else
MAX_MESSAGE_BYTES = 64 * 2**20  # Zenoh reassembles no larger message (its default: 1 GiB)


def session_config(cfg: BusConfig, role: Literal["hub", "node"],
                   security: SessionSecurity | None = None) -> zenoh.Config:
    """zenoh.Config for a process of the given role (see the module docstring); with `security`, TLS
    links only (a tcp/ endpoint is taken as tls/ on the same address), mutual TLS and its access control."""
    listen = list(cfg.listen)
    connect = list(cfg.connect)
    if cfg.mode == "hub" and role == "hub":
        zenoh_mode, listen = "router", listen or [cfg.hub]
    else:
        zenoh_mode, connect, listen = "client", connect or [cfg.hub], []
    if security is not None:
        listen, connect = _tls_endpoints(listen), _tls_endpoints(connect)
    lease = cfg.lease_ms
    z = zenoh.Config()
    try:
        z.insert_json5("mode", json.dumps(zenoh_mode))
        z.insert_json5("scouting/multicast/enabled", json.dumps(cfg.multicast_scouting))
        z.insert_json5("listen/endpoints", json.dumps(listen))
        z.insert_json5("connect/endpoints", json.dumps(connect))
        retry = {"period_init_ms": 100, "period_max_ms": 500, "period_increase_factor": 2}
        z.insert_json5("connect/retry", json.dumps(retry))
        z.insert_json5("transport/link/tx/lease", json.dumps(lease))
        z.insert_json5("transport/link/tx/keep_alive", json.dumps(4))
        # No message is reassembled past this; each subscription refuses what exceeds its class's MAX_BYTES.
        z.insert_json5("transport/link/rx/max_message_size", json.dumps(MAX_MESSAGE_BYTES))
        # A dropped sample waits at most 1 ms (a fragmented frame 5 ms) for room in a full queue; a
        # blocked publisher (lockstep) at most one lease, then the link is closed.
        z.insert_json5("transport/link/tx/queue/congestion_control/drop",
                       json.dumps({"wait_before_drop": 1000, "max_wait_before_drop_fragments": 5000}))
        z.insert_json5("transport/link/tx/queue/congestion_control/block/wait_before_close", json.dumps(1000 * lease))
    except zenoh.ZError as err:
        raise ConfigError(f"bus: bad endpoint in listen={listen} connect={connect}: {err}") from None
    if security is not None:  # a client's every link goes to its router: the hub, or the router of client mode
        entries = security.config_entries(json.loads(z.get_json("mode")), "router" if cfg.mode == "client" else "sim")
        for path, value in entries.items():
            try:
                z.insert_json5(path, value)
            except zenoh.ZError as err:
                reason = str(err).splitlines()[0][:160]
                raise ConfigError(f"bus: zenoh refused the security setting {path}: {reason}") from None
    return z


def _tls_endpoints(endpoints: list[str]) -> list[str]:
    """A secure session's endpoints: tcp/ becomes tls/ (TLS runs over TCP); any other plain link is refused."""
    out = []
    for e in endpoints:
        proto, _, rest = e.partition("/")
        if proto not in ("tcp", "tls"):
            raise ConfigError(f"bus: endpoint {e!r}: a secure session uses tls/HOST:PORT only (or --insecure)")
        out.append(f"tls/{rest}")
    return out


def open_session(cfg: BusConfig, role: Literal["hub", "node"], timeout_s: float = 30.0,
                 security: SessionSecurity | None = None) -> zenoh.Session:
    """Open a session; a node (a client of the hub or of a router) retries until it answers or timeout_s passes."""
    deadline = time.monotonic() + timeout_s
    session_config(cfg, role, security)  # a bad endpoint or setting: at once, not after the deadline
    while True:
        try:
            return zenoh.open(session_config(cfg, role, security))
        except zenoh.ZError as err:
            if role == "hub" or time.monotonic() > deadline:
                where = (" or ".join(cfg.connect or (cfg.hub,)) if role == "node"
                         else ", ".join(cfg.listen or (cfg.hub,)))
                raise ConfigError(f"bus: cannot open a session on {where} ({str(err).splitlines()[0][:160]})") from None
            time.sleep(0.25)


class Bus:
    """One process's Zenoh session with typed publish/subscribe and payload counters."""

    def __init__(self, cfg: BusConfig, role: Literal["hub", "node"], name: str, timeout_s: float = 30.0,
                 security: SessionSecurity | None = None, lossless: bool = False) -> None:
        """lossless: publishers block instead of dropping under congestion (the lockstep clock's choice)."""
        self.cfg = cfg
        self._congestion = zenoh.CongestionControl.BLOCK if lossless else zenoh.CongestionControl.DROP
        self.keys = Keys(cfg.run)
        self.name = name
        self.session = open_session(cfg, role, timeout_s, security)
        self.rejected: Counter[str] = Counter()
        self.oversize: Counter[str] = Counter()  # payloads over their class's MAX_BYTES, per key expression
        self.handler_errors = 0
        self._lock = threading.Lock()
        self._publishers: dict[str, zenoh.Publisher] = {}
        self._subscribers: list = []
        self._token = None
        self._closed = False

    def announce(self) -> None:
        """Declare this process alive (liveliness token alive/<name>); call it once subscribed."""
        if self._token is None:
            self._token = self.session.liveliness().declare_token(self.keys.alive(self.name))

    def __enter__(self) -> "Bus":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def publisher(self, key: str) -> zenoh.Publisher:
        pub = self._publishers.get(key)
        if pub is None:
            priority, express = STREAM_QOS.get(key.rsplit("/", 1)[-1], DEFAULT_QOS)
            pub = self.session.declare_publisher(key, express=express, priority=priority,
                                                 congestion_control=self._congestion)
            self._publishers[key] = pub
        return pub

    def publish(self, key: str, msg: Message) -> None:
        self.publisher(key).put(msg.encode())

    def put_raw(self, key: str, payload: bytes) -> None:
        """Publish bytes as they are (tests and benchmarks: garbage, raw latency)."""
        self.publisher(key).put(payload)

    def subscribe(self, key: str, cls: type[Message], handler: Callable[[Message], None]) -> None:
        """Call handler(msg) on Zenoh's thread for every valid `cls` payload on key (may be a wildcard)."""

        def on_sample(sample: zenoh.Sample) -> None:
            if len(sample.payload) > cls.MAX_BYTES:  # refused before it is copied or decoded
                with self._lock:
                    self.oversize[key] += 1
                return
            try:
                msg = cls.decode(sample.payload.to_bytes())
            except DecodeError:
                with self._lock:
                    self.rejected[key] += 1
                return
            try:
                handler(msg)
            except Exception as err:  # a handler bug must not kill Zenoh's thread silently
                with self._lock:
                    self.handler_errors += 1
                    first = self.handler_errors == 1
                if first:
                    print(f"fovguard {self.name}: handler error on {key}: {type(err).__name__}: {err}", file=sys.stderr)

        self._subscribers.append(self.session.declare_subscriber(key, on_sample))

    def subscribe_raw(self, key: str, handler: Callable[[bytes, str], None]) -> None:
        """handler(payload, key) for every sample on key, undecoded (recorders, benchmarks)."""
        self._subscribers.append(
            self.session.declare_subscriber(key, lambda s: handler(s.payload.to_bytes(), str(s.key_expr)))
        )

    def watch_alive(self, name: str, handler: Callable[[bool], None]) -> None:
        """handler(True) when process `name`'s liveliness token appears (or is there already),
        handler(False) when it goes (the process closed its session, or its lease expired)."""

        def on_token(sample: zenoh.Sample) -> None:
            handler(sample.kind == zenoh.SampleKind.PUT)

        self._subscribers.append(
            self.session.liveliness().declare_subscriber(self.keys.alive(name), on_token, history=True))

    def alive(self) -> set[str]:
        """Names of the processes of this run whose liveliness tokens are visible now."""
        names = set()
        prefix = self.keys.alive("")
        for reply in self.session.liveliness().get(self.keys.all_alive(), timeout=1.0):
            if reply.ok is not None:
                names.add(str(reply.ok.key_expr)[len(prefix):])
        return names

    def rejected_total(self) -> int:
        """Payloads dropped for any reason: undecodable, invalid or oversize."""
        with self._lock:
            return sum(self.rejected.values()) + sum(self.oversize.values())

    def oversize_total(self) -> int:
        with self._lock:
            return sum(self.oversize.values())

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        try:
            if self._token is not None:
                self._token.undeclare()
            for sub in self._subscribers:
                sub.undeclare()
            for pub in self._publishers.values():
                pub.undeclare()
        except zenoh.ZError:
            pass
        self.session.close()
