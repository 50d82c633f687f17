"""Transport security of the distributed runtime: mutual TLS identities and default-deny access control
generated from the chain topology (the shape of ROS 2 rmw_zenoh's security tools: one policy per process).

Every process holds a key and a certificate of the run's CA whose common name is its role (`sim`,
`robot-<i>`, `launcher`, `router`; made by `fovguard keys`, deploy/keys.py). Links are TLS only, both
ends present a certificate of that CA, and each process's Zenoh `access_control` (default deny,
ingress and egress) allows exactly the flows of the topology (`flows`), by the remote's common name:

- robot i puts its own cmd_vel (to the sim), state (to its follower robot-<i+1>), diag and stats
  (to the launcher) and its liveliness token alive/robot/<i>; it receives its own odometry, camera
  (a follower) and the clock from the sim, truth only with `truth_to_robots`, and its leader's
  state only from robot-<i-1> (a secure run is a chain: robot i follows robot i-1);
- the sim puts camera, odometry, clock and truth and receives cmd_vel(i) only from robot-<i>;
- the launcher receives what it records (truth, diag, stats) and watches the liveliness tokens.

A subscriber declaration is allowed from the same peers the data may go to, so a publisher never
learns of (or routes to) a reader the policy does not name; the ingress rules refuse what gets through
anyway. Every link of a Zenoh client goes to its router, so a client's policy (`access_control`) names
the router only; the router's names every publisher and reader: the simulator's session in hub mode
(`hub_acl`: its own flows and those it forwards, robot to follower and robots to the launcher) or the
separate router of client mode (`router_config`, written by `fovguard keys`).
The remote's name is not verified against the address it was reached at (`verify_name_on_connect`
false): a certificate of the run's CA is the identity, and the ACL grants it only its own role's flows.
"""

from __future__ import annotations

import json
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from fovguard.common.config import ConfigError
from fovguard.common.keys import Keys

CA_CERT = "ca.crt"
ROUTER = "router"


def roles(n_robots: int) -> list[str]:
    """Every identity of a run of n robots."""
    return ["sim", *(f"robot-{i}" for i in range(n_robots)), "launcher", ROUTER]


@dataclass(frozen=True)
class Identity:
    """The files of one role in a keys directory."""

    role: str
    ca: Path
    cert: Path
    key: Path


def load_identity(keys_dir: str | Path, role: str) -> Identity:
    """The CA certificate, certificate and key of `role` in keys_dir, checked: the files are there and
    readable, the key by its owner only, the certificate names the role, was issued by the CA and
    matches the key. ConfigError (one line) otherwise."""
    from cryptography import x509
    from cryptography.exceptions import InvalidSignature
    from cryptography.hazmat.primitives.serialization import load_pem_private_key
    from cryptography.x509.oid import NameOID

    d = Path(keys_dir)
    if not d.is_dir():
        raise ConfigError(f"security: keys directory {d} does not exist (make one with: fovguard keys --out {d})")
    ident = Identity(role, (d / CA_CERT).absolute(), (d / f"{role}.crt").absolute(), (d / f"{role}.key").absolute())
    try:
        ca = x509.load_pem_x509_certificate(ident.ca.read_bytes())
        cert = x509.load_pem_x509_certificate(ident.cert.read_bytes())
        key = load_pem_private_key(ident.key.read_bytes(), password=None)
    except FileNotFoundError as err:
        raise ConfigError(f"security: {err.filename} is missing (the keys of role {role!r})") from None
    except (OSError, ValueError, TypeError) as err:
        raise ConfigError(f"security: cannot read the keys of role {role!r} in {d}: {err}") from None
    if ident.key.stat().st_mode & 0o077:
        raise ConfigError(f"security: {ident.key} may be read by other users (chmod 600 it)")
    names = [a.value for a in cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)]
    if names != [role]:
        raise ConfigError(f"security: {ident.cert} names {names}, expected common name {role!r}")
    try:
        cert.verify_directly_issued_by(ca)
    except (ValueError, TypeError, InvalidSignature):
        raise ConfigError(f"security: {ident.cert} was not issued by the CA of {ident.ca}") from None
    if key.public_key().public_numbers() != cert.public_key().public_numbers():
        raise ConfigError(f"security: {ident.key} is not the key of {ident.cert}")
    return ident


def tls_settings(ident: Identity) -> dict:
    """`transport/link/tls`: mutual TLS with the run's CA, the same certificate to listen and to connect."""
    return {
        "root_ca_certificate": str(ident.ca),
        "listen_private_key": str(ident.key),
        "listen_certificate": str(ident.cert),
        "connect_private_key": str(ident.key),
        "connect_certificate": str(ident.cert),
        "enable_mtls": True,
        "verify_name_on_connect": False,
    }


