"""Identities and policies of a secure run: `fovguard keys`, the access control generated from the chain
topology, and the session settings, checked against this machine's Zenoh with real loopback sessions."""

import json
import shutil
import stat
import subprocess
import time
from pathlib import Path

import pytest
import zenoh
from cryptography import x509
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import NameOID

from conftest import CLI, free_port, wait_until
from fovguard.common.bus import Bus, session_config
from fovguard.common.config import BusConfig, ConfigError, load_config
from fovguard.common.keys import Keys
from fovguard.common.messages import CmdVel
from fovguard.common.security import (
    Identity,
    Topology,
    access_control,
    flows,
    hub_acl,
    load_identity,
    roles,
    router_config,
    session_security,
)
from fovguard.deploy.keys import make_keys

ROOT = Path(__file__).resolve().parents[1]
K = Keys("t")


def _ours(stderr: str) -> list[str]:
    """Our lines of a child's stderr (pybullet prints its build time on import)."""
    return [ln for ln in stderr.splitlines() if ln.startswith("fovguard")]


def _cli(*argv) -> subprocess.CompletedProcess:
    return subprocess.run([*CLI, *map(str, argv)], capture_output=True, text=True,
                          cwd=ROOT, timeout=120)


@pytest.fixture(scope="module")
def keys(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("keys") / "k"
    make_keys(d, 3)
    return d


def _granted(acl: dict) -> dict[tuple[str, str, str], set[str]]:
    """(subject id, flow, message) -> allowed key expressions of an access_control dict."""
    rules = {r["id"]: r for r in acl["rules"]}
    out: dict[tuple[str, str, str], set[str]] = {}
    for pol in acl["policies"]:
        for rid in pol["rules"]:
            r = rules[rid]
            assert r["permission"] == "allow"
            for subj in pol["subjects"]:
                for flow in r["flows"]:
                    for msg in r["messages"]:
                        out.setdefault((subj, flow, msg), set()).update(r["key_exprs"])
    return out


def test_keys_are_one_per_role_signed_by_the_ca_private_ones_0600(keys):
    ca = x509.load_pem_x509_certificate((keys / "ca.crt").read_bytes())
    assert stat.S_IMODE(keys.stat().st_mode) == 0o700
    assert stat.S_IMODE((keys / "ca.key").stat().st_mode) == 0o600
    for role in roles(3):
        cert = x509.load_pem_x509_certificate((keys / f"{role}.crt").read_bytes())
        assert cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value == role
        assert cert.issuer == ca.subject
        ca.public_key().verify(cert.signature, cert.tbs_certificate_bytes, ec.ECDSA(cert.signature_hash_algorithm))
        assert stat.S_IMODE((keys / f"{role}.key").stat().st_mode) == 0o600
        assert load_identity(keys, role).role == role
    assert sorted(p.name for p in keys.glob("robot-*.crt")) == ["robot-0.crt", "robot-1.crt", "robot-2.crt"]


def test_existing_keys_are_kept_without_force_and_replaced_with_it(tmp_path):
    d = tmp_path / "k"
    make_keys(d, 2)
    before = (d / "ca.crt").read_bytes()
    with pytest.raises(ConfigError, match="--force"):
        make_keys(d, 2)
    assert (d / "ca.crt").read_bytes() == before
    make_keys(d, 2, force=True)
    assert (d / "ca.crt").read_bytes() != before


def test_keys_cli_writes_a_set_and_refuses_bad_input_in_one_line(tmp_path):
    res = _cli("keys", "--robots", 2, "--out", tmp_path / "k", "--run", "r1", "--router-keys-at", "/keys")
    assert res.returncode == 0, res.stderr
    router = json.loads(Path(json.loads(res.stdout)["router_config"]).read_text())
    assert router["transport"]["link"]["tls"]["listen_private_key"] == "/keys/router.key"  # where the router reads
    assert Keys("r1").cmd_vel(1) in json.dumps(router["access_control"])
    assert (tmp_path / "k" / "robot-1.key").exists() and not (tmp_path / "k" / "robot-2.key").exists()
    (tmp_path / "file").write_text("x")
    for argv, words in [(["--robots", 2, "--out", tmp_path / "k"], "--force"),
                        (["--robots", 0, "--out", tmp_path / "k2"], "--robots"),
                        (["--robots", 2, "--out", tmp_path / "file"], "not a directory"),
                        (["--robots", 2, "--out", tmp_path / "k3", "--run", "a/b"], "--run"),
                        (["--robots", 2, "--out", tmp_path / "k4", "--days", 0], "--days")]:
        res = _cli("keys", *argv)
        assert res.returncode == 2 and len(_ours(res.stderr)) == 1 and words in res.stderr, res.stderr


def test_a_bad_keys_directory_is_refused_in_one_line(keys, tmp_path):
    with pytest.raises(ConfigError, match="does not exist"):
        load_identity(tmp_path / "none", "sim")
    d = tmp_path / "k"
    shutil.copytree(keys, d)
    (d / "robot-1.crt").unlink()
    with pytest.raises(ConfigError, match="robot-1.crt is missing"):
        load_identity(d, "robot-1")
    shutil.copy(d / "robot-2.crt", d / "robot-1.crt")  # another role's certificate under robot 1's name
    with pytest.raises(ConfigError, match="expected common name 'robot-1'"):
        load_identity(d, "robot-1")
    (d / "robot-0.key").chmod(0o644)
    with pytest.raises(ConfigError, match="chmod 600"):
        load_identity(d, "robot-0")
    (d / "sim.key").write_text("not a key")
    with pytest.raises(ConfigError, match="cannot read"):
        load_identity(d, "sim")
    other = tmp_path / "other"
    make_keys(other, 3)
    shutil.copy(other / "ca.crt", d / "ca.crt")  # a certificate of another CA
    with pytest.raises(ConfigError, match="not issued by the CA"):
        load_identity(d, "robot-2")


def _by_remote(t: Topology) -> dict[tuple[str, str], set[str]]:
    """(remote, 'out'|'in') -> the keys process t puts to / receives from that remote (data flows)."""
    out: dict[tuple[str, str], set[str]] = {}
    for f in flows(K, t):
        if f.kind == "data":
            out.setdefault((f.remote, f.direction), set()).add(f.key)
    return out


def test_robot_flows_and_policy_name_only_its_own_keys():
    f = _by_remote(Topology("robot", robot=1, leader=0))
    assert f == {("sim", "in"): {K.camera(1), K.odom(1), K.clock()},  # no truth without the oracle
                 ("sim", "out"): {K.cmd_vel(1)}, ("robot-0", "in"): {K.state(0)},  # its leader's, from it only
                 ("robot-2", "out"): {K.state(1)}, ("launcher", "out"): {K.diag(1), K.stats("robot/1")}}
    acl = access_control(K, Topology("robot", robot=1, leader=0), "sim")  # a client of the hub
    assert acl["enabled"] and acl["default_permission"] == "deny"
    g = _granted(acl)
    assert {s for (s, _, _) in g} == {"sim"}
    assert g[("sim", "egress", "put")] == {K.cmd_vel(1), K.state(1), K.diag(1), K.stats("robot/1")}
    assert g[("sim", "ingress", "put")] == {K.camera(1), K.odom(1), K.clock(), K.state(0)}
    assert g[("sim", "egress", "liveliness_token")] == {K.alive("robot/1")}
    oracle = _by_remote(Topology("robot", robot=1, leader=0, truth_for_robots=True))
    assert oracle[("sim", "in")] == {K.camera(1), K.odom(1), K.clock(), K.truth()}
    leader = _by_remote(Topology("robot", robot=0))
    assert leader[("sim", "in")] == {K.odom(0), K.clock()} and ("robot-1", "out") in leader  # no camera stream


def test_sim_and_launcher_flows_follow_the_topology():
    f = _by_remote(Topology("sim", 3))
    for i in range(3):
        assert f[(f"robot-{i}", "in")] == {K.cmd_vel(i)}  # robot i's commands, from robot i only
        assert f[(f"robot-{i}", "out")] == {K.camera(i), K.odom(i), K.clock()}
    assert f[("launcher", "out")] == {K.truth(), K.stats("sim")} and ("launcher", "in") not in f
    la = _by_remote(Topology("launcher", 3))
    assert not any(d == "out" for (_, d) in la)  # the launcher only listens
    assert la[("robot-2", "in")] == {K.diag(2), K.stats("robot/2")}
    with pytest.raises(ConfigError):
        flows(K, Topology("sim"))
    with pytest.raises(ConfigError, match="chain: robot 2 follows robot 1"):
        flows(K, Topology("robot", robot=2, leader=0))


def test_client_mode_names_only_the_router_and_the_router_names_every_role():
    g = _granted(access_control(K, Topology("robot", robot=2, leader=1), "router"))
    assert {s for (s, f, m) in g} == {"router"}
    assert g[("router", "egress", "put")] == {K.cmd_vel(2), K.state(2), K.diag(2), K.stats("robot/2")}
    stub = Identity("router", Path("/k/ca.crt"), Path("/k/router.crt"), Path("/k/router.key"))
    r = _granted(router_config(K, 3, stub)["access_control"])
    assert r[("robot-1", "ingress", "put")] == {K.cmd_vel(1), K.state(1), K.diag(1), K.stats("robot/1")}
    assert r[("robot-2", "ingress", "put")] == {K.cmd_vel(2), K.diag(2), K.stats("robot/2")}  # no follower
    assert K.cmd_vel(1) not in r[("robot-2", "ingress", "put")]
    assert r[("sim", "ingress", "put")] == {K.camera(1), K.camera(2), K.camera(0), K.odom(0), K.odom(1), K.odom(2),
                                            K.clock(), K.truth(), K.stats("sim")}
    assert K.truth() not in r[("robot-1", "egress", "put")]
    assert r[("robot-1", "egress", "put")] == {K.state(0), K.camera(1), K.odom(1), K.clock()}
    assert r[("robot-2", "egress", "put")] == {K.state(1), K.camera(2), K.odom(2), K.clock()}


def test_a_simulator_that_routes_for_its_clients_routes_only_the_chain():
    g = _granted(hub_acl(K, Topology("sim", 3)))
    assert g[("robot-0", "ingress", "put")] == {K.cmd_vel(0), K.state(0), K.diag(0), K.stats("robot/0")}
    assert g[("robot-1", "egress", "put")] == {K.camera(1), K.odom(1), K.clock(), K.state(0)}  # + its leader's
    assert g[("robot-2", "ingress", "put")] == {K.cmd_vel(2), K.diag(2), K.stats("robot/2")}
    assert g[("launcher", "egress", "put")] == {K.truth(), K.stats("sim"), *(K.diag(i) for i in range(3)),
                                                *(K.stats(f"robot/{i}") for i in range(3))}
    assert g[("robot-1", "egress", "liveliness_token")] == {K.alive("sim"), K.alive("robot/0")}
    client = _granted(access_control(K, Topology("robot", robot=1, leader=0), "sim"))
    assert {s for (s, f, m) in client} == {"sim"} and client[("sim", "ingress", "put")] >= {K.state(0)}


def test_secure_session_config_is_tls_only_with_mtls_and_the_acl(keys):
    sec = session_security(keys, K, Topology("robot", robot=1, leader=0))
    z = session_config(BusConfig(run="t", connect=("tcp/10.0.0.5:7447",)), "node", sec)
    get = lambda key: json.loads(z.get_json(key))  # noqa: E731
    assert get("transport/link/protocols") == ["tls"]
    tls = get("transport/link/tls")
    assert tls["enable_mtls"] is True and tls["verify_name_on_connect"] is False
    assert tls["connect_certificate"].endswith("robot-1.crt") and tls["listen_private_key"].endswith("robot-1.key")
    assert get("connect/endpoints") == ["tls/10.0.0.5:7447"]  # tcp/ is taken as tls/
    assert get("access_control")["default_permission"] == "deny" and get("access_control")["enabled"]
    hub = session_config(BusConfig(run="t", listen=("tcp/10.0.0.1:7447",)), "hub",
                         session_security(keys, K, Topology("sim", 3)))
    assert json.loads(hub.get_json("listen/endpoints")) == ["tls/10.0.0.1:7447"]
    with pytest.raises(ConfigError, match="tls/HOST:PORT only"):
        session_config(BusConfig(connect=("udp/10.0.0.1:7447",)), "node", sec)
    assert json.loads(session_config(BusConfig(), "node").get_json("transport/link/protocols")) is None


def test_every_allowed_flow_arrives_over_real_secure_sessions(keys):
    """The policy is not too tight: sim, leader, follower and launcher exchange every stream and token."""
    cfg = BusConfig(run="t", hub=f"tcp/127.0.0.1:{free_port()}")

    def bus(role, name, topo):
        return Bus(cfg, role, name, security=session_security(keys, K, topo), timeout_s=10)

    with (bus("hub", "sim", Topology("sim", 2)) as sim, bus("node", "robot/0", Topology("robot", robot=0)) as r0,
          bus("node", "robot/1", Topology("robot", robot=1, leader=0)) as r1,
          bus("node", "launcher", Topology("launcher", 2)) as la):
        streams = [(sim, r1, K.camera(1)), (sim, r1, K.odom(1)), (sim, r1, K.clock()), (r1, sim, K.cmd_vel(1)),
                   (r0, r1, K.state(0)), (r1, la, K.diag(1)), (r1, la, K.stats("robot/1")), (sim, la, K.truth())]
        got: dict[str, int] = {}
        for _, rx, key in streams:
            rx.subscribe_raw(K.all_stats() if "stats" in key else key,
                             lambda _p, k: got.__setitem__(k, got.get(k, 0) + 1))
        for b in (sim, r0, r1):
            b.announce()
        seen = []
        r1.watch_alive("sim", seen.append)
        assert wait_until(lambda: {"sim", "robot/0", "robot/1"} <= la.alive(), 10)
        assert wait_until(lambda: seen == [True], 5)
        for _ in range(20):
            for tx, _, key in streams:
                tx.put_raw(key, b"x")
            time.sleep(0.01)
        assert wait_until(lambda: set(got) == {k for *_, k in streams} and min(got.values()) >= 15, 5), got


def test_router_config_is_accepted_by_zenoh_and_routes_clients(keys):
    port = free_port()
    cfg = router_config(K, 2, load_identity(keys, "router"), listen=f"tls/127.0.0.1:{port}")
    router = zenoh.open(zenoh.Config.from_json5(json.dumps(cfg)))
    try:
        c = BusConfig(run="t", mode="client", connect=(f"tls/127.0.0.1:{port}",))
        robot = session_security(keys, K, Topology("robot", robot=1, leader=0))
        with (Bus(c, "hub", "sim", security=session_security(keys, K, Topology("sim", 2))) as sim,
              Bus(c, "node", "robot/1", security=robot) as r1):
            got = []
            sim.subscribe(K.cmd_vel(1), CmdVel, got.append)
            time.sleep(0.5)
            assert wait_until(lambda: (r1.publish(K.cmd_vel(1), CmdVel(robot=1, seq=0, stamp=0.0, v=0.1, omega=0.0)),
                                       len(got) > 3)[1], 5)
    finally:
        router.close()


def test_security_config_and_the_cli_refuse_a_missing_choice(keys, tmp_path):
    with pytest.raises(ConfigError, match="exclude each other"):
        load_config(None, {"security.keys": str(keys), "security.insecure": True})
    toml = tmp_path / "s.toml"
    toml.write_text(f'[security]\nkeys = "{keys}"\n')
    assert load_config(toml).security.keys == str(keys)
    res = _cli("sim", "--robots", 2, "--duration", 1)
    assert res.returncode == 2 and "--keys DIR" in res.stderr and len(_ours(res.stderr)) == 1
    res = _cli("agent", "--id", 1, "--estimator", "oracle", "--keys", keys)
    assert res.returncode == 2 and "truth_to_robots" in res.stderr, res.stderr
    res = _cli("agent", "--id", 0, "--keys", tmp_path / "nokeys")
    assert res.returncode == 2 and "does not exist" in res.stderr and len(_ours(res.stderr)) == 1


def test_insecure_is_said_in_one_warning_line(tmp_path):
    res = _cli("sim", "--robots", 2, "--duration", 0.2, "--insecure", "--listen", f"tcp/127.0.0.1:{free_port()}",
               "--set", "runtime.start_timeout_s=0.5", "--set", "camera.width_px=160", "--set", "camera.height_px=120")
    warnings = [ln for ln in res.stderr.splitlines() if "WARNING" in ln]
    assert res.returncode == 0, res.stderr[-1500:]
    assert warnings == ["fovguard sim: WARNING: insecure: plain TCP, no identities, no access control"]


@pytest.mark.parametrize("secure", [True, False])
def test_launch_is_secure_without_extra_steps_and_insecure_only_when_asked(secure, tmp_path):
    out = tmp_path / "out"
    res = _cli("launch", "--robots", 2, "--estimator", "oracle", "--lockstep", "--duration", 1, "--no-rrd",
               "--set", "camera.width_px=160", "--set", "camera.height_px=120", *([] if secure else ["--insecure"]),
               "--out", out)
    assert res.returncode == 0, res.stderr[-1500:]
    assert json.loads(res.stdout.strip().splitlines()[-1])["completed"]
    logs = "".join(p.read_text() for p in (out / "logs").glob("*.log"))
    warned = [ln for ln in (res.stderr + logs).splitlines() if "WARNING: insecure" in ln]
    if secure:  # a throwaway set in the run folder, the key of every process 0600, no warning
        assert not warned
        assert {p.name for p in (out / "keys").glob("*.key")} == {f"{r}.key" for r in roles(2)} | {"ca.key"}
        assert all(stat.S_IMODE(p.stat().st_mode) == 0o600 for p in (out / "keys").glob("*.key"))
    else:  # one line from the launcher and each of its three children
        assert len(warned) == 4 and not (out / "keys").exists()


def test_a_secure_robot_that_does_not_follow_the_chain_is_refused_before_it_starts(keys):
    res = _cli("agent", "--id", 2, "--leader", 0, "--estimator", "oracle", "--keys", keys,
               "--set", "security.truth_to_robots=true")
    assert res.returncode == 2 and _ours(res.stderr) == [
        "fovguard agent: --leader must be 1 for robot 2: robot i follows robot i - 1"], res.stderr


def test_launch_with_a_keys_directory_short_of_a_robot_is_refused_before_any_process_starts(tmp_path):
    make_keys(tmp_path / "k", 2)
    res = _cli("launch", "--robots", 3, "--estimator", "oracle", "--keys", tmp_path / "k", "--out", tmp_path / "o")
    assert res.returncode == 2 and _ours(res.stderr) == [
        f"fovguard launch: security: {tmp_path / 'k' / 'robot-2.crt'} is missing (the keys of role 'robot-2')"]
    assert not (tmp_path / "o" / "logs").exists()