@dataclass(frozen=True)
class Flow:
    """One flow seen from a process: it sends (`out`) or receives (`in`) `key` to or from `remote`
    (a common name). kind 'data': puts on key, subscriptions declared on `watch`;
    kind 'token': the liveliness token `key`, watched by liveliness subscribers and queries."""

    direction: Literal["out", "in"]
    remote: str
    kind: Literal["data", "token"]
    key: str
    watch: str


@dataclass(frozen=True)
class Topology:
    """What one process is in the run. role 'sim' and 'launcher' need n_robots; 'robot' needs robot
    (and leader for a follower); truth_for_robots: the sim gives truth to robots, an oracle follower reads it."""

    role: Literal["sim", "robot", "launcher"]
    n_robots: int | None = None
    robot: int | None = None
    leader: int | None = None
    truth_for_robots: bool = False

    @property
    def name(self) -> str:
        return f"robot-{self.robot}" if self.role == "robot" else self.role


def flows(keys: Keys, t: Topology) -> list[Flow]:
    """Every flow of process t, from the chain topology."""
    def data(direction: str, remote: str, key: str, watch: str | None = None) -> Flow:
        return Flow(direction, remote, "data", key, watch or key)

    def token(direction: str, remote: str, name: str) -> Flow:
        return Flow(direction, remote, "token", keys.alive(name), keys.all_alive())

    out: list[Flow] = []
    def robots(whose: str) -> range:
        if t.n_robots is None or t.n_robots < 1:
            raise ConfigError(f"security: {whose} policy needs the number of robots")
        return range(t.n_robots)

    if t.role == "sim":
        out += [data("out", "launcher", keys.truth()), data("out", "launcher", keys.stats("sim"), keys.all_stats()),
                token("out", "launcher", "sim")]
        for i in robots("the sim's"):
            r = f"robot-{i}"
            out += [data("out", r, keys.camera(i)), data("out", r, keys.odom(i)), data("out", r, keys.clock()),
                    data("in", r, keys.cmd_vel(i)), token("out", r, "sim"), token("in", r, f"robot/{i}")]
            if t.truth_for_robots:
                out.append(data("out", r, keys.truth()))
    elif t.role == "robot":
        i = t.robot
        if i is None or i < 0:
            raise ConfigError("security: a robot's policy needs its index")
        if t.leader not in ((i - 1,) if i else (None,)):
            raise ConfigError(f"security: a secure run is a chain: robot {i} follows "
                              f"{f'robot {i - 1}' if i else 'nobody'} (got leader {t.leader})")
        follower = f"robot-{i + 1}"  # may not exist (the last robot): its grants are then unused
        out += [data("in", "sim", keys.odom(i)), data("in", "sim", keys.clock()), data("out", "sim", keys.cmd_vel(i)),
                data("out", follower, keys.state(i)), data("out", "launcher", keys.diag(i)),
                data("out", "launcher", keys.stats(f"robot/{i}"), keys.all_stats()), token("in", "sim", "sim"),
                *(token("out", who, f"robot/{i}") for who in ("sim", "launcher", follower))]
        if t.leader is not None:
            out += [data("in", "sim", keys.camera(i)), data("in", f"robot-{t.leader}", keys.state(t.leader)),
                    token("in", f"robot-{t.leader}", f"robot/{t.leader}")]
            if t.truth_for_robots:
                out.append(data("in", "sim", keys.truth()))
    elif t.role == "launcher":
        out += [data("in", "sim", keys.truth()), data("in", "sim", keys.stats("sim"), keys.all_stats()),
                token("in", "sim", "sim")]
        for i in robots("the launcher's"):
            r = f"robot-{i}"
            out += [data("in", r, keys.diag(i)), data("in", r, keys.stats(f"robot/{i}"), keys.all_stats()),
                    token("in", r, f"robot/{i}")]
    else:
        raise ConfigError(f"security: unknown role {t.role!r}")
    return out


# (flow, message) -> key expressions, per remote subject
_Grants = dict[str, dict[tuple[str, str], set[str]]]


def _grant_flow(g: _Grants, f: Flow, remote: str) -> None:
    """The ACL entries of flow f on this process's link to `remote`."""
    send, recv = ("egress", "ingress") if f.direction == "out" else ("ingress", "egress")
    if f.kind == "data":
        g[remote][(send, "put")].add(f.key)
        g[remote][(recv, "declare_subscriber")].add(f.watch)
    else:
        g[remote][(send, "liveliness_token")].add(f.key)
        for msg in ("declare_liveliness_subscriber", "liveliness_query"):
            g[remote][(recv, msg)].add(f.watch)


def _acl(g: _Grants) -> dict:
    """`access_control` (default deny) from the grants: one rule per (remote, flow, message)."""
    rules, subjects, policies = [], [], []
    for remote in sorted(g):
        ids = []
        for (flow, msg), exprs in sorted(g[remote].items()):
            rid = f"{remote}-{flow}-{msg}"
            rules.append({"id": rid, "messages": [msg], "flows": [flow], "permission": "allow",
                          "key_exprs": sorted(exprs)})
            ids.append(rid)
        subjects.append({"id": remote, "cert_common_names": [remote]})
        policies.append({"id": f"{remote}-policy", "rules": ids, "subjects": [remote]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects, "policies": policies}


def access_control(keys: Keys, t: Topology, via: str) -> dict:
    """The `access_control` of process t as a Zenoh client: all its flows, with `via` (its router's common name)."""
    g: _Grants = defaultdict(lambda: defaultdict(set))
    for f in flows(keys, t):
        _grant_flow(g, f, via)
    return _acl(g)


def _routed(g: _Grants, keys: Keys, n_robots: int, truth_for_robots: bool, local: str | None) -> None:
    """A router's grants: every publisher's flows in (from it) and out (to its reader); `local`: the process
    that is the router itself (its own flows are not routed)."""
    procs = [Topology("sim", n_robots, truth_for_robots=truth_for_robots), Topology("launcher", n_robots),
             *(Topology("robot", n_robots, i, i - 1 if i else None, truth_for_robots) for i in range(n_robots))]
    for p in procs:
        for f in flows(keys, p):
            if f.direction == "in" or p.name == local or f.remote == f"robot-{n_robots}":
                continue  # the publisher's `out` flow names the grant; the last robot has no follower
            _grant_flow(g, Flow("in", p.name, f.kind, f.key, f.watch), p.name)  # the router receives from p
            if f.remote != local:
                _grant_flow(g, Flow("out", f.remote, f.kind, f.key, f.watch), f.remote)  # and sends to its reader


def router_acl(keys: Keys, n_robots: int, truth_for_robots: bool = False) -> dict:
    """A Zenoh router's `access_control` for a client-mode run (every process is its client)."""
    if n_robots < 1:
        raise ConfigError("security: the router's policy needs the number of robots")
    g: _Grants = defaultdict(lambda: defaultdict(set))
    _routed(g, keys, n_robots, truth_for_robots, None)
    return _acl(g)


def hub_acl(keys: Keys, t: Topology) -> dict:
    """The simulator's `access_control` when it is the Zenoh router of the run: its own flows, and those it
    routes between its clients (robot to follower, robots to the launcher)."""
    if t.role != "sim" or t.n_robots is None:
        raise ConfigError("security: only the simulator routes for the others")
    g: _Grants = defaultdict(lambda: defaultdict(set))
    for f in flows(keys, t):
        _grant_flow(g, f, f.remote)
    _routed(g, keys, t.n_robots, t.truth_for_robots, t.name)
    return _acl(g)


def router_config(keys: Keys, n_robots: int, ident: Identity, listen: str = "tls/[::]:7447",
                  truth_for_robots: bool = False) -> dict:
    """A Zenoh router's configuration for a secure client-mode run (zenohd -c FILE, or zenoh.Config.from_json5)."""
    return {
        "mode": "router",
        "listen": {"endpoints": [listen]},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": True}},
        "plugins_loading": {"enabled": False},
        "transport": {"link": {"protocols": ["tls"], "tls": tls_settings(ident)}},
        "access_control": router_acl(keys, n_robots, truth_for_robots),
    }


@dataclass(frozen=True)
class SessionSecurity:
    """What session_config adds to a process's zenoh.Config: TLS with `identity` and, with a `topology`, the
    access control of that process (None: TLS without access control, e.g. a test's attacker with a stolen key)."""

    identity: Identity
    keys: Keys
    topology: Topology | None

    def acl(self, zenoh_mode: str, upstream: str) -> dict:
        """The process's access control as a Zenoh `zenoh_mode` session: the hub's as the router, else a
        client's, every link of which goes to `upstream`."""
        if self.topology is None:
            raise ConfigError("security: no topology, no access control")
        if zenoh_mode == "router":
            return hub_acl(self.keys, self.topology)
        if zenoh_mode != "client":
            raise ConfigError(f"security: no policy for a Zenoh {zenoh_mode} session")
        return access_control(self.keys, self.topology, upstream)

    def config_entries(self, zenoh_mode: str, upstream: str) -> dict[str, str]:
        """zenoh.Config paths -> JSON values."""
        out = {"transport/link/protocols": json.dumps(["tls"]),
               "transport/link/tls": json.dumps(tls_settings(self.identity))}
        if self.topology is not None:
            out["access_control"] = json.dumps(self.acl(zenoh_mode, upstream))
        return out


def session_security(keys_dir: str | Path, keys: Keys, t: Topology | None, role: str | None = None) -> SessionSecurity:
    """The identity of t's role (or of `role`, without access control when t is None) in keys_dir."""
    name = t.name if t is not None else role
    if name is None:
        raise ConfigError("security: a session needs a role")
    if t is not None:
        flows(keys, t)  # a topology no policy is made for fails here, before any session opens
    return SessionSecurity(load_identity(keys_dir, name), keys, t)
